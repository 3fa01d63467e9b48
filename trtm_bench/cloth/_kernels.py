"""Compiled CPU kernels of the batched cloth solver (numba).

The solver is XPBD with small steps: each frame is split into `substeps`, each substep predicts
positions, projects every constraint once (Gauss-Seidel in a fixed colour order) and derives
velocities from the positions. The colour order (constraints that share no vertex are solved
together) is the same one the torch path solves by grid slicing, so the two paths compute the same
thing. See `simulator.py` for why XPBD.

Layout: each thread runs a group of cloths in lanes, `x[V, 3, L]`, so that the constraint sweeps,
which are the same for every cloth, run over the lanes as SIMD; contacts, whose candidates differ
per cloth, are resolved lane by lane. A lane computes bit for bit what one cloth alone computes.

Precision: the lane state is float32, as on the torch path's GPUs, and the SIMD sweeps (constraints,
normals, integration, table, velocity smoothing, long-range attachments) compute in float32, twice the
lanes of a float64 vector; contacts, candidate lists and the health pass compute in float64 from it.
"""

from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from llvmlite import ir
from numba import njit
from numba.core import types
from numba.extending import intrinsic

from trtm_bench.cloth.result import STATUS_EXPLODED, STATUS_NONFINITE, STATUS_OK  # status codes per cloth

# Parts of a frame timed by `run_batch(..., profile=True)`, in the order of its `cycles` columns; "other"
# is the rest of the kernel (grasps and releases, lanes taking new cloths, the rest test).
SECTIONS = ("list_check", "rebuild", "integrate", "constraints", "grippers", "contacts", "table", "per_frame", "other")


# float32 constants of the lane sweeps (a float64 literal would turn their arithmetic float64).
_ZERO = np.float32(0.0)
_ONE = np.float32(1.0)
_TWO = np.float32(2.0)
_FOUR = np.float32(4.0)
_EPS_LENGTH = np.float32(1e-12)
_EPS_NORMAL = np.float32(1e-20)


@intrinsic
def _cycles(typingctx):
    """The processor's cycle counter (LLVM's readcyclecounter: the TSC on x86; 0 where there is none)."""
    def codegen(context, builder, signature, args):
        fn = builder.module.declare_intrinsic("llvm.readcyclecounter", fnty=ir.FunctionType(ir.IntType(64), []))
        return builder.call(fn, [])
    return types.int64(), codegen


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
def _offset_from_triangle(x, i, ia, ib, ic):
    """Barycentric weights of the point q of triangle (ia, ib, ic) closest to vertex i, whether q
    lies inside the face, and x_i - q."""
    u, v, w, inside = _closest_on_triangle(
        x[i, 0], x[i, 1], x[i, 2], x[ia, 0], x[ia, 1], x[ia, 2],
        x[ib, 0], x[ib, 1], x[ib, 2], x[ic, 0], x[ic, 1], x[ic, 2])
    q0 = u * x[ia, 0] + v * x[ib, 0] + w * x[ic, 0]
    q1 = u * x[ia, 1] + v * x[ib, 1] + w * x[ic, 1]
    q2 = u * x[ia, 2] + v * x[ib, 2] + w * x[ic, 2]
    return u, v, w, inside, x[i, 0] - q0, x[i, 1] - q1, x[i, 2] - q2


@njit(inline="always", error_model="numpy")
def _cell_key(ix, iy, iz, mask):
    h = (ix * 73856093) ^ (iy * 19349663) ^ (iz * 83492791)
    return h & mask


