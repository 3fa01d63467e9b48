"""DVC stage `evaluate@VARIANT`: the train stage's model (`train.checkpoint`) evaluated as one variant of
`evaluate.variants` on the Table 1 sources, as JSON."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from trtm_bench.config import ParamsError, load_params
from trtm_bench.errors import run_script
from trtm_bench.eval.evaluate import evaluate
from trtm_bench.io import atomic_write_json


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--variant", required=True)
    parser.add_argument("--params", default="params.yaml")
    parser.add_argument("--out", default=None, help="default data/eval/VARIANT.json")
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    params = load_params(args.params)
    ev, variant = params.evaluate, params.variant(args.variant)
    if ev.labels is not None and not Path(ev.labels).exists():
        raise ParamsError(f"{args.params}: evaluate.labels: {ev.labels} does not exist (import labels first, or null)")
    result = evaluate(params.train.checkpoint, args.variant, synthetic=ev.synthetic, release=ev.release,
                      labels=ev.labels, test_rotations=8 if variant.test_aug else 1, image_size=ev.image_size,
                      synthetic_split=ev.synthetic_split, release_split=ev.release_split, batch_size=ev.batch,
                      seed=params.base.seed, tune_steps=variant.tune_steps, limit=params.eval_limit)
    atomic_write_json(args.out or f"data/eval/{args.variant}.json", result)


if __name__ == "__main__":
    run_script(main)
