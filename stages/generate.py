"""DVC stage `generate@TIER`: simulate one tier at the profile chosen in params.yaml."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

import yaml

from trtm_bench.cloth.tiers import tier_ranges
from trtm_bench.data.generate import generate_tier
from trtm_bench.gap.extend import generation_model


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--tier", required=True)
    parser.add_argument("--params", default="params.yaml")
    parser.add_argument("--out", default=None, help="default data/synthetic/TIER")
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    with open(args.params) as fh:
        params = yaml.safe_load(fh)
    try:
        base, gen = params["base"], params["generate"]
        profile = params["profiles"][base["profile"]]
    except (KeyError, TypeError) as exc:
        raise SystemExit(f"{args.params}: missing field {exc} (expected base.profile, profiles.<name>, generate)")
    try:
        model = generation_model(gen.get("cloth_params"), gen.get("extension"), gen.get("cloth_model"))
        ranges = tier_ranges(gen.get("tier_ranges") or "paper")  # unset: the ranges of every set before calibration
    except (OSError, ValueError) as exc:
        raise SystemExit(f"{args.params}: generate.cloth_params / extension / cloth_model / tier_ranges: {exc}") from None
    generate_tier(args.tier, int(profile["count"]), Path(args.out or f"data/synthetic/{args.tier}"),
                  seed=int(base["seed"]), shard_size=int(profile["shard_size"]), batch=int(profile["batch"]),
                  template=gen.get("template", "template_square"), **model, device=gen.get("device", "cpu"),
                  image_size=int(gen.get("image_size", 224)), ranges=ranges)


if __name__ == "__main__":
    main()
