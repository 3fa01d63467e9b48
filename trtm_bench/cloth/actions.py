"""Gripper actions drawn at random from a seed: the paper's three tiers and the manipulation primitives.

Every sampler takes the current cloth state of one cloth and a `numpy.random.Generator` and returns
a `GripperTrajectory` for that cloth (batch of 1) plus the drawn parameters as a plain dict, so a
sample records exactly what was done to it. Ranges are in metres and seconds; they follow the
authors' Blender generator (grasp the highest vertex near a uniform pick point and its 4 grid
neighbours, lift to max(U(0, 0.15 m), top + 0.03 m), ~0.3 m/s gripper speed) scaled to SI.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from trtm_bench.cloth.templates import ClothTemplate
from trtm_bench.cloth.trajectory import FRAME_DT, GripperTrajectory, smooth_path


def grasp_set(vertices: np.ndarray, template: ClothTemplate, pick_xy: np.ndarray,
              radius: float | None = None) -> np.ndarray:
    """The vertex a pinch grasp at `pick_xy` takes (the highest within `radius` in xy, else the
    nearest in xy) and its 4 grid neighbours on the same layer: `[K<=5]` int64, grasped first."""
    radius = max(template.spacing) if radius is None else radius
    d = np.linalg.norm(vertices[:, :2] - np.asarray(pick_xy)[None, :2], axis=1)
    near = np.flatnonzero(d <= radius)
    centre = int(near[np.argmax(vertices[near, 2])]) if near.size else int(np.argmin(d))
    layer, row, col = template.grid_coords[centre]
    out = [centre]
    for dr, dc in ((0, -1), (0, 1), (-1, 0), (1, 0)):
        r, c = row + dr, col + dc
        if 0 <= r < template.rows and 0 <= c < template.cols:
            out.append(int(template.index(r, c, layer)))
    return np.array(out, dtype=np.int64)


def _single(path: np.ndarray, grasp: np.ndarray, settle_s: float, release_at: int | None = None,
            frame_dt: float = FRAME_DT) -> GripperTrajectory:
    n = len(path)
    active = np.ones(n, dtype=bool)
    if release_at is not None:
        active[release_at:] = False
    return GripperTrajectory(path[None, None], active[None, None], grasp[None, None], frame_dt,
                             int(round(settle_s / frame_dt)))


def _duration(a: np.ndarray, b: np.ndarray, speed: float) -> float:
    return max(float(np.linalg.norm(b - a)) / speed, 0.1)


@dataclass(frozen=True)
class DragRanges:
    """One-time drag (tier 1): pick a uniform point on the cloth, lift, drag, release from the air.

    lift: height of the lift, max(U(lift_low, lift_high), top + clearance), m.
    distance: horizontal drag length U(distance_low, distance_high), m, in a uniform direction.
    """

    lift_low: float = 0.0
    lift_high: float = 0.15
    clearance: float = 0.03
    distance_low: float = 0.05
    distance_high: float = 0.30
    speed: float = 0.3
    settle_s: float = 1.5


def sample_drag(vertices: np.ndarray, template: ClothTemplate, rng: np.random.Generator,
                ranges: DragRanges = DragRanges()) -> tuple[GripperTrajectory, dict[str, Any]]:
    """One-time drag of one cloth; returns its programme and the drawn parameters."""
    pick = vertices[rng.integers(len(vertices)), :2] + rng.uniform(-0.5, 0.5, 2) * np.array(template.spacing)
    grasp = grasp_set(vertices, template, pick)
    start = vertices[grasp[0]].copy()
    lift = max(rng.uniform(ranges.lift_low, ranges.lift_high), vertices[:, 2].max() + ranges.clearance)
    angle = rng.uniform(0, 2 * np.pi)
    dist = rng.uniform(ranges.distance_low, ranges.distance_high)
    up = np.array([start[0], start[1], lift])
    end = up + dist * np.array([np.cos(angle), np.sin(angle), 0.0])
    path = smooth_path(np.stack([start, up, end]),
                       np.array([_duration(start, up, ranges.speed), _duration(up, end, ranges.speed)]), FRAME_DT)
    params = {"action": "drag", "grasp_vertex": int(grasp[0]), "pick_xy": pick.tolist(), "lift_m": float(lift),
              "angle_rad": float(angle), "distance_m": float(dist), "ranges": asdict(ranges)}
    return _single(path, grasp, ranges.settle_s), params


@dataclass(frozen=True)
class FoldRanges:
    """One fold (tier 2 is two of them): pick a uniform point, carry it along an arc onto another
    part of the cloth, lower it onto the cloth, release.

    reach: fraction of the way across the cloth (through its centre) the picked point travels, U.
    arc: peak height of the carrying arc above the start, U, m.
    """

    reach_low: float = 0.4
    reach_high: float = 1.0
    arc_low: float = 0.05
    arc_high: float = 0.12
    speed: float = 0.3
    settle_s: float = 1.0


def sample_fold(vertices: np.ndarray, template: ClothTemplate, rng: np.random.Generator,
                thickness: float = 0.005, ranges: FoldRanges = FoldRanges()) -> tuple[GripperTrajectory, dict[str, Any]]:
    """One fold of one cloth; returns its programme and the drawn parameters."""
    pick = vertices[rng.integers(len(vertices)), :2]
    grasp = grasp_set(vertices, template, pick)
    start = vertices[grasp[0]].copy()
    centre = vertices[:, :2].mean(axis=0)
    # Carry the point across the centre, with a random sideways offset of the fold line.
    across = 2.0 * (centre - start[:2])
    if np.linalg.norm(across) < 0.3 * template.longest_edge:
        angle = rng.uniform(0, 2 * np.pi)
        across = 0.6 * template.longest_edge * np.array([np.cos(angle), np.sin(angle)])
    reach = rng.uniform(ranges.reach_low, ranges.reach_high)
    side = rng.normal(0, 0.15) * np.array([-across[1], across[0]])
    goal_xy = start[:2] + reach * across + side
    top = vertices[:, 2].max()
    arc = rng.uniform(ranges.arc_low, ranges.arc_high)
    goal = np.array([goal_xy[0], goal_xy[1], top + 2 * thickness])
    mid = np.array([(start[0] + goal[0]) / 2, (start[1] + goal[1]) / 2, max(start[2], top) + arc])
    path = smooth_path(np.stack([start, mid, goal]),
                       np.array([_duration(start, mid, ranges.speed), _duration(mid, goal, ranges.speed)]), FRAME_DT)
    params = {"action": "fold", "grasp_vertex": int(grasp[0]), "goal_xy": goal_xy.tolist(), "reach": float(reach),
              "arc_m": float(arc), "ranges": asdict(ranges)}
    return _single(path, grasp, ranges.settle_s), params


@dataclass(frozen=True)
class DropRanges:
    """One-time drop (tier 3): grasp a uniform vertex of the flat cloth, lift it to a height, hold
    while it hangs, shift sideways, release; the cloth falls and crumples on the table.

    height: U(height_low, height_high), m; shift: horizontal move before release, |N(0, shift_sigma)| m.
    """

    height_low: float = 0.25
    height_high: float = 0.45
    speed: float = 0.6
    hold_s: float = 0.3
    shift_sigma: float = 0.05
    settle_s: float = 2.0


def sample_drop(vertices: np.ndarray, template: ClothTemplate, rng: np.random.Generator,
                ranges: DropRanges = DropRanges()) -> tuple[GripperTrajectory, dict[str, Any]]:
    """One-time drop of one cloth; returns its programme and the drawn parameters."""
    vertex = int(rng.integers(template.n_vertices))
    grasp = grasp_set(vertices, template, vertices[vertex, :2], radius=1e-9)
    start = vertices[grasp[0]].copy()
    height = rng.uniform(ranges.height_low, ranges.height_high)
    centre = vertices[:, :2].mean(axis=0)
    up = np.array([centre[0], centre[1], height])
    shift = rng.normal(0, ranges.shift_sigma, 2)
    last = up + np.array([shift[0], shift[1], 0.0])
    path = smooth_path(np.stack([start, up, up, last]),
                       np.array([_duration(start, up, ranges.speed), ranges.hold_s,
                                 _duration(up, last, ranges.speed)]), FRAME_DT)
    params = {"action": "drop", "grasp_vertex": int(grasp[0]), "height_m": float(height), "shift_m": shift.tolist(),
              "ranges": asdict(ranges)}
    return _single(path, grasp[:1], ranges.settle_s), params


@dataclass(frozen=True)
class FlingRanges:
    """Dual-arm grasp-hang-and-flip (FlingBot-style): grasp two points, lift and hang them apart at
    `hang_height`, swing forward by `forward` while descending, pull back by `backward` laying the
    cloth down, release just above the table. Heights and distances are for the 0.30 m template and
    scale with the cloth's longest edge. The swing is 0.6 m/s: faster swings lay the cloth down
    worse. At 1.2 m/s the flat template flipped through its four adjacent-corner pairs keeps full
    coverage in three and falls to 0.68 in the fourth, and the triangle flip of the diagonal pair
    from the flat cloth scores 0.31 similarity against 0.84 at 0.6 m/s (24 grasps taken from
    crumpled trials); the solver does not break at either speed."""

    hang_height: float = 0.40
    stretch: float = 0.9
    forward: float = 0.15
    backward: float = 0.30
    lay_height: float = 0.02
    lift_speed: float = 0.6
    swing_speed: float = 0.6
    hang_s: float = 0.3
    settle_s: float = 1.5


def fling(vertices: np.ndarray, template: ClothTemplate, pick_a: np.ndarray, pick_b: np.ndarray,
          ranges: FlingRanges = FlingRanges()) -> tuple[GripperTrajectory, dict[str, Any]]:
    """Dual-arm fling through two pick points (xy) of one cloth."""
    ga = grasp_set(vertices, template, pick_a)
    gb = grasp_set(vertices, template, pick_b)
    pa, pb = vertices[ga[0]].copy(), vertices[gb[0]].copy()
    rest = float(np.linalg.norm(template.vertices_rest[ga[0]] - template.vertices_rest[gb[0]]))
    centre = np.array([0.0, 0.0])
    axis = (pb - pa)[:2]
    axis = axis / max(np.linalg.norm(axis), 1e-9)
    normal = np.array([-axis[1], axis[0]])
    half = 0.5 * ranges.stretch * rest
    scale = template.longest_edge / 0.30
    hang = ranges.hang_height * scale
    ha = np.array([*(centre - half * axis), hang])
    hb = np.array([*(centre + half * axis), hang])
    fwd = np.array([*(normal * ranges.forward * scale), -0.5 * (hang - ranges.lay_height)])
    back = np.array([*(-normal * ranges.backward * scale), 0.0])
    lay = np.array([0.0, 0.0, ranges.lay_height - hang])
    paths = []
    for p, h in ((pa, ha), (pb, hb)):
        lift_s = max(_duration(pa, ha, ranges.lift_speed), _duration(pb, hb, ranges.lift_speed))
        swing_s = _duration(h, h + fwd, ranges.swing_speed)
        back_s = _duration(h + fwd, h + back + lay, ranges.swing_speed)
        wp = np.stack([p, h, h, h + fwd, h + back + lay])
        paths.append(smooth_path(wp, np.array([lift_s, ranges.hang_s, swing_s, back_s]), FRAME_DT))
    n = min(len(paths[0]), len(paths[1]))
    pos = np.stack([paths[0][:n], paths[1][:n]])
    k = max(len(ga), len(gb))
    verts = -np.ones((2, k), dtype=np.int64)
    verts[0, : len(ga)] = ga
    verts[1, : len(gb)] = gb
    traj = GripperTrajectory(pos[None], np.ones((1, 2, n), bool), verts[None], FRAME_DT,
                             int(round(ranges.settle_s / FRAME_DT)))
    params = {"action": "fling", "grasp_vertices": [int(ga[0]), int(gb[0])], "ranges": asdict(ranges)}
    return traj, params


@dataclass(frozen=True)
class PickPlaceRanges:
    """Single-arm pick-drag-place: lift the picked point by `lift`, carry it to the place point at
    `speed`, lower to `place_height` above the table, release."""

    lift: float = 0.05
    place_height: float = 0.01
    speed: float = 0.3
    settle_s: float = 1.0


def pick_place(vertices: np.ndarray, template: ClothTemplate, pick_xy: np.ndarray, place_xy: np.ndarray,
               ranges: PickPlaceRanges = PickPlaceRanges()) -> tuple[GripperTrajectory, dict[str, Any]]:
    """Single-arm pick-drag-place of one cloth from `pick_xy` to `place_xy`."""
    grasp = grasp_set(vertices, template, pick_xy)
    start = vertices[grasp[0]].copy()
    up = start + np.array([0.0, 0.0, ranges.lift])
    over = np.array([place_xy[0], place_xy[1], up[2]])
    down = np.array([place_xy[0], place_xy[1], ranges.place_height])
    path = smooth_path(np.stack([start, up, over, down]),
                       np.array([_duration(start, up, ranges.speed), _duration(up, over, ranges.speed),
                                 _duration(over, down, ranges.speed)]), FRAME_DT)
    params = {"action": "pick_place", "grasp_vertex": int(grasp[0]), "place_xy": list(map(float, place_xy)),
              "ranges": asdict(ranges)}
    return _single(path, grasp, ranges.settle_s), params


def sample_pick_place(vertices: np.ndarray, template: ClothTemplate, rng: np.random.Generator,
                      ranges: PickPlaceRanges = PickPlaceRanges()) -> tuple[GripperTrajectory, dict[str, Any]]:
    """A random pick-drag-place: a uniform vertex carried up to 0.2 m in a uniform direction."""
    pick = vertices[rng.integers(len(vertices)), :2]
    angle = rng.uniform(0, 2 * np.pi)
    place = pick + rng.uniform(0.05, 0.2) * np.array([np.cos(angle), np.sin(angle)])
    return pick_place(vertices, template, pick, place, ranges)
