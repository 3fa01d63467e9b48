"""Peer engines: the benchmark episodes run in pybullet, MuJoCo and Blender on the template's own mesh.

Each `run_*` function takes an `Episode` (initial state plus one gripper programme), the
`ClothTemplate` it was built from and the `ClothParams`, simulates the episode in a peer engine and
returns a `PeerResult` whose `final_vertices` are in the template's vertex order, so that the
project's simulator can be compared with its peers vertex by vertex.

Frame semantics, identical for every peer: the programme is sampled at `episode.trajectory.frame_dt`
(240 Hz). For frame t the grasped vertex is driven from the gripper position of frame t-1 to that of
frame t, linearly over the physics substeps of the frame; when `active[t]` is false the grasp is
released before frame t is simulated and the cloth then falls and settles freely. Gripper offsets
are frozen when the grasp starts (frame 0), as in `GripperTrajectory`.

The peers cannot represent every `ClothParams` field exactly (an isotropic membrane has no separate
shear stiffness, pybullet's explicit springs cap the stretch stiffness, ...). Each mapping is
computed by a `*_mapping` function, and every approximation is spelled out in `PeerResult.notes`.

The Blender peer runs out of process (`bpy` usually lives in its own virtual environment); its script
is the `BLENDER_SCRIPT` string at the end of this module.
"""

from __future__ import annotations

import importlib
import importlib.util
import json
import logging
import math
import os
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from trtm_bench.bench.episodes import Episode
from trtm_bench.cloth.params import ClothParams
from trtm_bench.cloth.templates import ClothTemplate

log = logging.getLogger(__name__)

ENGINES = ("pybullet", "mujoco", "blender")

# Plausibility limits (the acceptance checks of the peer benchmark).
TABLE_BAND_M = (-0.01, 0.05)       # all z within this band around the table after an episode
EDGE_RATIO_TOLERANCE = 0.20        # mean edge length within 20 % of rest
FOLD_NEAR_FRACTION = 0.20          # fold: grasped corner within 20 % of the longest side of the target

# pybullet's deformable world integrates spring forces explicitly (only damping is implicit), so
# the stretch stiffness must stay below ~m/dt^2 per node; 1.5 m/dt^2 is the largest factor found
# stable on both episodes at 1 ms with self-collision (5 m/dt^2 and more explode on contact).
PYBULLET_STIFFNESS_CAP = 1.5

# The turn angle per vertex at which pybullet's bending springs match the plate's moment: a right
# angle, the sharpest bend the grid resolves. Matching at 1 rad (the fold ridge radius) gives springs
# 2x stiffer that unfold the fold episode; matching at 180 degrees gives springs 2.4x softer under
# which the dropped cloth lands in a 6 cm pile.
PYBULLET_BEND_MATCH_ANGLE = math.pi / 2

# Blender's cloth solver measures time in frames scaled by `time_scale`, and scales gravity by
# 0.001, i.e. one solver time unit is sqrt(0.001) s; all rates are converted with this unit.
BLENDER_TIME_UNIT_S = math.sqrt(1.0e-3)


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


# --------------------------------------------------------------------------------------------------
# shared helpers
# --------------------------------------------------------------------------------------------------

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


def plausibility(episode: Episode, template: ClothTemplate, final_vertices: np.ndarray,
                 params: ClothParams = ClothParams()) -> dict[str, Any]:
    """Return the acceptance metrics of a final state and whether it is plausible.

    Keys: finite, z_min, z_max, on_table (all z within TABLE_BAND_M of the table), edge_ratio (mean
    edge length over rest), not_exploded, corner_gap (xy distance of the grasped vertex to the
    opposite corner, fold only), folded, plausible.
    """
    x = np.asarray(final_vertices, dtype=np.float64)
    finite = bool(np.isfinite(x).all())
    out: dict[str, Any] = {"finite": finite}
    if not finite:
        out.update(plausible=False)
        return out
    z = x[:, 2] - params.table_height
    e = template.edges
    rest = template.vertices_rest
    ratio = float(np.linalg.norm(x[e[:, 0]] - x[e[:, 1]], axis=1).mean()
                  / np.linalg.norm(rest[e[:, 0]] - rest[e[:, 1]], axis=1).mean())
    out.update(z_min=float(z.min()), z_max=float(z.max()),
               on_table=bool(z.min() >= TABLE_BAND_M[0] and z.max() <= TABLE_BAND_M[1]),
               edge_ratio=ratio, not_exploded=bool(abs(ratio - 1.0) <= EDGE_RATIO_TOLERANCE))
    ok = out["on_table"] and out["not_exploded"]
    if episode.name == "fold":
        opposite = int(template.corners[3])
        gap = float(np.linalg.norm(x[episode.grasped_vertex, :2] - x[opposite, :2]))
        out.update(corner_gap=gap, folded=bool(gap <= FOLD_NEAR_FRACTION * template.longest_edge))
        ok = ok and out["folded"]
    out["plausible"] = bool(ok)
    return out


