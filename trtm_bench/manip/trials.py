"""Manipulation trials in the simulator (paper Sec. V-B, V-C): crumpled cloths of each tier, a policy
acting on them, coverage and silhouette similarity per step, every trial logged as an episode.

Dual-arm: up to 2 flips for the flat target, 1 for triangle and rectangle. Single-arm: 4 drags.
Trial cloths come from `cloth.tiers.simulate_tier` with seeds `TRIAL_SEED_BASE + seed + index`
(disjoint from the generated datasets' seeds), so a trial is the same cloth for every policy.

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
from trtm_bench.cloth.templates import ClothTemplate, get_template
from trtm_bench.cloth.tiers import TIERS, simulate_tier
from trtm_bench.cloth.trajectory import GripperTrajectory
from trtm_bench.io import atomic_write_json, atomic_write_text
from trtm_bench.manip.metrics import (
    TARGETS,
    cloth_coverage,
    silhouette_similarity,
    target_masks,
)
from trtm_bench.manip.observe import View
from trtm_bench.manip.querying import flip_programmes

log = logging.getLogger(__name__)

TRIAL_SEED_BASE = 7_000_000
FLIPS = {"flat": 2, "triangle": 1, "rectangle": 1}
DRAGS = 4
KINDS = ("dual-arm", "single-arm")
# Gripper positions are logged every this many simulator frames (10 Hz at 240 Hz).
GRIPPER_LOG_EVERY = 24


@dataclass(frozen=True)
class TrialSpec:
    """What a set of trials runs.

    kind: "dual-arm" or "single-arm"; policy: "ours", "random", "value-net" (dual-arm) or "vcd"
    (single-arm); target: the dual-arm target (single-arm flattens: "flat"); mesh: "gt" or "re";
    tiers: which crumpling tiers; count: trials per tier; batch: cloths simulated together.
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

    def __post_init__(self) -> None:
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
        return FLIPS[self.target] if self.kind == "dual-arm" else DRAGS

    @property
    def metric(self) -> str:
        """The headline metric: coverage for flattening, similarity for the folded targets."""
        return "coverage" if self.target == "flat" else "similarity"


def bootstrap_ci(values: np.ndarray, n_boot: int = 2000, seed: int = 0, level: float = 0.95) -> tuple[float, float]:
    """Percentile bootstrap interval of the mean (NaNs dropped; NaN bounds for fewer than 2 values)."""
    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    if len(v) < 2:
        return float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    means = v[rng.integers(0, len(v), size=(n_boot, len(v)))].mean(axis=1)
    a = (1.0 - level) / 2.0
    return float(np.quantile(means, a)), float(np.quantile(means, 1.0 - a))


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
            lo, hi = bootstrap_ci(vals, seed=spec.seed)
            finite = vals[np.isfinite(vals)]
            entry[key] = {"mean": float(finite.mean()) if len(finite) else float("nan"), "ci_low": lo, "ci_high": hi}
        out["tiers"][tier] = entry
    return out


def _episode(stem: Path, spec: TrialSpec, metadata: dict[str, Any]):
    from trtm_bench.log import Episode

    return Episode(stem, writers=spec.writers, metadata=metadata)


class _Logger:
    """One episode per trial; every event goes through one method here."""

    def __init__(self, episodes: list[Any], template: ClothTemplate) -> None:
        self.episodes = episodes
        self.faces = template.faces
        self.time = np.zeros(len(episodes))
        self.step = np.zeros(len(episodes), dtype=np.int64)

    def state(self, b: int, view: View, true_vertices: np.ndarray, true_visible: np.ndarray,
              metrics: dict[str, float]) -> None:
        ep, k, t = self.episodes[b], int(self.step[b]), float(self.time[b])
        ep.observation(k, t, view.camera_depth_m(b))
        ep.mesh(k, t, "simulated", true_vertices[b], self.faces, true_visible[b])
        if view.source != "gt":
            ep.mesh(k, t, "reconstructed", view.vertices[b], self.faces, view.visible[b])
        ep.metrics(k, t, metrics)

    def action(self, b: int, choice, traj: GripperTrajectory, frames: int, frame_dt: float) -> None:
        ep = self.episodes[b]
        k = int(self.step[b])
        if choice.group_positions is not None:
            ep.groups(k, float(self.time[b]), choice.group_positions, choice.group_visible, choice.pair)
        n = int(traj.lengths[b])
        for f in list(range(0, n, GRIPPER_LOG_EVERY)) + [n - 1]:
            ep.grippers(k, float(self.time[b] + f * frame_dt), traj.positions[b, :, f], traj.active[b, :, f])
        self.time[b] += frames * frame_dt
        self.step[b] += 1


def _programmes(spec: TrialSpec, vertices: np.ndarray, template: ClothTemplate, choices: list,
                fling: actions.FlingRanges, drag: actions.PickPlaceRanges) -> GripperTrajectory:
    picks = np.stack([c.picks for c in choices])
    if spec.kind == "dual-arm":
        return flip_programmes(vertices, template, picks, fling)
    return GripperTrajectory.stack([actions.pick_place(vertices[b], template, picks[b, 0], picks[b, 1], drag)[0]
                                    for b in range(len(vertices))])


