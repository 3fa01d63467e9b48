"""Manipulation trials in the simulator (paper Sec. V-B, V-C): crumpled cloths of each tier, a policy
acting on them, coverage and silhouette similarity per step, every trial logged as an episode.

Dual-arm: up to 2 flips for the flat target, 1 for triangle and rectangle. Single-arm: 4 drags.
Trial cloths come from `cloth.tiers.simulate_tier` with seeds `TRIAL_SEED_BASE + seed + index`
(disjoint from the generated datasets' seeds), so a trial is the same cloth for every policy.

Everything random in a trial comes from its recorded seed (and its tier): the cloth, and one stream
of its own (`trial_rng`) for the sensor noise on every observation and the policy's draws (the random
pair, the VCD planner's samples); the robot's IK is seeded from it per action. No trial shares a
stream with the trials beside it, so any `batch`, and any resume of a killed or shorter run, give
the same result files byte for byte, and a trial can be rerun alone: the trial of tier t with seed
s is trial 0 of a run with `seed = s - TRIAL_SEED_BASE` over tier t (its result differs only in `index`).

With the robot (the default, `TrialSpec.robot`), every programme is carried out by the dual-arm YuMi
(`manip.execution.RobotExecutor`): the cloth follows the gripper points the robot reaches, the joint
trajectory is logged per step (the episode carries the URDF), dual-arm picks whose order the policy
leaves free are ordered so the fling's pull-back heads towards the robot, and each trial's result
gains `robot_*` metrics per action (`robot_<key>_<step>`) and over the trial (`robot_<key>`):
reached, unreached / beyond-reach / joint-limit frames, missed grasps, IK jumps, time scale and
collisions. Without it (`robot=False`) the free-floating grippers follow the programme exactly.

Outputs under `out/`: `results/<tier>/<index>.json` per trial (written when its batch ends: a
killed run redoes at most one batch per tier, a rerun skips finished trials), `episodes/<tier>/<index>`
(`.mcap` + `.rrd` through `trtm_bench.log.Episode`), `trials.csv` (one row per trial) and
`summary.json` (per tier and over all tiers: mean and bootstrap 95 % interval of each metric).
"""

from __future__ import annotations

import csv
import io
import json
import logging
import math
from collections.abc import Callable
from contextlib import ExitStack
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from trtm_bench.cloth import actions
from trtm_bench.cloth.simulator import ClothSimulator
from trtm_bench.cloth.templates import ClothTemplate, at_scale, get_template
from trtm_bench.cloth.params import cloth_model
from trtm_bench.cloth.tiers import TIERS, simulate_tier, tier_ranges
from trtm_bench.cloth.trajectory import GripperTrajectory
from trtm_bench.errors import InputError
from trtm_bench.eval.bootstrap import bootstrap_mean
from trtm_bench.io import atomic_write_json, atomic_write_text
from trtm_bench.manip.metrics import (
    TARGETS,
    cloth_coverage,
    silhouette_similarity,
    target_masks,
)
from trtm_bench.manip.observe import View
from trtm_bench.manip.querying import action_simulator, fling_ranges, flip_programmes

log = logging.getLogger(__name__)

TRIAL_SEED_BASE = 7_000_000
# Last word of a trial's own random stream: apart from its cloth's draws (`default_rng([seed, draw])`).
TRIAL_STREAM = 0x7472
FLIPS = {"flat": 2, "triangle": 1, "rectangle": 1}
DRAGS = 4
KINDS = ("dual-arm", "single-arm")
# Gripper positions (and the robot's joints) are logged every this many frames (10 Hz at 240 Hz).
GRIPPER_LOG_EVERY = 24
# Robot metrics summarised per tier (when the trials ran with the robot).
ROBOT_SUMMARY = ("robot_reached", "robot_ok", "robot_collision_free", "robot_missed_grasps", "robot_time_scale")


