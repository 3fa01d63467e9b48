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

Everything is checked before it is used: paths in ``episodes.csv`` must stay inside the folder
(symlinks included), files must be regular files within size bounds, JSON nesting is bounded before
parsing, ``.npy`` headers are checked before their data is read (`data.npy.read_npy`), and every
count, duration and size has an upper bound (the ``MAX_*`` constants below, "Bounds" in the doc).
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import re
import stat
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
from trtm_bench.data.checks import field_error, regular_file
from trtm_bench.data.npy import read_npy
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

# Upper bounds on what a folder may state (docs/measured_format.md, "Bounds"): far above any rig's data and
# the paper's (21 x 21 templates, 720 px images, episodes of seconds at 240 Hz), low enough that a malformed
# or hostile folder cannot make the importer or the simulator exhaust memory or run for days.
MAX_JSON_BYTES = 64 << 20        # one measured.json or labels file
MAX_CSV_BYTES = 64 << 20         # episodes.csv
MAX_JSON_DEPTH = 16              # nesting of [ and {; the format needs 5 (tracks.xyz_m)
MAX_EPISODES = 100_000           # rows of episodes.csv
MAX_ID_CHARS = 128               # episode_id
MAX_IMAGE_PX = 4096              # side of a depth image
MAX_TOTAL_PIXELS = 1 << 30       # all images of a folder together (8 GiB as float64 heights)
MAX_GRID_SIDE = 101              # vertices along a cloth side (the Table-1 templates have 21)
MAX_CLOTH_SIZE_M = 5.0           # cloth.side_m, size_x_m, size_y_m
MAX_PROGRAMME_FRAMES = 72_000    # frames of a gripper programme (positions_m rows): 5 min at 240 Hz
MAX_SETTLE_FRAMES = 72_000       # action.settle_frames
MAX_EPISODE_FRAMES = MAX_PROGRAMME_FRAMES + MAX_SETTLE_FRAMES  # tracks.frames (also without an action)
MAX_GRIPPERS = 8                 # action.grippers (the rig is dual-arm)
FRAME_DT_RANGE_S = (1e-4, 0.1)   # frame_dt, action.frame_dt: 10 kHz to 10 Hz
MAX_COORD_M = 10.0               # |x|, |y|, |z| of every position (vertices, grippers, keypoints, camera centre)
MAX_CAMERA_HEIGHT_M = 10.0       # depth.camera_height_m, camera.camera_height_m
MAX_PIXEL_M = 0.1                # camera.pixel_m
MAX_NOISE_SIGMA_M = 0.1          # noise.depth_sigma_m, noise.keypoint_sigma_m
MAX_VALUES_PER_M = 1e5           # depth.encoding.values_per_m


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
    """A validated measured folder: its kind, cloth, stated noise and episodes.

    depth_sigma_m, keypoint_sigma_m: the rig's stated noise, m (None: not stated); frame_dt: one frame
    of the episodes and of their replay, s; camera_height_m: the depth camera's height above the
    table, m (inf: orthographic); tier: the tier of unpaired observations ("" when not stated); meta:
    measured.json.
    """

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
        """Side of the episodes' depth images, px (0 without images or with images of several sizes)."""
        sizes = {e.heights_m.shape[0] for e in self.episodes if e.heights_m is not None}
        return sizes.pop() if len(sizes) == 1 else 0

    def registration(self, image_px: int | None = None) -> Registration:
        """The paper's registered camera for this cloth (unpaired images): centred, 2:3 scale."""
        px = image_px or self.image_px
        return registered_view(self.template, px, self.camera_height_m / self.template.longest_edge)


_fail = field_error


