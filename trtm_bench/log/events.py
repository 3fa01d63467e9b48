"""One episode as a stream of typed events, fanned out to writers that know nothing of each other.

An `Episode` checks each call's arrays (shapes, dtypes, units are metres and seconds), turns it into
one frozen event dataclass and hands that event to every writer in turn. A writer is any object with
`write(event)`, `flush()` and `close()`; the writers named in `WRITERS` are imported only when asked
for, so a user of one format does not need the other's package.

    with Episode("data/trials/dual_arm/flat/000003", metadata={"target": "flat"}, urdf=urdf_text) as ep:
        ep.observation(0, 0.0, depth_m)            # -> 000003.mcap and 000003.rrd
        ep.metrics(0, 0.0, {"coverage": 0.71})

Writers stream: nothing is kept in the `Episode`, and it asks every writer to flush each
`flush_every` events or `flush_seconds` seconds, whichever comes first, so a killed trial leaves files
readable up to the last flush.
"""

from __future__ import annotations

import importlib
import json
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, Self

import numpy as np

# Writer name -> "module:Class"; the class is built as Class(path_stem, metadata=..., urdf=...).
WRITERS: dict[str, str] = {
    "mcap": "trtm_bench.log.mcap_writer:McapWriter",
    "rerun": "trtm_bench.log.rerun_writer:RerunWriter",
}
# File suffix each writer produces next to `path_stem`.
SUFFIXES: dict[str, str] = {"mcap": ".mcap", "rerun": ".rrd"}

# Paper colouring (Fig. 4): visible vertices blue, hidden red; RGBA uint8.
VISIBLE_RGBA = (40, 90, 230, 255)
HIDDEN_RGBA = (220, 40, 40, 255)


@dataclass(frozen=True)
class Begin:
    """The episode opens: its metadata (JSON-serialisable) and the robot's URDF text, if any."""

    metadata: dict[str, Any]
    urdf: str | None = None


@dataclass(frozen=True)
class Params:
    """Trial metadata / parameters (JSON-serialisable), logged once or more, not tied to a step."""

    values: dict[str, Any]


@dataclass(frozen=True)
class Observation:
    """A camera frame. depth_m: [H, W] float32 metres (NaN = no return); color: [H, W, 3] uint8 or None."""

    step: int
    sim_time: float
    depth_m: np.ndarray
    color: np.ndarray | None = None


@dataclass(frozen=True)
class Mesh:
    """A triangle mesh in the world frame. vertices: [V, 3] float32 m; faces: [F, 3] int32; visible: [V] bool."""

    step: int
    sim_time: float
    name: str
    vertices: np.ndarray
    faces: np.ndarray
    visible: np.ndarray | None = None

    def vertex_colors(self) -> np.ndarray | None:
        """[V, 4] uint8 RGBA: visible blue, hidden red; None when visibility is unknown."""
        if self.visible is None:
            return None
        return np.where(self.visible[:, None], np.array(VISIBLE_RGBA, np.uint8), np.array(HIDDEN_RGBA, np.uint8))


@dataclass(frozen=True)
class Groups:
    """Mesh-group centres. positions: [G, 3] float32 m; visible: [G] bool; chosen: grasped group indices."""

    step: int
    sim_time: float
    positions: np.ndarray
    visible: np.ndarray
    chosen: tuple[int, ...] | None = None


@dataclass(frozen=True)
class Grippers:
    """Gripper positions. positions: [N, 3] float32 m; closed: [N] bool."""

    step: int
    sim_time: float
    positions: np.ndarray
    closed: np.ndarray


@dataclass(frozen=True)
class Joints:
    """Robot joint state. names: nq joint names; positions: [nq] float64 (rad or m, as the joint)."""

    step: int
    sim_time: float
    names: tuple[str, ...]
    positions: np.ndarray


@dataclass(frozen=True)
class Metrics:
    """Per-step scalar metrics, name -> float."""

    step: int
    sim_time: float
    values: dict[str, float]


Event = Begin | Params | Observation | Mesh | Groups | Grippers | Joints | Metrics


class Writer(Protocol):
    """What an `Episode` needs of a writer; the writer owns its file."""

    def write(self, event: Event) -> None: ...

    def flush(self) -> None: ...

    def close(self) -> None: ...


def _writer_class(name: str) -> type:
    if name not in WRITERS:
        raise ValueError(f"unknown episode writer {name!r}; expected one of {sorted(WRITERS)}")
    module, cls = WRITERS[name].split(":")
    try:
        return getattr(importlib.import_module(module), cls)
    except ModuleNotFoundError as exc:
        raise ModuleNotFoundError(f"episode writer {name!r} needs the package {exc.name!r} "
                                  f"(pip install 'trtm-bench[log]')") from exc