@dataclass(frozen=True)
class TrialSpec:
    """What a set of trials runs.

    kind: "dual-arm" or "single-arm"; policy: "ours", "rollout", "random", "value-net" (dual-arm) or "vcd"
    (single-arm); target: the dual-arm target (single-arm flattens: "flat"); mesh: "gt" or "re";
    tiers: which crumpling tiers; count: trials per tier; batch: cloths simulated together.
    robot: carry out the programmes with the YuMi (else free-floating grippers); retime: with the
    robot, the cloth follows the robot's time-scaled clock (else the programme's own timing).
    cloth_model / tier_ranges: the named cloth model the trials simulate (crumpling and manipulation) and
    the tier ranges that crumple it (`cloth.params.CLOTH_MODELS`, `cloth.tiers.TIER_RANGES`; default the
    trials' cloth so far, symmetric / paper).
    """

    kind: str
    policy: str
    target: str = "flat"
    mesh: str = "gt"
    tiers: tuple[str, ...] = TIERS
    count: int = 20
    seed: int = 0
    batch: int = 16
    template: str = "template_square"
    writers: tuple[str, ...] = ("mcap", "rerun")
    extra: dict[str, Any] = field(default_factory=dict)
    robot: bool = True
    retime: bool = True
    cloth_model: str = "symmetric"
    tier_ranges: str = "paper"

    def __post_init__(self) -> None:
        cloth_model(self.cloth_model)  # an unknown name fails here, before any trial
        tier_ranges(self.tier_ranges)
        if self.kind not in KINDS:
            raise ValueError(f"trial kind: expected one of {KINDS}, got {self.kind!r}")
        if self.target not in TARGETS:
            raise ValueError(f"trial target: expected one of {TARGETS}, got {self.target!r}")
        if self.kind == "single-arm" and self.target != "flat":
            raise ValueError("single-arm trials flatten: target must be 'flat'")
        bad = sorted(set(self.tiers) - set(TIERS))
        if bad or not self.tiers:
            raise ValueError(f"trial tiers: expected some of {TIERS}, got {self.tiers}")
        if self.count < 1 or self.batch < 1:
            raise ValueError(f"trial count and batch must be >= 1, got {self.count}, {self.batch}")

    @property
    def n_actions(self) -> int:
        """Actions per trial: `FLIPS` of the target (dual-arm) or `DRAGS` (single-arm)."""
        return FLIPS[self.target] if self.kind == "dual-arm" else DRAGS

    @property
    def metric(self) -> str:
        """The headline metric: coverage for flattening, similarity for the folded targets."""
        return "coverage" if self.target == "flat" else "similarity"


def trial_rng(seed: int, tier: str) -> np.random.Generator:
    """The random stream of the trial of `tier` whose cloth seed is `seed` (its recorded seed): the
    sensor noise and the policy's draws, in the order the trial asks for them."""
    if tier not in TIERS:
        raise ValueError(f"trial tier: expected one of {TIERS}, got {tier!r}")
    return np.random.default_rng([int(seed), TIERS.index(tier) + 1, TRIAL_STREAM])


def _mean_entry(values: np.ndarray, seed: int) -> dict[str, float]:
    """Mean of the finite `values` and its bootstrap 95 % interval (`eval.bootstrap.bootstrap_mean`):
    NaN where no trial has a value, NaN bounds for fewer than 2."""
    iv = bootstrap_mean(values, seed=seed, min_n=2)
    nan = float("nan")
    return {"mean": nan if iv.mean is None else iv.mean, "ci_low": nan if iv.ci_low is None else iv.ci_low,
            "ci_high": nan if iv.ci_high is None else iv.ci_high}


def summarise(rows: list[dict[str, Any]], spec: TrialSpec) -> dict[str, Any]:
    """Per tier and over all tiers: trials, broken trials, mean and 95 % interval of each metric.

    A trial whose simulation broke has no metrics from that action on and is left out of the step
    metrics; `<metric>_last_sound` keeps every trial, scored at its last sound state (a broken
    action counts as one that did nothing), so the two bracket what a sturdier simulator would give.
    """
    keys = [f"coverage_{k}" for k in range(spec.n_actions + 1)]
    if spec.kind == "dual-arm":
        keys += [f"similarity_{k}" for k in range(spec.n_actions + 1)]
    out: dict[str, Any] = {"spec": {k: v for k, v in asdict(spec).items() if k != "extra"},
                           "metric": spec.metric, "final": f"{spec.metric}_{spec.n_actions}", "tiers": {}}
    for tier in list(spec.tiers) + ["all"]:
        sel = [r for r in rows if tier == "all" or r["tier"] == tier]
        entry: dict[str, Any] = {"n": len(sel), "n_broken": sum(1 for r in sel if not r["sound"])}
        last = f"{spec.metric}_last_sound"
        columns = {key: [r.get(key, float("nan")) for r in sel] for key in keys}
        columns[last] = [next((v for v in reversed([r.get(f"{spec.metric}_{k}") for k in range(spec.n_actions + 1)])
                               if v is not None and np.isfinite(v)), float("nan")) for r in sel]
        for key, column in columns.items():
            vals = np.array([float("nan") if v is None else v for v in column], dtype=np.float64)
            entry[key] = _mean_entry(vals, spec.seed)
        for key in ROBOT_SUMMARY:
            vals = np.array([float(r[key]) for r in sel if isinstance(r.get(key), (bool, int, float))], np.float64)
            if len(vals):
                entry[key] = _mean_entry(vals, spec.seed)
        out["tiers"][tier] = entry
    return out


