"""Measured data for the sim-to-real gap analysis: the folder format and its validating importer.

A measured folder holds what a rig observed of real cloths, in one of two kinds:

- **paired**: episodes with a known cloth, a known initial state and a known gripper programme,
  and what was measured afterwards (a top-view depth image, keypoint positions) and optionally
  during (keypoint tracks at given frames). The simulator can replay each episode exactly.
- **unpaired**: observations drawn from a known tier/distribution with no actions (the authors'
  real images); only the distribution can be simulated.

Layout (every path relative to the folder)::

    measured.json      what the folder is (below)
    episodes.csv       one row per episode: episode_id, depth, labels, split, tier
    depth/<id>.npy     a float array [H, W] (metres, NaN where no cloth), or
    depth/<id>.png     an 8-bit image (1 or 3 equal channels; background 255) in the stated encoding
    labels/<id>.json   per-episode labels (paired: required; unpaired: optional)

``measured.json``::

    {"format": "trtm-bench-measured", "version": 1,
     "kind": "paired" | "unpaired",
     "cloth": "template_square"                    # a Table-1 template name, or
              | {"shape": "square", "side_m": 0.30, "resolution": 11},
     "depth": {"quantity": "height_m" | "distance_m" | "encoded",
               "encoding": "authors_simu" | {"values_per_m": 1700, "table_value": 204, "step_m": null},
               "camera_height_m": 0.75},           # needed for distance_m; default 2.5 longest edges
     "noise": {"depth_sigma_m": 0.001, "keypoint_sigma_m": 0.001},   # optional: the rig's stated noise
     "frame_dt": 0.004166666666666667,             # optional, s (default 1/240)
     "tier": "drop"}                                # unpaired: the tier the observations come from

``quantity``: ``height_m`` = metres above the table (.npy); ``distance_m`` = metres from the
camera along its axis (.npy; height = camera_height_m - distance); ``encoded`` = 8-bit PNG in the
named `render.depth` encoding or one given by its numbers (value = table_value - values_per_m *
height). Unpaired images are registered as the paper does (cloth centred, longest canonical edge =
2/3 of the image side); paired images state their camera in the labels.

``episodes.csv`` columns: ``episode_id`` (letters, digits, ``_-.``; unique), ``depth`` (path of the
image, may be empty for a paired episode without an image), ``labels`` (path of the JSON, may be
empty for unpaired), ``split`` (``train``, ``test`` or empty: the analysis then splits by a seeded
draw), ``tier`` (optional: drag, fold, drop, mix).

Paired ``labels/<id>.json`` (world frame, metres, z up, table at z = 0)::

    {"camera": {"centre_m": [x, y], "pixel_m": 0.0009375, "camera_height_m": 0.75},  # null height: orthographic
     "initial_vertices_m": [[x, y, z], ...],        # V rows in the template's vertex order
     "action": {"frame_dt": 0.004166666666666667,
                "settle_frames": 120,               # frames simulated after the programme, nothing held
                "grippers": [{"vertices": [i, ...],  # grasped vertex indices
                              "positions_m": [[x, y, z], ...],   # T rows, one per frame
                              "active": [true, ...]}]},          # T booleans: holding at frame t
     "keypoints": {"xyz_m": [[x, y, z], ...9 rows], "visible": [true, ...9]},   # after the episode
     "tracks": {"frames": [f, ...], "xyz_m": [[[x, y, z], ...9], ...F]}}          # optional, during

Keypoints are the template's 9 (corners, edge midpoints, centre, `ClothTemplate.keypoints`);
``null`` coordinates mark a keypoint not measured. Frames count from the programme's start; the
episode lasts (T + settle_frames) frames and its last frame is what the depth image and the
keypoints show. ``docs/measured_format.md`` carries the same description with a worked example.
"""

from __future__ import annotations

import csv
import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from trtm_bench.cloth.templates import (
    TEMPLATES,
    ClothTemplate,
    get_template,
    rectangle,
    square,
)
from trtm_bench.cloth.trajectory import FRAME_DT, GripperTrajectory
from trtm_bench.data.shards import DataError
from trtm_bench.render.depth import DepthEncoding, get_encoding
from trtm_bench.render.registration import (
    AUTHORS_CAMERA_HEIGHT_EDGES,
    Registration,
    registered_view,
)

