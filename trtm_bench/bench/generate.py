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

from trtm_bench.cloth import actions
from trtm_bench.cloth.params import StepParams
from trtm_bench.cloth.simulator import ClothSimulator
from trtm_bench.cloth.templates import get_template
from trtm_bench.cloth.tiers import TIERS, initial_state, simulate_tier
from trtm_bench.cloth.trajectory import GripperTrajectory
from trtm_bench.data.generate import sample_seed
from trtm_bench.render.raster import TopView, height_map


def frame_breakdown(template: str = "template_square", cloths: int = 8, seed: int = 0) -> dict[str, float]:
    """Where one frame of the compiled kernel goes, on one core: ms per frame of a fold programme.

    Four runs of the same `cloths` fold programmes (full settle, no early stop): with and without
    self-collision, at 1 and at the default substeps. Without self-collision the frame is the
    constraint sweeps (and the per-vertex integration); the self-collision part c(s) = n(s) * t_build
    + s * t_contact, with n(s) the measured rebuilds per frame, is solved for the cost of one rebuild
    and of one substep's contact resolution.
    """
    tmpl = get_template(template)
    base = ClothSimulator(tmpl)
    xs, trajs = [], []
    for k in range(cloths):
        rng = np.random.default_rng([seed, k])
        x, _ = initial_state(base, rng)
        traj, _ = actions.sample_fold(x, tmpl, rng, thickness=base.params.thickness)
        xs.append(x)
        trajs.append(traj)
    x0, traj = np.stack(xs), GripperTrajectory.stack(trajs)
    sub = base.step.substeps
    ms, builds = {}, {}
    threads = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        for collide in (True, False):
            for s in (1, sub):
                sim = ClothSimulator(tmpl, step=StepParams(substeps=s, self_collision=collide), settle_dist=0.0)
                sim.run(x0[:1], GripperTrajectory.stack(trajs[:1]))  # compiled outside the timing
                start = time.perf_counter()
                res = sim.run(x0, traj)
                ms[(collide, s)] = 1000 * (time.perf_counter() - start) / res.frames.sum()
                if collide:
                    builds[s] = float(res.rebuilds.sum() / res.frames.sum())
    finally:
        numba.set_num_threads(threads)
    c1 = ms[(True, 1)] - ms[(False, 1)]
    c_full = ms[(True, sub)] - ms[(False, sub)]
    det = builds[1] * sub - builds[sub]
    if sub > 1 and abs(det) > 1e-9:
        t_build = (c1 * sub - c_full) / det
        t_contact = c1 - builds[1] * t_build
    else:
        t_build, t_contact = c1 / max(builds[1], 1e-9), 0.0
    build_ms = builds[sub] * t_build
    return {"frame_ms": float(ms[(True, sub)]), "constraints_ms": float(ms[(False, sub)]), "contacts_ms": float(sub * t_contact),
            "rebuild_ms": float(build_ms), "rebuilds_per_frame": builds[sub], "ms_per_rebuild": float(t_build),
            "substeps": sub, "cloths": cloths}


def _tier_rate(sim: ClothSimulator, tier: str, samples: int, batch: int) -> tuple[dict[str, float], np.ndarray]:
    seeds = [sample_seed(0, tier, i) for i in range(samples)]
    start = time.perf_counter()
    draws = 0
    last = None
    for b0 in range(0, samples, batch):
        res = simulate_tier(sim, tier, seeds[b0:b0 + batch])
        draws += int(res.attempts.sum())
        last = res.vertices
    wall = time.perf_counter() - start
    return {"samples_per_s": samples / wall, "wall_s": wall, "draws": draws,
            "rejected_fraction": 1.0 - samples / draws}, last


