"""Target-oriented querying lists (paper Sec. III-C): which pair of mesh groups to flip through.

For every target (flat, triangle, rectangle) the canonical flat cloth is flipped through every pair
of groups in the simulator (all pairs batched through one `ClothSimulator.run`), each pair is scored
by the silhouette similarity of the flipped cloth to the target configuration (1 - L_sil at the best
yaw, `metrics.silhouette_similarity`), and the pairs are banded into a hierarchical list: level 0
holds the best pair and every pair within `tolerance` of it, level 1 the best of the rest and those
within `tolerance` of it, and so on. At run time the first level with a pair whose two groups are
both visible wins, and within that level the pair with the most visible member vertices (the
authors' rule). Pairs whose flip broke in the simulator are kept out of the list.

Why scores are averaged over the template's symmetries: the canonical cloth and the group layout
are symmetric (8 symmetries for a square, 4 for a rectangle), so a pair and its mirror or rotated
images flip the cloth into the same shape up to a rigid motion; what differs between their simulated
outcomes is the sensitivity of a fling to its start (a chaotic swing), not the pair. Averaging each
pair's score over its images present in the list removes that noise and gives levels of whole
symmetry classes, like the authors' lists (flat: the 4 adjacent-corner pairs; rectangle: the 2
opposite edge-midpoint pairs). The per-pair scores are kept as `raw_scores`.

The list is a JSON file (`save_querying` / `load_querying`), made once per template and fling
setting by the DVC stage `querying`.
"""

from __future__ import annotations

import json
from dataclasses import asdict
from itertools import combinations
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from trtm_bench.cloth import actions
from trtm_bench.cloth.simulator import ClothSimulator
from trtm_bench.cloth.templates import ClothTemplate, at_scale
from trtm_bench.cloth.trajectory import GripperTrajectory
from trtm_bench.errors import InputError
from trtm_bench.io import atomic_write_json
from trtm_bench.manip import groups as G
from trtm_bench.manip.metrics import TARGETS, cloth_coverage, silhouette_similarity

FORMAT = "trtm-bench querying list"
VERSION = 1
# The fling of the trials and lists: the action's defaults (a 0.6 m/s swing, see `FlingRanges`).
MANIP_FLING = actions.FlingRanges()
# Dual-arm picks closer than this (m, xy) are not taken: the two grippers (8 x 4.5 cm bases on wrists of
# 7-8 cm) would hold each other. On 60 rectangle trials with the YuMi every pair of picks under 7.5 cm
# apart (9, mostly adjacent groups of the list's lower levels on crumpled cloths) had the arms touching;
# the value network's narrowest fling grasps 12 cm apart.
MIN_PICK_SEPARATION_M = 0.10
# The single-arm drag of every policy here. The default release height (0.01 m) drives the held patch
# into cloth already lying at the place point and breaks the solver (strain > 0.5) on some crumpled
# cloths; releasing at 0.02 m does not.
MANIP_DRAG = actions.PickPlaceRanges(place_height=0.02)
# Explosion threshold of the simulations of actions (flings and drags; crumpling keeps the
# simulator's 0.5, as in data generation). A fling's lay-down onto the table strains single edges by
# 50-54 % for a few frames: of 10 rectangle trials from folded cloths (seed 100) 4 crossed 0.5 and
# were counted broken, yet simulated on with a limit of 1.0 all four came to rest with their
# largest edge strain at 0.10-0.19. A solver that really diverges passes 1.0 within frames.
ACTION_STRAIN_LIMIT = 1.0


def action_simulator(sim: ClothSimulator) -> ClothSimulator:
    """`sim` as the actions are simulated: the same cloth and steps, `ACTION_STRAIN_LIMIT`."""
    return sim.with_strain_limit(ACTION_STRAIN_LIMIT)


class QueryingError(InputError):
    """A querying-list file is unreadable or not what was expected."""


def fling_ranges(values: dict[str, Any] | None = None, base: actions.FlingRanges = MANIP_FLING) -> actions.FlingRanges:
    """`FlingRanges` from a dict of overrides of `base` (`MANIP_FLING` by default; unknown keys and
    non-numbers raise)."""
    fields = asdict(base)
    if values is not None and not isinstance(values, dict):
        raise ValueError(f"fling: expected a mapping of FlingRanges fields, got {values!r}")
    unknown = sorted(set(values or {}) - set(fields))
    if unknown:
        raise ValueError(f"fling: unknown FlingRanges fields {unknown}; expected some of {sorted(fields)}")
    for k, v in (values or {}).items():
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
            raise ValueError(f"fling: field {k} expected a finite number, got {v!r}")
    fields.update(values or {})
    return actions.FlingRanges(**fields)