def _episode(stem: Path, spec: TrialSpec, metadata: dict[str, Any], urdf: str | None = None):
    from trtm_bench.log import Episode

    return Episode(stem, writers=spec.writers, metadata=metadata, urdf=urdf)


class _Logger:
    """One episode per trial; every event goes through one method here."""

    def __init__(self, episodes: list[Any], template: ClothTemplate, joint_names: tuple[str, ...] | None = None) -> None:
        self.episodes = episodes
        self.joint_names = joint_names
        self.faces = template.faces
        self.time = np.zeros(len(episodes))
        self.step = np.zeros(len(episodes), dtype=np.int64)

    def state(self, b: int, view: View, true_vertices: np.ndarray, true_visible: np.ndarray,
              metrics: dict[str, float]) -> None:
        """Log cloth `b` at the current step: its observation (distance from the camera, m), the simulated
        mesh (`true_vertices` `[B, V, 3]` m, `true_visible` `[B, V]` bool), the reconstructed one when the
        view's mesh is not the simulator's, and `metrics`."""
        ep, k, t = self.episodes[b], int(self.step[b]), float(self.time[b])
        ep.observation(k, t, view.camera_depth_m(b))
        ep.mesh(k, t, "simulated", true_vertices[b], self.faces, true_visible[b])
        if view.source != "gt":
            ep.mesh(k, t, "reconstructed", view.vertices[b], self.faces, view.visible[b])
        ep.metrics(k, t, metrics)

    def joints(self, b: int, q: np.ndarray) -> None:
        """The robot's posture `[nq]` at the current step and time."""
        if self.joint_names is not None:
            self.episodes[b].joints(int(self.step[b]), float(self.time[b]), self.joint_names, q)

    def action(self, b: int, choice, traj: GripperTrajectory, frames: int, frame_dt: float,
               report: Any = None) -> None:
        """`traj`: the programme the cloth followed; `report`: its `execution.ExecutionReport` with the robot."""
        ep = self.episodes[b]
        k = int(self.step[b])
        if choice.group_positions is not None:
            ep.groups(k, float(self.time[b]), choice.group_positions, choice.group_visible, choice.pair)
        n = int(traj.lengths[b])
        for f in list(range(0, n, GRIPPER_LOG_EVERY)) + [n - 1]:
            ep.grippers(k, float(self.time[b] + f * frame_dt), traj.positions[b, :, f], traj.active[b, :, f])
        if report is not None and self.joint_names is not None:
            jt, times = report.joints, report.times
            for f in list(range(0, jt.n_frames, GRIPPER_LOG_EVERY)) + [jt.n_frames - 1]:
                ep.joints(k, float(self.time[b] + times[f]), self.joint_names, jt.q[f])
        self.time[b] += frames * frame_dt
        self.step[b] += 1


def _programmes(spec: TrialSpec, vertices: np.ndarray, template: ClothTemplate, choices: list,
                fling: actions.FlingRanges, drag: actions.PickPlaceRanges) -> GripperTrajectory:
    picks = np.stack([c.picks for c in choices])
    if spec.kind == "dual-arm":  # a choice may name its own fling (the rollout policy's variants)
        return flip_programmes(vertices, template, picks, [fling_ranges(c.info.get("fling"), fling) for c in choices])
    return GripperTrajectory.stack([actions.pick_place(vertices[b], template, picks[b, 0], picks[b, 1], drag)[0]
                                    for b in range(len(vertices))])


