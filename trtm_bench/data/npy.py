"""A bounded, pickle-free reader of `.npy` files from outside the toolkit.

`numpy.load` trusts the header: a 64-byte file whose header claims a 100000 x 100000 array makes it
allocate tens of GiB before it finds the data missing, an empty file raises `EOFError`, and a `.npz`
under a `.npy` name comes back as an archive. `read_npy` reads the header alone first
(`numpy.lib.format.read_magic` / `read_array_header_1_0` / `_2_0`), checks the array's dimensions,
sides, element count and dtype against what the caller's format allows, checks that the file holds
exactly the bytes the header promises, and only then reads the data. Object dtypes (pickles) and
structured dtypes are always refused. Every refusal is a `DataError` naming the file and the field.
"""

from __future__ import annotations

import os
import tokenize
from pathlib import Path

import numpy as np
from numpy.lib import format as npy_format

from trtm_bench.data.checks import field_error, regular_file

# The header of a .npy array of a plain dtype is under 200 bytes; numpy's own default bound is 10000.
MAX_HEADER_BYTES = 10_000


_fail = field_error


def read_npy_header(path: str | Path) -> tuple[tuple[int, ...], np.dtype, bool, int]:
    """The header of a `.npy` file: (shape, dtype, fortran_order, data offset in bytes); reads no data.

    Raises `DataError` (naming the file) when the file is not a regular file, is empty, or its
    magic string or header is not a `.npy` header of version 1.0 or 2.0.
    """
    path = Path(path)
    size = regular_file(path, "a regular .npy file")
    if size == 0:
        raise _fail(path, "file", "a .npy array", "an empty file (0 bytes)")
    with open(path, "rb") as fh:
        try:
            version = npy_format.read_magic(fh)
        except (ValueError, EOFError, OSError) as exc:
            raise _fail(path, "magic", "a .npy file (magic string \\x93NUMPY)", str(exc)) from None
        if version not in ((1, 0), (2, 0)):
            raise _fail(path, "version", ".npy format version 1.0 or 2.0", f"{version[0]}.{version[1]}")
        reader = npy_format.read_array_header_1_0 if version == (1, 0) else npy_format.read_array_header_2_0
        try:
            shape, fortran_order, dtype = reader(fh, max_header_size=MAX_HEADER_BYTES)
        except (ValueError, SyntaxError, EOFError, OSError, TypeError, tokenize.TokenError) as exc:
            raise _fail(path, "header", "a .npy header {'descr', 'fortran_order', 'shape'}", str(exc)) from None
        offset = fh.tell()
    return tuple(int(s) for s in shape), np.dtype(dtype), bool(fortran_order), offset


def read_npy(path: str | Path, *, ndim: int, max_side: int, max_elements: int | None = None,
             kinds: str = "f", field_name: str = "array") -> np.ndarray:
    """A validated array from a `.npy` file, read only once its header passes.

    Args:
        path: the file.
        ndim: the number of dimensions the format expects.
        max_side: the largest length any dimension may have (each must also be >= 1).
        max_elements: the largest element count (default: no bound beyond `max_side ** ndim`).
        kinds: the accepted `numpy.dtype.kind` letters ("f" float, "i"/"u" integers, "b" bool).
        field_name: what the array is in the caller's format (named in errors).

    Returns:
        The array, in the file's dtype and shape (a writable copy).
    """
    path = Path(path)
    shape, dtype, fortran_order, offset = read_npy_header(path)
    if dtype.hasobject:
        raise _fail(path, f"{field_name}.dtype", "a numeric dtype (object arrays / pickles are refused)", str(dtype))
    if dtype.fields is not None or dtype.subdtype is not None:
        raise _fail(path, f"{field_name}.dtype", "a plain numeric dtype (no structured or sub-array dtype)", str(dtype))
    if dtype.kind not in kinds:
        raise _fail(path, f"{field_name}.dtype", f"a dtype of kind {' or '.join(kinds)}", str(dtype))
    if len(shape) != ndim:
        raise _fail(path, f"{field_name}.shape", f"a {ndim}-D array", shape)
    if any(s < 1 or s > max_side for s in shape):
        raise _fail(path, f"{field_name}.shape", f"every side in [1, {max_side}]", shape)
    count = int(np.prod(shape, dtype=np.int64))
    if max_elements is not None and count > max_elements:
        raise _fail(path, f"{field_name}.shape", f"at most {max_elements} elements", shape)
    nbytes = count * dtype.itemsize
    size = os.stat(path).st_size
    if size != offset + nbytes:
        raise _fail(path, f"{field_name}.data", f"{nbytes} data bytes after the header (shape {shape}, {dtype})",
                    f"{size - offset} bytes")
    with open(path, "rb") as fh:
        fh.seek(offset)
        data = fh.read(nbytes)
    if len(data) != nbytes:
        raise _fail(path, f"{field_name}.data", f"{nbytes} data bytes", f"{len(data)} bytes")
    return np.frombuffer(data, dtype=dtype).reshape(shape, order="F" if fortran_order else "C").copy()
