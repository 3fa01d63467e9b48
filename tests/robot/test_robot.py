"""The YuMi-like model, its IK and trajectories, and pybullet as a second opinion."""

from __future__ import annotations

import argparse
import json
import math

import numpy as np
import pytest

pin = pytest.importorskip("pinocchio")
pytest.importorskip("pybullet")

from trtm_bench.cloth.actions import fling, pick_place
from trtm_bench.cloth.trajectory import GripperTrajectory
from trtm_bench.robot.check import BulletRobot, fk_agreement
from trtm_bench.robot.cli import register
from trtm_bench.robot.ik import DOWN, ArmIK
from trtm_bench.robot.random_actions import rest_cloth
from trtm_bench.robot.trajectory import (
    order_fling_picks,
    reached_gripper_trajectory,
    solve_gripper_trajectories,
    solve_gripper_trajectory,
    solve_trajectory,
)
from trtm_bench.robot.yumi import ARM_JOINTS_R, BASE_XYZ, GRIPPER_BASE, MOUNT_L, TCP_Z, YuMi, joint_name


@pytest.fixture(scope="module")
def robot() -> YuMi:
    return YuMi()


@pytest.fixture(scope="module")
def cloth():
    return rest_cloth("template_square")


def _rpy(r: float, p: float, y: float) -> np.ndarray:
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


def _tf(xyz, rpy) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = _rpy(*rpy)
    t[:3, 3] = xyz
    return t


def _rz(a: float) -> np.ndarray:
    return _tf((0, 0, 0), (0, 0, a))


def test_model_has_the_published_joints_and_limits(robot):
    assert robot.nq == 18
    for arm in "rl":
        a = robot.arms[arm]
        assert a.joint_names == tuple(joint_name(arm, s) for s in "1273456")
        np.testing.assert_allclose(a.lower, [j[3] for j in ARM_JOINTS_R])
        np.testing.assert_allclose(a.upper, [j[4] for j in ARM_JOINTS_R])
        np.testing.assert_allclose(a.velocity, [math.pi] * 4 + [6.98] * 3)
    assert robot.within_limits(robot.home)


def test_tool_point_matches_the_facts_table(robot, rng):
    """Forward kinematics composed by hand from the facts table equals Pinocchio's (the URDF text
    encodes the table)."""
    for _ in range(20):
        q = robot.random_configuration(rng)
        for arm in "rl":
            t = _tf(BASE_XYZ, (0, 0, 0))
            for k, (suffix, xyz, rpy, _, _) in enumerate(ARM_JOINTS_R):
                if k == 0 and arm == "l":
                    xyz, rpy = MOUNT_L
                idx = robot.model.joints[robot.model.getJointId(joint_name(arm, suffix))].idx_q
                t = t @ _tf(xyz, rpy) @ _rz(q[idx])
            t = t @ _tf(*GRIPPER_BASE) @ _tf((0, 0, TCP_Z), (0, 0, 0))
            p, rot = robot.tcp(q, arm)
            np.testing.assert_allclose(p, t[:3, 3], atol=1e-12)
            np.testing.assert_allclose(rot, t[:3, :3], atol=1e-12)


def test_link_poses_place_every_link(robot, rng):
    q = robot.random_configuration(rng)
    poses = robot.link_poses(q)
    assert set(poses) == set(robot.link_names) and "gripper_r_tcp" in poses and "world" not in poses
    xyz, quat = poses["gripper_l_tcp"]
    p, rot = robot.tcp(q, "l")
    np.testing.assert_allclose(xyz, p, atol=1e-12)
    np.testing.assert_allclose(pin.Quaternion(quat[3], *quat[:3]).toRotationMatrix(), rot, atol=1e-12)