def flip_programmes(vertices: np.ndarray, template: ClothTemplate, picks: np.ndarray,
                    ranges: actions.FlingRanges | Sequence[actions.FlingRanges]) -> GripperTrajectory:
    """Stacked fling programmes of a batch: cloth b flipped through `picks[b, 0]` and `picks[b, 1]` (xy),
    with `ranges` (one fling for all, or one per cloth).

    Shapes: vertices `[B, V, 3]`, picks `[B, 2, 2]` (m) -> trajectory of batch B.
    """
    per = [ranges] * len(vertices) if isinstance(ranges, actions.FlingRanges) else list(ranges)
    if len(per) != len(vertices):
        raise ValueError(f"flip_programmes: {len(per)} flings for {len(vertices)} cloths")
    return GripperTrajectory.stack([actions.fling(vertices[b], template, picks[b, 0], picks[b, 1], per[b])[0]
                                    for b in range(len(vertices))])


def order_picks(picks: np.ndarray, robot) -> tuple[np.ndarray, np.ndarray]:
    """Each cloth's two picks in the order whose fling pull-back heads towards `robot`
    (`trtm_bench.robot.order_fling_picks`; the fling is centred on the origin).

    Shapes: picks `[B, 2, 2]` xy (m) -> ordered picks `[B, 2, 2]`, swapped `[B]` bool.
    """
    from trtm_bench.robot import order_fling_picks

    out = np.array(picks, dtype=np.float64, copy=True)
    swapped = np.zeros(len(out), dtype=bool)
    for b in range(len(out)):
        a, c = order_fling_picks(robot, out[b, 0], out[b, 1])
        swapped[b] = not np.array_equal(a, out[b, 0])
        out[b] = np.stack([a, c])
    return out, swapped


def pick_order_name(robot) -> str:
    """How a list's or a trial's fling picks are ordered: "pair" (as the policy gives them) or
    "towards x,y" (the pull-back towards the robot's body at x, y, m)."""
    if robot is None:
        return "pair"
    return "towards " + ",".join(f"{v:.3f}" for v in robot.base_xyz[:2])


def simulate_pairs(sim: ClothSimulator, pairs: np.ndarray, members: np.ndarray,
                   ranges: actions.FlingRanges = MANIP_FLING, robot=None) -> tuple[np.ndarray, np.ndarray]:
    """The canonical flat cloth flipped through every pair of groups, in one batched run; with a
    `robot` (a `trtm_bench.robot.YuMi`) each pair's picks are ordered as the trials order them
    for it (`order_picks`), else group i before group j.

    Shapes: pairs `[P, 2]` group indices -> end vertices `[P, V, 3]` (m), sound `[P]` bool.
    """
    rest = sim.rest_state(len(pairs))
    pos = G.group_positions(rest, members)  # [P, G, 3]
    picks = np.stack([pos[np.arange(len(pairs)), pairs[:, 0], :2], pos[np.arange(len(pairs)), pairs[:, 1], :2]], 1)
    if robot is not None:
        picks = order_picks(picks, robot)[0]
    result = action_simulator(sim).run(rest, flip_programmes(rest, sim.template, picks, ranges))
    return result.vertices, result.ok & np.isfinite(result.vertices).all(axis=(1, 2))


def group_symmetries(template: ClothTemplate, per_side: int = G.GROUPS_PER_SIDE) -> np.ndarray:
    """The template's symmetries acting on group indices: `[S, G]` int64 (S = 8 square, 4 otherwise)."""
    r, c = np.divmod(np.arange(per_side * per_side), per_side)
    n = per_side - 1
    maps = [(r, c), (n - r, n - c), (r, n - c), (n - r, c)]
    if template.rows == template.cols and abs(template.size_x - template.size_y) < 1e-12:
        maps += [(c, n - r), (n - c, r), (c, r), (n - c, n - r)]
    return np.stack([rr * per_side + cc for rr, cc in maps]).astype(np.int64)


