"""`trtm-bench publish` and `trtm-bench card`: the generated set as a Hugging Face dataset folder with a
Croissant description, and the dataset card of `data/`."""

from __future__ import annotations

import argparse


def cmd_publish(args: argparse.Namespace) -> int:
    from trtm_bench.data.publish import publish_dataset

    summary = publish_dataset(args.src, args.out, rows_per_file=args.rows_per_file,
                              rows_per_group=args.rows_per_group)
    n = sum(sum(c.values()) for c in summary["counts"].values())
    parquet = [f for f in summary["files"] if f.endswith(".parquet")]
    print(f"{args.out}: {n} samples of {', '.join(summary['counts'])} in {len(parquet)} Parquet files "
          "(README.md card, croissant.json)")
    return 0


def cmd_card(args: argparse.Namespace) -> int:
    from trtm_bench.data.card import write_card

    print(write_card(args.out))
    return 0


def _positive(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}")
    return value


def register(sub: argparse._SubParsersAction) -> None:
    """Add `publish` and `card` to the `trtm-bench` subcommands."""
    pub = sub.add_parser("publish", help="write a generated set as a Hugging Face dataset folder (Parquet, "
                                         "card, Croissant)")
    pub.add_argument("src", help="the generated set: a folder of tier folders (data/synthetic) or one tier folder")
    pub.add_argument("out", help="the folder to write: new, empty, or one publish wrote before (replaced whole)")
    pub.add_argument("--rows-per-file", type=_positive, default=2000,
                     help="at most this many samples in one Parquet file (default 2000)")
    pub.add_argument("--rows-per-group", type=_positive, default=100,
                     help="samples in one Parquet row group, what a streaming reader holds at a time (default 100)")
    pub.set_defaults(func=cmd_publish)

    card = sub.add_parser("card", help="write the dataset card of the generated shards (data/README.md)")
    card.add_argument("--out", default="data/README.md", help="where to write it (default data/README.md)")
    card.set_defaults(func=cmd_card)