def _number(value: Any, path: Path | str, name: str, positive: bool = False, low: float | None = None,
            high: float | None = None) -> float:
    """A finite JSON number (> 0 if `positive`, within [low, high] where given)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise _fail(path, name, "a finite number", value)
    try:
        number = float(value)
    except OverflowError:  # an integer literal of hundreds of digits
        raise _fail(path, name, "a finite number", f"an integer of {len(str(value))} digits") from None
    if not math.isfinite(number):
        raise _fail(path, name, "a finite number", value)
    if positive and number <= 0:
        raise _fail(path, name, "a number > 0", value)
    if (low is not None and number < low) or (high is not None and number > high):
        lo = ("(0" if positive else "(-inf") if low is None else f"[{low:g}"
        hi = "inf)" if high is None else f"{high:g}]"
        raise _fail(path, name, f"a number in {lo}, {hi}", value)
    return number


def _count(value: Any, path: Path | str, name: str, low: int, high: int) -> int:
    """An integer within [low, high] (JSON booleans are not integers)."""
    if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
        shown = f"an integer of {len(str(value))} digits" if isinstance(value, int) and abs(value) > 10 ** 30 else value
        raise _fail(path, name, f"an integer in [{low}, {high}]", shown)
    return value


def _read_bounded(path: Path, max_bytes: int) -> bytes:
    """The bytes of a regular file of at most `max_bytes` (a folder, FIFO or device is refused unread)."""
    regular_file(path, "a regular file", max_bytes)
    with open(path, "rb") as fh:
        data = fh.read(max_bytes + 1)
    if len(data) > max_bytes:
        raise _fail(path, "file", f"at most {max_bytes} bytes", "a file still growing past it")
    return data


def _inside(root: Path, value: str, where: str, field_name: str) -> Path:
    """`root / value` for a path the format states relative to the folder, refused if it leaves it.

    Absolute paths, `..` steps out of the folder and symlinks (of the file or of a folder on its way)
    that resolve outside it are refused, so a folder reads only its own files.
    """
    expected = f"a path relative to the folder {root} that stays inside it (no absolute path, '..' or symlink out)"
    if "\x00" in value or Path(value).is_absolute():
        raise _fail(where, field_name, expected, value)
    path = root / value
    try:
        resolved, base = path.resolve(), root.resolve()
    except (OSError, RuntimeError, ValueError):  # a symlink loop
        raise _fail(where, field_name, expected + " (a resolvable path)", value) from None
    if not resolved.is_relative_to(base):
        raise _fail(where, field_name, expected, f"{value} -> {resolved}")
    return path


def parse_cloth(spec: Any, path: Path) -> ClothTemplate:
    """The template a `cloth` field names (a Table-1 name or a shape with sizes)."""
    if isinstance(spec, str):
        if spec not in TEMPLATES:
            raise _fail(path, "cloth", f"one of {sorted(TEMPLATES)} or a shape mapping", spec)
        return get_template(spec)
    if not isinstance(spec, dict) or spec.get("shape") not in ("square", "rectangle"):
        raise _fail(path, "cloth", "a template name or {'shape': 'square'|'rectangle', ...}", spec)
    if spec["shape"] == "square":
        side = _number(spec.get("side_m"), path, "cloth.side_m", positive=True, high=MAX_CLOTH_SIZE_M)
        res = _count(spec.get("resolution", 21), path, "cloth.resolution", 3, MAX_GRID_SIDE)
        return square(side, res, name=f"square_{side:g}m_{res}")
    sx = _number(spec.get("size_x_m"), path, "cloth.size_x_m", positive=True, high=MAX_CLOTH_SIZE_M)
    sy = _number(spec.get("size_y_m"), path, "cloth.size_y_m", positive=True, high=MAX_CLOTH_SIZE_M)
    spacing = _number(spec.get("spacing_m", 0.015), path, "cloth.spacing_m", positive=True)
    if max(sx, sy) / spacing + 1 > MAX_GRID_SIDE + 0.5:
        raise _fail(path, "cloth.spacing_m", f"a spacing giving at most {MAX_GRID_SIDE} vertices along a side "
                    f"(>= {max(sx, sy) / MAX_GRID_SIDE:.4g} m for this size)", spacing)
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
    return DepthEncoding("custom", _number(spec.get("values_per_m"), path, "depth.encoding.values_per_m", True,
                                           high=MAX_VALUES_PER_M),
                         _number(spec.get("table_value"), path, "depth.encoding.table_value", low=0, high=255),
                         None if step is None else _number(step, path, "depth.encoding.step_m", True, high=1.0))


_JSON_STRING = re.compile(r'"(?:[^"\\]|\\.)*"')
_JSON_TOKEN = re.compile(r'"(?:[^"\\]|\\.)*"|[\[\]{}:]')


def _json_depth(text: str) -> int:
    """The deepest nesting of arrays and objects in a JSON text (strings skipped), without parsing it."""
    codes = np.frombuffer(_JSON_STRING.sub('""', text).encode("utf-8"), np.uint8)
    steps = (np.isin(codes, (ord("["), ord("{"))).astype(np.int32)
             - np.isin(codes, (ord("]"), ord("}"))).astype(np.int32))
    return int(np.cumsum(steps).max(initial=0))


def _deep_field(text: str, limit: int) -> str:
    """The object keys on the way to the first point nested deeper than `limit` (a dotted field name)."""
    stack: list[list[Any]] = []  # [bracket, key of the member being read]
    last = None
    for match in _JSON_TOKEN.finditer(text):
        token = match.group()
        if token[0] == '"':
            last = token
        elif token == ":":
            if stack and stack[-1][0] == "{" and last is not None:
                try:
                    stack[-1][1] = json.loads(last)
                except ValueError:
                    stack[-1][1] = last
        elif token in "[{":
            stack.append([token, None])
            if len(stack) > limit:
                break
        elif stack:
            stack.pop()
    keys = [str(key) for bracket, key in stack if bracket == "{" and key is not None]
    return ".".join(keys) or "<top level>"


def _read_json(path: Path) -> Any:
    """A JSON file of at most MAX_JSON_BYTES, nested at most MAX_JSON_DEPTH deep (checked before parsing)."""
    data = _read_bounded(path, MAX_JSON_BYTES)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise DataError(f"{path}: not valid JSON (not UTF-8 text: byte {data[exc.start]:#04x} at offset "
                        f"{exc.start})") from None
    if _json_depth(text) > MAX_JSON_DEPTH:
        raise _fail(path, _deep_field(text, MAX_JSON_DEPTH), f"JSON nested at most {MAX_JSON_DEPTH} levels deep "
                    "(the format needs 5)", "deeper nesting")
    try:
        return json.loads(text)
    except ValueError as exc:  # JSONDecodeError, and integers past Python's digit limit
        raise DataError(f"{path}: not valid JSON ({exc})") from None


def _array(value: Any, path: Path, name: str, shape: tuple[int | None, ...], allow_nan: bool = False,
           max_rows: int | None = None, max_abs: float | None = MAX_COORD_M) -> np.ndarray:
    """A float array of the given shape (None = any length, at most `max_rows` for the first axis) from
    nested lists, every value within [-max_abs, max_abs]; null -> NaN if allowed."""
    if max_rows is not None and isinstance(value, list) and len(value) > max_rows:
        raise _fail(path, name, f"at most {max_rows} rows", f"{len(value)} rows")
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
    if max_abs is not None and (np.abs(arr) > max_abs).any():
        raise _fail(path, name, f"coordinates within [-{max_abs:g}, {max_abs:g}] m", float(np.nanmax(np.abs(arr))))
    return arr


def _read_depth(path: Path, quantity: str, encoding: DepthEncoding | None, camera_height: float) -> np.ndarray:
    """A depth file as heights above the table (m), -inf off cloth: `[H, W]` float64.

    Both kinds are checked before their pixels are decoded: a `.png` by its mode and size, a `.npy`
    by its header (`data.npy.read_npy`: 2-D, float, sides <= MAX_IMAGE_PX, no pickles)."""
    try:
        regular = stat.S_ISREG(os.stat(path).st_mode)
    except (OSError, ValueError):
        raise DataError(f"{path}: no such file") from None
    if not regular:
        raise _fail(path, "file", "a regular file", "a folder or special file")
    if quantity == "encoded":
        if path.suffix.lower() != ".png":
            raise _fail(path, "depth", "a .png file for depth.quantity 'encoded'", path.suffix)
        from PIL import Image

        try:
            with Image.open(path) as im:
                if im.format != "PNG":
                    raise _fail(path, "format", "a PNG image", im.format)
                if im.mode not in ("L", "RGB", "RGBA"):
                    raise _fail(path, "mode", "an 8-bit grey (L) or RGB(A) image with equal colour channels", im.mode)
                if max(im.size) > MAX_IMAGE_PX:
                    raise _fail(path, "size", f"an image of at most {MAX_IMAGE_PX} x {MAX_IMAGE_PX} px", im.size)
                raw = np.array(im)
        except DataError:
            raise
        except Exception as exc:  # PIL raises many kinds on broken files
            raise _fail(path, "file", "a readable PNG image", str(exc)) from None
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
        raw = read_npy(path, ndim=2, max_side=MAX_IMAGE_PX, kinds="f", field_name="array").astype(np.float64)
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
    dt = _number(spec.get("frame_dt", frame_dt), path, "action.frame_dt", low=FRAME_DT_RANGE_S[0],
                 high=FRAME_DT_RANGE_S[1])
    settle = _count(spec.get("settle_frames", 0), path, "action.settle_frames", 0, MAX_SETTLE_FRAMES)
    grippers = spec.get("grippers")
    if not isinstance(grippers, list) or not grippers:
        raise _fail(path, "action.grippers", "a non-empty list", grippers)
    if len(grippers) > MAX_GRIPPERS:
        raise _fail(path, "action.grippers", f"at most {MAX_GRIPPERS} grippers", f"{len(grippers)} grippers")
    pos, act, ver = [], [], []
    for g, grip in enumerate(grippers):
        name = f"action.grippers[{g}]"
        if not isinstance(grip, dict):
            raise _fail(path, name, "a mapping with vertices, positions_m, active", grip)
        p = _array(grip.get("positions_m"), path, f"{name}.positions_m", (None, 3), max_rows=MAX_PROGRAMME_FRAMES)
        a = grip.get("active")
        if not isinstance(a, list) or len(a) != len(p) or not all(isinstance(x, bool) for x in a):
            raise _fail(path, f"{name}.active", f"{len(p)} booleans (one per frame of positions_m)")
        v = grip.get("vertices")
        if (not isinstance(v, list) or not v or not all(isinstance(i, int) and not isinstance(i, bool) for i in v)
                or min(v) < 0 or max(v) >= n_vertices or len(set(v)) != len(v)):
            shown = v if not isinstance(v, list) or len(v) <= 20 else f"a list of {len(v)} values"
            raise _fail(path, f"{name}.vertices", f"a non-empty list of distinct vertex indices in [0, {n_vertices})",
                        shown)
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
    pixel = _number(spec.get("pixel_m"), path, "camera.pixel_m", positive=True, high=MAX_PIXEL_M)
    height = spec.get("camera_height_m")
    height = math.inf if height is None else _number(height, path, "camera.camera_height_m", positive=True,
                                                     high=MAX_CAMERA_HEIGHT_M)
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
                isinstance(f, int) and not isinstance(f, bool) and 1 <= f <= MAX_EPISODE_FRAMES for f in frames):
            shown = frames if not isinstance(frames, list) or len(frames) <= 20 else f"a list of {len(frames)} values"
            raise _fail(path, "tracks.frames", f"a non-empty list of frame numbers in [1, {MAX_EPISODE_FRAMES}]",
                        shown)
        if sorted(set(frames)) != frames:
            shown = frames if len(frames) <= 20 else f"a list of {len(frames)} values"
            raise _fail(path, "tracks.frames", "strictly increasing frame numbers", shown)
        if episode.trajectory is not None and frames[-1] > episode.n_frames:
            raise _fail(path, "tracks.frames", f"frames within the episode's {episode.n_frames}", frames[-1])
        episode.track_frames = np.array(frames, np.int64)
        episode.tracks_m = _array(tr.get("xyz_m"), path, "tracks.xyz_m", (len(frames), n_kp, 3), allow_nan=True)


def _read_table(table: Path) -> list[tuple[int, dict[str, str]]]:
    """The rows of ``episodes.csv`` with their line numbers (UTF-8, a BOM allowed; bounded in size and rows)."""
    data = _read_bounded(table, MAX_CSV_BYTES).removeprefix(b"\xef\xbb\xbf")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:  # name the line and the column of the first bad byte
        line = data[:exc.start].count(b"\n") + 1
        start = data.rfind(b"\n", 0, exc.start) + 1
        column = max(len(next(csv.reader([data[start:exc.start].decode("utf-8")]), [])), 1) - 1
        header = next(csv.reader([data.split(b"\n", 1)[0].decode("utf-8", "replace")]), [])
        name = header[column] if line > 1 and column < len(header) else f"column {column + 1}"
        raise _fail(f"{table}:{line}", name, "UTF-8 text", f"byte {data[exc.start]:#04x}") from None
    reader = csv.DictReader(io.StringIO(text, newline=""))
    rows = []
    try:
        missing = [c for c in ("episode_id", "depth", "labels") if c not in (reader.fieldnames or [])]
        if missing:
            raise _fail(table, ",".join(missing), f"columns {COLUMNS[:3]} in the header", reader.fieldnames)
        for row in reader:
            if len(rows) == MAX_EPISODES:
                raise _fail(table, "<rows>", f"at most {MAX_EPISODES} episodes", "more")
            rows.append((reader.line_num, row))
    except csv.Error as exc:  # e.g. a field past the csv module's size limit; line_num counts the lines read before
        raise _fail(f"{table}:{reader.line_num + 1}", "<row>", "a CSV row of the documented columns", str(exc)) from None
    if not rows:
        raise _fail(table, "<rows>", "at least one episode")
    return rows


def read_header(root: Path) -> tuple[Path, dict[str, Any]]:
    """`root/measured.json` (inside the folder, bounded, nesting checked) and its content, a JSON object of
    this format and version; any kind (paired, unpaired, meshes)."""
    meta_path = _inside(root, "measured.json", str(root), "measured.json")
    meta = _read_json(meta_path)
    if not isinstance(meta, dict):
        raise _fail(meta_path, "<top level>", "a JSON object", type(meta).__name__)
    if meta.get("format") != FORMAT:
        raise _fail(meta_path, "format", repr(FORMAT), meta.get("format"))
    if meta.get("version") != VERSION:
        raise _fail(meta_path, "version", str(VERSION), meta.get("version"))
    return meta_path, meta


def load_measured(root: str | Path) -> MeasuredSet:
    """Read and validate a measured folder (format in the module docstring); errors name file and field."""
    root = Path(root)
    meta_path, meta = read_header(root)
    kind = meta.get("kind")
    if kind == "meshes":
        raise _fail(meta_path, "kind", f"one of {KINDS} for the gap analysis (a meshes folder of final cloth meshes "
                                       "is read by gap.meshes.load_measured_meshes and `trtm-bench calibrate "
                                       "compare`; docs/measured_meshes.md)", kind)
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
    cam_h = math.inf if cam_h is None else _number(cam_h, meta_path, "depth.camera_height_m", positive=True,
                                                   high=MAX_CAMERA_HEIGHT_M)
    if quantity == "distance_m" and math.isinf(cam_h):
        raise _fail(meta_path, "depth.camera_height_m", "a finite height for depth.quantity 'distance_m'")
    noise = meta.get("noise") or {}
    if not isinstance(noise, dict):
        raise _fail(meta_path, "noise", "a mapping with depth_sigma_m and/or keypoint_sigma_m", noise)
    sig_d = None if noise.get("depth_sigma_m") is None else _number(
        noise["depth_sigma_m"], meta_path, "noise.depth_sigma_m", positive=True, high=MAX_NOISE_SIGMA_M)
    sig_k = None if noise.get("keypoint_sigma_m") is None else _number(
        noise["keypoint_sigma_m"], meta_path, "noise.keypoint_sigma_m", positive=True, high=MAX_NOISE_SIGMA_M)
    frame_dt = _number(meta.get("frame_dt", FRAME_DT), meta_path, "frame_dt", low=FRAME_DT_RANGE_S[0],
                       high=FRAME_DT_RANGE_S[1])
    tier = meta.get("tier", "")
    if tier not in TIERS:
        raise _fail(meta_path, "tier", f"one of {TIERS[:-1]}", tier)

    table = _inside(root, "episodes.csv", str(root), "episodes.csv")
    rows = _read_table(table)
    episodes, seen, pixels, size = [], set(), 0, None
    for n, row in rows:
        where = f"{table}:{n}"
        eid = (row.get("episode_id") or "").strip()
        if len(eid) > MAX_ID_CHARS:
            raise _fail(where, "episode_id", f"at most {MAX_ID_CHARS} characters", f"{len(eid)} characters")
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
            ep.heights_m = _read_depth(_inside(root, depth_file, where, "depth"), quantity, encoding, cam_h)
            if size is not None and ep.heights_m.shape != size:
                raise _fail(where, "depth", f"images of one size ({size[0]} x {size[1]} px, as the first)",
                            ep.heights_m.shape)
            size = ep.heights_m.shape
            pixels += ep.heights_m.size
            if pixels > MAX_TOTAL_PIXELS:
                raise _fail(where, "depth", f"at most {MAX_TOTAL_PIXELS} pixels in all images of a folder",
                            f"{pixels} up to this row")
        labels_file = (row.get("labels") or "").strip()
        if labels_file:
            _parse_labels(_inside(root, labels_file, where, "labels"), ep, template, kind == "paired", frame_dt)
        elif kind == "paired":
            raise _fail(where, "labels", "a labels file for a paired episode")
        if ep.heights_m is None and kind == "unpaired":
            raise _fail(where, "depth", "a depth image for an unpaired episode")
        if ep.heights_m is None and ep.keypoints_m is None and ep.tracks_m is None:
            raise _fail(where, "depth", "an image, keypoints or tracks (an episode measured nothing)")
        episodes.append(ep)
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
