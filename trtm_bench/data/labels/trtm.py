"""The authors' per-image text files `{:06d}.real_keypoint.txt`: read (a file or a folder of them) and write."""

from __future__ import annotations

import math
import re
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from trtm_bench.data.labels.common import _IMAGE_NAME, N_KEYPOINTS, LabelError, RawLabel, _empty, _read_each

_KEYPOINT_TXT = re.compile(r"^(\d{6})\.real_keypoint\.txt$")


def _trtm_file(path: Path) -> RawLabel:
    file = str(path)
    m = _KEYPOINT_TXT.match(path.name)
    if not m:
        raise LabelError(file, None, "file name", "expected {:06d}.real_keypoint.txt")
    name = f"{m.group(1)}.real_color.png"
    try:
        lines = [ln for ln in path.read_text(encoding="utf-8").splitlines() if ln.strip()]
    except (OSError, UnicodeDecodeError) as exc:
        raise LabelError(file, name, None, f"cannot read ({exc})") from exc
    if len(lines) != N_KEYPOINTS:
        raise LabelError(file, name, "rows", f"{len(lines)} rows, expected {N_KEYPOINTS} rows of 'u v visible'")
    xy, visible = _empty()
    for j, line in enumerate(lines):
        parts = line.replace(",", " ").split()
        if len(parts) != 3:
            raise LabelError(file, name, f"row {j + 1}", f"{len(parts)} values, expected 'u v visible'")
        try:
            u, v, vis = float(parts[0]), float(parts[1]), float(parts[2])
        except ValueError:
            raise LabelError(file, name, f"row {j + 1}", f"not numbers: {line.strip()!r}") from None
        if not (math.isfinite(u) and math.isfinite(v)):
            raise LabelError(file, name, f"row {j + 1}", f"non-finite coordinates {line.strip()!r}")
        if vis not in (0.0, 1.0):
            raise LabelError(file, name, f"row {j + 1} visible", f"expected 0 or 1, got {parts[2]!r}")
        if vis == 1.0:
            xy[j] = (u, v)
            visible[j] = True
    return RawLabel(name, xy, visible, None, file)


def read_trtm(path: str | Path) -> tuple[list[RawLabel], list[LabelError]]:
    """Return the labels of one `{:06d}.real_keypoint.txt` or of every such file in a folder (rows in order)."""
    path = Path(path)
    files = sorted(p for p in path.iterdir() if p.name.endswith(".real_keypoint.txt")) if path.is_dir() else [path]
    if not files:
        raise LabelError(path, None, None, "no {:06d}.real_keypoint.txt files in this folder")
    return _read_each(files, _trtm_file)


def write_trtm(folder: str | Path, labels: Iterable[RawLabel]) -> list[Path]:
    """Write the authors' `{:06d}.real_keypoint.txt` per image (atomically); hidden rows are `0 0 0`."""
    from trtm_bench.io import atomic_write_text

    out = []
    for label in labels:
        m = _IMAGE_NAME.match(Path(label.image).name)
        if not m:
            raise ValueError(f"{label.image}: expected a {{:06d}}.real_color.png name")
        rows = []
        for j in range(N_KEYPOINTS):
            if label.visible[j] and np.all(np.isfinite(label.xy[j])):
                rows.append(f"{float(label.xy[j, 0])!r} {float(label.xy[j, 1])!r} 1")
            else:
                rows.append("0 0 0")
        path = Path(folder) / f"{m.group(1)}.real_keypoint.txt"
        atomic_write_text(path, "\n".join(rows) + "\n")
        out.append(path)
    return out
