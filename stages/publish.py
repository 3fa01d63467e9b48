"""DVC stage `publish`: the generated set (data/synthetic) as a Hugging Face dataset folder with its
card and Croissant description (data/published; params `publish`)."""

from __future__ import annotations

import logging

import yaml

from trtm_bench.data.publish import publish_dataset

if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    with open("params.yaml") as fh:
        params = (yaml.safe_load(fh) or {}).get("publish") or {}
    publish_dataset("data/synthetic", "data/published", rows_per_file=int(params.get("rows_per_file", 2000)),
                    rows_per_group=int(params.get("rows_per_group", 100)))
