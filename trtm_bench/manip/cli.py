"""`trtm-bench trial ...`: querying lists, baseline training, dual-arm and single-arm trials (`trial fig5`, which
draws Fig. 5, is `report.fig5_cli`'s: it adds itself to `trial_subcommands`). The work is `manip.pipeline`'s."""

from __future__ import annotations

import argparse
import json

from trtm_bench.manip.factory import DUAL_ARM_POLICIES, MESHES, SINGLE_ARM_POLICIES
from trtm_bench.manip.pipeline import (
    BASELINES,
    DEFAULT_QUERYING,
    DEFAULT_VALUE_NET,
    DEFAULT_VCD,
    TrialOptions,
    baseline_lines,
    make_querying,
    querying_lines,
    run_dual_arm,
    run_single_arm,
    train_baseline,
    trials_lines,
)


def _words(text: str) -> tuple[str, ...]:
    return tuple(v for v in text.split(",") if v)


def _groups(text: str) -> list[int]:
    try:
        return [int(v) for v in text.split(",") if v]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated group indices, got {text!r}") from None


def cmd_querying(args: argparse.Namespace) -> int:
    """Run `trial querying` (`make_querying`) and print each target's first level; returns the exit status 0."""
    lists = make_querying(args.out, template=args.template, groups=args.groups, tolerance=args.tolerance,
                          fling=json.loads(args.fling) if args.fling else None, robot=args.robot,
                          cloth_model=args.cloth_model)
    for line in querying_lines(lists):
        print(line)
    return 0


def cmd_train(args: argparse.Namespace) -> int:
    """Run `trial train` (`train_baseline`) and print the baseline's file and last losses; returns 0."""
    history = train_baseline(args.baseline, args.out, samples=args.samples, epochs=args.epochs, seed=args.seed,
                             template=args.template)
    for line in baseline_lines(args.out, args.baseline, history):
        print(line)
    return 0


def _fling_variant(text: str) -> dict[str, float]:
    """`forward=0.10,stretch=1.0` -> FlingRanges overrides (checked against its fields)."""
    from trtm_bench.manip.querying import fling_ranges

    out = {}
    for item in text.split(","):
        key, sep, value = item.partition("=")
        try:
            if not sep:
                raise ValueError
            out[key.strip()] = float(value)
        except ValueError:
            raise argparse.ArgumentTypeError(f"--variant {text!r}: expected FIELD=VALUE[,FIELD=VALUE], "
                                             f"got {item!r}") from None
    try:
        fling_ranges(out)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"--variant {text!r}: {exc}") from None
    return out


def _options(args: argparse.Namespace) -> TrialOptions:
    return TrialOptions(count=args.count, mesh=args.mesh, tiers=args.tiers, checkpoint=args.checkpoint,
                        noise=args.noise, test_rotations=args.test_rotations, seed=args.seed, batch=args.batch,
                        template=args.template, cloth_model=args.cloth_model, tier_ranges=args.tier_ranges,
                        writers=args.writers, robot=args.robot, retime=args.retime)


def cmd_dual_arm(args: argparse.Namespace) -> int:
    """Run (or finish) `trial dual-arm` (`run_dual_arm`) and print the summary lines; returns 0."""
    summary = run_dual_arm(args.out, args.target, _options(args), policy=args.policy, querying=args.querying,
                           value_net=args.value_net, fling=json.loads(args.fling) if args.fling else None,
                           candidates=args.candidates, variants=args.variant, partial_levels=args.partial_levels,
                           tip_levels=args.tip_levels)
    for line in trials_lines(args.out, summary):
        print(line)
    return 0


def cmd_single_arm(args: argparse.Namespace) -> int:
    """Run (or finish) `trial single-arm` (`run_single_arm`) and print the summary lines; returns 0."""
    summary = run_single_arm(args.out, _options(args), policy=args.policy, vcd=args.vcd, shots=args.shots)
    for line in trials_lines(args.out, summary):
        print(line)
    return 0