# --------------------------------------------------------------------------------------------------
# pybullet
# --------------------------------------------------------------------------------------------------

def pybullet_mapping(template: ClothTemplate, params: ClothParams, dt: float) -> dict[str, float]:
    """Return the loadSoftBody parameters for the cloth at physics step `dt`.

    Keys: mass (kg), collision_margin (m), friction, elastic (N/m), elastic_requested (N/m),
    damping (N*s/m), bending (N/m).
    """
    m = _vertex_mass(template, params)
    h = float(np.mean(template.spacing))
    cap = PYBULLET_STIFFNESS_CAP * m / dt ** 2
    elastic = min(params.stretch_stiffness, cap)
    # Skip-one bending springs have zero stiffness when flat and grow with the turn angle theta at
    # the middle vertex, so no linear match exists. Equating the spring's moment per unit width,
    # 2 k h (1 - cos(theta/2)) sin(theta/2), with the plate moment D * theta / h at one angle gives
    # k = D theta / (2 h^2 (1 - cos(theta/2)) sin(theta/2)); see PYBULLET_BEND_MATCH_ANGLE.
    theta = PYBULLET_BEND_MATCH_ANGLE
    bending = _mean_bend(params) * theta / (2.0 * h * h * (1.0 - math.cos(theta / 2)) * math.sin(theta / 2))
    bending = min(bending, elastic)
    return {
        "mass": params.areal_density * template.area,
        "collision_margin": params.thickness / 2.0,
        "friction": params.friction,
        "elastic": elastic,
        "elastic_requested": params.stretch_stiffness,
        # Stiffness-proportional damping with beta = dt/2, along the springs only (so rigid motion
        # and bending are not damped): damps the highest spring modes, which are explicit here.
        "damping": elastic * dt / 2.0,
        "bending": bending,
    }


def _write_obj(path: Path, vertices: np.ndarray, faces: np.ndarray) -> None:
    """Write a triangle mesh as a Wavefront .obj (1-based indices)."""
    lines = [f"v {x:.10f} {y:.10f} {z:.10f}" for x, y, z in vertices]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
    path.write_text("\n".join(lines) + "\n")


