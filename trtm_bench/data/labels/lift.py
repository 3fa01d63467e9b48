"""Lifting keypoints to 3D: the real images' depth encoding and camera, and each visible keypoint's 3D point
from the cloth depth around it."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from trtm_bench.cloth.templates import ClothTemplate
from trtm_bench.data.images import read_depth_u8
from trtm_bench.render.depth import BACKGROUND, DepthEncoding
from trtm_bench.render.registration import (
    AUTHORS_CAMERA_HEIGHT_EDGES,
    Registration,
    registered_view,
)

# The authors' metric depth scale (render.depth: 255 values per template unit of the 0.30 m square,
# 0.8 * 255 at the table), continuous: real depth images are not quantised like the simulated ones.
REAL_DEPTH_ENCODING = DepthEncoding("authors_real", values_per_m=255.0 / 0.15, table_value=0.8 * 255.0)
DEPTH_WINDOW_PX = 3
MAX_SEARCH_PX = 12


def read_depth(path: str | Path) -> np.ndarray:
    """A release depth PNG as `[H, W]` uint8 (three equal channels required; background 255)."""
    return read_depth_u8(path)


def real_registration(template: ClothTemplate, image_px: int,
                      camera_height_edges: float | None = AUTHORS_CAMERA_HEIGHT_EDGES) -> Registration:
    """Return the camera of a registered real image: image-centred, longest edge = 2/3 of the side."""
    return registered_view(template, image_px, camera_height_edges)


def lift_keypoints(xy: np.ndarray, visible: np.ndarray, depth_u8: np.ndarray, registration: Registration,
                   encoding: DepthEncoding = REAL_DEPTH_ENCODING, window_px: int = DEPTH_WINDOW_PX,
                   max_search_px: int = MAX_SEARCH_PX) -> tuple[np.ndarray, list[int]]:
    """Return the 3D points (m, image-centred frame) of visible keypoints and the ones with no cloth depth.

    Each visible keypoint's height is the median decoded height of cloth pixels within
    `window_px` (Chebyshev distance) of its pixel, the window widened step by step up to
    `max_search_px` if none is found; keypoints without any are returned in the second value.

    Shapes: xy `[K, 2]` (col, row) px, visible `[K]`, depth_u8 `[H, W]` -> `[K, 3]` (nan where hidden).
    """
    heights = encoding.decode(depth_u8)
    cloth = depth_u8 != BACKGROUND
    h, w = depth_u8.shape
    out = np.full((len(xy), 3), np.nan)
    no_depth = []
    for k in np.nonzero(visible)[0]:
        col, row = int(math.floor(xy[k, 0])), int(math.floor(xy[k, 1]))
        z = None
        for radius in range(window_px, max_search_px + 1):
            r0, r1 = max(row - radius, 0), min(row + radius + 1, h)
            c0, c1 = max(col - radius, 0), min(col + radius + 1, w)
            mask = cloth[r0:r1, c0:c1]
            if mask.any():
                z = float(np.median(heights[r0:r1, c0:c1][mask]))
                break
        if z is None:
            no_depth.append(int(k))
            continue
        out[k] = registration.pixel_to_world(np.array([xy[k, 1], xy[k, 0]]), z)
    return out, no_depth
