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


def cmd_place(args: argparse.Namespace) -> int:
    from trtm_bench.io import atomic_write_json
    from trtm_bench.robot.random_actions import run_place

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
    from trtm_bench.robot.random_actions import run_check, summarize_check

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