def test_fk_pinocchio_and_pybullet_agree(robot, rng):
    qs = np.stack([robot.random_configuration(rng) for _ in range(200)])
    out = fk_agreement(robot, qs)
    assert out["links"] >= 22  # every link of both arms, grippers, fingers and tool points
    assert out["max_position_error_m"] < 1e-6, out
    assert out["max_rotation_error_rad"] < 1e-5, out


@pytest.mark.parametrize("arm", ["r", "l"])
@pytest.mark.parametrize("with_axis", [False, True])
def test_ik_reaches_reachable_targets(robot, rng, arm, with_axis):
    ik = ArmIK(robot, arm, seed=1)
    for _ in range(25):
        q_true = rng.uniform(ik.arm.lower, ik.arm.upper)
        target, rot = ik.fk(q_true)
        res = ik.solve(target, axis=rot[:, 2] if with_axis else None)
        assert res.ok, (target, res)
        assert np.all(res.q >= ik.arm.lower) and np.all(res.q <= ik.arm.upper)
        reached, rot_r = ik.fk(res.q)
        assert np.linalg.norm(reached - target) < 1e-3
        if with_axis:
            assert rot_r[:, 2] @ rot[:, 2] > math.cos(2e-3)


def test_ik_reports_unreachable_targets(robot):
    ik = ArmIK(robot, "r", seed=0)
    far = np.asarray(BASE_XYZ) + np.array([1.5, -0.3, 0.4])
    res = ik.solve(far)
    assert not res.ok and res.reason == "beyond_reach"
    assert res.pos_error > 0.5
    assert np.all(res.q >= ik.arm.lower) and np.all(res.q <= ik.arm.upper)
    # Low behind the right shoulder: reached only with the joint stops lifted.
    behind = np.asarray(BASE_XYZ) + np.array([-0.341, 0.094, 0.101])
    res = ik.solve(behind, restarts=32)
    assert not res.ok and res.reason == "joint_limits", res
    with pytest.raises(ValueError, match="target"):
        ik.solve(np.array([np.nan, 0.0, 0.0]))


def _fling(robot, cloth, pick_a, pick_b):
    template, vertices = cloth
    a, b = order_fling_picks(robot, vertices[template.index(*pick_a), :2], vertices[template.index(*pick_b), :2])
    return fling(vertices, template, a, b)[0]


def test_fling_becomes_joint_trajectories_within_limits(robot, cloth):
    traj = _fling(robot, cloth, (0, 10), (20, 10))  # mid-edges of the square, 0.30 m apart
    with BulletRobot(robot, stride=4) as bullet:
        jt = solve_gripper_trajectory(robot, traj, checker=bullet)
    n = int(traj.lengths[0])
    assert jt.q.shape == (n, robot.nq) and jt.reached.shape == (n, 2, 3) and jt.ok.shape == (n, 2)
    assert jt.report.ok, jt.report.messages
    assert jt.ok.all() and jt.report.unreached == [0, 0]
    assert robot.within_limits(jt.q).all()
    # The gripper that starts further to -y rides the right arm; reached = FK of q, within 1 mm of the programme.
    assert jt.arms == (("r", "l") if traj.positions[0, 0, 0, 1] < traj.positions[0, 1, 0, 1] else ("l", "r"))
    tcp = robot.tcp_positions(jt.q)
    np.testing.assert_allclose(jt.reached, np.stack([tcp[:, "rl".index(a)] for a in jt.arms], axis=1))
    assert np.linalg.norm(jt.reached - np.transpose(traj.positions[0, :, :n], (1, 0, 2)), axis=-1).max() < 1e-3
    # Time-scaled to the velocity limits, never faster than the programme.
    vel = jt.joint_velocities()
    assert np.all(np.abs(vel) <= robot.velocity * (1 + 1e-9))
    assert np.all(np.diff(jt.t) >= traj.frame_dt - 1e-12)
    assert jt.report.time_scale == pytest.approx(jt.t[-1] / jt.t_programme[-1])
    assert jt.report.time_scale >= 1.0 and jt.report.velocity_ratio > 1.0  # a fling outruns the joints
    assert jt.collisions is not None and jt.collisions.ok, jt.collisions
    assert max(jt.report.grasp_tilt_deg) < 5.0  # grasps from straight above
    m = {**jt.report.metrics(), **jt.collisions.metrics()}
    assert m["robot_ok"] and m["robot_unreached_frames"] == 0 and m["robot_collision_free"]


