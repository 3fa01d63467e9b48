"""`trtm-bench bench generate`: dataset throughput per tier and the projected time of each profile."""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

import numba
import numpy as np
import yaml
from tqdm import tqdm

from trtm_bench.cloth._kernels import SECTIONS
from trtm_bench.cloth.simulator import ClothSimulator
from trtm_bench.cloth.templates import get_template
from trtm_bench.cloth.params import DEFAULT_CLOTH_MODEL, cloth_model
from trtm_bench.cloth.tiers import DEFAULT_TIER_RANGES, TIERS, TierRanges, simulate_tier, tier_ranges
from trtm_bench.data.generate import sample_seed
from trtm_bench.render.raster import TopView, height_map


def frame_breakdown(template: str = "template_square", samples: int = 16, seed: int = 0) -> dict[str, dict[str, float]]:
    """Where the kernel's time goes in each tier: the share of processor cycles per part of a frame.

    Each tier's first `samples` seeds of the dataset run as `simulate_tier` runs them (early stops and
    redraws included), on a simulator that counts the cycles of each part (`ClothSimulator(profile=True)`;
    the same results as without). Per tier: one share per part of `SECTIONS` (summing to 1), the
    candidate-list rebuilds per cloth frame, the frames, and the thread-milliseconds per cloth frame.
    """
    sim = ClothSimulator(get_template(template), profile=True)
    simulate_tier(sim, "drag", [sample_seed(seed, "drag", 0)])  # compiled outside the counts
    threads = numba.get_num_threads()
    out = {}
    for tier in TIERS:
        sim.reset_profile()
        start = time.perf_counter()
        simulate_tier(sim, tier, [sample_seed(seed, tier, i) for i in range(samples)])
        wall = time.perf_counter() - start
        out[tier] = sim.profile_summary()
        out[tier]["thread_ms_per_frame"] = 1000 * wall * min(threads, samples) / max(sim.profiled_frames, 1)
    return out


def _tier_rate(sim: ClothSimulator, tier: str, samples: int, batch: int,
               ranges: TierRanges | None = None) -> tuple[dict[str, float], np.ndarray]:
    seeds = [sample_seed(0, tier, i) for i in range(samples)]
    start = time.perf_counter()
    draws = 0
    last = None
    for b0 in range(0, samples, batch):
        res = simulate_tier(sim, tier, seeds[b0:b0 + batch], ranges=ranges)
        draws += int(res.attempts.sum())
        last = res.vertices
    wall = time.perf_counter() - start
    return {"samples_per_s": samples / wall, "wall_s": wall, "draws": draws,
            "rejected_fraction": 1.0 - samples / draws}, last


