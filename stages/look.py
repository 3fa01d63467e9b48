"""DVC stage `look`: a PNG grid of a few generated samples per tier, and the cloths' shape statistics
beside the authors' Blender samples (params `evaluate.release`; left out, and said so, where missing)."""

from __future__ import annotations

from trtm_bench.config import load_params
from trtm_bench.errors import run_script
from trtm_bench.report.dataset import sample_grid, write_statistics


def main() -> None:
    release = load_params().evaluate.release
    sample_grid("data/synthetic", "reports/dataset_samples.png")
    write_statistics("data/synthetic", "reports/dataset_stats.json", "reports/dataset_stats.md", release=release)


if __name__ == "__main__":
    run_script(main)
