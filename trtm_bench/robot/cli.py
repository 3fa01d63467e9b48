"""`trtm-bench robot ...`: write the model's URDF; check reach, limits and collisions on random actions;
measure the workspace reach of body placements."""

from __future__ import annotations

import argparse
import logging
from typing import Any

import numpy as np

log = logging.getLogger(__name__)


def _base(text: str) -> tuple[float, float, float]:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected x,y,z in metres, got {text!r}") from None
    if len(values) != 3:
        raise argparse.ArgumentTypeError(f"expected x,y,z in metres, got {text!r}")
    return values  # type: ignore[return-value]


def _floats(text: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(",") if v]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated metres, got {text!r}") from None
    if not values:
        raise argparse.ArgumentTypeError(f"expected comma-separated metres, got {text!r}")
    return values


def cmd_urdf(args: argparse.Namespace) -> int:
    from trtm_bench.io import atomic_write_text
    from trtm_bench.robot.yumi import make_urdf

    atomic_write_text(args.out, make_urdf(args.base))
    print(f"{args.out}: YuMi-like model, body at {args.base}")
    return 0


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
    forward kinematics over `fk_configurations` random ones."""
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


def format_check(report: dict[str, Any]) -> str:
    """The check report as a text table and a summary line."""
    head = f"{'trial':>5} {'ok':>3} {'arms':>4} {'unreached':>9} {'jumps':>5} {'time x':>6} {'tilt deg':>8} " \
           f"{'table':>5} {'arm-arm':>7} {'min arm m':>9}"
    lines = [head]
    for r in report["rows"]:
        lines.append(f"{r['trial']:>5} {'y' if r['robot_ok'] else 'n':>3} {r['robot_arms']:>4} "
                     f"{r['robot_unreached_frames']:>9} {r['robot_discontinuities']:>5} {r['robot_time_scale']:>6.2f} "
                     f"{r['robot_max_grasp_tilt_deg']:>8.1f} {r['robot_table_collision_frames']:>5} "
                     f"{r['robot_arm_collision_frames']:>7} {r['robot_min_arm_distance_m']:>9.3f}")
    rows = report["rows"]
    n = max(len(rows), 1)
    fk = report["fk_agreement"]
    lines.append(f"{report['action']}: {sum(r['robot_ok'] for r in rows)}/{len(rows)} reached within limits, "
                 f"{sum(r['robot_collision_free'] for r in rows)}/{len(rows)} collision-free, "
                 f"median time scale {np.median([r['robot_time_scale'] for r in rows]) if rows else 0:.2f}; "
                 f"FK Pinocchio vs pybullet: {fk['max_position_error_m']:.1e} m over {fk['configurations']} "
                 f"configurations ({n} trials)")
    return "\n".join(lines)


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


def cmd_place(args: argparse.Namespace) -> int:
    from trtm_bench.io import atomic_write_json

    rows = run_place(list(args.x), trials=args.trials, seed=args.seed)
    if args.json:
        atomic_write_json(args.json, rows)
    print(f"{'body x m':>8} " + " ".join(f"{a + ' reached/down':>24}" for a in ("fling", "pick_place", "drag")))
    for r in rows:
        print(f"{r['base_x']:>8.2f} " + " ".join(f"{r[a + '_reached']:>15.2f} / {r[a + '_down']:.2f}"
                                               for a in ("fling", "pick_place", "drag")))
    return 0


def cmd_check(args: argparse.Namespace) -> int:
    from trtm_bench.io import atomic_write_json

    report = run_check(args.action, args.trials, seed=args.seed, template_name=args.template,
                       min_pick_distance=args.min_pick_distance)
    if args.json:
        atomic_write_json(args.json, report)
    if args.summary:
        atomic_write_json(args.summary, summarize_check(report))
    print(format_check(report))
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add `robot urdf` and `robot check` to the `trtm-bench` subcommands."""
    robot = sub.add_parser("robot", help="the dual-arm YuMi-like model: URDF, reach and collision checks")
    rsub = robot.add_subparsers(dest="robot_command", required=True)
    from trtm_bench.robot.yumi import BASE_XYZ

    urdf = rsub.add_parser("urdf", help="write the model's URDF (placed in the trial world)")
    urdf.add_argument("--out", required=True, help="URDF file to write")
    urdf.add_argument("--base", type=_base, default=BASE_XYZ, help="body frame x,y,z in the trial world, m")
    urdf.set_defaults(func=cmd_urdf)

    check = rsub.add_parser("check", help="random actions on a flat cloth: reach, limits, time scale, collisions")
    check.add_argument("--action", choices=("fling", "pick_place"), default="fling",
                       help="dual-arm fling or single-arm pick-and-place programmes (default: fling)")
    check.add_argument("--trials", type=int, default=10, help="random actions checked (default: 10)")
    check.add_argument("--seed", type=int, default=0, help="seeds the random actions (default: 0)")
    check.add_argument("--template", default="template_square", help="the cloth (default: template_square)")
    check.add_argument("--min-pick-distance", type=float, default=0.15,
                       help="fling picks at least this far apart, m (closer grippers collide)")
    check.add_argument("--json", help="write the full report (per-trial metrics and messages) here")
    check.add_argument("--summary", help="write flat metrics (fractions over the trials) here")
    check.set_defaults(func=cmd_check)

    place = rsub.add_parser("place", help="workspace reach of random actions for several body positions")
    place.add_argument("--x", type=_floats, default=[-0.55, -0.45, -0.40, -0.35, -0.25],
                       help="body x positions to try, m, comma-separated")
    place.add_argument("--trials", type=int, default=30, help="random actions per body position (default: 30)")
    place.add_argument("--seed", type=int, default=0, help="seeds the random actions (default: 0)")
    place.add_argument("--json", help="write the rows here")
    place.set_defaults(func=cmd_place)