def _json_ready(values: dict[str, Any], what: str) -> dict[str, Any]:
    if not isinstance(values, dict):
        raise TypeError(f"{what}: expected a dict, got {type(values).__name__}")
    try:
        return json.loads(json.dumps(values, allow_nan=True, default=_json_default))
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{what}: expected JSON-serialisable values ({exc})") from None


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"{type(obj).__name__} is not JSON-serialisable")


def _array(x: Any, what: str, shape: tuple[int | None, ...], dtype: type | None, kind: str) -> np.ndarray:
    """`x` as an array of `dtype` whose shape matches `shape` (None = any), numeric kind in `kind`."""
    arr = np.asarray(x)
    if arr.ndim != len(shape) or any(s is not None and s != a for s, a in zip(shape, arr.shape)):
        want = "[" + ", ".join("*" if s is None else str(s) for s in shape) + "]"
        raise ValueError(f"{what}: expected shape {want}, got {list(arr.shape)}")
    if arr.dtype.kind not in kind:
        raise TypeError(f"{what}: expected dtype kind in {kind!r}, got {arr.dtype}")
    return np.ascontiguousarray(arr, dtype=dtype) if dtype is not None else np.ascontiguousarray(arr)


def _finite(arr: np.ndarray, what: str) -> np.ndarray:
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{what}: expected finite values, got {int((~np.isfinite(arr)).sum())} non-finite")
    return arr


def _when(step: int, sim_time: float) -> tuple[int, float]:
    if isinstance(step, bool) or not isinstance(step, (int, np.integer)) or step < 0:
        raise ValueError(f"step: expected a non-negative integer, got {step!r}")
    t = float(sim_time)
    if not math.isfinite(t) or t < 0:
        raise ValueError(f"sim_time: expected finite seconds >= 0, got {sim_time!r}")
    return int(step), t


