"""`trtm-bench gap --measured DIR --out DIR`: diagnose, extend and report the sim-to-real gap."""

from __future__ import annotations

import argparse
import logging
from typing import Any

log = logging.getLogger(__name__)


def cmd_gap(args: argparse.Namespace) -> int:
    """Run `trtm-bench gap` from its parsed arguments (`run_gap`) and print the named causes and the
    verdict; returns the exit status 0."""
    from trtm_bench.gap.pipeline import run_gap

    data = run_gap(args.measured, args.out, causes=[c for c in args.causes.split(",") if c] if args.causes else None,
                   seed=args.seed, alpha=args.alpha, grid_n=args.grid_n, n_sim=args.n_sim, image_px=args.image_px,
                   device=args.device, max_causes=args.max_causes, strain_bound=args.strain_bound,
                   cloth_model=args.cloth_model, tier_ranges=args.tier_ranges)
    named = ", ".join(data["named_causes"]) or "none"
    verdict = {True: "; the model still does not fit the measurements down to their noise (unexplained)",
               False: "; the model fits the measurements down to their noise"}.get(data.get("unexplained"), "")
    print(f"{args.out}/gap.md: named causes: {named}{verdict}")
    return 0


def _fraction(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not 0 < value < 10:  # NaN too
        raise argparse.ArgumentTypeError(f"expected a strain fraction 0 < x < 10, got {text!r}")
    return value


def register(sub: Any) -> None:
    """Add the `gap` verb to the trtm-bench subparsers."""
    p = sub.add_parser("gap", help="measured vs simulated: residuals, named causes, fitted extension, gain, "
                                   "and what the model cannot explain",
                       epilog="example: trtm-bench gap --measured data/measured/rig --out reports/gap")
    p.add_argument("--measured", required=True, help="a measured folder (docs/measured_format.md)")
    p.add_argument("--out", required=True, help="folder for gap.md, gap.json, figures and the extension files")
    p.add_argument("--causes", default="", help="comma-separated candidate causes (default: all ten)")
    p.add_argument("--seed", type=int, default=0, help="seeds the episode split and the bootstraps (default: 0)")
    p.add_argument("--alpha", type=float, default=0.05, help="family-wise significance level (default: 0.05)")
    p.add_argument("--grid-n", type=int, default=7, help="grid values per simulated cause (default: 7)")
    p.add_argument("--n-sim", type=int, default=24, help="simulated episodes per model, unpaired (default: 24)")
    p.add_argument("--image-px", type=int, default=180, help="analysis image side, px, unpaired (default: 180)")
    p.add_argument("--max-causes", type=int, default=3, help="most causes named (default: 3)")
    p.add_argument("--strain-bound", type=_fraction, default=None, metavar="FRACTION",
                   help="largest structural edge strain of a sound simulated cloth, paired (default: 0.25, the "
                        "tiers' health bound); a simulation beyond it has failed and no fit rests on it")
    p.add_argument("--device", default="cpu", help="simulator device (default: cpu)")
    p.add_argument("--cloth-model", default=None, metavar="NAME",
                   help="named cloth model of the un-extended model (cloth/params.py CLOTH_MODELS; default: the "
                        "ClothParams defaults, symmetric)")
    p.add_argument("--tier-ranges", default=None, metavar="NAME",
                   help="named tier ranges that crumple an unpaired analysis' simulated set (cloth/tiers.py "
                        "TIER_RANGES; default: paper)")
    p.set_defaults(func=cmd_gap)


def main(argv: list[str] | None = None) -> int:
    """Run the verb on its own (`python -m trtm_bench.gap.cli gap ...`)."""
    from trtm_bench.errors import run_command

    parser = argparse.ArgumentParser(prog="trtm-bench")
    parser.add_argument("-v", "--verbose", action="store_true", help="show the traceback of a bad-input error")
    register(parser.add_subparsers(dest="verb", required=True))
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    return run_command(args.func, args, verbose=args.verbose)


if __name__ == "__main__":
    raise SystemExit(main())
