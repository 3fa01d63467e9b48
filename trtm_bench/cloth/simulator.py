"""The batched cloth simulator.

Why XPBD with small steps: the cloth is a stiff mass-spring system (stretch springs of 1e4 N/m on
74 mg vertices) that must run at a large frame step (240 Hz) with contact. Explicit integration
would need ~1e-5 s steps; implicit Euler or projective dynamics need a linear solve per step and
treat contact awkwardly. XPBD (Macklin et al. 2016, 2019) projects each constraint with a compliance
alpha = 1/k, so stiffness is physical (SI) and independent of the iteration count, and with several
substeps of one iteration each it converges like a much finer explicit scheme at the cost of one
Gauss-Seidel sweep per substep. Contact (table, self-collision with thickness, grasps) is just more
constraints in the same sweep, which is where a thickness-aware solver is cheap.

Two paths compute the same solver: a compiled CPU kernel (numba, one cloth per thread; `_kernels`)
and a torch path for CUDA (`torch_backend`) that solves each constraint colour by grid slicing.
"""

from __future__ import annotations

import copy
import logging
import platform

import numba
import numpy as np

from trtm_bench.cloth import _kernels
from trtm_bench.cloth.params import AIR_DENSITY_KG_M3, ClothParams, StepParams
from trtm_bench.cloth.result import SimResult
from trtm_bench.cloth.templates import ClothTemplate
from trtm_bench.cloth.trajectory import GripperTrajectory

log = logging.getLogger(__name__)

# The kernel profile reads the x86 cycle counter (LLVM's readcyclecounter); elsewhere it is refused.
CAN_PROFILE = platform.machine().lower() in ("x86_64", "amd64", "i386", "i686")

STATUS_NAMES = {_kernels.STATUS_OK: "ok", _kernels.STATUS_NONFINITE: "non-finite",
                _kernels.STATUS_EXPLODED: "exploded"}


def lumped_masses(template: ClothTemplate, params: ClothParams) -> np.ndarray:
    """Vertex masses from the rest area each vertex stands for (corners 1/4, edges 1/2): `[V]` kg."""
    dx, dy = template.spacing
    wr = np.ones(template.rows); wr[[0, -1]] = 0.5
    wc = np.ones(template.cols); wc[[0, -1]] = 0.5
    area = (wr[:, None] * wc[None, :]).ravel() * dx * dy
    return np.tile(area, template.layers) * params.areal_density


def vertex_triangles(template: ClothTemplate) -> np.ndarray:
    """Triangles incident to each vertex, -1 padded: `[V, 6]` int64."""
    out = -np.ones((template.n_vertices, 6), dtype=np.int64)
    fill = np.zeros(template.n_vertices, dtype=np.int64)
    for t, tri in enumerate(template.faces):
        for v in tri:
            out[v, fill[v]] = t
            fill[v] += 1
    return out


