"""DVC stage `querying`: the querying lists of every target (`trtm_bench.manip.querying`)."""

from __future__ import annotations

import argparse
import logging

from trtm_bench.errors import run_command
from trtm_bench.manip.params import stage_params
from trtm_bench.manip.pipeline import make_querying, querying_lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--params", default="params.yaml")
    parser.add_argument("--out", default="data/manip/querying.json")
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    p = stage_params(args.params)

    def make(_: argparse.Namespace) -> None:
        groups = (p.get("querying_groups") or {}).get(p["profile"])
        lists = make_querying(args.out, template=p["template"], tolerance=float(p["tolerance"]),
                              fling=dict(p.get("fling") or {}), groups=[int(g) for g in groups] if groups else None)
        for line in querying_lines(lists):
            print(line)

    # bad input ends the stage as it ends `trtm-bench trial querying`: an `error:` line, exit code 2
    raise SystemExit(run_command(make, args))


if __name__ == "__main__":
    main()
