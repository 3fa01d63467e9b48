"""What every label module shares: the label error, one image's raw keypoints, and validated accessors
of parsed label files (each error names the file, the image and the field)."""

from __future__ import annotations

import json
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from trtm_bench.cloth.templates import KEYPOINT_NAMES
from trtm_bench.data.shards import DataError

N_KEYPOINTS = len(KEYPOINT_NAMES)

# Label files nest a few levels deep (COCO: document > annotations > annotation > keypoints; CVAT:
# annotations > image > skeleton > points). Far deeper nesting is refused before parsing: it serves
# no labels and exhausts recursive parsers.
MAX_NESTING = 32

_JSON_STRING = re.compile(r'"[^"\\]*(?:\\.[^"\\]*)*"')
_IMAGE_NAME = re.compile(r"^(\d{6})\.real_(color|depth|keypoint)\.(png|txt)$")


class LabelError(DataError):
    """A label file is malformed or disagrees with its images; names the file, the image and the field."""

    def __init__(self, file: str | Path, image: str | None, field: str | None, message: str) -> None:
        self.file, self.image, self.field, self.reason = str(file), image, field, message
        where = str(file)
        if image is not None:
            where += f": image {image}"
        if field is not None:
            where += f": {field}"
        super().__init__(f"{where}: {message}")


class LabelImportError(LabelError):
    """Some images of an import failed: `failures` holds one `LabelError` per bad image."""

    def __init__(self, file: str | Path, failures: Sequence[LabelError], n_images: int) -> None:
        self.failures = list(failures)
        lines = "\n  ".join(str(f) for f in self.failures)
        super().__init__(file, None, None, f"{len(self.failures)} of {n_images} labelled images failed, "
                                           f"nothing written:\n  {lines}")


@dataclass
class RawLabel:
    """One image's keypoints as a label file states them (before checking against the images).

    Args:
        image: the image's name in the label file (e.g. "000003.real_color.png").
        xy: `[9, 2]` float64 (x = col, y = row) px; nan where the file places no point.
        visible: `[9]` bool.
        size: (width, height) the file declares, or None.
        file: the file it came from (errors name it).
    """

    image: str
    xy: np.ndarray
    visible: np.ndarray
    size: tuple[int, int] | None
    file: str


def _number(value: Any, file: str, image: str | None, field_name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise LabelError(file, image, field_name, f"expected a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise LabelError(file, image, field_name, f"expected a finite number, got {value!r}")
    return value


def _int(value: Any, file: str, image: str | None, field_name: str) -> int:
    number = _number(value, file, image, field_name)
    if number != int(number):
        raise LabelError(file, image, field_name, f"expected an integer, got {value!r}")
    return int(number)


def _get(obj: Any, key: str, file: str, image: str | None, where: str, kind: type | tuple[type, ...]) -> Any:
    kinds = kind if isinstance(kind, tuple) else (kind,)
    if not isinstance(obj, dict):
        raise LabelError(file, image, where or "top level", f"expected an object, got {type(obj).__name__}")
    name = f"{where}.{key}" if where else key
    if key not in obj:
        raise LabelError(file, image, name, "missing")
    value = obj[key]
    if not isinstance(value, kinds) or (isinstance(value, bool) and bool not in kinds):
        raise LabelError(file, image, name, f"expected {' or '.join(k.__name__ for k in kinds)}, "
                                            f"got {type(value).__name__}")
    return value


def json_nesting(text: str) -> int:
    """Return the deepest nesting of arrays and objects in JSON text (strings skipped), without parsing it."""
    structure = np.frombuffer(_JSON_STRING.sub('""', text).encode("utf-8", "replace"), dtype=np.uint8)
    step = (np.isin(structure, (ord("["), ord("{"))).astype(np.int64)
            - np.isin(structure, (ord("]"), ord("}"))).astype(np.int64))
    return int(np.cumsum(step).max()) if len(step) else 0


def _load_json(path: Path) -> Any:
    if path.is_dir():
        raise LabelError(path, None, None, "is a folder, expected a JSON file")
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise LabelError(path, None, None, f"cannot read ({exc})") from exc
    except UnicodeDecodeError as exc:
        raise LabelError(path, None, None, f"not valid JSON ({exc})") from exc
    depth = json_nesting(text)
    if depth > MAX_NESTING:
        raise LabelError(path, None, "nesting", f"arrays/objects nested {depth} levels deep, expected at most "
                                                f"{MAX_NESTING}")
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise LabelError(path, None, None, f"not valid JSON ({exc})") from exc


def _name_index(names: Sequence[str], file: str, image: str | None, field_name: str) -> list[int]:
    """Template keypoint index of each external name; errors on unknown or repeated names."""
    lookup = {n: i for i, n in enumerate(KEYPOINT_NAMES)}
    out = []
    for j, name in enumerate(names):
        key = str(name).strip().lower()
        if key not in lookup:
            raise LabelError(file, image, f"{field_name}[{j}]",
                             f"unknown keypoint name {name!r}; expected one of {list(KEYPOINT_NAMES)} "
                             f"(or import by order)")
        if lookup[key] in out:
            raise LabelError(file, image, f"{field_name}[{j}]", f"keypoint {name!r} named twice")
        out.append(lookup[key])
    return out


def _empty() -> tuple[np.ndarray, np.ndarray]:
    return np.full((N_KEYPOINTS, 2), np.nan), np.zeros(N_KEYPOINTS, dtype=bool)


def _read_each(files: list[Path], read) -> tuple[list[RawLabel], list[LabelError]]:
    """Labels of every per-image file, and the errors of those that fail (no file stops the others)."""
    labels, failures = [], []
    for f in files:
        try:
            labels.append(read(f))
        except LabelError as exc:
            failures.append(exc)
    return labels, failures
