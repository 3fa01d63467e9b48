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

import yaml

from trtm_bench.gap.cli import run_gap
from trtm_bench.gap.measured import write_unpaired_from_release


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--params", default="params.yaml")
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    with open(args.params) as fh:
        params = yaml.safe_load(fh) or {}
    gap = params.get("gap") or {}
    seed = int((params.get("base") or {}).get("seed", 0))
    measured = gap.get("measured_dir")
    if not measured:
        measured = gap.get("measured", "data/gap/real")
        write_unpaired_from_release(gap.get("release", "../shared/trtm_release"), measured,
                                    gap.get("cloth", "template_square"))
    causes = gap.get("causes")
    run_gap(Path(measured), Path(gap.get("out", "reports/gap")), causes=list(causes) if causes else None, seed=seed,
            alpha=float(gap.get("alpha", 0.05)), grid_n=int(gap.get("grid_n", 5)), n_sim=int(gap.get("n_sim", 24)),
            image_px=int(gap.get("image_px", 180)), device=str(gap.get("device", "cpu")))


if __name__ == "__main__":
    main()
