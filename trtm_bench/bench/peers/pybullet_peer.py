"""The pybullet peer: the episode on pybullet's deformable (mass-spring) cloth, in process."""

from __future__ import annotations

import logging
import math
import tempfile
import time
from pathlib import Path

import numpy as np

from trtm_bench.bench.episodes import Episode
from trtm_bench.bench.peers.common import (
    PeerResult,
    _check_inputs,
    _common_notes,
    _mapping_tol,
    _mean_bend,
    _require,
    _rest_placed,
    _substep_targets,
    _substeps,
    _vertex_mass,
    match_vertices,
)
from trtm_bench.cloth.params import ClothParams
from trtm_bench.cloth.templates import ClothTemplate

log = logging.getLogger(__name__)

# pybullet's deformable world integrates spring forces explicitly (only damping is implicit), so
# the stretch stiffness must stay below ~m/dt^2 per node; 1.5 m/dt^2 is the largest factor found
# stable on both episodes at 1 ms with self-collision (5 m/dt^2 and more explode on contact).
PYBULLET_STIFFNESS_CAP = 1.5

# The turn angle per vertex at which pybullet's bending springs match the plate's moment: a right
# angle, the sharpest bend the grid resolves. Matching at 1 rad (the fold ridge radius) gives springs
# 2x stiffer that unfold the fold episode; matching at 180 degrees gives springs 2.4x softer under
# which the dropped cloth lands in a 6 cm pile.
PYBULLET_BEND_MATCH_ANGLE = math.pi / 2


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

