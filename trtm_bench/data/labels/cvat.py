"""CVAT "images" XML (1.1), points or skeletons: read (DTDs and deep nesting refused) and write."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from trtm_bench.cloth.templates import KEYPOINT_NAMES
from trtm_bench.data.labels.common import MAX_NESTING, N_KEYPOINTS, LabelError, RawLabel, _empty, _name_index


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