class ClothSimulator:
    """Batched XPBD cloth simulator for one template.

    Args:
        template: the cloth's rest mesh.
        params: material and environment (SI).
        step: time stepping and contact settings.
        device: where to run: "cpu", "cuda", "cuda:1", ... (any torch device).
        backend: "kernel" (the compiled CPU kernel), "torch" (the sliced torch path, any device), or
            "auto": the kernel on the CPU, torch elsewhere.
        settle_dist: a cloth whose vertices moved less than this on average (m), and none more than
            ten times this, over the last `settle_window` frames after its programme ended has come
            to rest and stops early; 0 disables early stopping.
        strain_limit: an edge stretched or compressed by more than this fraction marks the cloth
            as exploded.
        lanes: how many cloths one thread of the compiled kernel advances together (SIMD over
            cloths); results do not depend on it. 16 float32 lanes (two AVX2 vectors) measured
            0.83 / 0.85 / 0.82x the time per frame of 8 float64 lanes on drag / fold / drop.
        profile: count the compiled kernel's processor cycles per part of a frame (`_kernels.SECTIONS`)
            over every run, with the frames and list rebuilds they covered (`profile_summary`); the
            results do not depend on it (x86 processors only).
    """

    def __init__(self, template: ClothTemplate, params: ClothParams | None = None,
                 step: StepParams | None = None, device: str = "cpu", backend: str = "auto", settle_dist: float = 0.0005,
                 settle_window: int = 24, strain_limit: float = 0.5, lanes: int = 16, profile: bool = False) -> None:
        self.template = template
        self.params = params or ClothParams()
        self.step = step or StepParams()
        self.device = str(device)
        if backend not in ("auto", "kernel", "torch"):
            raise ValueError(f"backend: expected 'auto', 'kernel' or 'torch', got {backend!r}")
        if backend == "kernel" and self.device != "cpu":
            raise ValueError(f"backend 'kernel' runs on the CPU only, got device {self.device!r}")
        self.backend = ("kernel" if self.device == "cpu" else "torch") if backend == "auto" else backend
        self.settle_dist = float(settle_dist)
        self.settle_window = int(settle_window)
        self.strain_limit = float(strain_limit)
        if int(lanes) != lanes or lanes < 1:
            raise ValueError(f"lanes: expected an integer >= 1, got {lanes!r}")
        self.lanes = int(lanes)
        if profile and not CAN_PROFILE:
            raise ValueError(f"profile: counts the x86 cycle counter, not available on {platform.machine()!r}")
        if profile and self.backend != "kernel":
            raise ValueError(f"profile: counts the compiled CPU kernel's cycles, not the {self.backend!r} backend's")
        self.profile = bool(profile)
        self.reset_profile()
        # The cloth at rest: the template scaled in the plane by `rest_scale` (1: the template itself).
        scale = self.params.rest_scale
        self.rest_vertices = template.vertices_rest * np.array([scale, scale, 1.0])
        self.spacing = (template.spacing[0] * scale, template.spacing[1] * scale)
        self.masses = lumped_masses(template, self.params)
        self.inv_mass = 1.0 / self.masses
        self.vert_tris = vertex_triangles(template)
        seam = np.zeros(template.n_vertices, dtype=np.bool_)
        seam[template.stitches.ravel()] = True
        self.seam_vertex = seam

    def with_strain_limit(self, strain_limit: float) -> "ClothSimulator":
        """The same simulator with another explosion threshold (`strain_limit`)."""
        other = copy.copy(self)
        other.strain_limit = float(strain_limit)
        return other

    def reset_profile(self) -> None:
        """Zero the cycle counts of `profile`."""
        self.cycles = np.zeros(len(_kernels.SECTIONS), dtype=np.int64)
        self.profiled_frames = 0
        self.profiled_rebuilds = 0

    def profile_summary(self) -> dict[str, float]:
        """Share of the kernel's cycles per part of a frame since the last reset, with the list
        rebuilds per cloth frame (a simulator made with `profile=True`)."""
        if not self.profile:
            raise ValueError("profile_summary: this simulator was made without profile=True")
        total = max(int(self.cycles.sum()), 1)
        out = {name: float(c) / total for name, c in zip(_kernels.SECTIONS, self.cycles)}
        out["rebuilds_per_frame"] = self.profiled_rebuilds / max(self.profiled_frames, 1)
        out["frames"] = float(self.profiled_frames)
        return out

    # --- derived stiffness --------------------------------------------------------------------
    def spring_constants(self) -> dict[str, float]:
        """Per-constraint stiffnesses (N/m) from the material parameters."""
        p = self.params
        dx, dy = self.spacing
        return {
            "stretch": p.stretch_stiffness,
            "compress": p.stretch_stiffness * p.compression_ratio,
            "shear": p.shear_stiffness,
            # A stencil x_a - 2 x_b + x_c ~ l^2 kappa over a strip of width w stores 1/2 k l^4 kappa^2;
            # the continuum stores 1/2 B kappa^2 l w, so k = B w / l^3.
            "bend_warp": p.bend_rigidity_warp * dy / dx**3,
            "bend_weft": p.bend_rigidity_weft * dx / dy**3,
            "stitch": p.stretch_stiffness,
        }

    def rest_state(self, batch_size: int, height: float | None = None) -> np.ndarray:
        """Flat rest vertices (the template at `rest_scale`) lying on the table (or at `height`): `[B, V, 3]`."""
        z = self.params.table_height + self.params.thickness / 2 if height is None else height
        verts = self.rest_vertices + np.array([0.0, 0.0, z])
        return np.repeat(verts[None], batch_size, axis=0)

    def run(self, vertices: np.ndarray, trajectory: GripperTrajectory,
            velocities: np.ndarray | None = None) -> SimResult:
        """Simulate a batch of cloths through their gripper programmes.

        Shapes: vertices `[B, V, 3]` -> SimResult with `[B, V, 3]` end states.
        """
        vertices = np.asarray(vertices, dtype=np.float64)
        b = vertices.shape[0]
        if vertices.shape[1:] != (self.template.n_vertices, 3):
            raise ValueError(f"vertices: expected [B, {self.template.n_vertices}, 3], got {vertices.shape}")
        if trajectory.batch_size != b:
            raise ValueError(f"trajectory: batch {trajectory.batch_size} != vertices batch {b}")
        if abs(trajectory.frame_dt - self.step.frame_dt) > 1e-12:
            raise ValueError(f"trajectory.frame_dt {trajectory.frame_dt} != StepParams.frame_dt {self.step.frame_dt}")
        if trajectory.vertices.size and trajectory.vertices.max() >= self.template.n_vertices:
            raise ValueError("trajectory.vertices: index past the template's vertex count")
        x = np.ascontiguousarray(vertices.copy())
        v = np.zeros_like(x) if velocities is None else np.ascontiguousarray(np.asarray(velocities, np.float64).copy())
        if self.backend == "torch":
            from trtm_bench.cloth.torch_backend import run_torch
            return run_torch(self, x, v, trajectory)
        frames = np.zeros(b, dtype=np.int64)
        status = np.zeros(b, dtype=np.int64)
        contacts = np.zeros(b, dtype=np.int64)
        builds = np.zeros(b, dtype=np.int64)
        p, t, s = self.params, self.template, self.step
        k = self.spring_constants()
        dx, dy = self.spacing
        # One group of cloths per thread; within a group, a lane whose cloth ends takes the next.
        n_groups = min(b, numba.get_num_threads())
        cycles = np.zeros((n_groups, len(_kernels.SECTIONS)), dtype=np.int64)
        _kernels.run_batch(
            x, v, self.inv_mass, self.rest_vertices, t.layers, t.rows, t.cols, dx, dy,
            t.faces, self.vert_tris, t.stitches, self.seam_vertex,
            trajectory.positions, trajectory.active, trajectory.vertices, trajectory.lengths, trajectory.settle_frames,
            s.frame_dt, int(s.substeps), k["stretch"], k["compress"], k["shear"], k["bend_warp"], k["bend_weft"],
            k["stitch"], t.layer_gap,
            p.damping, p.internal_damping, 0.5 * AIR_DENSITY_KG_M3 * p.air_drag / p.areal_density, p.gravity,
            p.thickness, s.collision_margin, p.friction, p.self_friction, p.table_height,
            bool(s.self_collision), self.settle_dist, self.settle_window, self.strain_limit, p.crease,
            n_groups, self.lanes, frames, status, contacts, builds, self.profile, cycles)
        if self.profile:
            self.cycles += cycles.sum(axis=0)
            self.profiled_frames += int(frames.sum())
            self.profiled_rebuilds += int(builds.sum())
        return SimResult(x, v, frames, status, contacts, builds)
