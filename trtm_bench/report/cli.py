"""`trtm-bench report tables`: Tables 1 and 2 from evaluation results; `report compare`: two evaluations."""

from __future__ import annotations

import argparse


def cmd_report_tables(args: argparse.Namespace) -> int:
    from trtm_bench.report.tables import write_tables

    paths = write_tables(args.results, args.out, table1_variant=args.table1_variant, seed=args.seed)
    for p in paths:
        print(p)
    return 0


def cmd_report_compare(args: argparse.Namespace) -> int:
    from trtm_bench.report.compare import write_comparison

    for p in write_comparison(args.before, args.after, args.out, labels=(args.before_label, args.after_label),
                              n_resamples=args.resamples, seed=args.seed):
        print(p)
    return 0


def register(sub) -> None:
    """Adds `report tables` to the `trtm-bench` subcommands (an argparse subparsers object)."""
    rep = sub.add_parser("report", help="regenerated tables and figures")
    rep_sub = rep.add_subparsers(dest="report_command", required=True)
    tab = rep_sub.add_parser("tables", help="Tables 1 and 2 (md, csv, tex) from evaluation JSONs")
    tab.add_argument("--results", required=True, help="folder of evaluation results (*.json, one per variant)")
    tab.add_argument("--out", default="reports", help="output folder (default reports/)")
    tab.add_argument("--table1-variant", default="synthetic_trained", help="the variant Table 1 shows")
    tab.add_argument("--seed", type=int, default=0, help="bootstrap seed of the paired differences")
    tab.set_defaults(func=cmd_report_tables)
    cmp_ = rep_sub.add_parser("compare", help="two evaluations of the same sources: means and differences with "
                              "bootstrap intervals (paired on the same images)",
                              epilog="example: trtm-bench report compare reports/cpu/eval/synthetic_trained.json "
                                     "data/eval/synthetic_trained.json --out reports/cpu/calibrated/compare")
    cmp_.add_argument("before", help="evaluation JSON of `trtm-bench evaluate` (the reference)")
    cmp_.add_argument("after", help="evaluation JSON compared with it (difference = after - before)")
    cmp_.add_argument("--out", required=True, help="output path without suffix: OUT.md and OUT.json are written")
    cmp_.add_argument("--before-label", default="before", help="name of the first evaluation in the table "
                      "(default: before)")
    cmp_.add_argument("--after-label", default="after", help="name of the second (default: after)")
    cmp_.add_argument("--resamples", type=int, default=2000, help="bootstrap resamples (default: 2000)")
    cmp_.add_argument("--seed", type=int, default=0, help="bootstrap seed (default: 0)")
    cmp_.set_defaults(func=cmd_report_compare)