def run_pybullet(episode: Episode, template: ClothTemplate, params: ClothParams = ClothParams(), *,
                 timestep: float = 1e-3, self_collision: bool = True) -> PeerResult:
    """Return the episode simulated by pybullet's deformable (mass-spring) cloth.

    DIRECT mode, the template mesh loaded as a soft body from an .obj, a static box whose top face
    is the table, and the grasped vertex anchored to a kinematic body moved every substep.
    """
    p = _require("pybullet")
    positions, active, hold = _check_inputs(episode, template)
    frame_dt = episode.trajectory.frame_dt
    nsub, dt = _substeps(frame_dt, timestep)
    mp = pybullet_mapping(template, params, dt)
    v = episode.grasped_vertex
    init = np.asarray(episode.initial_vertices, dtype=np.float64)

    t0 = time.perf_counter()
    client = p.connect(p.DIRECT)
    try:
        kw = {"physicsClientId": client}
        p.resetSimulation(p.RESET_USE_DEFORMABLE_WORLD, **kw)
        p.setGravity(0.0, 0.0, -params.gravity, **kw)
        p.setTimeStep(dt, **kw)
        half = max(1.0, 5.0 * template.longest_edge)
        box = p.createCollisionShape(p.GEOM_BOX, halfExtents=[half, half, 0.5], **kw)
        ground = p.createMultiBody(0, box, -1, [0.0, 0.0, params.table_height - 0.5], **kw)
        p.changeDynamics(ground, -1, lateralFriction=params.friction, **kw)

        placed = _rest_placed(episode, template)
        offset = placed.mean(axis=0) - template.vertices_rest.mean(axis=0)
        with tempfile.TemporaryDirectory(prefix="trtm_pybullet_") as tmp:
            obj = Path(tmp) / f"{template.name}.obj"
            _write_obj(obj, template.vertices_rest, template.faces)
            body = p.loadSoftBody(
                str(obj), basePosition=offset.tolist(), scale=1.0, mass=mp["mass"],
                collisionMargin=mp["collision_margin"], useMassSpring=1, useBendingSprings=1,
                useNeoHookean=0, springElasticStiffness=mp["elastic"],
                springDampingStiffness=mp["damping"], springDampingAllDirections=0,
                springBendingStiffness=mp["bending"], frictionCoeff=mp["friction"],
                useFaceContact=1, useSelfCollision=int(self_collision), **kw)
        # pybullet may reorder (and would merge duplicate) vertices on load: map by position.
        _, xyz = p.getMeshData(body, -1, flags=p.MESH_DATA_SIMULATION_MESH, **kw)
        idx = match_vertices(np.asarray(xyz), placed, _mapping_tol(template))
        if np.abs(init - placed).max() > 1e-9:
            start = np.empty_like(init)
            start[idx] = init
            p.resetMeshData(body, vertices=start.tolist(), **kw)

        anchor = None
        gripper = p.createMultiBody(0, -1, -1, positions[0].tolist(), **kw)
        if hold > 0:
            anchor = p.createSoftBodyAnchor(body, int(idx[v]), gripper, -1, **kw)
        setup_s = time.perf_counter() - t0

        steps = 0
        t1 = time.perf_counter()
        for t in range(len(positions)):
            if anchor is not None and not active[t]:
                p.removeConstraint(anchor, **kw)
                anchor = None
            # The anchor follows the body's pose, not its velocity (setting a velocity made the
            # fold explode), so the pose is interpolated every substep rather than jumped per frame.
            targets = _substep_targets(positions, t, nsub) if anchor is not None else None
            for s in range(nsub):
                if targets is not None:
                    p.resetBasePositionAndOrientation(gripper, targets[s].tolist(), [0, 0, 0, 1], **kw)
                p.stepSimulation(**kw)
                steps += 1
        wall_s = time.perf_counter() - t1
        _, xyz = p.getMeshData(body, -1, flags=p.MESH_DATA_SIMULATION_MESH, **kw)
        final = np.asarray(xyz, dtype=np.float64)[idx]
    finally:
        p.disconnect(client)

    notes = [
        f"mass-spring cloth on the template's {len(template.faces)} triangles, step {dt * 1e3:.3f} ms "
        f"({nsub}/frame)",
        f"springElasticStiffness {mp['elastic']:.4g} N/m on every triangle edge (requested stretch "
        f"{mp['elastic_requested']:.4g} N/m, capped at {PYBULLET_STIFFNESS_CAP} m/dt^2 because "
        "pybullet integrates springs explicitly); diagonals get the same stiffness, so "
        f"shear_stiffness={params.shear_stiffness:g} is not represented",
        f"springDampingStiffness {mp['damping']:.4g} N*s/m along springs (Rayleigh beta = dt/2)",
        f"springBendingStiffness {mp['bending']:.4g} N/m on skip-one springs (plate moment D*kappa "
        f"matched at a {math.degrees(PYBULLET_BEND_MATCH_ANGLE):.0f} degree turn over one vertex; the "
        "springs are nonlinear, softer below and stiffer above that angle)",
        f"collisionMargin {mp['collision_margin']:.4g} m (thickness/2), frictionCoeff "
        f"{params.friction:g} for table and self contact (self_friction={params.self_friction:g} not "
        "separate)",
        f"self-collision {'on' if self_collision else 'off'}",
        f"damping={params.damping:g} 1/s not representable (no absolute damping for soft bodies)",
    ] + _common_notes(params, template)
    log.info("pybullet %s: %.2f s for %d steps", episode.name, wall_s, steps)
    return PeerResult("pybullet", final, wall_s, setup_s, steps, dt, "; ".join(notes))


