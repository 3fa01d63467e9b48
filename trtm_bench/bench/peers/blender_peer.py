"""The Blender peer: the episode on Blender's cloth modifier, run out of process.

`bpy` usually lives in its own virtual environment, so `run_blender` writes the inputs to a folder,
runs `blender_cloth_script.py` (beside this module) there with that interpreter and reads the result.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from trtm_bench.bench.episodes import Episode
from trtm_bench.bench.peers.common import (
    PeerResult,
    PeerUnavailableError,
    _check_inputs,
    _common_notes,
    _mapping_tol,
    _mean_bend,
    _rest_placed,
    _substeps,
    _vertex_mass,
    match_vertices,
)
from trtm_bench.cloth.params import ClothParams
from trtm_bench.cloth.templates import ClothTemplate

# Blender's cloth solver measures time in frames scaled by `time_scale`, and scales gravity by
# 0.001, i.e. one solver time unit is sqrt(0.001) s; all rates are converted with this unit.
BLENDER_TIME_UNIT_S = math.sqrt(1.0e-3)

# The script run by `blender_python`; it only needs bpy and numpy. It is a file of this package, so
# that it travels with it, and is written next to its inputs at run time.
BLENDER_SCRIPT_PATH = Path(__file__).with_name("blender_cloth_script.py")
BLENDER_SCRIPT = BLENDER_SCRIPT_PATH.read_text(encoding="utf-8")


def blender_mapping(template: ClothTemplate, params: ClothParams, nsub: int,
                    frame_dt: float) -> dict[str, float]:
    """Return the Blender cloth settings (in Blender's own units) for `nsub` steps per frame.

    Blender's solver runs in time units of sqrt(0.001) s per frame (before `time_scale`), so
    stiffnesses scale with the unit squared and damping with the unit; see BLENDER_TIME_UNIT_S.
    """
    tau = BLENDER_TIME_UNIT_S
    m = _vertex_mass(template, params)
    h = float(np.mean(template.spacing))
    dt = frame_dt / nsub
    beta = dt / 2.0  # the Rayleigh damping of the other peers
    bend = _mean_bend(params)
    # Blender: structural spring k = tension / avg_len; angular hinge k = bending * len * 0.1; drag
    # force 0.01 * air_damping * v; Coulomb friction = 0.01 * friction setting.
    return {
        "quality": nsub,
        "time_scale": frame_dt / tau,
        "vertex_mass": m,
        "tension": params.stretch_stiffness * tau ** 2 * h,
        "shear": params.shear_stiffness * tau ** 2 * h,
        # A hinge between two grid cells of a plate with rigidity D has angular stiffness D.
        "bending": bend * tau ** 2 / (0.1 * h),
        "tension_damping": beta * params.stretch_stiffness * tau,
        "shear_damping": beta * params.shear_stiffness * tau,
        "bending_damping": beta * bend * tau,
        "air_damping": m * params.damping * tau / 0.01,
        "table_friction": min(80.0, 100.0 * params.friction),
        "self_friction": min(80.0, 100.0 * params.self_friction),
        "table_thickness_outer": 0.001,
        "distance_min": max(0.001, params.thickness / 2.0 - 0.001),
    }


def _grid_quads(template: ClothTemplate) -> np.ndarray:
    """Return the grid's quads `[Q, 4]` (counter-clockwise from +z), one per cell per layer."""
    r, c = np.meshgrid(np.arange(template.rows - 1), np.arange(template.cols - 1), indexing="ij")
    r, c = r.ravel(), c.ravel()
    out = [np.stack([template.index(r, c, k), template.index(r, c + 1, k),
                     template.index(r + 1, c + 1, k), template.index(r + 1, c, k)], axis=1)
           for k in range(template.layers)]
    return np.concatenate(out).astype(np.int64)


def run_blender(episode: Episode, template: ClothTemplate, params: ClothParams = ClothParams(), *,
                blender_python: str, self_collision_distance: float = 0.005,
                timestep: float = 1e-3, timeout_s: float = 3600.0) -> PeerResult:
    """Return the episode simulated by Blender's cloth modifier, run as `blender_python script in out`.

    `blender_python` is an interpreter with the `bpy` module (its own virtual environment). The
    script (blender_cloth_script.py) builds the grid as quads (so Blender's structural and shear springs are
    the project's structural and diagonal springs), a cloth modifier with self-collision at
    `self_collision_distance`, a pin group on the grasped vertex driven by a hook to an empty that
    follows the path, releases the pin through an animated vertex-weight modifier, steps every
    240 Hz frame and writes the final vertices.
    """
    exe = Path(blender_python)
    if not (exe.is_file() and os.access(exe, os.X_OK)):
        raise PeerUnavailableError(f"the blender peer needs a Python interpreter with the 'bpy' "
                                   f"package; {blender_python!r} is not an executable file")
    positions, active, hold = _check_inputs(episode, template)
    frame_dt = episode.trajectory.frame_dt
    nsub, dt = _substeps(frame_dt, timestep)
    mp = blender_mapping(template, params, nsub, frame_dt)
    init = np.asarray(episode.initial_vertices, dtype=np.float64)
    placed = _rest_placed(episode, template)
    settings = dict(mp, gravity=params.gravity, table_height=params.table_height,
                    table_half=max(1.0, 5.0 * template.longest_edge), fps=int(round(1.0 / frame_dt)),
                    fps_base=float(round(1.0 / frame_dt) * frame_dt), self_collision=True,
                    self_distance=self_collision_distance, hold_frames=hold,
                    use_rest_key=bool(np.abs(init - placed).max() > 1e-9))
    with tempfile.TemporaryDirectory(prefix="trtm_blender_") as tmp:
        script, inp, out = Path(tmp) / "trtm_blender_peer.py", Path(tmp) / "in.npz", Path(tmp) / "out.npz"
        script.write_text(BLENDER_SCRIPT)
        np.savez(inp, rest=placed, faces=_grid_quads(template), initial=init, path=positions,
                 active=active, grasped=np.int64(episode.grasped_vertex),
                 settings=np.array(json.dumps(settings)))
        try:
            proc = subprocess.run([str(exe), str(script), str(inp), str(out)], capture_output=True,
                                  text=True, timeout=timeout_s)
        except subprocess.TimeoutExpired as exc:
            raise RuntimeError(f"Blender peer timed out after {timeout_s:g} s") from exc
        if proc.returncode != 0 or not out.exists():
            tail = (proc.stderr or proc.stdout or "")[-2000:]
            if "No module named 'bpy'" in tail:
                raise PeerUnavailableError(f"the blender peer needs the 'bpy' package in {exe}")
            raise RuntimeError(f"Blender peer failed (exit {proc.returncode}): {tail}")
        res = np.load(out)
        idx = match_vertices(res["initial"], init, _mapping_tol(template))
        final = np.asarray(res["final"], dtype=np.float64)[idx]
        wall_s, setup_s = float(res["wall_s"]), float(res["setup_s"])
        steps = int(res["frames"]) * nsub
    notes = [
        f"cloth modifier on the grid's quads (Blender triangulates them for collision), quality "
        f"{nsub} ({dt * 1e3:.3f} ms), time_scale {mp['time_scale']:.4g} (solver unit sqrt(0.001) s)",
        f"tension=compression {mp['tension']:.4g}, shear {mp['shear']:.4g}, angular bending "
        f"{mp['bending']:.4g} (Blender units from {params.stretch_stiffness:g} N/m, "
        f"{params.shear_stiffness:g} N/m, D={_mean_bend(params):g} N*m)",
        f"damping beta=dt/2 on springs; air_damping {mp['air_damping']:.4g} (= damping "
        f"{params.damping:g} 1/s)",
        f"table cloth_friction {mp['table_friction']:.3g}, self_friction {mp['self_friction']:.3g} "
        "(Blender friction is 0.01 x setting, a velocity-impulse model, not exact Coulomb)",
        f"collision distance {mp['distance_min']:.4g} m + table {mp['table_thickness_outer']:g} m, "
        f"self-collision distance {self_collision_distance:g} m",
    ] + _common_notes(params, template)
    return PeerResult("blender", final, wall_s, setup_s, steps, dt, "; ".join(notes))

