"""Trials carried out by the YuMi: joint states and robot metrics in the episodes and results, the
cloth following the gripper points the robot reaches, unreachable picks reported, and --no-robot."""

from __future__ import annotations

import json
from dataclasses import asdict

import numpy as np
import pytest

from trtm_bench.cloth.simulator import ClothSimulator
from trtm_bench.cloth.templates import square
from trtm_bench.manip import groups as G
from trtm_bench.manip.cli import main
from trtm_bench.manip.execution import RobotExecutor, combine
from trtm_bench.manip.policies import Choice, QueryingPolicy
from trtm_bench.manip.querying import (
    FORMAT,
    MANIP_DRAG,
    MANIP_FLING,
    VERSION,
    pick_order_name,
)
from trtm_bench.manip.trials import TrialSpec, act, run_trials

ROBOT_KEYS = ("robot_reached", "robot_ok", "robot_unreached_frames", "robot_beyond_reach_frames",
              "robot_joint_limit_frames", "robot_missed_grasps", "robot_time_scale", "robot_collision_free",
              "robot_table_collision_frames", "robot_arm_collision_frames", "robot_frames")


@pytest.fixture(scope="module")
def template():
    return square()


@pytest.fixture(scope="module")
def sim(template):
    return ClothSimulator(template)


@pytest.fixture(scope="module")
def robot():
    with RobotExecutor() as r:
        yield r


def _list(robot_executor) -> dict:
    """A one-level triangle list (the diagonal corners), ordered as trials with `robot_executor` order picks."""
    t = square()
    return {"format": FORMAT, "version": VERSION,
            "template": {"name": t.name, "rows": t.rows, "cols": t.cols, "size_x": t.size_x, "size_y": t.size_y},
            "fling": asdict(MANIP_FLING),
            "pick_order": pick_order_name(None if robot_executor is None else robot_executor.robot),
            "targets": {"triangle": {"levels": [[list(p) for p in G.DIAGONAL_CORNERS]]}}}


