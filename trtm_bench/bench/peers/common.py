"""What every peer shares: the result record, engine availability, input checks, substeps, vertex
matching by position and the common parameter lumping (uniform vertex mass, isotropic bending)."""

from __future__ import annotations

import importlib
import importlib.util
import math
import os
import subprocess
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType

import numpy as np
from scipy.spatial import cKDTree

from trtm_bench.bench.episodes import Episode
from trtm_bench.cloth.params import ClothParams
from trtm_bench.cloth.templates import ClothTemplate

ENGINES = ("pybullet", "mujoco", "blender")


class PeerUnavailableError(ImportError):
    """A peer engine is not installed (or not reachable) here."""


@dataclass
class PeerResult:
    """One episode simulated by a peer engine.

    Shapes: final_vertices `[V, 3]` float64 metres, in the template's vertex order.
    """

    engine: str
    final_vertices: np.ndarray
    wall_s: float
    setup_s: float
    sim_steps: int
    timestep: float
    notes: str


_PACKAGES = {"pybullet": "pybullet", "mujoco": "mujoco"}


def _require(engine: str) -> ModuleType:
    """Return the engine's Python module, or raise PeerUnavailableError naming the package."""
    package = _PACKAGES[engine]
    try:
        return importlib.import_module(package)
    except ImportError as exc:
        raise PeerUnavailableError(
            f"the {engine} peer needs the '{package}' package, which does not import here "
            f"({exc}); install it with `pip install {package}` or `pip install trtm-bench[peers]`"
        ) from exc


def available_engines(blender_python: str | None = None) -> dict[str, bool]:
    """Return which peers can run here: `{"pybullet": bool, "mujoco": bool, "blender": bool}`.

    pybullet and MuJoCo count as available when their package is importable (checked without
    importing it). Blender is available only when `blender_python` names an executable interpreter
    in which `import bpy` succeeds; without a path it is reported False.
    """
    out = {name: importlib.util.find_spec(pkg) is not None for name, pkg in _PACKAGES.items()}
    out["blender"] = False
    if blender_python:
        exe = Path(blender_python)
        if exe.is_file() and os.access(exe, os.X_OK):
            try:
                # bpy takes seconds to import; a generous timeout keeps a broken install from hanging.
                proc = subprocess.run([str(exe), "-c", "import bpy"], capture_output=True, timeout=300)
                out["blender"] = proc.returncode == 0
            except (OSError, subprocess.TimeoutExpired):
                out["blender"] = False
    return out


def _check_inputs(episode: Episode, template: ClothTemplate) -> tuple[np.ndarray, np.ndarray, int]:
    """Return the gripper path `[T, 3]`, active flags `[T]` and hold length, after validation."""
    init = np.asarray(episode.initial_vertices, dtype=np.float64)
    if init.shape != (template.n_vertices, 3):
        raise ValueError(f"episode {episode.name}: initial_vertices has shape {init.shape}, expected "
                         f"({template.n_vertices}, 3) for template {template.name}")
    if not np.isfinite(init).all():
        raise ValueError(f"episode {episode.name}: initial_vertices must be finite")
    if len(template.stitches):
        # Seams would need engine-specific point constraints between the layers; none is built.
        raise NotImplementedError(f"template {template.name}: peers do not model seams (stitches)")
    v = episode.grasped_vertex
    if not 0 <= v < template.n_vertices:
        raise ValueError(f"episode {episode.name}: grasped vertex {v} outside [0, {template.n_vertices})")
    positions, active = episode.gripper_path()
    hold = int(np.argmin(active)) if not active.all() else len(active)
    # The peers pin one vertex for one interval starting at frame 0: a re-grasp would need the
    # grasp offset re-frozen mid-episode, which none of the episodes use.
    if active[hold:].any():
        raise ValueError(f"episode {episode.name}: peers support one grasp interval from frame 0, "
                         f"got active flags that turn on again after frame {hold}")
    return np.asarray(positions, dtype=np.float64), np.asarray(active, dtype=bool), hold


def _substeps(frame_dt: float, timestep: float) -> tuple[int, float]:
    """Return (substeps per frame, physics step) with the step no longer than `timestep`."""
    if not timestep > 0:
        raise ValueError(f"timestep must be > 0, got {timestep!r}")
    n = max(1, math.ceil(frame_dt / timestep - 1e-9))
    return n, frame_dt / n


def _substep_targets(positions: np.ndarray, t: int, n: int) -> np.ndarray:
    """Gripper targets `[n, 3]` for the substeps of frame t: linear from frame t-1 to frame t."""
    prev = positions[max(t - 1, 0)]
    s = np.arange(1, n + 1, dtype=np.float64)[:, None] / n
    return prev + s * (positions[t] - prev)


def match_vertices(engine_xyz: np.ndarray, template_xyz: np.ndarray, tol: float) -> np.ndarray:
    """Return `idx [V]` with `engine_xyz[idx[i]]` the engine vertex at template vertex i.

    Matching is by nearest neighbour on the same (initial) state; it must be a bijection with every
    pair closer than `tol` metres, otherwise ValueError.
    """
    engine_xyz = np.asarray(engine_xyz, dtype=np.float64)
    template_xyz = np.asarray(template_xyz, dtype=np.float64)
    if engine_xyz.shape != template_xyz.shape:
        raise ValueError(f"vertex mapping: engine has {engine_xyz.shape[0]} vertices, template "
                         f"{template_xyz.shape[0]}")
    dist, idx = cKDTree(engine_xyz).query(template_xyz)
    if np.unique(idx).size != idx.size:
        raise ValueError(f"vertex mapping is not a bijection: {idx.size - np.unique(idx).size} engine "
                         "vertices matched twice")
    if dist.max() > tol:
        raise ValueError(f"vertex mapping: worst match {dist.max():.3g} m exceeds {tol:.3g} m")
    return idx.astype(np.int64)


def _mapping_tol(template: ClothTemplate) -> float:
    """Return the largest accepted mapping distance, m (a thousandth of the grid spacing)."""
    return 1e-3 * min(template.spacing)


def _vertex_mass(template: ClothTemplate, params: ClothParams) -> float:
    """Return the mass of one vertex, kg (the peers lump the mass uniformly)."""
    return params.areal_density * template.area / template.n_vertices


def _mean_bend(params: ClothParams) -> float:
    """Return the isotropic bending rigidity used by the peers, N*m."""
    return 0.5 * (params.bend_rigidity_warp + params.bend_rigidity_weft)


def _rest_placed(episode: Episode, template: ClothTemplate) -> np.ndarray:
    """Return the rest mesh translated onto the initial state's centroid: `[V, 3]`."""
    rest = template.vertices_rest
    return rest + (np.asarray(episode.initial_vertices).mean(axis=0) - rest.mean(axis=0))


def _common_notes(params: ClothParams, template: ClothTemplate) -> list[str]:
    """Return the approximations every peer shares."""
    notes = [f"uniform vertex mass {_vertex_mass(template, params):.4g} kg (project lumps by area)"]
    if params.bend_rigidity_warp != params.bend_rigidity_weft:
        notes.append("bending made isotropic (mean of warp and weft)")
    if params.air_drag > 0:
        notes.append(f"air_drag={params.air_drag} not modelled")
    return notes
