"""DVC stage `report`: Tables 1 and 2 (markdown, CSV, LaTeX) from the evaluation results."""

from __future__ import annotations

import argparse

from trtm_bench.config import load_params
from trtm_bench.errors import run_script
from trtm_bench.report.tables import write_tables


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--params", default="params.yaml")
    parser.add_argument("--results", default="data/eval")
    parser.add_argument("--out", default="reports")
    args = parser.parse_args()
    params = load_params(args.params)
    write_tables(args.results, args.out, table1_variant=params.report.table1_variant, seed=params.base.seed)


if __name__ == "__main__":
    run_script(main)
