"""The simulator's torch path: the same XPBD solver as the CPU kernel, batched by grid slicing.

Each spring colour of the kernel (constraints that share no vertex) is one pair of strided views of
the `[B, L, R, C, 3]` state, so a colour is solved for every cloth at once without gather/scatter.
Self-collision contacts, found by a dense vertex-triangle search on a Verlet list, are solved
Jacobi-style (corrections averaged per vertex) instead of the kernel's Gauss-Seidel order, which is
the only difference between the two paths. Runs on any torch device (CUDA for large batches).
"""

from __future__ import annotations

import math

import numpy as np
import torch

from trtm_bench.cloth.params import AIR_DENSITY_KG_M3
from trtm_bench.cloth.result import SimResult


def _distance(a, b, wa, wb, rest, alpha, alpha_c=None):
    # alpha_c: the compliance while shorter than rest (None: the same as alpha, a symmetric spring).
    d = a - b
    length = torch.linalg.vector_norm(d, dim=-1, keepdim=True)
    wsum = wa + wb
    ok = (length > 1e-12) & (wsum > 0)
    if alpha_c is not None and alpha_c != alpha:
        alpha = torch.where(length < rest, torch.full_like(length, alpha_c), torch.full_like(length, alpha))
    # rest: a length, or a tensor of lengths shaped like `length`
    s = torch.where(ok, -(length - rest) / (wsum + alpha) / length.clamp_min(1e-12), torch.zeros_like(length))
    a.add_(wa * s * d)
    b.sub_(wb * s * d)


def _bend(a, b, c, wa, wb, wc, alpha):
    denom = wa + 4.0 * wb + wc + alpha
    lam = torch.where(denom > 0, -(a - 2.0 * b + c) / denom.clamp_min(1e-30), torch.zeros_like(a))
    a.add_(wa * lam)
    b.sub_(2.0 * wb * lam)
    c.add_(wc * lam)


def _min_distance(a, b, wa, wb, dmin):
    d = a - b
    length = torch.linalg.vector_norm(d, dim=-1, keepdim=True)
    wsum = wa + wb
    ok = (length < dmin) & (length > 1e-12) & (wsum > 0)
    s = torch.where(ok, (dmin - length) / (wsum * length).clamp_min(1e-30), torch.zeros_like(length))
    a.add_(wa * s * d)
    b.sub_(wb * s * d)


def _crease_factor(u, v, crease):
    # 1 - crease (1 - sinc(theta / 2)), theta the angle between the edge vectors u and v (`[..., 3]`).
    nn = torch.sqrt((u * u).sum(-1, keepdim=True) * (v * v).sum(-1, keepdim=True))
    c = torch.where(nn > 1e-24, (u * v).sum(-1, keepdim=True) / nn.clamp_min(1e-24), torch.ones_like(nn))
    half = 0.5 * torch.arccos(c.clamp(-1.0, 1.0))
    sinc = torch.where(half < 1e-8, torch.ones_like(half), torch.sin(half) / half.clamp_min(1e-8))
    return 1.0 - crease * (1.0 - sinc)


def crease_rest(x, dx, dy, crease):
    """Rest lengths of the structural edges this frame (`ClothParams.crease`, as the kernel's
    `_crease_rest`, from the frame's first substep): along rows `[B, L, R, C - 1, 1]`, along columns
    `[B, L, R - 1, C, 1]`.

    Shapes: x `[B, L, R, C, 3]`.
    """
    rests = []
    for g, rest in ((x, dx), (x.transpose(2, 3), dy)):
        e = g[..., 1:, :] - g[..., :-1, :]
        f = torch.ones_like(e[..., :1])
        f[..., 1:-1, :] = _crease_factor(e[..., :-2, :], e[..., 2:, :], crease)
        rests.append(rest * f)
    return rests[0], rests[1].transpose(2, 3)


