"""DVC stage `querying`: the querying lists of every target (`trtm_bench.manip.querying`)."""

from __future__ import annotations

import argparse
import json
import logging

from trtm_bench.manip.cli import main as trial_main
from trtm_bench.manip.cli import stage_params


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--params", default="params.yaml")
    parser.add_argument("--out", default="data/manip/querying.json")
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    p = stage_params(args.params)
    raise SystemExit(trial_main(["trial", "querying", "--out", args.out, "--template", p["template"],
                                 "--tolerance", str(p["tolerance"]), "--fling", json.dumps(p.get("fling") or {})]))


if __name__ == "__main__":
    main()
