"""Per-vertex visibility from the top (paper Eq. 7)."""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from trtm_bench.cloth.templates import ClothTemplate


@njit(parallel=True, cache=True)
def _visible(x, rest, radius, reach, out):
    n_b, n_v = x.shape[0], x.shape[1]
    r2 = radius * radius
    reach2 = reach * reach
    for b in prange(n_b):
        for v in range(n_v):
            top = v
            top_z = x[b, v, 2]
            for k in range(n_v):
                dx = x[b, k, 0] - x[b, v, 0]
                dy = x[b, k, 1] - x[b, v, 1]
                if dx * dx + dy * dy <= r2 and x[b, k, 2] > top_z:
                    top = k
                    top_z = x[b, k, 2]
            ex = rest[top, 0] - rest[v, 0]
            ey = rest[top, 1] - rest[v, 1]
            ez = rest[top, 2] - rest[v, 2]
            out[b, v] = ex * ex + ey * ey + ez * ez <= reach2


def visibility(vertices: np.ndarray, template: ClothTemplate, radius_edges: float = 1.0,
               reach_edges: float = 2.0) -> np.ndarray:
    """Whether each vertex is on the top layer where it lies: `[B, V]` or `[V]` bool.

    Eq. 7 as the authors implement it: the vertices whose xy lies within `radius_edges` edge lengths
    of v form a vertical cylinder; v is visible if the highest of them lies within `reach_edges`
    edge lengths of v on the flat template (so v belongs to the top layer there).

    Shapes: vertices `[B, V, 3]` or `[V, 3]` (metres).
    """
    single = vertices.ndim == 2
    x = np.ascontiguousarray(vertices[None] if single else vertices, dtype=np.float64)
    edge = min(template.spacing)
    out = np.zeros(x.shape[:2], dtype=np.bool_)
    _visible(x, np.ascontiguousarray(template.vertices_rest), radius_edges * edge, reach_edges * edge + 1e-9, out)
    return out[0] if single else out
