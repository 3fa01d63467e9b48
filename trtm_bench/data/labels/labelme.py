"""LabelMe JSON, one file per image: read (a file or a folder of them) and write."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import numpy as np

from trtm_bench.cloth.templates import KEYPOINT_NAMES
from trtm_bench.data.labels.common import (
    N_KEYPOINTS,
    LabelError,
    RawLabel,
    _empty,
    _get,
    _int,
    _load_json,
    _name_index,
    _number,
    _read_each,
)
from trtm_bench.io import atomic_write_json


def _labelme_file(path: Path, by_order: bool) -> RawLabel:
    file = str(path)
    doc = _load_json(path)
    name = _get(doc, "imagePath", file, None, "", str)
    name = Path(name.replace("\\", "/")).name
    width = _int(_get(doc, "imageWidth", file, name, "", (int, float)), file, name, "imageWidth")
    height = _int(_get(doc, "imageHeight", file, name, "", (int, float)), file, name, "imageHeight")
    shapes = _get(doc, "shapes", file, name, "", list)
    flags = doc.get("flags") or {}
    if not isinstance(flags, dict):
        raise LabelError(file, name, "flags", f"expected an object, got {type(flags).__name__}")
    points = []
    for k, shape in enumerate(shapes):
        stype = shape.get("shape_type", "point") if isinstance(shape, dict) else None
        if stype is None:
            raise LabelError(file, name, f"shapes[{k}]", "expected an object")
        if stype != "point":
            continue  # polygons etc. of other annotations are not keypoints
        label = _get(shape, "label", file, name, f"shapes[{k}]", str)
        pts = _get(shape, "points", file, name, f"shapes[{k}]", list)
        if len(pts) != 1 or not isinstance(pts[0], list) or len(pts[0]) != 2:
            raise LabelError(file, name, f"shapes[{k}].points", "a point shape needs exactly one [x, y]")
        x = _number(pts[0][0], file, name, f"shapes[{k}].points[0][0]")
        y = _number(pts[0][1], file, name, f"shapes[{k}].points[0][1]")
        sflags = shape.get("flags") or {}
        if not isinstance(sflags, dict):
            raise LabelError(file, name, f"shapes[{k}].flags", "expected an object")
        points.append((k, label, x, y, bool(sflags.get("occluded", False))))
    xy, visible = _empty()
    if by_order:
        if len(points) != N_KEYPOINTS:
            raise LabelError(file, name, "shapes",
                             f"{len(points)} point shapes, expected {N_KEYPOINTS} in keypoint order")
        targets = list(range(N_KEYPOINTS))
    else:
        targets = _name_index([p[1] for p in points], file, name, "shapes[].label")
    for t, (k, label, x, y, occluded) in zip(targets, points):
        xy[t] = (x, y)
        visible[t] = not occluded
    for t, kp in enumerate(KEYPOINT_NAMES):
        if t in targets:
            continue
        if flags.get(f"{kp}_hidden") is True:
            continue
        raise LabelError(file, name, f"shapes[label={kp}]",
                         f"missing keypoint (no point shape and no image flag '{kp}_hidden')")
    return RawLabel(name, xy, visible, (width, height), file)


def read_labelme(path: str | Path, by_order: bool = False) -> tuple[list[RawLabel], list[LabelError]]:
    """Return the labels of a LabelMe JSON file, or of every `*.json` in a folder, and per-file errors."""
    path = Path(path)
    files = sorted(path.glob("*.json")) if path.is_dir() else [path]
    if not files:
        raise LabelError(path, None, None, "no LabelMe *.json files in this folder")
    return _read_each(files, lambda f: _labelme_file(f, by_order))


def write_labelme(folder: str | Path, labels: Iterable[RawLabel]) -> list[Path]:
    """Write one LabelMe JSON per image into `folder` (atomically); returns the paths."""
    out = []
    for label in labels:
        if label.size is None:
            raise ValueError(f"{label.image}: LabelMe needs the image size")
        shapes, flags = [], {}
        for j, kp in enumerate(KEYPOINT_NAMES):
            if not np.all(np.isfinite(label.xy[j])):
                flags[f"{kp}_hidden"] = True
                continue
            shapes.append({"label": kp, "points": [[float(label.xy[j, 0]), float(label.xy[j, 1])]],
                           "group_id": None, "shape_type": "point",
                           "flags": {"occluded": not bool(label.visible[j])}})
        path = Path(folder) / (Path(label.image).stem + ".json")
        atomic_write_json(path, {"version": "5.4.1", "flags": flags, "shapes": shapes, "imagePath": label.image,
                                 "imageData": None, "imageHeight": int(label.size[1]),
                                 "imageWidth": int(label.size[0])})
        out.append(path)
    return out
