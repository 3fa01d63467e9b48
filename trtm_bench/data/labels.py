"""Keypoint labels of real images: import from labelling tools, lift to 3D, store with the dataset.

Sources (`read_labels(path, fmt)`), each mapped to the 9 template keypoints of
`cloth.templates.KEYPOINT_NAMES` (corner_bl, mid_bottom, corner_br, mid_left, centre, mid_right,
corner_tl, mid_top, corner_tr) by name or, with `by_order`, by position:

- ``coco``: COCO keypoints JSON. `images` (id, file_name, width, height), one `annotations` entry
  per image (`keypoints`: 9 x (x, y, v); v = 2 visible, 1 labelled but hidden, 0 not labelled),
  `categories[].keypoints` names the 9 entries (their order is free; without names, order rules).
- ``labelme``: LabelMe JSON, one file per image (FILE may be a folder of them). One `point` shape
  per keypoint, labelled with its name; a shape with `flags: {"occluded": true}` is labelled but
  hidden; a keypoint with no shape must be declared hidden by the image flag `"<name>_hidden": true`.
  With `by_order` the 9 point shapes are taken in file order.
- ``cvat``: CVAT "images" XML (1.1). Per `<image>` either `<points label="<name>">` elements or a
  `<skeleton>` of them (`occluded="1"` hidden, `outside="1"` not in view: hidden and unplaced), or,
  with `by_order`, one `<points>` element holding 9 points `x1,y1;...;x9,y9`.
- ``trtm``: the authors' per-image text `{:06d}.real_keypoint.txt`, 9 rows `u v visible` (FILE may
  be one such file or a folder of them). A hidden row's position is not kept.

Coordinates: x (= u) is the image column, y (= v) the row, continuous, pixel (col, row) spanning
[col, col + 1) x [row, row + 1) as in `render.registration`.

Lifting: a visible keypoint's height is the median decoded height of the cloth pixels of the depth
image within `depth_window_px` of it (widened up to `max_search_px` when it sits on the silhouette's
border, as corner markers do); its 3D point is the registered camera's back-projection of the
pixel at that height (`Registration.pixel_to_world`), in the image-centred frame of the release
meshes, metres. The real images follow the paper's registration (cloth's longest edge = 2/3 of the
image side, pinhole at 2.5 edges); their depth is decoded with the authors' metric scale
(1700 values per m, 204 at the table) without the simulated PNGs' 3 mm quantisation steps.

On disk (`import_labels`): ``OUT/labels.json`` plus copies of the labelled colour and depth PNGs
(names as in the release). `labels.json`::

    {"format": "trtm-bench/real-labels", "version": 1, "cloth": str, "image_size": int,
     "keypoint_names": [9 str], "source": {"file", "format", "sha256"},
     "camera": {"pixel_m", "camera_height_m", "depth_encoding": {...}, "depth_window_px", "max_search_px"},
     "images": [{"index": int, "color": str, "depth": str,
                 "keypoints_uv": [9 x ([u, v] | null)], "visible": [9 bool],
                 "keypoints_xyz": [9 x ([x, y, z] m | null)]}, ...],
     "skipped": [{"image": str, "error": str}, ...]}

The whole folder is written at once (built beside OUT, then swapped in): a failed or interrupted
run leaves the previous folder as it was. The import writes a marker file `.trtm-bench-import.json`
listing its files; OUT must be new, empty, or such a folder holding nothing else (a re-import then
replaces exactly the earlier import's files). Any other folder is refused: nothing is deleted that
an import did not write. An import with bad images writes nothing and raises
`LabelImportError` listing every bad image and why, unless `skip_bad` asks to keep the good ones
(the skipped ones are then listed in the file). `load_labels` reads the file back, validated.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import re
import shutil
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from trtm_bench.cloth.templates import (
    KEYPOINT_NAMES,
    TEMPLATES,
    ClothTemplate,
    get_template,
)
from trtm_bench.data import schema
from trtm_bench.data.images import read_depth_u8, read_rgb
from trtm_bench.data.shards import DataError
from trtm_bench.io import atomic_write_json
from trtm_bench.render.depth import BACKGROUND, DepthEncoding
from trtm_bench.render.registration import (
    AUTHORS_CAMERA_HEIGHT_EDGES,
    Registration,
    registered_view,
)

log = logging.getLogger(__name__)

FORMATS = ("coco", "labelme", "cvat", "trtm")
N_KEYPOINTS = len(KEYPOINT_NAMES)
LABELS_FILE = "labels.json"
LABELS_FORMAT = "trtm-bench/real-labels"
LABELS_VERSION = 1
KEYPOINTS_UV = "keypoints_uv"  # [9, 2] float64, (u, v) = (col, row) px; nan where not placed

# The authors' metric depth scale (render.depth: 255 values per template unit of the 0.30 m square,
# 0.8 * 255 at the table), continuous: real depth images are not quantised like the simulated ones.
REAL_DEPTH_ENCODING = DepthEncoding("authors_real", values_per_m=255.0 / 0.15, table_value=0.8 * 255.0)
DEPTH_WINDOW_PX = 3
MAX_SEARCH_PX = 12

# Label files nest a few levels deep (COCO: document > annotations > annotation > keypoints; CVAT:
# annotations > image > skeleton > points). Far deeper nesting is refused before parsing: it serves
# no labels and exhausts recursive parsers.
MAX_NESTING = 32
IMPORT_MARKER = ".trtm-bench-import.json"  # written last by `import_labels`: the files that import wrote
IMPORT_MARKER_FORMAT = "trtm-bench/label-import"

_JSON_STRING = re.compile(r'"[^"\\]*(?:\\.[^"\\]*)*"')
_IMAGE_NAME = re.compile(r"^(\d{6})\.real_(color|depth|keypoint)\.(png|txt)$")
_KEYPOINT_TXT = re.compile(r"^(\d{6})\.real_keypoint\.txt$")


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


# --- small validated accessors -------------------------------------------------------------------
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


# --- COCO ------------------------------------------------------------------------------------------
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


# --- LabelMe ---------------------------------------------------------------------------------------
def _read_each(files: list[Path], read) -> tuple[list[RawLabel], list[LabelError]]:
    """Labels of every per-image file, and the errors of those that fail (no file stops the others)."""
    labels, failures = [], []
    for f in files:
        try:
            labels.append(read(f))
        except LabelError as exc:
            failures.append(exc)
    return labels, failures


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


# --- CVAT ------------------------------------------------------------------------------------------
def _parse_xml(data: bytes, file: str, chunk: int = 1 << 14) -> ET.Element:
    """The root element of XML `data`, fed in chunks so that nesting deeper than `MAX_NESTING` is refused
    before a deep tree is built."""
    parser = ET.XMLPullParser(events=("start", "end"))
    root, depth = None, 0
    try:
        for start in range(0, max(len(data), 1), chunk):
            parser.feed(data[start:start + chunk])
            for event, element in parser.read_events():
                if event == "start":
                    root = element if root is None else root
                    depth += 1
                    if depth > MAX_NESTING:
                        raise LabelError(file, None, "nesting", f"elements nested more than {MAX_NESTING} "
                                                                f"levels deep, expected at most {MAX_NESTING}")
                else:
                    depth -= 1
        parser.close()
    except LabelError:
        raise
    except (ET.ParseError, LookupError, ValueError) as exc:  # LookupError: an unknown declared encoding
        raise LabelError(file, None, None, f"not valid XML ({exc})") from exc
    if root is None:
        raise LabelError(file, None, None, "not valid XML (no root element)")
    return root


def _cvat_xy(text: str | None, file: str, image: str, field_name: str) -> list[tuple[float, float]]:
    if not text:
        raise LabelError(file, image, field_name, "missing")
    pts = []
    for part in text.split(";"):
        values = part.split(",")
        if len(values) != 2:
            raise LabelError(file, image, field_name, f"expected 'x,y' pairs separated by ';', got {part!r}")
        try:
            x, y = float(values[0]), float(values[1])
        except ValueError:
            raise LabelError(file, image, field_name, f"not numbers: {part!r}") from None
        if not (math.isfinite(x) and math.isfinite(y)):
            raise LabelError(file, image, field_name, f"non-finite coordinates {part!r}")
        pts.append((x, y))
    return pts


def _flag(el: ET.Element, key: str, file: str, image: str, where: str) -> bool:
    value = el.get(key, "0")
    if value not in ("0", "1"):
        raise LabelError(file, image, f"{where}@{key}", f"expected 0 or 1, got {value!r}")
    return value == "1"


def _cvat_image(img: ET.Element, where: str, name: str, file: str, by_order: bool) -> RawLabel:
    try:
        width, height = int(img.get("width", "")), int(img.get("height", ""))
    except ValueError:
        raise LabelError(file, name, f"{where}@width/height",
                         f"expected integers, got {img.get('width')!r} x {img.get('height')!r}") from None
    xy, visible = _empty()
    if by_order:
        top = [el for el in img if el.tag == "points"]
        if len(top) != 1:
            raise LabelError(file, name, f"{where}/points", f"{len(top)} <points> elements, expected one "
                                                             f"holding the {N_KEYPOINTS} keypoints in order")
        pts = _cvat_xy(top[0].get("points"), file, name, f"{where}/points@points")
        if len(pts) != N_KEYPOINTS:
            raise LabelError(file, name, f"{where}/points@points", f"{len(pts)} points, expected {N_KEYPOINTS}")
        xy[:] = pts
        visible[:] = not _flag(top[0], "occluded", file, name, f"{where}/points")
        return RawLabel(name, xy, visible, (width, height), file)
    elements = list(img.iter("points"))
    targets = _name_index([el.get("label", "") for el in elements], file, name, f"{where}/points@label")
    for t, el in zip(targets, elements):
        elw = f"{where}/points[label={KEYPOINT_NAMES[t]}]"
        if _flag(el, "outside", file, name, elw):
            continue
        pts = _cvat_xy(el.get("points"), file, name, f"{elw}@points")
        if len(pts) != 1:
            raise LabelError(file, name, f"{elw}@points", f"{len(pts)} points, expected one")
        xy[t] = pts[0]
        visible[t] = not _flag(el, "occluded", file, name, elw)
    missing = [KEYPOINT_NAMES[t] for t in range(N_KEYPOINTS) if t not in targets]
    if missing:
        raise LabelError(file, name, f"{where}/points@label", f"missing keypoint(s) {missing}")
    return RawLabel(name, xy, visible, (width, height), file)


def read_cvat(path: str | Path, by_order: bool = False) -> tuple[list[RawLabel], list[LabelError]]:
    """Return the labels of a CVAT images XML (points or skeletons) and the per-image errors."""
    path = Path(path)
    file = str(path)
    if path.is_dir():
        raise LabelError(file, None, None, "is a folder, expected a CVAT images XML file")
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise LabelError(file, None, None, f"cannot read ({exc})") from exc
    if b"<!ENTITY" in data or b"<!DOCTYPE" in data:
        # entity expansion is how XML files attack their readers; CVAT writes no DTD
        raise LabelError(file, None, None, "DTD or entity declarations are not accepted")
    root = _parse_xml(data, file)
    if root.tag != "annotations":
        raise LabelError(file, None, "<annotations>", f"root element is <{root.tag}>, expected <annotations>")
    failures: list[LabelError] = []
    entries = []
    for k, img in enumerate(root.iter("image")):
        name = img.get("name")
        if not name:
            failures.append(LabelError(file, None, f"image[{k}]@name", "missing"))
            continue
        entries.append((k, img, Path(name.replace("\\", "/")).name, img.get("id", f"#{k}")))
    counts: dict[tuple[str, str], int] = {}
    for _, _, name, iid in entries:
        counts[("id", iid)] = counts.get(("id", iid), 0) + 1
        counts[("name", name)] = counts.get(("name", name), 0) + 1
    labels = []
    for k, img, name, iid in entries:
        where = f"image[{k}]"
        if counts[("id", iid)] > 1:
            failures.append(LabelError(file, name, f"{where}@id", f"duplicate image id {iid!r}"))
            continue
        if counts[("name", name)] > 1:
            failures.append(LabelError(file, name, f"{where}@name", "image listed twice"))
            continue
        try:
            labels.append(_cvat_image(img, where, name, file, by_order))
        except LabelError as exc:
            failures.append(exc)
    return labels, failures


def write_cvat(path: str | Path, labels: Iterable[RawLabel], skeleton: bool = False) -> None:
    """Write labels as CVAT images XML 1.1 (atomically): one `<points>` per keypoint, or a skeleton."""
    root = ET.Element("annotations")
    ET.SubElement(root, "version").text = "1.1"
    for i, label in enumerate(labels):
        if label.size is None:
            raise ValueError(f"{label.image}: CVAT needs the image size")
        img = ET.SubElement(root, "image", id=str(i), name=label.image, width=str(int(label.size[0])),
                            height=str(int(label.size[1])))
        parent = ET.SubElement(img, "skeleton", label="cloth", source="manual", occluded="0") if skeleton else img
        for j, kp in enumerate(KEYPOINT_NAMES):
            placed = bool(np.all(np.isfinite(label.xy[j])))
            x, y = (float(label.xy[j, 0]), float(label.xy[j, 1])) if placed else (0.0, 0.0)
            ET.SubElement(parent, "points", label=kp, source="manual", outside="0" if placed else "1",
                          occluded="0" if label.visible[j] else "1", points=f"{x!r},{y!r}")
    from trtm_bench.io import atomic_write_bytes

    atomic_write_bytes(path, ET.tostring(root, encoding="utf-8", xml_declaration=True))


# --- the authors' text files -----------------------------------------------------------------------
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


# --- images, lifting -------------------------------------------------------------------------------
def read_depth(path: str | Path) -> np.ndarray:
    """A release depth PNG as `[H, W]` uint8 (three equal channels required; background 255)."""
    return read_depth_u8(path)


def real_registration(template: ClothTemplate, image_px: int,
                      camera_height_edges: float | None = AUTHORS_CAMERA_HEIGHT_EDGES) -> Registration:
    """Return the camera of a registered real image: image-centred, longest edge = 2/3 of the side."""
    return registered_view(template, image_px, camera_height_edges)


def lift_keypoints(xy: np.ndarray, visible: np.ndarray, depth_u8: np.ndarray, registration: Registration,
                   encoding: DepthEncoding = REAL_DEPTH_ENCODING, window_px: int = DEPTH_WINDOW_PX,
                   max_search_px: int = MAX_SEARCH_PX) -> tuple[np.ndarray, list[int]]:
    """Return the 3D points (m, image-centred frame) of visible keypoints and the ones with no cloth depth.

    Each visible keypoint's height is the median decoded height of cloth pixels within
    `window_px` (Chebyshev distance) of its pixel, the window widened step by step up to
    `max_search_px` if none is found; keypoints without any are returned in the second value.

    Shapes: xy `[K, 2]` (col, row) px, visible `[K]`, depth_u8 `[H, W]` -> `[K, 3]` (nan where hidden).
    """
    heights = encoding.decode(depth_u8)
    cloth = depth_u8 != BACKGROUND
    h, w = depth_u8.shape
    out = np.full((len(xy), 3), np.nan)
    no_depth = []
    for k in np.nonzero(visible)[0]:
        col, row = int(math.floor(xy[k, 0])), int(math.floor(xy[k, 1]))
        z = None
        for radius in range(window_px, max_search_px + 1):
            r0, r1 = max(row - radius, 0), min(row + radius + 1, h)
            c0, c1 = max(col - radius, 0), min(col + radius + 1, w)
            mask = cloth[r0:r1, c0:c1]
            if mask.any():
                z = float(np.median(heights[r0:r1, c0:c1][mask]))
                break
        if z is None:
            no_depth.append(int(k))
            continue
        out[k] = registration.pixel_to_world(np.array([xy[k, 1], xy[k, 0]]), z)
    return out, no_depth


@dataclass
class _Checked:
    index: int
    color: Path
    depth: Path
    xy: np.ndarray
    visible: np.ndarray
    xyz: np.ndarray
    size: int


def _index_images(images_dir: Path) -> dict[int, dict[str, Path]]:
    found: dict[int, dict[str, Path]] = {}
    for p in images_dir.iterdir():
        m = _IMAGE_NAME.match(p.name)
        if m and m.group(3) == "png":
            found.setdefault(int(m.group(1)), {})[m.group(2)] = p
    return found


def infer_cloth(images_dir: str | Path) -> str:
    """Return the cloth of a release-layout folder `<cloth>/real/<split>` (or `<cloth>/`) from its path."""
    parts = Path(images_dir).resolve().parts
    for name in reversed(parts):
        if name in TEMPLATES:
            return name
    raise LabelError(images_dir, None, "cloth", f"cannot tell the cloth from the path (expected .../<cloth>/real/"
                                                f"<split> with <cloth> one of {sorted(TEMPLATES)}); give it explicitly")


def check_labels(raw: Sequence[RawLabel], images_dir: str | Path, template: ClothTemplate, *,
                 camera_height_edges: float | None = AUTHORS_CAMERA_HEIGHT_EDGES,
                 encoding: DepthEncoding = REAL_DEPTH_ENCODING, window_px: int = DEPTH_WINDOW_PX,
                 max_search_px: int = MAX_SEARCH_PX, progress: bool = False) -> tuple[list[_Checked], list[LabelError]]:
    """Check labels against their images and lift them; returns the good ones and one error per bad image."""
    from tqdm import tqdm

    images_dir = Path(images_dir)
    if not images_dir.is_dir():
        raise LabelError(images_dir, None, None, "no such images folder")
    available = _index_images(images_dir)
    good: list[_Checked] = []
    failures: list[LabelError] = []
    claimed: dict[int, str] = {}
    duplicated: set[int] = set()
    for label in raw:
        m = _IMAGE_NAME.match(Path(label.image).name)
        if m and int(m.group(1)) in claimed:
            duplicated.add(int(m.group(1)))
        elif m:
            claimed[int(m.group(1))] = label.image
    for label in tqdm(raw, desc="check labels", unit="image", disable=not progress):
        try:
            m = _IMAGE_NAME.match(Path(label.image).name)
            if not m:
                raise LabelError(label.file, label.image, "image name",
                                 "unknown image: expected {:06d}.real_color.png or {:06d}.real_depth.png")
            index = int(m.group(1))
            if index in duplicated:
                raise LabelError(label.file, label.image, "image name",
                                 f"duplicate: image {index:06d} is labelled more than once")
            files = available.get(index, {})
            if "depth" not in files or "color" not in files:
                raise LabelError(label.file, label.image, "image name",
                                 f"unknown image: {images_dir} has no {index:06d}.real_depth.png and "
                                 f"{index:06d}.real_color.png")
            try:
                depth = read_depth(files["depth"])
                color = read_rgb(files["color"])
            except DataError as exc:
                raise LabelError(label.file, label.image, "image file", str(exc)) from exc
            h, w = depth.shape
            if color.shape[:2] != (h, w):
                raise LabelError(label.file, label.image, "image size",
                                 f"colour image is {color.shape[1]}x{color.shape[0]}, depth image {w}x{h}")
            if h != w:
                raise LabelError(label.file, label.image, "image size", f"{w}x{h}, expected a square image")
            if label.size is not None and tuple(label.size) != (w, h):
                raise LabelError(label.file, label.image, "width/height",
                                 f"label file says {label.size[0]}x{label.size[1]}, the image is {w}x{h}")
            placed = np.all(np.isfinite(label.xy), axis=1)
            if np.any(label.visible & ~placed):
                raise LabelError(label.file, label.image, "keypoints", "a visible keypoint has no position")
            for j in np.nonzero(placed)[0]:
                x, y = label.xy[j]
                if not (0 <= x < w and 0 <= y < h):
                    raise LabelError(label.file, label.image, f"keypoint {KEYPOINT_NAMES[j]}",
                                     f"({x:g}, {y:g}) lies outside the {w}x{h} image")
            reg = real_registration(template, w, camera_height_edges)
            xyz, no_depth = lift_keypoints(label.xy, label.visible, depth, reg, encoding, window_px, max_search_px)
            if no_depth:
                names = [KEYPOINT_NAMES[j] for j in no_depth]
                raise LabelError(label.file, label.image, f"keypoint {names[0]}",
                                 f"visible keypoint(s) {names} have no cloth pixel within {max_search_px} px "
                                 f"in {files['depth'].name}")
            good.append(_Checked(index, files["color"], files["depth"], label.xy.copy(), label.visible.copy(), xyz, w))
        except LabelError as exc:
            failures.append(exc)
    good.sort(key=lambda c: c.index)
    return good, failures


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    files = sorted(p for p in path.iterdir() if p.is_file()) if path.is_dir() else [path]
    for f in files:
        digest.update(f.name.encode())
        digest.update(f.read_bytes())
    return digest.hexdigest()


def _import_files(folder: Path) -> set[str] | None:
    """The names of the files a previous import wrote into `folder` (its marker file), or None if it is none."""
    marker = folder / IMPORT_MARKER
    if not marker.is_file():
        return None
    try:
        doc = json.loads(marker.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None
    files = doc.get("files") if isinstance(doc, dict) and doc.get("format") == IMPORT_MARKER_FORMAT else None
    if not isinstance(files, list) or not all(isinstance(f, str) and f and Path(f).name == f for f in files):
        return None
    return set(files)


def _check_out(out: Path) -> set[str]:
    """Refuse an `out` that the import would have to clear of files it did not write; returns the names of
    the files of the previous import there (empty for a new or empty folder)."""
    if not out.exists() and not out.is_symlink():
        return set()
    if out.is_symlink() or not out.is_dir():
        raise LabelError(out, None, "--out", f"{'a symbolic link' if out.is_symlink() else 'a file'}; expected a "
                                             f"new folder, an empty one or an earlier import's")
    present = {p.name for p in out.iterdir()}
    if not present:
        return set()
    written = _import_files(out)
    if written is None:
        raise LabelError(out, None, "--out", f"folder is not empty and holds no import (no {IMPORT_MARKER}); "
                                             f"expected a new folder, an empty one or an earlier import's")
    others = sorted(present - written - {IMPORT_MARKER})
    others += sorted(n for n in present & written if not (out / n).is_file() or (out / n).is_symlink())
    if others:
        shown = ", ".join(others[:5]) + (f" and {len(others) - 5} more" if len(others) > 5 else "")
        raise LabelError(out, None, "--out", f"holds what the earlier import did not write ({shown}); "
                                             f"move it away or import into another folder")
    return present & written | {IMPORT_MARKER}


def _swap_in(tmp: Path, out: Path) -> None:
    """Replace folder `out` (new, empty, or holding only an earlier import's files) by the finished folder
    `tmp`: renames only; of the old folder, only the files the earlier import wrote are removed, last."""
    if not out.exists():
        os.replace(tmp, out)
        return
    written = _check_out(out)
    old = out.with_name(f".{out.name}.old-{os.getpid()}")
    os.replace(out, old)
    try:
        os.replace(tmp, out)
    except BaseException:
        os.replace(old, out)
        raise
    for name in written:
        (old / name).unlink(missing_ok=True)
    try:
        old.rmdir()
    except OSError:  # something appeared there meanwhile: leave it, named
        log.warning("%s: kept (it holds files the earlier import of %s did not write)", old, out)


@dataclass
class ImportReport:
    """What an import wrote: the folder, the imported image indices and the skipped images' errors."""

    out: Path
    imported: list[int]
    skipped: list[LabelError] = field(default_factory=list)


def import_labels(label_path: str | Path, fmt: str, images_dir: str | Path, out_dir: str | Path, *,
                  cloth: str | None = None, by_order: bool = False, skip_bad: bool = False,
                  camera_height_edges: float | None = AUTHORS_CAMERA_HEIGHT_EDGES,
                  encoding: DepthEncoding = REAL_DEPTH_ENCODING, window_px: int = DEPTH_WINDOW_PX,
                  max_search_px: int = MAX_SEARCH_PX, progress: bool = True) -> ImportReport:
    """Import a label file for the images of `images_dir` into `out_dir` (labels.json + the images).

    All or nothing: with any bad image, raises `LabelImportError` naming each and writes nothing,
    unless `skip_bad`, which writes the good ones and lists the rest under "skipped".
    The folder appears whole or not at all (built beside `out_dir`, then renamed). `out_dir` must be
    new, empty, or an earlier import's folder holding nothing but what that import wrote (as its
    marker file `IMPORT_MARKER` lists); anything else raises `LabelError` before any work.
    """
    label_path, images_dir, out_dir = Path(label_path), Path(images_dir), Path(out_dir)
    _check_out(out_dir)
    cloth = cloth or infer_cloth(images_dir)
    template = get_template(cloth)
    raw, failures = read_labels(label_path, fmt, by_order=by_order)
    good, bad = check_labels(raw, images_dir, template, camera_height_edges=camera_height_edges,
                             encoding=encoding, window_px=window_px, max_search_px=max_search_px, progress=progress)
    failures = failures + bad
    n_total = len(good) + len(failures)
    if failures and not skip_bad:
        raise LabelImportError(label_path, failures, n_total)
    if not good:
        if failures:
            raise LabelImportError(label_path, failures, n_total)
        raise LabelError(label_path, None, None, "no labelled images in this file")
    size = good[0].size
    if any(c.size != size for c in good[1:]):
        raise LabelError(label_path, None, "image size",
                         f"the labelled images differ in size ({sorted({c.size for c in good})} px)")
    reg = real_registration(template, size, camera_height_edges)

    def _rows(a: np.ndarray) -> list[list[float] | None]:
        return [None if not np.all(np.isfinite(r)) else [float(v) for v in r] for r in a]

    doc = {
        "format": LABELS_FORMAT, "version": LABELS_VERSION, "cloth": cloth, "image_size": int(size),
        "keypoint_names": list(KEYPOINT_NAMES),
        "source": {"file": str(label_path), "format": fmt, "sha256": _sha256(label_path)},
        "camera": {"pixel_m": reg.pixel, "camera_height_m": None if reg.orthographic else reg.camera_height,
                   "depth_encoding": {"name": encoding.name, "values_per_m": encoding.values_per_m,
                                      "table_value": encoding.table_value, "step_m": encoding.step_m},
                   "depth_window_px": window_px, "max_search_px": max_search_px},
        "images": [{"index": c.index, "color": c.color.name, "depth": c.depth.name,
                    "keypoints_uv": _rows(c.xy), "visible": [bool(v) for v in c.visible],
                    "keypoints_xyz": _rows(c.xyz)} for c in good],
        "skipped": [{"image": f.image, "error": str(f)} for f in failures],
    }
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=out_dir.parent, prefix=f".{out_dir.name}.", suffix=".tmp"))
    try:
        for c in good:
            shutil.copyfile(c.color, tmp / c.color.name)
            shutil.copyfile(c.depth, tmp / c.depth.name)
        atomic_write_json(tmp / LABELS_FILE, doc)
        load_labels(tmp)  # what we wrote must read back
        atomic_write_json(tmp / IMPORT_MARKER, {"format": IMPORT_MARKER_FORMAT, "version": 1,
                                                "files": sorted(p.name for p in tmp.iterdir())})
        _swap_in(tmp, out_dir)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return ImportReport(out_dir, [c.index for c in good], failures)


