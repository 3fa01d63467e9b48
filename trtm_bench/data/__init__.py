"""Datasets: sample schema, shards with manifests and checksums, generation and loaders."""

from __future__ import annotations

from trtm_bench.data.loaders import collate, load_dataset

__all__ = ["collate", "load_dataset"]