def solve_springs(x, w, dx, dy, a_stretch, a_shear, a_bend_w, a_bend_f, fold_gap=0.0, a_compress=None, rests=None):
    """One Gauss-Seidel sweep over every spring colour, in the kernel's order, in place. `rests`: the
    structural rest lengths of `crease_rest` (None: dx and dy).

    Shapes: x `[B, L, R, C, 3]`, w `[B, L, R, C, 1]` inverse masses.
    """
    R, C = x.shape[2], x.shape[3]
    dd = math.hypot(dx, dy)
    rest_r, rest_c = rests if rests is not None else (None, None)
    for colour in range(2):
        rest = dx if rest_r is None else rest_r[:, :, :, colour::2]
        _distance(x[:, :, :, colour:C - 1:2], x[:, :, :, colour + 1:C:2],
                  w[:, :, :, colour:C - 1:2], w[:, :, :, colour + 1:C:2], rest, a_stretch, a_compress)
    for colour in range(2):
        rest = dy if rest_c is None else rest_c[:, :, colour::2]
        _distance(x[:, :, colour:R - 1:2], x[:, :, colour + 1:R:2],
                  w[:, :, colour:R - 1:2], w[:, :, colour + 1:R:2], rest, a_stretch, a_compress)
    for colour in range(2):
        _distance(x[:, :, colour:R - 1:2, 0:C - 1], x[:, :, colour + 1:R:2, 1:C],
                  w[:, :, colour:R - 1:2, 0:C - 1], w[:, :, colour + 1:R:2, 1:C], dd, a_shear)
    for colour in range(2):
        _distance(x[:, :, colour:R - 1:2, 1:C], x[:, :, colour + 1:R:2, 0:C - 1],
                  w[:, :, colour:R - 1:2, 1:C], w[:, :, colour + 1:R:2, 0:C - 1], dd, a_shear)
    for colour in range(3):
        s0, s1, s2 = slice(colour, C - 2, 3), slice(colour + 1, C - 1, 3), slice(colour + 2, C, 3)
        _bend(x[:, :, :, s0], x[:, :, :, s1], x[:, :, :, s2], w[:, :, :, s0], w[:, :, :, s1], w[:, :, :, s2], a_bend_w)
    for colour in range(3):
        s0, s1, s2 = slice(colour, R - 2, 3), slice(colour + 1, R - 1, 3), slice(colour + 2, R, 3)
        _bend(x[:, :, s0], x[:, :, s1], x[:, :, s2], w[:, :, s0], w[:, :, s1], w[:, :, s2], a_bend_f)
    if fold_gap > 0:
        for colour in range(4):
            s0, s2 = slice(colour, C - 2, 4), slice(colour + 2, C, 4)
            _min_distance(x[:, :, :, s0], x[:, :, :, s2], w[:, :, :, s0], w[:, :, :, s2], fold_gap)
        for colour in range(4):
            s0, s2 = slice(colour, R - 2, 4), slice(colour + 2, R, 4)
            _min_distance(x[:, :, s0], x[:, :, s2], w[:, :, s0], w[:, :, s2], fold_gap)


def _closest_on_triangles(p, a, b, c):
    """Barycentrics of the closest points of triangles abc to points p, and whether each lies inside.

    Shapes: p, a, b, c `[N, 3]` -> bary `[N, 3]`, inside `[N]` bool. (Ericson's regions, vectorised.)
    """
    ab, ac, ap = b - a, c - a, p - a
    d1 = (ab * ap).sum(-1); d2 = (ac * ap).sum(-1)
    bp = p - b
    d3 = (ab * bp).sum(-1); d4 = (ac * bp).sum(-1)
    cp = p - c
    d5 = (ab * cp).sum(-1); d6 = (ac * cp).sum(-1)
    va = d3 * d6 - d5 * d4; vb = d5 * d2 - d1 * d6; vc = d1 * d4 - d3 * d2
    n = p.shape[0]
    u = torch.zeros(n, dtype=p.dtype, device=p.device); v = torch.zeros_like(u); w = torch.zeros_like(u)
    denom = (va + vb + vc)
    denom = torch.where(denom.abs() > 1e-30, denom, torch.ones_like(denom))
    vf, wf = vb / denom, vc / denom
    u, v, w = 1 - vf - wf, vf, wf
    inside = torch.ones(n, dtype=torch.bool, device=p.device)

    def put(mask, uu, vv, ww):
        nonlocal u, v, w, inside
        u = torch.where(mask, uu, u); v = torch.where(mask, vv, v); w = torch.where(mask, ww, w)
        inside = inside & ~mask

    # Apply regions in reverse order of the scalar code's early returns, so the first match wins.
    t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6)).where(((d4 - d3) + (d5 - d6)).abs() > 1e-30, torch.ones_like(d4))
    put((va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0), torch.zeros_like(u), 1 - t_bc, t_bc)
    t_ac = d2 / (d2 - d6).where((d2 - d6).abs() > 1e-30, torch.ones_like(d2))
    put((vb <= 0) & (d2 >= 0) & (d6 <= 0), 1 - t_ac, torch.zeros_like(u), t_ac)
    put((d6 >= 0) & (d5 <= d6), torch.zeros_like(u), torch.zeros_like(u), torch.ones_like(u))
    t_ab = d1 / (d1 - d3).where((d1 - d3).abs() > 1e-30, torch.ones_like(d1))
    put((vc <= 0) & (d1 >= 0) & (d3 <= 0), 1 - t_ab, t_ab, torch.zeros_like(u))
    put((d3 >= 0) & (d4 <= d3), torch.zeros_like(u), torch.ones_like(u), torch.zeros_like(u))
    put((d1 <= 0) & (d2 <= 0), torch.ones_like(u), torch.zeros_like(u), torch.zeros_like(u))
    return torch.stack([u, v, w], dim=-1), inside