def test_dual_arm_trial_with_the_robot_logs_joints_and_robot_metrics(tmp_path, robot, capsys):
    from trtm_bench.log.read import mcap_messages, read_mcap

    q = tmp_path / "q.json"
    q.write_text(json.dumps(_list(robot)))
    out = tmp_path / "robot"
    assert main(["trial", "dual-arm", "--target", "triangle", "--count", "1", "--tiers", "drag",
                 "--querying", str(q), "--writers", "mcap", "--out", str(out)]) == 0
    row = json.loads((out / "results" / "drag" / "00000.json").read_text())
    for key in ROBOT_KEYS:
        assert key in row and f"{key}_1" in row, key
    assert row["robot_frames"] > 500 and row["robot_time_scale"] >= 1.0
    assert row["robot_unreached_frames"] == row["robot_unreached_frames_1"]
    assert isinstance(row["picks_swapped_1"], bool) and row["pair_1"] in ("0-24", "24-0", "4-20", "20-4")
    assert 0.0 <= row["similarity_1"] <= 1.0  # the result format of the trials without the robot, kept
    summary = json.loads((out / "summary.json").read_text())
    assert 0.0 <= summary["tiers"]["all"]["robot_reached"]["mean"] <= 1.0

    mcap = out / "episodes" / "drag" / "00000.mcap"
    ep = read_mcap(mcap)
    assert ep.message_counts["/joint_states"] >= row["robot_frames_1"] // (2 * 24)
    assert "yumi_joint_1_r" in ep.attachments["robot.urdf"].decode()
    states = [m for _, m in mcap_messages(mcap, "/joint_states")]
    assert len(states[0].joints) == robot.robot.nq
    np.testing.assert_allclose([j.position for j in states[0].joints], robot.home)  # the rest posture first
    assert max(abs(a.position - b.position) for a, b in zip(states[0].joints, states[len(states) // 2].joints)) > 0.1
    metrics = [m for _, m in mcap_messages(mcap, "/metrics")]
    assert any("robot_time_scale" in json.dumps(m) for m in metrics)

    # Without the robot: the same trial with free-floating grippers, no joints, no robot keys.
    q.write_text(json.dumps(_list(None)))
    free = tmp_path / "free"
    assert main(["trial", "dual-arm", "--target", "triangle", "--count", "1", "--tiers", "drag", "--no-robot",
                 "--querying", str(q), "--writers", "mcap", "--out", str(free)]) == 0
    row_free = json.loads((free / "results" / "drag" / "00000.json").read_text())
    assert not any(k.startswith("robot_") for k in row_free)
    assert "/joint_states" not in read_mcap(free / "episodes" / "drag" / "00000.mcap").message_counts
    # a list ordered for the robot is refused by trials without it
    q.write_text(json.dumps(_list(robot)))
    assert main(["trial", "dual-arm", "--target", "triangle", "--count", "1", "--tiers", "drag", "--no-robot",
                 "--querying", str(q), "--out", str(tmp_path / "x")]) == 2
    assert "pick_order" in capsys.readouterr().err


def test_the_cloth_follows_the_reached_not_the_commanded_gripper(sim, template, robot):
    """A drag whose place point lies beyond the arm's reach: at the end of the programme (still held)
    the grasped vertex is where the arm got to, not at the place point; without the robot it is at the
    place point. After the release and settling it stays nearer the reached point."""
    from trtm_bench.cloth.actions import pick_place
    from trtm_bench.cloth.trajectory import GripperTrajectory

    x = sim.rest_state(1)
    place = np.array([0.80, 0.0])
    traj, _ = pick_place(x[0], template, np.array([0.05, -0.05]), place, MANIP_DRAG)
    held = GripperTrajectory(traj.positions, traj.active, traj.vertices, traj.frame_dt, 0)  # no release
    follow, reports = robot.execute(held, [3])
    m = reports[0].metrics()
    assert not m["robot_reached"] and m["robot_beyond_reach_frames"] > 0 and m["robot_missed_grasps"] == 0
    reached = reports[0].joints.reached[-1, 0]
    commanded = held.positions[0, 0, -1]
    assert np.linalg.norm(reached - commanded) > 0.2  # the arm stops well short of the place point
    v = int(held.vertices[0, 0, 0])  # the vertex the gripper closes on
    end = sim.run(x, follow).vertices[0, v]
    assert np.linalg.norm(end - reached) < 0.005
    free = sim.run(x, held).vertices[0, v]
    assert np.linalg.norm(free - commanded) < 0.005
    # what is not reached is said, and so are collisions
    from trtm_bench.robot import CollisionReport

    text = " ".join(reports[0].messages())
    assert "beyond_reach" in text and "grasp missed" not in text
    reports[0].joints.collisions = CollisionReport(10, [2], [3, 4], -0.01, -0.02, {"yumi_link_3_r": 1}, {"a|b": 2})
    text = " ".join(reports[0].messages())
    assert "arm-table collisions at 1 checked frames (yumi_link_3_r)" in text and "arm-arm collisions at 2" in text
    m = reports[0].metrics()
    assert m["robot_collision_free"] is False and m["robot_arm_collision_frames"] == 2

    # The trials' path (programme, robot, simulation with settling).
    spec = TrialSpec("single-arm", "ours", tiers=("drag",), count=1)
    done = act(spec, sim, x, [Choice(np.array([[0.05, -0.05], place]))], MANIP_FLING, MANIP_DRAG, robot, [3])
    end = done.result.vertices[0, v, :2]
    assert np.linalg.norm(end - place) > 2 * np.linalg.norm(end - done.reports[0].joints.reached[-1, 0, :2])


def test_an_unreachable_pick_is_reported(tmp_path, template):
    """The cloth out of the robot's reach (the body 2 m behind it): both grasps missed, beyond-reach
    frames counted in the trial's metrics, and the cloth is not moved by grippers that never got there."""
    from trtm_bench.manip.observe import GroundTruthSource

    lists = _list(None)
    with RobotExecutor(base_xyz=(-2.0, 0.0, 0.0)) as far:
        lists["pick_order"] = pick_order_name(far.robot)
        spec = TrialSpec("dual-arm", "ours", target="triangle", tiers=("drag",), count=1, writers=("mcap",))
        run_trials(spec, tmp_path, GroundTruthSource(template, noise=None), QueryingPolicy(lists, "triangle", template),
                   robot=far, progress=False)
    row = json.loads((tmp_path / "results" / "drag" / "00000.json").read_text())
    assert row["robot_missed_grasps"] == 2 and not row["robot_reached"] and not row["robot_ok"]
    assert row["robot_beyond_reach_frames"] == row["robot_unreached_frames"] == row["robot_frames"]
    assert "beyond_reach" in row["robot_messages_1"] and "grasp missed" in row["robot_messages_1"]
    assert row["coverage_1"] == pytest.approx(row["coverage_0"], abs=0.02)


def test_combine_sums_counts_and_keeps_the_worst():
    a = {"robot_ok": True, "robot_arms": "r", "robot_unreached_frames": 0, "robot_min_arm_distance_m": 0.05,
         "robot_max_pos_error_m": 1e-4, "robot_time_scale": 1.0, "robot_duration_s": 2.0}
    b = {"robot_ok": False, "robot_arms": "l", "robot_unreached_frames": 7, "robot_min_arm_distance_m": 0.02,
         "robot_max_pos_error_m": 0.2, "robot_time_scale": 2.0, "robot_duration_s": 4.0}
    c = combine([a, b])
    assert c["robot_ok"] is False and c["robot_arms"] == "r+l" and c["robot_unreached_frames"] == 7
    assert c["robot_min_arm_distance_m"] == 0.02 and c["robot_max_pos_error_m"] == 0.2
    assert c["robot_duration_s"] == 6.0 and c["robot_time_scale"] == pytest.approx(6.0 / 4.0)
