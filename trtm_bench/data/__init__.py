"""Datasets: sample schema, shards with manifests and checksums, generation and loaders."""

from __future__ import annotations

from trtm_bench.data.loaders import collate, load_dataset
from trtm_bench.data.release import load_trtm_release

__all__ = ["collate", "load_dataset", "load_trtm_release"]
