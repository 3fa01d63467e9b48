"""Manipulation policies over a `View`: where to grasp for a flip, where to drag for flattening.

Dual-arm (grasp-hang-and-flip, paper Sec. III-C/D): a policy returns two pick points per cloth.
- `QueryingPolicy` ("ours"): the best visible pair of mesh groups from the target's querying list.
- `RolloutQueryingPolicy` ("rollout"): the list's first candidates flipped in the simulator from the
  mesh in hand, the best outcome taken (an extension: planning on the mesh, not the paper's rule).
- `RandomPairPolicy` ("random"): two distinct visible groups drawn uniformly, the floor.
- `value_net.ValueNetPolicy` ("value-net"): the FlingBot-style pixel value network.

Single-arm (drag, Sec. V-C): a policy returns one pick and one place point per cloth.
- `DragPolicy` ("ours"): drag the visible group farthest (xy) from its canonical target to it.
- `vcd.VCDPlanner` ("vcd"): random shooting through a learned particle dynamics model.

Every policy has `choose(view, rng) -> list[Choice]`, one choice per cloth of the view; `rng` is one
generator per cloth (a cloth's draws come from its own alone, as the trials give them) or one shared
(`observe.per_cloth`). The policies that draw nothing ignore it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from trtm_bench.cloth.templates import ClothTemplate, at_scale
from trtm_bench.manip import groups as G
from trtm_bench.manip.metrics import cloth_coverage, silhouette_similarity, target_masks
from trtm_bench.manip.observe import Streams, View, per_cloth
from trtm_bench.manip.querying import (
    MIN_PICK_SEPARATION_M,
    action_simulator,
    fling_ranges,
    flip_programmes,
    pick_separated,
    query_candidates,
    query_pair,
)


@dataclass
class Choice:
    """One cloth's action.

    picks: `[2, 2]` xy (m) of the two grasps (dual-arm) or `[pick, place]` (single-arm).
    pair: the groups grasped (dual-arm) or `(group,)` dragged, None when not group-based.
    group_positions `[G, 3]`, group_visible `[G]`: the groups of the mesh in hand, for logging.
    info: anything else worth recording (JSON-serialisable).
    """

    picks: np.ndarray
    pair: tuple[int, ...] | None = None
    group_positions: np.ndarray | None = None
    group_visible: np.ndarray | None = None
    info: dict[str, Any] = field(default_factory=dict)


def _groups(view: View, members: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    pos = G.group_positions(view.vertices, members)
    counts = G.group_visible_counts(view.visible, members)
    return pos, counts >= G.MIN_VISIBLE, counts


class QueryingPolicy:
    """Ours (dual-arm): the first level of the target's querying list with a visible pair whose picks
    are at least `min_separation` m apart (see `querying.query_pair`)."""

    name = "ours"
    pick_order_free = True  # a listed pair is unordered: the trials may flip it either way

    def __init__(self, lists: dict[str, Any], target: str, template: ClothTemplate,
                 min_separation: float = MIN_PICK_SEPARATION_M) -> None:
        self.min_separation = float(min_separation)
        try:
            self.levels = lists["targets"][target]["levels"]
        except KeyError:
            raise ValueError(f"querying list: no levels for target {target!r} "
                             f"(has {sorted(lists.get('targets', {}))})") from None
        self.target = target
        self.members = G.group_members(template)

    def choose(self, view: View, rng: Streams) -> list[Choice]:
        """One pair per cloth of `view` (`query_pair` on the groups of the mesh in hand): picks `[2, 2]`
        xy (m) at the two groups' positions; `rng` is not drawn from."""
        pos, vis, counts = _groups(view, self.members)
        out = []
        for b in range(len(pos)):
            (i, j), level = query_pair(self.levels, vis[b], counts[b], pos[b], self.min_separation)
            out.append(Choice(np.stack([pos[b, i, :2], pos[b, j, :2]]), (i, j), pos[b], vis[b],
                              {"level": level, "n_visible_groups": int(vis[b].sum())}))
        return out


def robot_clean(metrics: dict[str, Any]) -> bool:
    """Whether the robot carried a programme out cleanly (`ExecutionReport.metrics`): every frame
    reached, within joint limits and smooth, no grasp missed, no collision checked."""
    return bool(metrics["robot_reached"] and metrics["robot_ok"] and not metrics["robot_missed_grasps"]
                and metrics.get("robot_collision_free", True))


