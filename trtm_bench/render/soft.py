"""Top-view rasterisation in torch, batched on any device: a hard z-buffer and a soft,
differentiable silhouette/depth (SoftRas-style aggregation) for the reconstruction losses.

Vertices come in the registered image-centred frame (`Registration.to_frame`, metres) and are
projected by the same pinhole as `render.registration`; pixels follow `raster.TopView` (rows grow
as y falls). The dense pixel x triangle evaluation is chunked over pixels; chunks of about 2^20
pixel-triangle pairs keep each intermediate at 4 MB. On this project's CPU repeated calls run 1.1-3x
faster than with one block of 2^24, though a first call at a new size can be slower
(`trtm-bench bench losses` measures the two side by side).
"""

from __future__ import annotations

import math

import torch


def project(vertices_f: torch.Tensor, pixel: float, image_px: int, camera_height: float = math.inf):
    """Continuous pixel coordinates (col, row) and the z-buffer key of each vertex.

    The key is the height (orthographic) or 1 / (D - z) (pinhole), both growing towards the camera.

    Shapes: vertices_f `[B, V, 3]` -> uv `[B, V, 2]`, key `[B, V]`.
    """
    z = vertices_f[..., 2]
    if math.isinf(camera_height):
        mag, key = torch.ones_like(z), z
    else:
        mag = camera_height / (camera_height - z)
        key = 1.0 / (camera_height - z)
    half = image_px / 2.0
    col = half + vertices_f[..., 0] * mag / pixel
    row = half - vertices_f[..., 1] * mag / pixel
    return torch.stack([col, row], dim=-1), key


def _edge_terms(uv: torch.Tensor, faces: torch.Tensor):
    tri = uv[:, faces]  # [B, F, 3, 2]
    a, b, c = tri[:, :, 0], tri[:, :, 1], tri[:, :, 2]
    area = (b[..., 0] - a[..., 0]) * (c[..., 1] - a[..., 1]) - (c[..., 0] - a[..., 0]) * (b[..., 1] - a[..., 1])
    return a, b, c, area


def _pixel_centres(image_px: int, device, dtype):
    r = torch.arange(image_px, device=device, dtype=dtype) + 0.5
    rows, cols = torch.meshgrid(r, r, indexing="ij")
    return torch.stack([cols.reshape(-1), rows.reshape(-1)], dim=-1)  # [P, 2] (u, v)


def rasterize(vertices_f: torch.Tensor, faces: torch.Tensor, pixel: float, image_px: int,
              camera_height: float = math.inf, sigma: float | None = None, gamma: float = 1e-3,
              max_elements: int = 2 ** 20, heights: bool = True):
    """Heights (m) and silhouettes of meshes seen from the top.

    Hard (`sigma=None`): a z-buffer, heights -inf off the cloth and a {0, 1} silhouette; equal to the
    CPU kernel `raster.height_map` up to pixel-centre ties. Soft (`sigma` in pixels): each triangle
    covers a pixel with probability sigmoid(d / sigma), d the signed distance (px) to its nearest
    edge (positive inside); silhouette = 1 - prod(1 - p), and height = the coverage- and
    nearness-weighted mean (softmax of log p + key / gamma) times the silhouette, so it fades to 0
    off the cloth. Differentiable. `heights=False` (soft only) skips the heights, which the silhouette does
    not depend on, and returns None for them (the silhouette losses' case: the same silhouette, less work).

    Shapes: vertices_f `[B, V, 3]`, faces `[F, 3]` -> heights `[B, H, W]`, silhouette `[B, H, W]`.
    """
    B = vertices_f.shape[0]
    F = faces.shape[0]
    uv, key = project(vertices_f, pixel, image_px, camera_height)
    a, b, c, area = _edge_terms(uv, faces)
    sign = torch.sign(area).unsqueeze(-1)  # orientation, so "inside" is positive either way
    keys = key[:, faces]  # [B, F, 3]
    centres = _pixel_centres(image_px, vertices_f.device, vertices_f.dtype)
    chunk = max(1, max_elements // max(1, B * F))
    if sigma is None and not heights:
        raise ValueError("rasterize: heights=False is for the soft silhouette (give sigma)")
    key_chunks, sils = [], []
    for p0 in range(0, centres.shape[0], chunk):
        p = centres[p0:p0 + chunk]  # [P, 2]
        pu, pv = p[:, 0].view(1, 1, -1), p[:, 1].view(1, 1, -1)

        def edge(e0, e1):
            ex, ey = (e1[..., 0] - e0[..., 0]).unsqueeze(-1), (e1[..., 1] - e0[..., 1]).unsqueeze(-1)
            cross = ex * (pv - e0[..., 1].unsqueeze(-1)) - ey * (pu - e0[..., 0].unsqueeze(-1))
            return cross * sign, torch.sqrt(ex * ex + ey * ey).clamp_min(1e-12)

        c0, l0 = edge(b, c)  # opposite vertex a
        c1, l1 = edge(c, a)
        c2, l2 = edge(a, b)
        if sigma is not None:
            dist = torch.minimum(torch.minimum(c0 / l0, c1 / l1), c2 / l2)  # px, >0 inside
            prob = torch.sigmoid(dist / sigma)
            sils.append(1.0 - torch.exp(torch.log1p(-prob.clamp(max=1 - 1e-6)).sum(dim=1)))
            if not heights:
                continue
        denom = (area.abs().unsqueeze(-1)).clamp_min(1e-12)
        w0, w1, w2 = c0 / denom, c1 / denom, c2 / denom  # barycentrics [B, F, P]
        if sigma is None:
            kz = w0 * keys[..., 0:1] + w1 * keys[..., 1:2] + w2 * keys[..., 2:3]
            inside = (w0 >= -1e-9) & (w1 >= -1e-9) & (w2 >= -1e-9) & (area.abs().unsqueeze(-1) > 1e-12)
            best = torch.where(inside, kz, torch.full_like(kz, -math.inf)).amax(dim=1)
            key_chunks.append(best)
            sils.append(inside.any(dim=1).to(vertices_f.dtype))
        else:
            # Outside a triangle its plane extrapolates without bound: take the key at the
            # nearest point of the triangle instead (clamped barycentrics).
            wc = torch.stack([w0, w1, w2], dim=-1).clamp_min(0.0)
            wc = wc / wc.sum(-1, keepdim=True).clamp_min(1e-12)
            kz = (wc * keys.unsqueeze(2)).sum(-1)
            logits = torch.log(prob.clamp_min(1e-12)) + kz / gamma
            weight = torch.softmax(logits, dim=1)
            key_chunks.append((weight * kz).sum(dim=1))
    sil = torch.cat(sils, dim=-1).view(B, image_px, image_px)
    if not heights:
        return None, sil
    key_map = torch.cat(key_chunks, dim=-1).view(B, image_px, image_px)
    if sigma is None:
        covered = torch.isfinite(key_map)
        if math.isinf(camera_height):
            h = key_map
        else:
            h = torch.where(covered, camera_height - 1.0 / torch.where(covered, key_map, torch.ones_like(key_map)),
                            key_map)
        return h, sil
    h = key_map if math.isinf(camera_height) else camera_height - 1.0 / key_map.clamp_min(1e-6)
    # Off the cloth the height fades to 0 with the coverage.
    return h * sil, sil