def order_choices(choices: list, robot) -> np.ndarray:
    """Dual-arm choices whose pick order is free, reordered in place so each fling's pull-back heads
    towards `robot` (the pair is reordered with its picks); returns `[B]` which were swapped."""
    picks, swapped = robot.order(np.stack([c.picks for c in choices]))
    for c, p, s in zip(choices, picks, swapped):
        c.picks = p
        if s and c.pair is not None:
            c.pair = tuple(reversed(c.pair))
    return swapped


@dataclass
class Act:
    """One action of a batch: the programme asked for, the one the cloth followed, the simulation,
    and with the robot one `execution.ExecutionReport` per cloth."""

    programme: GripperTrajectory
    followed: GripperTrajectory
    result: Any
    reports: list[Any] | None


def act(spec: TrialSpec, sim: ClothSimulator, x: np.ndarray, choices: list, fling: actions.FlingRanges,
        drag: actions.PickPlaceRanges, robot=None, seeds: list[int] | None = None) -> Act:
    """Carry out `choices` on cloths `x [B, V, 3]` (m): their programmes, through `robot` (an
    `execution.RobotExecutor`, IK seeded per cloth by `seeds` `[B]`) when given, then simulated."""
    traj = _programmes(spec, x, sim.template, choices, fling, drag)
    sim = action_simulator(sim)
    if robot is None:
        return Act(traj, traj, sim.run(x, traj), None)
    followed, reports = robot.execute(traj, list(seeds if seeds is not None else range(len(x))))
    return Act(traj, followed, sim.run(x, followed), reports)


