"""Manipulation policies over a `View`: where to grasp for a flip, where to drag for flattening.

Dual-arm (grasp-hang-and-flip, paper Sec. III-C/D): a policy returns two pick points per cloth.
- `QueryingPolicy` ("ours"): the best visible pair of mesh groups from the target's querying list.
- `RandomPairPolicy` ("random"): two distinct visible groups drawn uniformly, the floor.
- `value_net.ValueNetPolicy` ("value-net"): the FlingBot-style pixel value network.

Single-arm (drag, Sec. V-C): a policy returns one pick and one place point per cloth.
- `DragPolicy` ("ours"): drag the visible group farthest (xy) from its canonical target to it.
- `vcd.VCDPlanner` ("vcd"): random shooting through a learned particle dynamics model.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from trtm_bench.cloth.templates import ClothTemplate
from trtm_bench.manip import groups as G
from trtm_bench.manip.observe import View
from trtm_bench.manip.querying import MIN_PICK_SEPARATION_M, pick_separated, query_pair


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

    def choose(self, view: View, rng: np.random.Generator) -> list[Choice]:
        pos, vis, counts = _groups(view, self.members)
        out = []
        for b in range(len(pos)):
            (i, j), level = query_pair(self.levels, vis[b], counts[b], pos[b], self.min_separation)
            out.append(Choice(np.stack([pos[b, i, :2], pos[b, j, :2]]), (i, j), pos[b], vis[b],
                              {"level": level, "n_visible_groups": int(vis[b].sum())}))
        return out


class RandomPairPolicy:
    """The floor (dual-arm): two distinct visible groups drawn uniformly (any two if fewer are visible)
    among the pairs whose picks are at least `min_separation` m apart (any pair if none is)."""

    name = "random"
    pick_order_free = True

    def __init__(self, template: ClothTemplate, min_separation: float = MIN_PICK_SEPARATION_M) -> None:
        self.members = G.group_members(template)
        self.min_separation = float(min_separation)

    def choose(self, view: View, rng: np.random.Generator) -> list[Choice]:
        pos, vis, _ = _groups(view, self.members)
        out = []
        for b in range(len(pos)):
            pool = np.flatnonzero(vis[b])
            if len(pool) < 2:
                pool = np.arange(len(self.members))
            apart = pick_separated(pos[b], self.min_separation)
            pairs = [(i, j) for k, i in enumerate(pool) for j in pool[k + 1:]]
            pairs = [p for p in pairs if apart[p]] or pairs
            i, j = (int(g) for g in np.array(pairs[rng.integers(len(pairs))])[rng.permutation(2)])
            out.append(Choice(np.stack([pos[b, i, :2], pos[b, j, :2]]), (i, j), pos[b], vis[b],
                              {"n_visible_groups": int(vis[b].sum())}))
        return out


def fit_canonical(rest_xy: np.ndarray, current_xy: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Canonical target positions: `rest_xy` moved by the weighted 2D rigid fit (Kabsch) onto `current_xy`.

    Shapes: rest_xy, current_xy `[G, 2]`, weights `[G]` -> `[G, 2]`.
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

    def choose(self, view: View, rng: np.random.Generator) -> list[Choice]:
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
