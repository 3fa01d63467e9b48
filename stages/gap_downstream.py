"""DVC stage `gap_downstream`: the downstream gain of the gap stage's fitted extension
(`trtm_bench.gap.downstream`): the reference reconstruction model fine-tuned on data of the original
and of the extended simulator, both scored on the measured images by label-free pixel losses.

Reads `gap.downstream` (per-profile `counts` and `epochs`, `sources`), `gap.out` (where
extension.yaml is), `evaluate.release`, `generate.image_size` and the training settings of the
active profile. Writes data/gap/downstream/ and reports/gap/downstream.{json,md}.
"""

from __future__ import annotations

import argparse
import logging
import shutil
from pathlib import Path

import yaml

from trtm_bench.model.configs import CONFIGS
from trtm_bench.gap.downstream import run_downstream, write_downstream_report
from trtm_bench.model.train import train_config_from_params


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--params", default="params.yaml")
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    with open(args.params) as fh:
        params = yaml.safe_load(fh)
    try:
        name = params["base"]["profile"]
        profile = params["profiles"][name]
        gap, ds = params["gap"], params["gap"]["downstream"]
        count, epochs = int(ds["counts"][name]), int(ds["epochs"][name])
        sources = tuple(ds.get("sources") or ("T_real",))
        model_cfg = CONFIGS[profile["model"]]
        train_cfg = train_config_from_params(params)
        release = params["evaluate"]["release"]
        image_size = int(params["generate"].get("image_size", 224))
    except (KeyError, TypeError, ValueError) as exc:
        raise SystemExit(f"{args.params}: missing or bad field {exc} (expected gap.downstream.{{counts,epochs}}."
                         "<profile>, gap.out, evaluate.release, profiles.<name>.model, train)") from None
    report = Path(gap.get("out", "reports/gap"))
    result = run_downstream(report / "extension.yaml", "data/models/reconstruction/best.pt", release,
                            "data/gap/downstream", count=count, epochs=epochs, model_cfg=model_cfg,
                            train_cfg=train_cfg, sources=sources, shard_size=int(profile["shard_size"]),
                            batch=int(profile["batch"]), image_size=image_size)
    shutil.copyfile("data/gap/downstream/downstream.json", report / "downstream.json")
    write_downstream_report(result, report / "downstream.md")


if __name__ == "__main__":
    main()
