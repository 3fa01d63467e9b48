"""Sub-grid buckling: the same cloth simulated on finer grids and read at the template's 21 x 21 points.

The authors' Blender meshes have edges far shorter than the template's (10th percentile of structural
edge strain -22.5 %, smallest -51 %), ours at 21 x 21 hold their length (-4.6 %, -7.9 %). A cloth that
folds or buckles between two of the template's points shortens the straight chord between them, which a
simulation at the template's own resolution cannot do. This script simulates the tiers of the default
(calibrated) model on a `resolution x resolution` grid of the same cloth, reads every
`(resolution - 1) / 20`-th vertex (the template's points), and computes the calibration statistics
(`gap.calibration.cloth_statistics`) of those 21 x 21 meshes, beside the same seeds simulated at 21:

    PYTHONPATH=. python benchmarks/subgrid_strain.py --seeds 8 --resolutions 21,41 [--release ../shared/trtm_release]
        [--json OUT]

With `--release` it also prints the statistics of the authors' 60 Blender test meshes (a description of
their data, nothing is fitted). It prints seconds per sample and the draws the health checks rejected.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from trtm_bench.cloth.params import DEFAULT_CLOTH_MODEL, cloth_model
from trtm_bench.cloth.simulator import ClothSimulator
from trtm_bench.cloth.templates import get_template, square
from trtm_bench.cloth.tiers import DEFAULT_TIER_RANGES, TIERS, simulate_tier, tier_ranges
from trtm_bench.gap.calibration import cloth_statistics

SHOWN = ("coverage", "top_mm", "mean_height_mm", "strain_median", "strain_p10", "strain_min", "bend_p90_deg")
SEED_BASE = 9000


def read_at_template(vertices: np.ndarray, resolution: int, template_resolution: int) -> np.ndarray:
    """The vertices of a `resolution`-grid cloth at the template grid's points: `[N, R*R, 3]` -> `[N, r*r, 3]`."""
    step = (resolution - 1) // (template_resolution - 1)
    if step * (template_resolution - 1) != resolution - 1:
        raise ValueError(f"--resolutions: {resolution} - 1 must be a multiple of {template_resolution} - 1")
    n = len(vertices)
    return vertices.reshape(n, resolution, resolution, 3)[:, ::step, ::step].reshape(n, -1, 3)


def run(resolutions: list[int], seeds: int, tiers: tuple[str, ...] = TIERS) -> list[dict[str, Any]]:
    """Per resolution: the pooled means of `SHOWN` over every tier's `seeds` cloths, seconds per sample,
    rejected draws."""
    coarse = get_template("template_square")
    params, ranges = cloth_model(DEFAULT_CLOTH_MODEL), tier_ranges(DEFAULT_TIER_RANGES)
    rows = []
    for res in resolutions:
        sim = ClothSimulator(square(side=coarse.size_x, resolution=res), params)
        parts, rejected, t0 = [], 0, time.perf_counter()
        for tier in tiers:
            batch = simulate_tier(sim, tier, list(range(SEED_BASE, SEED_BASE + seeds)), ranges=ranges)
            parts.append(read_at_template(batch.vertices, res, coarse.rows))
            rejected += len(batch.rejected)
        seconds = time.perf_counter() - t0
        stats = cloth_statistics(np.concatenate(parts), coarse)
        rows.append({"resolution": res, "samples": seeds * len(tiers), "seconds_per_sample": seconds / (seeds * len(tiers)),
                     "rejected_draws": rejected, **{k: float(np.mean(stats[k])) for k in SHOWN}})
    return rows


def blender(release: Path) -> dict[str, Any]:
    """The same statistics of the authors' Blender test meshes of the template square."""
    import tempfile

    from trtm_bench.gap.meshes import load_measured_meshes, write_meshes_from_release

    with tempfile.TemporaryDirectory() as tmp:
        write_meshes_from_release(release, Path(tmp) / "blender")
        meshes = load_measured_meshes(Path(tmp) / "blender")
        stats = cloth_statistics(meshes.vertices_m, meshes.template)
    return {"resolution": "Blender", "samples": len(meshes.vertices_m), **{k: float(np.mean(stats[k])) for k in SHOWN}}


def markdown(rows: list[dict[str, Any]]) -> str:
    lines = ["| grid | samples | s / sample | rejected draws | " + " | ".join(SHOWN) + " |",
             "|---|---|---|---|" + "---|" * len(SHOWN)]
    for r in rows:
        timing = (f"{r['seconds_per_sample']:.2f} | {r['rejected_draws']}" if "seconds_per_sample" in r else "- | -")
        lines.append(f"| {r['resolution']} | {r['samples']} | {timing} | " + " | ".join(f"{r[k]:.4g}" for k in SHOWN)
                     + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, default=8, help="cloths per tier (default: 8)")
    parser.add_argument("--resolutions", default="21,41", help="grids simulated, comma-separated (default: 21,41)")
    parser.add_argument("--release", type=Path, help="the TRTM release root: also the Blender meshes' statistics")
    parser.add_argument("--json", type=Path, help="also write the rows here")
    args = parser.parse_args(argv)
    rows = run([int(r) for r in args.resolutions.split(",")], args.seeds)
    if args.release:
        rows.append(blender(args.release))
    print(markdown(rows))
    if args.json:
        from trtm_bench.io import atomic_write_json

        atomic_write_json(args.json, {"rows": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
