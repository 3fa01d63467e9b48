"""DVC stage `evaluate@VARIANT`: one model variant's metrics on the Table 1 sources, as JSON."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

import yaml

from trtm_bench.eval.evaluate import evaluate
from trtm_bench.io import atomic_write_json


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--variant", required=True)
    parser.add_argument("--params", default="params.yaml")
    parser.add_argument("--out", default=None, help="default data/eval/VARIANT.json")
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    with open(args.params) as fh:
        params = yaml.safe_load(fh)
    try:
        base, ev = params["base"], params["evaluate"]
        profile = params["profiles"][base["profile"]]
        variant = ev["variants"][args.variant]
        checkpoint = params["train"]["checkpoint"]
    except (KeyError, TypeError) as exc:
        raise SystemExit(f"{args.params}: missing field {exc} (expected base.profile, profiles.<name>, "
                         f"evaluate.variants.{args.variant}, train.checkpoint)") from None
    # a profile may cap the samples per source (smoke runs); evaluate.limit otherwise
    limit = profile.get("eval_limit", ev.get("limit"))
    labels = ev.get("labels")
    if labels is not None and not Path(labels).exists():
        raise SystemExit(f"{args.params}: evaluate.labels: {labels} does not exist (import labels first, or null)")
    result = evaluate(checkpoint, args.variant, synthetic=ev.get("synthetic"), release=ev.get("release"),
                      labels=labels, test_rotations=8 if variant.get("test_aug", True) else 1,
                      image_size=ev.get("image_size"), synthetic_split=ev.get("synthetic_split", "test"),
                      release_split=ev.get("release_split", "test"), batch_size=int(ev.get("batch", 8)),
                      seed=int(base.get("seed", 0)), tune_steps=variant.get("tune_steps"), limit=limit)
    atomic_write_json(args.out or f"data/eval/{args.variant}.json", result)


if __name__ == "__main__":
    main()
