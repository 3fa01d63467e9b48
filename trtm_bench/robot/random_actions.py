"""Random gripper programmes on a flat cloth carried out by the robot: the `robot check` report (reach,
joint limits, time scale, collisions, and Pinocchio's forward kinematics against pybullet's) and the
`robot place` survey (the workspace reach of body placements).

The cloth is a template lying flat on the table as the simulator lays it (`rest_cloth`); positions are
metres in the trial world.
"""

from __future__ import annotations

from typing import Any

import numpy as np


def rest_cloth(template_name: str) -> tuple[Any, np.ndarray]:
    """A template and its flat rest vertices on the table (`[V, 3]` m), as the simulator lays it."""
    from trtm_bench.cloth.params import ClothParams
    from trtm_bench.cloth.templates import get_template

    template = get_template(template_name)
    p = ClothParams()
    return template, template.vertices_rest + np.array([0.0, 0.0, p.table_height + p.thickness / 2])


def run_check(action: str, trials: int, seed: int = 0, template_name: str = "template_square",
              min_pick_distance: float = 0.15,
              fk_configurations: int = 100, stride: int = 2) -> dict[str, Any]:
    """Random `action` trials ('fling' or 'pick_place') on a flat cloth through the robot: per trial the
    trajectory report and the collision report (every `stride`-th frame), plus Pinocchio-vs-pybullet
    forward kinematics over `fk_configurations` random ones.

    `seed` seeds the actions (and trial i's IK with `seed + i`); `min_pick_distance`: fling picks at least
    this far apart, m. The report: `action`, `trials`, `seed`, `base_xyz` (m), `fk_agreement` and one row a
    trial (the action's parameters, `TrajectoryReport.metrics()`, `CollisionReport.metrics()`, `messages`).
    """
    from tqdm import tqdm

    from trtm_bench.cloth.actions import fling, pick_place
    from trtm_bench.robot.check import BulletRobot, fk_agreement
    from trtm_bench.robot.trajectory import order_fling_picks, solve_gripper_trajectory
    from trtm_bench.robot.yumi import YuMi

    if action not in ("fling", "pick_place"):
        raise ValueError(f"robot check: action must be 'fling' or 'pick_place', got {action!r}")
    rng = np.random.default_rng(seed)
    robot = YuMi()
    template, vertices = rest_cloth(template_name)
    fk = fk_agreement(robot, np.stack([robot.random_configuration(rng) for _ in range(fk_configurations)]))
    rows = []
    with BulletRobot(robot, stride=stride) as bullet:
        for i in tqdm(range(trials), desc=f"robot {action}", unit="trial", disable=None):
            if action == "fling":
                while True:
                    a, b = vertices[rng.integers(len(vertices)), :2], vertices[rng.integers(len(vertices)), :2]
                    if np.linalg.norm(a - b) >= min_pick_distance:
                        break
                a, b = order_fling_picks(robot, a, b)
                traj, params = fling(vertices, template, a, b)
                params["picks_xy"] = [a.tolist(), b.tolist()]
            else:
                a = vertices[rng.integers(len(vertices)), :2]
                angle = rng.uniform(0, 2 * np.pi)
                b = a + rng.uniform(0.05, 0.2) * np.array([np.cos(angle), np.sin(angle)])
                traj, params = pick_place(vertices, template, a, b)
            jt = solve_gripper_trajectory(robot, traj, seed=seed + i, checker=bullet)
            col = jt.collisions
            rows.append({"trial": i, **params, **jt.report.metrics(), **col.metrics(),
                         "messages": jt.report.messages})
    return {"action": action, "trials": trials, "seed": seed, "base_xyz": list(robot.base_xyz),
            "fk_agreement": fk, "rows": rows}


