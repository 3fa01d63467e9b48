"""PyTorch datasets over this toolkit's shards (the layout of `data/README.md`)."""

from __future__ import annotations

import hashlib
from collections import OrderedDict
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from trtm_bench.data import schema
from trtm_bench.data.shards import DataError, read_manifest, read_shard, sha256_file

SPLITS = ("train", "val", "test", "all")
# The default assignment of samples to splits: train and val fractions (the rest is test), and the seed.
SPLIT_FRACTIONS = (0.90, 0.05)
SPLIT_SEED = 0


def split_of(sample_index: int, seed: int = SPLIT_SEED, fractions: tuple[float, float] = SPLIT_FRACTIONS) -> str:
    """A sample's split ("train", "val" or "test"), from a hash of its index within its tier: stable
    when the set grows."""
    u = np.random.default_rng([seed, sample_index]).random()
    return "train" if u < fractions[0] else ("val" if u < fractions[0] + fractions[1] else "test")


class ShardDataset(Dataset):
    """Samples of one or more tiers, read shard by shard (never the whole set at once).

    Random access loads the shard holding the sample and keeps the `cache_shards` most recently used
    shards in memory (None: every shard it has read); a loader that visits samples in shard order
    reads each shard once. Shuffled training either caches every shard (when the set fits in
    memory) or visits the shards a window at a time (`model.train._global_batches`).

    Args:
        root: a tier folder (with `manifest.json`) or a folder of tier folders.
        split: "train", "val", "test" or "all"; samples are assigned by a seeded hash of their index
            within the tier, 90/5/5 by default.
        tiers: which tier folders to read under a root of several (default: all found).
    """

    def __init__(self, root: str | Path, split: str = "all", tiers: tuple[str, ...] | None = None,
                 split_fractions: tuple[float, float] = SPLIT_FRACTIONS, split_seed: int = SPLIT_SEED,
                 cache_shards: int | None = 2) -> None:
        if split not in SPLITS:
            raise ValueError(f"split: expected one of {SPLITS}, got {split!r}")
        root = Path(root)
        if (root / "manifest.json").exists():
            tier_dirs = [root]
        else:
            tier_dirs = sorted(p.parent for p in root.glob("*/manifest.json"))
            if tiers is not None:
                tier_dirs = [d for d in tier_dirs if d.name in tiers]
        if not tier_dirs:
            raise DataError(f"{root}: no manifest.json here or in a sub-folder (expected a generated tier)")
        self.tier_dirs = tier_dirs
        self.cache_shards = cache_shards
        self._cache: OrderedDict[Path, dict[str, np.ndarray]] = OrderedDict()
        self._index: list[tuple[Path, int, str]] = []  # (shard path, row, tier)
        # The manifests as read once here: every shard is checked against its entry when it is read.
        self._manifests = [(d, read_manifest(d)) for d in tier_dirs]
        self._expected: dict[Path, dict[str, Any]] = {}
        self._verified: set[Path] = set()  # shards whose bytes were found to have the manifest's sha256
        for d, manifest in self._manifests:
            for shard in manifest["shards"]:
                self._expected[d / shard["file"]] = shard
                for r in range(shard["count"]):
                    sample = shard["first_sample"] + r
                    if split == "all" or split_of(sample, split_seed, split_fractions) == split:
                        self._index.append((d / shard["file"], r, manifest["tier"]))

    def fingerprint(self) -> str:
        """sha256 over the shards this dataset reads (tier, file and checksum of each, in order), each
        checksum checked against the shard's bytes: equal fingerprints, equal samples.

        A shard that no longer has the manifest's checksum raises DataError (and a shard that changes
        later fails when it is read), so a run resuming on a fingerprint reads the data it was made
        on. With `cache_shards=None` the shards of this split are loaded (and kept) here, so each is
        read and hashed once; others are hashed without decoding.
        """
        served = {path for path, _, _ in self._index}
        h = hashlib.sha256()
        for d, manifest in self._manifests:
            for shard in manifest["shards"]:
                path = d / shard["file"]
                if path not in self._verified:
                    if self.cache_shards is None and path in served:
                        self._shard(path)
                    else:
                        self._check_checksum(path)
                h.update(f"{manifest['tier']}/{shard['file']}:{shard['sha256']};".encode())
        return h.hexdigest()

    def _check_checksum(self, path: Path) -> None:
        if not path.is_file():
            raise DataError(f"{path}: shard file missing (listed in {path.parent / 'manifest.json'})")
        digest, expected = sha256_file(path), self._expected[path]["sha256"]
        if digest != expected:
            raise DataError(f"{path}: field sha256 {digest[:12]}... does not match the manifest's {expected[:12]}... "
                            "(the shard changed after the manifest was written)")
        self._verified.add(path)

    def __len__(self) -> int:
        return len(self._index)

    def shard_ids(self) -> np.ndarray:
        """Which shard (an index into the distinct shard files, in order) holds each sample: `[N]` int64."""
        ids: dict[Path, int] = {}
        return np.array([ids.setdefault(path, len(ids)) for path, _, _ in self._index], dtype=np.int64)

    def memory_bytes(self) -> int:
        """Bytes the decoded arrays of all this dataset's samples take in memory (from one shard)."""
        if not self._index:
            return 0
        arrays = self._shard(self._index[0][0])
        rows = max(len(arrays[schema.VERTICES]), 1)
        per_sample = sum(a.nbytes for a in arrays.values() if a.ndim and a.shape[0] == rows) / rows
        return int(per_sample * len(self._index))

    def _shard(self, path: Path) -> dict[str, np.ndarray]:
        if path in self._cache:
            self._cache.move_to_end(path)
            return self._cache[path]
        arrays = read_shard(path, expect=self._expected[path])
        self._verified.add(path)
        self._cache[path] = arrays
        while self.cache_shards is not None and len(self._cache) > self.cache_shards:
            self._cache.popitem(last=False)
        return arrays

    def __getitem__(self, i: int) -> dict[str, Any]:
        path, row, tier = self._index[i]
        a = self._shard(path)
        vertices = np.ascontiguousarray(a[schema.VERTICES][row])
        visible = np.ascontiguousarray(a[schema.VISIBLE][row])
        kp = a[schema.KEYPOINTS]
        return {
            schema.VERTICES: torch.from_numpy(vertices),
            schema.VISIBLE: torch.from_numpy(visible),
            schema.KEYPOINTS: torch.from_numpy(kp),
            schema.KEYPOINTS_XYZ: torch.from_numpy(vertices[kp]),
            schema.KEYPOINTS_VISIBLE: torch.from_numpy(visible[kp]),
            schema.HEIGHT: torch.from_numpy(a[schema.HEIGHT][row].astype(np.float32)),
            schema.DEPTH_U8: torch.from_numpy(np.ascontiguousarray(a[schema.DEPTH_U8][row])),
            schema.SILHOUETTE: torch.from_numpy(np.ascontiguousarray(a[schema.SILHOUETTE][row])),
            schema.CAMERA: torch.from_numpy(np.ascontiguousarray(a[schema.CAMERA][row])),
            schema.SEED: int(a[schema.SEED][row]),
            schema.SAMPLE_INDEX: int(a[schema.SAMPLE_INDEX][row]),
            "tier": tier,
            schema.ACTIONS: str(a[schema.ACTIONS][row]),
        }


def collate(samples: list[dict[str, Any]]) -> dict[str, Any]:
    """Stack tensors along a new batch dimension; keep other fields as lists."""
    out: dict[str, Any] = {}
    for key in samples[0]:
        values = [s[key] for s in samples]
        out[key] = torch.stack(values) if isinstance(values[0], torch.Tensor) else values
    return out


def load_dataset(path: str | Path, split: str = "all", **kwargs: Any) -> ShardDataset:
    """The samples under `path` as a PyTorch Dataset of dicts with the keys of `data/schema.py`."""
    return ShardDataset(path, split=split, **kwargs)
