"""DVC stage `look`: a PNG grid of a few generated samples per tier."""

from __future__ import annotations

from trtm_bench.report.dataset import sample_grid

if __name__ == "__main__":
    sample_grid("data/synthetic", "reports/dataset_samples.png")