def _common(p: argparse.ArgumentParser) -> None:
    from trtm_bench.cloth.tiers import TIERS

    p.add_argument("--mesh", choices=MESHES, default="gt", help="Simu-GT or Simu-RE (needs --checkpoint)")
    p.add_argument("--count", type=int, required=True, help="trials per tier")
    p.add_argument("--tiers", type=_words, default=TIERS, help="comma-separated (default drag,fold,drop)")
    p.add_argument("--checkpoint", help="reconstruction GNN for --mesh re: a best.pt of `trtm-bench train`, "
                   "or a model folder of `trtm-bench export-model`")
    p.add_argument("--noise", default="two_scale", help="sensor noise on the observation (render.sensor name)")
    p.add_argument("--test-rotations", type=int, default=8, help="8: the authors' test-time selection; 1: plain")
    p.add_argument("--seed", type=int, default=0, help="seeds the crumpled cloths and the policies (default: 0)")
    p.add_argument("--batch", type=int, default=16, help="cloths simulated together (default: 16)")
    p.add_argument("--template", default="template_square", help="the cloth (default: template_square)")
    p.add_argument("--cloth-model", default="symmetric", metavar="NAME",
                   help="named cloth model of the trials' crumpling and manipulation (cloth/params.py CLOTH_MODELS; "
                        "default: symmetric, the trials' cloth so far; blender_fit: the calibrated one)")
    p.add_argument("--tier-ranges", default="paper", metavar="NAME",
                   help="named tier ranges that crumple the cloths (cloth/tiers.py TIER_RANGES; default: paper)")
    p.add_argument("--writers", type=_words, default=("mcap", "rerun"), help="episode writers (trtm_bench.log)")
    p.add_argument("--no-robot", dest="robot", action="store_false",
                   help="free-floating grippers that follow the programme exactly (default: the YuMi carries it out)")
    p.add_argument("--no-retime", dest="retime", action="store_false",
                   help="with the robot, the cloth keeps the programme's timing (default: the robot's time-scaled clock)")
    p.add_argument("--out", required=True, help="trials folder: trials.csv, summary.json, spec.json, episodes/ (resumed)")


def trial_subcommands(sub) -> argparse._SubParsersAction:
    """The subcommands of the `trial` verb that `register` added to `sub` (the `trtm-bench` subparsers),
    for the verbs of `trial` whose work lives below `manip` (`trial fig5` draws a figure: `report/`)."""
    trial = sub.choices["trial"]
    return next(a for a in trial._actions if isinstance(a, argparse._SubParsersAction))


