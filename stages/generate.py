"""DVC stage `generate@TIER`: simulate one tier at the profile chosen in params.yaml."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from trtm_bench.cloth.tiers import tier_ranges
from trtm_bench.config import ParamsError, load_params
from trtm_bench.data.generate import generate_tier
from trtm_bench.errors import run_script
from trtm_bench.gap.extend import generation_model


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--tier", required=True)
    parser.add_argument("--params", default="params.yaml")
    parser.add_argument("--out", default=None, help="default data/synthetic/TIER")
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    params = load_params(args.params)
    gen, profile = params.generate, params.profile
    try:
        model = generation_model(gen.cloth_params, gen.extension, gen.cloth_model)
        ranges = tier_ranges(gen.tier_ranges or "paper")  # unset: the ranges of every set before calibration
    except (OSError, ValueError) as exc:
        raise ParamsError(f"{args.params}: generate.cloth_params / extension / cloth_model / tier_ranges: "
                          f"{exc}") from None
    generate_tier(args.tier, profile.count, Path(args.out or f"data/synthetic/{args.tier}"), seed=params.base.seed,
                  shard_size=profile.shard_size, batch=profile.batch, template=gen.template, **model,
                  device=gen.device, image_size=gen.image_size, ranges=ranges)


if __name__ == "__main__":
    run_script(main)