def _normals(a, b, c):
    n = torch.linalg.cross(b - a, c - a)
    return n / torch.linalg.vector_norm(n, dim=-1, keepdim=True).clamp_min(1e-20)


def exclusion_mask(sim) -> np.ndarray:
    """`[V, F]` bool: vertex-triangle pairs never tested (the triangle contains the vertex or lies
    inside its 1-ring on its layer or across a seam), the kernel's rule."""
    t = sim.template
    coords = t.grid_coords
    fc = coords[t.faces]  # [F, 3, 3]
    li, ri, ci = coords[:, 0][:, None, None], coords[:, 1][:, None, None], coords[:, 2][:, None, None]
    cheb = np.maximum(np.abs(fc[None, :, :, 1] - ri), np.abs(fc[None, :, :, 2] - ci))  # [V, F, 3]
    same = fc[None, :, :, 0] == li
    seam = sim.seam_vertex
    both_seam = seam[:, None, None] & seam[t.faces][None]
    inner = (same | both_seam) & (cheb <= 1)
    contains = (t.faces[None, :, :] == np.arange(t.n_vertices)[:, None, None]).any(-1)
    return inner.all(-1) | contains


def run_torch(sim, x_np: np.ndarray, v_np: np.ndarray, traj):
    """Run `ClothSimulator.run` on `sim.device` with torch; returns a SimResult."""

    dev = torch.device(sim.device)
    dtype = torch.float64 if dev.type == "cpu" else torch.float32
    t, p, st = sim.template, sim.params, sim.step
    B, V = x_np.shape[0], x_np.shape[1]
    L, R, C = t.layers, t.rows, t.cols
    k = sim.spring_constants()
    dx, dy = sim.spacing
    h = st.frame_dt / st.substeps
    h2 = h * h
    a_stretch, a_shear = 1.0 / (k["stretch"] * h2), 1.0 / (k["shear"] * h2)
    a_compress = 1.0 / (k["compress"] * h2)
    a_bend_w = 1.0 / (k["bend_warp"] * h2) if k["bend_warp"] > 0 else 1e30
    a_bend_f = 1.0 / (k["bend_weft"] * h2) if k["bend_weft"] > 0 else 1e30
    a_stitch = 1.0 / (k["stitch"] * h2)
    floor_z = p.table_height + 0.5 * p.thickness
    drag_factor = 0.5 * AIR_DENSITY_KG_M3 * p.air_drag / p.areal_density
    T = traj.positions.shape[2]
    G = traj.positions.shape[1]

    x = torch.tensor(x_np, dtype=dtype, device=dev)
    vel = torch.tensor(v_np, dtype=dtype, device=dev)
    inv_mass = torch.tensor(sim.inv_mass, dtype=dtype, device=dev)
    w = inv_mass.expand(B, V).clone()
    rest = torch.tensor(sim.rest_vertices, dtype=dtype, device=dev)
    gpos = torch.tensor(traj.positions, dtype=dtype, device=dev)
    gact = torch.tensor(traj.active, device=dev)
    gver = torch.tensor(traj.vertices, device=dev)
    lengths = torch.tensor(traj.lengths, device=dev)
    totals = lengths + torch.tensor(traj.settle_frames, device=dev)
    faces = torch.tensor(t.faces, device=dev)
    stitches = torch.tensor(t.stitches, device=dev)
    excluded = torch.tensor(exclusion_mask(sim), device=dev)
    bidx = torch.arange(B, device=dev)

    held = torch.zeros(B, G, dtype=torch.bool, device=dev)
    offsets = torch.zeros(B, G, gver.shape[2], 3, dtype=dtype, device=dev)
    running = torch.ones(B, dtype=torch.bool, device=dev)
    status = torch.zeros(B, dtype=torch.int64, device=dev)
    frames = torch.zeros(B, dtype=torch.int64, device=dev)
    contacts = torch.zeros(B, dtype=torch.int64, device=dev)
    calm = torch.zeros(B, dtype=torch.int64, device=dev)
    x_check = x.clone()
    x_build = x.clone()
    skin = torch.zeros(B, dtype=dtype, device=dev)
    built = False
    cand = None
    vmax_prev = torch.linalg.vector_norm(vel, dim=-1).amax(-1)
    valid_g = gver >= 0  # [B, G, K]
    safe_g = gver.clamp_min(0)

    frame = 0
    total_max = int(totals.max().item()) if B else 0
    while frame < total_max and bool(running.any()):
        on = (frame < lengths)[:, None] & gact[:, :, min(frame, T - 1)] if T else torch.zeros_like(held)
        grab = on & ~held
        release = held & ~on
        if bool(grab.any()):
            here = gpos[:, :, min(frame, T - 1)]  # [B, G, 3]
            xv = x[bidx[:, None, None], safe_g]  # [B, G, K, 3]
            offsets = torch.where(grab[..., None, None], xv - here[:, :, None], offsets)
        if bool((grab | release).any()):
            for g in range(G):
                for kk in range(gver.shape[2]):
                    m = valid_g[:, g, kk]
                    vi = safe_g[:, g, kk]
                    cur = w[bidx, vi]
                    w[bidx, vi] = torch.where(m & grab[:, g], torch.zeros_like(cur),
                                              torch.where(m & release[:, g], inv_mass[vi], cur))
        held = (held | grab) & ~release
        x_frame, v_frame = x.clone(), vel.clone()
        normals = _vertex_normals(x.view(B, L, R, C, 3)).reshape(B, V, 3)
        if st.self_collision:
            # Displacement since the build relative to the cloth's common translation (the centre
            # of the displacements' bounding box), as the CPU kernel measures it.
            disp = x - x_build
            common = 0.5 * (disp.amin(1, keepdim=True) + disp.amax(1, keepdim=True))
            moved = torch.linalg.vector_norm(disp - common, dim=-1).amax(-1)
            step_reach = vmax_prev * st.frame_dt
            need = (moved + step_reach > 0.5 * skin) | (not built)
            if bool(need.any()):
                skin = torch.where(need, (2.0 * step_reach + 1e-3).clamp(1e-3, st.collision_margin), skin)
                cand = _find_candidates(x, faces, excluded, p.thickness + skin, dx, dy)
                x_build = x.clone()
                built = True
                contacts = torch.maximum(contacts, torch.bincount(cand[0], minlength=B))
        f0 = max(frame - 1, 0)
        for s in range(st.substeps):
            frac = (s + 1.0) / st.substeps
            xprev = x.clone()
            free = w > 0
            vn = (vel * normals).sum(-1, keepdim=True)
            cut = (drag_factor * vn.abs() * h).clamp(max=1.0)
            vd = vel - cut * vn * normals
            vd[..., 2] -= p.gravity * h
            vel = torch.where(free[..., None], vd * (1.0 - p.damping * h), vel)
            x = x + torch.where(free[..., None], vel * h, torch.zeros_like(vel))
            if bool(held.any()):
                target = ((1.0 - frac) * gpos[:, :, min(f0, T - 1)] + frac * gpos[:, :, min(frame, T - 1)])
                tgt = target[:, :, None] + offsets  # [B, G, K, 3]
                m = (held[..., None] & valid_g)
                for g in range(G):
                    for kk in range(gver.shape[2]):
                        mm = m[:, g, kk]
                        vi = safe_g[:, g, kk]
                        x[bidx, vi] = torch.where(mm[:, None], tgt[:, g, kk], x[bidx, vi])
            xg = x.view(B, L, R, C, 3)
            wg = w.view(B, L, R, C, 1)
            if s == 0:
                rests = crease_rest(xg, dx, dy, p.crease) if p.crease > 0 else None
            solve_springs(xg, wg, dx, dy, a_stretch, a_shear, a_bend_w, a_bend_f, p.thickness, a_compress, rests)
            if stitches.shape[0]:
                i0, i1 = stitches[:, 0], stitches[:, 1]
                a, b = x[:, i0], x[:, i1]
                wa, wb = w[:, i0, None], w[:, i1, None]
                _distance(a, b, wa, wb, t.layer_gap, a_stitch)
                x[:, i0], x[:, i1] = a, b
            for g in range(G):
                anchor = safe_g[:, g, 0]
                mg = held[:, g] & valid_g[:, g, 0]
                if bool(mg.any()):
                    x = _long_range_attach(x, w, rest, anchor, mg, t.n_grid)
            if cand is not None and cand[0].numel():
                x = _resolve_contacts(x, xprev, w, faces, cand, p.thickness, p.self_friction)
            below = (x[..., 2] < floor_z) & (w > 0)
            pen = (floor_z - x[..., 2]).clamp_min(0)
            x[..., 2] = torch.where(below, torch.full_like(pen, floor_z), x[..., 2])
            tang = x[..., :2] - xprev[..., :2]
            tl = torch.linalg.vector_norm(tang, dim=-1)
            f = torch.where(tl < p.friction * pen, torch.ones_like(tl), p.friction * pen / tl.clamp_min(1e-30))
            f = torch.where(below & (tl > 0), f, torch.zeros_like(f))
            x[..., :2] = x[..., :2] - f[..., None] * tang
            # A vertex that began the substep inside the table is lifted without gaining speed.
            z0 = torch.where(below & (xprev[..., 2] < floor_z), torch.full_like(pen, floor_z), xprev[..., 2])
            vel = torch.cat([x[..., :2] - xprev[..., :2], (x[..., 2] - z0)[..., None]], dim=-1) / h
        if p.internal_damping > 0:
            vel = _smooth_velocities(vel.view(B, L, R, C, 3), w.view(B, L, R, C),
                                     min(1.0, p.internal_damping * st.frame_dt)).reshape(B, V, 3)
        # Cloths that have finished keep their state.
        x = torch.where(running[:, None, None], x, x_frame)
        vel = torch.where(running[:, None, None], vel, v_frame)
        frames = frames + running.long()
        frame += 1
        finite = torch.isfinite(x).all(-1).all(-1) & torch.isfinite(vel).all(-1).all(-1)
        newly_bad = running & ~finite
        status = torch.where(newly_bad, torch.ones_like(status), status)
        xg = x.view(B, L, R, C, 3)
        eh = torch.linalg.vector_norm(xg[:, :, :, 1:] - xg[:, :, :, :-1], dim=-1) / dx - 1
        ev = torch.linalg.vector_norm(xg[:, :, 1:] - xg[:, :, :-1], dim=-1) / dy - 1
        strain = torch.maximum(eh.abs().flatten(1).amax(-1), ev.abs().flatten(1).amax(-1))
        exploded = running & finite & (strain > sim.strain_limit)
        status = torch.where(exploded, torch.full_like(status, 2), status)
        running = running & finite & ~exploded & (frames < totals)
        vmax_prev = torch.nan_to_num(torch.linalg.vector_norm(vel, dim=-1).amax(-1), nan=0.0)
        if bool(held.any()):
            gstep = torch.linalg.vector_norm(gpos[:, :, min(frame, T - 1)] - gpos[:, :, min(frame - 1, T - 1)], dim=-1)
            vmax_prev = torch.maximum(vmax_prev, (2.0 * gstep / st.frame_dt * held).amax(-1))
        if sim.settle_dist > 0:
            after = frames >= lengths
            at_end = frames == (lengths - 1)
            x_check = torch.where((at_end | (lengths == 0))[:, None, None], x, x_check)
            calm = torch.where(after & running, calm + 1, calm)
            check = running & after & (calm >= sim.settle_window)
            moved = torch.linalg.vector_norm(x - x_check, dim=-1)
            rest_now = check & (moved.mean(-1) < sim.settle_dist) & (moved.amax(-1) < 10.0 * sim.settle_dist)
            running = running & ~rest_now
            again = check & ~rest_now
            calm = torch.where(again, torch.zeros_like(calm), calm)
            x_check = torch.where(again[:, None, None], x, x_check)
    return SimResult(x.cpu().numpy().astype(np.float64), vel.cpu().numpy().astype(np.float64),
                     frames.cpu().numpy(), status.cpu().numpy(), contacts.cpu().numpy())