@dataclass
class Episode:
    """An episode's event stream; a context manager that closes every writer on exit.

    Args:
        path_stem: file path without suffix; writer `w` writes `path_stem + SUFFIXES[w]`.
        writers: writer names from `WRITERS`, or writer objects (anything with write/flush/close).
        metadata: JSON-serialisable description of the episode (trial, seed, parameters...).
        urdf: the robot's URDF text, or None for an episode without a robot.
        flush_every: ask writers to flush after this many events.
        flush_seconds: ... or when this many seconds have passed since the last flush.
    """

    path_stem: str | Path
    writers: Sequence[str | Writer] = ("mcap", "rerun")
    metadata: dict[str, Any] = field(default_factory=dict)
    urdf: str | None = None
    flush_every: int = 64
    flush_seconds: float = 2.0

    def __post_init__(self) -> None:
        self.path_stem = Path(self.path_stem)
        if self.path_stem.suffix in SUFFIXES.values():
            raise ValueError(f"path_stem {self.path_stem}: expected a path without the {self.path_stem.suffix} suffix")
        if self.urdf is not None and not isinstance(self.urdf, str):
            raise TypeError(f"urdf: expected URDF text (str) or None, got {type(self.urdf).__name__}")
        metadata = _json_ready(self.metadata, "metadata")
        if self.flush_every < 1:
            raise ValueError(f"flush_every: expected >= 1, got {self.flush_every}")
        self.path_stem.parent.mkdir(parents=True, exist_ok=True)
        self._writers: list[Writer] = []
        try:
            for w in self.writers:
                if isinstance(w, str):
                    w = _writer_class(w)(self.path_stem, metadata=metadata, urdf=self.urdf)
                self._writers.append(w)
        except BaseException:
            self.close()
            raise
        self._closed = False
        self._since_flush = 0
        self._last_flush = time.monotonic()
        self.n_events = 0
        self._emit(Begin(metadata=metadata, urdf=self.urdf))

    # -- context manager -------------------------------------------------------------------------
    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def paths(self) -> list[Path]:
        """The files the named writers produce (writer objects passed in are not listed)."""
        return [self.path_stem.with_name(self.path_stem.name + SUFFIXES[w]) for w in self.writers
                if isinstance(w, str)]

    # -- the events ------------------------------------------------------------------------------
    def params(self, values: dict[str, Any]) -> None:
        """Log trial metadata / parameters (JSON-serialisable)."""
        self._emit(Params(values=_json_ready(values, "params")))

    def observation(self, step: int, sim_time: float, depth_m: np.ndarray, color: np.ndarray | None = None) -> None:
        """Log a camera frame: depth_m [H, W] metres (NaN or 0 = no return), color [H, W, 3] uint8."""
        step, t = _when(step, sim_time)
        depth = _array(depth_m, "depth_m", (None, None), np.float32, "fiu")
        if color is not None:
            color = _array(color, "color", (depth.shape[0], depth.shape[1], 3), None, "u")
            if color.dtype != np.uint8:
                raise TypeError(f"color: expected uint8, got {color.dtype}")
        self._emit(Observation(step, t, depth, color))

    def mesh(self, step: int, sim_time: float, name: str, vertices: np.ndarray, faces: np.ndarray,
             visible: np.ndarray | None = None) -> None:
        """Log a triangle mesh `name` (e.g. "reconstructed", "simulated"): vertices [V, 3] m, faces [F, 3]."""
        step, t = _when(step, sim_time)
        if not isinstance(name, str) or not name or not name.replace("_", "").isalnum():
            raise ValueError(f"mesh name: expected letters, digits and '_', got {name!r}")
        verts = _finite(_array(vertices, f"mesh {name} vertices", (None, 3), np.float32, "fiu"),
                        f"mesh {name} vertices")
        tris = _array(faces, f"mesh {name} faces", (None, 3), np.int32, "iu")
        if tris.size and (tris.min() < 0 or tris.max() >= len(verts)):
            raise ValueError(f"mesh {name} faces: expected indices in [0, {len(verts)}), "
                             f"got [{tris.min()}, {tris.max()}]")
        if visible is not None:
            visible = _array(visible, f"mesh {name} visible", (len(verts),), bool, "b")
        self._emit(Mesh(step, t, name, verts, tris, visible))

    def groups(self, step: int, sim_time: float, positions: np.ndarray, visible: np.ndarray,
               chosen: tuple[int, ...] | None = None) -> None:
        """Log mesh-group centres [G, 3] m, their visibility [G] and the chosen (grasped) indices."""
        step, t = _when(step, sim_time)
        pos = _finite(_array(positions, "groups positions", (None, 3), np.float32, "fiu"), "groups positions")
        vis = _array(visible, "groups visible", (len(pos),), bool, "b")
        if chosen is not None:
            chosen = tuple(int(i) for i in chosen)
            if any(not 0 <= i < len(pos) for i in chosen):
                raise ValueError(f"groups chosen: expected indices in [0, {len(pos)}), got {chosen}")
        self._emit(Groups(step, t, pos, vis, chosen))

    def grippers(self, step: int, sim_time: float, positions: np.ndarray, closed: np.ndarray) -> None:
        """Log gripper positions [N, 3] m and whether each is closed [N]."""
        step, t = _when(step, sim_time)
        pos = _finite(_array(positions, "grippers positions", (None, 3), np.float32, "fiu"), "grippers positions")
        shut = _array(closed, "grippers closed", (len(pos),), bool, "b")
        self._emit(Grippers(step, t, pos, shut))

    def joints(self, step: int, sim_time: float, names: Sequence[str], positions: np.ndarray) -> None:
        """Log the robot's joint positions [nq] (rad for revolute, m for prismatic joints), one per name."""
        step, t = _when(step, sim_time)
        names = tuple(str(n) for n in names)
        q = _finite(_array(positions, "joints positions", (len(names),), np.float64, "fiu"), "joints positions")
        self._emit(Joints(step, t, names, q))

    def metrics(self, step: int, sim_time: float, values: dict[str, float]) -> None:
        """Log per-step scalar metrics (name -> float; NaN allowed for 'not defined at this step')."""
        step, t = _when(step, sim_time)
        if not isinstance(values, dict):
            raise TypeError(f"metrics: expected a dict of name -> float, got {type(values).__name__}")
        clean: dict[str, float] = {}
        for key, value in values.items():
            if not isinstance(key, str) or not key or not key.replace("_", "").replace(".", "").isalnum():
                raise ValueError(f"metrics: expected names of letters, digits, '_' and '.', got {key!r}")
            try:
                clean[key] = float(value)
            except (TypeError, ValueError):
                raise TypeError(f"metrics[{key!r}]: expected a number, got {value!r}") from None
        self._emit(Metrics(step, t, clean))

    # -- plumbing --------------------------------------------------------------------------------
    def _emit(self, event: Event) -> None:
        if getattr(self, "_closed", True):
            raise RuntimeError(f"episode {self.path_stem}: logged to after close()")
        for w in self._writers:
            w.write(event)
        self.n_events += 1
        self._since_flush += 1
        if self._since_flush >= self.flush_every or time.monotonic() - self._last_flush >= self.flush_seconds:
            self.flush()

    def flush(self) -> None:
        """Ask every writer to make what it has been given readable on disk."""
        for w in self._writers:
            w.flush()
        self._since_flush = 0
        self._last_flush = time.monotonic()

    def close(self) -> None:
        """Close every writer (each finishes its file); safe to call twice."""
        self._closed = True
        errors = []
        for w in getattr(self, "_writers", []):
            try:
                w.close()
            except Exception as exc:  # noqa: BLE001  close the others before reporting
                errors.append(exc)
        self._writers = []
        if errors:
            raise errors[0]
