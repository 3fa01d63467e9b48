"""`trtm-bench evaluate`: the evaluation verb."""

from __future__ import annotations

import argparse
import logging

from trtm_bench.errors import InputError

log = logging.getLogger(__name__)


def cmd_evaluate(args: argparse.Namespace) -> int:
    from trtm_bench.eval.evaluate import evaluate
    from trtm_bench.io import atomic_write_json

    if args.synthetic is None and args.release is None:
        raise InputError("evaluate: give --synthetic DIR and/or --release DIR (nothing to evaluate on)")
    result = evaluate(args.checkpoint, args.variant, synthetic=args.synthetic, release=args.release,
                      labels=args.labels, test_rotations=1 if args.no_test_aug else 8,
                      image_size=args.image_size, synthetic_split=args.split, release_split=args.release_split,
                      batch_size=args.batch, sources=args.sources, seed=args.seed,
                      coordinate_mean=not args.xyz_sum, tune_steps=args.tune_optimise, limit=args.limit)
    atomic_write_json(args.out, result)
    for name, src in result["sources"].items():
        cells = ", ".join(f"{k} {v['mean']:.1f}" for k, v in src["metrics"].items() if v["mean"] is not None)
        print(f"{name}: {src['n_samples']} samples" + (f"; {cells}" if cells else f"; {src['missing'] or 'no values'}"))
    print(f"{args.out}: variant {args.variant}")
    return 0


def _sources(text: str) -> tuple[str, ...]:
    from trtm_bench.eval.evaluate import SOURCES

    names = tuple(v for v in text.split(",") if v)
    bad = [n for n in names if n not in SOURCES]
    if not names or bad:
        raise argparse.ArgumentTypeError(f"expected comma-separated names of {list(SOURCES)}, got {text!r}")
    return names


def register(sub) -> None:
    """Adds `evaluate` to the `trtm-bench` subcommands (an argparse subparsers object)."""
    ev = sub.add_parser("evaluate", help="metrics of a checkpoint on the Table 1 sources, as JSON")
    ev.add_argument("--checkpoint", required=True, help="a best.pt of `trtm-bench train`, or a model folder of "
                    "`trtm-bench export-model` (or its model.safetensors)")
    ev.add_argument("--variant", required=True, help="model variant name (a Table 2 row, e.g. synthetic_trained)")
    ev.add_argument("--out", required=True, help="the result JSON")
    ev.add_argument("--synthetic", help="a generated data folder (T_simu: its --split split)")
    ev.add_argument("--release", help="the TRTM release root (T_blender and the real cloths)")
    ev.add_argument("--labels", help="keypoint labels of the real images (<cloth>/real/<split>/{:06d}.keypoints.json)")
    ev.add_argument("--no-test-aug", action="store_true", help="no 8-rotation test-time selection")
    ev.add_argument("--split", default="test", help="split of the synthetic data (default test)")
    ev.add_argument("--release-split", default="test", help="split folder of the release (default test)")
    ev.add_argument("--sources", type=_sources, default=None, help="comma-separated columns (default all)")
    ev.add_argument("--image-size", type=int, default=None, help="release images at this size (default native)")
    ev.add_argument("--batch", type=int, default=8, help="images through the network together (default: 8)")
    ev.add_argument("--seed", type=int, default=0, help="bootstrap seed")
    ev.add_argument("--xyz-sum", action="store_true",
                    help="position errors as Eq. 9 reads, |dx| + |dy| + |dz| per point (3x the default, which "
                         "averages over x, y, z too as the authors' code computes the paper's numbers)")
    ev.add_argument("--limit", type=int, default=None, help="only the first N samples of each source (quick runs)")
    ev.add_argument("--tune-optimise", type=int, default=None, metavar="STEPS",
                    help="refine each prediction by STEPS of test-time optimisation on its pixel-wise losses")
    ev.set_defaults(func=cmd_evaluate)