# --- reading back ----------------------------------------------------------------------------------
@dataclass(eq=False)
class RealLabels:
    """The imported labels of one cloth's real images.

    Arrays, N labelled images in index order: `indices` `[N]` int64, `keypoints_uv` `[N, 9, 2]`
    float64 px (col, row; nan where not placed), `keypoints_xyz` `[N, 9, 3]` float64 metres in the
    image-centred frame (nan where hidden), `visible` `[N, 9]` bool; `color_paths` / `depth_paths`
    name each image's files.
    """

    folder: Path
    cloth: str
    image_size: int
    keypoint_names: tuple[str, ...]
    indices: np.ndarray
    keypoints_uv: np.ndarray
    keypoints_xyz: np.ndarray
    visible: np.ndarray
    color_paths: list[Path]
    depth_paths: list[Path]
    camera: dict[str, Any]
    source: dict[str, Any]
    skipped: list[dict[str, Any]]

    def __len__(self) -> int:
        return len(self.indices)

    def sample(self, i: int) -> dict[str, Any]:
        """Image `i` (position, not index) with its labels: depth_u8 `[S, S]`, silhouette, color `[S, S, 3]`,
        keypoints_uv `[9, 2]`, keypoints_xyz `[9, 3]` m, keypoints_visible `[9]` (numpy arrays)."""
        depth = read_depth(self.depth_paths[i])
        return {schema.DEPTH_U8: depth, schema.SILHOUETTE: depth != BACKGROUND,
                "color": read_rgb(self.color_paths[i]), schema.SAMPLE_INDEX: int(self.indices[i]),
                "cloth": self.cloth, KEYPOINTS_UV: self.keypoints_uv[i], schema.KEYPOINTS_XYZ: self.keypoints_xyz[i],
                schema.KEYPOINTS_VISIBLE: self.visible[i]}