def _smooth_velocities(vg, wg, zeta):
    """The kernel's internal damping: velocities relax towards their 4 grid neighbours' mean.

    Shapes: vg `[B, L, R, C, 3]`, wg `[B, L, R, C]` -> `[B, L, R, C, 3]`.
    """
    s = torch.zeros_like(vg)
    n = torch.zeros_like(vg[..., :1])
    one = torch.ones_like(n)
    s[:, :, :, 1:] += vg[:, :, :, :-1]; n[:, :, :, 1:] += one[:, :, :, :-1]
    s[:, :, :, :-1] += vg[:, :, :, 1:]; n[:, :, :, :-1] += one[:, :, :, 1:]
    s[:, :, 1:] += vg[:, :, :-1]; n[:, :, 1:] += one[:, :, :-1]
    s[:, :, :-1] += vg[:, :, 1:]; n[:, :, :-1] += one[:, :, 1:]
    out = vg + zeta * (s / n - vg)
    return torch.where((wg > 0)[..., None], out, vg)


def _vertex_normals(xg):
    """Area-weighted grid normals from central differences (one-sided at the border): `[B, L, R, C, 3]`."""
    R, C = xg.shape[2], xg.shape[3]
    cp = torch.clamp(torch.arange(C, device=xg.device) + 1, max=C - 1)
    cm = torch.clamp(torch.arange(C, device=xg.device) - 1, min=0)
    rp = torch.clamp(torch.arange(R, device=xg.device) + 1, max=R - 1)
    rm = torch.clamp(torch.arange(R, device=xg.device) - 1, min=0)
    u = xg[:, :, :, cp] - xg[:, :, :, cm]
    v = xg[:, :, rp] - xg[:, :, rm]
    n = torch.linalg.cross(u, v)
    ln = torch.linalg.vector_norm(n, dim=-1, keepdim=True)
    up = torch.zeros_like(n); up[..., 2] = 1.0
    return torch.where(ln > 1e-20, n / ln.clamp_min(1e-20), up)