def run_batch(spec: TrialSpec, sim: ClothSimulator, source: Callable[[np.ndarray, list[np.random.Generator]], View],
              policy, tier: str, indices: list[int], episode_dir: Path,
              fling: actions.FlingRanges, drag: actions.PickPlaceRanges, masks: np.ndarray,
              robot=None) -> list[dict[str, Any]]:
    """Run one batch of trials of a tier; returns one result row per trial. Each trial draws from its
    own `trial_rng` (the source and the policy get one generator per cloth), so a row does not depend
    on the batch. `robot`: an `execution.RobotExecutor` that carries out the programmes (None:
    free-floating grippers).

    Shapes: indices `[B]` trial indices of `tier`; masks `[A, S, S]` bool, the target's silhouettes
    (`metrics.target_masks`).
    """
    from trtm_bench.manip.execution import combine
    from trtm_bench.render.visibility import visibility

    template = sim.template
    measured_as = at_scale(template, sim.params.rest_scale)  # the cloth's own flat shape (coverage, targets)
    seeds = [TRIAL_SEED_BASE + spec.seed + i for i in indices]
    rngs = [trial_rng(s, tier) for s in seeds]
    crumpled = simulate_tier(sim, tier, seeds, ranges=tier_ranges(spec.tier_ranges))
    x = crumpled.vertices.copy()
    rows = [{"kind": spec.kind, "policy": spec.policy, "mesh": spec.mesh, "target": spec.target, "tier": tier,
             "index": i, "seed": s, "sound": True} for i, s in zip(indices, seeds)]
    alive = np.ones(len(indices), dtype=bool)
    robot_steps: list[list[dict[str, Any]]] = [[] for _ in indices]

    def score(step: int, view: View, logger: _Logger) -> None:
        """Score every cloth still sound after action `step` (coverage; silhouette similarity for dual-arm;
        the step's robot metrics) into its row and its episode."""
        cov = cloth_coverage(x, measured_as)
        sim_t = silhouette_similarity(x, measured_as, masks) if spec.kind == "dual-arm" else None
        vis = visibility(x, template)
        for b in range(len(indices)):
            if not alive[b]:
                continue
            m = {"coverage": float(cov[b])}
            rows[b][f"coverage_{step}"] = float(cov[b])
            if sim_t is not None:
                m[f"similarity_{spec.target}"] = float(sim_t[b])
                rows[b][f"similarity_{step}"] = float(sim_t[b])
            if robot is not None and step > 0 and len(robot_steps[b]) == step:
                m.update({k: float(v) for k, v in robot_steps[b][-1].items() if isinstance(v, (bool, int, float))})
            logger.state(b, view, x, vis, m)

    with ExitStack() as stack:
        episodes = [stack.enter_context(_episode(
            episode_dir / tier / f"{i:05d}", spec,
            {"kind": spec.kind, "policy": spec.policy, "mesh": spec.mesh, "target": spec.target, "tier": tier,
             "index": i, "seed": s, "crumpling": crumpled.params[b], "robot": robot is not None},
            urdf=robot.urdf if robot is not None else None))
            for b, (i, s) in enumerate(zip(indices, seeds))]
        for ep in episodes:
            ep.params({"fling": asdict(fling), "pick_place": asdict(drag), "n_actions": spec.n_actions,
                       "robot": robot is not None, "robot_retime": bool(robot is not None and robot.retime),
                       **{k: v for k, v in spec.extra.items() if isinstance(v, (str, int, float, bool, type(None)))}})
        logger = _Logger(episodes, template, robot.joint_names if robot is not None else None)
        if robot is not None:
            for b in range(len(indices)):
                logger.joints(b, robot.home)
        view = source(x, rngs)
        score(0, view, logger)
        for step in range(1, spec.n_actions + 1):
            ik_seeds = [s * 16 + step for s in seeds]  # the robot's IK seeds of this action, per cloth
            if hasattr(policy, "ik_seeds"):
                policy.ik_seeds = ik_seeds  # a policy that carries out candidates through the robot seeds them alike
            choices = policy.choose(view, rngs)
            swapped = np.zeros(len(indices), dtype=bool)
            if robot is not None and spec.kind == "dual-arm" and getattr(policy, "pick_order_free", False):
                swapped = order_choices(choices, robot)
            done = act(spec, sim, x, choices, fling, drag, robot, ik_seeds)
            result = done.result
            sound = result.ok & np.isfinite(result.vertices).all(axis=(1, 2))
            for b in range(len(indices)):
                if not alive[b]:
                    continue
                rows[b][f"pair_{step}"] = "-".join(map(str, choices[b].pair)) if choices[b].pair else ""
                rows[b][f"picks_{step}"] = " ".join(f"{v:.4f}" for v in np.ravel(choices[b].picks))
                for key in ("level", "rank", "predicted", "variant", "partial", "tip", "robot_clean_candidates"):
                    if key in choices[b].info:
                        rows[b][f"{key}_{step}"] = choices[b].info[key]
                report = done.reports[b] if done.reports is not None else None
                if report is not None:
                    m = report.metrics()
                    robot_steps[b].append(m)
                    rows[b][f"picks_swapped_{step}"] = bool(swapped[b])
                    rows[b].update({f"{k}_{step}": v for k, v in m.items()})
                    messages = report.messages()
                    rows[b][f"robot_messages_{step}"] = "; ".join(messages)
                    episodes[b].params({f"robot_step_{step}": {**m, "messages": messages}})
                    if not m["robot_reached"] or m["robot_missed_grasps"]:
                        log.warning("trial %s/%d action %d: the robot does not reach the programme: %s", tier,
                                    indices[b], step, "; ".join(messages))
                logger.action(b, choices[b], done.followed, int(result.frames[b]), sim.step.frame_dt, report)
                if sound[b]:
                    x[b] = result.vertices[b]
                else:
                    alive[b] = False
                    rows[b]["sound"] = False
                    log.warning("trial %s/%d: the simulator broke at action %d", tier, indices[b], step)
            view = source(x, rngs)
            score(step, view, logger)
    for b in range(len(indices)):
        rows[b].update(combine(robot_steps[b]))
    return rows


def _result_path(out: Path, tier: str, index: int) -> Path:
    return out / "results" / tier / f"{index:05d}.json"


def _load_rows(out: Path, spec: TrialSpec) -> list[dict[str, Any]]:
    rows = []
    for tier in spec.tiers:
        for i in range(spec.count):
            p = _result_path(out, tier, i)
            if p.exists():
                try:
                    rows.append(json.loads(p.read_text()))
                except json.JSONDecodeError as exc:
                    raise InputError(f"{p}: not a readable trial result ({exc}); delete it to rerun the trial") from exc
    return rows


