"""The trials' gripper programmes passed through the dual-arm robot (paper Sec. III-D).

Every action of a trial is a gripper programme (`cloth.actions.fling` or `pick_place`). With the
robot, `RobotExecutor.execute` solves the joint trajectories of both YuMi arms for each cloth's
programme (`trtm_bench.robot.solve_gripper_trajectory`, checked for arm-table and arm-arm collisions
by pybullet), and the cloth is then simulated following the gripper points the robot actually
reaches (`trtm_bench.robot.reached_gripper_trajectory`, forward kinematics of the solution), on the
robot's own time-scaled clock by default (`retime`), so a motion the arms cannot make at the
programme's speed is slowed down as the robot would slow it down.

Nothing is clipped silently: frames the arm does not reach, joint-limit stops, IK branch switches
and collisions are counted in `ExecutionReport.metrics()` (the `robot_*` keys of a trial's metrics).
A gripper that ends its approach further than `GRASP_MISS_M` from its pick point misses the grasp:
it holds nothing in the followed programme (a pinch grasp closes on the cloth only where the fingers
are), and the miss is counted as `robot_missed_grasps`.

    with RobotExecutor() as robot:
        picks, swapped = robot.order(picks)                # dual-arm picks, pull-back towards the robot
        follow, reports = robot.execute(traj, seeds)       # simulate `follow`, log `reports[b].joints`
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Self

import numpy as np

from trtm_bench.cloth.trajectory import GripperTrajectory

# A grasp is missed when the gripper ends its approach further than this from the pick, m (the
# fingers open 2.5 cm to each side; a pinch this far off closes beside the chosen vertex).
GRASP_MISS_M = 0.01
# Collision checks every this many frames (the arm moves < 1 cm between them at the drag's speed).
COLLISION_STRIDE = 8


@dataclass
class ExecutionReport:
    """One cloth's action through the robot.

    joints: the `trtm_bench.robot.JointTrajectory` (q `[T, nq]`, t `[T]` s, reached `[T, G, 3]` m, ...);
    missed: `[G]` bool, grasps the gripper did not reach; held: `[T, G]` bool, the programme's closed
    frames; retimed: whether the cloth followed the
    robot's time-scaled clock (`joints.t`) or the programme's (`joints.t_programme`).
    """

    joints: Any
    missed: np.ndarray
    held: np.ndarray
    retimed: bool

    @property
    def times(self) -> np.ndarray:
        """`[T]` s from the action's start at which the cloth sees each joint frame."""
        return self.joints.t if self.retimed else self.joints.t_programme

    def messages(self) -> list[str]:
        """One line per problem: the trajectory report's, missed grasps, collisions."""
        jt = self.joints
        out = list(jt.report.messages)
        out += [f"gripper {g}: grasp missed (the robot stops {1000 * float(jt.pos_error[self._first_held(g), g]):.0f} mm "
                "from the pick)" for g in np.flatnonzero(self.missed)]
        col = jt.collisions
        if col is not None and col.table_frames:
            out.append(f"arm-table collisions at {len(col.table_frames)} checked frames ({', '.join(sorted(col.table_links))})")
        if col is not None and col.arm_frames:
            out.append(f"arm-arm collisions at {len(col.arm_frames)} checked frames ({', '.join(sorted(col.arm_pairs))})")
        return out

    def _first_held(self, g: int) -> int:
        held = np.flatnonzero(self.held[:, g])
        return int(held[0]) if held.size else 0

    def metrics(self) -> dict[str, Any]:
        """Flat `robot_*` numbers: the trajectory report, the collision report and missed grasps."""
        jt = self.joints
        out = dict(jt.report.metrics())
        out["robot_frames"] = int(jt.n_frames * len(jt.arms))
        out["robot_reached"] = bool(out["robot_unreached_frames"] == 0)
        out["robot_missed_grasps"] = int(self.missed.sum())
        out["robot_duration_s"] = float(jt.t[-1])
        if jt.collisions is not None:
            out.update(jt.collisions.metrics())
        return out


def combine(metrics: list[dict[str, Any]]) -> dict[str, Any]:
    """A trial's robot metrics over its actions: counts summed, worst distances and errors, time scale
    of the whole (robot duration over programme duration), flags true only if true for every action."""
    if not metrics:
        return {}
    out: dict[str, Any] = {}
    for key in metrics[0]:
        vals = [m[key] for m in metrics if key in m]
        if key == "robot_arms":
            out[key] = "+".join(vals)
        elif isinstance(vals[0], bool):
            out[key] = all(vals)
        elif key.startswith("robot_min_"):
            out[key] = min(vals)
        elif key in ("robot_max_pos_error_m", "robot_velocity_ratio", "robot_max_grasp_tilt_deg"):
            out[key] = max(vals)
        elif key == "robot_time_scale":
            continue
        else:
            out[key] = sum(vals)
    programme = sum(m["robot_duration_s"] / max(m["robot_time_scale"], 1e-12) for m in metrics)
    out["robot_time_scale"] = float(out["robot_duration_s"] / programme) if programme > 0 else 1.0
    return out


