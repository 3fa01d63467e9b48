"""The paper's three tiers of crumpled configurations, simulated in batches with health checks."""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass, field
from typing import Any, Callable

import numpy as np

from trtm_bench.cloth import actions
from trtm_bench.cloth.health import count_crossings, edge_strain
from trtm_bench.cloth.simulator import STATUS_NAMES, ClothSimulator, SimResult
from trtm_bench.cloth.trajectory import GripperTrajectory

log = logging.getLogger(__name__)

TIERS = ("drag", "fold", "drop")


@dataclass(frozen=True)
class TierRanges:
    """The action ranges of the three tiers (metres, seconds; `cloth.actions`)."""

    drag: actions.DragRanges = field(default_factory=actions.DragRanges)
    fold: actions.FoldRanges = field(default_factory=actions.FoldRanges)
    drop: actions.DropRanges = field(default_factory=actions.DropRanges)

    @property
    def is_default(self) -> bool:
        return self == TierRanges()

    def to_dict(self) -> dict[str, dict[str, float]]:
        return {"drag": asdict(self.drag), "fold": asdict(self.fold), "drop": asdict(self.drop)}


# Named action ranges (`trtm-bench generate --tier-ranges NAME`, params `generate.tier_ranges`).
# paper: our reading of Sec. III-A (the defaults of `cloth.actions`).
# blender_fit: fitted beside the blender_fit cloth model to the coverage, top and mean height of one seeded half
# of the authors' Blender test samples (reports/calibration/models/ has the fit and the held-out half): drags
# lifted up to 0.30 m (was 0.15), folds carried at least 0.7 of the way across (was 0.4) on arcs up to 0.20 m
# (was 0.12), so their folds pile as high as theirs.
TIER_RANGES: dict[str, TierRanges] = {
    "paper": TierRanges(),
    "blender_fit": TierRanges(drag=actions.DragRanges(lift_high=0.30),
                              fold=actions.FoldRanges(reach_low=0.7, arc_high=0.20)),
}
# What `trtm-bench generate` and the pipeline draw unless told otherwise.
DEFAULT_TIER_RANGES = "blender_fit"


def tier_ranges(name: str) -> TierRanges:
    """The named action ranges of `TIER_RANGES`."""
    from trtm_bench.errors import InputError

    try:
        return TIER_RANGES[name]
    except (KeyError, TypeError):
        raise InputError(f"tier ranges {name!r}: expected one of {sorted(TIER_RANGES)}") from None


def health_reasons(result: SimResult, faces: np.ndarray, template, table_height: float = 0.0,
                   strain_bound: float = 0.25, compression_bound: float = 0.75) -> list[str]:
    """Why each cloth of a batch is broken ("" when sound): non-finite, exploded, strained (an
    edge stretched by more than `strain_bound`, or collapsed below 1 - `compression_bound` of its
    rest length: a cloth that shortens under compression keeps its edges above that), below the
    table, or interpenetrating (any edge through a triangle)."""
    out = []
    e = edge_strain(result.vertices, template)
    stretch, compression = e.max(axis=-1), -e.min(axis=-1)
    for b in range(result.vertices.shape[0]):
        x = result.vertices[b]
        if result.status[b] != 0:
            out.append(STATUS_NAMES[int(result.status[b])])
        elif not np.isfinite(x).all():
            out.append("non-finite")
        elif stretch[b] > strain_bound:
            out.append(f"strain {stretch[b]:.2f} > {strain_bound}")
        elif compression[b] > compression_bound:
            out.append(f"compression {compression[b]:.2f} > {compression_bound}")
        elif x[:, 2].min() < table_height - 1e-4:
            out.append(f"below table by {table_height - x[:, 2].min():.4f} m")
        else:
            n = count_crossings(x, faces, stitches=template.stitches)
            out.append(f"{n} edge-triangle crossings" if n else "")
    return out


