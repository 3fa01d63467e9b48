"""The imported labels' folder (`labels.json` plus the labelled images): written whole by `import_labels`,
read back validated by `load_labels`."""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from trtm_bench.cloth.templates import KEYPOINT_NAMES, TEMPLATES, get_template
from trtm_bench.data import schema
from trtm_bench.data.images import read_rgb
from trtm_bench.data.labels.check import check_labels, infer_cloth
from trtm_bench.data.labels.common import N_KEYPOINTS, LabelError, LabelImportError, _get, _int, _load_json, _number
from trtm_bench.data.labels.formats import read_labels
from trtm_bench.data.labels.lift import (
    DEPTH_WINDOW_PX,
    MAX_SEARCH_PX,
    REAL_DEPTH_ENCODING,
    read_depth,
    real_registration,
)
from trtm_bench.io import atomic_write_json
from trtm_bench.render.depth import BACKGROUND, DepthEncoding
from trtm_bench.render.registration import AUTHORS_CAMERA_HEIGHT_EDGES

log = logging.getLogger(__name__)

LABELS_FILE = "labels.json"
LABELS_FORMAT = "trtm-bench/real-labels"
LABELS_VERSION = 1
KEYPOINTS_UV = "keypoints_uv"  # [9, 2] float64, (u, v) = (col, row) px; nan where not placed
IMPORT_MARKER = ".trtm-bench-import.json"  # written last by `import_labels`: the files that import wrote
IMPORT_MARKER_FORMAT = "trtm-bench/label-import"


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