# --------------------------------------------------------------------------------------------------
# MuJoCo
# --------------------------------------------------------------------------------------------------

MUJOCO_DEFAULT_SUBSTEPS = 4  # ~1.04 ms at 240 Hz; 2 substeps (2.1 ms) changed how the drop landed


def mujoco_mapping(template: ClothTemplate, params: ClothParams, dt: float) -> dict[str, float]:
    """Return the flex elasticity and contact parameters for the cloth at physics step `dt`.

    Keys: young (Pa), poisson, thickness (m, the elastic shell thickness), membrane (N/m, E*t),
    shear_membrane (N/m, G*t), bending (N*m), damping (s, Rayleigh), radius (m), dof_damping (N*s/m).
    """
    # The project's grid has structural springs k1 and both quad diagonals k2; its plane-stress
    # stiffnesses are C11 = k1 + k2, C12 = C66 = k2. The best isotropic fit keeps C11 and C12:
    # nu = C12 / C11 and E*t = C11 (1 - nu^2). Shear then comes out as E*t / (2 (1 + nu)).
    c11 = params.stretch_stiffness + params.shear_stiffness
    nu = params.shear_stiffness / c11
    membrane = c11 * (1.0 - nu ** 2)
    bend = _mean_bend(params)
    # One shell thickness has to give both the membrane stiffness E t and the bending rigidity
    # D = E t^3 / (12 (1 - nu^2)); this thickness is elastic only (the contact radius is separate).
    thickness = math.sqrt(12.0 * bend * (1.0 - nu ** 2) / membrane) if bend > 0 else params.thickness
    young = membrane / thickness
    return {
        "young": young,
        "poisson": nu,
        "thickness": thickness,
        "membrane": membrane,
        "shear_membrane": membrane / (2.0 * (1.0 + nu)),
        "bending": young * thickness ** 3 / (12.0 * (1.0 - nu ** 2)),
        # The same numerical damping as the pybullet peer: Rayleigh beta = dt/2.
        "damping": dt / 2.0,
        "radius": params.thickness / 2.0,
        "dof_damping": _vertex_mass(template, params) * params.damping,
    }


def _fmt(values: np.ndarray) -> str:
    """Return numbers as an MJCF attribute string."""
    return " ".join(f"{x:.10g}" for x in np.asarray(values).ravel())


def _mujoco_xml(template: ClothTemplate, params: ClothParams, mp: dict[str, float], dt: float,
                points: np.ndarray, gripper_xyz: np.ndarray, grasped: int, grasp: bool,
                self_collision: bool) -> str:
    """Return the MJCF of table, cloth (flexcomp on the template's own triangles) and gripper."""
    half = max(1.0, 5.0 * template.longest_edge)
    mass = params.areal_density * template.area
    # The connect constraint must be stiff enough to carry the hanging cloth from one vertex
    # (default solref let the vertex sag by centimetres); 2.5 dt stays above MuJoCo's 2 dt limit.
    equality = ""
    if grasp:
        equality = (f'<equality><connect name="grasp" body1="cloth_{grasped}" body2="gripper" '
                    f'anchor="0 0 0" solref="{2.5 * dt:.6g} 1" solimp="0.99 0.999 0.001"/></equality>')
    return f"""<mujoco model="trtm_peer_{template.name}">
  <option timestep="{dt:.10g}" integrator="discrete" solver="Newton" gravity="0 0 {-params.gravity:.10g}"/>
  <size memory="64M"/>
  <worldbody>
    <geom name="table" type="plane" size="{half:.6g} {half:.6g} 0.1" pos="0 0 {params.table_height:.10g}"
          friction="{params.friction:.6g} 0.005 0.0001"/>
    <body name="gripper" mocap="true" pos="{_fmt(gripper_xyz)}"/>
    <flexcomp name="cloth" type="direct" dim="2" radius="{mp['radius']:.10g}" mass="{mass:.10g}"
              point="{_fmt(points)}" element="{_fmt(template.faces)}">
      <contact selfcollide="{'auto' if self_collision else 'none'}" condim="3"
               friction="{params.self_friction:.6g} 0.005 0.0001"/>
      <elasticity young="{mp['young']:.10g}" poisson="{mp['poisson']:.10g}"
                  thickness="{mp['thickness']:.10g}" elastic2d="both" damping="{mp['damping']:.10g}"/>
    </flexcomp>
  </worldbody>
  {equality}
</mujoco>"""