class RobotExecutor:
    """The YuMi that carries out the trials' programmes (see the module docstring).

    Args:
        collisions: check arm-table and arm-arm collisions with pybullet (every `stride`-th frame).
        retime: the cloth follows the robot's time-scaled clock (else the programme's own).
        grasp_miss_m: a gripper further than this from its pick at its first closed frame holds nothing.
        base_xyz: the robot's body in the trial world, m (default: `trtm_bench.robot.BASE_XYZ`).
    """

    def __init__(self, collisions: bool = True, retime: bool = True, stride: int = COLLISION_STRIDE,
                 grasp_miss_m: float = GRASP_MISS_M, base_xyz: tuple[float, float, float] | None = None) -> None:
        from trtm_bench.robot import BASE_XYZ, YuMi

        self.robot = YuMi(base_xyz=BASE_XYZ if base_xyz is None else base_xyz)
        self.retime = bool(retime)
        self.grasp_miss_m = float(grasp_miss_m)
        self.bullet = None
        if collisions:
            from trtm_bench.robot import BulletRobot

            self.bullet = BulletRobot(self.robot, stride=stride)

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Close the pybullet collision checker if one is open; a second call does nothing."""
        if self.bullet is not None:
            self.bullet.close()
            self.bullet = None

    @property
    def urdf(self) -> str:
        """The robot's URDF text (its body at `base_xyz`), which the trials' episodes carry."""
        return self.robot.urdf

    @property
    def joint_names(self) -> tuple[str, ...]:
        """The joints in `q` order: `[nq]` names (14 arm joints, 4 finger joints)."""
        return self.robot.joint_names

    @property
    def home(self) -> np.ndarray:
        """The rest posture, fingers open: `[nq]` rad (arm joints) and m (fingers)."""
        return self.robot.home

    def order(self, picks: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Fling picks `[B, 2, 2]` xy (m) ordered so each pull-back heads towards the robot; `[B]` swapped."""
        from trtm_bench.manip.querying import order_picks

        return order_picks(picks, self.robot)

    def solve(self, traj: GripperTrajectory, index: int, seed: int) -> ExecutionReport:
        """Joint trajectory of cloth `index` of `traj` (IK restarts seeded by `seed`) and which of its
        grasps the robot misses (`ExecutionReport`: missed `[G]`, held `[T, G]` bool)."""
        from trtm_bench.robot import solve_gripper_trajectory

        jt = solve_gripper_trajectory(self.robot, traj, index, seed=seed, checker=self.bullet)
        n = int(traj.lengths[index])
        missed = np.zeros(traj.positions.shape[1], dtype=bool)
        for g in range(len(missed)):
            held = np.flatnonzero(traj.active[index, g, :n])
            missed[g] = bool(held.size) and float(jt.pos_error[held[0], g]) > self.grasp_miss_m
        return ExecutionReport(jt, missed, traj.active[index, :, :n].T.copy(), self.retime)

    def execute(self, traj: GripperTrajectory, seeds: list[int]) -> tuple[GripperTrajectory, list[ExecutionReport]]:
        """The programme the cloth follows with the robot, and one report per cloth of `traj`.

        Shapes: `traj` of batch B (G grippers); `seeds` `[B]` (the IK's restarts) -> a trajectory of
        batch B whose gripper points are where the robot takes them (on the robot's clock when
        `retime`), with missed grasps holding nothing.
        """
        from trtm_bench.robot import reached_gripper_trajectory

        if len(seeds) != traj.batch_size:
            raise ValueError(f"RobotExecutor.execute: expected {traj.batch_size} seeds, got {len(seeds)}")
        reports = [self.solve(traj, b, int(s)) for b, s in enumerate(seeds)]
        follow = reached_gripper_trajectory(traj, [r.joints for r in reports], retime=self.retime)
        active = follow.active.copy()
        for b, r in enumerate(reports):
            active[b, r.missed] = False
        follow = GripperTrajectory(follow.positions, active, follow.vertices, follow.frame_dt,
                                   follow.settle_frames, follow.lengths)
        return follow, reports