def summarize_check(report: dict[str, Any]) -> dict[str, Any]:
    """Flat metrics of a check report (fractions over its trials), for `dvc metrics`."""
    rows = report["rows"]
    n = max(len(rows), 1)
    return {"action": report["action"], "trials": len(rows),
            "reached_within_limits": sum(r["robot_ok"] for r in rows) / n,
            "collision_free": sum(r["robot_collision_free"] for r in rows) / n,
            "unreached_frames": int(sum(r["robot_unreached_frames"] for r in rows)),
            "discontinuities": int(sum(r["robot_discontinuities"] for r in rows)),
            "median_time_scale": float(np.median([r["robot_time_scale"] for r in rows])) if rows else 0.0,
            "max_time_scale": float(max((r["robot_time_scale"] for r in rows), default=0.0)),
            "fk_max_position_error_m": float(report["fk_agreement"]["max_position_error_m"])}


def workspace_points(trials: int, seed: int = 0, template_name: str = "template_square", every: int = 25,
                     min_pick_distance: float = 0.15, base_xyz: tuple[float, float, float] | None = None
                     ) -> dict[str, np.ndarray]:
    """Gripper points (every `every`-th frame) of random flings (picks ordered so the pull-back heads
    to a robot at `base_xyz`), pick-places and drags on a flat cloth: `{action: [N, 3]}` m."""
    from trtm_bench.cloth.actions import fling, pick_place, sample_drag
    from trtm_bench.robot.yumi import BASE_XYZ

    base = BASE_XYZ if base_xyz is None else base_xyz
    rng = np.random.default_rng(seed)
    template, vertices = rest_cloth(template_name)
    out: dict[str, list[np.ndarray]] = {"fling": [], "pick_place": [], "drag": []}
    for _ in range(trials):
        while True:
            a, b = vertices[rng.integers(len(vertices)), :2], vertices[rng.integers(len(vertices)), :2]
            if np.linalg.norm(a - b) >= min_pick_distance:
                break
        normal = np.array([-(b - a)[1], (b - a)[0]])
        if float(-normal @ np.asarray(base[:2])) < 0:
            a, b = b, a
        out["fling"].append(fling(vertices, template, a, b)[0].positions[0][:, ::every].reshape(-1, 3))
        p = vertices[rng.integers(len(vertices)), :2]
        angle = rng.uniform(0, 2 * np.pi)
        place = p + rng.uniform(0.05, 0.2) * np.array([np.cos(angle), np.sin(angle)])
        out["pick_place"].append(pick_place(vertices, template, p, place)[0].positions[0, 0, ::every])
        out["drag"].append(sample_drag(vertices, template, rng)[0].positions[0, 0, ::every])
    return {k: np.concatenate(v) for k, v in out.items()}


def run_place(xs: list[float], trials: int = 30, seed: int = 0, restarts: int = 4) -> list[dict[str, Any]]:
    """For each body x (m, on the table, facing +x): the fraction of workspace points of
    `workspace_points` each arm on its side reaches, and reaches pointing straight down."""
    from tqdm import tqdm

    from trtm_bench.robot.ik import DOWN, ArmIK
    from trtm_bench.robot.yumi import YuMi

    rows = []
    for x in tqdm(xs, desc="body x", unit="pose", disable=None):
        robot = YuMi(base_xyz=(x, 0.0, 0.0))
        points = workspace_points(trials, seed, base_xyz=robot.base_xyz)
        iks = {a: ArmIK(robot, a, seed=seed) for a in "rl"}
        row: dict[str, Any] = {"base_x": x}
        for action, pts in points.items():
            reached = down = 0
            for p in pts:
                ik = iks["r" if p[1] <= 0 else "l"]
                res = ik.solve(p, axis=DOWN, restarts=restarts, classify=False)
                down += res.ok
                reached += res.ok or ik.solve(p, restarts=restarts, classify=False).ok
            row[f"{action}_reached"] = reached / len(pts)
            row[f"{action}_down"] = down / len(pts)
            row[f"{action}_points"] = len(pts)
        rows.append(row)
    return rows