def register(sub) -> None:
    """Add `trial` and its subcommands to the `trtm-bench` subparsers."""
    trial = sub.add_parser("trial", help="manipulation trials in the simulator (Fig. 5)")
    tsub = trial.add_subparsers(dest="trial_command", required=True)

    q = tsub.add_parser("querying", help="querying lists from flips of the canonical cloth through every group pair")
    q.add_argument("--out", default=DEFAULT_QUERYING, help=f"the querying lists, JSON (default: {DEFAULT_QUERYING})")
    q.add_argument("--template", default="template_square", help="the cloth (default: template_square)")
    q.add_argument("--groups", type=_groups, default=None, help="only pairs among these groups (default: all 25)")
    q.add_argument("--tolerance", type=float, default=0.03, help="similarity band of one level")
    q.add_argument("--fling", help='JSON overrides of the fling, e.g. {"swing_speed": 0.6}')
    q.add_argument("--cloth-model", default="symmetric", metavar="NAME",
                   help="named cloth model the canonical cloth is flipped with (cloth/params.py CLOTH_MODELS; "
                        "default: symmetric; use the trials' --cloth-model)")
    q.add_argument("--no-robot", dest="robot", action="store_false",
                   help="flip each pair group i first, as trials with --no-robot do (default: the pull-back towards the "
                        "robot, as the robot trials order the picks)")
    q.set_defaults(func=cmd_querying)

    tr = tsub.add_parser("train", help="train a baseline in the simulator (value-net or vcd)")
    tr.add_argument("--baseline", choices=BASELINES, required=True,
                    help="value-net: FlingBot-style pair values from images; vcd: a learned dynamics model for "
                         "random-shooting drags")
    tr.add_argument("--samples", type=int, default=256, help="simulated actions to learn from (default: 256)")
    tr.add_argument("--epochs", type=int, default=40, help="passes over those samples (default: 40)")
    tr.add_argument("--seed", type=int, default=0, help="seeds the simulated samples and training (default: 0)")
    tr.add_argument("--template", default="template_square", help="the cloth (default: template_square)")
    tr.add_argument("--out", required=True, help="the trained baseline, .pt (weights only)")
    tr.set_defaults(func=cmd_train)

    da = tsub.add_parser("dual-arm", help="grasp-hang-and-flip trials towards a target")
    da.add_argument("--target", choices=("flat", "triangle", "rectangle"), required=True,
                    help="flat: two flips, scored by coverage; triangle / rectangle: one flip, scored by silhouette "
                         "similarity")
    da.add_argument("--policy", choices=DUAL_ARM_POLICIES, default="ours",
                    help="rollout: the list's first --candidates pairs flipped in the simulator from the mesh in "
                         "hand, the best outcome taken (an extension of ours)")
    da.add_argument("--candidates", type=int, default=8, help="pairs tried per cloth by --policy rollout")
    da.add_argument("--variant", type=_fling_variant, action="append", default=[],
                    help="--policy rollout: also try each pair with this fling, FIELD=VALUE[,FIELD=VALUE] "
                         "overrides of --fling (e.g. forward=0.10); repeatable")
    da.add_argument("--partial-levels", type=int, default=0,
                    help="--policy rollout: also try the pairs of the list's first N levels whose groups are only "
                         "partly visible, each pinched at a visible member (0: none)")
    da.add_argument("--tip-levels", type=int, default=0,
                    help="--policy rollout: also try the pairs of the list's first N levels pinched at the groups' "
                         "tips (a corner group at its corner; 0: none)")
    da.add_argument("--querying", default=DEFAULT_QUERYING,
                    help=f"querying lists of `trial querying` (default: {DEFAULT_QUERYING})")
    da.add_argument("--value-net", default=DEFAULT_VALUE_NET,
                    help=f"--policy value-net: the baseline of `trial train` (default: {DEFAULT_VALUE_NET})")
    da.add_argument("--fling", help='JSON overrides of the fling (default: the manip fling, querying.MANIP_FLING)')
    _common(da)
    da.set_defaults(func=cmd_dual_arm)

    sa = tsub.add_parser("single-arm", help="single-arm flattening trials (4 drags)")
    sa.add_argument("--policy", choices=SINGLE_ARM_POLICIES, default="ours",
                    help="ours: drag the visible group farthest from its target; vcd: random shooting on the "
                         "learned dynamics (default: ours)")
    sa.add_argument("--vcd", default=DEFAULT_VCD, help=f"--policy vcd: the model of `trial train` (default: {DEFAULT_VCD})")
    sa.add_argument("--shots", type=int, default=100, help="random-shooting samples per drag (vcd)")
    _common(sa)
    sa.set_defaults(func=cmd_single_arm)


def main(argv: list[str] | None = None) -> int:
    """`python -m trtm_bench.manip.cli trial ...`: the same commands outside the `trtm-bench` console script
    (all but `trial fig5`, which is `report.fig5_cli`'s)."""
    import logging

    from trtm_bench.errors import run_command

    parser = argparse.ArgumentParser(prog="trtm-bench")
    parser.add_argument("-v", "--verbose", action="store_true", help="show the traceback of a bad-input error")
    register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    return run_command(args.func, args, verbose=args.verbose)


if __name__ == "__main__":
    raise SystemExit(main())
