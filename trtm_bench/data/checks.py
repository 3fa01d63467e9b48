"""Checks shared by the readers of files from outside: one error shape, one regular-file test."""

from __future__ import annotations

import os
import stat
from pathlib import Path
from typing import Any

from trtm_bench.data.shards import DataError


def field_error(path: Path | str, field_name: str, expected: str, got: Any = None) -> DataError:
    """`DataError("<path>: field '<field>': expected <expected>[, got <got>]")`."""
    tail = "" if got is None else f", got {got!r}"
    return DataError(f"{path}: field '{field_name}': expected {expected}{tail}")


def regular_file(path: Path | str, expected: str = "a regular file", max_bytes: int | None = None) -> int:
    """The size in bytes of `path`, a regular file of at most `max_bytes`; a missing path, a folder, a FIFO
    or a device is refused unread (`DataError` naming the file and field 'file')."""
    try:
        info = os.stat(path)
    except (OSError, ValueError):
        raise DataError(f"{path}: no such file") from None
    if not stat.S_ISREG(info.st_mode):
        raise field_error(path, "file", expected, "a folder" if stat.S_ISDIR(info.st_mode) else "a special file")
    if max_bytes is not None and info.st_size > max_bytes:
        raise field_error(path, "file", f"at most {max_bytes} bytes", f"{info.st_size} bytes")
    return int(info.st_size)
