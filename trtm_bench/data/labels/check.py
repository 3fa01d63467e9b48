"""Labels against the images of a release-layout folder: which cloth, which images, and each image's
keypoints checked and lifted to 3D."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from trtm_bench.cloth.templates import KEYPOINT_NAMES, TEMPLATES, ClothTemplate
from trtm_bench.data.images import read_rgb
from trtm_bench.data.labels.common import _IMAGE_NAME, LabelError, RawLabel
from trtm_bench.data.labels.lift import (
    DEPTH_WINDOW_PX,
    MAX_SEARCH_PX,
    REAL_DEPTH_ENCODING,
    lift_keypoints,
    read_depth,
    real_registration,
)
from trtm_bench.data.shards import DataError
from trtm_bench.render.depth import DepthEncoding
from trtm_bench.render.registration import AUTHORS_CAMERA_HEIGHT_EDGES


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
