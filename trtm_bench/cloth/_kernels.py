"""Compiled CPU kernels of the batched cloth solver (numba, one cloth per thread).

The solver is XPBD with small steps: each frame is split into `substeps`, each substep predicts
positions, projects every constraint once (Gauss-Seidel in a fixed colour order) and derives
velocities from the positions. The colour order (constraints that share no vertex are solved
together) is the same one the torch path solves by grid slicing, so the two paths compute the same
thing. See `simulator.py` for why XPBD.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

# Status codes per cloth.
STATUS_OK = 0
STATUS_NONFINITE = 1
STATUS_EXPLODED = 2


@njit(inline="always", error_model="numpy")
def _move_pair(x, inv_w, i, j, s, dx0, dx1, dx2):
    # Move i along +d and j along -d, each by its inverse mass times s.
    wi = inv_w[i] * s
    wj = inv_w[j] * s
    x[i, 0] += wi * dx0
    x[i, 1] += wi * dx1
    x[i, 2] += wi * dx2
    x[j, 0] -= wj * dx0
    x[j, 1] -= wj * dx1
    x[j, 2] -= wj * dx2


@njit(inline="always", error_model="numpy")
def _project_distance(x, inv_w, i, j, rest, alpha_t):
    dx0 = x[i, 0] - x[j, 0]
    dx1 = x[i, 1] - x[j, 1]
    dx2 = x[i, 2] - x[j, 2]
    length = math.sqrt(dx0 * dx0 + dx1 * dx1 + dx2 * dx2)
    wsum = inv_w[i] + inv_w[j]
    if length < 1e-12 or wsum == 0.0:
        return
    lam = -(length - rest) / (wsum + alpha_t)
    s = lam / length
    _move_pair(x, inv_w, i, j, s, dx0, dx1, dx2)


@njit(inline="always", error_model="numpy")
def _project_bend(x, inv_w, a, b, c, alpha_t):
    # Vector constraint C = x_a - 2 x_b + x_c (zero on a flat, evenly spaced rest grid).
    denom = inv_w[a] + 4.0 * inv_w[b] + inv_w[c] + alpha_t
    if denom == 0.0:
        return
    for k in range(3):
        lam = -(x[a, k] - 2.0 * x[b, k] + x[c, k]) / denom
        x[a, k] += inv_w[a] * lam
        x[b, k] -= 2.0 * inv_w[b] * lam
        x[c, k] += inv_w[c] * lam


@njit(inline="always", error_model="numpy")
def _project_min_distance(x, inv_w, i, j, dmin):
    # Unilateral: two vertices two grid steps apart may not come closer than the cloth thickness,
    # which is what stops the cloth folding over itself within one ring (too close for contacts).
    dx0 = x[i, 0] - x[j, 0]
    dx1 = x[i, 1] - x[j, 1]
    dx2 = x[i, 2] - x[j, 2]
    l2 = dx0 * dx0 + dx1 * dx1 + dx2 * dx2
    if l2 >= dmin * dmin:
        return
    length = math.sqrt(l2)
    wsum = inv_w[i] + inv_w[j]
    if length < 1e-12 or wsum == 0.0:
        return
    s = (dmin - length) / (wsum * length)
    _move_pair(x, inv_w, i, j, s, dx0, dx1, dx2)


@njit(inline="always", error_model="numpy")
def _closest_on_triangle(p0, p1, p2, a0, a1, a2, b0, b1, b2, c0, c1, c2):
    """Barycentric weights (u, v, w) of the point of triangle abc closest to p, and 1 if that
    point lies inside the face (not on an edge or corner)."""
    ab0 = b0 - a0; ab1 = b1 - a1; ab2 = b2 - a2
    ac0 = c0 - a0; ac1 = c1 - a1; ac2 = c2 - a2
    ap0 = p0 - a0; ap1 = p1 - a1; ap2 = p2 - a2
    d1 = ab0 * ap0 + ab1 * ap1 + ab2 * ap2
    d2 = ac0 * ap0 + ac1 * ap1 + ac2 * ap2
    if d1 <= 0.0 and d2 <= 0.0:
        return 1.0, 0.0, 0.0, 0
    bp0 = p0 - b0; bp1 = p1 - b1; bp2 = p2 - b2
    d3 = ab0 * bp0 + ab1 * bp1 + ab2 * bp2
    d4 = ac0 * bp0 + ac1 * bp1 + ac2 * bp2
    if d3 >= 0.0 and d4 <= d3:
        return 0.0, 1.0, 0.0, 0
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        t = d1 / (d1 - d3)
        return 1.0 - t, t, 0.0, 0
    cp0 = p0 - c0; cp1 = p1 - c1; cp2 = p2 - c2
    d5 = ab0 * cp0 + ab1 * cp1 + ab2 * cp2
    d6 = ac0 * cp0 + ac1 * cp1 + ac2 * cp2
    if d6 >= 0.0 and d5 <= d6:
        return 0.0, 0.0, 1.0, 0
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        t = d2 / (d2 - d6)
        return 1.0 - t, 0.0, t, 0
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
        t = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        return 0.0, 1.0 - t, t, 0
    denom = 1.0 / (va + vb + vc)
    v = vb * denom
    w = vc * denom
    return 1.0 - v - w, v, w, 1


@njit(inline="always", error_model="numpy")
def _tri_normal(x, ia, ib, ic):
    e10 = x[ib, 0] - x[ia, 0]; e11 = x[ib, 1] - x[ia, 1]; e12 = x[ib, 2] - x[ia, 2]
    e20 = x[ic, 0] - x[ia, 0]; e21 = x[ic, 1] - x[ia, 1]; e22 = x[ic, 2] - x[ia, 2]
    n0 = e11 * e22 - e12 * e21
    n1 = e12 * e20 - e10 * e22
    n2 = e10 * e21 - e11 * e20
    ln = math.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
    if ln < 1e-20:
        return 0.0, 0.0, 0.0
    return n0 / ln, n1 / ln, n2 / ln


@njit(inline="always", error_model="numpy")
def _cell_key(ix, iy, iz, mask):
    h = (ix * 73856093) ^ (iy * 19349663) ^ (iz * 83492791)
    return h & mask


@njit(inline="always", error_model="numpy")
def _add_triangles_of(x, faces, vert_tris, excluded, i, j, li, ri, ci, g_layer, g_row, g_col, radius_vt,
                      cand_v, cand_t, cand_side, cand_dist, stamp, n_cand):
    """Test the triangles around vertex j against vertex i; append those within radius_vt."""
    max_cand = cand_v.shape[0]
    for s in range(vert_tris.shape[1]):
        t = vert_tris[j, s]
        if t < 0 or stamp[t] == i:
            continue
        stamp[t] = i
        ia = faces[t, 0]; ib = faces[t, 1]; ic = faces[t, 2]
        if ia == i or ib == i or ic == i:
            continue
        # A triangle inside the vertex's 1-ring on its layer is held in place by the springs (it lies
        # ~0.7 edge or more from the vertex at rest); across a seam, the sewn partner's 1-ring likewise.
        far = 0
        for iv in (ia, ib, ic):
            dr = abs(g_row[iv] - ri)
            dc = abs(g_col[iv] - ci)
            cheb = dr if dr > dc else dc
            if g_layer[iv] == li or (excluded[i] and excluded[iv]):
                if cheb > 1:
                    far = 1
            else:
                far = 1
        if far == 0:
            continue
        u, v, w, inside = _closest_on_triangle(
            x[i, 0], x[i, 1], x[i, 2], x[ia, 0], x[ia, 1], x[ia, 2],
            x[ib, 0], x[ib, 1], x[ib, 2], x[ic, 0], x[ic, 1], x[ic, 2])
        q0 = u * x[ia, 0] + v * x[ib, 0] + w * x[ic, 0]
        q1 = u * x[ia, 1] + v * x[ib, 1] + w * x[ic, 1]
        q2 = u * x[ia, 2] + v * x[ib, 2] + w * x[ic, 2]
        e0 = x[i, 0] - q0; e1 = x[i, 1] - q1; e2 = x[i, 2] - q2
        d2 = e0 * e0 + e1 * e1 + e2 * e2
        if d2 > radius_vt * radius_vt:
            continue
        n0, n1, n2 = _tri_normal(x, ia, ib, ic)
        if n_cand < max_cand:
            cand_v[n_cand] = i
            cand_t[n_cand] = t
            cand_side[n_cand] = 1.0 if (e0 * n0 + e1 * n1 + e2 * n2) >= 0.0 else -1.0
            cand_dist[n_cand] = math.sqrt(d2)
            n_cand += 1
    return n_cand


@njit(error_model="numpy")
def _build_candidates(x, vel, faces, vert_tris, excluded, radius_vt, thickness, frame_dt, edge_max,
                      n_grid, rows, cols, g_layer, g_row, g_col, cand_v, cand_t, cand_side, cand_dist, stamp,
                      bucket_start, bucket_items, cells, fill):
    """Vertex-triangle pairs closer than `radius_vt`.

    A triangle near vertex i has a vertex within radius_vt + 0.75 edge of it (its nearest one).
    Vertices two or more grid rings away (or on another layer) are found through a spatial hash of
    that radius; the 16 ring-2 neighbours, which are always near, are visited by index with the
    wider radius radius_vt + edge_max so that triangles reaching into the 1-ring are not missed.
    Returns the number of candidates written (side: +1 if the vertex lies on the normal side).
    """
    n_v = x.shape[0]
    radius_vv = radius_vt + 0.75 * edge_max
    cs = radius_vv
    mask = bucket_start.shape[0] - 2
    # Counting sort of vertices into hash buckets.
    for k in range(bucket_start.shape[0]):
        bucket_start[k] = 0
    for i in range(n_v):
        ix = int(math.floor(x[i, 0] / cs)); iy = int(math.floor(x[i, 1] / cs)); iz = int(math.floor(x[i, 2] / cs))
        key = _cell_key(ix, iy, iz, mask)
        cells[i] = key
        bucket_start[key + 1] += 1
    for k in range(1, bucket_start.shape[0]):
        bucket_start[k] += bucket_start[k - 1]
    fill[:] = bucket_start
    for i in range(n_v):
        key = cells[i]
        bucket_items[fill[key]] = i
        fill[key] += 1
    for t in range(stamp.shape[0]):
        stamp[t] = -1
    n_cand = 0
    r2 = radius_vv * radius_vv
    for i in range(n_v):
        li = g_layer[i]
        ri = g_row[i]
        ci = g_col[i]
        # Ring 2 on the same layer, by index.
        for dr in range(-2, 3):
            for dc in range(-2, 3):
                if max(abs(dr), abs(dc)) != 2:
                    continue
                r = ri + dr; c = ci + dc
                if r < 0 or r >= rows or c < 0 or c >= cols:
                    continue
                j = li * n_grid + r * cols + c
                d0 = x[i, 0] - x[j, 0]; d1 = x[i, 1] - x[j, 1]; d2 = x[i, 2] - x[j, 2]
                # Neighbours two rings apart approach only as fast as the cloth folds between them:
                # their skin follows their relative speed, not the fastest vertex's.
                rv = math.sqrt((vel[i, 0] - vel[j, 0]) ** 2 + (vel[i, 1] - vel[j, 1]) ** 2 + (vel[i, 2] - vel[j, 2]) ** 2)
                r_pair = min(radius_vt, thickness + 1e-3 + 8.0 * rv * frame_dt)
                if d0 * d0 + d1 * d1 + d2 * d2 <= (r_pair + edge_max) ** 2:
                    n_cand = _add_triangles_of(x, faces, vert_tris, excluded, i, j, li, ri, ci, g_layer, g_row, g_col,
                                               r_pair, cand_v, cand_t, cand_side, cand_dist, stamp, n_cand)
        # Everything else, through the hash: the 3x3x3 block of cells of side r around x_i.
        bx = int(math.floor(x[i, 0] / cs)) - 1; by = int(math.floor(x[i, 1] / cs)) - 1
        bz = int(math.floor(x[i, 2] / cs)) - 1
        for ox in range(3):
            for oy in range(3):
                for oz in range(3):
                    key = _cell_key(bx + ox, by + oy, bz + oz, mask)
                    for q in range(bucket_start[key], bucket_start[key + 1]):
                        j = bucket_items[q]
                        d0 = x[i, 0] - x[j, 0]; d1 = x[i, 1] - x[j, 1]; d2 = x[i, 2] - x[j, 2]
                        if d0 * d0 + d1 * d1 + d2 * d2 > r2:
                            continue
                        if g_layer[j] == li and abs(g_row[j] - ri) <= 2 and abs(g_col[j] - ci) <= 2:
                            continue
                        n_cand = _add_triangles_of(x, faces, vert_tris, excluded, i, j, li, ri, ci, g_layer, g_row, g_col,
                                                   radius_vt, cand_v, cand_t, cand_side, cand_dist, stamp, n_cand)
    return n_cand


@njit(inline="always", error_model="numpy")
def _resolve_contact(x, xprev, inv_w, faces, i, t, side, thickness, mu):
    ia = faces[t, 0]; ib = faces[t, 1]; ic = faces[t, 2]
    u, v, w, inside = _closest_on_triangle(
        x[i, 0], x[i, 1], x[i, 2], x[ia, 0], x[ia, 1], x[ia, 2],
        x[ib, 0], x[ib, 1], x[ib, 2], x[ic, 0], x[ic, 1], x[ic, 2])
    q0 = u * x[ia, 0] + v * x[ib, 0] + w * x[ic, 0]
    q1 = u * x[ia, 1] + v * x[ib, 1] + w * x[ic, 1]
    q2 = u * x[ia, 2] + v * x[ib, 2] + w * x[ic, 2]
    e0 = x[i, 0] - q0; e1 = x[i, 1] - q1; e2 = x[i, 2] - q2
    if inside == 1:
        # Face region: keep the vertex on the side it was on, one thickness away from the plane.
        n0, n1, n2 = _tri_normal(x, ia, ib, ic)
        n0 *= side; n1 *= side; n2 *= side
        dist = e0 * n0 + e1 * n1 + e2 * n2
    else:
        dist = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
        if dist < 1e-12:
            return
        n0 = e0 / dist; n1 = e1 / dist; n2 = e2 / dist
    pen = thickness - dist
    if pen <= 0.0:
        return
    wi = inv_w[i]; wa = inv_w[ia] * u; wb = inv_w[ib] * v; wc = inv_w[ic] * w
    denom = wi + wa * u + wb * v + wc * w
    if denom == 0.0:
        return
    lam = pen / denom
    # Relative tangential motion over this substep, for Coulomb friction.
    r0 = (x[i, 0] - xprev[i, 0]) - (u * (x[ia, 0] - xprev[ia, 0]) + v * (x[ib, 0] - xprev[ib, 0]) + w * (x[ic, 0] - xprev[ic, 0]))
    r1 = (x[i, 1] - xprev[i, 1]) - (u * (x[ia, 1] - xprev[ia, 1]) + v * (x[ib, 1] - xprev[ib, 1]) + w * (x[ic, 1] - xprev[ic, 1]))
    r2 = (x[i, 2] - xprev[i, 2]) - (u * (x[ia, 2] - xprev[ia, 2]) + v * (x[ib, 2] - xprev[ib, 2]) + w * (x[ic, 2] - xprev[ic, 2]))
    rn = r0 * n0 + r1 * n1 + r2 * n2
    t0 = r0 - rn * n0; t1 = r1 - rn * n1; t2 = r2 - rn * n2
    tl = math.sqrt(t0 * t0 + t1 * t1 + t2 * t2)
    f = 0.0
    if tl > 1e-12:
        f = 1.0 if tl < mu * pen else mu * pen / tl
    fl = f / denom
    d0 = lam * n0 - fl * t0; d1 = lam * n1 - fl * t1; d2 = lam * n2 - fl * t2
    x[i, 0] += wi * d0; x[i, 1] += wi * d1; x[i, 2] += wi * d2
    x[ia, 0] -= wa * d0; x[ia, 1] -= wa * d1; x[ia, 2] -= wa * d2
    x[ib, 0] -= wb * d0; x[ib, 1] -= wb * d1; x[ib, 2] -= wb * d2
    x[ic, 0] -= wc * d0; x[ic, 1] -= wc * d1; x[ic, 2] -= wc * d2


@njit(error_model="numpy")
def _vertex_normals(x, normals, layers, rows, cols):
    n_grid = rows * cols
    for l in range(layers):
        for r in range(rows):
            r0 = max(r - 1, 0); r1 = min(r + 1, rows - 1)
            for c in range(cols):
                c0 = max(c - 1, 0); c1 = min(c + 1, cols - 1)
                i = l * n_grid + r * cols + c
                a = l * n_grid + r * cols + c1; b = l * n_grid + r * cols + c0
                p = l * n_grid + r1 * cols + c; q = l * n_grid + r0 * cols + c
                ux = x[a, 0] - x[b, 0]; uy = x[a, 1] - x[b, 1]; uz = x[a, 2] - x[b, 2]
                vx = x[p, 0] - x[q, 0]; vy = x[p, 1] - x[q, 1]; vz = x[p, 2] - x[q, 2]
                nx = uy * vz - uz * vy; ny = uz * vx - ux * vz; nz = ux * vy - uy * vx
                ln = math.sqrt(nx * nx + ny * ny + nz * nz)
                if ln > 1e-20:
                    normals[i, 0] = nx / ln; normals[i, 1] = ny / ln; normals[i, 2] = nz / ln
                else:
                    normals[i, 0] = 0.0; normals[i, 1] = 0.0; normals[i, 2] = 1.0


@njit(error_model="numpy")
def _solve_constraints(x, inv_w, layers, rows, cols, dx, dy, dd,
                       a_stretch, a_shear, a_bend_w, a_bend_f, stitches, a_stitch, gap, fold_gap):
    n_grid = rows * cols
    for l in range(layers):
        base = l * n_grid
        # Structural springs along rows, then along columns (two colours each).
        for colour in range(2):
            for r in range(rows):
                for c in range(colour, cols - 1, 2):
                    i = base + r * cols + c
                    _project_distance(x, inv_w, i, i + 1, dx, a_stretch)
        for colour in range(2):
            for r in range(colour, rows - 1, 2):
                for c in range(cols):
                    i = base + r * cols + c
                    _project_distance(x, inv_w, i, i + cols, dy, a_stretch)
        # Shear springs, both diagonals (two colours each, by row parity).
        for colour in range(2):
            for r in range(colour, rows - 1, 2):
                for c in range(cols - 1):
                    i = base + r * cols + c
                    _project_distance(x, inv_w, i, i + cols + 1, dd, a_shear)
        for colour in range(2):
            for r in range(colour, rows - 1, 2):
                for c in range(cols - 1):
                    i = base + r * cols + c
                    _project_distance(x, inv_w, i + 1, i + cols, dd, a_shear)
        # Bending stencils along rows and columns (three colours each).
        for colour in range(3):
            for r in range(rows):
                for c in range(1 + colour, cols - 1, 3):
                    i = base + r * cols + c
                    _project_bend(x, inv_w, i - 1, i, i + 1, a_bend_w)
        for colour in range(3):
            for r in range(1 + colour, rows - 1, 3):
                for c in range(cols):
                    i = base + r * cols + c
                    _project_bend(x, inv_w, i - cols, i, i + cols, a_bend_f)
        # Skip-one pairs keep a thickness apart (four colours each: pairs c, c+2 with c mod 4 fixed).
        if fold_gap > 0.0:
            for colour in range(4):
                for r in range(rows):
                    for c in range(colour, cols - 2, 4):
                        i = base + r * cols + c
                        _project_min_distance(x, inv_w, i, i + 2, fold_gap)
            for colour in range(4):
                for r in range(colour, rows - 2, 4):
                    for c in range(cols):
                        i = base + r * cols + c
                        _project_min_distance(x, inv_w, i, i + 2 * cols, fold_gap)
    for s in range(stitches.shape[0]):
        _project_distance(x, inv_w, stitches[s, 0], stitches[s, 1], gap, a_stitch)


@njit(error_model="numpy")
def _smooth_velocities(vel, tmp, inv_w, layers, rows, cols, zeta):
    # Internal (material) damping: pull each vertex's velocity towards the mean of its grid
    # neighbours. Uniform motion is untouched, so falling and sliding are not slowed; deformation
    # modes (flapping loops, ridge jitter) decay at about `zeta` per frame.
    n_grid = rows * cols
    for l in range(layers):
        for r in range(rows):
            for c in range(cols):
                i = l * n_grid + r * cols + c
                n = 0
                s0 = 0.0; s1 = 0.0; s2 = 0.0
                if c > 0:
                    s0 += vel[i - 1, 0]; s1 += vel[i - 1, 1]; s2 += vel[i - 1, 2]; n += 1
                if c < cols - 1:
                    s0 += vel[i + 1, 0]; s1 += vel[i + 1, 1]; s2 += vel[i + 1, 2]; n += 1
                if r > 0:
                    s0 += vel[i - cols, 0]; s1 += vel[i - cols, 1]; s2 += vel[i - cols, 2]; n += 1
                if r < rows - 1:
                    s0 += vel[i + cols, 0]; s1 += vel[i + cols, 1]; s2 += vel[i + cols, 2]; n += 1
                if inv_w[i] > 0.0:
                    tmp[i, 0] = vel[i, 0] + zeta * (s0 / n - vel[i, 0])
                    tmp[i, 1] = vel[i, 1] + zeta * (s1 / n - vel[i, 1])
                    tmp[i, 2] = vel[i, 2] + zeta * (s2 / n - vel[i, 2])
                else:
                    tmp[i, 0] = vel[i, 0]; tmp[i, 1] = vel[i, 1]; tmp[i, 2] = vel[i, 2]
    vel[:, :] = tmp


@njit(inline="always", error_model="numpy")
def _long_range_attach(x, inv_w, limit, anchor, n_grid):
    # Long-range attachments (Kim et al. 2012): no vertex of the held layer may be farther from
    # the held vertex than along the flat cloth (`limit`, the rest distances from the anchor, set at
    # the grasp), which stops the stretch of a hanging cloth that a single Gauss-Seidel sweep
    # cannot propagate through 20 springs.
    layer = anchor // n_grid
    for i in range(layer * n_grid, (layer + 1) * n_grid):
        if inv_w[i] == 0.0:
            continue
        d0 = x[i, 0] - x[anchor, 0]; d1 = x[i, 1] - x[anchor, 1]; d2 = x[i, 2] - x[anchor, 2]
        l2 = d0 * d0 + d1 * d1 + d2 * d2
        lim = limit[i]
        if l2 > lim * lim and l2 > 0.0:
            length = math.sqrt(l2)
            s = (lim - length) / length
            x[i, 0] += s * d0; x[i, 1] += s * d1; x[i, 2] += s * d2


@njit(parallel=True, cache=True, error_model="numpy")
def run_batch(x_all, v_all, inv_mass, rest, layers, rows, cols, dx, dy,
              faces, vert_tris, stitches, seam_vertex,
              grip_pos, grip_active, grip_verts, prog_len, settle_frames,
              frame_dt, substeps, k_stretch, k_shear, k_bend_w, k_bend_f, k_stitch, gap,
              damping, internal_damping, drag_factor, gravity, thickness, margin, friction, self_friction,
              table_z, self_collision, settle_dist, settle_window, strain_limit,
              out_frames, out_status, out_contacts, out_builds):
    """Simulate every cloth of the batch through its gripper programme, in place.

    Shapes: x_all, v_all `[B, V, 3]`; grip_pos `[B, G, T, 3]`; grip_active `[B, G, T]`;
    grip_verts `[B, G, K]`; out_frames, out_status, out_contacts, out_builds `[B]` (out_builds: how
    often the self-collision candidate list was rebuilt).
    """
    n_batch = x_all.shape[0]
    n_v = x_all.shape[1]
    n_g = grip_pos.shape[1]
    n_k = grip_verts.shape[2]
    h = frame_dt / substeps
    h2 = h * h
    a_stretch = 1.0 / (k_stretch * h2)
    a_shear = 1.0 / (k_shear * h2)
    a_bend_w = 1.0 / (k_bend_w * h2) if k_bend_w > 0 else 1e30
    a_bend_f = 1.0 / (k_bend_f * h2) if k_bend_f > 0 else 1e30
    a_stitch = 1.0 / (k_stitch * h2)
    dd = math.sqrt(dx * dx + dy * dy)
    # Longest triangle side to allow for when looking for triangles through a ring-2 vertex:
    # the rest diagonal plus the few percent a cloth stretches.
    edge_max = 1.1 * dd
    n_grid = rows * cols
    floor_z = table_z + 0.5 * thickness
    max_cand = 64 * n_v
    n_buckets = 1
    while n_buckets < 4 * n_v:
        n_buckets *= 2
    # Grid coordinates of every vertex, so the contact search does no integer division.
    g_layer = np.empty(n_v, dtype=np.int64)
    g_row = np.empty(n_v, dtype=np.int64)
    g_col = np.empty(n_v, dtype=np.int64)
    for i in range(n_v):
        g_layer[i] = i // n_grid
        g_row[i] = (i % n_grid) // cols
        g_col[i] = i % cols
    for b in prange(n_batch):
        x = x_all[b]
        vel = v_all[b]
        xprev = np.empty_like(x)
        x_check = x.copy()
        vel_tmp = np.empty_like(vel)
        inv_w = inv_mass.copy()
        normals = np.zeros_like(x)
        offsets = np.zeros((n_g, n_k, 3))
        lra_limit = np.zeros((n_g, n_v))
        held = np.zeros(n_g, dtype=np.bool_)
        cand_v = np.empty(max_cand, dtype=np.int64)
        cand_t = np.empty(max_cand, dtype=np.int64)
        cand_side = np.empty(max_cand)
        cand_dist = np.empty(max_cand)
        since_build = 0.0
        stamp = np.empty(faces.shape[0], dtype=np.int64)
        bucket_start = np.zeros(n_buckets + 1, dtype=np.int64)
        bucket_items = np.empty(n_v, dtype=np.int64)
        cells = np.empty(n_v, dtype=np.int64)
        fill = np.empty(n_buckets + 1, dtype=np.int64)
        status = STATUS_OK
        calm = 0
        frame = 0
        n_t = prog_len[b]
        total = n_t + settle_frames[b]
        contacts = 0
        vmax_prev = 0.0
        n_cand = 0
        n_builds = 0
        skin = 0.0
        x_build = x.copy()
        for i in range(n_v):
            vmax_prev = max(vmax_prev, math.sqrt(vel[i, 0] ** 2 + vel[i, 1] ** 2 + vel[i, 2] ** 2))
        while frame < total:
            # Grasp and release at frame boundaries.
            for g in range(n_g):
                on = frame < n_t and grip_active[b, g, frame]
                if on and not held[g]:
                    for k in range(n_k):
                        vi = grip_verts[b, g, k]
                        if vi >= 0:
                            for d in range(3):
                                offsets[g, k, d] = x[vi, d] - grip_pos[b, g, frame, d]
                            inv_w[vi] = 0.0
                    held[g] = True
                    a = grip_verts[b, g, 0]
                    if a >= 0:
                        for i in range(n_v):
                            lra_limit[g, i] = math.sqrt((rest[i, 0] - rest[a, 0]) ** 2 + (rest[i, 1] - rest[a, 1]) ** 2)
                elif held[g] and not on:
                    for k in range(n_k):
                        vi = grip_verts[b, g, k]
                        if vi >= 0:
                            inv_w[vi] = inv_mass[vi]
                    held[g] = False
            _vertex_normals(x, normals, layers, rows, cols)
            for s in range(substeps):
                if self_collision:
                    # Verlet list: pairs within thickness + skin stay the only possible contacts
                    # until some vertex has moved skin / 2 since the list was built, relative to a
                    # common translation c of the whole cloth (two points approach by at most
                    # |d_i - c| + |d_j - c|, and a point of a triangle moves by a convex combination
                    # of its corners' d, so a cloth carried or falling as a whole keeps its list);
                    # c is the centre of the displacements' bounding box. Checked every substep,
                    # so the look-ahead is one substep of the fastest vertex, not a frame.
                    lo0 = 1e30; lo1 = 1e30; lo2 = 1e30; hi0 = -1e30; hi1 = -1e30; hi2 = -1e30
                    for i in range(n_v):
                        e0 = x[i, 0] - x_build[i, 0]; e1 = x[i, 1] - x_build[i, 1]; e2 = x[i, 2] - x_build[i, 2]
                        lo0 = min(lo0, e0); lo1 = min(lo1, e1); lo2 = min(lo2, e2)
                        hi0 = max(hi0, e0); hi1 = max(hi1, e1); hi2 = max(hi2, e2)
                    c0 = 0.5 * (lo0 + hi0); c1 = 0.5 * (lo1 + hi1); c2 = 0.5 * (lo2 + hi2)
                    moved2 = 0.0
                    for i in range(n_v):
                        m2 = ((x[i, 0] - x_build[i, 0] - c0) ** 2 + (x[i, 1] - x_build[i, 1] - c1) ** 2
                              + (x[i, 2] - x_build[i, 2] - c2) ** 2)
                        if m2 > moved2:
                            moved2 = m2
                    if n_builds == 0 or math.sqrt(moved2) + vmax_prev * h > 0.5 * skin:
                        # The skin follows the fastest vertex: six frames of its motion plus 3 mm, up to the margin.
                        skin = min(margin, max(1e-3, 6.0 * vmax_prev * frame_dt + 3e-3))
                        radius_vt = thickness + skin
                        n_cand = _build_candidates(x, vel, faces, vert_tris, seam_vertex, radius_vt, thickness,
                                                   frame_dt, edge_max, n_grid, rows, cols, g_layer, g_row, g_col,
                                                   cand_v, cand_t, cand_side, cand_dist, stamp, bucket_start,
                                                   bucket_items, cells, fill)
                        since_build = 0.0
                        x_build[:, :] = x
                        n_builds += 1
                        contacts = max(contacts, n_cand)
                frac = (s + 1.0) / substeps
                for i in range(n_v):
                    for d in range(3):
                        xprev[i, d] = x[i, d]
                    if inv_w[i] > 0.0:
                        vn = vel[i, 0] * normals[i, 0] + vel[i, 1] * normals[i, 1] + vel[i, 2] * normals[i, 2]
                        # Quadratic drag on the normal velocity, capped so it never reverses it.
                        cut = min(1.0, drag_factor * abs(vn) * h)
                        keep = 1.0 - damping * h
                        for d in range(3):
                            vd = vel[i, d] - cut * vn * normals[i, d]
                            if d == 2:
                                vd -= gravity * h
                            vel[i, d] = vd * keep
                            x[i, d] += vel[i, d] * h
                for g in range(n_g):
                    if held[g]:
                        for k in range(n_k):
                            vi = grip_verts[b, g, k]
                            if vi >= 0:
                                f0 = frame - 1 if frame > 0 else 0
                                for d in range(3):
                                    p = (1.0 - frac) * grip_pos[b, g, f0, d] + frac * grip_pos[b, g, frame, d]
                                    x[vi, d] = p + offsets[g, k, d]
                _solve_constraints(x, inv_w, layers, rows, cols, dx, dy, dd,
                                   a_stretch, a_shear, a_bend_w, a_bend_f, stitches, a_stitch, gap, thickness)
                for g in range(n_g):
                    if held[g] and grip_verts[b, g, 0] >= 0:
                        _long_range_attach(x, inv_w, lra_limit[g], grip_verts[b, g, 0], n_grid)
                # A pair that started farther than thickness + twice the fastest motion since cannot
                # touch yet: skip it without the closest-point test.
                since_build += vmax_prev * h
                reach2 = thickness + 2.0 * since_build + 5e-4
                for c in range(n_cand):
                    if cand_dist[c] > reach2:
                        continue
                    _resolve_contact(x, xprev, inv_w, faces, cand_v[c], cand_t[c], cand_side[c],
                                     thickness, self_friction)
                # Table: push out of the plane, Coulomb friction on the tangential displacement.
                for i in range(n_v):
                    if x[i, 2] < floor_z and inv_w[i] > 0.0:
                        pen = floor_z - x[i, 2]
                        x[i, 2] = floor_z
                        t0 = x[i, 0] - xprev[i, 0]; t1 = x[i, 1] - xprev[i, 1]
                        tl = math.sqrt(t0 * t0 + t1 * t1)
                        if tl > 0.0:
                            f = 1.0 if tl < friction * pen else friction * pen / tl
                            x[i, 0] -= f * t0; x[i, 1] -= f * t1
                inv_h = 1.0 / h
                for i in range(n_v):
                    for d in range(3):
                        vel[i, d] = (x[i, d] - xprev[i, d]) * inv_h
            if internal_damping > 0.0:
                _smooth_velocities(vel, vel_tmp, inv_w, layers, rows, cols, min(1.0, internal_damping * frame_dt))
            frame += 1
            # Health and rest, once a frame.
            vmax2 = 0.0
            finite = True
            for i in range(n_v):
                for d in range(3):
                    if not math.isfinite(x[i, d]) or not math.isfinite(vel[i, d]):
                        finite = False
                s2 = vel[i, 0] * vel[i, 0] + vel[i, 1] * vel[i, 1] + vel[i, 2] * vel[i, 2]
                if s2 > vmax2:
                    vmax2 = s2
            vmax_prev = math.sqrt(vmax2)
            for g in range(n_g):
                if held[g] and frame < n_t:
                    # A gripper can pull the cloth faster than it moved last frame.
                    f1 = frame if frame < n_t else n_t - 1
                    gs = 0.0
                    for d in range(3):
                        gs += (grip_pos[b, g, f1, d] - grip_pos[b, g, frame - 1, d]) ** 2
                    vmax_prev = max(vmax_prev, 2.0 * math.sqrt(gs) / frame_dt)
            if not finite:
                status = STATUS_NONFINITE
                break
            strain = 0.0
            for l in range(layers):
                for r in range(rows):
                    for c in range(cols - 1):
                        i = l * n_grid + r * cols + c
                        e = math.sqrt((x[i, 0] - x[i + 1, 0]) ** 2 + (x[i, 1] - x[i + 1, 1]) ** 2 + (x[i, 2] - x[i + 1, 2]) ** 2)
                        strain = max(strain, abs(e / dx - 1.0))
                for r in range(rows - 1):
                    for c in range(cols):
                        i = l * n_grid + r * cols + c
                        j = i + cols
                        e = math.sqrt((x[i, 0] - x[j, 0]) ** 2 + (x[i, 1] - x[j, 1]) ** 2 + (x[i, 2] - x[j, 2]) ** 2)
                        strain = max(strain, abs(e / dy - 1.0))
            if strain > strain_limit:
                status = STATUS_EXPLODED
                break
            if frame >= n_t and settle_dist > 0.0:
                # At rest when, over the last window, vertices moved settle_dist on average and
                # none more than ten times that (contacts at fold ridges jitter by about a mm).
                calm += 1
                if calm >= settle_window:
                    moved2 = 0.0
                    moved_sum = 0.0
                    for i in range(n_v):
                        m2 = (x[i, 0] - x_check[i, 0]) ** 2 + (x[i, 1] - x_check[i, 1]) ** 2 + (x[i, 2] - x_check[i, 2]) ** 2
                        moved_sum += math.sqrt(m2)
                        if m2 > moved2:
                            moved2 = m2
                    if moved_sum < settle_dist * n_v and moved2 < 100.0 * settle_dist * settle_dist:
                        break
                    calm = 0
                    x_check[:, :] = x
            elif frame == n_t - 1 or n_t == 0:
                x_check[:, :] = x
        out_frames[b] = frame
        out_status[b] = status
        out_contacts[b] = contacts
        out_builds[b] = n_builds