def test_out_of_reach_programme_is_reported_not_clipped(robot, cloth):
    traj = _fling(robot, cloth, (0, 10), (20, 10))
    n = int(traj.lengths[0])
    pos = np.transpose(traj.positions[0, :, :n], (1, 0, 2)) + np.array([0.30, 0.0, 0.0])
    jt = solve_trajectory(robot, pos, traj.frame_dt)
    assert not jt.report.ok
    assert sum(jt.report.unreached) > 0 and jt.report.reasons.get("beyond_reach", 0) > 0
    assert any("unreached" in msg for msg in jt.report.messages)
    bad = ~jt.ok
    assert np.all(jt.pos_error[bad] > 1e-3)
    assert all(jt.reasons[k][g] in ("beyond_reach", "joint_limits") for k, g in zip(*np.nonzero(bad)))
    assert robot.within_limits(jt.q).all()  # the best in-limit posture, not a clipped one
    tcp = robot.tcp_positions(jt.q)
    np.testing.assert_allclose(jt.reached, np.stack([tcp[:, "rl".index(a)] for a in jt.arms], axis=1))
    assert jt.report.metrics()["robot_unreached_frames"] == int(bad.sum())


def test_pick_place_uses_one_arm_and_resimulation_follows_the_robot(robot, cloth):
    template, vertices = cloth
    traj = pick_place(vertices, template, np.array([0.1, -0.1]), np.array([0.0, -0.2]))[0]
    jt = solve_gripper_trajectory(robot, traj)
    assert jt.arms == ("r",) and jt.report.ok, jt.report.messages
    other = robot.arms["l"].idx_q
    np.testing.assert_allclose(jt.q[:, other], np.repeat(robot.home[None, other], jt.n_frames, 0))
    assert np.all(jt.q[:, robot.arms["r"].finger_idx_q] == 0.0)  # holding all along
    follow = reached_gripper_trajectory(traj, [jt])
    np.testing.assert_allclose(follow.positions[0, 0, : jt.n_frames], jt.reached[:, 0])
    assert np.array_equal(follow.vertices, traj.vertices)
    slow = reached_gripper_trajectory(traj, [jt], retime=True)
    assert slow.n_frames == int(np.floor(jt.t[-1] / traj.frame_dt + 1e-9)) + 1 >= traj.n_frames
    np.testing.assert_allclose(slow.positions[0, 0, -1], jt.reached[-1, 0])
    # A batch: the mirrored pick-place rides the left arm.
    mirrored = pick_place(vertices, template, np.array([0.1, 0.1]), np.array([0.0, 0.2]))[0]
    batch = GripperTrajectory.stack([traj, mirrored])
    sols = solve_gripper_trajectories(robot, batch)
    assert [s.arms for s in sols] == [("r",), ("l",)] and all(s.report.ok for s in sols)
    follow = reached_gripper_trajectory(batch, sols)
    for b, s in enumerate(sols):
        np.testing.assert_allclose(follow.positions[b, 0, : s.n_frames], s.reached[:, 0])


def test_bad_input_is_named(robot):
    with pytest.raises(ValueError, match="gripper_positions"):
        solve_trajectory(robot, np.zeros((5, 3)), 0.01)
    with pytest.raises(ValueError, match="arms"):
        solve_trajectory(robot, np.zeros((5, 2, 3)), 0.01, arms=("r", "r"))
    with pytest.raises(ValueError, match="two arms"):
        solve_trajectory(robot, np.zeros((5, 3, 3)), 0.01)
    with pytest.raises(ValueError, match="frame_dt"):
        solve_trajectory(robot, np.zeros((5, 1, 3)), 0.0)


