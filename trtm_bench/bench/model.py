"""`trtm-bench bench model`: reconstruction ms per image and training samples/s of the GNN."""

from __future__ import annotations

import os
import time
from typing import Any

import torch
from tqdm import tqdm

from trtm_bench.cloth.templates import square
from trtm_bench.model.configs import CONFIGS
from trtm_bench.model.gnn import TemplateGNN
from trtm_bench.model.infer import predict, render_observation
from trtm_bench.render.registration import template_unit_m


def _median_ms(fn, reps: int) -> float:
    times = []
    for _ in range(reps):
        start = time.perf_counter()
        fn()
        times.append(1000 * (time.perf_counter() - start))
    times.sort()
    return times[len(times) // 2]


def _cloth_images(b: int, size: int) -> torch.Tensor:
    """Registered depth images of a gently crumpled square, `[b, 1, S, S]` in [0, 1]."""
    template = square()
    rest = torch.as_tensor(template.vertices_rest / template_unit_m(template), dtype=torch.float32)
    v = rest.repeat(b, 1, 1)
    gen = torch.Generator().manual_seed(0)
    v[..., 2] = 0.04 + 0.1 * torch.sin(3 * v[..., 0] + torch.rand(b, 1, generator=gen)) ** 2
    depth, _ = render_observation(v, size, template)
    return depth[:, None]


def run_bench(configs: tuple[str, ...] = ("cpu", "paper"), batches: tuple[int, ...] = (1, 32), reps: int = 5,
              device: str = "cpu") -> dict[str, Any]:
    """Forward ms per image at each batch size and training samples/s, per model config."""
    out: dict[str, Any] = {"machine": {"cpu_count": os.cpu_count(), "torch_threads": torch.get_num_threads(),
                                       "device": device}, "configs": {}}
    for name in tqdm(configs, desc="bench model", unit="config"):
        cfg = CONFIGS[name]
        model = TemplateGNN(cfg).to(device)
        entry: dict[str, Any] = {"config": {k: getattr(cfg, k) for k in cfg.__dataclass_fields__},
                                 "parameters": sum(p.numel() for p in model.parameters())}
        model.eval()
        for b in batches:
            x = torch.rand(b, 1, cfg.image_size, cfg.image_size, device=device)
            with torch.no_grad():
                model(x)
                ms = _median_ms(lambda: model(x), reps)
            entry[f"forward_ms_per_image_b{b}"] = ms / b
            # With the paper's test-time selection: 8 turned inputs, each prediction rendered and
            # scored against the observation (`model.infer.predict`); a realistic input, a
            # rendered cloth, so the renders have work to do.
            img = _cloth_images(b, cfg.image_size).to(device)
            predict(model, img, test_rotations=8)
            ms = _median_ms(lambda: predict(model, img, test_rotations=8), max(1, reps // 2))
            entry[f"tta8_ms_per_image_b{b}"] = ms / b
        model.train()
        opt = torch.optim.Adam(model.parameters(), lr=1e-4)
        b = max(batches)
        x = torch.rand(b, 1, cfg.image_size, cfg.image_size, device=device)
        target = torch.rand(b, 441, 3, device=device)

        def step() -> None:
            opt.zero_grad()
            loss = (model(x) - target).abs().mean()
            loss.backward()
            opt.step()

        step()
        entry["train_samples_per_s"] = b / (_median_ms(step, max(2, reps // 2)) / 1000)
        out["configs"][name] = entry
    return out


def format_table(report: dict[str, Any]) -> str:
    lines = []
    for name, e in report["configs"].items():
        fwd = ", ".join(f"{k.split('_b')[-1]}: {v:.1f} ms" for k, v in e.items() if k.startswith("forward_ms"))
        tta = ", ".join(f"{k.split('_b')[-1]}: {v:.1f} ms" for k, v in e.items() if k.startswith("tta8_ms"))
        lines.append(f"{name:6} {e['parameters'] / 1e6:6.2f} M params | forward per image (batch {fwd}) | "
                     f"with 8-rotation selection ({tta}) | train {e['train_samples_per_s']:.1f} samples/s")
    return "\n".join(lines)
