"""DVC stage `ablation@VARIANT`: one Table 2 variant of the reconstruction model, prepared (trained,
fine-tuned or reused) and evaluated at the profile chosen in params.yaml."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

import yaml

from trtm_bench.model.configs import CONFIGS
from trtm_bench.io import atomic_write_json
from trtm_bench.eval.ablation import VARIANTS, run
from trtm_bench.model.train import train_config_from_params
from trtm_bench.model.tune import TuneConfig


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("variant", choices=sorted(VARIANTS))
    parser.add_argument("--params", default="params.yaml")
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    with open(args.params) as fh:
        params = yaml.safe_load(fh)
    try:
        base, ab, ev = params["base"], params["ablation"], params["evaluate"]
        profile = params["profiles"][base["profile"]]
        model_cfg = CONFIGS[profile["model"]]
        train_cfg = train_config_from_params(params)
        tune_cfg = TuneConfig(steps=int(profile["tune_steps"]), image_size=int(ab["tune_image_size"]),
                              seed=int(base["seed"]))
        tune_epochs = int(profile["tune_epochs"])
        limit = profile.get("eval_limit", ev.get("limit"))
        release, labels = ev.get("release"), ev.get("labels")
        if labels is not None and not Path(labels).exists():
            labels = None
    except (KeyError, TypeError, ValueError) as exc:
        raise SystemExit(f"{args.params}: missing or bad field {exc} (expected base.profile, profiles.<name>."
                         "{model,epochs,train_batch,tune_steps,tune_epochs}, train, evaluate, ablation.tune_image_size)") from None
    out = f"data/models/ablation/{args.variant}"
    record = run(args.variant, out, f"data/eval/{args.variant}.json", data="data/synthetic",
                 reference="data/models/reconstruction", model_cfg=model_cfg, train_cfg=train_cfg,
                 release=release, labels=labels, tune_cfg=tune_cfg, tune_epochs=tune_epochs,
                 eval_limit=None if limit is None else int(limit))
    # Every variant leaves its folder, also those evaluated with the reference model: what it used.
    atomic_write_json(f"{out}/variant.json", {"variant": record["ablation"], "checkpoint": record["checkpoint"]})


if __name__ == "__main__":
    main()
