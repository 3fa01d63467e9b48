"""`trtm-bench bench sim`: this simulator beside pybullet, MuJoCo and Blender on the same episodes."""

from __future__ import annotations

import logging
import os
import platform
import time
from typing import Any

import numpy as np
from tqdm import tqdm

from trtm_bench.bench.episodes import Episode, drop_episode, fold_episode
from trtm_bench.cloth.health import count_crossings, edge_strain
from trtm_bench.cloth.params import ClothParams, StepParams
from trtm_bench.cloth.simulator import ClothSimulator
from trtm_bench.cloth.templates import ClothTemplate, square
from trtm_bench.cloth.trajectory import GripperTrajectory
from trtm_bench.manip.metrics import cloth_coverage

log = logging.getLogger(__name__)

EPISODES = {"drop": drop_episode, "fold": fold_episode}


def final_stats(vertices: np.ndarray, template: ClothTemplate, params: ClothParams) -> dict[str, float]:
    """Shape statistics of one final mesh that any engine's result can be compared on."""
    x = np.asarray(vertices, dtype=np.float64)
    return {
        "coverage": float(cloth_coverage(x, template)),
        "max_height_m": float(x[:, 2].max() - params.table_height),
        "mean_height_m": float(x[:, 2].mean() - params.table_height),
        "centroid_x_m": float(x[:, 0].mean()),
        "centroid_y_m": float(x[:, 1].mean()),
        "max_abs_strain": float(np.abs(edge_strain(x, template)).max()),
        "crossings": int(count_crossings(x, template.faces, stitches=template.stitches)),
    }


def _ours(episode: Episode, template: ClothTemplate, params: ClothParams, batch: int, seed: int,
          device: str) -> dict[str, Any]:
    sim = ClothSimulator(template, params, StepParams(), device=device)
    # Perturb copies by 0.1 mm so the batch does the varied work of distinct episodes.
    rng = np.random.default_rng(seed)
    x0 = np.repeat(episode.initial_vertices[None], batch, axis=0)
    x0[1:] += rng.normal(0, 1e-4, x0[1:].shape)
    traj = GripperTrajectory.stack([episode.trajectory] * batch)
    start = time.perf_counter()
    result = sim.run(x0, traj)
    wall = time.perf_counter() - start
    stats = [final_stats(result.vertices[b], template, params) for b in range(batch)]
    crossings = [s["crossings"] for s in stats]
    return {
        "batch": batch, "wall_s": wall, "episodes_per_s": batch / wall,
        "frames_mean": float(result.frames.mean()), "frames_max": int(result.frames.max()),
        "unhealthy": int((~result.ok).sum()), "crossings_max": int(max(crossings)),
        "crossings_total": int(sum(crossings)), "stats": stats[0],
        "stats_mean": {k: float(np.mean([s[k] for s in stats])) for k in stats[0]},
        "stats_std": {k: float(np.std([s[k] for s in stats])) for k in stats[0]},
    }


def run_bench(batches: tuple[int, ...] = (1, 64, 512), episodes: tuple[str, ...] = ("drop", "fold"),
              peers: tuple[str, ...] = ("pybullet", "mujoco"), blender_python: str | None = None,
              device: str = "cpu", template: ClothTemplate | None = None) -> dict[str, Any]:
    """Episodes per second and final-mesh statistics of every engine, and our ratio to each peer."""
    template = template or square()
    params = ClothParams()
    out: dict[str, Any] = {
        "machine": {"platform": platform.platform(), "processor": platform.processor(),
                    "cpu_count": os.cpu_count(), "numba_threads": _numba_threads(), "device": device},
        "template": {"name": template.name, "rows": template.rows, "cols": template.cols,
                     "size_m": [template.size_x, template.size_y]},
        "params": params.to_dict(), "episodes": {}, "ratios": {},
    }
    engines = list(peers) + (["blender"] if blender_python else [])
    jobs = [(e, "ours", b) for e in episodes for b in batches] + [(e, p, 1) for e in episodes for p in engines]
    # Compile the kernel outside the timings.
    ClothSimulator(template, params, device=device).run(*_warm(template))
    bar = tqdm(jobs, desc="bench sim", unit="run")
    for name, engine, batch in bar:
        bar.set_postfix_str(f"{name} {engine} B={batch}")
        episode = EPISODES[name](template)
        slot = out["episodes"].setdefault(name, {"ours": [], "peers": {}})
        if engine == "ours":
            slot["ours"].append(_ours(episode, template, params, batch, seed=0, device=device))
            continue
        try:
            from trtm_bench.bench import peers as peer_mod

            if engine == "pybullet":
                res = peer_mod.run_pybullet(episode, template, params)
            elif engine == "mujoco":
                res = peer_mod.run_mujoco(episode, template, params)
            else:
                res = peer_mod.run_blender(episode, template, params, blender_python=blender_python)
        except Exception as exc:  # a peer that cannot run here is reported, not fatal
            log.warning("%s on %s failed: %s", engine, name, exc)
            slot["peers"][engine] = {"error": str(exc)}
            continue
        slot["peers"][engine] = {
            "wall_s": res.wall_s, "setup_s": res.setup_s, "episodes_per_s": 1.0 / res.wall_s,
            "timestep_s": res.timestep, "sim_steps": res.sim_steps, "notes": res.notes,
            "stats": final_stats(res.final_vertices, template, params),
        }
    for name, slot in out["episodes"].items():
        ratios = out["ratios"].setdefault(name, {})
        for engine, res in slot["peers"].items():
            if "episodes_per_s" in res:
                ratios[engine] = {str(r["batch"]): r["episodes_per_s"] / res["episodes_per_s"] for r in slot["ours"]}
    return out


def _warm(template: ClothTemplate):
    ep = drop_episode(template, hold_s=0.02, settle_s=0.02)
    return ep.initial_vertices[None], ep.trajectory


def _numba_threads() -> int:
    import numba

    return int(numba.config.NUMBA_NUM_THREADS)


def format_table(report: dict[str, Any]) -> str:
    """A plain-text summary of a bench sim report."""
    lines = [f"{'episode':8} {'engine':10} {'B':>5} {'eps/s':>9} {'crossings':>9} {'coverage':>9} {'max h (mm)':>10}"]
    for name, slot in report["episodes"].items():
        for r in slot["ours"]:
            s = r["stats"]
            lines.append(f"{name:8} {'ours':10} {r['batch']:5d} {r['episodes_per_s']:9.2f} {r['crossings_max']:9d} "
                         f"{s['coverage']:9.3f} {1000 * s['max_height_m']:10.1f}")
        for engine, r in slot["peers"].items():
            if "error" in r:
                lines.append(f"{name:8} {engine:10} {1:5d} {'failed':>9}  {r['error'][:60]}")
                continue
            s = r["stats"]
            lines.append(f"{name:8} {engine:10} {1:5d} {r['episodes_per_s']:9.3f} {s['crossings']:9d} "
                         f"{s['coverage']:9.3f} {1000 * s['max_height_m']:10.1f}")
    for name, ratios in report["ratios"].items():
        for engine, by_b in ratios.items():
            lines.append(f"ratio ours/{engine} on {name}: " + ", ".join(f"B={b}: {v:.1f}x" for b, v in by_b.items()))
    return "\n".join(lines)