def run_mujoco(episode: Episode, template: ClothTemplate, params: ClothParams = ClothParams(), *,
               timestep: float | None = None, self_collision: bool = True) -> PeerResult:
    """Return the episode simulated by MuJoCo's 2D flex (continuum shell) cloth.

    The flex is a `flexcomp type="direct"` on the template's vertices and triangles with shell
    elasticity, the `discrete` integrator (MuJoCo 4 integrates flex elasticity only there), a table
    plane, and the grasped vertex connected to a mocap body by an equality that is deactivated at
    release.
    """
    mujoco = _require("mujoco")
    positions, active, hold = _check_inputs(episode, template)
    frame_dt = episode.trajectory.frame_dt
    if timestep is None:
        nsub, dt = MUJOCO_DEFAULT_SUBSTEPS, frame_dt / MUJOCO_DEFAULT_SUBSTEPS
    else:
        nsub, dt = _substeps(frame_dt, timestep)
    mp = mujoco_mapping(template, params, dt)
    v = episode.grasped_vertex
    init = np.asarray(episode.initial_vertices, dtype=np.float64)
    placed = _rest_placed(episode, template)
    # At qpos0 the vertex sits at its rest place; the gripper goes where it keeps the grasp offset
    # of the initial state, so that the connect anchor (computed at qpos0) freezes that offset.
    gripper0 = placed[v] - (init[v] - positions[0])

    t0 = time.perf_counter()
    xml = _mujoco_xml(template, params, mp, dt, placed, gripper0, v, hold > 0, self_collision)
    try:
        model = mujoco.MjModel.from_xml_string(xml)
    except ValueError as exc:
        raise RuntimeError(f"MuJoCo {mujoco.__version__} rejected the cloth model: {exc}") from exc
    data = mujoco.MjData(model)
    adr, nvert = int(model.flex_vertadr[0]), int(model.flex_vertnum[0])
    vert_body = model.flex_vertbodyid[adr:adr + nvert]
    if nvert != template.n_vertices or (model.body_dofnum[vert_body] != 3).any():
        raise RuntimeError(f"MuJoCo built {nvert} flex vertices, expected {template.n_vertices} free "
                           "point masses")
    for j, b in enumerate(vert_body):
        d0 = model.body_dofadr[b]
        # Absolute velocity damping m*c on each vertex's slide joints (implicit under `discrete`).
        model.dof_damping[d0:d0 + 3] = mp["dof_damping"]
        # The slide joints measure displacement from the rest place (flexcomp point j is template
        # vertex j; match_vertices below checks it): start from the initial state.
        q0 = model.jnt_qposadr[model.body_jntadr[b]]
        data.qpos[q0:q0 + 3] = init[j] - placed[j]
    mujoco.mj_forward(model, data)
    idx = match_vertices(data.flexvert_xpos[adr:adr + nvert], init, _mapping_tol(template))
    grasp_body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"cloth_{v}")
    if grasp_body < 0 or vert_body[idx[v]] != grasp_body:
        raise RuntimeError(f"MuJoCo flexcomp body cloth_{v} does not carry template vertex {v}")
    mocap = int(model.body_mocapid[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "gripper")])
    eq = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_EQUALITY, "grasp") if hold > 0 else -1
    setup_s = time.perf_counter() - t0

    holding = hold > 0
    steps = 0
    t1 = time.perf_counter()
    for t in range(len(positions)):
        if holding and not active[t]:
            data.eq_active[eq] = 0
            holding = False
        targets = _substep_targets(positions, t, nsub) if holding else None
        for s in range(nsub):
            if targets is not None:
                # The connect anchor keeps the frozen grasp offset, so the mocap body is the gripper.
                data.mocap_pos[mocap] = targets[s]
            mujoco.mj_step(model, data)
            steps += 1
    wall_s = time.perf_counter() - t1
    final = np.array(data.flexvert_xpos[adr:adr + nvert], dtype=np.float64)[idx]

    notes = [
        f"flexcomp direct on the template's {len(template.faces)} triangles, integrator=discrete, "
        f"solver=Newton, step {dt * 1e3:.3f} ms ({nsub}/frame)",
        f"shell elasticity young={mp['young']:.4g} Pa poisson={mp['poisson']:.4g} "
        f"thickness={mp['thickness']:.4g} m: E*t={mp['membrane']:.4g} N/m (stretch+shear springs, "
        f"plane-stress fit) and D={mp['bending']:.4g} N*m exact; isotropic shear G*t="
        f"{mp['shear_membrane']:.4g} N/m vs the project's {params.shear_stiffness:g} N/m",
        f"Rayleigh damping {mp['damping']:.4g} s (dt/2); slide-joint damping {mp['dof_damping']:.4g} "
        f"N*s/m (= vertex mass x damping {params.damping:g} 1/s)",
        f"contact radius {mp['radius']:.4g} m (thickness/2), condim 3, table friction "
        f"{params.friction:g}, flex friction {params.self_friction:g} (MuJoCo takes the max per pair"
        + (", so cloth-table uses friction and cloth-cloth self_friction exactly)"
           if params.friction >= params.self_friction else ": cloth-table gets self_friction)"),
        f"self-collision {'auto (sap)' if self_collision else 'none'}",
        f"grasp: connect equality to a mocap body, solref {2.5 * dt:.3g} s, eq_active=0 at release",
    ] + _common_notes(params, template)
    if data.warning[mujoco.mjtWarning.mjWARN_BADQACC].number > 0:
        notes.append("WARNING: MuJoCo reported unstable accelerations (it resets the state)")
        log.warning("MuJoCo %s: unstable accelerations reported", episode.name)
    log.info("mujoco %s: %.2f s for %d steps", episode.name, wall_s, steps)
    return PeerResult("mujoco", final, wall_s, setup_s, steps, dt, "; ".join(notes))


