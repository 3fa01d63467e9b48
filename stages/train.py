"""DVC stage `train`: the reconstruction GNN at the profile chosen in params.yaml, into the run folder of
`train.checkpoint`."""

from __future__ import annotations

import logging
import shutil
from pathlib import Path

from trtm_bench.config import load_params
from trtm_bench.errors import run_script
from trtm_bench.model.configs import model_config
from trtm_bench.model.train import train, train_config_from_params


def main() -> None:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    params = load_params()
    out = params.train.run_dir
    train("data/synthetic", out, model_config(params.profile.model), train_config_from_params(params))
    Path("reports").mkdir(exist_ok=True)
    shutil.copyfile(out / "metrics.json", "reports/train_metrics.json")
    shutil.copyfile(out / "history.csv", "reports/train_history.csv")


if __name__ == "__main__":
    run_script(main)