def _long_range_attach(x, w, rest, anchor, mask, n_grid):
    B = x.shape[0]
    layer = anchor // n_grid
    bidx = torch.arange(B, device=x.device)
    xa = x[bidx, anchor]  # [B, 3]
    d = x - xa[:, None]
    length = torch.linalg.vector_norm(d, dim=-1)
    limit = torch.linalg.vector_norm((rest[None, :, :2] - rest[anchor][:, None, :2]), dim=-1)
    vid = torch.arange(x.shape[1], device=x.device)
    same = (vid[None] // n_grid) == layer[:, None]
    act = mask[:, None] & same & (w > 0) & (length > limit) & (length > 0)
    s = torch.where(act, (limit - length) / length.clamp_min(1e-30), torch.zeros_like(length))
    return x + s[..., None] * d


def _find_candidates(x, faces, excluded, radius, dx, dy):
    """Vertex-triangle pairs closer than radius[b]: (b, v, t, side) index tensors."""
    B, V, _ = x.shape
    tri = x[:, faces]  # [B, F, 3, 3]
    centroid = tri.mean(2)
    circum = torch.linalg.vector_norm(tri - centroid[:, :, None], dim=-1).amax(-1)  # [B, F]
    out_b, out_v, out_t = [], [], []
    chunk = max(1, int(2e7 // (V * faces.shape[0])))
    for b0 in range(0, B, chunk):
        sl = slice(b0, min(B, b0 + chunk))
        dist = torch.cdist(x[sl], centroid[sl])  # [b, V, F]
        near = (dist < radius[sl, None, None] + circum[sl, None]) & ~excluded[None]
        bb, vv, tt = torch.nonzero(near, as_tuple=True)
        out_b.append(bb + b0); out_v.append(vv); out_t.append(tt)
    bb, vv, tt = torch.cat(out_b), torch.cat(out_v), torch.cat(out_t)
    a, b, c = x[bb, faces[tt, 0]], x[bb, faces[tt, 1]], x[bb, faces[tt, 2]]
    p = x[bb, vv]
    bary, _ = _closest_on_triangles(p, a, b, c)
    q = bary[:, 0:1] * a + bary[:, 1:2] * b + bary[:, 2:3] * c
    e = p - q
    keep = torch.linalg.vector_norm(e, dim=-1) <= radius[bb]
    n = _normals(a, b, c)
    side = torch.where((e * n).sum(-1) >= 0, 1.0, -1.0).to(x.dtype)
    return bb[keep], vv[keep], tt[keep], side[keep]


def _resolve_contacts(x, xprev, w, faces, cand, thickness, mu):
    bb, vv, tt, side = cand
    ia, ib, ic = faces[tt, 0], faces[tt, 1], faces[tt, 2]
    p, a, b, c = x[bb, vv], x[bb, ia], x[bb, ib], x[bb, ic]
    bary, inside = _closest_on_triangles(p, a, b, c)
    u, v_, w_ = bary[:, 0:1], bary[:, 1:2], bary[:, 2:3]
    q = u * a + v_ * b + w_ * c
    e = p - q
    n_face = _normals(a, b, c) * side[:, None]
    dist_e = torch.linalg.vector_norm(e, dim=-1, keepdim=True)
    n = torch.where(inside[:, None], n_face, e / dist_e.clamp_min(1e-12))
    dist = torch.where(inside[:, None], (e * n_face).sum(-1, keepdim=True), dist_e)
    pen = (thickness - dist).clamp_min(0)
    wi = w[bb, vv][:, None]
    wa, wb, wc = w[bb, ia][:, None] * u, w[bb, ib][:, None] * v_, w[bb, ic][:, None] * w_
    denom = wi + wa * u + wb * v_ + wc * w_
    ok = (pen > 0) & (denom > 0) & (inside[:, None] | (dist_e > 1e-12))
    lam = torch.where(ok, pen / denom.clamp_min(1e-30), torch.zeros_like(pen))
    r = (p - xprev[bb, vv]) - (u * (a - xprev[bb, ia]) + v_ * (b - xprev[bb, ib]) + w_ * (c - xprev[bb, ic]))
    tang = r - (r * n).sum(-1, keepdim=True) * n
    tl = torch.linalg.vector_norm(tang, dim=-1, keepdim=True)
    f = torch.where(tl < mu * pen, torch.ones_like(tl), mu * pen / tl.clamp_min(1e-30))
    f = torch.where(ok & (tl > 1e-12), f, torch.zeros_like(f))
    d = lam * n - f / denom.clamp_min(1e-30) * tang
    B, V, _ = x.shape
    flat = (bb * V)
    delta = torch.zeros(B * V, 3, dtype=x.dtype, device=x.device)
    count = torch.zeros(B * V, dtype=x.dtype, device=x.device)
    hit = ok[:, 0].to(x.dtype)
    delta.index_add_(0, flat + vv, wi * d)
    delta.index_add_(0, flat + ia, -wa * d)
    delta.index_add_(0, flat + ib, -wb * d)
    delta.index_add_(0, flat + ic, -wc * d)
    for idx in (vv, ia, ib, ic):
        count.index_add_(0, flat + idx, hit)
    delta = delta / count.clamp_min(1.0)[:, None]
    return x + delta.view(B, V, 3)