FORMAT = "trtm-bench-measured"
VERSION = 1
KINDS = ("paired", "unpaired")
QUANTITIES = ("height_m", "distance_m", "encoded")
SPLITS = ("train", "test", "")
TIERS = ("drag", "fold", "drop", "mix", "")
COLUMNS = ("episode_id", "depth", "labels", "split", "tier")
_ID = re.compile(r"^[A-Za-z0-9_.-]+$")


@dataclass
class MeasuredEpisode:
    """One measured episode.

    Shapes: heights_m `[H, W]` float64 (metres above the table, -inf off cloth); initial_vertices_m
    `[V, 3]`; keypoints_m `[9, 3]` (NaN = not measured); keypoints_visible `[9]` bool; track_frames
    `[F]` int64; tracks_m `[F, 9, 3]`.
    """

    episode_id: str
    split: str = ""
    tier: str = ""
    heights_m: np.ndarray | None = None
    camera: Registration | None = None
    initial_vertices_m: np.ndarray | None = None
    trajectory: GripperTrajectory | None = None
    keypoints_m: np.ndarray | None = None
    keypoints_visible: np.ndarray | None = None
    track_frames: np.ndarray | None = None
    tracks_m: np.ndarray | None = None

    @property
    def n_frames(self) -> int:
        """Frames of the whole episode (programme + settling), 0 without an action."""
        if self.trajectory is None:
            return 0
        return int(self.trajectory.lengths[0] + self.trajectory.settle_frames[0])


@dataclass
class MeasuredSet:
    """A validated measured folder: its kind, cloth, stated noise and episodes."""

    root: Path
    kind: str
    template: ClothTemplate
    episodes: list[MeasuredEpisode]
    depth_sigma_m: float | None = None
    keypoint_sigma_m: float | None = None
    frame_dt: float = FRAME_DT
    tier: str = ""
    camera_height_m: float = math.inf
    meta: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.episodes)

    @property
    def image_px(self) -> int:
        sizes = {e.heights_m.shape[0] for e in self.episodes if e.heights_m is not None}
        return sizes.pop() if len(sizes) == 1 else 0

    def registration(self, image_px: int | None = None) -> Registration:
        """The paper's registered camera for this cloth (unpaired images): centred, 2:3 scale."""
        px = image_px or self.image_px
        return registered_view(self.template, px, self.camera_height_m / self.template.longest_edge)


def _fail(path: Path | str, field_name: str, expected: str, got: Any = None) -> DataError:
    tail = "" if got is None else f", got {got!r}"
    return DataError(f"{path}: field '{field_name}': expected {expected}{tail}")


