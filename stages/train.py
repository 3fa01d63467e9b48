"""DVC stage `train`: the reconstruction GNN at the profile chosen in params.yaml."""

from __future__ import annotations

import logging
import shutil
from pathlib import Path

import yaml

from trtm_bench.bench.model import CONFIGS
from trtm_bench.model.train import TrainConfig, train


def main() -> None:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    with open("params.yaml") as fh:
        params = yaml.safe_load(fh)
    try:
        base, tr = params["base"], params["train"]
        profile = params["profiles"][base["profile"]]
        model_cfg = CONFIGS[profile["model"]]
    except (KeyError, TypeError) as exc:
        raise SystemExit(f"params.yaml: missing field {exc} (expected base.profile, profiles.<name>.model, train)")
    cfg = TrainConfig(epochs=int(profile["epochs"]), batch_size=int(profile["train_batch"]), lr=float(tr["lr"]),
                      lr_decay_every=int(tr["lr_decay_every"]), keypoint_weight=float(tr["keypoint_weight"]),
                      seed=int(base["seed"]), augment=bool(tr["augment"]), noise=tr.get("noise"))
    out = Path("data/models/reconstruction")
    train("data/synthetic", out, model_cfg, cfg)
    Path("reports").mkdir(exist_ok=True)
    shutil.copyfile(out / "metrics.json", "reports/train_metrics.json")
    shutil.copyfile(out / "history.csv", "reports/train_history.csv")


if __name__ == "__main__":
    main()
