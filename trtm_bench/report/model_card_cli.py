"""`trtm-bench export-model`: a training checkpoint as a model folder (safetensors, config, model card)."""

from __future__ import annotations

import argparse


def cmd_export_model(args: argparse.Namespace) -> int:
    from trtm_bench.report.model_card import export_model

    out = export_model(args.checkpoint, args.out, evaluation=args.eval, dataset=args.dataset)
    print(f"{out}: model.safetensors, config.json, README.md"
          + (f" (evaluation {args.eval})" if args.eval else " (no evaluation attached)"))
    return 0


def register(sub) -> None:
    """Adds `export-model` to the `trtm-bench` subcommands (an argparse subparsers object)."""
    from trtm_bench.report.model_card import DEFAULT_DATASET

    ex = sub.add_parser("export-model", help="a training checkpoint as a model folder: model.safetensors, "
                                             "config.json and a Hugging Face model card (README.md)")
    ex.add_argument("checkpoint", metavar="CK", help="a training checkpoint (.pt) of `trtm-bench train`, e.g. "
                                                     "data/models/reconstruction/best.pt")
    ex.add_argument("out", metavar="OUT", help="the model folder to write: new, empty, or an earlier export "
                                               "(its files are replaced, anything else in it kept)")
    ex.add_argument("--eval", metavar="FILE", default=None,
                    help="an evaluation result of this checkpoint (`trtm-bench evaluate`, e.g. "
                         "data/eval/synthetic_trained.json) whose Table 1 numbers the card shows (default: none, "
                         "the card says no evaluation was attached)")
    ex.add_argument("--dataset", default=DEFAULT_DATASET,
                    help=f"the training data's name in the card's `datasets:` header (default {DEFAULT_DATASET})")
    ex.set_defaults(func=cmd_export_model)
