"""Shards: independent, checksummed `.npz` files with a JSON sidecar each, and the tier manifest.

A shard is written atomically (temp file, fsync, rename) and then its sidecar, so a killed job
leaves at most the shard in flight missing; a rerun regenerates exactly the shards whose sidecar is
missing or whose checksum does not verify. Shards load with `allow_pickle=False`.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import numpy as np

from trtm_bench.data import schema
from trtm_bench.errors import InputError
from trtm_bench.io import atomic_write_bytes, atomic_write_json


class DataError(InputError):
    """A dataset file is missing, corrupt or not what the reader expects."""


def shard_name(index: int) -> str:
    return f"shard-{index:05d}.npz"


def sidecar_path(path: Path) -> Path:
    return path.with_suffix(".json")


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def write_shard(path: Path, arrays: dict[str, np.ndarray], meta: dict[str, Any]) -> dict[str, Any]:
    """Write one shard and its sidecar atomically; returns the sidecar's content."""
    import io

    missing = [k for k in schema.SHARD_ARRAYS if k not in arrays]
    if missing:
        raise ValueError(f"write_shard {path}: missing arrays {missing}")
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    data = buf.getvalue()
    atomic_write_bytes(path, data)
    side = dict(meta)
    side.update({"file": path.name, "sha256": hashlib.sha256(data).hexdigest(), "bytes": len(data),
                 "count": int(len(arrays[schema.SEED])), "schema_version": schema.SCHEMA_VERSION})
    atomic_write_json(sidecar_path(path), side)
    return side


def verify_shard(path: Path) -> dict[str, Any] | None:
    """The shard's sidecar if the shard exists and its checksum matches, else None."""
    side_path = sidecar_path(path)
    if not path.exists() or not side_path.exists():
        return None
    try:
        side = json.loads(side_path.read_text())
    except (OSError, json.JSONDecodeError):
        return None
    if side.get("sha256") != sha256_file(path):
        return None
    return side


def read_shard(path: str | Path, expect_schema: int = schema.SCHEMA_VERSION) -> dict[str, np.ndarray]:
    """Load a verified shard's arrays; errors name the file and what was expected."""
    path = Path(path)
    if not path.exists():
        raise DataError(f"{path}: shard file missing")
    side_path = sidecar_path(path)
    if not side_path.exists():
        raise DataError(f"{side_path}: sidecar missing (expected the shard's JSON metadata)")
    try:
        side = json.loads(side_path.read_text())
    except json.JSONDecodeError as exc:
        raise DataError(f"{side_path}: not valid JSON ({exc})") from exc
    if side.get("schema_version") != expect_schema:
        raise DataError(f"{side_path}: schema_version {side.get('schema_version')!r}, expected {expect_schema}")
    digest = sha256_file(path)
    if side.get("sha256") != digest:
        raise DataError(f"{path}: sha256 {digest[:12]}... does not match the sidecar's {str(side.get('sha256'))[:12]}...")
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except Exception as exc:  # zipfile / numpy format errors
        raise DataError(f"{path}: not a readable .npz shard ({exc})") from exc
    missing = [k for k in schema.SHARD_ARRAYS if k not in arrays]
    if missing:
        raise DataError(f"{path}: missing arrays {missing}")
    n = len(arrays[schema.SEED])
    if arrays[schema.VERTICES].shape[0] != n or arrays[schema.VERTICES].ndim != 3 or arrays[schema.VERTICES].shape[2] != 3:
        raise DataError(f"{path}: field {schema.VERTICES} has shape {arrays[schema.VERTICES].shape}, expected [{n}, V, 3]")
    return arrays


def write_manifest(root: Path, meta: dict[str, Any]) -> dict[str, Any]:
    """Collect the verified sidecars under `root` into `manifest.json` (atomically)."""
    shards = []
    for side_path in sorted(root.glob("shard-*.json")):
        side = verify_shard(side_path.with_suffix(".npz"))
        if side is not None:
            shards.append({k: side.get(k) for k in ("index", "file", "count", "sha256", "first_sample",
                                                    "rejected_draws")})
    manifest = dict(meta)
    manifest.update({"schema_version": schema.SCHEMA_VERSION, "shards": shards,
                     "samples": int(sum(s["count"] for s in shards)),
                     "rejected_draws": int(sum(s["rejected_draws"] or 0 for s in shards))})
    atomic_write_json(root / "manifest.json", manifest)
    return manifest
