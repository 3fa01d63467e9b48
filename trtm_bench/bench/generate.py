"""`trtm-bench bench generate`: dataset throughput per tier and the projected time of each profile."""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

import yaml
from tqdm import tqdm

from trtm_bench.cloth.simulator import ClothSimulator
from trtm_bench.cloth.templates import get_template
from trtm_bench.cloth.tiers import TIERS, simulate_tier
from trtm_bench.data.generate import sample_seed
from trtm_bench.render.raster import TopView, height_map


def run_bench(batch: int = 32, samples: int | None = None, image_size: int = 224, device: str = "cpu",
              params_file: str | Path = "params.yaml", template: str = "template_square") -> dict[str, Any]:
    """Samples/s of each tier at `batch`, render ms per image, and the hours each profile would take."""
    tmpl = get_template(template)
    sim = ClothSimulator(tmpl, device=device)
    samples = samples or batch
    simulate_tier(sim, "drag", [0])  # compile outside the timings
    out: dict[str, Any] = {"machine": {"cpu_count": os.cpu_count(), "device": device}, "batch": batch,
                           "samples_per_tier": samples, "tiers": {}}
    last = None
    for tier in tqdm(TIERS, desc="bench generate", unit="tier"):
        seeds = [sample_seed(0, tier, i) for i in range(samples)]
        start = time.perf_counter()
        draws = 0
        for b0 in range(0, samples, batch):
            res = simulate_tier(sim, tier, seeds[b0:b0 + batch])
            draws += int(res.attempts.sum())
            last = res.vertices
        wall = time.perf_counter() - start
        out["tiers"][tier] = {"samples_per_s": samples / wall, "wall_s": wall, "draws": draws,
                              "rejected_fraction": 1.0 - samples / draws}
    cam = TopView(image_size, image_size, 1.5 * tmpl.longest_edge / image_size)
    height_map(last[:1], tmpl.faces, cam)
    start = time.perf_counter()
    reps = 5
    for _ in range(reps):
        height_map(last, tmpl.faces, cam)
    out["render_ms_per_image"] = 1000 * (time.perf_counter() - start) / (reps * len(last))
    out["image_size"] = image_size
    rate = len(TIERS) / sum(1.0 / t["samples_per_s"] for t in out["tiers"].values())
    out["samples_per_s_all_tiers"] = rate
    if Path(params_file).exists():
        with open(params_file) as fh:
            profiles = (yaml.safe_load(fh) or {}).get("profiles", {})
        out["projected_hours"] = {name: len(TIERS) * int(p["count"]) / rate / 3600
                                  for name, p in profiles.items() if "count" in p}
    return out


def format_table(report: dict[str, Any]) -> str:
    lines = [f"{'tier':6} {'samples/s':>10} {'rejected':>9}"]
    for tier, r in report["tiers"].items():
        lines.append(f"{tier:6} {r['samples_per_s']:10.2f} {100 * r['rejected_fraction']:8.1f}%")
    lines.append(f"render {report['image_size']} px: {report['render_ms_per_image']:.2f} ms/image")
    for name, hours in report.get("projected_hours", {}).items():
        lines.append(f"profile {name}: {hours:.2f} h projected on this machine")
    return "\n".join(lines)