def run_bench(batch: int = 32, samples: int | None = None, image_size: int = 224, device: str = "cpu",
              params_file: str | Path = "params.yaml", template: str = "template_square",
              breakdown: bool = False, one_lane: bool = True, profile_batches: bool = True) -> dict[str, Any]:
    """Samples/s of each tier at `batch`, render ms per image, and the hours each profile would take.

    `one_lane`: also run each tier with one cloth per lane (`ClothSimulator(lanes=1)`: no SIMD over
    cloths, each thread advancing one cloth at a time), in the same run, for the lanes' speed-up.
    `profile_batches`: a profile of `params_file` whose batch is larger than `batch` (the paper's 128)
    is also measured at its own batch (one batch per tier) and projected from that rate: a larger
    batch keeps the lanes and threads busier to the end of each programme stage.
    """
    tmpl = get_template(template)
    sim = ClothSimulator(tmpl, device=device)
    samples = samples or batch
    simulate_tier(sim, "drag", [0])  # compile outside the timings
    out: dict[str, Any] = {"machine": {"cpu_count": os.cpu_count(), "device": device}, "batch": batch,
                           "samples_per_tier": samples, "lanes": sim.lanes, "tiers": {}}
    single = ClothSimulator(tmpl, device=device, lanes=1) if one_lane and sim.backend == "kernel" else None
    last = None
    for tier in tqdm(TIERS, desc="bench generate", unit="tier"):
        out["tiers"][tier], last = _tier_rate(sim, tier, samples, batch)
        if single is not None:
            ref, _ = _tier_rate(single, tier, samples, batch)
            out["tiers"][tier]["one_lane_samples_per_s"] = ref["samples_per_s"]
            out["tiers"][tier]["lanes_speedup"] = out["tiers"][tier]["samples_per_s"] / ref["samples_per_s"]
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
    if breakdown and device == "cpu":
        out["frame_breakdown_one_core"] = frame_breakdown(template)
    if Path(params_file).exists():
        with open(params_file) as fh:
            profiles = (yaml.safe_load(fh) or {}).get("profiles", {})
        rates = {}
        for name, p in profiles.items():
            own = int(p.get("batch", batch))
            if profile_batches and own > batch:
                tiers = {t: _tier_rate(sim, t, own, own)[0] for t in tqdm(TIERS, desc=f"profile {name}, batch {own}",
                                                                          unit="tier")}
                rates[name] = len(TIERS) / sum(1.0 / t["samples_per_s"] for t in tiers.values())
                out.setdefault("at_profile_batch", {})[name] = {"batch": own, "tiers": tiers,
                                                                "samples_per_s_all_tiers": rates[name]}
        out["projected_hours"] = {name: len(TIERS) * int(p["count"]) / rates.get(name, rate) / 3600
                                  for name, p in profiles.items() if "count" in p}
    return out


def format_table(report: dict[str, Any]) -> str:
    lines = [f"{'tier':6} {'samples/s':>10} {'rejected':>9} {'one lane':>9} {'speed-up':>9}"]
    for tier, r in report["tiers"].items():
        extra = (f" {r['one_lane_samples_per_s']:9.2f} {r['lanes_speedup']:8.2f}x" if "lanes_speedup" in r else "")
        lines.append(f"{tier:6} {r['samples_per_s']:10.2f} {100 * r['rejected_fraction']:8.1f}%{extra}")
    lines.append(f"render {report['image_size']} px: {report['render_ms_per_image']:.2f} ms/image")
    for name, run in report.get("at_profile_batch", {}).items():
        rates = ", ".join(f"{tier} {r['samples_per_s']:.2f}" for tier, r in run["tiers"].items())
        lines.append(f"profile {name} at its batch {run['batch']}: {rates} samples/s")
    for name, hours in report.get("projected_hours", {}).items():
        lines.append(f"profile {name}: {hours:.2f} h projected on this machine")
    if "frame_breakdown_one_core" in report:
        b = report["frame_breakdown_one_core"]
        lines.append(f"one fold frame on one core: {b['frame_ms']:.3f} ms = constraints {b['constraints_ms']:.3f} + "
                     f"contacts {b['contacts_ms']:.3f} + candidate rebuilds {b['rebuild_ms']:.3f} "
                     f"({b['rebuilds_per_frame']:.2f} rebuilds a frame)")
    return "\n".join(lines)
