"""The MuJoCo peer: the episode on MuJoCo's 2D flex (continuum shell) cloth, in process."""

from __future__ import annotations

import logging
import math
import time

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

