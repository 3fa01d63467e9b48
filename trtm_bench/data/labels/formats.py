"""The label formats by name: `FORMATS`, and `read_labels`, which reads a label file in any of them."""

from __future__ import annotations

from pathlib import Path

from trtm_bench.data.labels.coco import read_coco
from trtm_bench.data.labels.common import LabelError, RawLabel
from trtm_bench.data.labels.cvat import read_cvat
from trtm_bench.data.labels.labelme import read_labelme
from trtm_bench.data.labels.trtm import read_trtm

FORMATS = ("coco", "labelme", "cvat", "trtm")
_READERS = {"coco": read_coco, "labelme": read_labelme, "cvat": read_cvat, "trtm": read_trtm}


def read_labels(path: str | Path, fmt: str, by_order: bool = False) -> tuple[list[RawLabel], list[LabelError]]:
    """Return the labels of a label file (or folder) in `fmt` and the per-image errors found reading it."""
    if fmt not in _READERS:
        raise LabelError(path, None, "format", f"expected one of {FORMATS}, got {fmt!r}")
    path = Path(path)
    if not path.exists():
        raise LabelError(path, None, None, "no such file or folder")
    if fmt == "trtm":
        return read_trtm(path)
    return _READERS[fmt](path, by_order=by_order)
