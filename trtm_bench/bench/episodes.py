"""The benchmark's reference episodes, identical for every engine."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from trtm_bench.cloth.templates import ClothTemplate
from trtm_bench.cloth.trajectory import FRAME_DT, GripperTrajectory, smooth_path


@dataclass
class Episode:
    """One cloth, its initial state and one gripper programme (batch of 1).

    Shapes: initial_vertices `[V, 3]` metres.
    """

    name: str
    initial_vertices: np.ndarray
    trajectory: GripperTrajectory

    @property
    def grasped_vertex(self) -> int:
        return int(self.trajectory.vertices[0, 0, 0])

    def gripper_path(self) -> tuple[np.ndarray, np.ndarray]:
        """Gripper 0's positions `[T, 3]` and active flags `[T]` per frame, programme then settling."""
        tr = self.trajectory
        pos = tr.positions[0, 0]
        act = tr.active[0, 0]
        tail = np.repeat(pos[-1:], int(tr.settle_frames[0]), axis=0)
        return np.concatenate([pos, tail]), np.concatenate([act, np.zeros(int(tr.settle_frames[0]), bool)])


def drop_episode(template: ClothTemplate, height: float = 0.30, hold_s: float = 0.5,
                 settle_s: float = 2.0) -> Episode:
    """Flat cloth at `height`; the vertex at grid (1, 1), near a corner, is held in place for
    `hold_s` (the cloth swings down and hangs), then released; the cloth falls and settles."""
    verts = template.vertices_rest.copy()
    verts[:, 2] += height
    v = int(template.index(1, 1, template.layers - 1))
    n_hold = int(round(hold_s / FRAME_DT))
    pos = np.repeat(verts[v][None], n_hold, axis=0)
    traj = GripperTrajectory(pos[None, None], np.ones((1, 1, n_hold), bool), np.array([[[v]]]),
                             FRAME_DT, int(round(settle_s / FRAME_DT)))
    return Episode("drop", verts, traj)


def fold_episode(template: ClothTemplate, thickness: float = 0.005, lift: float = 0.10,
                 move_s: float = 1.0, settle_s: float = 1.5) -> Episode:
    """Flat cloth on the table; corner 0 is lifted along an arc onto the opposite corner (a
    diagonal half fold), lowered to three thicknesses above the table, released, and settles."""
    verts = template.vertices_rest.copy()
    verts[:, 2] += thickness / 2
    v = int(template.corners[0])
    target = verts[int(template.corners[3])].copy()
    start = verts[v].copy()
    mid = (start + target) / 2 + np.array([0.0, 0.0, lift])
    end = target.copy(); end[2] = 3 * thickness
    pos = smooth_path(np.stack([start, mid, end]), np.array([move_s / 2, move_s / 2]), FRAME_DT)
    traj = GripperTrajectory(pos[None, None], np.ones((1, 1, len(pos)), bool), np.array([[[v]]]),
                             FRAME_DT, int(round(settle_s / FRAME_DT)))
    return Episode("fold", verts, traj)
