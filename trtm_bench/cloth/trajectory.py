"""Gripper programmes: what the grippers do, frame by frame, for a batch of cloths."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# The frame rate at which gripper programmes are sampled (and the simulator's default frame).
FRAME_DT = 1.0 / 240.0


@dataclass
class GripperTrajectory:
    """Batched gripper programmes sampled once per frame.

    A gripper holds a fixed set of vertices while `active`; when it becomes active the offsets of its
    vertices from the gripper point are frozen and the vertices then follow the gripper by pure
    translation (a pinch grasp). Released vertices keep the velocity of the last motion.

    Shapes:
        positions: `[B, G, T, 3]` float64, gripper points in metres (world frame).
        active: `[B, G, T]` bool, whether the gripper holds its vertices at frame t.
        vertices: `[B, G, K]` int64, grasped vertex indices, -1 for padding.
        settle_frames: frames simulated after the programme with nothing held, an int or `[B]`;
            a cloth may stop early once it has come to rest.
        lengths: `[B]` int64, frames of each cloth's own programme (default: all T); a cloth's
            episode is its programme then its settling, whatever batch it runs in.
    """

    positions: np.ndarray
    active: np.ndarray
    vertices: np.ndarray
    frame_dt: float = FRAME_DT
    settle_frames: int | np.ndarray = 0
    lengths: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.positions = np.ascontiguousarray(self.positions, dtype=np.float64)
        self.active = np.ascontiguousarray(self.active, dtype=np.bool_)
        self.vertices = np.ascontiguousarray(self.vertices, dtype=np.int64)
        b, g, t, three = self.positions.shape
        if self.lengths is None:
            self.lengths = np.full(b, t, dtype=np.int64)
        self.lengths = np.ascontiguousarray(self.lengths, dtype=np.int64).reshape(-1)
        self.settle_frames = np.ascontiguousarray(np.broadcast_to(np.asarray(self.settle_frames, dtype=np.int64), (b,)))
        if self.lengths.shape != (b,) or (self.lengths > t).any() or (self.lengths < 0).any():
            raise ValueError(f"GripperTrajectory.lengths: expected [{b}] values in [0, {t}], got {self.lengths}")
        if three != 3:
            raise ValueError(f"GripperTrajectory.positions: expected [B, G, T, 3], got {self.positions.shape}")
        if self.active.shape != (b, g, t):
            raise ValueError(f"GripperTrajectory.active: expected {(b, g, t)}, got {self.active.shape}")
        if self.vertices.ndim != 3 or self.vertices.shape[:2] != (b, g):
            raise ValueError(f"GripperTrajectory.vertices: expected [{b}, {g}, K], got {self.vertices.shape}")
        if not np.isfinite(self.positions).all():
            raise ValueError("GripperTrajectory.positions: expected finite values")

    def slipped(self, slip: float) -> GripperTrajectory:
        """These programmes with a slipping pinch: grasped vertices follow (1 - slip) of each
        gripper's displacement from its first frame (slip 0: a perfect grasp, self returned)."""
        if not 0.0 <= slip < 1.0:
            raise ValueError(f"GripperTrajectory.slipped: expected 0 <= slip < 1, got {slip!r}")
        if slip == 0.0:
            return self
        start = self.positions[:, :, :1]
        return GripperTrajectory(start + (1.0 - slip) * (self.positions - start), self.active, self.vertices,
                                 self.frame_dt, self.settle_frames, self.lengths)

    @property
    def batch_size(self) -> int:
        return self.positions.shape[0]

    @property
    def n_frames(self) -> int:
        return self.positions.shape[2]

    @property
    def durations(self) -> np.ndarray:
        """Length of each cloth's programme plus settling, s: `[B]`."""
        return (self.lengths + self.settle_frames) * self.frame_dt

    def select(self, index: np.ndarray | slice | list[int]) -> "GripperTrajectory":
        """The programmes of a subset of the batch."""
        return GripperTrajectory(self.positions[index], self.active[index], self.vertices[index],
                                 self.frame_dt, self.settle_frames[index], self.lengths[index])

    @staticmethod
    def stack(items: list["GripperTrajectory"]) -> "GripperTrajectory":
        """Concatenate programmes along the batch, padding shorter ones past their own length."""
        if not items:
            raise ValueError("GripperTrajectory.stack: expected at least one trajectory")
        g = max(t.positions.shape[1] for t in items)
        n = max(t.n_frames for t in items)
        k = max(t.vertices.shape[2] for t in items)
        pos, act, ver, lengths, settle = [], [], [], [], []
        for t in items:
            b, gt, nt, _ = t.positions.shape
            p = np.zeros((b, g, n, 3)); a = np.zeros((b, g, n), bool); v = -np.ones((b, g, k), np.int64)
            p[:, :gt, :nt] = t.positions
            p[:, :gt, nt:] = t.positions[:, :, -1:]
            a[:, :gt, :nt] = t.active
            v[:, :gt, : t.vertices.shape[2]] = t.vertices
            pos.append(p); act.append(a); ver.append(v)
            lengths.append(t.lengths); settle.append(t.settle_frames)
        if len({t.frame_dt for t in items}) != 1:
            raise ValueError("GripperTrajectory.stack: trajectories with different frame_dt")
        return GripperTrajectory(np.concatenate(pos), np.concatenate(act), np.concatenate(ver),
                                 items[0].frame_dt, np.concatenate(settle), np.concatenate(lengths))


def smooth_path(waypoints: np.ndarray, durations: np.ndarray, frame_dt: float) -> np.ndarray:
    """Positions per frame along straight segments with cosine easing between waypoints.

    Shapes:
        waypoints: `[W, 3]`; durations: `[W - 1]` seconds -> `[T, 3]`.
    """
    out = [waypoints[:1]]
    for w in range(len(waypoints) - 1):
        n = max(1, int(round(durations[w] / frame_dt)))
        s = (1.0 - np.cos(np.pi * np.arange(1, n + 1) / n)) / 2.0
        out.append(waypoints[w] + s[:, None] * (waypoints[w + 1] - waypoints[w]))
    return np.concatenate(out, axis=0)
