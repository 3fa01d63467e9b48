"""Shards: independent, checksummed `.npz` files with a JSON sidecar each, and the tier manifest.

A shard is written atomically (temp file, fsync, rename) and then its sidecar, so a killed job
leaves at most the shard in flight missing; a rerun regenerates exactly the shards whose sidecar is
missing or whose checksum does not verify. Shards load with `allow_pickle=False`.

A reader trusts the manifest, not a shard's own sidecar: a shard loads only when its bytes have the
manifest's sha256 and hold the manifest's range of sample indices, so a shard replaced by another
(with that one's sidecar) is an error, not a set with samples twice and others never.
"""

from __future__ import annotations

import hashlib
import io
import json
import logging
import re
from pathlib import Path
from typing import Any

import numpy as np

from trtm_bench.data import schema
from trtm_bench.errors import InputError
from trtm_bench.io import atomic_write_bytes, atomic_write_json


log = logging.getLogger(__name__)

MANIFEST = "manifest.json"
_SHARD_RE = re.compile(r"shard-(\d{5,})\.(npz|json)")
_SHA256_RE = re.compile(r"[0-9a-f]{64}")


class DataError(InputError):
    """A dataset file is missing, corrupt or not what the reader expects."""


def shard_name(index: int) -> str:
    return f"shard-{index:05d}.npz"


def shard_index(name: str) -> int | None:
    """The index of a shard or sidecar file name as `shard_name` writes it (`shard-00012.npz` or
    `.json`), None for any other name (`shard-final.npz`, `shard-1.npz`)."""
    m = _SHARD_RE.fullmatch(name)
    if m is None or shard_name(int(m.group(1))) != f"shard-{m.group(1)}.npz":
        return None
    return int(m.group(1))


def shard_files(root: Path, suffix: str = ".npz") -> tuple[dict[int, Path], list[Path]]:
    """The shard (or, with `suffix=".json"`, sidecar) files under `root` by index, and the other files
    that match `shard-*<suffix>` but are not a name the writer gives (left alone by the toolkit)."""
    found, strays = {}, []
    for path in sorted(root.glob(f"shard-*{suffix}")):
        index = shard_index(path.name)
        if index is None or not path.is_file():
            strays.append(path)
        else:
            found[index] = path
    return found, strays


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
    except (OSError, json.JSONDecodeError, UnicodeDecodeError):
        return None
    # A sidecar copied from another shard names that shard's file.
    if not isinstance(side, dict) or side.get("file") != path.name or side.get("sha256") != sha256_file(path):
        return None
    return side


def _range(first: int, count: int) -> str:
    return f"{first}-{first + count - 1}" if count else "none"