def run_bench(batch: int = 32, samples: int | None = None, image_size: int = 224, device: str = "cpu",
              params_file: str | Path = "params.yaml", template: str = "template_square",
              breakdown: bool = False, one_lane: bool = True, profile_batches: bool = True,
              model: str = DEFAULT_CLOTH_MODEL, ranges: str = DEFAULT_TIER_RANGES,
              baseline: tuple[str, str] | None = ("symmetric", "paper")) -> dict[str, Any]:
    """Samples/s of each tier at `batch`, render ms per image, and the hours each profile would take.

    `model` / `ranges`: the named cloth model and tier ranges measured (default: what `generate` makes);
    `baseline`: another (cloth model, tier ranges) measured in the same run on the same seeds, for the
    cost ratio of the model against it (default: the model before the calibration), or None.

    `one_lane`: also run each tier with one cloth per lane (`ClothSimulator(lanes=1)`: no SIMD over
    cloths, each thread advancing one cloth at a time), in the same run, for the lanes' speed-up.
    `profile_batches`: a profile of `params_file` whose batch is larger than `batch` (the paper's 500)
    is also measured at its own batch (one batch per tier) and projected from that rate: a larger
    batch keeps the lanes and threads busier to the end of each programme stage (the profiles' batch is
    their shard size).
    """
    tmpl = get_template(template)
    rng_model = tier_ranges(ranges)
    sim = ClothSimulator(tmpl, cloth_model(model), device=device)
    samples = samples or batch
    simulate_tier(sim, "drag", [0])  # compile outside the timings
    out: dict[str, Any] = {"machine": {"cpu_count": os.cpu_count(), "device": device}, "batch": batch,
                           "samples_per_tier": samples, "lanes": sim.lanes, "model": {"cloth": model, "ranges": ranges},
                           "tiers": {}}
    single = (ClothSimulator(tmpl, cloth_model(model), device=device, lanes=1)
              if one_lane and sim.backend == "kernel" else None)
    base_sim = ClothSimulator(tmpl, cloth_model(baseline[0]), device=device) if baseline else None
    last = None
    for tier in tqdm(TIERS, desc="bench generate", unit="tier"):
        out["tiers"][tier], last = _tier_rate(sim, tier, samples, batch, rng_model)
        if single is not None:
            ref, _ = _tier_rate(single, tier, samples, batch, rng_model)
            out["tiers"][tier]["one_lane_samples_per_s"] = ref["samples_per_s"]
            out["tiers"][tier]["lanes_speedup"] = out["tiers"][tier]["samples_per_s"] / ref["samples_per_s"]
        if base_sim is not None:
            ref, _ = _tier_rate(base_sim, tier, samples, batch, tier_ranges(baseline[1]))
            out["tiers"][tier]["baseline_samples_per_s"] = ref["samples_per_s"]
            # seconds a sample of the model against one of the baseline
            out["tiers"][tier]["cost_ratio"] = ref["samples_per_s"] / out["tiers"][tier]["samples_per_s"]
    if base_sim is not None:
        base_rate = len(TIERS) / sum(1.0 / t["baseline_samples_per_s"] for t in out["tiers"].values())
        out["baseline"] = {"cloth": baseline[0], "ranges": baseline[1], "samples_per_s_all_tiers": base_rate}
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
    if base_sim is not None:
        out["baseline"]["cost_ratio_all_tiers"] = out["baseline"]["samples_per_s_all_tiers"] / rate
    if breakdown and device == "cpu":
        out["frame_breakdown"] = frame_breakdown(template)
    if Path(params_file).exists():
        with open(params_file) as fh:
            profiles = (yaml.safe_load(fh) or {}).get("profiles", {})
        rates = {}
        for name, p in profiles.items():
            own = int(p.get("batch", batch))
            if profile_batches and own > batch:
                tiers = {t: _tier_rate(sim, t, own, own, rng_model)[0]
                         for t in tqdm(TIERS, desc=f"profile {name}, batch {own}", unit="tier")}
                rates[name] = len(TIERS) / sum(1.0 / t["samples_per_s"] for t in tiers.values())
                out.setdefault("at_profile_batch", {})[name] = {"batch": own, "tiers": tiers,
                                                                "samples_per_s_all_tiers": rates[name]}
        out["projected_hours"] = {name: len(TIERS) * int(p["count"]) / rates.get(name, rate) / 3600
                                  for name, p in profiles.items() if "count" in p}
    return out


def format_table(report: dict[str, Any]) -> str:
    m = report.get("model") or {}
    b = report.get("baseline") or {}
    lines = [f"model: cloth {m.get('cloth')}, ranges {m.get('ranges')}"
             + (f"; baseline: cloth {b['cloth']}, ranges {b['ranges']}" if b else ""),
             f"{'tier':6} {'samples/s':>10} {'rejected':>9}"
             + (f" {'one lane':>9} {'speed-up':>9}" if any("lanes_speedup" in r for r in report["tiers"].values())
                else "")
             + (f" {'baseline':>9} {'cost':>7}" if b else "")]
    for tier, r in report["tiers"].items():
        extra = (f" {r['one_lane_samples_per_s']:9.2f} {r['lanes_speedup']:8.2f}x" if "lanes_speedup" in r else "")
        if "cost_ratio" in r:
            extra += f" {r['baseline_samples_per_s']:9.2f} {r['cost_ratio']:6.2f}x"
        lines.append(f"{tier:6} {r['samples_per_s']:10.2f} {100 * r['rejected_fraction']:8.1f}%{extra}")
    if b:
        lines.append(f"cost per sample against the baseline, all tiers: {b['cost_ratio_all_tiers']:.2f}x")
    lines.append(f"render {report['image_size']} px: {report['render_ms_per_image']:.2f} ms/image")
    for name, run in report.get("at_profile_batch", {}).items():
        rates = ", ".join(f"{tier} {r['samples_per_s']:.2f}" for tier, r in run["tiers"].items())
        lines.append(f"profile {name} at its batch {run['batch']}: {rates} samples/s")
    for name, hours in report.get("projected_hours", {}).items():
        lines.append(f"profile {name}: {hours:.2f} h projected on this machine")
    for tier, b in report.get("frame_breakdown", {}).items():
        parts = ", ".join(f"{name} {100 * b[name]:.0f}%" for name in SECTIONS)
        lines.append(f"{tier} frame ({b['thread_ms_per_frame']:.2f} thread-ms, {b['rebuilds_per_frame']:.2f} rebuilds): {parts}")
    return "\n".join(lines)