def symmetrise(pairs: np.ndarray, scores: np.ndarray, symmetries: np.ndarray) -> np.ndarray:
    """Each pair's score averaged over its symmetric images present in `pairs` (NaNs skipped).

    Shapes: pairs `[P, 2]` group indices, scores `[P]`, symmetries `[S, G]` -> `[P]` (NaN where the
    pair's own score is).
    """
    index = {(int(i), int(j)): k for k, (i, j) in enumerate(pairs)}
    out = np.full(len(pairs), np.nan)
    for k, (i, j) in enumerate(pairs):
        images = {tuple(sorted((int(m[i]), int(m[j])))) for m in symmetries}
        vals = [scores[index[p]] for p in images if p in index and np.isfinite(scores[index[p]])]
        if vals and np.isfinite(scores[k]):
            out[k] = float(np.mean(vals))
    return out


def band_levels(pairs: np.ndarray, scores: np.ndarray, tolerance: float) -> list[list[list[int]]]:
    """Pairs banded into levels of scores within `tolerance` of each level's best (NaN dropped).

    Shapes: pairs `[P, 2]` group indices, scores `[P]` -> levels, best first, each a list of [i, j] pairs.
    """
    order = [int(k) for k in np.argsort(-scores, kind="stable") if np.isfinite(scores[k])]
    levels: list[list[list[int]]] = []
    top = None
    for k in order:
        if top is None or scores[k] < top - tolerance:
            levels.append([])
            top = scores[k]
        levels[-1].append([int(pairs[k, 0]), int(pairs[k, 1])])
    return levels


def build_querying(template: ClothTemplate, sim: ClothSimulator | None = None,
                   ranges: actions.FlingRanges = MANIP_FLING, group_subset: list[int] | None = None,
                   tolerance: float = 0.03, targets: tuple[str, ...] = TARGETS, robot=None) -> dict[str, Any]:
    """The querying lists of every target for one template (the JSON `save_querying` writes).

    Args:
        template: the cloth (its groups and canonical flat state).
        sim: the simulator (a default one of `template` if None).
        ranges: the fling.
        group_subset: only pairs among these groups (for small lists); all groups by default.
        tolerance: score band of one level (similarity, 0.03 = 3 points).
        targets: which targets to list.
        robot: a `trtm_bench.robot.YuMi`: flip each pair in the order the robot trials use (the
            pull-back towards the robot); None: group i before group j (trials without the robot).
    """
    sim = sim or ClothSimulator(template)
    members = G.group_members(template)
    chosen = list(range(len(members))) if group_subset is None else sorted({int(g) for g in group_subset})
    pairs = np.array(list(combinations(chosen, 2)), dtype=np.int64)
    end, sound = simulate_pairs(sim, pairs, members, ranges, robot)
    measured_as = at_scale(template, sim.params.rest_scale)  # the cloth's own flat shape (coverage, targets)
    out: dict[str, Any] = {
        "format": FORMAT, "version": VERSION,
        "template": {"name": template.name, "rows": template.rows, "cols": template.cols,
                     "size_x": template.size_x, "size_y": template.size_y},
        "groups": {"per_side": G.GROUPS_PER_SIDE, "block": G.BLOCK, "stride": G.STRIDE,
                   "min_visible": G.MIN_VISIBLE, "subset": chosen},
        "fling": asdict(ranges), "pick_order": pick_order_name(robot), "tolerance": tolerance,
        "pairs": pairs.tolist(), "sound": sound.tolist(),
        "coverage": [round(float(c), 5) for c in cloth_coverage(end, measured_as)],
        "targets": {},
    }
    symmetries = group_symmetries(template)

    def listed(values: np.ndarray) -> list[float | None]:
        """Scores `[P]` as JSON: rounded to 5 decimals, None where not finite."""
        return [None if not np.isfinite(v) else round(float(v), 5) for v in values]

    for target in targets:
        raw = np.where(sound, silhouette_similarity(end, measured_as, target), np.nan)
        scores = symmetrise(pairs, raw, symmetries)
        out["targets"][target] = {"scores": listed(scores), "raw_scores": listed(raw),
                                  "levels": band_levels(pairs, scores, tolerance)}
    return out


def save_querying(path: str | Path, lists: dict[str, Any]) -> None:
    """Write a querying list atomically as JSON."""
    atomic_write_json(path, lists)