def _number(value: Any, path: Path, name: str, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise _fail(path, name, "a finite number", value)
    if positive and value <= 0:
        raise _fail(path, name, "a number > 0", value)
    return float(value)


def parse_cloth(spec: Any, path: Path) -> ClothTemplate:
    """The template a `cloth` field names (a Table-1 name or a shape with sizes)."""
    if isinstance(spec, str):
        if spec not in TEMPLATES:
            raise _fail(path, "cloth", f"one of {sorted(TEMPLATES)} or a shape mapping", spec)
        return get_template(spec)
    if not isinstance(spec, dict) or spec.get("shape") not in ("square", "rectangle"):
        raise _fail(path, "cloth", "a template name or {'shape': 'square'|'rectangle', ...}", spec)
    if spec["shape"] == "square":
        side = _number(spec.get("side_m"), path, "cloth.side_m", positive=True)
        res = spec.get("resolution", 21)
        if not isinstance(res, int) or isinstance(res, bool) or res < 3:
            raise _fail(path, "cloth.resolution", "an integer >= 3", res)
        return square(side, res, name=f"square_{side:g}m_{res}")
    sx = _number(spec.get("size_x_m"), path, "cloth.size_x_m", positive=True)
    sy = _number(spec.get("size_y_m"), path, "cloth.size_y_m", positive=True)
    spacing = _number(spec.get("spacing_m", 0.015), path, "cloth.spacing_m", positive=True)
    return rectangle(sx, sy, spacing, name=f"rectangle_{sx:g}x{sy:g}m")


def _parse_encoding(spec: Any, path: Path) -> DepthEncoding:
    if isinstance(spec, str):
        try:
            return get_encoding(spec)
        except ValueError as exc:
            raise _fail(path, "depth.encoding", str(exc)) from None
    if not isinstance(spec, dict):
        raise _fail(path, "depth.encoding", "an encoding name or {values_per_m, table_value, step_m}", spec)
    step = spec.get("step_m")
    return DepthEncoding("custom", _number(spec.get("values_per_m"), path, "depth.encoding.values_per_m", True),
                         _number(spec.get("table_value"), path, "depth.encoding.table_value"),
                         None if step is None else _number(step, path, "depth.encoding.step_m", True))


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise DataError(f"{path}: no such file") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise DataError(f"{path}: not valid JSON ({exc})") from None


def _array(value: Any, path: Path, name: str, shape: tuple[int | None, ...], allow_nan: bool = False) -> np.ndarray:
    """A float array of the given shape (None = any length) from nested lists; null -> NaN if allowed."""
    try:
        arr = np.array(value, dtype=np.float64) if not allow_nan else np.array(
            json.loads(json.dumps(value).replace("null", "NaN")), dtype=np.float64)
    except (TypeError, ValueError):
        raise _fail(path, name, f"a numeric array of shape {shape}") from None
    if arr.ndim != len(shape) or any(s is not None and a != s for a, s in zip(arr.shape, shape)):
        raise _fail(path, name, f"an array of shape {tuple('*' if s is None else s for s in shape)}",
                    f"shape {arr.shape}")
    bad = ~np.isfinite(arr) if not allow_nan else np.isinf(arr)
    if bad.any():
        raise _fail(path, name, "finite values" + (" or null" if allow_nan else ""))
    return arr


def _read_depth(path: Path, quantity: str, encoding: DepthEncoding | None, camera_height: float) -> np.ndarray:
    """A depth file as heights above the table (m), -inf off cloth: `[H, W]` float64."""
    if not path.is_file():
        raise DataError(f"{path}: no such file")
    if quantity == "encoded":
        if path.suffix.lower() != ".png":
            raise _fail(path, "depth", "a .png file for depth.quantity 'encoded'", path.suffix)
        from PIL import Image

        try:
            with Image.open(path) as im:
                raw = np.array(im)
        except Exception as exc:  # PIL raises many kinds on broken files
            raise DataError(f"{path}: not a readable PNG ({exc})") from None
        if raw.dtype != np.uint8:
            raise _fail(path, "pixels", "8-bit values", str(raw.dtype))
        if raw.ndim == 3:
            if not all(np.array_equal(raw[..., 0], raw[..., c]) for c in range(1, min(raw.shape[2], 3))):
                raise _fail(path, "channels", "equal colour channels (a grey depth image)")
            raw = raw[..., 0]
        heights = encoding.decode(raw)
    else:
        if path.suffix.lower() != ".npy":
            raise _fail(path, "depth", f"a .npy file for depth.quantity {quantity!r}", path.suffix)
        try:
            raw = np.load(path, allow_pickle=False)
        except (ValueError, OSError) as exc:
            raise DataError(f"{path}: not a readable .npy array ({exc})") from None
        if raw.ndim != 2 or not np.issubdtype(raw.dtype, np.floating):
            raise _fail(path, "array", "a 2-D float array [H, W]", f"{raw.dtype} {raw.shape}")
        raw = raw.astype(np.float64)
        if np.isinf(raw).any():
            raise _fail(path, "array", "finite values or NaN for no cloth")
        heights = camera_height - raw if quantity == "distance_m" else raw
    if heights.shape[0] != heights.shape[1]:
        raise _fail(path, "shape", "a square image", heights.shape)
    covered = np.isfinite(heights)
    if not covered.any():
        raise _fail(path, "pixels", "at least one cloth pixel")
    if np.nanmin(heights) < -0.05 or np.nanmax(heights) > 2.0:
        raise _fail(path, "heights", "heights within [-0.05, 2] m above the table "
                    "(check depth.quantity and the encoding)", (float(np.nanmin(heights)), float(np.nanmax(heights))))
    return np.where(covered, heights, -np.inf)


def _parse_action(spec: Any, path: Path, n_vertices: int, frame_dt: float) -> GripperTrajectory:
    if not isinstance(spec, dict):
        raise _fail(path, "action", "a mapping with grippers and settle_frames", spec)
    dt = _number(spec.get("frame_dt", frame_dt), path, "action.frame_dt", positive=True)
    settle = spec.get("settle_frames", 0)
    if not isinstance(settle, int) or isinstance(settle, bool) or settle < 0:
        raise _fail(path, "action.settle_frames", "an integer >= 0", settle)
    grippers = spec.get("grippers")
    if not isinstance(grippers, list) or not grippers:
        raise _fail(path, "action.grippers", "a non-empty list", grippers)
    pos, act, ver = [], [], []
    for g, grip in enumerate(grippers):
        name = f"action.grippers[{g}]"
        if not isinstance(grip, dict):
            raise _fail(path, name, "a mapping with vertices, positions_m, active", grip)
        p = _array(grip.get("positions_m"), path, f"{name}.positions_m", (None, 3))
        a = grip.get("active")
        if not isinstance(a, list) or len(a) != len(p) or not all(isinstance(x, bool) for x in a):
            raise _fail(path, f"{name}.active", f"{len(p)} booleans (one per frame of positions_m)")
        v = grip.get("vertices")
        if (not isinstance(v, list) or not v or not all(isinstance(i, int) and not isinstance(i, bool) for i in v)
                or min(v) < 0 or max(v) >= n_vertices):
            raise _fail(path, f"{name}.vertices", f"a non-empty list of vertex indices in [0, {n_vertices})", v)
        pos.append(p); act.append(np.array(a, bool)); ver.append(np.array(v, np.int64))
    t = len(pos[0])
    if any(len(p) != t for p in pos) or t < 1:
        raise _fail(path, "action.grippers", "the same number (>= 1) of frames for every gripper")
    k = max(len(v) for v in ver)
    vertices = -np.ones((1, len(ver), k), np.int64)
    for g, v in enumerate(ver):
        vertices[0, g, :len(v)] = v
    return GripperTrajectory(np.stack(pos)[None], np.stack(act)[None], vertices, dt, settle)


def _parse_camera(spec: Any, path: Path, image_px: int) -> Registration:
    if not isinstance(spec, dict):
        raise _fail(path, "camera", "a mapping with centre_m, pixel_m, camera_height_m", spec)
    centre = _array(spec.get("centre_m"), path, "camera.centre_m", (2,))
    pixel = _number(spec.get("pixel_m"), path, "camera.pixel_m", positive=True)
    height = spec.get("camera_height_m")
    height = math.inf if height is None else _number(height, path, "camera.camera_height_m", positive=True)
    return Registration(centre, pixel, image_px, height)


def _parse_labels(path: Path, episode: MeasuredEpisode, template: ClothTemplate, paired: bool,
                  frame_dt: float) -> None:
    labels = _read_json(path)
    if not isinstance(labels, dict):
        raise _fail(path, "<top level>", "a JSON object", type(labels).__name__)
    n_kp = len(template.keypoints)
    if paired:
        for key in ("initial_vertices_m", "action"):
            if key not in labels:
                raise _fail(path, key, "present for a paired episode")
        episode.initial_vertices_m = _array(labels["initial_vertices_m"], path, "initial_vertices_m",
                                            (template.n_vertices, 3))
        episode.trajectory = _parse_action(labels["action"], path, template.n_vertices, frame_dt)
        if episode.heights_m is not None:
            if "camera" not in labels:
                raise _fail(path, "camera", "present when the episode has a depth image")
            episode.camera = _parse_camera(labels["camera"], path, episode.heights_m.shape[0])
    elif labels.get("camera") is not None and episode.heights_m is not None:
        episode.camera = _parse_camera(labels["camera"], path, episode.heights_m.shape[0])
    if labels.get("keypoints") is not None:
        kp = labels["keypoints"]
        if not isinstance(kp, dict):
            raise _fail(path, "keypoints", "a mapping with xyz_m and visible", kp)
        episode.keypoints_m = _array(kp.get("xyz_m"), path, "keypoints.xyz_m", (n_kp, 3), allow_nan=True)
        vis = kp.get("visible", [True] * n_kp)
        if not isinstance(vis, list) or len(vis) != n_kp or not all(isinstance(v, bool) for v in vis):
            raise _fail(path, "keypoints.visible", f"{n_kp} booleans", vis)
        episode.keypoints_visible = np.array(vis, bool)
    if labels.get("tracks") is not None:
        tr = labels["tracks"]
        if not isinstance(tr, dict):
            raise _fail(path, "tracks", "a mapping with frames and xyz_m", tr)
        frames = tr.get("frames")
        if not isinstance(frames, list) or not frames or not all(
                isinstance(f, int) and not isinstance(f, bool) and f >= 1 for f in frames):
            raise _fail(path, "tracks.frames", "a non-empty list of frame numbers >= 1", frames)
        if sorted(set(frames)) != frames:
            raise _fail(path, "tracks.frames", "strictly increasing frame numbers", frames)
        if episode.trajectory is not None and frames[-1] > episode.n_frames:
            raise _fail(path, "tracks.frames", f"frames within the episode's {episode.n_frames}", frames[-1])
        episode.track_frames = np.array(frames, np.int64)
        episode.tracks_m = _array(tr.get("xyz_m"), path, "tracks.xyz_m", (len(frames), n_kp, 3), allow_nan=True)


def load_measured(root: str | Path) -> MeasuredSet:
    """Read and validate a measured folder (format in the module docstring); errors name file and field."""
    root = Path(root)
    meta_path = root / "measured.json"
    meta = _read_json(meta_path)
    if not isinstance(meta, dict):
        raise _fail(meta_path, "<top level>", "a JSON object", type(meta).__name__)
    if meta.get("format") != FORMAT:
        raise _fail(meta_path, "format", repr(FORMAT), meta.get("format"))
    if meta.get("version") != VERSION:
        raise _fail(meta_path, "version", str(VERSION), meta.get("version"))
    kind = meta.get("kind")
    if kind not in KINDS:
        raise _fail(meta_path, "kind", f"one of {KINDS}", kind)
    template = parse_cloth(meta.get("cloth"), meta_path)
    depth = meta.get("depth", {})
    if not isinstance(depth, dict):
        raise _fail(meta_path, "depth", "a mapping with quantity (and encoding)", depth)
    quantity = depth.get("quantity")
    if quantity not in QUANTITIES:
        raise _fail(meta_path, "depth.quantity", f"one of {QUANTITIES}", quantity)
    encoding = _parse_encoding(depth.get("encoding"), meta_path) if quantity == "encoded" else None
    cam_h = depth.get("camera_height_m", AUTHORS_CAMERA_HEIGHT_EDGES * template.longest_edge)
    cam_h = math.inf if cam_h is None else _number(cam_h, meta_path, "depth.camera_height_m", positive=True)
    if quantity == "distance_m" and math.isinf(cam_h):
        raise _fail(meta_path, "depth.camera_height_m", "a finite height for depth.quantity 'distance_m'")
    noise = meta.get("noise") or {}
    if not isinstance(noise, dict):
        raise _fail(meta_path, "noise", "a mapping with depth_sigma_m and/or keypoint_sigma_m", noise)
    sig_d = None if noise.get("depth_sigma_m") is None else _number(noise["depth_sigma_m"], meta_path,
                                                                     "noise.depth_sigma_m", positive=True)
    sig_k = None if noise.get("keypoint_sigma_m") is None else _number(noise["keypoint_sigma_m"], meta_path,
                                                                        "noise.keypoint_sigma_m", positive=True)
    frame_dt = _number(meta.get("frame_dt", FRAME_DT), meta_path, "frame_dt", positive=True)
    tier = meta.get("tier", "")
    if tier not in TIERS:
        raise _fail(meta_path, "tier", f"one of {TIERS[:-1]}", tier)

    table = root / "episodes.csv"
    if not table.is_file():
        raise DataError(f"{table}: no such file")
    with table.open(newline="") as fh:
        reader = csv.DictReader(fh)
        missing = [c for c in ("episode_id", "depth", "labels") if c not in (reader.fieldnames or [])]
        if missing:
            raise _fail(table, ",".join(missing), f"columns {COLUMNS[:3]} in the header", reader.fieldnames)
        rows = list(reader)
    if not rows:
        raise _fail(table, "<rows>", "at least one episode")
    episodes, seen = [], set()
    for n, row in enumerate(rows, start=2):
        where = f"{table}:{n}"
        eid = (row.get("episode_id") or "").strip()
        if not _ID.match(eid):
            raise _fail(where, "episode_id", "letters, digits and _-. only", eid)
        if eid in seen:
            raise _fail(where, "episode_id", "a unique id", eid)
        seen.add(eid)
        split = (row.get("split") or "").strip()
        if split not in SPLITS:
            raise _fail(where, "split", "train, test or empty", split)
        row_tier = (row.get("tier") or "").strip() or tier
        if row_tier not in TIERS:
            raise _fail(where, "tier", f"one of {TIERS[:-1]} or empty", row_tier)
        ep = MeasuredEpisode(eid, split, row_tier)
        depth_file = (row.get("depth") or "").strip()
        if depth_file:
            ep.heights_m = _read_depth(root / depth_file, quantity, encoding, cam_h)
        labels_file = (row.get("labels") or "").strip()
        if labels_file:
            _parse_labels(root / labels_file, ep, template, kind == "paired", frame_dt)
        elif kind == "paired":
            raise _fail(where, "labels", "a labels file for a paired episode")
        if ep.heights_m is None and kind == "unpaired":
            raise _fail(where, "depth", "a depth image for an unpaired episode")
        if ep.heights_m is None and ep.keypoints_m is None and ep.tracks_m is None:
            raise _fail(where, "depth", "an image, keypoints or tracks (an episode measured nothing)")
        episodes.append(ep)
    sizes = {e.heights_m.shape for e in episodes if e.heights_m is not None}
    if len(sizes) > 1:
        raise _fail(table, "depth", "images of one size", sorted(sizes))
    return MeasuredSet(root, kind, template, episodes, sig_d, sig_k, frame_dt, tier, cam_h, meta)


def write_unpaired_from_release(release_root: str | Path, out: str | Path, cloth: str = "template_square",
                                split: str = "test") -> int:
    """Write the authors' real depth images of one cloth as an unpaired measured folder; returns the count.

    The release's real PNGs are 720 px, continuous (not stepped), in the authors' stated renderer
    scale (200 - 250 z template units, `render.depth` "authors_formula"); the images are copied.
    """
    from trtm_bench.data.release import load_trtm_release
    from trtm_bench.io import atomic_write_bytes, atomic_write_json, atomic_write_text

    ds = load_trtm_release(release_root, cloth, kind="real", split=split)
    out = Path(out)
    lines = [",".join(COLUMNS)]
    for i, index in enumerate(ds.indices):
        src = ds._path(index, "depth.png")
        eid = f"{cloth}_{index:06d}"
        atomic_write_bytes(out / "depth" / f"{eid}.png", src.read_bytes())
        lines.append(f"{eid},depth/{eid}.png,,,")
    atomic_write_text(out / "episodes.csv", "\n".join(lines) + "\n")
    atomic_write_json(out / "measured.json", {
        "format": FORMAT, "version": VERSION, "kind": "unpaired", "cloth": cloth,
        "depth": {"quantity": "encoded", "encoding": "authors_formula"},
        "tier": "mix", "source": f"TRTM release {cloth}/real/{split}"})
    return len(ds)
