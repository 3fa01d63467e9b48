"""Top-view z-buffer rasteriser of triangle meshes (orthographic camera looking down -z): heights and
footprints."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit, prange


@dataclass(frozen=True)
class TopView:
    """An orthographic top-view camera.

    Pixel (row, col) centre sits at x = cx + (col + 0.5 - W/2) * pixel, y = cy - (row + 0.5 - H/2) * pixel,
    so image rows grow as y falls (the authors' row = 360 - 240 y).

    Args:
        height_px, width_px: image size.
        pixel: pixel side, m.
        cx, cy: world xy of the image centre, m.
    """

    height_px: int
    width_px: int
    pixel: float
    cx: float = 0.0
    cy: float = 0.0

    def pixel_area(self) -> float:
        return self.pixel * self.pixel


@njit(parallel=True, cache=True)
def _raster_batch(vertices, faces, H, W, pixel, cx, cy, out):
    for b in prange(vertices.shape[0]):
        img = out[b]
        for t in range(faces.shape[0]):
            i0 = faces[t, 0]; i1 = faces[t, 1]; i2 = faces[t, 2]
            # to continuous pixel coordinates (u = column, v = row)
            u0 = (vertices[b, i0, 0] - cx) / pixel + W / 2.0; v0 = (cy - vertices[b, i0, 1]) / pixel + H / 2.0
            u1 = (vertices[b, i1, 0] - cx) / pixel + W / 2.0; v1 = (cy - vertices[b, i1, 1]) / pixel + H / 2.0
            u2 = (vertices[b, i2, 0] - cx) / pixel + W / 2.0; v2 = (cy - vertices[b, i2, 1]) / pixel + H / 2.0
            z0 = vertices[b, i0, 2]; z1 = vertices[b, i1, 2]; z2 = vertices[b, i2, 2]
            area = (u1 - u0) * (v2 - v0) - (u2 - u0) * (v1 - v0)
            if abs(area) < 1e-12:
                continue
            cmin = max(int(math.floor(min(u0, u1, u2) - 0.5)), 0)
            cmax = min(int(math.ceil(max(u0, u1, u2) - 0.5)), W - 1)
            rmin = max(int(math.floor(min(v0, v1, v2) - 0.5)), 0)
            rmax = min(int(math.ceil(max(v0, v1, v2) - 0.5)), H - 1)
            inv = 1.0 / area
            for r in range(rmin, rmax + 1):
                pv = r + 0.5
                for c in range(cmin, cmax + 1):
                    pu = c + 0.5
                    w0 = ((u1 - pu) * (v2 - pv) - (u2 - pu) * (v1 - pv)) * inv
                    w1 = ((u2 - pu) * (v0 - pv) - (u0 - pu) * (v2 - pv)) * inv
                    w2 = 1.0 - w0 - w1
                    if w0 < -1e-9 or w1 < -1e-9 or w2 < -1e-9:
                        continue
                    z = w0 * z0 + w1 * z1 + w2 * z2
                    if z > img[r, c]:
                        img[r, c] = z


def height_map(vertices: np.ndarray, faces: np.ndarray, camera: TopView) -> np.ndarray:
    """Height of the top surface under every pixel, -inf where no triangle covers it.

    Shapes: vertices `[B, V, 3]` or `[V, 3]` -> `[B, H, W]` or `[H, W]` float64 (metres).
    """
    single = vertices.ndim == 2
    v = np.ascontiguousarray(vertices[None] if single else vertices, dtype=np.float64)
    out = np.full((v.shape[0], camera.height_px, camera.width_px), -np.inf)
    _raster_batch(v, np.ascontiguousarray(faces, dtype=np.int64), camera.height_px, camera.width_px,
                  float(camera.pixel), float(camera.cx), float(camera.cy), out)
    return out[0] if single else out


def silhouette(vertices: np.ndarray, faces: np.ndarray, camera: TopView) -> np.ndarray:
    """The top-view footprint: True where a triangle covers the pixel's centre.

    The measures on footprints (coverage, silhouette similarity) are `eval.silhouette`'s.

    Shapes: vertices `[B, V, 3]` or `[V, 3]` (m) -> `[B, H, W]` or `[H, W]` bool.
    """
    return np.isfinite(height_map(vertices, faces, camera))
