"""The dual-arm robot of the trials: a YuMi-like model from the published kinematic facts, IK with
Pinocchio, gripper programmes -> time-scaled joint trajectories with reach reports, and pybullet as a
second opinion (forward kinematics, arm-table and arm-arm collisions).

    robot = YuMi()                                   # .urdf, .joint_names, .nq, .home, .arms
    jt = solve_gripper_trajectory(robot, traj)       # a cloth.trajectory.GripperTrajectory
    jt.q, jt.t, jt.reached, jt.ok, jt.report.metrics()
    with BulletRobot(robot) as bullet:
        jt = solve_gripper_trajectory(robot, traj, checker=bullet)   # + jt.collisions
    follow = reached_gripper_trajectory(traj, [jt])  # the cloth follows what the robot reached

Pinocchio and pybullet are imported when a model is built, not at package import.
"""

from __future__ import annotations

from trtm_bench.robot.ik import DOWN, ArmIK, IKOptions, IKResult
from trtm_bench.robot.trajectory import (
    JointTrajectory,
    TrajectoryOptions,
    TrajectoryReport,
    default_arms,
    order_fling_picks,
    reached_gripper_trajectory,
    solve_gripper_trajectories,
    solve_gripper_trajectory,
    solve_trajectory,
)
from trtm_bench.robot.yumi import ARMS, BASE_XYZ, TABLE_TOP_Z, YuMi, make_urdf

__all__ = [
    "ARMS", "BASE_XYZ", "DOWN", "TABLE_TOP_Z", "ArmIK", "IKOptions", "IKResult", "JointTrajectory",
    "TrajectoryOptions", "TrajectoryReport", "YuMi", "default_arms", "make_urdf", "order_fling_picks",
    "reached_gripper_trajectory", "solve_gripper_trajectories", "solve_gripper_trajectory", "solve_trajectory",
]


def __getattr__(name: str):
    # The pybullet side loads on demand so the kinematics work where pybullet is missing.
    if name in ("BulletRobot", "CollisionReport", "fk_agreement"):
        from trtm_bench.robot import check

        return getattr(check, name)
    raise AttributeError(name)
