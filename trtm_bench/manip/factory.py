"""The mesh source and the policy of a set of trials, from their names and options.

`make_source` gives the mesh the policy sees ("gt": the simulator's own; "re": the reconstruction
GNN's, from a checkpoint); `dual_arm_policy` and `single_arm_policy` give the policy of a name of
`DUAL_ARM_POLICIES` / `SINGLE_ARM_POLICIES` with the files it needs (a querying list, a trained
baseline), each checked to exist, and a querying list checked to hold the trials' fling and pick order.
A missing or mismatched file is an `InputError` that names it and the command that makes it.
"""

from __future__ import annotations

from collections.abc import Sequence
from contextlib import ExitStack
from pathlib import Path
from typing import Any

from trtm_bench.errors import InputError

MESHES = ("gt", "re")
DUAL_ARM_POLICIES = ("ours", "rollout", "random", "value-net")
SINGLE_ARM_POLICIES = ("ours", "vcd")


def require_file(path: str | Path, what: str, how: str) -> Path:
    """`path` as a Path when it exists; else an `InputError` naming it, `what` it should hold and `how` to make it."""
    p = Path(path)
    if not p.exists():
        raise InputError(f"{p}: no {what} (make it with `{how}`)")
    return p


def make_source(mesh: str, template, checkpoint: str | None, noise: str | None, test_rotations: int):
    """The mesh source of a trial: "gt", or "re" from a checkpoint.

    Args:
        mesh: "gt" (`observe.GroundTruthSource`, Simu-GT) or "re" (`observe.ReconstructionSource`, Simu-RE).
        template: the cloth (`cloth.templates.ClothTemplate`).
        checkpoint: for "re", a best.pt of `trtm-bench train` or a model folder of `trtm-bench export-model`.
        noise: sensor noise on the observation, by name of `render.sensor` (None: none).
        test_rotations: for "re", 8 for the authors' test-time selection, 1 for plain prediction.
    """
    from trtm_bench.manip.observe import GroundTruthSource, ReconstructionSource

    if mesh not in MESHES:
        raise InputError(f"trial mesh: expected one of {MESHES}, got {mesh!r}")
    if mesh == "gt":
        return GroundTruthSource(template, noise=noise)
    if not checkpoint:
        raise InputError("--mesh re needs --checkpoint (a reconstruction GNN from `trtm-bench train`)")
    return ReconstructionSource.from_checkpoint(str(require_file(checkpoint, "checkpoint", "trtm-bench train")),
                                                template, test_rotations=test_rotations, noise=noise)


def trial_querying(path: str | Path, template, fling, robot: bool) -> dict[str, Any]:
    """The querying lists at `path` (`querying.load_querying`), checked to be those of these trials: made
    with their fling (`fling`, a `cloth.actions.FlingRanges`) and their pick order (towards the YuMi's
    body with `robot`, else as the pairs are listed)."""
    from dataclasses import asdict

    from trtm_bench.manip.querying import load_querying, pick_order_name

    path = require_file(path, "querying list", "trtm-bench trial querying")
    lists = load_querying(path, template)
    if lists.get("fling") != asdict(fling):
        raise InputError(f"{path}: field fling {lists.get('fling')} is not the fling of these trials "
                         f"{asdict(fling)} (pass the list's --fling, or remake the list)")
    want = "pair"
    if robot:
        from trtm_bench.robot import YuMi

        want = pick_order_name(YuMi())
    if lists.get("pick_order", "pair") != want:
        raise InputError(f"{path}: field pick_order {lists.get('pick_order', 'pair')!r} is not the pick order of "
                         f"these trials {want!r} (make the list with{'out' if robot else ''} "
                         f"--no-robot, or run the trials with{'out' if not robot else ''} it)")
    return lists


def dual_arm_policy(name: str, template, target: str, fling, stack: ExitStack, *, querying: str | Path,
                    value_net: str | Path, robot: bool = True, retime: bool = True, cloth_model: str = "symmetric",
                    candidates: int = 8, variants: Sequence[dict[str, float]] = (), partial_levels: int = 0,
                    tip_levels: int = 0):
    """The dual-arm policy `name` of `DUAL_ARM_POLICIES` towards `target` ("flat", "triangle", "rectangle").

    Args:
        name: "ours" (`policies.QueryingPolicy` on the list at `querying`), "rollout"
            (`policies.RolloutQueryingPolicy`: the list's first `candidates` pairs, and with `variants`,
            `partial_levels`, `tip_levels` more, flipped in the simulator of the named `cloth_model`),
            "random" (`policies.RandomPairPolicy`) or "value-net" (`value_net.ValueNetPolicy` on the
            baseline at `value_net`).
        template: the cloth (`cloth.templates.ClothTemplate`).
        fling: the trials' flip (`cloth.actions.FlingRanges`); the querying list must have been made with it.
        stack: holds what the policy opens (the rollouts' own `execution.RobotExecutor` with `robot`,
            retimed with `retime`); the caller closes it after the trials.
        robot: the trials run with the YuMi (the querying list's pick order must be the robot's).
        variants: for "rollout", flings tried through each pair, as FlingRanges overrides of `fling`.
    """
    from trtm_bench.manip.policies import QueryingPolicy, RandomPairPolicy

    if name not in DUAL_ARM_POLICIES:
        raise InputError(f"dual-arm policy: expected one of {DUAL_ARM_POLICIES}, got {name!r}")
    if name in ("ours", "rollout"):
        lists = trial_querying(querying, template, fling, robot)
        if name == "ours":
            return QueryingPolicy(lists, target, template)
        from trtm_bench.cloth.simulator import ClothSimulator
        from trtm_bench.manip.policies import RolloutQueryingPolicy

        executor = None
        if robot:
            from trtm_bench.manip.execution import RobotExecutor

            executor = stack.enter_context(RobotExecutor(retime=retime))
        from trtm_bench.cloth.params import cloth_model as named_cloth_model

        # the rollouts simulate the trials' own cloth
        return RolloutQueryingPolicy(lists, target, template, ClothSimulator(template, named_cloth_model(cloth_model)),
                                     fling, candidates=candidates, executor=executor, variants=variants,
                                     partial_levels=partial_levels, tip_levels=tip_levels)
    if name == "random":
        return RandomPairPolicy(template)
    from trtm_bench.manip.value_net import ValueNetPolicy, load

    return ValueNetPolicy(load(require_file(value_net, "value network", "trtm-bench trial train --baseline value-net")))


def single_arm_policy(name: str, template, *, vcd: str | Path, shots: int = 100):
    """The single-arm (flattening) policy `name` of `SINGLE_ARM_POLICIES`: "ours" (`policies.DragPolicy`)
    or "vcd" (`vcd.VCDPlanner`: `shots` random-shooting samples per drag on the dynamics model at `vcd`)."""
    if name not in SINGLE_ARM_POLICIES:
        raise InputError(f"single-arm policy: expected one of {SINGLE_ARM_POLICIES}, got {name!r}")
    if name == "ours":
        from trtm_bench.manip.policies import DragPolicy

        return DragPolicy(template)
    from trtm_bench.manip.vcd import VCDPlanner, load

    return VCDPlanner(load(require_file(vcd, "dynamics model", "trtm-bench trial train --baseline vcd")),
                      n_samples=shots)
