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

from trtm_bench.data.labels.check import check_labels, infer_cloth
from trtm_bench.data.labels.coco import read_coco, write_coco
from trtm_bench.data.labels.common import (
    MAX_NESTING,
    N_KEYPOINTS,
    LabelError,
    LabelImportError,
    RawLabel,
    json_nesting,
)
from trtm_bench.data.labels.cvat import read_cvat, write_cvat
from trtm_bench.data.labels.formats import FORMATS, read_labels
from trtm_bench.data.labels.labelme import read_labelme, write_labelme
from trtm_bench.data.labels.lift import (
    DEPTH_WINDOW_PX,
    MAX_SEARCH_PX,
    REAL_DEPTH_ENCODING,
    lift_keypoints,
    read_depth,
    real_registration,
)
from trtm_bench.data.labels.storage import (
    IMPORT_MARKER,
    IMPORT_MARKER_FORMAT,
    KEYPOINTS_UV,
    LABELS_FILE,
    LABELS_FORMAT,
    LABELS_VERSION,
    ImportReport,
    RealLabels,
    import_labels,
    load_labels,
)
from trtm_bench.data.labels.trtm import read_trtm, write_trtm

# The names `data.labels` held when it was one module, through its own imports and its logger: still
# importable from here (not part of `__all__`).
from collections.abc import Iterable, Sequence  # noqa: F401
from dataclasses import dataclass, field  # noqa: F401
from pathlib import Path  # noqa: F401
from typing import Any  # noqa: F401

from trtm_bench.cloth.templates import KEYPOINT_NAMES, TEMPLATES, ClothTemplate, get_template  # noqa: F401
from trtm_bench.data.images import read_depth_u8, read_rgb  # noqa: F401
from trtm_bench.data.shards import DataError  # noqa: F401
from trtm_bench.io import atomic_write_json  # noqa: F401
from trtm_bench.render.depth import BACKGROUND, DepthEncoding  # noqa: F401
from trtm_bench.render.registration import (  # noqa: F401
    AUTHORS_CAMERA_HEIGHT_EDGES,
    Registration,
    registered_view,
)
from trtm_bench.data.labels.storage import log  # noqa: F401

__all__ = [
    "DEPTH_WINDOW_PX", "FORMATS", "IMPORT_MARKER", "IMPORT_MARKER_FORMAT", "KEYPOINTS_UV", "LABELS_FILE",
    "LABELS_FORMAT", "LABELS_VERSION", "MAX_NESTING", "MAX_SEARCH_PX", "N_KEYPOINTS", "REAL_DEPTH_ENCODING",
    "ImportReport", "LabelError", "LabelImportError", "RawLabel", "RealLabels",
    "check_labels", "import_labels", "infer_cloth", "json_nesting", "lift_keypoints", "load_labels", "read_coco",
    "read_cvat", "read_depth", "read_labelme", "read_labels", "read_trtm", "real_registration", "write_coco",
    "write_cvat", "write_labelme", "write_trtm",
]