class RolloutQueryingPolicy:
    """Ours re-scored on the mesh in hand (dual-arm, an extension of the paper's rule): the first
    `candidates` pairs of the querying list that `QueryingPolicy` would consider (visible, far enough
    apart, in its order) are each flipped in the simulator starting from the mesh in hand, and the
    pair whose simulated outcome scores best for the target wins (coverage for flat, silhouette
    similarity otherwise; a broken rollout scores -inf; ties keep list order).

    Why: the list is scored on the canonical flat cloth, but a crumpled cloth flipped through the
    same pair lands differently; with an explicit mesh the flip can be tried before it is done. With
    the simulator's own mesh (Simu-GT) the rollouts predict the outcome exactly (with the robot, its
    IK seeded as the trial seeds it: `ik_seeds`), so its score is the ceiling of choosing among those
    candidates; with the GNN's mesh (Simu-RE) it measures how well a reconstructed mesh predicts.

    Args:
        lists, target, template, min_separation: as `QueryingPolicy`.
        sim: the simulator of the rollouts (the trials' cloth; `querying.action_simulator` applied).
        fling: the flip the trials carry out.
        candidates: how many pairs of the list are tried per cloth.
        partial_levels: the list's first `partial_levels` levels also give candidates whose groups are
            only partly visible (under `groups.MIN_VISIBLE` of their vertices, at least one): each
            group is pinched at its visible member nearest the group's position (picks at least
            `min_separation` apart); 0: none. On a crumpled cloth that hides a corner, the flip
            through the target's best pairs may still be done at the part of the group in view.
        tip_levels: the list's first `tip_levels` levels also give candidates pinched at the groups'
            tips (`groups.group_tips`: a corner group at its corner), each group at its visible member
            nearest its tip (at least one visible; picks at least `min_separation` apart); 0: none.
            Not a better grasp in itself (from the flat cloth the triangle's diagonals score 92.0 and
            92.3 grasped at the corner groups' means, 4.2 cm inside the corners, and 74.8 and 93.1 at
            the corners, the trials' fling), but a crumpled cloth grasped elsewhere on the same groups
            lands differently, and the rollouts keep the better.
        variants: flings tried through each candidate pair, as overrides of `fling` (FlingRanges
            fields, e.g. `{"forward": 0.10}`); `fling` itself is always tried first. The chosen
            variant's overrides are in the choice's `info["fling"]`, which the trials carry out.
        executor: a `manip.execution.RobotExecutor` (its own, beside the trials'): each candidate's
            picks are ordered as the trials with the robot order them and its programme is carried
            out by the robot (retimed as the executor retimes) before the cloth is simulated; None:
            free grippers, the picks as listed.

    `ik_seeds` (set by the trials before each `choose`, one per cloth): the IK seed the trial will
    carry the chosen programme out with; every candidate of a cloth is solved with it (None: the
    candidate's index). With the robot, only candidates it carries out cleanly (`robot_clean`) are
    chosen from, unless none is clean.
    """

    name = "rollout"
    pick_order_free = False  # the picks are simulated in the order they are given

    def __init__(self, lists: dict[str, Any], target: str, template: ClothTemplate, sim, fling,
                 candidates: int = 8, min_separation: float = MIN_PICK_SEPARATION_M, executor=None,
                 variants: Sequence[dict[str, float]] = (), partial_levels: int = 0, tip_levels: int = 0) -> None:
        if int(candidates) < 1:
            raise ValueError(f"rollout policy: candidates must be >= 1, got {candidates!r}")
        for name, value in (("partial_levels", partial_levels), ("tip_levels", tip_levels)):
            if int(value) != value or value < 0:
                raise ValueError(f"rollout policy: {name} must be an integer >= 0, got {value!r}")
        self.partial_levels, self.tip_levels = int(partial_levels), int(tip_levels)
        self.variants = [{}] + [dict(v) for v in variants if v]
        self.flings = [fling_ranges(v, fling) for v in self.variants]
        self.query = QueryingPolicy(lists, target, template, min_separation)
        self.tips = G.group_tips(template, self.query.members)
        self.template, self.target = template, target
        self.sim = action_simulator(sim)
        self.candidates, self.executor = int(candidates), executor
        self.ik_seeds: list[int] | None = None
        # outcomes are scored against the simulated cloth's own flat shape (its `rest_scale`), as the trials are
        self.measured_as = at_scale(template, self.sim.params.rest_scale)
        self.masks = None if target == "flat" else target_masks(self.measured_as, target)

    def _score(self, vertices: np.ndarray) -> np.ndarray:
        """Coverage (flat) or silhouette similarity to the target (triangle, rectangle) of `[B, V, 3]` m -> `[B]`."""
        if self.masks is None:
            return cloth_coverage(vertices, self.measured_as)
        return silhouette_similarity(vertices, self.measured_as, self.masks)

    def _first_pairs(self, levels: int, taken: set):
        """The pairs of the first `levels` levels of the list, each once, leaving out those in `taken`."""
        seen = set(taken)
        for level in range(min(levels, len(self.query.levels))):
            for i, j in self.query.levels[level]:
                key = tuple(sorted((int(i), int(j))))
                if key not in seen:
                    seen.add(key)
                    yield (int(i), int(j)), level

    def _partial(self, view: View, b: int, pos: np.ndarray, vis: np.ndarray, taken: set) -> list:
        """Candidates of the first `partial_levels` levels with a partly visible group, not in `taken`:
        `(pair, level, pick_a, pick_b, "partial")`, each group pinched at its visible member nearest its position."""
        out = []
        for (i, j), level in self._first_pairs(self.partial_levels, taken):
            if vis[i] and vis[j]:
                continue
            pa, pb = (self._visible_pinch(view, b, g, pos[g]) for g in (i, j))
            if pa is None or pb is None or float(np.linalg.norm(pa - pb)) < self.query.min_separation:
                continue
            out.append(((i, j), level, pa, pb, "partial"))
        return out

    def _tipped(self, view: View, b: int) -> list:
        """Candidates of the first `tip_levels` levels pinched at the groups' tips:
        `(pair, level, pick_a, pick_b, "tip")`, each group at its visible member nearest (rest) its tip."""
        out = []
        rest = np.asarray(self.template.vertices_rest, dtype=np.float64)[:, :2]
        for (i, j), level in self._first_pairs(self.tip_levels, set()):
            pa, pb = (self._visible_pinch(view, b, g, rest[self.tips[g]], space=rest) for g in (i, j))
            if pa is None or pb is None or float(np.linalg.norm(pa - pb)) < self.query.min_separation:
                continue
            out.append(((i, j), level, pa, pb, "tip"))
        return out

    def _visible_pinch(self, view: View, b: int, g: int, position: np.ndarray,
                       space: np.ndarray | None = None) -> np.ndarray | None:
        """The current xy of group g's visible member nearest `position`, nearness measured in `space`
        (`[V, 2]` coordinates, e.g. the rest mesh's; default: the current xy); None when none is visible."""
        members = self.query.members[g]
        shown = members[np.asarray(view.visible[b])[members]]
        if shown.size == 0:
            return None
        xy = np.asarray(view.vertices[b], dtype=np.float64)[:, :2]
        ref = xy if space is None else space
        return xy[shown[int(np.argmin(np.linalg.norm(ref[shown] - position[None, :2], axis=1)))]].copy()

    def choose(self, view: View, rng: Streams) -> list[Choice]:
        """One pair per cloth of `view`: its candidates (class docstring) flipped in one batched
        simulation, the best-scoring one taken; picks `[2, 2]` xy (m) in the order simulated. `rng` is
        not drawn from."""
        pos, vis, counts = _groups(view, self.query.members)
        owner, pairs, levels, picks, variant, kinds = [], [], [], [], [], []
        for b in range(len(pos)):
            found = query_candidates(self.query.levels, vis[b], counts[b], pos[b], self.query.min_separation,
                                     self.candidates)
            cands = [(pair, level, pos[b, pair[0], :2], pos[b, pair[1], :2], "group") for pair, level in found]
            cands += self._partial(view, b, pos[b], vis[b], {tuple(sorted(p)) for p, _ in found})
            cands += self._tipped(view, b)
            for pair, level, pa, pb, kind in cands:
                for v in range(len(self.variants)):
                    owner.append(b); pairs.append(pair); levels.append(level); variant.append(v)
                    picks.append(np.stack([pa, pb])); kinds.append(kind)
        owner_a, picks_a = np.array(owner), np.stack(picks)
        swapped = np.zeros(len(owner), dtype=bool)
        if self.executor is not None:
            picks_a, swapped = self.executor.order(picks_a)
        start = np.asarray(view.vertices, dtype=np.float64)[owner_a]
        traj = flip_programmes(start, self.template, picks_a, [self.flings[v] for v in variant])
        clean = np.ones(len(owner), dtype=bool)
        if self.executor is not None:
            seeds = list(range(len(owner))) if self.ik_seeds is None else [int(self.ik_seeds[b]) for b in owner]
            traj, reports = self.executor.execute(traj, seeds)
            clean = np.array([robot_clean(r.metrics()) for r in reports], dtype=bool)
        result = self.sim.run(start, traj)
        sound = result.ok & np.isfinite(result.vertices).all(axis=(1, 2))
        scores = np.where(sound, self._score(np.where(sound[:, None, None], result.vertices, start)), -np.inf)
        out = []
        for b in range(len(pos)):
            rows = np.flatnonzero(owner_a == b)
            # what the robot carries out cleanly first, whatever the cloth does
            eligible = rows[clean[rows]] if clean[rows].any() else rows
            k = int(eligible[np.argmax(scores[eligible])])
            pair = tuple(reversed(pairs[k])) if swapped[k] else pairs[k]
            info = {"level": levels[k], "n_visible_groups": int(vis[b].sum()),
                    "rank": int(k - rows[0]) // len(self.variants), "n_candidates": len(rows) // len(self.variants),
                    "predicted": float(scores[k]) if np.isfinite(scores[k]) else None}
            if len(self.variants) > 1:
                info["variant"] = variant[k]
                info["fling"] = self.variants[variant[k]]
            if self.executor is not None:
                info["robot_clean_candidates"] = int(clean[rows].sum())
            if self.partial_levels:
                info["partial"] = kinds[k] == "partial"
            if self.tip_levels:
                info["tip"] = kinds[k] == "tip"
            out.append(Choice(picks_a[k].copy(), pair, pos[b], vis[b], info))
        return out


