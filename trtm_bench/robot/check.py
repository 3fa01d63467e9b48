"""pybullet as a second opinion on the robot: the same URDF text, forward kinematics compared with
Pinocchio's, and arm-table / arm-arm collisions along a joint trajectory.

The two libraries parse the URDF independently (urdfdom in Pinocchio, Bullet's own importer), so an
agreement of their link frames checks the model text as much as either library. Collisions use the
model's coarse shapes (`trtm_bench.robot.yumi`); the table is a box whose top is the plane z =
`TABLE_TOP_Z`. The fingers are allowed to touch the table (they pinch cloth lying on it); every other
link must stay clear of it, and no link of one arm may touch a link of the other.
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass, field
from typing import Any, Self

import numpy as np

from trtm_bench.robot.yumi import ARMS, TABLE_TOP_Z, YuMi

# The table in the trial world: 1.2 m x 1.4 m around the cloth, 5 cm thick, top at TABLE_TOP_Z.
TABLE_CENTRE_XY = (0.0, 0.0)
TABLE_HALF_EXTENTS = (0.60, 0.70, 0.025)


@dataclass
class CollisionReport:
    """Collisions along a trajectory: frames (indices) where any link other than a finger is closer
    than `margin` m to the table, or a link of one arm to the other arm; the closest distances seen
    (m, negative = penetration) and the link pairs involved, `name: frames`."""

    n_frames: int
    table_frames: list[int]
    arm_frames: list[int]
    min_table_distance_m: float
    min_arm_distance_m: float
    table_links: dict[str, int] = field(default_factory=dict)
    arm_pairs: dict[str, int] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return not self.table_frames and not self.arm_frames

    def metrics(self) -> dict[str, Any]:
        """Flat numbers for a trial's metrics table."""
        return {"robot_collision_free": bool(self.ok), "robot_table_collision_frames": len(self.table_frames),
                "robot_arm_collision_frames": len(self.arm_frames),
                "robot_min_table_distance_m": float(self.min_table_distance_m),
                "robot_min_arm_distance_m": float(self.min_arm_distance_m)}


