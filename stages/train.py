"""DVC stage `train`: the reconstruction GNN at the profile chosen in params.yaml."""

from __future__ import annotations

import logging
import shutil
from pathlib import Path

import yaml

from trtm_bench.model.configs import CONFIGS
from trtm_bench.model.train import train, train_config_from_params


def main() -> None:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    with open("params.yaml") as fh:
        params = yaml.safe_load(fh)
    try:
        profile = params["profiles"][params["base"]["profile"]]
        model_cfg = CONFIGS[profile["model"]]
        cfg = train_config_from_params(params)
    except (KeyError, TypeError, ValueError) as exc:
        raise SystemExit(f"params.yaml: missing or bad field {exc} (expected base.profile, "
                         "profiles.<name>.{model,epochs,train_batch}, train)") from None
    out = Path("data/models/reconstruction")
    train("data/synthetic", out, model_cfg, cfg)
    Path("reports").mkdir(exist_ok=True)
    shutil.copyfile(out / "metrics.json", "reports/train_metrics.json")
    shutil.copyfile(out / "history.csv", "reports/train_history.csv")


if __name__ == "__main__":
    main()