def _spec_file(out: Path, spec: TrialSpec) -> None:
    """Record the spec; a folder made by another spec (bar the count) is not resumed into."""
    path = out / "spec.json"
    mine = {k: v for k, v in asdict(spec).items() if k not in ("count", "extra", "writers", "batch")}
    if not spec.robot:
        mine.pop("retime")  # the programme's own clock either way
    for key, default in (("cloth_model", "symmetric"), ("tier_ranges", "paper")):
        if mine[key] == default:
            mine.pop(key)  # the trials' cloth before these were named: earlier folders resume
    if "candidates" in spec.extra:
        mine["candidates"] = spec.extra["candidates"]  # the rollout policy's pairs per cloth
        mine["variants"] = spec.extra.get("variants", [])  # and the flings it tries through each
        mine["partial_levels"] = spec.extra.get("partial_levels", 0)  # and its partly visible pairs
        mine["tip_levels"] = spec.extra.get("tip_levels", 0)  # and its pairs pinched at the tips
    if path.exists():
        try:
            theirs = json.loads(path.read_text())
        except json.JSONDecodeError as exc:
            raise InputError(f"{path}: unreadable ({exc})") from exc
        theirs = {k: v for k, v in theirs.items() if k in mine}
        theirs.setdefault("robot", False)  # folders from before the robot ran without it
        if "candidates" in theirs:
            theirs.setdefault("variants", [])  # and rollouts from before the variants tried none
            theirs.setdefault("partial_levels", 0)
            theirs.setdefault("tip_levels", 0)
        if theirs != json.loads(json.dumps(mine)):
            raise InputError(f"{path}: {out} holds trials of another spec {theirs}; expected {mine} "
                             "(use another --out or delete the folder)")
    atomic_write_json(path, mine)


def write_tables(out: Path, rows: list[dict[str, Any]], spec: TrialSpec) -> dict[str, Any]:
    """Write `trials.csv` and `summary.json`; returns the summary."""
    keys: list[str] = []
    for r in rows:
        keys += [k for k in r if k not in keys]
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=keys)
    w.writeheader()
    for r in rows:
        w.writerow({k: r.get(k, "") for k in keys})
    atomic_write_text(out / "trials.csv", buf.getvalue())
    summary = summarise(rows, spec)
    atomic_write_json(out / "summary.json", _finite_json(summary))
    return summary


def _finite_json(obj: Any) -> Any:
    if isinstance(obj, float):
        return None if not math.isfinite(obj) else round(obj, 6)
    if isinstance(obj, dict):
        return {k: _finite_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite_json(v) for v in obj]
    return obj


def run_trials(spec: TrialSpec, out: str | Path, source, policy, *, sim: ClothSimulator | None = None,
               fling: actions.FlingRanges | None = None, drag: actions.PickPlaceRanges | None = None,
               progress: bool = True, robot=None) -> dict[str, Any]:
    """Run (or finish) every trial of `spec` under `out`; returns the summary.

    Args:
        spec: the trials.
        out: output folder (see the module docstring).
        source: the mesh source (`observe.GroundTruthSource` / `ReconstructionSource`).
        policy: a policy with `choose(view, rngs) -> list[Choice]` (`policies`, `value_net`, `vcd`;
            `rngs`: one generator per cloth of the view).
        sim: the simulator (a default one of the spec's template).
        fling, drag: the dual-arm and single-arm actions.
        robot: the `execution.RobotExecutor` when `spec.robot` (a default one, closed at the end, if None).
    """
    from trtm_bench.manip.querying import MANIP_DRAG, MANIP_FLING

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    _spec_file(out, spec)
    template = get_template(spec.template)
    sim = sim or ClothSimulator(template, cloth_model(spec.cloth_model))
    fling = fling or MANIP_FLING
    drag = drag or MANIP_DRAG
    masks = target_masks(at_scale(template, sim.params.rest_scale), spec.target)
    todo = [(tier, i) for tier in spec.tiers for i in range(spec.count) if not _result_path(out, tier, i).exists()]
    bar = tqdm(total=len(todo), desc=f"trials {spec.kind} {spec.policy} {spec.target}", unit="trial",
               disable=not progress)
    with ExitStack() as stack:
        if spec.robot and robot is None and todo:
            from trtm_bench.manip.execution import RobotExecutor

            robot = stack.enter_context(RobotExecutor(retime=spec.retime))
        elif not spec.robot:
            robot = None
        for tier in spec.tiers:
            pending = [i for t, i in todo if t == tier]
            for start in range(0, len(pending), spec.batch):
                indices = pending[start:start + spec.batch]
                rows = run_batch(spec, sim, source, policy, tier, indices, out / "episodes", fling, drag, masks, robot)
                for r in rows:
                    atomic_write_json(_result_path(out, tier, r["index"]), _finite_json(r))
                bar.update(len(indices))
    bar.close()
    return write_tables(out, _load_rows(out, spec), spec)
