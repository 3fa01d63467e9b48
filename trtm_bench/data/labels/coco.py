"""COCO keypoints JSON: read (one file for all images) and write."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Any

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
)
from trtm_bench.io import atomic_write_json


def read_coco(path: str | Path, by_order: bool = False) -> tuple[list[RawLabel], list[LabelError]]:
    """Return the labels of a COCO keypoints JSON and the per-image errors found while reading it."""
    path = Path(path)
    file = str(path)
    if path.is_dir():
        raise LabelError(file, None, None, "is a folder, expected a COCO keypoints JSON file (one for all images)")
    doc = _load_json(path)
    if not isinstance(doc, dict):
        raise LabelError(file, None, None, f"expected a JSON object, got {type(doc).__name__}")
    images = _get(doc, "images", file, None, "", list)
    annotations = _get(doc, "annotations", file, None, "", list)
    categories = doc.get("categories", [])
    if not isinstance(categories, list):
        raise LabelError(file, None, "categories", f"expected a list, got {type(categories).__name__}")
    order_of: dict[Any, list[int]] = {}
    for k, cat in enumerate(categories):
        cid = _get(cat, "id", file, None, f"categories[{k}]", (int, str))
        names = cat.get("keypoints") if isinstance(cat, dict) else None
        if names is None or by_order:
            order_of[cid] = list(range(N_KEYPOINTS))
            continue
        if not isinstance(names, list):
            raise LabelError(file, None, f"categories[{k}].keypoints", "expected a list of names")
        if len(names) != N_KEYPOINTS:
            raise LabelError(file, None, f"categories[{k}].keypoints",
                             f"{len(names)} keypoint names, expected {N_KEYPOINTS}")
        order_of[cid] = _name_index(names, file, None, f"categories[{k}].keypoints")

    failures: list[LabelError] = []
    listed = []
    for k, img in enumerate(images):
        try:
            iid = _get(img, "id", file, None, f"images[{k}]", (int, str))
            name = _get(img, "file_name", file, None, f"images[{k}]", str)
            width = _int(_get(img, "width", file, name, f"images[{k}]", (int, float)), file, name, f"images[{k}].width")
            height = _int(_get(img, "height", file, name, f"images[{k}]", (int, float)), file, name,
                          f"images[{k}].height")
        except LabelError as exc:
            failures.append(exc)
            continue
        listed.append((k, iid, Path(name.replace("\\", "/")).name, (width, height)))
    id_count: dict[Any, int] = {}
    name_count: dict[str, int] = {}
    for _, iid, name, _ in listed:
        id_count[iid] = id_count.get(iid, 0) + 1
        name_count[name] = name_count.get(name, 0) + 1
    by_id: dict[Any, dict[str, Any]] = {}
    bad_ids: set = set()
    for k, iid, name, size in listed:
        if id_count[iid] > 1:
            failures.append(LabelError(file, name, f"images[{k}].id", f"duplicate image id {iid!r}"))
            bad_ids.add(iid)
        elif name_count[name] > 1:
            failures.append(LabelError(file, name, f"images[{k}].file_name", "image listed twice"))
            bad_ids.add(iid)
        else:
            by_id[iid] = {"name": name, "size": size, "ann": []}

    for k, ann in enumerate(annotations):
        where = f"annotations[{k}]"
        try:
            iid = _get(ann, "image_id", file, None, where, (int, str))
        except LabelError as exc:
            failures.append(exc)
            continue
        if iid in bad_ids:
            continue
        if iid not in by_id:
            failures.append(LabelError(file, f"id {iid!r}", f"{where}.image_id", "unknown image id (not in images)"))
            continue
        by_id[iid]["ann"].append((k, ann))

    labels: list[RawLabel] = []
    for iid, entry in by_id.items():
        name = entry["name"]
        try:
            if not entry["ann"]:
                raise LabelError(file, name, "annotations", "no keypoint annotation for this image")
            if len(entry["ann"]) > 1:
                raise LabelError(file, name, "annotations",
                                 f"{len(entry['ann'])} annotations (indices {[k for k, _ in entry['ann']]}), "
                                 f"expected one per image")
            k, ann = entry["ann"][0]
            where = f"annotations[{k}]"
            if categories:
                cid = _get(ann, "category_id", file, name, where, (int, str))
                if cid not in order_of:
                    raise LabelError(file, name, f"{where}.category_id", f"unknown category id {cid!r}")
                order = order_of[cid]
            else:
                order = list(range(N_KEYPOINTS))
            flat = _get(ann, "keypoints", file, name, where, list)
            if len(flat) != 3 * N_KEYPOINTS:
                raise LabelError(file, name, f"{where}.keypoints",
                                 f"{len(flat)} values, expected {3 * N_KEYPOINTS} ({N_KEYPOINTS} x (x, y, v))")
            xy, visible = _empty()
            for j in range(N_KEYPOINTS):
                x = _number(flat[3 * j], file, name, f"{where}.keypoints[{3 * j}]")
                y = _number(flat[3 * j + 1], file, name, f"{where}.keypoints[{3 * j + 1}]")
                v = _int(flat[3 * j + 2], file, name, f"{where}.keypoints[{3 * j + 2}]")
                if v not in (0, 1, 2):
                    raise LabelError(file, name, f"{where}.keypoints[{3 * j + 2}]",
                                     f"visibility {v}, expected 0 (not labelled), 1 (hidden) or 2 (visible)")
                t = order[j]
                if v > 0:
                    xy[t] = (x, y)
                visible[t] = v == 2
            labels.append(RawLabel(name, xy, visible, entry["size"], file))
        except LabelError as exc:
            failures.append(exc)
    return labels, failures


def write_coco(path: str | Path, labels: Iterable[RawLabel], category: str = "cloth") -> None:
    """Write labels as a COCO keypoints JSON (atomically); nan positions become v = 0."""
    images, annotations = [], []
    for i, label in enumerate(labels):
        if label.size is None:
            raise ValueError(f"{label.image}: COCO needs the image size")
        images.append({"id": i + 1, "file_name": label.image, "width": int(label.size[0]),
                       "height": int(label.size[1])})
        flat: list[float] = []
        for j in range(N_KEYPOINTS):
            placed = bool(np.all(np.isfinite(label.xy[j])))
            v = 2 if label.visible[j] and placed else (1 if placed else 0)
            x, y = (float(label.xy[j, 0]), float(label.xy[j, 1])) if placed else (0.0, 0.0)
            flat += [x, y, v]
        annotations.append({"id": i + 1, "image_id": i + 1, "category_id": 1, "keypoints": flat,
                            "num_keypoints": int(sum(1 for j in range(N_KEYPOINTS) if flat[3 * j + 2] > 0)),
                            "iscrowd": 0})
    skeleton = [[1, 2], [2, 3], [4, 5], [5, 6], [7, 8], [8, 9], [1, 4], [4, 7], [2, 5], [5, 8], [3, 6], [6, 9]]
    atomic_write_json(path, {"images": images, "annotations": annotations,
                             "categories": [{"id": 1, "name": category, "supercategory": "cloth",
                                             "keypoints": list(KEYPOINT_NAMES), "skeleton": skeleton}]})