class RandomPairPolicy:
    """The floor (dual-arm): two distinct visible groups drawn uniformly (any two if fewer are visible)
    among the pairs whose picks are at least `min_separation` m apart (any pair if none is)."""

    name = "random"
    pick_order_free = True

    def __init__(self, template: ClothTemplate, min_separation: float = MIN_PICK_SEPARATION_M) -> None:
        self.members = G.group_members(template)
        self.min_separation = float(min_separation)

    def choose(self, view: View, rng: Streams) -> list[Choice]:
        """One pair per cloth; `rng`: one generator per cloth (cloth b draws from `rng[b]` alone) or one shared."""
        pos, vis, _ = _groups(view, self.members)
        rngs = per_cloth(rng, len(pos))
        out = []
        for b in range(len(pos)):
            pool = np.flatnonzero(vis[b])
            if len(pool) < 2:
                pool = np.arange(len(self.members))
            apart = pick_separated(pos[b], self.min_separation)
            pairs = [(i, j) for k, i in enumerate(pool) for j in pool[k + 1:]]
            pairs = [p for p in pairs if apart[p]] or pairs
            i, j = (int(g) for g in np.array(pairs[rngs[b].integers(len(pairs))])[rngs[b].permutation(2)])
            out.append(Choice(np.stack([pos[b, i, :2], pos[b, j, :2]]), (i, j), pos[b], vis[b],
                              {"n_visible_groups": int(vis[b].sum())}))
        return out


