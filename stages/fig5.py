"""DVC stage `fig5`: reports/fig5.png and reports/fig5.csv from data/trials, and the headline metrics."""

from __future__ import annotations

import argparse
import json
import logging

from trtm_bench.io import atomic_write_json
from trtm_bench.report.fig5 import make_fig5


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--trials", default="data/trials")
    parser.add_argument("--out", default="reports/fig5.png")
    parser.add_argument("--csv", default="reports/fig5.csv")
    parser.add_argument("--metrics", default="reports/manip_metrics.json")
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    table = make_fig5(args.trials, args.out, args.csv)
    final = table[(table.panel == "a") | (table.step == table.step.max())]
    metrics = {f"{r.panel}/{r.target}/{r.method}": {"mean": round(float(r["mean"]), 3),
                                                  "ci_low": round(float(r.ci_low), 3),
                                                  "ci_high": round(float(r.ci_high), 3), "n": int(r.n)}
               for _, r in final.iterrows()}
    atomic_write_json(args.metrics, json.loads(json.dumps(metrics).replace("NaN", "null")))
    print(table.to_string(index=False))


if __name__ == "__main__":
    main()
