"""Mesh groups: the template grid clustered into overlapping blocks (paper Sec. III-C).

The authors' layout (their released code) for the 21 x 21 template: 25 groups, 5 x 5 blocks of
vertices with stride 4, so neighbouring blocks share a row or a column and the blocks cover every
vertex. Group index is `row * 5 + col` (row along the template's y, col along x, as the vertex
order); corners 0, 4, 20, 24, centre 12, edge midpoints 2, 10, 14, 22. A group's position is its
members' mean, and it is visible when at least 15 of its 25 members are. A group's tip is the member
where it meets the cloth's rim (`group_tips`: the corner of a corner group).
"""

from __future__ import annotations

import numpy as np

from trtm_bench.cloth.templates import ClothTemplate

GROUPS_PER_SIDE = 5
BLOCK = 5
STRIDE = 4
MIN_VISIBLE = 15
CORNERS = (0, 4, 20, 24)
CENTRE = 12
EDGE_MIDPOINTS = (2, 10, 14, 22)
# Pairs of the authors' level 0 per target (used to check our simulated lists against theirs).
ADJACENT_CORNERS = ((0, 4), (4, 24), (20, 24), (0, 20))
DIAGONAL_CORNERS = ((0, 24), (4, 20))
OPPOSITE_MIDPOINTS = ((10, 14), (2, 22))


def group_members(template: ClothTemplate, per_side: int = GROUPS_PER_SIDE, block: int = BLOCK,
                  stride: int = STRIDE) -> np.ndarray:
    """Vertex indices of every group on the template's top layer: `[G, block * block]` int64.

    Block starts are spread evenly so the last block ends on the grid's last row / column; with the
    21 x 21 template and the defaults they are 0, 4, 8, 12, 16 (the authors' stride 4).
    """
    if template.rows < block or template.cols < block:
        raise ValueError(f"template {template.name}: a {block}x{block} block needs at least {block} rows and cols, "
                         f"got {template.rows}x{template.cols}")
    top = template.layers - 1

    def starts(n: int) -> np.ndarray:
        """First row (or column) of each block along a side of `n` vertices: `[per_side]` int64."""
        if (n - block) == stride * (per_side - 1):
            return np.arange(per_side) * stride
        return np.round(np.linspace(0, n - block, per_side)).astype(np.int64)

    out = []
    for r0 in starts(template.rows):
        for c0 in starts(template.cols):
            rr, cc = np.meshgrid(np.arange(r0, r0 + block), np.arange(c0, c0 + block), indexing="ij")
            out.append(template.index(rr.ravel(), cc.ravel(), top))
    return np.asarray(out, dtype=np.int64)


def group_positions(vertices: np.ndarray, members: np.ndarray) -> np.ndarray:
    """Mean position of every group's members.

    Shapes: vertices `[B, V, 3]` or `[V, 3]` (m) -> `[B, G, 3]` or `[G, 3]`.
    """
    return np.asarray(vertices)[..., members, :].mean(axis=-2)


def group_visible_counts(visible: np.ndarray, members: np.ndarray) -> np.ndarray:
    """How many members of every group are visible: `[B, V]` or `[V]` bool -> `[B, G]` or `[G]` int."""
    return np.asarray(visible, dtype=bool)[..., members].sum(axis=-1)


def group_visibility(visible: np.ndarray, members: np.ndarray, min_visible: int = MIN_VISIBLE) -> np.ndarray:
    """Whether every group is visible (at least `min_visible` members are): `[B, G]` or `[G]` bool."""
    return group_visible_counts(visible, members) >= min_visible


def group_tips(template: ClothTemplate, members: np.ndarray) -> np.ndarray:
    """Every group's tip: the member nearest (rest xy) the point where the ray from the template's
    centre through the group's rest centroid leaves the template's rest rectangle; the corner vertex
    of a corner group, the middle of the outer row of an edge group, the member nearest the centre
    for a group centred there. `[G, M]` members -> `[G]` int64 vertex indices.
    """
    rest = np.asarray(template.vertices_rest, dtype=np.float64)[:, :2]
    lo, hi = rest.min(axis=0), rest.max(axis=0)
    centre, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    out = []
    for m in np.asarray(members):
        u = rest[m].mean(axis=0) - centre
        if np.linalg.norm(u) < 1e-9:
            point = centre
        else:
            # The ray leaves the rectangle where its first coordinate reaches the half side.
            t = np.min([half[d] / abs(u[d]) for d in range(2) if abs(u[d]) > 1e-12])
            point = centre + t * u
        out.append(int(m[np.argmin(np.linalg.norm(rest[m] - point, axis=1))]))
    return np.asarray(out, dtype=np.int64)
