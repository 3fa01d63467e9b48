"""`trtm-bench report tables`: Tables 1 and 2 from evaluation results."""

from __future__ import annotations

import argparse


def cmd_report_tables(args: argparse.Namespace) -> int:
    from trtm_bench.report.tables import write_tables

    paths = write_tables(args.results, args.out, table1_variant=args.table1_variant, seed=args.seed)
    for p in paths:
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