@njit(inline="always", error_model="numpy")
def _add_triangles_of(x, faces, vert_tris, excluded, i, j, li, ri, ci, g_layer, g_row, g_col, radius_vt, near,
                      tri_centre, tri_radius, cand_v, cand_t, cand_side, cand_dist, stamp, n_cand):
    """Test the triangles around vertex j against vertex i; append those within radius_vt.

    `near`: whether j can lie in i's 1-ring by the exclusion rule below (on another layer, both on a
    seam); otherwise every triangle of j holds j and is outside that ring, and the rule is skipped.
    `tri_centre`, `tri_radius`: a ball around each triangle (its centroid, and a radius that reaches all
    three corners): a vertex farther than radius_vt from the ball is farther from the triangle, so the
    closest-point test is skipped for it; the lists are the same as without the ball."""
    max_cand = cand_v.shape[0]
    for s in range(vert_tris.shape[1]):
        t = vert_tris[j, s]
        if t < 0 or stamp[t] == i:
            continue
        stamp[t] = i
        ia = faces[t, 0]; ib = faces[t, 1]; ic = faces[t, 2]
        if ia == i or ib == i or ic == i:
            continue
        q0 = x[i, 0] - tri_centre[t, 0]; q1 = x[i, 1] - tri_centre[t, 1]; q2 = x[i, 2] - tri_centre[t, 2]
        rb = radius_vt + tri_radius[t]
        if q0 * q0 + q1 * q1 + q2 * q2 > rb * rb:
            continue
        # A triangle inside the vertex's 1-ring on its layer is held in place by the springs (it lies
        # ~0.7 edge or more from the vertex at rest); across a seam, the sewn partner's 1-ring likewise.
        far = 0 if near else 1
        for iv in (ia, ib, ic):
            if far == 1:
                break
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
        u, v, w, inside, e0, e1, e2 = _offset_from_triangle(x, i, ia, ib, ic)
        d2 = e0 * e0 + e1 * e1 + e2 * e2
        if d2 > radius_vt * radius_vt:
            continue
        n0, n1, n2 = _normal_of(x[ia, 0], x[ia, 1], x[ia, 2], x[ib, 0], x[ib, 1], x[ib, 2],
                                x[ic, 0], x[ic, 1], x[ic, 2])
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
                      bucket_start, bucket_items, cells, fill, tri_centre, tri_radius):
    """Vertex-triangle pairs closer than `radius_vt`.

    A triangle near vertex i has a vertex within radius_vt + 0.75 edge of it (its nearest one).
    Vertices two or more grid rings away (or on another layer) are found through a spatial hash of
    that radius; the 16 ring-2 neighbours, which are always near, are visited by index with the
    wider radius radius_vt + edge_max so that triangles reaching into the 1-ring are not missed.
    Returns the number of candidates written (side: +1 if the vertex lies on the normal side).
    Scratch: stamp `[F]` (the last vertex that visited each triangle), tri_centre `[F, 3]`, tri_radius `[F]`.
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
        ia = faces[t, 0]; ib = faces[t, 1]; ic = faces[t, 2]
        for d in range(3):
            tri_centre[t, d] = (x[ia, d] + x[ib, d] + x[ic, d]) / 3.0
        m2 = 0.0
        for iv in (ia, ib, ic):
            m2 = max(m2, (x[iv, 0] - tri_centre[t, 0]) ** 2 + (x[iv, 1] - tri_centre[t, 1]) ** 2
                     + (x[iv, 2] - tri_centre[t, 2]) ** 2)
        # A nanometre and a relative 1e-9 more than the farthest corner, so rounding never drops a triangle.
        tri_radius[t] = math.sqrt(m2) * (1.0 + 1e-9) + 1e-9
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
                dj2 = d0 * d0 + d1 * d1 + d2 * d2
                if dj2 > (radius_vt + edge_max) ** 2:
                    continue  # out of reach at any pair radius (r_pair <= radius_vt)
                # Neighbours two rings apart approach only as fast as the cloth folds between them:
                # their skin follows their relative speed, not the fastest vertex's.
                rv = math.sqrt((vel[i, 0] - vel[j, 0]) ** 2 + (vel[i, 1] - vel[j, 1]) ** 2 + (vel[i, 2] - vel[j, 2]) ** 2)
                r_pair = min(radius_vt, thickness + 1e-3 + 8.0 * rv * frame_dt)
                if dj2 <= (r_pair + edge_max) ** 2:
                    n_cand = _add_triangles_of(x, faces, vert_tris, excluded, i, j, li, ri, ci, g_layer, g_row, g_col,
                                               r_pair, False, tri_centre, tri_radius, cand_v, cand_t, cand_side,
                                               cand_dist, stamp, n_cand)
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
                        near = g_layer[j] != li and excluded[i] and excluded[j]
                        n_cand = _add_triangles_of(x, faces, vert_tris, excluded, i, j, li, ri, ci, g_layer, g_row, g_col,
                                                   radius_vt, near, tri_centre, tri_radius, cand_v, cand_t,
                                                   cand_side, cand_dist, stamp, n_cand)
    return n_cand


@njit(inline="always", error_model="numpy")
def _normal_of(a0, a1, a2, b0, b1, b2, c0, c1, c2):
    """Unit normal of triangle abc ((b - a) x (c - a)), zero for a degenerate one."""
    e10 = b0 - a0; e11 = b1 - a1; e12 = b2 - a2
    e20 = c0 - a0; e21 = c1 - a1; e22 = c2 - a2
    n0 = e11 * e22 - e12 * e21
    n1 = e12 * e20 - e10 * e22
    n2 = e10 * e21 - e11 * e20
    ln = math.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
    if ln < 1e-20:
        return 0.0, 0.0, 0.0
    return n0 / ln, n1 / ln, n2 / ln


@njit(error_model="numpy")
def _resolve_contacts(x, xprev, inv_w, faces, cand_v, cand_t, cand_side, cand_dist, n_cand, reach, thickness, mu, disp):
    """One Gauss-Seidel pass over the vertex-triangle candidates of one cloth that may touch
    (nearer than `reach` when listed): push each penetrating vertex one thickness off the triangle,
    with Coulomb friction on their relative tangential motion over the substep.

    `disp[i]`: how far vertex i has moved since the list was built, relative to a point common to the
    cloth. A vertex and a triangle approach by at most the vertex's displacement plus the largest of
    the corners' (a point of the triangle moves by a convex combination of its corners'), so a pair
    listed farther apart than that plus a thickness (and the reach's half-millimetre of slack for
    the Gauss-Seidel pushes earlier in this pass) cannot touch: it is skipped before any geometry.
    Every pair it skips is one the tests below would leave alone, so the result is the same."""
    skin2 = (thickness + 1e-9) * (thickness + 1e-9)
    for c in range(n_cand):
        if cand_dist[c] > reach:
            continue
        i = cand_v[c]; t = cand_t[c]; side = cand_side[c]
        ia = faces[t, 0]; ib = faces[t, 1]; ic = faces[t, 2]
        # The fastest vertex bounds `reach`; each pair's own vertices bound this (tighter) test.
        if cand_dist[c] - disp[i] - max(disp[ia], max(disp[ib], disp[ic])) > thickness + 5e-4:
            continue
        # A vertex one thickness or more off the triangle's plane, on its own side, is at least that
        # far from the triangle: nothing to resolve (a nm of slack covers the rounding). Compared
        # squared: off >= T |m| with T > 0 is off >= 0 and off^2 >= T^2 |m|^2.
        e10 = x[ib, 0] - x[ia, 0]; e11 = x[ib, 1] - x[ia, 1]; e12 = x[ib, 2] - x[ia, 2]
        e20 = x[ic, 0] - x[ia, 0]; e21 = x[ic, 1] - x[ia, 1]; e22 = x[ic, 2] - x[ia, 2]
        m0 = e11 * e22 - e12 * e21; m1 = e12 * e20 - e10 * e22; m2 = e10 * e21 - e11 * e20
        off = side * ((x[i, 0] - x[ia, 0]) * m0 + (x[i, 1] - x[ia, 1]) * m1 + (x[i, 2] - x[ia, 2]) * m2)
        if off >= 0.0 and off * off >= skin2 * (m0 * m0 + m1 * m1 + m2 * m2):
            continue
        u, v, w, inside, e0, e1, e2 = _offset_from_triangle(x, i, ia, ib, ic)
        if inside == 1:
            # Face region: keep the vertex on the side it was on, one thickness away from the plane.
            n0, n1, n2 = _normal_of(x[ia, 0], x[ia, 1], x[ia, 2], x[ib, 0], x[ib, 1], x[ib, 2],
                                    x[ic, 0], x[ic, 1], x[ic, 2])
            n0 *= side; n1 *= side; n2 *= side
            dist = e0 * n0 + e1 * n1 + e2 * n2
        else:
            dist = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
            if dist < 1e-12:
                continue
            n0 = e0 / dist; n1 = e1 / dist; n2 = e2 / dist
        pen = thickness - dist
        if pen <= 0.0:
            continue
        wi = inv_w[i]; wa = inv_w[ia] * u; wb = inv_w[ib] * v; wc = inv_w[ic] * w
        denom = wi + wa * u + wb * v + wc * w
        if denom == 0.0:
            continue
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


# --- Lane-batched sweeps -------------------------------------------------------------------------
# A group of cloths is stored lane-last, x[V, 3, L]: the same constraint of every cloth of the group
# is projected in one loop over the lanes, which the compiler turns into SIMD instructions. Each
# lane computes exactly what the one-cloth sweep computes (same operations in the same order, the
# early returns written as selects), so results do not depend on how cloths are grouped.


@njit(inline="always", error_model="numpy")
def _move_pair(x, inv_w, i, j, l, s, dx0, dx1, dx2):
    # Lane l: move i along +d and j along -d, each by its inverse mass times s.
    wi = inv_w[i, l] * s
    wj = inv_w[j, l] * s
    x[i, 0, l] += wi * dx0
    x[i, 1, l] += wi * dx1
    x[i, 2, l] += wi * dx2
    x[j, 0, l] -= wj * dx0
    x[j, 1, l] -= wj * dx1
    x[j, 2, l] -= wj * dx2


@njit(inline="always", error_model="numpy")
def _distance_lanes(x, inv_w, i, j, rest, alpha_t, n_l):
    # A symmetric distance constraint (the same compliance stretched or compressed).
    _spring_lanes(x, inv_w, i, j, rest, alpha_t, alpha_t, n_l)


@njit(inline="always", error_model="numpy")
def _spring_lanes(x, inv_w, i, j, rest, alpha_t, alpha_c, n_l):
    # A spring: compliance alpha_t when stretched, alpha_c when shorter than rest (a cloth that
    # buckles below the grid's resolution shortens under compression); alpha_c == alpha_t is the
    # symmetric distance constraint.
    for l in range(n_l):
        dx0 = x[i, 0, l] - x[j, 0, l]
        dx1 = x[i, 1, l] - x[j, 1, l]
        dx2 = x[i, 2, l] - x[j, 2, l]
        length = math.sqrt(dx0 * dx0 + dx1 * dx1 + dx2 * dx2)
        wsum = inv_w[i, l] + inv_w[j, l]
        skip = length < _EPS_LENGTH or wsum == _ZERO
        alpha = alpha_c if length < rest else alpha_t
        lam = -(length - rest) / (wsum + alpha)
        s = lam / (_ONE if skip else length)
        if skip:
            s = _ZERO
        _move_pair(x, inv_w, i, j, l, s, dx0, dx1, dx2)


@njit(inline="always", error_model="numpy")
def _spring_rest_lanes(x, inv_w, i, j, rest, alpha_t, alpha_c, n_l):
    # `_spring_lanes` with a rest length per lane (`rest[l]`).
    for l in range(n_l):
        dx0 = x[i, 0, l] - x[j, 0, l]
        dx1 = x[i, 1, l] - x[j, 1, l]
        dx2 = x[i, 2, l] - x[j, 2, l]
        length = math.sqrt(dx0 * dx0 + dx1 * dx1 + dx2 * dx2)
        wsum = inv_w[i, l] + inv_w[j, l]
        skip = length < _EPS_LENGTH or wsum == _ZERO
        r = rest[l]
        alpha = alpha_c if length < r else alpha_t
        lam = -(length - r) / (wsum + alpha)
        s = lam / (_ONE if skip else length)
        if skip:
            s = _ZERO
        _move_pair(x, inv_w, i, j, l, s, dx0, dx1, dx2)


@njit(inline="always", error_model="numpy")
def _crease_factor(x, a, i, j, b, crease, l):
    # 1 - crease (1 - sinc(theta / 2)), theta the angle between edges a->i and j->b (in float64).
    u0 = float(x[i, 0, l]) - float(x[a, 0, l]); u1 = float(x[i, 1, l]) - float(x[a, 1, l])
    u2 = float(x[i, 2, l]) - float(x[a, 2, l])
    v0 = float(x[b, 0, l]) - float(x[j, 0, l]); v1 = float(x[b, 1, l]) - float(x[j, 1, l])
    v2 = float(x[b, 2, l]) - float(x[j, 2, l])
    nn = math.sqrt((u0 * u0 + u1 * u1 + u2 * u2) * (v0 * v0 + v1 * v1 + v2 * v2))
    if not nn > 1e-24:
        return 1.0
    c = (u0 * v0 + u1 * v1 + u2 * v2) / nn
    half = 0.5 * math.acos(min(1.0, max(-1.0, c)))
    sinc = 1.0 if half < 1e-8 else math.sin(half) / half
    return 1.0 - crease * (1.0 - sinc)


@njit(error_model="numpy")
def _crease_rest(x, layers, rows, cols, dx, dy, crease, rest_r, rest_c):
    """Rest length of every structural edge this frame (`ClothParams.crease`): `rest_r[i, l]` of the
    edge i -> i + 1 along its row, `rest_c[i, l]` of i -> i + cols along its column. An edge with a
    neighbour edge on either side rests at the chord of a strip turned by its grid line's turn across
    it; one at the end of a line keeps its length."""
    n_l = x.shape[2]
    n_grid = rows * cols
    for lay in range(layers):
        base = lay * n_grid
        for r in range(rows):
            for c in range(cols - 1):
                i = base + r * cols + c
                inner = c >= 1 and c + 2 < cols
                for l in range(n_l):
                    f = _crease_factor(x, i - 1, i, i + 1, i + 2, crease, l) if inner else 1.0
                    rest_r[i, l] = np.float32(dx * f)
        for r in range(rows - 1):
            for c in range(cols):
                i = base + r * cols + c
                inner = r >= 1 and r + 2 < rows
                for l in range(n_l):
                    f = _crease_factor(x, i - cols, i, i + cols, i + 2 * cols, crease, l) if inner else 1.0
                    rest_c[i, l] = np.float32(dy * f)


@njit(inline="always", error_model="numpy")
def _bend_lanes(x, inv_w, a, b, c, alpha_t, n_l):
    # Vector constraint C = x_a - 2 x_b + x_c (zero on a flat, evenly spaced rest grid).
    for l in range(n_l):
        denom = inv_w[a, l] + _FOUR * inv_w[b, l] + inv_w[c, l] + alpha_t
        skip = denom == _ZERO
        den = _ONE if skip else denom
        wa = _ZERO if skip else inv_w[a, l]
        wb = _ZERO if skip else _TWO * inv_w[b, l]
        wc = _ZERO if skip else inv_w[c, l]
        for k in range(3):
            lam = -(x[a, k, l] - _TWO * x[b, k, l] + x[c, k, l]) / den
            x[a, k, l] += wa * lam
            x[b, k, l] -= wb * lam
            x[c, k, l] += wc * lam


@njit(inline="always", error_model="numpy")
def _min_distance_lanes(x, inv_w, i, j, dmin, n_l):
    # Unilateral: two vertices two grid steps apart may not come closer than the cloth thickness,
    # which is what stops the cloth folding over itself within one ring (too close for contacts).
    for l in range(n_l):
        dx0 = x[i, 0, l] - x[j, 0, l]
        dx1 = x[i, 1, l] - x[j, 1, l]
        dx2 = x[i, 2, l] - x[j, 2, l]
        l2 = dx0 * dx0 + dx1 * dx1 + dx2 * dx2
        length = math.sqrt(l2)
        wsum = inv_w[i, l] + inv_w[j, l]
        skip = l2 >= dmin * dmin or length < _EPS_LENGTH or wsum == _ZERO
        s = (dmin - length) / (_ONE if skip else wsum * length)
        if skip:
            s = _ZERO
        _move_pair(x, inv_w, i, j, l, s, dx0, dx1, dx2)


@njit(error_model="numpy")
def _solve_constraints(x, inv_w, layers, rows, cols, dx, dy, dd,
                       a_stretch, a_compress, a_shear, a_bend_w, a_bend_f, stitches, a_stitch, gap, fold_gap,
                       creased, rest_r, rest_c):
    # creased: the structural springs rest at `rest_r` / `rest_c` (`_crease_rest`), else at dx / dy.
    n_l = x.shape[2]
    n_grid = rows * cols
    for lay in range(layers):
        base = lay * n_grid
        # Structural springs along rows, then along columns (two colours each).
        for colour in range(2):
            for r in range(rows):
                for c in range(colour, cols - 1, 2):
                    i = base + r * cols + c
                    if creased:
                        _spring_rest_lanes(x, inv_w, i, i + 1, rest_r[i], a_stretch, a_compress, n_l)
                    else:
                        _spring_lanes(x, inv_w, i, i + 1, dx, a_stretch, a_compress, n_l)
        for colour in range(2):
            for r in range(colour, rows - 1, 2):
                for c in range(cols):
                    i = base + r * cols + c
                    if creased:
                        _spring_rest_lanes(x, inv_w, i, i + cols, rest_c[i], a_stretch, a_compress, n_l)
                    else:
                        _spring_lanes(x, inv_w, i, i + cols, dy, a_stretch, a_compress, n_l)
        # Shear springs, both diagonals (two colours each, by row parity).
        for colour in range(2):
            for r in range(colour, rows - 1, 2):
                for c in range(cols - 1):
                    i = base + r * cols + c
                    _distance_lanes(x, inv_w, i, i + cols + 1, dd, a_shear, n_l)
        for colour in range(2):
            for r in range(colour, rows - 1, 2):
                for c in range(cols - 1):
                    i = base + r * cols + c
                    _distance_lanes(x, inv_w, i + 1, i + cols, dd, a_shear, n_l)
        # Bending stencils along rows and columns (three colours each).
        for colour in range(3):
            for r in range(rows):
                for c in range(1 + colour, cols - 1, 3):
                    i = base + r * cols + c
                    _bend_lanes(x, inv_w, i - 1, i, i + 1, a_bend_w, n_l)
        for colour in range(3):
            for r in range(1 + colour, rows - 1, 3):
                for c in range(cols):
                    i = base + r * cols + c
                    _bend_lanes(x, inv_w, i - cols, i, i + cols, a_bend_f, n_l)
        # Skip-one pairs keep a thickness apart (four colours each: pairs c, c+2 with c mod 4 fixed).
        if fold_gap > 0.0:
            for colour in range(4):
                for r in range(rows):
                    for c in range(colour, cols - 2, 4):
                        i = base + r * cols + c
                        _min_distance_lanes(x, inv_w, i, i + 2, fold_gap, n_l)
            for colour in range(4):
                for r in range(colour, rows - 2, 4):
                    for c in range(cols):
                        i = base + r * cols + c
                        _min_distance_lanes(x, inv_w, i, i + 2 * cols, fold_gap, n_l)
    for s in range(stitches.shape[0]):
        _distance_lanes(x, inv_w, stitches[s, 0], stitches[s, 1], gap, a_stitch, n_l)


@njit(error_model="numpy")
def _vertex_normals(x, normals, layers, rows, cols):
    n_l = x.shape[2]
    n_grid = rows * cols
    for lay in range(layers):
        for r in range(rows):
            r0 = max(r - 1, 0); r1 = min(r + 1, rows - 1)
            for c in range(cols):
                c0 = max(c - 1, 0); c1 = min(c + 1, cols - 1)
                i = lay * n_grid + r * cols + c
                a = lay * n_grid + r * cols + c1; b = lay * n_grid + r * cols + c0
                p = lay * n_grid + r1 * cols + c; q = lay * n_grid + r0 * cols + c
                for l in range(n_l):
                    ux = x[a, 0, l] - x[b, 0, l]; uy = x[a, 1, l] - x[b, 1, l]; uz = x[a, 2, l] - x[b, 2, l]
                    vx = x[p, 0, l] - x[q, 0, l]; vy = x[p, 1, l] - x[q, 1, l]; vz = x[p, 2, l] - x[q, 2, l]
                    nx = uy * vz - uz * vy; ny = uz * vx - ux * vz; nz = ux * vy - uy * vx
                    ln = math.sqrt(nx * nx + ny * ny + nz * nz)
                    flat = not (ln > _EPS_NORMAL)
                    d = _ONE if flat else ln
                    normals[i, 0, l] = _ZERO if flat else nx / d
                    normals[i, 1, l] = _ZERO if flat else ny / d
                    normals[i, 2, l] = _ONE if flat else nz / d


@njit(error_model="numpy")
def _smooth_velocities(vel, tmp, inv_w, layers, rows, cols, zeta):
    # Internal (material) damping: pull each vertex's velocity towards the mean of its grid
    # neighbours. Uniform motion is untouched, so falling and sliding are not slowed; deformation
    # modes (flapping loops, ridge jitter) decay at about `zeta` per frame.
    n_l = vel.shape[2]
    n_grid = rows * cols
    for lay in range(layers):
        for r in range(rows):
            for c in range(cols):
                i = lay * n_grid + r * cols + c
                n = (1 if c > 0 else 0) + (1 if c < cols - 1 else 0) + (1 if r > 0 else 0) + (1 if r < rows - 1 else 0)
                nf = np.float32(n)
                for k in range(3):
                    for l in range(n_l):
                        s = _ZERO
                        if c > 0:
                            s += vel[i - 1, k, l]
                        if c < cols - 1:
                            s += vel[i + 1, k, l]
                        if r > 0:
                            s += vel[i - cols, k, l]
                        if r < rows - 1:
                            s += vel[i + cols, k, l]
                        v = vel[i, k, l]
                        tmp[i, k, l] = v + zeta * (s / nf - v) if inv_w[i, l] > _ZERO else v
    vel[:, :, :] = tmp


@njit(error_model="numpy")
def _long_range_attach(x, inv_w, limit, anchor):
    # Long-range attachments (Kim et al. 2012): no vertex of the held layer may be farther from
    # the held vertex than along the flat cloth (`limit`, the rest distances from the anchor, set at
    # the grasp), which stops the stretch of a hanging cloth that a single Gauss-Seidel sweep
    # cannot propagate through 20 springs. `limit[i, l]` is +inf where lane l holds nothing or
    # vertex i is on another layer; `anchor[k, l]` is the held vertex (it does not move here).
    n_l = x.shape[2]
    for i in range(x.shape[0]):
        for l in range(n_l):
            d0 = x[i, 0, l] - anchor[0, l]; d1 = x[i, 1, l] - anchor[1, l]; d2 = x[i, 2, l] - anchor[2, l]
            l2 = d0 * d0 + d1 * d1 + d2 * d2
            lim = limit[i, l]
            pull = inv_w[i, l] != _ZERO and l2 > lim * lim and l2 > _ZERO
            length = math.sqrt(l2)
            s = (lim - length) / (length if pull else _ONE)
            if not pull:
                s = _ZERO
            x[i, 0, l] += s * d0; x[i, 1, l] += s * d1; x[i, 2, l] += s * d2


@njit(error_model="numpy")
def _integrate(x, xprev, vel, normals, inv_w, h, drag_factor, damping, gravity):
    # Predict positions: normal air drag, isotropic damping and gravity on the free vertices.
    n_l = x.shape[2]
    keep = _ONE - damping * h
    for i in range(x.shape[0]):
        for l in range(n_l):
            xprev[i, 0, l] = x[i, 0, l]; xprev[i, 1, l] = x[i, 1, l]; xprev[i, 2, l] = x[i, 2, l]
            free = inv_w[i, l] > _ZERO
            v0 = vel[i, 0, l]; v1 = vel[i, 1, l]; v2 = vel[i, 2, l]
            n0 = normals[i, 0, l]; n1 = normals[i, 1, l]; n2 = normals[i, 2, l]
            vn = v0 * n0 + v1 * n1 + v2 * n2
            # Quadratic drag on the normal velocity, capped so it never reverses it.
            cut = min(_ONE, drag_factor * abs(vn) * h)
            w0 = (v0 - cut * vn * n0) * keep
            w1 = (v1 - cut * vn * n1) * keep
            w2 = ((v2 - cut * vn * n2) - gravity * h) * keep
            vel[i, 0, l] = w0 if free else v0
            vel[i, 1, l] = w1 if free else v1
            vel[i, 2, l] = w2 if free else v2
            x[i, 0, l] = x[i, 0, l] + w0 * h if free else x[i, 0, l]
            x[i, 1, l] = x[i, 1, l] + w1 * h if free else x[i, 1, l]
            x[i, 2, l] = x[i, 2, l] + w2 * h if free else x[i, 2, l]


@njit(error_model="numpy")
def _table_and_velocities(x, xprev, vel, inv_w, floor_z, friction, inv_h):
    # Table: push out of the plane, Coulomb friction on the tangential displacement; then the
    # velocities from the positions. A vertex that began the substep inside the table (a cloth
    # started below half its thickness) is lifted to the surface without gaining speed from the lift:
    # its previous height counts as the surface, as a position-based solver moves the previous
    # position with a depenetration.
    n_l = x.shape[2]
    for i in range(x.shape[0]):
        for l in range(n_l):
            z = x[i, 2, l]
            hit = z < floor_z and inv_w[i, l] > _ZERO
            pen = floor_z - z
            t0 = x[i, 0, l] - xprev[i, 0, l]; t1 = x[i, 1, l] - xprev[i, 1, l]
            tl = math.sqrt(t0 * t0 + t1 * t1)
            slide = hit and tl > _ZERO
            f = _ONE if tl < friction * pen else friction * pen / (tl if slide else _ONE)
            if not slide:
                f = _ZERO
            x[i, 2, l] = floor_z if hit else z
            x[i, 0, l] -= f * t0; x[i, 1, l] -= f * t1
            z0 = xprev[i, 2, l]
            z0 = floor_z if hit and z0 < floor_z else z0
            vel[i, 0, l] = (x[i, 0, l] - xprev[i, 0, l]) * inv_h
            vel[i, 1, l] = (x[i, 1, l] - xprev[i, 1, l]) * inv_h
            vel[i, 2, l] = (x[i, 2, l] - z0) * inv_h


@njit(error_model="numpy")
def _moved_since_build(x, x_build, moved2, centre):
    # Largest displacement of a vertex since the candidate list was built, relative to the centre
    # of the displacements' bounding box (`centre[:, l]`), squared: `moved2[l]`.
    n_l = x.shape[2]
    lo = np.full((3, n_l), 1e30)
    hi = np.full((3, n_l), -1e30)
    for i in range(x.shape[0]):
        for d in range(3):
            for l in range(n_l):
                e = x[i, d, l] - x_build[i, d, l]
                lo[d, l] = min(lo[d, l], e)
                hi[d, l] = max(hi[d, l], e)
    for l in range(n_l):
        moved2[l] = 0.0
        for d in range(3):
            centre[d, l] = 0.5 * (lo[d, l] + hi[d, l])
    for i in range(x.shape[0]):
        for l in range(n_l):
            m2 = ((x[i, 0, l] - x_build[i, 0, l] - 0.5 * (lo[0, l] + hi[0, l])) ** 2
                  + (x[i, 1, l] - x_build[i, 1, l] - 0.5 * (lo[1, l] + hi[1, l])) ** 2
                  + (x[i, 2, l] - x_build[i, 2, l] - 0.5 * (lo[2, l] + hi[2, l])) ** 2)
            moved2[l] = max(moved2[l], m2)


@njit(error_model="numpy")
def _displacements(x, x_build, centre, disp):
    # Each vertex's displacement since the candidate list was built, relative to `centre[:, l]`
    # (any common point bounds how fast two vertices approach): `disp[l, i]`.
    n_l = x.shape[2]
    for i in range(x.shape[0]):
        for l in range(n_l):
            disp[l, i] = math.sqrt((x[i, 0, l] - x_build[i, 0, l] - centre[0, l]) ** 2
                                   + (x[i, 1, l] - x_build[i, 1, l] - centre[1, l]) ** 2
                                   + (x[i, 2, l] - x_build[i, 2, l] - centre[2, l]) ** 2)


@njit(error_model="numpy")
def _frame_health(x, vel, layers, rows, cols, dx, dy, finite, vmax2, strain):
    # Per lane: all state finite, the largest squared speed and the largest structural stretch (an
    # edge shorter than rest is compressed, never exploded).
    n_l = x.shape[2]
    n_grid = rows * cols
    for l in range(n_l):
        finite[l] = True; vmax2[l] = 0.0; strain[l] = 0.0
    for i in range(x.shape[0]):
        for l in range(n_l):
            ok = True
            for d in range(3):
                if not math.isfinite(x[i, d, l]) or not math.isfinite(vel[i, d, l]):
                    ok = False
            finite[l] = finite[l] and ok
            s2 = vel[i, 0, l] * vel[i, 0, l] + vel[i, 1, l] * vel[i, 1, l] + vel[i, 2, l] * vel[i, 2, l]
            vmax2[l] = max(vmax2[l], s2)
    for lay in range(layers):
        for r in range(rows):
            for c in range(cols - 1):
                i = lay * n_grid + r * cols + c
                for l in range(n_l):
                    e = math.sqrt((x[i, 0, l] - x[i + 1, 0, l]) ** 2 + (x[i, 1, l] - x[i + 1, 1, l]) ** 2
                                  + (x[i, 2, l] - x[i + 1, 2, l]) ** 2)
                    strain[l] = max(strain[l], e / dx - 1.0)
        for r in range(rows - 1):
            for c in range(cols):
                i = lay * n_grid + r * cols + c
                j = i + cols
                for l in range(n_l):
                    e = math.sqrt((x[i, 0, l] - x[j, 0, l]) ** 2 + (x[i, 1, l] - x[j, 1, l]) ** 2
                                  + (x[i, 2, l] - x[j, 2, l]) ** 2)
                    strain[l] = max(strain[l], e / dy - 1.0)


@njit(inline="always", error_model="numpy")
def _lap(cycles, k, since):
    now = _cycles()
    cycles[k] += now - since
    return now


@njit(cache=True, nogil=True, error_model="numpy")
def _run_group(members, n_l, x_all, v_all, inv_mass, rest, layers, rows, cols, dx, dy,
               faces, vert_tris, stitches, seam_vertex,
               grip_pos, grip_active, grip_verts, prog_len, settle_frames,
               frame_dt, substeps, a_stretch, a_compress, a_shear, a_bend_w, a_bend_f, a_stitch, gap,
               damping, internal_damping, drag_factor, gravity, thickness, margin, friction, self_friction,
               table_z, self_collision, settle_dist, settle_window, strain_limit, crease,
               out_frames, out_status, out_contacts, out_builds, profile, cycles):
    """Simulate the cloths `members` of the batch, `n_l` at a time in lanes; a lane whose cloth has
    finished takes the next one, so lanes stay busy while cloths end at different frames.
    `profile`: add the processor cycles spent in each part of `SECTIONS` to `cycles`."""
    lap = _cycles() if profile else 0
    n_v = x_all.shape[1]
    n_g = grip_pos.shape[1]
    n_k = grip_verts.shape[2]
    h = frame_dt / substeps
    inv_h = 1.0 / h
    dd = math.sqrt(dx * dx + dy * dy)
    # Longest triangle side to allow for when looking for triangles through a ring-2 vertex:
    # the rest diagonal plus the few percent a cloth stretches.
    edge_max = 1.1 * dd
    n_grid = rows * cols
    floor_z = table_z + 0.5 * thickness
    # The lane sweeps' scalars in float32 (the lane state's precision).
    f32 = np.float32
    dx32 = f32(dx); dy32 = f32(dy); dd32 = f32(dd); gap32 = f32(gap); thickness32 = f32(thickness)
    a_stretch32 = f32(a_stretch); a_compress32 = f32(a_compress); a_shear32 = f32(a_shear); a_bend_w32 = f32(a_bend_w); a_bend_f32 = f32(a_bend_f)
    a_stitch32 = f32(a_stitch); h32 = f32(h); drag32 = f32(drag_factor); damping32 = f32(damping)
    gravity32 = f32(gravity); floor32 = f32(floor_z); friction32 = f32(friction); inv_h32 = f32(inv_h)
    zeta32 = f32(min(1.0, internal_damping * frame_dt))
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
    # Lane state.
    x = np.zeros((n_v, 3, n_l), dtype=np.float32)
    vel = np.zeros((n_v, 3, n_l), dtype=np.float32)
    xprev = np.zeros((n_v, 3, n_l), dtype=np.float32)
    x_check = np.zeros((n_v, 3, n_l), dtype=np.float32)
    x_build = np.zeros((n_v, 3, n_l), dtype=np.float32)
    vel_tmp = np.zeros((n_v, 3, n_l), dtype=np.float32)
    normals = np.zeros((n_v, 3, n_l), dtype=np.float32)
    inv_w = np.zeros((n_v, n_l), dtype=np.float32)
    # Structural rest lengths of the frame (`crease` > 0 only), from its first substep's prediction.
    creased = crease > 0.0
    rest_r = np.zeros((n_v if creased else 1, n_l), dtype=np.float32)
    rest_c = np.zeros((n_v if creased else 1, n_l), dtype=np.float32)
    lra_limit = np.full((n_g, n_v, n_l), np.inf, dtype=np.float32)
    anchor = np.zeros((n_g, 3, n_l), dtype=np.float32)
    offsets = np.zeros((n_l, n_g, n_k, 3))
    held = np.zeros((n_l, n_g), dtype=np.bool_)
    cand_v = np.empty((n_l, max_cand), dtype=np.int64)
    cand_t = np.empty((n_l, max_cand), dtype=np.int64)
    cand_side = np.empty((n_l, max_cand))
    cand_dist = np.empty((n_l, max_cand))
    # Scratch of a candidate rebuild (one lane's cloth, contiguous), shared by the lanes.
    xs = np.zeros((n_v, 3))
    vs = np.zeros((n_v, 3))
    stamp = np.empty(faces.shape[0], dtype=np.int64)
    tri_centre = np.empty((faces.shape[0], 3))
    tri_radius = np.empty(faces.shape[0])
    disp = np.zeros((n_l, n_v))
    centre = np.zeros((3, n_l))
    bucket_start = np.zeros(n_buckets + 1, dtype=np.int64)
    bucket_items = np.empty(n_v, dtype=np.int64)
    cells = np.empty(n_v, dtype=np.int64)
    fill = np.empty(n_buckets + 1, dtype=np.int64)
    cloth = -np.ones(n_l, dtype=np.int64)
    frame = np.zeros(n_l, dtype=np.int64)
    status = np.zeros(n_l, dtype=np.int64)
    calm = np.zeros(n_l, dtype=np.int64)
    contacts = np.zeros(n_l, dtype=np.int64)
    n_cand = np.zeros(n_l, dtype=np.int64)
    n_builds = np.zeros(n_l, dtype=np.int64)
    vmax_prev = np.zeros(n_l)
    since_build = np.zeros(n_l)
    skin = np.zeros(n_l)
    moved2 = np.zeros(n_l)
    finite = np.zeros(n_l, dtype=np.bool_)
    vmax2 = np.zeros(n_l)
    strain = np.zeros(n_l)
    queue = 0
    n_active = 0
    for l in range(n_l):
        cloth[l] = -1
    while True:
        # Fill idle lanes with the next cloths (a cloth with no frames at all ends on the spot).
        for l in range(n_l):
            while cloth[l] < 0 and queue < members.shape[0]:
                b = members[queue]
                queue += 1
                if prog_len[b] + settle_frames[b] == 0:
                    out_frames[b] = 0; out_status[b] = STATUS_OK; out_contacts[b] = 0; out_builds[b] = 0
                    continue
                cloth[l] = b
                n_active += 1
                vm = 0.0
                for i in range(n_v):
                    inv_w[i, l] = inv_mass[i]
                    for d in range(3):
                        x[i, d, l] = x_all[b, i, d]
                        vel[i, d, l] = v_all[b, i, d]
                        x_check[i, d, l] = x_all[b, i, d]
                        x_build[i, d, l] = x_all[b, i, d]
                    vm = max(vm, math.sqrt(v_all[b, i, 0] ** 2 + v_all[b, i, 1] ** 2 + v_all[b, i, 2] ** 2))
                vmax_prev[l] = vm
                for g in range(n_g):
                    held[l, g] = False
                    for i in range(n_v):
                        lra_limit[g, i, l] = np.inf
                frame[l] = 0; status[l] = STATUS_OK; calm[l] = 0; contacts[l] = 0; n_cand[l] = 0
                n_builds[l] = 0; since_build[l] = 0.0; skin[l] = 0.0
        if n_active == 0:
            break
        # Grasp and release at frame boundaries.
        for l in range(n_l):
            b = cloth[l]
            if b < 0:
                continue
            f = frame[l]
            n_t = prog_len[b]
            for g in range(n_g):
                on = f < n_t and grip_active[b, g, f]
                if on and not held[l, g]:
                    for k in range(n_k):
                        vi = grip_verts[b, g, k]
                        if vi >= 0:
                            for d in range(3):
                                offsets[l, g, k, d] = x[vi, d, l] - grip_pos[b, g, f, d]
                            inv_w[vi, l] = 0.0
                    held[l, g] = True
                    a = grip_verts[b, g, 0]
                    if a >= 0:
                        for i in range(n_v):
                            lim = math.sqrt((rest[i, 0] - rest[a, 0]) ** 2 + (rest[i, 1] - rest[a, 1]) ** 2)
                            lra_limit[g, i, l] = lim if g_layer[i] == g_layer[a] else np.inf
                elif held[l, g] and not on:
                    for k in range(n_k):
                        vi = grip_verts[b, g, k]
                        if vi >= 0:
                            inv_w[vi, l] = inv_mass[vi]
                    held[l, g] = False
                    for i in range(n_v):
                        lra_limit[g, i, l] = np.inf
        if profile:
            lap = _lap(cycles, 8, lap)
        _vertex_normals(x, normals, layers, rows, cols)
        if profile:
            lap = _lap(cycles, 7, lap)
        for s in range(substeps):
            if self_collision:
                # Verlet list: pairs within thickness + skin stay the only possible contacts
                # until some vertex has moved skin / 2 since the list was built, relative to a
                # common translation c of the whole cloth (two points approach by at most
                # |d_i - c| + |d_j - c|, and a point of a triangle moves by a convex combination
                # of its corners' d, so a cloth carried or falling as a whole keeps its list);
                # c is the centre of the displacements' bounding box. Checked every substep,
                # so the look-ahead is one substep of the fastest vertex, not a frame.
                _moved_since_build(x, x_build, moved2, centre)
                for l in range(n_l):
                    if cloth[l] < 0:
                        continue
                    if n_builds[l] == 0 or math.sqrt(moved2[l]) + vmax_prev[l] * h > 0.5 * skin[l]:
                        if profile:
                            lap = _lap(cycles, 0, lap)
                        # The skin follows the fastest vertex: six frames of its motion plus 3 mm, up to the margin.
                        skin[l] = min(margin, max(1e-3, 6.0 * vmax_prev[l] * frame_dt + 3e-3))
                        radius_vt = thickness + skin[l]
                        for i in range(n_v):
                            for d in range(3):
                                xs[i, d] = x[i, d, l]
                                vs[i, d] = vel[i, d, l]
                                x_build[i, d, l] = x[i, d, l]
                        for d in range(3):
                            centre[d, l] = 0.0
                        n_cand[l] = _build_candidates(xs, vs, faces, vert_tris, seam_vertex, radius_vt,
                                                      thickness, frame_dt, edge_max, n_grid, rows, cols, g_layer,
                                                      g_row, g_col, cand_v[l], cand_t[l], cand_side[l], cand_dist[l],
                                                      stamp, bucket_start, bucket_items, cells, fill, tri_centre,
                                                      tri_radius)
                        since_build[l] = 0.0
                        n_builds[l] += 1
                        contacts[l] = max(contacts[l], n_cand[l])
                        if profile:
                            lap = _lap(cycles, 1, lap)
                if profile:
                    lap = _lap(cycles, 0, lap)
            frac = (s + 1.0) / substeps
            _integrate(x, xprev, vel, normals, inv_w, h32, drag32, damping32, gravity32)
            if profile:
                lap = _lap(cycles, 2, lap)
            for l in range(n_l):
                b = cloth[l]
                if b < 0:
                    continue
                f = frame[l]
                f0 = f - 1 if f > 0 else 0
                for g in range(n_g):
                    if held[l, g]:
                        for k in range(n_k):
                            vi = grip_verts[b, g, k]
                            if vi >= 0:
                                for d in range(3):
                                    p = (1.0 - frac) * grip_pos[b, g, f0, d] + frac * grip_pos[b, g, f, d]
                                    x[vi, d, l] = p + offsets[l, g, k, d]
            if profile:
                lap = _lap(cycles, 4, lap)
            if creased and s == 0:
                # once a frame: the turns move little within one
                _crease_rest(x, layers, rows, cols, dx, dy, crease, rest_r, rest_c)
            _solve_constraints(x, inv_w, layers, rows, cols, dx32, dy32, dd32, a_stretch32, a_compress32, a_shear32,
                               a_bend_w32, a_bend_f32, stitches, a_stitch32, gap32, thickness32, creased, rest_r, rest_c)
            if profile:
                lap = _lap(cycles, 3, lap)
            for g in range(n_g):
                any_held = False
                for l in range(n_l):
                    b = cloth[l]
                    if b >= 0 and held[l, g] and grip_verts[b, g, 0] >= 0:
                        any_held = True
                        a = grip_verts[b, g, 0]
                        for d in range(3):
                            anchor[g, d, l] = x[a, d, l]
                if any_held:
                    _long_range_attach(x, inv_w, lra_limit[g], anchor[g])
            if profile:
                lap = _lap(cycles, 4, lap)
            if self_collision:
                # Per-vertex displacements for the contacts' pair test (relative to the centre found at
                # this substep's list check, reset to 0 by a rebuild; any common point bounds approach).
                _displacements(x, x_build, centre, disp)
            for l in range(n_l):
                if cloth[l] < 0:
                    continue
                # A pair that started farther than thickness + twice the fastest motion since cannot
                # touch yet: skip it without the closest-point test.
                since_build[l] += vmax_prev[l] * h
                reach = thickness + 2.0 * since_build[l] + 5e-4
                if n_cand[l] > 0:
                    # In place on the lane (a copy to vertex-major order measured no faster).
                    _resolve_contacts(x[:, :, l], xprev[:, :, l], inv_w[:, l], faces, cand_v[l], cand_t[l],
                                      cand_side[l], cand_dist[l], n_cand[l], reach, thickness, self_friction, disp[l])
            if profile:
                lap = _lap(cycles, 5, lap)
            _table_and_velocities(x, xprev, vel, inv_w, floor32, friction32, inv_h32)
            if profile:
                lap = _lap(cycles, 6, lap)
        if internal_damping > 0.0:
            _smooth_velocities(vel, vel_tmp, inv_w, layers, rows, cols, zeta32)
        # Health and rest, once a frame.
        _frame_health(x, vel, layers, rows, cols, dx, dy, finite, vmax2, strain)
        if profile:
            lap = _lap(cycles, 7, lap)
        for l in range(n_l):
            b = cloth[l]
            if b < 0:
                continue
            frame[l] += 1
            f = frame[l]
            n_t = prog_len[b]
            vmax_prev[l] = math.sqrt(vmax2[l])
            for g in range(n_g):
                if held[l, g] and f < n_t:
                    # A gripper can pull the cloth faster than it moved last frame.
                    gs = 0.0
                    for d in range(3):
                        gs += (grip_pos[b, g, f, d] - grip_pos[b, g, f - 1, d]) ** 2
                    vmax_prev[l] = max(vmax_prev[l], 2.0 * math.sqrt(gs) / frame_dt)
            done = False
            if not finite[l]:
                status[l] = STATUS_NONFINITE
                done = True
            elif strain[l] > strain_limit:
                status[l] = STATUS_EXPLODED
                done = True
            elif f >= n_t and settle_dist > 0.0:
                # At rest when, over the last window, vertices moved settle_dist on average and
                # none more than ten times that (contacts at fold ridges jitter by about a mm).
                calm[l] += 1
                if calm[l] >= settle_window:
                    mv2 = 0.0
                    moved_sum = 0.0
                    for i in range(n_v):
                        m2 = ((x[i, 0, l] - x_check[i, 0, l]) ** 2 + (x[i, 1, l] - x_check[i, 1, l]) ** 2
                              + (x[i, 2, l] - x_check[i, 2, l]) ** 2)
                        moved_sum += math.sqrt(m2)
                        if m2 > mv2:
                            mv2 = m2
                    if moved_sum < settle_dist * n_v and mv2 < 100.0 * settle_dist * settle_dist:
                        done = True
                    else:
                        calm[l] = 0
                        x_check[:, :, l] = x[:, :, l]
            elif f == n_t - 1 or n_t == 0:
                x_check[:, :, l] = x[:, :, l]
            if f >= n_t + settle_frames[b]:
                done = True
            if done:
                for i in range(n_v):
                    for d in range(3):
                        x_all[b, i, d] = x[i, d, l]
                        v_all[b, i, d] = vel[i, d, l]
                out_frames[b] = f
                out_status[b] = status[l]
                out_contacts[b] = contacts[l]
                out_builds[b] = n_builds[l]
                cloth[l] = -1
                n_active -= 1
                # An idle lane holds nothing and moves nothing.
                for i in range(n_v):
                    inv_w[i, l] = 0.0
                for g in range(n_g):
                    held[l, g] = False
                    for i in range(n_v):
                        lra_limit[g, i, l] = np.inf


def _compliance(k: float, h2: float) -> float:
    """XPBD compliance over a substep squared, 1 / (k h^2); inf for a stiffness of 0."""
    d = float(k) * float(h2)
    return 1.0 / d if d != 0.0 else math.inf


def run_batch(x_all, v_all, inv_mass, rest, layers, rows, cols, dx, dy,
              faces, vert_tris, stitches, seam_vertex,
              grip_pos, grip_active, grip_verts, prog_len, settle_frames,
              frame_dt, substeps, k_stretch, k_compress, k_shear, k_bend_w, k_bend_f, k_stitch, gap,
              damping, internal_damping, drag_factor, gravity, thickness, margin, friction, self_friction,
              table_z, self_collision, settle_dist, settle_window, strain_limit, crease,
              n_groups, lanes, out_frames, out_status, out_contacts, out_builds, profile, cycles):
    """Simulate every cloth of the batch through its gripper programme, in place.

    The batch is dealt to `n_groups` groups, each run `lanes` cloths at a time by `_run_group` in a
    thread of its own (the kernel releases the GIL; the groups share no state, so the results do not
    depend on the threads). Threads rather than a `prange` loop: the kernel is then compiled once, not
    a second time inside a parallel loop (about 30 of 75 s on first use).
    Shapes: x_all, v_all `[B, V, 3]`; grip_pos `[B, G, T, 3]`; grip_active `[B, G, T]`;
    grip_verts `[B, G, K]`; out_frames, out_status, out_contacts, out_builds `[B]` (out_builds: how
    often the self-collision candidate list was rebuilt). `profile`: add each thread's processor cycles
    per part of the frame (`SECTIONS`) to `cycles [n_groups, len(SECTIONS)]` (int64); the results do not
    depend on it.
    """
    n_batch = x_all.shape[0]
    h = frame_dt / substeps
    h2 = h * h
    a_stretch = _compliance(k_stretch, h2)
    a_compress = _compliance(k_compress, h2)
    a_shear = _compliance(k_shear, h2)
    a_bend_w = _compliance(k_bend_w, h2) if k_bend_w > 0 else 1e30
    a_bend_f = _compliance(k_bend_f, h2) if k_bend_f > 0 else 1e30
    a_stitch = _compliance(k_stitch, h2)

    def group(grp: int) -> None:
        members = np.arange(grp, n_batch, n_groups)
        if members.shape[0] == 0:
            return
        _run_group(members, min(lanes, members.shape[0]), x_all, v_all, inv_mass, rest, layers, rows, cols, dx, dy,
                   faces, vert_tris, stitches, seam_vertex, grip_pos, grip_active, grip_verts, prog_len,
                   settle_frames, frame_dt, substeps, a_stretch, a_compress, a_shear, a_bend_w, a_bend_f, a_stitch, gap,
                   damping, internal_damping, drag_factor, gravity, thickness, margin, friction, self_friction,
                   table_z, self_collision, settle_dist, settle_window, strain_limit, float(crease),
                   out_frames, out_status, out_contacts, out_builds, profile, cycles[grp])

    if n_groups <= 1:
        group(0)
        return
    with ThreadPoolExecutor(max_workers=n_groups) as pool:
        for done in [pool.submit(group, grp) for grp in range(n_groups)]:
            done.result()
