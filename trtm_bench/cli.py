"""The `trtm-bench` command line."""

from __future__ import annotations

import argparse
import logging
import sys


def _ints(text: str) -> tuple[int, ...]:
    try:
        values = tuple(int(v) for v in text.split(",") if v)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {text!r}") from None
    if not values or min(values) < 1:
        raise argparse.ArgumentTypeError(f"expected positive integers, got {text!r}")
    return values


def _words(text: str) -> tuple[str, ...]:
    return tuple(v for v in text.split(",") if v)


def cmd_bench_sim(args: argparse.Namespace) -> int:
    from trtm_bench.bench.sim import format_table, run_bench
    from trtm_bench.io import atomic_write_json

    report = run_bench(batches=args.batch, episodes=args.episodes, peers=args.peers,
                       blender_python=args.blender_python, device=args.device)
    if args.json:
        atomic_write_json(args.json, report)
    print(format_table(report))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="trtm-bench", description=__doc__)
    parser.add_argument("-v", "--verbose", action="store_true", help="log at INFO level")
    sub = parser.add_subparsers(dest="command", required=True)

    bench = sub.add_parser("bench", help="benchmarks, side by side with peers")
    bench_sub = bench.add_subparsers(dest="bench_command", required=True)
    b_sim = bench_sub.add_parser("sim", help="simulator episodes/s vs pybullet, MuJoCo, Blender")
    b_sim.add_argument("--json", help="write the full report here")
    b_sim.add_argument("--batch", type=_ints, default=(1, 64, 512), help="batch sizes (default 1,64,512)")
    b_sim.add_argument("--episodes", type=_words, default=("drop", "fold"))
    b_sim.add_argument("--peers", type=_words, default=("pybullet", "mujoco"),
                       help="peer engines to run (default pybullet,mujoco; empty string for none)")
    b_sim.add_argument("--blender-python", help="a Python with bpy (its own virtual environment)")
    b_sim.add_argument("--device", default="cpu")
    b_sim.set_defaults(func=cmd_bench_sim)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