def fit_canonical(rest_xy: np.ndarray, current_xy: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Canonical target positions: `rest_xy` moved by the weighted 2D rigid fit (Kabsch) onto `current_xy`.

    Shapes: rest_xy, current_xy `[G, 2]` m, weights `[G]` (uniform when their sum is not positive) -> `[G, 2]` m.
    """
    w = np.asarray(weights, dtype=np.float64)
    if w.sum() <= 0:
        w = np.ones_like(w)
    w = w / w.sum()
    mr = (w[:, None] * rest_xy).sum(0)
    mc = (w[:, None] * current_xy).sum(0)
    h = ((rest_xy - mr) * w[:, None]).T @ (current_xy - mc)
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(vt.T @ u.T)) or 1.0
    rot = vt.T @ np.diag([1.0, d]) @ u.T
    return (rest_xy - mr) @ rot.T + mc


class DragPolicy:
    """Ours (single-arm): drag the visible group farthest from its canonical target to that target.

    The canonical targets are the flat template's group positions placed by the rigid fit of the
    flat groups onto the visible ones (the cloth's own position and yaw: the authors assign them
    around the image centre, where registration puts the cloth).
    """

    name = "ours"

    def __init__(self, template: ClothTemplate) -> None:
        self.members = G.group_members(template)
        self.rest_xy = G.group_positions(template.vertices_rest, self.members)[:, :2]

    def choose(self, view: View, rng: Streams) -> list[Choice]:
        """One drag per cloth of `view`: picks `[pick, place]` `[2, 2]` xy (m), from the farthest visible
        group's position to its canonical target; `rng` is not drawn from."""
        pos, vis, _ = _groups(view, self.members)
        out = []
        for b in range(len(pos)):
            targets = fit_canonical(self.rest_xy, pos[b, :, :2], vis[b].astype(float))
            dist = np.linalg.norm(pos[b, :, :2] - targets, axis=1)
            pool = np.flatnonzero(vis[b]) if vis[b].any() else np.arange(len(self.members))
            g = int(pool[np.argmax(dist[pool])])
            out.append(Choice(np.stack([pos[b, g, :2], targets[g]]), (g,), pos[b], vis[b],
                              {"distance_m": float(dist[g]), "n_visible_groups": int(vis[b].sum())}))
        return out
