"""DVC stage `gap_downstream`: the downstream gain of the gap stage's fitted extension
(`trtm_bench.gap.downstream`): the reference reconstruction model fine-tuned on data of the original
and of the extended simulator, both scored on the measured images by label-free pixel losses.

Reads `gap.downstream` (per-profile `counts` and `epochs`, `sources`), `gap.out` (where
extension.yaml is), `evaluate.release`, `generate.image_size`, `train.checkpoint` (the model both
arms start from) and the training settings of the active profile. Writes data/gap/downstream/ and
reports/gap/downstream.{json,md}.
"""

from __future__ import annotations

import argparse
import logging
import shutil
from pathlib import Path

from trtm_bench.config import load_params
from trtm_bench.errors import run_script
from trtm_bench.gap.downstream import run_downstream, write_downstream_report
from trtm_bench.model.configs import model_config
from trtm_bench.model.train import train_config_from_params


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--params", default="params.yaml")
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    params = load_params(args.params)
    profile, ds = params.profile, params.gap.downstream
    report = Path(params.gap.out)
    result = run_downstream(report / "extension.yaml", params.train.checkpoint, params.evaluate.release,
                            "data/gap/downstream", count=params.active(ds.counts), epochs=params.active(ds.epochs),
                            model_cfg=model_config(profile.model), train_cfg=train_config_from_params(params),
                            sources=ds.sources or ("T_real",), shard_size=profile.shard_size, batch=profile.batch,
                            image_size=params.generate.image_size)
    shutil.copyfile("data/gap/downstream/downstream.json", report / "downstream.json")
    write_downstream_report(result, report / "downstream.md")


if __name__ == "__main__":
    run_script(main)
