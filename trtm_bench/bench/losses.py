"""`trtm-bench bench losses`: the label-free losses' two costly parts against their dense forms, in one run.

- The soft silhouette rasteriser (`render.soft.rasterize`, forward and backward) at its default chunk of
  2^20 pixel-triangle pairs against one chunk of 2^24 (the whole pixel x triangle block at 64 px and
  batch 4, as it was evaluated before): the same silhouette and gradients up to summation order.
- The chamfer metric (`eval.metrics.chamfer_mm`, a k-d tree) against the dense distance matrix
  (`torch.cdist` in chunks of 16384 points): the same values.
"""

from __future__ import annotations

import os
import time
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from trtm_bench.cloth.templates import square
from trtm_bench.eval.metrics import chamfer_mm
from trtm_bench.render.soft import rasterize

DENSE_ELEMENTS = 2 ** 24


def _times_ms(fn, reps: int) -> tuple[float, float]:
    """(first call, median of the later ones) in ms. The first call of a size pays for fresh memory
    (page faults; on a shared virtual machine their cost varies widely), the later ones mostly run on
    memory the allocator already holds."""
    times = []
    for _ in range(reps + 1):
        start = time.perf_counter()
        fn()
        times.append(1000 * (time.perf_counter() - start))
    return times[0], float(np.median(times[1:]))


def _dense_chamfer_mm(points: torch.Tensor, pred: torch.Tensor, chunk: int = 16384) -> torch.Tensor:
    d2 = torch.cat([torch.cdist(points[:, i:i + chunk], pred).pow(2).amin(dim=-1)
                    for i in range(0, points.shape[1], chunk)], dim=1)
    return 1000.0 * d2.mean(-1).sqrt()


def run_bench(sizes: tuple[tuple[int, int], ...] = ((4, 64), (32, 64), (4, 128)), points: int = 150_000,
              cloud_batch: int = 4, reps: int = 3) -> dict[str, Any]:
    """Milliseconds and ratios dense / ours for each (batch, image px) of the rasteriser (the first call
    and the median of `reps` more) and for `cloud_batch` clouds of `points` points against the template's
    vertices (the median of `reps` after one more)."""
    template = square()
    faces = torch.as_tensor(template.faces)
    rest = torch.as_tensor(template.vertices_rest, dtype=torch.float32)
    rest = rest - rest.mean(0)
    gen = torch.Generator().manual_seed(0)
    out: dict[str, Any] = {"machine": {"cpu_count": os.cpu_count(), "torch_threads": torch.get_num_threads()},
                           "rasterize": [], "chamfer": {}}
    pixel_m = 0.6 / 64
    rasterize(rest[None].requires_grad_(True), faces, pixel_m, 16, sigma=0.2, heights=False)[1].sum().backward()
    for b, px in tqdm(sizes, desc="bench losses", unit="size"):
        verts = (rest.repeat(b, 1, 1) + 0.01 * torch.randn(b, *rest.shape, generator=gen)).requires_grad_(True)
        pixel = pixel_m * 64 / px
        results = {}
        for name, elements in (("ours", None), ("dense", DENSE_ELEMENTS)):
            kw = {} if elements is None else {"max_elements": elements}

            def step():
                verts.grad = None
                _, sil = rasterize(verts, faces, pixel, px, sigma=0.2, heights=False, **kw)
                sil.sum().backward()
                results[name] = (sil.detach().clone(), verts.grad.clone())

            results[name + "_ms"] = _times_ms(step, reps)
        grad_scale = float(results["dense"][1].abs().max())
        (ours_first, ours_ms), (dense_first, dense_ms) = results["ours_ms"], results["dense_ms"]
        out["rasterize"].append({
            "batch": b, "image_px": px, "faces": int(faces.shape[0]),
            "ours_first_ms": ours_first, "dense_first_ms": dense_first,
            "first_dense_over_ours": dense_first / ours_first,
            "ours_ms": ours_ms, "dense_ms": dense_ms, "dense_over_ours": dense_ms / ours_ms,
            "silhouette_max_abs_diff": float((results["ours"][0] - results["dense"][0]).abs().max()),
            "gradient_max_rel_diff": float((results["ours"][1] - results["dense"][1]).abs().max())
            / max(grad_scale, 1e-30)})
    pts = torch.rand(cloud_batch, points, 3, generator=gen, dtype=torch.float64) * 0.3
    pred = torch.rand(cloud_batch, template.n_vertices, 3, generator=gen, dtype=torch.float64) * 0.3
    res: dict[str, torch.Tensor] = {}
    _, ours_ms = _times_ms(lambda: res.__setitem__("ours", chamfer_mm(pts, pred)), reps)
    _, dense_ms = _times_ms(lambda: res.__setitem__("dense", _dense_chamfer_mm(pts, pred)), reps)
    out["chamfer"] = {"clouds": cloud_batch, "points": points, "vertices": template.n_vertices,
                      "ours_ms": ours_ms, "dense_ms": dense_ms, "dense_over_ours": dense_ms / ours_ms,
                      "max_abs_diff_mm": float((res["ours"] - res["dense"]).abs().max())}
    return out


def format_table(report: dict[str, Any]) -> str:
    """The report as lines of text."""
    lines = []
    for r in report["rasterize"]:
        lines.append(f"soft silhouette batch {r['batch']:3d} at {r['image_px']:3d} px: first call "
                     f"{r['ours_first_ms']:7.1f} ms against one dense chunk {r['dense_first_ms']:7.1f} ms "
                     f"({r['first_dense_over_ours']:.1f}x); later calls {r['ours_ms']:7.1f} against "
                     f"{r['dense_ms']:7.1f} ms ({r['dense_over_ours']:.1f}x); silhouette max diff "
                     f"{r['silhouette_max_abs_diff']:.1e}, gradient max rel diff {r['gradient_max_rel_diff']:.1e}")
    c = report["chamfer"]
    lines.append(f"chamfer {c['clouds']} x {c['points']} points: k-d tree {c['ours_ms']:.1f} ms, dense "
                 f"{c['dense_ms']:.1f} ms ({c['dense_over_ours']:.1f}x); max diff {c['max_abs_diff_mm']:.1e} mm")
    return "\n".join(lines)