def run_batch(spec: TrialSpec, sim: ClothSimulator, source: Callable[[np.ndarray, np.random.Generator], View],
              policy, tier: str, indices: list[int], episode_dir: Path, rng: np.random.Generator,
              fling: actions.FlingRanges, drag: actions.PickPlaceRanges, masks: np.ndarray) -> list[dict[str, Any]]:
    """Run one batch of trials of a tier; returns one result row per trial."""
    from trtm_bench.render.visibility import visibility

    template = sim.template
    seeds = [TRIAL_SEED_BASE + spec.seed + i for i in indices]
    crumpled = simulate_tier(sim, tier, seeds)
    x = crumpled.vertices.copy()
    rows = [{"kind": spec.kind, "policy": spec.policy, "mesh": spec.mesh, "target": spec.target, "tier": tier,
             "index": i, "seed": s, "sound": True} for i, s in zip(indices, seeds)]
    alive = np.ones(len(indices), dtype=bool)

    def score(step: int, view: View, logger: _Logger) -> None:
        cov = cloth_coverage(x, template)
        sim_t = silhouette_similarity(x, template, masks) if spec.kind == "dual-arm" else None
        vis = visibility(x, template)
        for b in range(len(indices)):
            if not alive[b]:
                continue
            m = {"coverage": float(cov[b])}
            rows[b][f"coverage_{step}"] = float(cov[b])
            if sim_t is not None:
                m[f"similarity_{spec.target}"] = float(sim_t[b])
                rows[b][f"similarity_{step}"] = float(sim_t[b])
            logger.state(b, view, x, vis, m)

    with ExitStack() as stack:
        episodes = [stack.enter_context(_episode(
            episode_dir / tier / f"{i:05d}", spec,
            {"kind": spec.kind, "policy": spec.policy, "mesh": spec.mesh, "target": spec.target, "tier": tier,
             "index": i, "seed": s, "crumpling": crumpled.params[b]}))
            for b, (i, s) in enumerate(zip(indices, seeds))]
        for ep in episodes:
            ep.params({"fling": asdict(fling), "pick_place": asdict(drag), "n_actions": spec.n_actions,
                       **{k: v for k, v in spec.extra.items() if isinstance(v, (str, int, float, bool, type(None)))}})
        logger = _Logger(episodes, template)
        view = source(x, rng)
        score(0, view, logger)
        for step in range(1, spec.n_actions + 1):
            choices = policy.choose(view, rng)
            traj = _programmes(spec, x, template, choices, fling, drag)
            result = sim.run(x, traj)
            sound = result.ok & np.isfinite(result.vertices).all(axis=(1, 2))
            for b in range(len(indices)):
                if not alive[b]:
                    continue
                rows[b][f"pair_{step}"] = "-".join(map(str, choices[b].pair)) if choices[b].pair else ""
                rows[b][f"picks_{step}"] = " ".join(f"{v:.4f}" for v in np.ravel(choices[b].picks))
                if "level" in choices[b].info:
                    rows[b][f"level_{step}"] = choices[b].info["level"]
                logger.action(b, choices[b], traj, int(result.frames[b]), sim.step.frame_dt)
                if sound[b]:
                    x[b] = result.vertices[b]
                else:
                    alive[b] = False
                    rows[b]["sound"] = False
                    log.warning("trial %s/%d: the simulator broke at action %d", tier, indices[b], step)
            view = source(x, rng)
            score(step, view, logger)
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
                    raise ValueError(f"{p}: not a readable trial result ({exc}); delete it to rerun the trial") from exc
    return rows


def _spec_file(out: Path, spec: TrialSpec) -> None:
    """Record the spec; a folder made by another spec (bar the count) is not resumed into."""
    path = out / "spec.json"
    mine = {k: v for k, v in asdict(spec).items() if k not in ("count", "extra", "writers", "batch")}
    if path.exists():
        try:
            theirs = json.loads(path.read_text())
        except json.JSONDecodeError as exc:
            raise ValueError(f"{path}: unreadable ({exc})") from exc
        theirs = {k: v for k, v in theirs.items() if k in mine}
        if theirs != json.loads(json.dumps(mine)):
            raise ValueError(f"{path}: {out} holds trials of another spec {theirs}; expected {mine} "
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
               progress: bool = True) -> dict[str, Any]:
    """Run (or finish) every trial of `spec` under `out`; returns the summary.

    Args:
        spec: the trials.
        out: output folder (see the module docstring).
        source: the mesh source (`observe.GroundTruthSource` / `ReconstructionSource`).
        policy: a policy with `choose(view, rng) -> list[Choice]` (`policies`, `value_net`, `vcd`).
        sim: the simulator (a default one of the spec's template).
        fling, drag: the dual-arm and single-arm actions.
    """
    from trtm_bench.manip.querying import MANIP_DRAG, MANIP_FLING

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    _spec_file(out, spec)
    template = get_template(spec.template)
    sim = sim or ClothSimulator(template)
    fling = fling or MANIP_FLING
    drag = drag or MANIP_DRAG
    masks = target_masks(template, spec.target)
    todo = [(tier, i) for tier in spec.tiers for i in range(spec.count) if not _result_path(out, tier, i).exists()]
    bar = tqdm(total=len(todo), desc=f"trials {spec.kind} {spec.policy} {spec.target}", unit="trial",
               disable=not progress)
    for tier in spec.tiers:
        pending = [i for t, i in todo if t == tier]
        for start in range(0, len(pending), spec.batch):
            indices = pending[start:start + spec.batch]
            rng = np.random.default_rng([spec.seed, TIERS.index(tier), indices[0]])
            rows = run_batch(spec, sim, source, policy, tier, indices, out / "episodes", rng, fling, drag, masks)
            for r in rows:
                atomic_write_json(_result_path(out, tier, r["index"]), _finite_json(r))
            bar.update(len(indices))
    bar.close()
    return write_tables(out, _load_rows(out, spec), spec)