# --------------------------------------------------------------------------------------------------
# Blender (out of process; not runnable where bpy is missing)
# --------------------------------------------------------------------------------------------------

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
    script (BLENDER_SCRIPT) builds the grid as quads (so Blender's structural and shear springs are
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


# The script run by `blender_python`; it only needs bpy and numpy. Kept as a string so that it
# travels with the package and is written next to its inputs at run time.
BLENDER_SCRIPT = r'''
"""trtm_bench Blender peer: python trtm_blender_peer.py in.npz out.npz (needs bpy and numpy)."""
import json
import sys
import time

import bpy
import numpy as np


def evaluated_vertices(obj):
    """World positions [V, 3] of the evaluated mesh (modifier stack incl. cloth)."""
    depsgraph = bpy.context.evaluated_depsgraph_get()
    ob_eval = obj.evaluated_get(depsgraph)
    mesh = ob_eval.to_mesh()
    co = np.empty(len(mesh.vertices) * 3, dtype=np.float64)
    mesh.vertices.foreach_get("co", co)
    ob_eval.to_mesh_clear()
    co = co.reshape(-1, 3)
    mat = np.array(obj.matrix_world, dtype=np.float64)
    return co @ mat[:3, :3].T + mat[:3, 3]


def main(inp, out):
    d = np.load(inp)
    s = json.loads(str(d["settings"]))
    rest, faces, initial = d["rest"], d["faces"], d["initial"]
    path, active, grasped = d["path"], d["active"], int(d["grasped"])
    n_frames = len(path)
    t0 = time.perf_counter()

    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.render.fps = int(s["fps"])
    scene.render.fps_base = float(s["fps_base"])
    # Frame 1 is the initial state; simulating frame t of the programme yields frame t + 2.
    scene.frame_start = 1
    scene.frame_end = n_frames + 1
    scene.use_gravity = True
    scene.gravity = (0.0, 0.0, -float(s["gravity"]))

    mesh = bpy.data.meshes.new("cloth")
    mesh.from_pydata([tuple(map(float, v)) for v in initial], [],
                     [tuple(int(i) for i in f) for f in faces])
    mesh.update()
    cloth = bpy.data.objects.new("cloth", mesh)
    scene.collection.objects.link(cloth)
    rest_key = None
    if s["use_rest_key"]:
        cloth.shape_key_add(name="Basis", from_mix=False)
        rest_key = cloth.shape_key_add(name="rest", from_mix=False)
        for i, v in enumerate(rest):
            rest_key.data[i].co = tuple(map(float, v))
        rest_key.value = 0.0

    pin = cloth.vertex_groups.new(name="pin")
    pin.add([grasped], 1.0, "REPLACE")

    prefs = bpy.context.preferences.edit
    # The gripper follows the path linearly between frames, like the other peers' substeps.
    prefs.keyframe_new_interpolation_type = "LINEAR"
    gripper = bpy.data.objects.new("gripper", None)
    scene.collection.objects.link(gripper)
    gripper.location = tuple(map(float, path[0]))
    gripper.keyframe_insert("location", frame=1)
    for t, p in enumerate(path):
        gripper.location = tuple(map(float, p))
        gripper.keyframe_insert("location", frame=t + 2)
    scene.frame_set(1)
    bpy.context.view_layer.update()

    hook = cloth.modifiers.new("gripper_hook", "HOOK")
    hook.object = gripper
    hook.vertex_indices_set([grasped])
    hook.falloff_type = "NONE"
    hook.strength = 1.0
    hook.center = gripper.location
    # Bind at frame 1: the hook then moves the vertex by the gripper's displacement.
    hook.matrix_inverse = gripper.matrix_world.inverted()

    # Releasing = pin weight 0: the cloth re-reads its pin group every frame, so a weight modifier
    # above it with an animated influence switches the pin off at the release frame.
    release = cloth.modifiers.new("release", "VERTEX_WEIGHT_MIX")
    release.vertex_group_a = "pin"
    release.default_weight_b = 0.0
    release.mix_mode = "SET"
    release.mix_set = "A"
    prefs.keyframe_new_interpolation_type = "CONSTANT"
    release.mask_constant = 0.0
    release.keyframe_insert("mask_constant", frame=1)
    hold = int(s["hold_frames"])
    release.mask_constant = 1.0
    release.keyframe_insert("mask_constant", frame=hold + 2)

    mod = cloth.modifiers.new("cloth", "CLOTH")
    cs = mod.settings
    cs.quality = int(s["quality"])
    cs.time_scale = float(s["time_scale"])
    cs.mass = float(s["vertex_mass"])
    cs.air_damping = float(s["air_damping"])
    cs.bending_model = "ANGULAR"
    cs.tension_stiffness = cs.compression_stiffness = float(s["tension"])
    cs.shear_stiffness = float(s["shear"])
    cs.bending_stiffness = float(s["bending"])
    cs.tension_damping = cs.compression_damping = float(s["tension_damping"])
    cs.shear_damping = float(s["shear_damping"])
    cs.bending_damping = float(s["bending_damping"])
    cs.vertex_group_mass = "pin"
    cs.use_dynamic_mesh = False
    if rest_key is not None:
        cs.rest_shape_key = rest_key
    cs.effector_weights.gravity = 1.0
    cc = mod.collision_settings
    cc.use_collision = True
    cc.distance_min = float(s["distance_min"])
    cc.use_self_collision = bool(s["self_collision"])
    cc.self_distance_min = float(s["self_distance"])
    cc.self_friction = float(s["self_friction"])
    mod.point_cache.frame_start = 1
    mod.point_cache.frame_end = n_frames + 1

    half, z = float(s["table_half"]), float(s["table_height"])
    table_mesh = bpy.data.meshes.new("table")
    table_mesh.from_pydata([(-half, -half, z), (half, -half, z), (half, half, z), (-half, half, z)],
                           [], [(0, 1, 2, 3)])
    table_mesh.update()
    table = bpy.data.objects.new("table", table_mesh)
    scene.collection.objects.link(table)
    table.modifiers.new("collision", "COLLISION")
    table.collision.thickness_outer = float(s["table_thickness_outer"])
    table.collision.cloth_friction = float(s["table_friction"])

    scene.frame_set(1)
    start = evaluated_vertices(cloth)
    setup_s = time.perf_counter() - t0
    t1 = time.perf_counter()
    # Stepping frame by frame fills the cloth's point cache in order (an in-memory bake).
    for frame in range(2, n_frames + 2):
        scene.frame_set(frame)
    wall_s = time.perf_counter() - t1
    final = evaluated_vertices(cloth)
    np.savez(out, final=final, initial=start, wall_s=wall_s, setup_s=setup_s, frames=n_frames)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
'''