def read_shard(path: str | Path, expect_schema: int = schema.SCHEMA_VERSION,
               expect: dict[str, Any] | None = None) -> dict[str, np.ndarray]:
    """Load a verified shard's arrays; errors name the file, the field and what was expected.

    The shard must match its sidecar (checksum, file name, count, sample indices) and, given
    `expect` (the shard's entry of the manifest: file, index, count, first_sample, sha256), the
    manifest: its bytes have the manifest's sha256 and its samples are the manifest's range. The file
    is read and hashed once.
    """
    path = Path(path)
    if not path.exists():
        raise DataError(f"{path}: shard file missing")
    side_path = sidecar_path(path)
    if not side_path.exists():
        raise DataError(f"{side_path}: sidecar missing (expected the shard's JSON metadata)")
    try:
        side = json.loads(side_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise DataError(f"{side_path}: not valid JSON ({exc})") from exc
    if not isinstance(side, dict):
        raise DataError(f"{side_path}: expected a JSON object, got {type(side).__name__}")
    if side.get("schema_version") != expect_schema:
        raise DataError(f"{side_path}: schema_version {side.get('schema_version')!r}, expected {expect_schema}")
    data = path.read_bytes()
    digest = hashlib.sha256(data).hexdigest()
    if expect is not None and expect.get("sha256") != digest:
        raise DataError(f"{path}: field sha256 {digest[:12]}... does not match the manifest's "
                        f"{str(expect.get('sha256'))[:12]}... (the shard changed after the manifest was written)")
    if "file" in side and side["file"] != path.name:
        raise DataError(f"{side_path}: field file is {side['file']!r}, expected {path.name!r} "
                        "(the sidecar of another shard)")
    if side.get("sha256") != digest:
        raise DataError(f"{path}: sha256 {digest[:12]}... does not match the sidecar's {str(side.get('sha256'))[:12]}...")
    if expect is not None:
        for field in ("index", "first_sample", "count"):
            if side.get(field) != expect.get(field):
                raise DataError(f"{side_path}: field {field} is {side.get(field)!r}, expected the manifest's "
                                f"{expect.get(field)!r}")
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except Exception as exc:  # zipfile / numpy format errors
        raise DataError(f"{path}: not a readable .npz shard ({exc})") from exc
    missing = [k for k in schema.SHARD_ARRAYS if k not in arrays]
    if missing:
        raise DataError(f"{path}: missing arrays {missing}")
    n = len(arrays[schema.SEED])
    if arrays[schema.VERTICES].shape[0] != n or arrays[schema.VERTICES].ndim != 3 or arrays[schema.VERTICES].shape[2] != 3:
        raise DataError(f"{path}: field {schema.VERTICES} has shape {arrays[schema.VERTICES].shape}, expected [{n}, V, 3]")
    if "count" in side and side["count"] != n:
        raise DataError(f"{path}: field {schema.SEED} holds {n} samples, expected the sidecar's count "
                        f"{side['count']!r}")
    first = side.get("first_sample")
    if isinstance(first, int) and not isinstance(first, bool):
        held = arrays[schema.SAMPLE_INDEX]
        if held.shape != (n,) or not np.array_equal(held, np.arange(first, first + n)):
            shown = f"{int(held.min())}-{int(held.max())}" if held.ndim == 1 and len(held) else f"shape {held.shape}"
            raise DataError(f"{path}: field {schema.SAMPLE_INDEX} holds samples {shown}, expected {_range(first, n)}")
    return arrays


def _manifest_entry(path: Path, i: int, entry: Any, shard_size: int | None) -> dict[str, Any]:
    where = f"{path}: shards[{i}]"
    if not isinstance(entry, dict):
        raise DataError(f"{where}: expected an object, got {type(entry).__name__}")
    for field in ("index", "count", "first_sample"):
        value = entry.get(field)
        if not isinstance(value, int) or isinstance(value, bool) or value < 0:
            raise DataError(f"{where}: field {field} is {value!r}, expected an integer >= 0")
    index = entry["index"]
    if entry.get("file") != shard_name(index):
        raise DataError(f"{where}: field file is {entry.get('file')!r}, expected {shard_name(index)!r} "
                        f"(its index {index})")
    if not isinstance(entry.get("sha256"), str) or not _SHA256_RE.fullmatch(entry["sha256"]):
        raise DataError(f"{where}: field sha256 is {entry.get('sha256')!r}, expected 64 hex digits")
    if shard_size is not None:
        if entry["first_sample"] != index * shard_size:
            raise DataError(f"{where}: field first_sample is {entry['first_sample']}, expected {index * shard_size} "
                            f"(index {index} x shard_size {shard_size})")
        if entry["count"] > shard_size:
            raise DataError(f"{where}: field count is {entry['count']}, expected at most shard_size {shard_size}")
    return entry


def read_manifest(folder: str | Path) -> dict[str, Any]:
    """The checked `manifest.json` of a tier folder: schema version, tier, and shards that are each
    named by their index and hold disjoint ranges of sample indices; errors name the field."""
    path = Path(folder) / MANIFEST
    try:
        manifest = json.loads(path.read_text())
    except FileNotFoundError:
        raise DataError(f"{path}: manifest missing (expected a generated tier)") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise DataError(f"{path}: not valid JSON ({exc})") from exc
    if not isinstance(manifest, dict):
        raise DataError(f"{path}: expected a JSON object, got {type(manifest).__name__}")
    if manifest.get("schema_version") != schema.SCHEMA_VERSION:
        raise DataError(f"{path}: schema_version {manifest.get('schema_version')!r}, expected {schema.SCHEMA_VERSION}")
    for field in ("tier", "shards"):
        if field not in manifest:
            raise DataError(f"{path}: missing field {field!r}")
    if not isinstance(manifest["tier"], str):
        raise DataError(f"{path}: field tier is {manifest['tier']!r}, expected a tier name")
    if not isinstance(manifest["shards"], list):
        raise DataError(f"{path}: field shards: expected a list, got {type(manifest['shards']).__name__}")
    shard_size = manifest.get("shard_size")
    if shard_size is not None and (not isinstance(shard_size, int) or isinstance(shard_size, bool) or shard_size < 1):
        raise DataError(f"{path}: field shard_size is {shard_size!r}, expected an integer >= 1")
    entries = [_manifest_entry(path, i, e, shard_size) for i, e in enumerate(manifest["shards"])]
    seen: dict[str, int] = {}
    end, last = 0, None
    for i, entry in sorted(enumerate(entries), key=lambda ie: (ie[1]["first_sample"], ie[0])):
        if entry["file"] in seen:
            raise DataError(f"{path}: shards[{i}] field file {entry['file']!r} is listed twice "
                            f"(also shards[{seen[entry['file']]}])")
        seen[entry["file"]] = i
        if entry["count"] and entry["first_sample"] < end:
            raise DataError(f"{path}: shards[{i}] field first_sample: samples "
                            f"{_range(entry['first_sample'], entry['count'])} overlap those of {last}")
        if entry["count"]:
            end, last = entry["first_sample"] + entry["count"], entry["file"]
    if "samples" in manifest and manifest["samples"] != sum(e["count"] for e in entries):
        raise DataError(f"{path}: field samples is {manifest['samples']!r}, expected the shards' total "
                        f"{sum(e['count'] for e in entries)}")
    return manifest


def write_manifest(root: Path, meta: dict[str, Any]) -> dict[str, Any]:
    """Collect the verified sidecars under `root` into `manifest.json` (atomically). Files that match
    `shard-*.json` but are not a sidecar's name are left out (with a warning), never read."""
    shards = []
    sidecars, strays = shard_files(root, ".json")
    if strays:
        log.warning("%s: %s: not shard sidecar names (shard-NNNNN.json); left out of the manifest and left as they are",
                    root, ", ".join(p.name for p in strays))
    for index, side_path in sorted(sidecars.items()):
        side = verify_shard(side_path.with_suffix(".npz"))
        if side is not None and side.get("index") == index:
            shards.append({k: side.get(k) for k in ("index", "file", "count", "sha256", "first_sample",
                                                    "rejected_draws")})
    manifest = dict(meta)
    manifest.update({"schema_version": schema.SCHEMA_VERSION, "shards": shards,
                     "samples": int(sum(s["count"] for s in shards)),
                     "rejected_draws": int(sum(s["rejected_draws"] or 0 for s in shards))})
    atomic_write_json(root / MANIFEST, manifest)
    return manifest
