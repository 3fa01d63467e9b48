"""DVC stage `gap`: the sim-to-real gap of the authors' real images against our simulator and renderer.

Reads `gap` from params.yaml: `release` (the TRTM release folder), `cloth` (its cloth), `measured`
(where the measured folder is written from the release, unless `measured_dir` names one of your
own), `out` (report folder) and the analysis knobs. Writes gap.md, gap.json, the figures and the
extension files (cloth_params.yaml, extension.yaml) into `out`.
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from trtm_bench.config import load_params
from trtm_bench.errors import run_script
from trtm_bench.gap.pipeline import run_gap
from trtm_bench.gap.measured import write_unpaired_from_release


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--params", default="params.yaml")
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    params = load_params(args.params)
    gap = params.gap
    measured = gap.measured_dir
    if not measured:
        measured = gap.measured
        write_unpaired_from_release(gap.release, measured, gap.cloth)
    run_gap(Path(measured), Path(gap.out), causes=list(gap.causes) if gap.causes else None, seed=params.base.seed,
            alpha=gap.alpha, grid_n=params.active(gap.grid_n), n_sim=params.active(gap.n_sim), image_px=gap.image_px,
            device=gap.device)


if __name__ == "__main__":
    run_script(main)