def test_collision_checks_see_the_table_and_the_other_arm(robot):
    with BulletRobot(robot) as bullet:
        assert bullet.check_trajectory(robot.home[None]).ok
        ik = {a: ArmIK(robot, a, seed=0) for a in "rl"}
        # The tool point 6 cm under the table top, pointing down: the gripper body dips into the table.
        q = robot.home.copy()
        r = ik["r"].solve(np.array([0.0, -0.15, -0.06]), axis=DOWN)
        assert r.ok
        q[robot.arms["r"].idx_q] = r.q
        rep = bullet.check_trajectory(q[None])
        assert rep.table_frames == [0] and rep.min_table_distance_m < 0
        # Both grippers at the same point: the arms collide.
        q = robot.home.copy()
        for a in "rl":
            s = ik[a].solve(np.array([0.0, 0.0, 0.25]), axis=DOWN)
            assert s.ok
            q[robot.arms[a].idx_q] = s.q
        rep = bullet.check_trajectory(q[None])
        assert rep.arm_frames == [0] and rep.min_arm_distance_m < 0 and not rep.ok


def test_cli_writes_a_loadable_urdf(tmp_path, capsys):
    parser = argparse.ArgumentParser()
    register(parser.add_subparsers(dest="command", required=True))
    out = tmp_path / "yumi.urdf"
    args = parser.parse_args(["robot", "urdf", "--out", str(out)])
    assert args.func(args) == 0
    model = pin.buildModelFromXML(out.read_text())
    assert model.nq == 18
    args = parser.parse_args(["robot", "check", "--trials", "1", "--json", str(tmp_path / "check.json"),
                              "--summary", str(tmp_path / "summary.json")])
    assert args.func(args) == 0
    assert "FK Pinocchio vs pybullet" in capsys.readouterr().out
    report = json.loads((tmp_path / "check.json").read_text())
    assert len(report["rows"]) == 1 and report["fk_agreement"]["max_position_error_m"] < 1e-6
    assert {"robot_ok", "robot_unreached_frames", "robot_collision_free"} <= set(report["rows"][0])
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["trials"] == 1 and summary["reached_within_limits"] == float(report["rows"][0]["robot_ok"])


def test_body_placement_reaches_the_action_workspace():
    from trtm_bench.robot.random_actions import run_place

    near, far = run_place([-0.40, -1.0], trials=2, seed=3)
    for action in ("fling", "pick_place", "drag"):
        assert near[f"{action}_reached"] >= 0.95, near
        assert far[f"{action}_reached"] < 0.5, far


def test_the_second_arm_is_solved_against_the_first(robot, cloth):
    """The diagonal flip of the flat cloth (the triangle's pair): with each arm solved on its own, the
    first-frame branches (drawn from seeded restarts) put the arms into each other for some seeds;
    ranked by the frames touching the other arm, the same assignment never touches."""
    from trtm_bench.manip.groups import group_members, group_positions

    template, vertices = cloth
    pos = group_positions(vertices[None], group_members(template))[0]
    a, b = order_fling_picks(robot, pos[0, :2], pos[24, :2])
    traj = fling(vertices, template, a, b)[0]
    touched = 0
    with BulletRobot(robot, stride=8) as bullet:
        for seed in range(4):
            alone = solve_gripper_trajectory(robot, traj, seed=seed)
            hits = bullet.arm_frames(alone.q)
            assert hits == bullet.check_trajectory(alone.q).arm_frames  # the arm-arm half of the check
            touched += bool(hits)
            together = solve_gripper_trajectory(robot, traj, arms=alone.arms, seed=seed, checker=bullet)
            assert together.report.ok, together.report.messages
            assert together.collisions.ok and bullet.arm_frames(together.q) == []
    assert touched >= 1
