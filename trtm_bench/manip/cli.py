"""`trtm-bench trial ...`: querying lists, baseline training, dual-arm and single-arm trials (`trial fig5`, which
draws Fig. 5, is `report.fig5_cli`'s: it adds itself to `trial_subcommands`)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from trtm_bench.errors import InputError

DEFAULT_QUERYING = "data/manip/querying.json"
DEFAULT_VALUE_NET = "data/manip/baselines/value_net.pt"
DEFAULT_VCD = "data/manip/baselines/vcd.pt"


def _words(text: str) -> tuple[str, ...]:
    return tuple(v for v in text.split(",") if v)


def _groups(text: str) -> list[int]:
    try:
        return [int(v) for v in text.split(",") if v]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated group indices, got {text!r}") from None


def _need(path: str, what: str, how: str) -> Path:
    p = Path(path)
    if not p.exists():
        raise InputError(f"{p}: no {what} (make it with `{how}`)")
    return p


def _threads() -> None:
    import torch

    # the simulator and renderer run their own threads; a second pool per torch op only contends
    torch.set_num_threads(1)


def cmd_querying(args: argparse.Namespace) -> int:
    from trtm_bench.cloth.templates import get_template
    from trtm_bench.manip.querying import build_querying, fling_ranges, save_querying

    robot = None
    if args.robot:
        from trtm_bench.robot import YuMi

        robot = YuMi()
    lists = build_querying(get_template(args.template), ranges=fling_ranges(json.loads(args.fling) if args.fling else None),
                           group_subset=args.groups, tolerance=args.tolerance, robot=robot)
    save_querying(args.out, lists)
    for target, entry in lists["targets"].items():
        print(f"{target}: level 0 {entry['levels'][0] if entry['levels'] else []}")
    return 0


def cmd_train(args: argparse.Namespace) -> int:
    from trtm_bench.cloth.templates import get_template

    _threads()
    template = get_template(args.template)
    if args.baseline == "value-net":
        from trtm_bench.manip import value_net as mod
    else:
        from trtm_bench.manip import vcd as mod
    data = mod.collect(template, args.samples, seed=args.seed)
    model, history = mod.fit(data, epochs=args.epochs, seed=args.seed)
    mod.save(args.out, model, history)
    print(f"{args.out}: {args.baseline} on {int(history['samples'])} samples, " +
          ", ".join(f"{k} {v:.5f}" for k, v in history.items() if k != "samples"))
    return 0


def make_source(mesh: str, template, checkpoint: str | None, noise: str | None, test_rotations: int):
    """The mesh source of a trial: "gt", or "re" from a checkpoint."""
    from trtm_bench.manip.observe import GroundTruthSource, ReconstructionSource

    if mesh == "gt":
        return GroundTruthSource(template, noise=noise)
    if not checkpoint:
        raise InputError("--mesh re needs --checkpoint (a reconstruction GNN from `trtm-bench train`)")
    return ReconstructionSource.from_checkpoint(str(_need(checkpoint, "checkpoint", "trtm-bench train")), template,
                                                test_rotations=test_rotations, noise=noise)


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


def _spec(args: argparse.Namespace, kind: str, target: str):
    from trtm_bench.manip.trials import TrialSpec

    extra = {"checkpoint": args.checkpoint, "noise": args.noise}
    if args.policy == "rollout":
        extra["candidates"] = args.candidates
        if args.variant:
            extra["variants"] = args.variant
        if args.partial_levels:
            extra["partial_levels"] = args.partial_levels
        if args.tip_levels:
            extra["tip_levels"] = args.tip_levels
    return TrialSpec(kind=kind, policy=args.policy, target=target, mesh=args.mesh, tiers=args.tiers, count=args.count,
                     seed=args.seed, batch=args.batch, template=args.template, writers=args.writers,
                     extra=extra, robot=args.robot, retime=args.retime, cloth_model=args.cloth_model,
                     tier_ranges=args.tier_ranges)


def _report(out: str, summary: dict) -> None:
    final = summary["final"]
    for tier, entry in summary["tiers"].items():
        m = entry[final]
        print(f"{tier:>5}: {final} {m['mean']:.4f} [{m['ci_low']:.4f}, {m['ci_high']:.4f}]  n={entry['n']} "
              f"broken={entry['n_broken']}")
    robot = summary["tiers"].get("all", {})
    if "robot_reached" in robot:
        print(f"robot: reached {robot['robot_reached']['mean']:.3f}, within limits and smooth "
              f"{robot['robot_ok']['mean']:.3f}, collision-free {robot.get('robot_collision_free', {}).get('mean', float('nan')):.3f}, "
              f"missed grasps {robot['robot_missed_grasps']['mean']:.2f}/trial, "
              f"time scale {robot['robot_time_scale']['mean']:.2f}")
    print(f"{out}: trials.csv, summary.json, episodes/")


def cmd_dual_arm(args: argparse.Namespace) -> int:
    from contextlib import ExitStack

    with ExitStack() as stack:  # holds the rollout policy's own robot, closed at the end
        return _dual_arm(args, stack)


def _dual_arm(args: argparse.Namespace, stack) -> int:
    from dataclasses import asdict

    from trtm_bench.cloth.templates import get_template
    from trtm_bench.manip.policies import QueryingPolicy, RandomPairPolicy
    from trtm_bench.manip.querying import fling_ranges, load_querying
    from trtm_bench.manip.trials import run_trials

    _threads()
    template = get_template(args.template)
    fling = fling_ranges(json.loads(args.fling) if args.fling else None)
    source = make_source(args.mesh, template, args.checkpoint, args.noise, args.test_rotations)
    if args.policy in ("ours", "rollout"):
        path = _need(args.querying, "querying list", "trtm-bench trial querying")
        lists = load_querying(path, template)
        if lists.get("fling") != asdict(fling):
            raise InputError(f"{path}: field fling {lists.get('fling')} is not the fling of these trials "
                             f"{asdict(fling)} (pass the list's --fling, or remake the list)")
        from trtm_bench.manip.querying import pick_order_name

        want = "pair"
        if args.robot:
            from trtm_bench.robot import YuMi

            want = pick_order_name(YuMi())
        if lists.get("pick_order", "pair") != want:
            raise InputError(f"{path}: field pick_order {lists.get('pick_order', 'pair')!r} is not the pick order of "
                             f"these trials {want!r} (make the list with{'out' if args.robot else ''} "
                             f"--no-robot, or run the trials with{'out' if not args.robot else ''} it)")
        if args.policy == "ours":
            policy = QueryingPolicy(lists, args.target, template)
        else:
            from trtm_bench.cloth.simulator import ClothSimulator
            from trtm_bench.manip.policies import RolloutQueryingPolicy

            executor = None
            if args.robot:
                from trtm_bench.manip.execution import RobotExecutor

                executor = stack.enter_context(RobotExecutor(retime=args.retime))
            from trtm_bench.cloth.params import cloth_model

            # the rollouts simulate the trials' own cloth
            policy = RolloutQueryingPolicy(lists, args.target, template,
                                           ClothSimulator(template, cloth_model(args.cloth_model)), fling,
                                           candidates=args.candidates, executor=executor, variants=args.variant,
                                           partial_levels=args.partial_levels, tip_levels=args.tip_levels)
    elif args.policy == "random":
        policy = RandomPairPolicy(template)
    else:
        from trtm_bench.manip.value_net import ValueNetPolicy, load

        policy = ValueNetPolicy(load(_need(args.value_net, "value network", "trtm-bench trial train --baseline value-net")))
    _report(args.out, run_trials(_spec(args, "dual-arm", args.target), args.out, source, policy, fling=fling))
    return 0


def cmd_single_arm(args: argparse.Namespace) -> int:
    from trtm_bench.cloth.templates import get_template
    from trtm_bench.manip.policies import DragPolicy
    from trtm_bench.manip.trials import run_trials

    _threads()
    template = get_template(args.template)
    source = make_source(args.mesh, template, args.checkpoint, args.noise, args.test_rotations)
    if args.policy == "ours":
        policy = DragPolicy(template)
    else:
        from trtm_bench.manip.vcd import VCDPlanner, load

        policy = VCDPlanner(load(_need(args.vcd, "dynamics model", "trtm-bench trial train --baseline vcd")),
                            n_samples=args.shots)
    _report(args.out, run_trials(_spec(args, "single-arm", "flat"), args.out, source, policy))
    return 0


def _common(p: argparse.ArgumentParser) -> None:
    from trtm_bench.cloth.tiers import TIERS

    p.add_argument("--mesh", choices=("gt", "re"), default="gt", help="Simu-GT or Simu-RE (needs --checkpoint)")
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
    q.add_argument("--no-robot", dest="robot", action="store_false",
                   help="flip each pair group i first, as trials with --no-robot do (default: the pull-back towards the "
                        "robot, as the robot trials order the picks)")
    q.set_defaults(func=cmd_querying)

    tr = tsub.add_parser("train", help="train a baseline in the simulator (value-net or vcd)")
    tr.add_argument("--baseline", choices=("value-net", "vcd"), required=True,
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
    da.add_argument("--policy", choices=("ours", "rollout", "random", "value-net"), default="ours",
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
    sa.add_argument("--policy", choices=("ours", "vcd"), default="ours",
                    help="ours: drag the visible group farthest from its target; vcd: random shooting on the "
                         "learned dynamics (default: ours)")
    sa.add_argument("--vcd", default=DEFAULT_VCD, help=f"--policy vcd: the model of `trial train` (default: {DEFAULT_VCD})")
    sa.add_argument("--shots", type=int, default=100, help="random-shooting samples per drag (vcd)")
    _common(sa)
    sa.set_defaults(func=cmd_single_arm)


def stage_params(path: str) -> dict:
    """The `manip` section of params.yaml plus `base.profile` and `base.seed`, `train.checkpoint` as `checkpoint`,
    the profile's counts and baselines, and `rollout` with the profile's `rollout_profiles` overrides; errors
    name the field."""
    import yaml

    with open(path) as fh:
        params = yaml.safe_load(fh)
    try:
        base, manip = params["base"], params["manip"]
        manip = dict(manip, profile=base["profile"], seed=int(base["seed"]),
                     checkpoint=(params.get("train") or {}).get("checkpoint"))
        manip["count"] = int(manip["counts"][base["profile"]])
        manip["baseline"] = dict(manip["baselines"][base["profile"]])
        # the rollout extension's settings, with the profile's overrides (`manip.rollout_profiles`)
        overrides = (manip.get("rollout_profiles") or {}).get(base["profile"]) or {}
        manip["rollout"] = dict(manip.get("rollout") or {}, **overrides)
    except (KeyError, TypeError) as exc:
        raise SystemExit(f"{path}: missing field {exc} (expected base.profile, base.seed, manip.counts.<profile>, "
                         "manip.baselines.<profile>)")
    return manip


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
