"""DVC stage `report`: Tables 1 and 2 (markdown, CSV, LaTeX) from the evaluation results."""

from __future__ import annotations

import argparse

import yaml

from trtm_bench.report.tables import write_tables


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--params", default="params.yaml")
    parser.add_argument("--results", default="data/eval")
    parser.add_argument("--out", default="reports")
    args = parser.parse_args()
    with open(args.params) as fh:
        params = yaml.safe_load(fh)
    try:
        base, rep = params["base"], params.get("report") or {}
    except (KeyError, TypeError) as exc:
        raise SystemExit(f"{args.params}: missing field {exc} (expected base)") from None
    write_tables(args.results, args.out, table1_variant=rep.get("table1_variant", "synthetic_trained"),
                 seed=int(base.get("seed", 0)))


if __name__ == "__main__":
    main()