@dataclass
class TierBatch:
    """Sound end states of one tier for a list of seeds.

    Shapes: vertices `[B, V, 3]` metres. `params[b]` lists the actions drawn for sample b;
    `attempts[b]` counts how many draws it took (1 when the first was sound).
    """

    tier: str
    seeds: list[int]
    vertices: np.ndarray
    params: list[list[dict[str, Any]]]
    attempts: np.ndarray
    rejected: list[tuple[int, int, str]] = field(default_factory=list)


def initial_state(sim: ClothSimulator, rng: np.random.Generator) -> tuple[np.ndarray, float]:
    """A flat cloth at its rest size on the table, centred, turned by a uniform yaw."""
    yaw = float(rng.uniform(0, 2 * np.pi))
    c, s = np.cos(yaw), np.sin(yaw)
    rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    x = sim.rest_vertices @ rot.T
    x[:, 2] += sim.params.table_height + sim.params.thickness / 2
    return x, yaw


def _stages(tier: str, ranges: TierRanges) -> list[Callable]:
    if tier == "drag":
        return [lambda x, t, rng, p: actions.sample_drag(x, t, rng, ranges.drag)]
    if tier == "fold":
        f = lambda x, t, rng, p: actions.sample_fold(x, t, rng, thickness=p.thickness, ranges=ranges.fold)
        return [f, f]
    if tier == "drop":
        return [lambda x, t, rng, p: actions.sample_drop(x, t, rng, ranges.drop)]
    raise ValueError(f"unknown tier {tier!r}; expected one of {TIERS}")


def simulate_tier(sim: ClothSimulator, tier: str, seeds: list[int], max_attempts: int = 5,
                  slip: float = 0.0, ranges: TierRanges | None = None) -> TierBatch:
    """Simulate one tier for every seed, redrawing broken cloths with a new draw of the same seed.

    `ranges`: the tiers' action ranges (`TierRanges`, default the `paper` ones of `TIER_RANGES`).

    `slip`: the grippers' pinch loses this fraction of their displacement
    (`GripperTrajectory.slipped`; a fitted gripper extension of the gap analysis), 0 for none.

    Draw a of seed s uses `numpy.random.default_rng([s, a])`, so results depend only on the seed,
    never on the batch they ran in. A seed still broken after `max_attempts` raises.
    """
    stages = _stages(tier, ranges or TierRanges())
    n = len(seeds)
    out_x = np.zeros((n, sim.template.n_vertices, 3))
    out_params: list[list[dict[str, Any]]] = [[] for _ in range(n)]
    attempts = np.zeros(n, dtype=np.int64)
    rejected: list[tuple[int, int, str]] = []
    todo = list(range(n))
    while todo:
        rngs = {i: np.random.default_rng([int(seeds[i]), int(attempts[i])]) for i in todo}
        state, params = {}, {i: [] for i in todo}
        for i in todo:
            state[i], yaw = initial_state(sim, rngs[i])
            params[i].append({"action": "initial", "yaw_rad": yaw})
        for stage in stages:
            trajs = []
            for i in todo:
                traj, p = stage(state[i], sim.template, rngs[i], sim.params)
                trajs.append(traj); params[i].append(p)
            result = sim.run(np.stack([state[i] for i in todo]), GripperTrajectory.stack(trajs).slipped(slip))
            for k, i in enumerate(todo):
                state[i] = result.vertices[k]
        reasons = health_reasons(result, sim.template.faces, sim.template, sim.params.table_height)
        again = []
        for k, i in enumerate(todo):
            attempts[i] += 1
            if reasons[k]:
                rejected.append((int(seeds[i]), int(attempts[i]) - 1, reasons[k]))
                log.info("seed %d draw %d rejected: %s", seeds[i], attempts[i] - 1, reasons[k])
                if attempts[i] >= max_attempts:
                    raise RuntimeError(f"tier {tier} seed {seeds[i]}: no sound cloth in {max_attempts} draws "
                                       f"(last: {reasons[k]})")
                again.append(i)
            else:
                out_x[i] = state[i]
                out_params[i] = params[i]
        todo = again
    return TierBatch(tier, list(map(int, seeds)), out_x, out_params, attempts, rejected)
