"""File helpers: atomic writes (a temp file in the same folder, then a rename), safe torch loads and
source fingerprints."""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from pathlib import Path
from typing import Any

from trtm_bench.errors import InputError


def hash_files(h: "hashlib._Hash", entries: list[Path], root: Path | None = None) -> "hashlib._Hash":
    """Feed `h` each file's path (relative to `root` if given, posix) and the sha256 of its bytes;
    a folder stands for its `*.py` files, sorted. Returns `h`."""
    for entry in entries:
        for f in sorted(entry.rglob("*.py")) if entry.is_dir() else [entry]:
            h.update((f.relative_to(root) if root is not None else f).as_posix().encode())
            h.update(hashlib.sha256(f.read_bytes()).digest())
    return h


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write `data` to `path` so a reader sees the old file or the whole new one, never a part."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_text(path: str | Path, text: str) -> None:
    atomic_write_bytes(path, text.encode())


def atomic_write_json(path: str | Path, obj: Any) -> None:
    atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=False) + "\n")


def save_torch(path: str | Path, payload: dict[str, Any]) -> None:
    """`torch.save` a dict of tensors and plain values atomically."""
    import io

    import torch

    buf = io.BytesIO()
    torch.save(payload, buf)
    atomic_write_bytes(path, buf.getvalue())


def load_torch(path: str | Path, kind: str, version: int) -> dict[str, Any]:
    """Load a file written by `save_torch` safely (`weights_only=True`) and check that its `kind` and
    `version` fields are the expected ones; errors name the file and the field."""
    import torch

    path = Path(path)
    try:
        ck = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise InputError(f"{path}: not a readable {kind} checkpoint ({exc})") from exc
    if not isinstance(ck, dict) or ck.get("kind") != kind or ck.get("version") != version:
        raise InputError(f"{path}: field kind/version: expected a {kind} checkpoint of version {version}")
    return ck
