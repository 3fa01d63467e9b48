"""Trial metrics: top-view coverage and silhouette similarity to a target shape (paper Sec. V-B).

The measures on footprints are `eval.silhouette`'s (`coverage`, `best_silhouette_similarity`); this
module rasterises a mesh's footprint (`render.raster.silhouette`) and places it. Coverage is
FlingBot's: the cloth's top-view footprint over its flat area, on a `COVER_EXTENT_M` square canvas
of `COVER_PIXEL_M` cells. Silhouette similarity is the paper's 1 - L_sil(S_flipped, S_target) with
the authors' silhouette loss sum|S_target - S| / sum S_target. A target (flat, triangle, rectangle)
is a shape, not a pose: the flipped cloth lies wherever and however the fling laid it, so both
silhouettes are centred on their area centroids and the target is turned to the best of `n_angles`
yaw angles first (2 degree steps by default).
"""

from __future__ import annotations

import numpy as np

from trtm_bench.cloth.templates import ClothTemplate
from trtm_bench.eval.silhouette import best_silhouette_similarity, coverage
from trtm_bench.render.raster import TopView, silhouette

TARGETS = ("flat", "triangle", "rectangle")
# Top-view grid of the similarity silhouettes: 4 mm cells (75 across the 0.30 m square).
SIL_PIXEL_M = 0.004
# Coverage canvas: 2 mm cells over 1.2 m x 1.2 m centred at the origin.
COVER_PIXEL_M = 0.002
COVER_EXTENT_M = 1.2


def target_vertices(template: ClothTemplate, target: str, thickness: float = 0.005) -> np.ndarray:
    """The target configuration of the flat template: `[V, 3]` m, centred on the origin.

    flat: the rest mesh; triangle: folded once along a diagonal (y = x); rectangle: folded once
    along the midline y = 0. The folded-over half lies one `thickness` above the other.
    """
    x = template.vertices_rest.copy()
    if target == "flat":
        return x
    if target == "triangle":
        over = x[:, 1] > x[:, 0] + 1e-12
        x[over, 0], x[over, 1] = x[over, 1].copy(), x[over, 0].copy()
    elif target == "rectangle":
        over = x[:, 1] > 1e-12
        x[over, 1] = -x[over, 1]
    else:
        raise ValueError(f"unknown target {target!r}; expected one of {TARGETS}")
    x[over, 2] += thickness
    return x


def _centred_masks(vertices: np.ndarray, faces: np.ndarray, pixel: float, size: int) -> np.ndarray:
    """Top-view silhouettes centred on their area centroids: `[B, V, 3]` -> `[B, size, size]` bool."""
    x = np.array(vertices, dtype=np.float64)
    x[..., :2] -= x[..., :2].mean(axis=1, keepdims=True)
    cam = TopView(size, size, pixel)
    mask = silhouette(x, faces, cam)
    # move each cloth so that its footprint centroid (not its vertex mean) sits at the image centre
    rows = (np.arange(size) + 0.5 - size / 2) * pixel
    area = np.maximum(mask.sum(axis=(1, 2)), 1)
    cy = -(mask.sum(axis=2) * rows).sum(axis=1) / area
    cx = (mask.sum(axis=1) * rows).sum(axis=1) / area
    x[..., 0] -= cx[:, None]
    x[..., 1] -= cy[:, None]
    return silhouette(x, faces, cam)


def target_masks(template: ClothTemplate, target: str, n_angles: int = 180, pixel: float = SIL_PIXEL_M,
                 size: int | None = None) -> np.ndarray:
    """The target's centred silhouette at `n_angles` yaw angles over a full turn, in top-view cells of
    `pixel` m: `[n_angles, S, S]` bool (S = `size`, by default covering the template's diagonal twice)."""
    size = size or _size(template, pixel)
    x = target_vertices(template, target)
    angles = 2 * np.pi * np.arange(n_angles) / n_angles
    c, s = np.cos(angles), np.sin(angles)
    rot = np.zeros((n_angles, 3, 3))
    rot[:, 0, 0], rot[:, 0, 1], rot[:, 1, 0], rot[:, 1, 1], rot[:, 2, 2] = c, -s, s, c, 1.0
    turned = np.einsum("aij,vj->avi", rot, x)
    return _centred_masks(turned, template.faces, pixel, size)


def _size(template: ClothTemplate, pixel: float) -> int:
    return int(np.ceil(2.0 * np.hypot(template.size_x, template.size_y) / pixel))


def silhouette_similarity(vertices: np.ndarray, template: ClothTemplate, target: str | np.ndarray,
                          pixel: float = SIL_PIXEL_M, n_angles: int = 180) -> np.ndarray:
    """1 - L_sil(S, S_target) of every cloth, at the best yaw of the target: `[B]` (or scalar).

    `target` is a target name or precomputed `target_masks` (`[A, S, S]`). L_sil = sum|S_t - S| /
    sum S_t (the authors' silhouette loss), so a perfect match scores 1 and the score falls below 0
    only for a footprint far larger than, or disjoint from, the target's.

    Shapes: vertices `[B, V, 3]` or `[V, 3]` (m) -> `[B]` or scalar.
    """
    single = np.ndim(vertices) == 2
    x = np.asarray(vertices, dtype=np.float64)[None] if single else np.asarray(vertices, dtype=np.float64)
    masks_t = target_masks(template, target, n_angles, pixel) if isinstance(target, str) else np.asarray(target, bool)
    masks = _centred_masks(x, template.faces, pixel, masks_t.shape[-1])
    out = best_silhouette_similarity(masks, masks_t).numpy()
    return out[0] if single else out


def cloth_coverage(vertices: np.ndarray, template: ClothTemplate, pixel: float = COVER_PIXEL_M,
                   extent: float = COVER_EXTENT_M) -> np.ndarray:
    """Top-view footprint over the flat area (FlingBot's coverage, `eval.silhouette.coverage`) on an
    `extent` x `extent` m canvas of `pixel` m cells centred at the origin.

    Shapes: vertices `[B, V, 3]` or `[V, 3]` (m) -> `[B]` or scalar.
    """
    single = np.ndim(vertices) == 2
    x = np.asarray(vertices, dtype=np.float64)
    n = int(round(extent / pixel))
    footprint = silhouette(x[None] if single else x, template.faces, TopView(n, n, pixel))
    out = coverage(footprint, pixel, template.area).numpy()
    return out[0] if single else out