def load_querying(path: str | Path, template: ClothTemplate | None = None) -> dict[str, Any]:
    """Read and check a querying list; errors name the file and the field."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise QueryingError(f"{path}: not a readable JSON querying list ({exc})") from exc
    if not isinstance(data, dict) or data.get("format") != FORMAT or data.get("version") != VERSION:
        raise QueryingError(f"{path}: field format/version: expected {FORMAT!r} version {VERSION}")
    targets = data.get("targets")
    if not isinstance(targets, dict) or not targets:
        raise QueryingError(f"{path}: field targets: expected a mapping of target -> levels")
    n_groups = G.GROUPS_PER_SIDE ** 2
    for name, entry in targets.items():
        levels = entry.get("levels") if isinstance(entry, dict) else None
        ok = isinstance(levels, list) and all(
            isinstance(level, list) and all(isinstance(p, list) and len(p) == 2
                                            and all(isinstance(g, int) and 0 <= g < n_groups for g in p)
                                            for p in level) for level in levels)
        if not ok:
            raise QueryingError(f"{path}: field targets.{name}.levels: expected lists of [i, j] group pairs in "
                                f"[0, {n_groups})")
    if template is not None:
        t = data.get("template", {})
        if (t.get("rows"), t.get("cols")) != (template.rows, template.cols):
            raise QueryingError(f"{path}: field template: made for a {t.get('rows')}x{t.get('cols')} grid, "
                                f"expected {template.rows}x{template.cols} ({template.name})")
    return data


def pick_separated(positions: np.ndarray, min_separation: float = MIN_PICK_SEPARATION_M) -> np.ndarray:
    """Which pairs of groups two grippers can pinch: xy distance >= `min_separation` m.

    Shapes: positions `[G, 2+]` m -> `[G, G]` bool.
    """
    xy = np.asarray(positions, float)[:, :2]
    return np.linalg.norm(xy[:, None] - xy[None], axis=-1) >= min_separation


def query_candidates(levels: list[list[list[int]]], visible: np.ndarray, counts: np.ndarray,
                     positions: np.ndarray | None = None, min_separation: float = MIN_PICK_SEPARATION_M,
                     k: int | None = None) -> list[tuple[tuple[int, int], int]]:
    """The list's pairs in the order `query_pair` ranks them, with their levels: level by level, the
    pairs of two visible groups, most visible member vertices first (ties in list order); the first
    `k` of them (all if None). With no such pair anywhere, the one fallback pair of `query_pair`
    (level -1). With the groups' `positions`, pairs whose two picks lie closer than `min_separation`
    (m, xy) are passed over, unless no pair of the list is that far apart.

    Shapes: visible `[G]` bool, counts `[G]` int, positions `[G, 2+]` m.
    """
    flat = [tuple(p) for level in levels for p in level]
    if not flat:
        raise ValueError("query_pair: the querying list is empty")
    apart = np.ones((len(visible), len(visible)), dtype=bool)
    if positions is not None:
        apart = pick_separated(positions, min_separation)
        if not any(apart[i, j] for i, j in flat):
            apart[:] = True
    out: list[tuple[tuple[int, int], int]] = []
    for level_index, level in enumerate(levels):
        ok = [(int(i), int(j)) for i, j in level if visible[i] and visible[j] and apart[i, j]]
        ok.sort(key=lambda p: -int(counts[p[0]] + counts[p[1]]))  # stable: equal counts keep list order
        out += [(p, level_index) for p in ok]
        if k is not None and len(out) >= k:
            return out[:k]
    if out:
        return out
    i, j = max(flat, key=lambda p: (bool(apart[p[0], p[1]]), counts[p[0]] + counts[p[1]]))
    return [((int(i), int(j)), -1)]


def query_pair(levels: list[list[list[int]]], visible: np.ndarray, counts: np.ndarray,
               positions: np.ndarray | None = None,
               min_separation: float = MIN_PICK_SEPARATION_M) -> tuple[tuple[int, int], int]:
    """The pair to flip through and its level: the first level holding a pair of two visible groups,
    and there the pair with the most visible member vertices. With no such pair anywhere, the pair
    of the list with the most visible members (level -1). With the groups' `positions`, pairs whose
    two picks lie closer than `min_separation` (m, xy) are passed over (two grippers cannot pinch
    that close), unless no pair of the list is that far apart.

    Shapes: visible `[G]` bool, counts `[G]` int, positions `[G, 2+]` m.
    """
    return query_candidates(levels, visible, counts, positions, min_separation, k=1)[0]
