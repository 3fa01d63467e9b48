"""`trtm-bench trial fig5`: Fig. 5 (PNG) and its table (CSV) from the trials' summaries."""

from __future__ import annotations

import argparse


def cmd_fig5(args: argparse.Namespace) -> int:
    from trtm_bench.report.fig5 import make_fig5

    table = make_fig5(args.trials, args.out, args.csv, base_table=args.base_table)
    print(table.to_string(index=False))
    return 0


def register(sub) -> None:
    """Add `fig5` to the `trial` verb (`manip.cli.register` adds `trial` first) of the `trtm-bench` subparsers."""
    from trtm_bench.manip.cli import trial_subcommands

    f5 = trial_subcommands(sub).add_parser("fig5", help="Fig. 5 from the trials' summaries")
    f5.add_argument("--trials", default="data/trials", help="folder of trial folders (default data/trials)")
    f5.add_argument("--out", default="reports/fig5.png", help="the figure, PNG (default reports/fig5.png)")
    f5.add_argument("--csv", default="reports/fig5.csv", help="the table behind it (default reports/fig5.csv)")
    f5.add_argument("--base-table", help="an earlier Fig. 5 CSV: its bars are kept where --trials has none of "
                                         "the same target and method")
    f5.set_defaults(func=cmd_fig5)
