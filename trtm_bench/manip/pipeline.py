"""The work of the trial verbs as plain functions: querying lists, the baselines trained in the simulator,
and the dual-arm and single-arm trials, each from typed arguments. `trtm-bench trial ...` and the
`querying` and `trials` stages call these; the `*_lines` functions give what they print.

    lists = make_querying("data/manip/querying.json", fling={"swing_speed": 0.6})
    options = TrialOptions(count=20, tiers=("drag",))
    summary = run_dual_arm("data/trials/dual_arm/triangle/gt", "triangle", options)
    summary = run_single_arm("data/trials/single_arm/ours", options)
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from trtm_bench.cloth.tiers import TIERS
from trtm_bench.errors import InputError

DEFAULT_QUERYING = "data/manip/querying.json"
DEFAULT_VALUE_NET = "data/manip/baselines/value_net.pt"
DEFAULT_VCD = "data/manip/baselines/vcd.pt"
BASELINES = ("value-net", "vcd")


@dataclass(frozen=True)
class TrialOptions:
    """What every set of trials (dual-arm and single-arm) is run with.

    count: trials per tier; mesh: "gt" (the simulator's mesh) or "re" (the reconstruction GNN's, from
    `checkpoint`: a best.pt of `trtm-bench train` or a model folder of `trtm-bench export-model`);
    tiers: the crumpling tiers (`cloth.tiers.TIERS`); noise: sensor noise on the observation, by name of
    `render.sensor` (None: none); test_rotations: 8 for the authors' test-time selection, 1 plain;
    seed: seeds the crumpled cloths and the policies; batch: cloths simulated together (the results do
    not depend on it); template: the cloth; cloth_model / tier_ranges: the named cloth model of the
    crumpling and manipulation and the tier ranges that crumple it (`cloth.params.CLOTH_MODELS`,
    `cloth.tiers.TIER_RANGES`); writers: the episode writers (`trtm_bench.log`); robot: the YuMi carries
    the programmes out (else free-floating grippers follow them exactly); retime: with the robot, the
    cloth follows the robot's time-scaled clock (else the programme's own timing).
    """

    count: int
    mesh: str = "gt"
    tiers: tuple[str, ...] = TIERS
    checkpoint: str | None = None
    noise: str | None = "two_scale"
    test_rotations: int = 8
    seed: int = 0
    batch: int = 16
    template: str = "template_square"
    cloth_model: str = "symmetric"
    tier_ranges: str = "paper"
    writers: tuple[str, ...] = ("mcap", "rerun")
    robot: bool = True
    retime: bool = True


def _one_thread() -> None:
    import torch

    # the simulator and renderer run their own threads; a second pool per torch op only contends
    torch.set_num_threads(1)


def make_querying(out: str | Path, *, template: str = "template_square", groups: Sequence[int] | None = None,
                  tolerance: float = 0.03, fling: dict[str, Any] | None = None, robot: bool = True,
                  cloth_model: str = "symmetric") -> dict[str, Any]:
    """The querying lists of every target (`querying.build_querying`), written to `out` (JSON); returns them.

    Args:
        out: the querying lists' JSON file.
        template: the cloth (`cloth.templates` name).
        groups: only pairs among these group indices (None: all 25 groups).
        tolerance: score band of one level (silhouette similarity, 0.03 = 3 points).
        fling: overrides of the manip fling (`querying.MANIP_FLING`), `cloth.actions.FlingRanges` fields (m, m/s, s).
        robot: order each pair's picks so the pull-back heads towards the YuMi, as the robot trials order
            them (else group i first, as trials without the robot do).
        cloth_model: the named cloth model (`cloth.params.CLOTH_MODELS`) the canonical cloth is flipped
            with; recorded in the lists where it is not `symmetric` (the cloth the lists were first made with).
    """
    from trtm_bench.cloth.params import cloth_model as named_cloth_model
    from trtm_bench.cloth.simulator import ClothSimulator
    from trtm_bench.cloth.templates import get_template
    from trtm_bench.manip.querying import build_querying, fling_ranges, save_querying

    yumi = None
    if robot:
        from trtm_bench.robot import YuMi

        yumi = YuMi()
    tmpl = get_template(template)
    lists = build_querying(tmpl, ClothSimulator(tmpl, named_cloth_model(cloth_model)), ranges=fling_ranges(fling),
                           group_subset=groups, tolerance=tolerance, robot=yumi)
    if cloth_model != "symmetric":
        lists["cloth_model"] = cloth_model
    save_querying(out, lists)
    return lists


def querying_lines(lists: dict[str, Any]) -> list[str]:
    """One line a target of querying lists: its first level of pairs."""
    return [f"{target}: level 0 {entry['levels'][0] if entry['levels'] else []}"
            for target, entry in lists["targets"].items()]


def train_baseline(baseline: str, out: str | Path, *, samples: int = 256, epochs: int = 40, seed: int = 0,
                   template: str = "template_square") -> dict[str, float]:
    """Train a baseline of `BASELINES` in the simulator and write it to `out` (.pt, weights only); returns its
    training history (`samples`: how many, and the last losses).

    Args:
        baseline: "value-net" (`value_net`: FlingBot-style pair values from images) or "vcd" (`vcd`: a learned
            particle dynamics model for random-shooting drags).
        samples: simulated actions to learn from.
        epochs: passes over those samples.
        seed: seeds the simulated samples and the training.
        template: the cloth (`cloth.templates` name).
    """
    from trtm_bench.cloth.templates import get_template

    if baseline not in BASELINES:
        raise InputError(f"trial baseline: expected one of {BASELINES}, got {baseline!r}")
    _one_thread()
    cloth = get_template(template)
    if baseline == "value-net":
        from trtm_bench.manip import value_net as mod
    else:
        from trtm_bench.manip import vcd as mod
    data = mod.collect(cloth, samples, seed=seed)
    model, history = mod.fit(data, epochs=epochs, seed=seed)
    mod.save(out, model, history)
    return history


def baseline_lines(out: str | Path, baseline: str, history: dict[str, float]) -> list[str]:
    """The line a trained baseline is reported with: where, on how many samples, its last losses."""
    return [f"{out}: {baseline} on {int(history['samples'])} samples, " +
            ", ".join(f"{k} {v:.5f}" for k, v in history.items() if k != "samples")]


def _spec(kind: str, policy: str, target: str, options: TrialOptions, extra: dict[str, Any]):
    from trtm_bench.manip.trials import TrialSpec

    return TrialSpec(kind=kind, policy=policy, target=target, mesh=options.mesh, tiers=options.tiers,
                     count=options.count, seed=options.seed, batch=options.batch, template=options.template,
                     writers=options.writers, extra=extra, robot=options.robot, retime=options.retime,
                     cloth_model=options.cloth_model, tier_ranges=options.tier_ranges)


def run_dual_arm(out: str | Path, target: str, options: TrialOptions, *, policy: str = "ours",
                 querying: str | Path = DEFAULT_QUERYING, value_net: str | Path = DEFAULT_VALUE_NET,
                 fling: dict[str, Any] | None = None, candidates: int = 8,
                 variants: Sequence[dict[str, float]] = (), partial_levels: int = 0,
                 tip_levels: int = 0) -> dict[str, Any]:
    """Run (or finish) the grasp-hang-and-flip trials towards `target` under `out`; returns their summary
    (`trials.run_trials`: trials.csv, summary.json, spec.json and episodes/ in `out`).

    Args:
        out: the trials folder (resumed).
        target: "flat" (two flips, scored by coverage), "triangle" or "rectangle" (one flip, scored by
            silhouette similarity).
        options: what every set of trials is run with (`TrialOptions`).
        policy: a name of `factory.DUAL_ARM_POLICIES` ("ours", "rollout", "random", "value-net").
        querying: for "ours" and "rollout", the querying lists of `make_querying` (made with `fling` and
            the trials' pick order).
        value_net: for "value-net", the baseline of `train_baseline`.
        fling: overrides of the manip fling (`querying.MANIP_FLING`), FlingRanges fields.
        candidates: for "rollout", the list's pairs tried per cloth.
        variants: for "rollout", flings also tried through each pair, FlingRanges overrides of `fling`.
        partial_levels, tip_levels: for "rollout", the list's first N levels also tried through partly
            visible groups, and pinched at the groups' tips (0: none).
    """
    from contextlib import ExitStack

    from trtm_bench.cloth.templates import get_template
    from trtm_bench.manip.factory import dual_arm_policy, make_source
    from trtm_bench.manip.querying import fling_ranges
    from trtm_bench.manip.trials import run_trials

    variants = [dict(v) for v in variants]
    for variant in variants:  # as `--variant` checks them, before any trial
        try:
            fling_ranges(variant)
        except ValueError as exc:
            raise InputError(f"rollout variant {variant}: {exc}") from None
    with ExitStack() as stack:  # holds the rollout policy's own robot, closed at the end
        _one_thread()
        template = get_template(options.template)
        ranges = fling_ranges(fling)
        source = make_source(options.mesh, template, options.checkpoint, options.noise, options.test_rotations)
        chosen = dual_arm_policy(policy, template, target, ranges, stack, querying=querying, value_net=value_net,
                                 robot=options.robot, retime=options.retime, cloth_model=options.cloth_model,
                                 candidates=candidates, variants=variants, partial_levels=partial_levels,
                                 tip_levels=tip_levels)
        extra: dict[str, Any] = {"checkpoint": options.checkpoint, "noise": options.noise}
        if policy == "rollout":
            extra["candidates"] = candidates
            if variants:
                extra["variants"] = variants
            if partial_levels:
                extra["partial_levels"] = partial_levels
            if tip_levels:
                extra["tip_levels"] = tip_levels
        return run_trials(_spec("dual-arm", policy, target, options, extra), out, source, chosen, fling=ranges)


def run_single_arm(out: str | Path, options: TrialOptions, *, policy: str = "ours", vcd: str | Path = DEFAULT_VCD,
                   shots: int = 100) -> dict[str, Any]:
    """Run (or finish) the single-arm flattening trials (4 drags) under `out`; returns their summary
    (`trials.run_trials`: trials.csv, summary.json, spec.json and episodes/ in `out`).

    Args:
        out: the trials folder (resumed).
        options: what every set of trials is run with (`TrialOptions`).
        policy: "ours" (drag the visible group farthest from its target) or "vcd" (random shooting on the
            dynamics model at `vcd`, a baseline of `train_baseline`, `shots` samples per drag).
    """
    from trtm_bench.cloth.templates import get_template
    from trtm_bench.manip.factory import make_source, single_arm_policy
    from trtm_bench.manip.trials import run_trials

    _one_thread()
    template = get_template(options.template)
    source = make_source(options.mesh, template, options.checkpoint, options.noise, options.test_rotations)
    chosen = single_arm_policy(policy, template, vcd=vcd, shots=shots)
    extra = {"checkpoint": options.checkpoint, "noise": options.noise}
    return run_trials(_spec("single-arm", policy, "flat", options, extra), out, source, chosen)


def trials_lines(out: str | Path, summary: dict[str, Any]) -> list[str]:
    """What a set of trials is reported with: per tier the headline metric's mean and 95 % interval, the
    trials and the broken ones; with the robot, its reach, limits, collisions, missed grasps and time
    scale over all tiers; and the files written."""
    final = summary["final"]
    lines = []
    for tier, entry in summary["tiers"].items():
        m = entry[final]
        lines.append(f"{tier:>5}: {final} {m['mean']:.4f} [{m['ci_low']:.4f}, {m['ci_high']:.4f}]  n={entry['n']} "
                     f"broken={entry['n_broken']}")
    robot = summary["tiers"].get("all", {})
    if "robot_reached" in robot:
        lines.append(f"robot: reached {robot['robot_reached']['mean']:.3f}, within limits and smooth "
                     f"{robot['robot_ok']['mean']:.3f}, collision-free "
                     f"{robot.get('robot_collision_free', {}).get('mean', float('nan')):.3f}, "
                     f"missed grasps {robot['robot_missed_grasps']['mean']:.2f}/trial, "
                     f"time scale {robot['robot_time_scale']['mean']:.2f}")
    lines.append(f"{out}: trials.csv, summary.json, episodes/")
    return lines
