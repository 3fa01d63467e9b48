"""Benchmarks: this toolkit side by side with its peers, as ratios measured in one run."""
