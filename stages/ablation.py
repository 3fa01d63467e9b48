"""DVC stage `ablation@VARIANT`: one Table 2 variant of the reconstruction model, prepared (trained,
fine-tuned or reused) and evaluated at the profile chosen in params.yaml."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from trtm_bench.config import load_params
from trtm_bench.errors import run_script
from trtm_bench.eval.ablation import VARIANTS, run
from trtm_bench.io import atomic_write_json
from trtm_bench.model.configs import model_config
from trtm_bench.model.train import train_config_from_params
from trtm_bench.model.tune import TuneConfig


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("variant", choices=sorted(VARIANTS))
    parser.add_argument("--params", default="params.yaml")
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    params = load_params(args.params)
    profile, ev = params.profile, params.evaluate
    tune_cfg = TuneConfig(steps=profile.tune_steps, image_size=params.ablation.tune_image_size, seed=params.base.seed)
    labels = ev.labels if ev.labels is not None and Path(ev.labels).exists() else None
    out = f"data/models/ablation/{args.variant}"
    record = run(args.variant, out, f"data/eval/{args.variant}.json", data="data/synthetic",
                 reference=str(params.train.run_dir), model_cfg=model_config(profile.model),
                 train_cfg=train_config_from_params(params), release=ev.release, labels=labels, tune_cfg=tune_cfg,
                 tune_epochs=profile.tune_epochs, eval_limit=params.eval_limit)
    # Every variant leaves its folder, also those evaluated with the reference model: what it used.
    atomic_write_json(f"{out}/variant.json", {"variant": record["ablation"], "checkpoint": record["checkpoint"]})


if __name__ == "__main__":
    run_script(main)
