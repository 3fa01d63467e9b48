"""DVC stage `publish`: the generated set (data/synthetic) as a Hugging Face dataset folder with its
card and Croissant description (data/published; params `publish`)."""

from __future__ import annotations

import logging

from trtm_bench.config import load_params
from trtm_bench.data.publish import publish_dataset
from trtm_bench.errors import run_script


def main() -> None:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    pub = load_params().publish
    publish_dataset("data/synthetic", "data/published", rows_per_file=pub.rows_per_file,
                    rows_per_group=pub.rows_per_group)


if __name__ == "__main__":
    run_script(main)