class BulletRobot:
    """The YuMi loaded in a headless pybullet (DIRECT) with the table; use as a context manager or
    call `close()` to disconnect. `stride` and `margin` are `check_trajectory`'s defaults (check every
    `stride`-th frame; ask for `margin` m of clearance).

    Shapes: configurations `q [nq]` in `YuMi.joint_names` order.
    """

    def __init__(self, robot: YuMi, table: bool = True, stride: int = 1, margin: float = 0.0) -> None:
        import pybullet as pb

        self._pb = pb
        self.robot = robot
        if stride < 1:
            raise ValueError(f"BulletRobot: stride must be >= 1, got {stride}")
        self.stride, self.margin = int(stride), float(margin)
        self.client = pb.connect(pb.DIRECT)
        fd, path = tempfile.mkstemp(suffix=".urdf", prefix="yumi_")
        try:
            with os.fdopen(fd, "w") as fh:
                fh.write(robot.urdf)
            # Pinocchio keeps each link frame where the URDF puts it; so must Bullet (no inertial shift).
            self.body = pb.loadURDF(path, useFixedBase=True, flags=pb.URDF_USE_INERTIA_FROM_FILE,
                                    physicsClientId=self.client)
        finally:
            os.unlink(path)
        self.joint_index: dict[str, int] = {}
        self.link_index: dict[str, int] = {}
        for j in range(pb.getNumJoints(self.body, physicsClientId=self.client)):
            info = pb.getJointInfo(self.body, j, physicsClientId=self.client)
            self.joint_index[info[1].decode()] = j
            self.link_index[info[12].decode()] = j
        missing = [n for n in robot.joint_names if n not in self.joint_index]
        if missing:
            raise RuntimeError(f"pybullet: joints {missing} of the URDF were not loaded")
        self._q_joint = [self.joint_index[n] for n in robot.joint_names]
        self.table = None
        if table:
            shape = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=TABLE_HALF_EXTENTS, physicsClientId=self.client)
            centre = (*TABLE_CENTRE_XY, TABLE_TOP_Z - TABLE_HALF_EXTENTS[2])
            self.table = pb.createMultiBody(0.0, shape, basePosition=centre, physicsClientId=self.client)
        # Link groups: which links may touch the table, and the two arms.
        self.fingers = [i for n, i in self.link_index.items() if "_finger_" in n]
        self.arm_links = {arm: [i for n, i in self.link_index.items()
                                if (n.startswith("yumi_link_") and n.endswith(f"_{arm}"))
                                or n.startswith(f"gripper_{arm}_")]
                          for arm in ARMS}
        self.names = {i: n for n, i in self.link_index.items()}

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        if self.client is not None:
            self._pb.disconnect(physicsClientId=self.client)
            self.client = None

    def set(self, q: np.ndarray) -> None:
        """Put the model at configuration `q [nq]`."""
        for j, v in zip(self._q_joint, np.asarray(q, float)):
            self._pb.resetJointState(self.body, j, float(v), physicsClientId=self.client)

    def link_poses(self, q: np.ndarray, links: list[str]) -> tuple[np.ndarray, np.ndarray]:
        """World positions `[L, 3]` m and rotation matrices `[L, 3, 3]` of the named URDF links at `q`."""
        pb = self._pb
        self.set(q)
        pos = np.empty((len(links), 3))
        rot = np.empty((len(links), 3, 3))
        for k, name in enumerate(links):
            state = pb.getLinkState(self.body, self.link_index[name], computeForwardKinematics=True,
                                    physicsClientId=self.client)
            pos[k] = state[4]
            rot[k] = np.array(pb.getMatrixFromQuaternion(state[5])).reshape(3, 3)
        return pos, rot

    def collisions(self, q: np.ndarray, margin: float = 0.0) -> tuple[list[tuple[str, float]], list[tuple[str, float]]]:
        """At `q`: (table contacts, arm-arm contacts) as `(link or "a|b", distance m)` closer than `margin`."""
        pb = self._pb
        self.set(q)
        pb.performCollisionDetection(physicsClientId=self.client)
        table_hits: list[tuple[str, float]] = []
        if self.table is not None:
            for link in self.arm_links["r"] + self.arm_links["l"]:
                if link in self.fingers:
                    continue
                pts = pb.getClosestPoints(self.body, self.table, margin, linkIndexA=link, physicsClientId=self.client)
                if pts:
                    table_hits.append((self.names[link], min(p[8] for p in pts)))
        arm_hits: list[tuple[str, float]] = []
        for a in self.arm_links["r"]:
            for b in self.arm_links["l"]:
                pts = pb.getClosestPoints(self.body, self.body, margin, linkIndexA=a, linkIndexB=b,
                                          physicsClientId=self.client)
                if pts:
                    arm_hits.append((f"{self.names[a]}|{self.names[b]}", min(p[8] for p in pts)))
        return table_hits, arm_hits

    def min_distances(self, q: np.ndarray, horizon: float = 0.5) -> tuple[float, float]:
        """Closest (table, arm-arm) distances at `q` within `horizon` m (`horizon` when nothing is nearer)."""
        t, a = self.collisions(q, margin=horizon)
        return (min((d for _, d in t), default=horizon), min((d for _, d in a), default=horizon))

    def arm_frames(self, q: np.ndarray, margin: float | None = None, stride: int | None = None) -> list[int]:
        """Frames of `q [T, nq]` (every `stride`-th and the last) where a link of one arm is closer than
        `margin` m to the other arm; the arm-arm half of `check_trajectory`, stopping at a frame's first hit."""
        pb = self._pb
        q = np.asarray(q, float)
        margin = self.margin if margin is None else float(margin)
        stride = self.stride if stride is None else int(stride)
        hits = []
        for k in sorted(set(range(0, len(q), max(1, stride))) | {len(q) - 1}):
            self.set(q[k])
            pb.performCollisionDetection(physicsClientId=self.client)
            if any(pt[8] < margin
                   for a in self.arm_links["r"] for b in self.arm_links["l"]
                   for pt in pb.getClosestPoints(self.body, self.body, max(margin, 0.0), linkIndexA=a, linkIndexB=b,
                                                 physicsClientId=self.client)):
                hits.append(k)
        return hits

    def check_trajectory(self, q: np.ndarray, margin: float | None = None,
                         stride: int | None = None) -> CollisionReport:
        """Collisions along `q [T, nq]`, every `stride`-th frame and the last; `margin` m of clearance asked."""
        q = np.asarray(q, float)
        margin = self.margin if margin is None else float(margin)
        stride = self.stride if stride is None else int(stride)
        frames = sorted(set(range(0, len(q), max(1, stride))) | {len(q) - 1})
        table_frames, arm_frames = [], []
        table_links: dict[str, int] = {}
        arm_pairs: dict[str, int] = {}
        min_t, min_a = np.inf, np.inf
        horizon = max(margin, 0.05)
        for k in frames:
            t_hits, a_hits = self.collisions(q[k], margin=horizon)
            for name, d in t_hits:
                min_t = min(min_t, d)
                if d < margin:
                    table_links[name] = table_links.get(name, 0) + 1
            for name, d in a_hits:
                min_a = min(min_a, d)
                if d < margin:
                    arm_pairs[name] = arm_pairs.get(name, 0) + 1
            if any(d < margin for _, d in t_hits):
                table_frames.append(k)
            if any(d < margin for _, d in a_hits):
                arm_frames.append(k)
        return CollisionReport(len(q), table_frames, arm_frames, float(min(min_t, horizon)),
                               float(min(min_a, horizon)), table_links, arm_pairs)


def fk_agreement(robot: YuMi, configurations: np.ndarray, links: list[str] | None = None) -> dict[str, float]:
    """Largest disagreement of Pinocchio and pybullet link frames over `configurations [N, nq]`:
    position (m) and rotation (rad), and over which link/config it happened."""
    import pinocchio as pin

    links = links or [f.name for f in robot.model.frames if f.type == pin.FrameType.BODY and f.name != "world"]
    qs = np.asarray(configurations, float).reshape(-1, robot.nq)
    worst_p, worst_r, where = 0.0, 0.0, ""
    with BulletRobot(robot, table=False) as bullet:
        ids = [robot.model.getFrameId(n) for n in links]
        for i, q in enumerate(qs):
            pin.framesForwardKinematics(robot.model, robot.data, q)
            pos_b, rot_b = bullet.link_poses(q, links)
            for k, fid in enumerate(ids):
                m = robot.data.oMf[fid]
                dp = float(np.linalg.norm(m.translation - pos_b[k]))
                dr = float(np.linalg.norm(pin.log3(m.rotation.T @ rot_b[k])))
                if dp > worst_p:
                    worst_p, where = dp, f"{links[k]} at configuration {i}"
                worst_r = max(worst_r, dr)
    return {"max_position_error_m": worst_p, "max_rotation_error_rad": worst_r, "worst": where,
            "configurations": len(qs), "links": len(links)}