def _rows_array(rows: Any, width: int, file: str, image: str, field_name: str) -> np.ndarray:
    if not isinstance(rows, list) or len(rows) != N_KEYPOINTS:
        raise LabelError(file, image, field_name, f"expected a list of {N_KEYPOINTS} entries")
    out = np.full((N_KEYPOINTS, width), np.nan)
    for j, row in enumerate(rows):
        if row is None:
            continue
        if not isinstance(row, list) or len(row) != width:
            raise LabelError(file, image, f"{field_name}[{j}]", f"expected null or {width} numbers")
        out[j] = [_number(v, file, image, f"{field_name}[{j}]") for v in row]
    return out


def load_labels(folder: str | Path) -> RealLabels:
    """Return the labels an import stored in `folder` (`labels.json`), validated; see `RealLabels`."""
    folder = Path(folder)
    path = folder / LABELS_FILE
    file = str(path)
    if not path.is_file():
        raise LabelError(file, None, None, "no such file (import labels first: trtm-bench import-labels)")
    doc = _load_json(path)
    if not isinstance(doc, dict) or doc.get("format") != LABELS_FORMAT:
        raise LabelError(file, None, "format", f"expected {LABELS_FORMAT!r}")
    if doc.get("version") != LABELS_VERSION:
        raise LabelError(file, None, "version", f"{doc.get('version')!r}, expected {LABELS_VERSION}")
    cloth = _get(doc, "cloth", file, None, "", str)
    if cloth not in TEMPLATES:
        raise LabelError(file, None, "cloth", f"unknown cloth {cloth!r}; expected one of {sorted(TEMPLATES)}")
    size = _int(_get(doc, "image_size", file, None, "", int), file, None, "image_size")
    names = _get(doc, "keypoint_names", file, None, "", list)
    if names != list(KEYPOINT_NAMES):
        raise LabelError(file, None, "keypoint_names", f"expected {list(KEYPOINT_NAMES)}")
    entries = _get(doc, "images", file, None, "", list)
    indices, uvs, xyzs, visibles, colors, depths = [], [], [], [], [], []
    for k, entry in enumerate(entries):
        where = f"images[{k}]"
        index = _int(_get(entry, "index", file, None, where, int), file, None, f"{where}.index")
        image = f"{index:06d}"
        if index in indices:
            raise LabelError(file, image, f"{where}.index", "duplicate image index")
        uv = _rows_array(entry.get("keypoints_uv"), 2, file, image, f"{where}.keypoints_uv")
        xyz = _rows_array(entry.get("keypoints_xyz"), 3, file, image, f"{where}.keypoints_xyz")
        visible = _get(entry, "visible", file, image, where, list)
        if len(visible) != N_KEYPOINTS or not all(isinstance(v, bool) for v in visible):
            raise LabelError(file, image, f"{where}.visible", f"expected {N_KEYPOINTS} booleans")
        visible = np.array(visible, dtype=bool)
        has_xyz = np.all(np.isfinite(xyz), axis=1)
        if not np.array_equal(has_xyz, visible) or np.any(visible & ~np.all(np.isfinite(uv), axis=1)):
            raise LabelError(file, image, f"{where}.keypoints_xyz",
                             "visible keypoints need uv and xyz, hidden ones no xyz")
        placed = np.all(np.isfinite(uv), axis=1)
        if np.any((uv[placed] < 0) | (uv[placed] >= size)):
            raise LabelError(file, image, f"{where}.keypoints_uv", f"outside the {size}x{size} image")
        for key, store in (("color", colors), ("depth", depths)):
            fname = _get(entry, key, file, image, where, str)
            if Path(fname).name != fname or not (folder / fname).is_file():
                raise LabelError(file, image, f"{where}.{key}", f"{fname!r} is not a file of {folder}")
            store.append(folder / fname)
        indices.append(index)
        uvs.append(uv)
        xyzs.append(xyz)
        visibles.append(visible)
    skipped = doc.get("skipped", [])
    if not isinstance(skipped, list):
        raise LabelError(file, None, "skipped", "expected a list")
    return RealLabels(folder, cloth, size, tuple(names), np.array(indices, dtype=np.int64),
                      np.array(uvs).reshape(-1, N_KEYPOINTS, 2), np.array(xyzs).reshape(-1, N_KEYPOINTS, 3),
                      np.array(visibles, dtype=bool).reshape(-1, N_KEYPOINTS), colors, depths,
                      dict(doc.get("camera") or {}), dict(doc.get("source") or {}), skipped)
