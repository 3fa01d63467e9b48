"""Checks that a simulated cloth is physically sound, shared by every engine and the tests."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from trtm_bench.cloth.templates import ClothTemplate


@njit(cache=True)
def _count_crossings(x, faces, edges, ident):
    n = 0
    for e in range(edges.shape[0]):
        p = edges[e, 0]; q = edges[e, 1]
        pi = ident[p]; qi = ident[q]
        emin0 = min(x[p, 0], x[q, 0]); emax0 = max(x[p, 0], x[q, 0])
        emin1 = min(x[p, 1], x[q, 1]); emax1 = max(x[p, 1], x[q, 1])
        emin2 = min(x[p, 2], x[q, 2]); emax2 = max(x[p, 2], x[q, 2])
        d0 = x[q, 0] - x[p, 0]; d1 = x[q, 1] - x[p, 1]; d2 = x[q, 2] - x[p, 2]
        for t in range(faces.shape[0]):
            a = ident[faces[t, 0]]; b = ident[faces[t, 1]]; c = ident[faces[t, 2]]
            if a == pi or a == qi or b == pi or b == qi or c == pi or c == qi:
                continue
            a = faces[t, 0]; b = faces[t, 1]; c = faces[t, 2]
            if max(x[a, 0], x[b, 0], x[c, 0]) < emin0 or min(x[a, 0], x[b, 0], x[c, 0]) > emax0:
                continue
            if max(x[a, 1], x[b, 1], x[c, 1]) < emin1 or min(x[a, 1], x[b, 1], x[c, 1]) > emax1:
                continue
            if max(x[a, 2], x[b, 2], x[c, 2]) < emin2 or min(x[a, 2], x[b, 2], x[c, 2]) > emax2:
                continue
            # Moller-Trumbore: does segment p->q pierce triangle abc?
            e10 = x[b, 0] - x[a, 0]; e11 = x[b, 1] - x[a, 1]; e12 = x[b, 2] - x[a, 2]
            e20 = x[c, 0] - x[a, 0]; e21 = x[c, 1] - x[a, 1]; e22 = x[c, 2] - x[a, 2]
            h0 = d1 * e22 - d2 * e21; h1 = d2 * e20 - d0 * e22; h2 = d0 * e21 - d1 * e20
            det = e10 * h0 + e11 * h1 + e12 * h2
            if abs(det) < 1e-18:
                continue
            inv = 1.0 / det
            s0 = x[p, 0] - x[a, 0]; s1 = x[p, 1] - x[a, 1]; s2 = x[p, 2] - x[a, 2]
            u = inv * (s0 * h0 + s1 * h1 + s2 * h2)
            if u < 0.0 or u > 1.0:
                continue
            q0 = s1 * e12 - s2 * e11; q1 = s2 * e10 - s0 * e12; q2 = s0 * e11 - s1 * e10
            v = inv * (d0 * q0 + d1 * q1 + d2 * q2)
            if v < 0.0 or u + v > 1.0:
                continue
            tt = inv * (e20 * q0 + e21 * q1 + e22 * q2)
            if 0.0 <= tt <= 1.0:
                n += 1
    return n


def count_crossings(vertices: np.ndarray, faces: np.ndarray, edges: np.ndarray | None = None,
                    stitches: np.ndarray | None = None) -> int:
    """Number of (edge, triangle) pairs, sharing no vertex, where the edge pierces the triangle.

    A sound cloth has none: every crossing is one layer passing through another. The same function
    counts the final meshes of every engine in the benchmark. Vertices sewn together (`stitches`,
    pairs `[S, 2]`) are one point of the garment, so an edge and a triangle meeting at a seam share it.

    Shapes: vertices `[V, 3]`, faces `[F, 3]`, edges `[E, 2]` (default: the triangles' sides).
    """
    ident = np.arange(len(vertices), dtype=np.int64)
    if stitches is not None and len(stitches):
        st = np.asarray(stitches, dtype=np.int64)
        ident[st[:, 1]] = st[:, 0]
    faces = np.ascontiguousarray(faces, dtype=np.int64)
    if edges is None:
        e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
        edges = np.unique(np.sort(e, axis=1), axis=0)
    return int(_count_crossings(np.ascontiguousarray(vertices, dtype=np.float64), faces,
                                np.ascontiguousarray(edges, dtype=np.int64), ident))


def edge_strain(vertices: np.ndarray, template: ClothTemplate) -> np.ndarray:
    """Relative length change of every structural edge: `[..., E]` (0 at rest)."""
    e = template.structural_edges
    rest = np.linalg.norm(template.vertices_rest[e[:, 1]] - template.vertices_rest[e[:, 0]], axis=-1)
    length = np.linalg.norm(vertices[..., e[:, 1], :] - vertices[..., e[:, 0], :], axis=-1)
    return length / rest - 1.0


def min_separation(vertices: np.ndarray, template: ClothTemplate, rings: int = 2) -> float:
    """Smallest distance between two vertices more than `rings` grid steps apart (or on different
    layers and not sewn next to each other), in metres."""
    from scipy.spatial import cKDTree

    coords = template.grid_coords
    seam = np.zeros(template.n_vertices, dtype=bool)
    seam[template.stitches.ravel()] = True
    best = math.inf
    for i, j in cKDTree(vertices).query_pairs(4 * max(template.spacing), output_type="ndarray"):
        cheb = max(abs(coords[i, 1] - coords[j, 1]), abs(coords[i, 2] - coords[j, 2]))
        if coords[i, 0] == coords[j, 0] and cheb <= rings:
            continue
        # Across a seam, a sewn pair (cheb 0) and its neighbours sit a layer gap apart by design.
        if coords[i, 0] != coords[j, 0] and seam[i] and seam[j] and cheb <= 1:
            continue
        best = min(best, float(np.linalg.norm(vertices[i] - vertices[j])))
    return best
