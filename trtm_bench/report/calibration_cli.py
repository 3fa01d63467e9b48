"""`trtm-bench calibrate compare SIM_DIR... --measured MESH_DIR --out DIR`: simulated cloths against
measured final meshes (docs/measured_meshes.md); `trtm-bench calibrate release-meshes RELEASE OUT`: the
authors' Blender samples as such a meshes folder."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path
from typing import Any

from trtm_bench.errors import InputError

log = logging.getLogger(__name__)


def cmd_release_meshes(args: argparse.Namespace) -> int:
    from trtm_bench.gap.meshes import write_meshes_from_release

    n = write_meshes_from_release(args.release, args.out, cloth=args.cloth, split=args.split, depth=not args.no_depth)
    print(f"{args.out}: {n} meshes of {args.cloth}/simu/{args.split}")
    return 0


def cmd_calibrate_compare(args: argparse.Namespace) -> int:
    from trtm_bench.report.calibration import FILES, run_calibration_compare

    names = list(args.name or [])
    if names and len(names) != len(args.sim_dirs):
        raise InputError(f"--name: expected one name per SIM_DIR ({len(args.sim_dirs)}), got {len(names)}")
    names = names or [Path(d).resolve().name for d in args.sim_dirs]
    if len(set(names)) != len(names):
        raise InputError(f"--name: set names must differ, got {names} (give --name per SIM_DIR)")
    result = run_calibration_compare(dict(zip(names, args.sim_dirs)), args.measured, args.out, seed=args.seed,
                                     n_perm=args.n_perm, n_boot=args.n_boot, per_tier=args.per_tier)
    ref = result["target_halves_energy"]
    print(f"{Path(args.out) / FILES['markdown']}: energy test p-values (target halves against each other: "
          f"{ref['p_value']:.3g})")
    for name, entry in result["sets"].items():
        ps = ", ".join(f"{h} {entry['halves'][h]['energy']['p_value']:.3g}" for h in ("fit", "held"))
        print(f"  {name} ({entry['n']} cloths): {ps}")
    return 0


def register(sub: Any) -> None:
    """Add the `calibrate` verb (`calibrate compare`) to the trtm-bench subparsers."""
    p = sub.add_parser("calibrate", help="simulated cloth distributions against measured final meshes")
    verbs = p.add_subparsers(dest="calibrate_command", required=True)
    c = verbs.add_parser("compare", help="statistics, two-sample tests and the energy test against both halves "
                                         "of a meshes folder")
    c.add_argument("sim_dirs", nargs="+", metavar="SIM_DIR",
                   help="a generated tier folder or a folder of tiers (one named set each)")
    c.add_argument("--measured", required=True, help="a meshes folder (docs/measured_meshes.md)")
    c.add_argument("--out", required=True, help="folder for calibration.md, calibration.json, calibration_hist.png, "
                   "calibration_strain_turn.png")
    c.add_argument("--name", action="append", help="name of the set, once per SIM_DIR in order "
                                                   "(default: the folder names)")
    c.add_argument("--seed", type=int, default=0, help="seed of the halves, bootstraps and permutations")
    c.add_argument("--n-perm", type=int, default=None, help="permutations of the energy test (default 2000)")
    c.add_argument("--n-boot", type=int, default=None, help="bootstrap resamples (default 2000)")
    c.add_argument("--per-tier", type=int, default=None, metavar="N",
                   help="the first N cloths of each tier of every set (default: all; a large set's statistics take "
                        "a while)")
    c.set_defaults(func=cmd_calibrate_compare)
    r = verbs.add_parser("release-meshes", help="the authors' Blender samples (RELEASE/CLOTH/simu/SPLIT) as a meshes "
                                                "folder in metres",
                         description="example: trtm-bench calibrate release-meshes ../shared/trtm_release "
                                     "data/calibration/blender")
    r.add_argument("release", help="the authors' release folder (read only)")
    r.add_argument("out", help="the meshes folder to write")
    r.add_argument("--cloth", default="template_square", help="cloth folder of the release (default template_square)")
    r.add_argument("--split", default="test", help="split of its simu folder (default test)")
    r.add_argument("--no-depth", action="store_true", help="leave out the depth PNGs (default: copied beside the meshes)")
    r.set_defaults(func=cmd_release_meshes)


def main(argv: list[str] | None = None) -> int:
    """Run the verb on its own (`python -m trtm_bench.report.calibration_cli calibrate compare ...`)."""
    parser = argparse.ArgumentParser(prog="trtm-bench")
    register(parser.add_subparsers(dest="verb", required=True))
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    return args.func(args)


if __name__ == "__main__":
    raise SystemExit(main())
