"""File helpers: atomic writes (a temp file in the same folder, then a rename), safe torch loads and
source fingerprints."""

from __future__ import annotations

import hashlib
import json
import os
import re
import secrets
import time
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


# A temp file of an atomic write of NAME is `.NAME.XXXXXXXX.tmp` (8 characters of [a-z0-9_], as
# `tempfile.mkstemp` names them too); a write killed before its rename leaves one behind.
_TEMP_RANDOM = r"[a-z0-9_]{8}"


def _create_temp(path: Path) -> tuple[int, str]:
    # O_CREAT with 0o666, as open() creates a file: the umask (and a folder's default ACL) decide the
    # mode, where `tempfile.mkstemp` would give 0600 whatever the umask.
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0) | getattr(os, "O_CLOEXEC", 0)
    while True:
        tmp = path.parent / f".{path.name}.{secrets.token_hex(4)}.tmp"
        try:
            return os.open(tmp, flags, 0o666), str(tmp)
        except FileExistsError:
            continue


def _fsync_folder(folder: Path) -> None:
    # Makes the rename itself durable. Best effort: Windows cannot open a folder, and some file
    # systems refuse to fsync one.
    try:
        fd = os.open(folder, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write `data` to `path` so a reader sees the old file or the whole new one, never a part.

    The file gets the mode a plain `open(path, "wb")` of a new file would give (0666 less the umask);
    the data and then the folder entry are flushed to disk (fsync) before this returns."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = _create_temp(path)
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
    _fsync_folder(path.parent)


def atomic_temp_files(folder: str | Path, names: str, older_than_s: float = 0.0) -> list[Path]:
    """The temp files that atomic writes (`atomic_write_bytes`) of files in `folder` whose name fully
    matches the regular expression `names` left behind, last modified at least `older_than_s` seconds
    ago; sorted. A write that is still running has one too: remove only the temp files of writes no
    other process can be making."""
    pattern = re.compile(rf"\.(?:{names})\.{_TEMP_RANDOM}\.tmp")
    now = time.time()
    found = []
    for f in Path(folder).glob(".*.tmp"):
        if pattern.fullmatch(f.name) and f.is_file() and not f.is_symlink():
            try:
                if now - f.stat().st_mtime >= older_than_s:
                    found.append(f)
            except FileNotFoundError:  # its write finished meanwhile
                continue
    return sorted(found)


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
