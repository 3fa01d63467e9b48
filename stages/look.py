"""DVC stage `look`: a PNG grid of a few generated samples per tier, and the cloths' shape statistics
beside the authors' Blender samples (params `evaluate.release`; left out, and said so, where missing)."""

from __future__ import annotations

import yaml

from trtm_bench.report.dataset import sample_grid, write_statistics

if __name__ == "__main__":
    with open("params.yaml") as fh:
        params = yaml.safe_load(fh) or {}
    release = (params.get("evaluate") or {}).get("release")
    sample_grid("data/synthetic", "reports/dataset_samples.png")
    write_statistics("data/synthetic", "reports/dataset_stats.json", "reports/dataset_stats.md", release=release)
