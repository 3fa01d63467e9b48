"""Reconstruction metrics of the paper (Eq. 9-12, Sec. V-A, Table 1) and the manipulation scores.

Every function returns one value per sample (`[B]`), so means and bootstrap intervals are taken
by the caller; inputs may be numpy arrays or torch tensors (computed in float64 torch on CPU).
Positions are metres in one frame (the registered image-centred frame, z up, table at z = 0);
results are in the units of Table 1: mm for positions, % for flags and silhouettes.

- L_vtx,f / L_key,f: the share of vertices / keypoints whose visible flag (Eq. 7) is wrong, %.
- L_vtx,p / L_key,p: Eq. 9 / 10, the mean over vertices of the L1 norm |dx| + |dy| + |dz|, mm;
  `coordinate_mean=True` averages over x, y, z too (1/3 of that): the authors' code computes the
  paper's numbers so (torch's L1Loss over vertices and coordinates), and `eval.evaluate` reports
  position errors this way by default so that Table 1 compares like with like.
- L_sil: Eq. 11, sum_p (S~_p - S^_p)^2 / ||S^||^2, %; for binary silhouettes the pixels where
  exactly one of the two is cloth, over the observed cloth area. It, coverage and silhouette
  similarity (the manipulation scores) are `eval.silhouette`'s, the toolkit's one copy of each.
- L_cham: the square root of Eq. 12 (the mean over observed depth points of the squared distance to
  the nearest predicted vertex), so that it is a length in mm as Table 1 prints it.
- T_loss: Eq. 8 without L_vtx,p and L_regu in the table's units, L_key,p + 0.5 L_sil + 0.5 L_cham;
  this reproduces the paper's own T_loss row from its other rows (e.g. 12.6 + 2.9 + 3.65 = 19.2).

The square template is symmetric under quarter turns, so "corner 0" of a prediction may be any
corner of the labelled cloth: position metrics take, per sample, the best of the template's
re-indexings (`model.symmetry.grid_rotations`), and the flag error of the same metric family is
counted under that same re-indexing (never chosen separately, which would flatter it).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from scipy.spatial import cKDTree

from trtm_bench.eval.silhouette import (
    as_bool_tensor as _b,
    as_float64_tensor as _t,
    best_silhouette_similarity,
    coverage,
    silhouette_error,
    silhouette_similarity,
)
from trtm_bench.model.symmetry import grid_rotations

__all__ = [
    "T_LOSS_WEIGHTS", "METRICS", "UNITS", "PairMetrics", "flag_error", "position_error_mm", "square_symmetries",
    "best_reindexing", "vertex_metrics", "keypoint_metrics", "silhouette_error", "chamfer_mm", "t_loss",
    # the measures on silhouettes, `eval.silhouette`'s
    "coverage", "silhouette_similarity", "best_silhouette_similarity",
]

# Eq. 8 weights that T_loss keeps (lambda_s, lambda_c; lambda_k = 1).
T_LOSS_WEIGHTS = {"L_key_p": 1.0, "L_sil": 0.5, "L_cham": 0.5}
METRICS = ("L_vtx_f", "L_vtx_p", "L_key_f", "L_key_p", "L_sil", "L_cham", "T_loss")
UNITS = {"L_vtx_f": "%", "L_vtx_p": "mm", "L_key_f": "%", "L_key_p": "mm", "L_sil": "%", "L_cham": "mm",
         "T_loss": "mm + 0.5 % + 0.5 mm"}


def _masked_mean(values: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
    """Mean over the last axis where `mask`; NaN where a row has no valid entry. `[B, K]` -> `[B]`."""
    if mask is None:
        return values.mean(-1)
    m = mask.to(values.dtype)
    n = m.sum(-1)
    out = (torch.where(mask, values, torch.zeros_like(values))).sum(-1) / n.clamp_min(1.0)
    return torch.where(n > 0, out, torch.full_like(out, float("nan")))


def flag_error(pred_visible, gt_visible, mask=None) -> torch.Tensor:
    """Returns the share of wrong visible flags per sample, % (L_vtx,f / L_key,f).

    Shapes: pred_visible, gt_visible `[B, K]` bool, mask `[B, K]` bool (flags known) -> `[B]`.
    """
    p, g = _b(pred_visible), _b(gt_visible)
    if p.shape != g.shape:
        raise ValueError(f"flag shapes differ: prediction {tuple(p.shape)}, ground truth {tuple(g.shape)}")
    return 100.0 * _masked_mean((p != g).double(), None if mask is None else _b(mask))


def position_error_mm(pred_m, gt_m, mask=None, coordinate_mean: bool = False) -> torch.Tensor:
    """Returns the mean per-point L1 distance per sample, mm (Eq. 9 / 10).

    The L1 norm sums |dx| + |dy| + |dz|; `coordinate_mean` divides by 3 (the authors' code).
    Points where `mask` is False (or the ground truth is NaN) are left out; a sample with none is NaN.

    Shapes: pred_m, gt_m `[B, K, 3]` metres, mask `[B, K]` bool -> `[B]` mm.
    """
    p, g = _t(pred_m), _t(gt_m)
    if p.shape != g.shape:
        raise ValueError(f"point shapes differ: prediction {tuple(p.shape)}, ground truth {tuple(g.shape)}")
    valid = torch.isfinite(g).all(-1)
    if mask is not None:
        valid &= _b(mask)
    d = (p - torch.nan_to_num(g)).abs().sum(-1)
    if coordinate_mean:
        d = d / p.shape[-1]
    return 1000.0 * _masked_mean(d, valid)


def square_symmetries(n_vertices: int) -> torch.Tensor:
    """Returns the re-indexings of a square grid template under quarter turns: `[4, V]` int64."""
    side = int(round(n_vertices ** 0.5))
    if side * side != n_vertices:
        raise ValueError(f"a square grid template needs a square vertex count, got {n_vertices}")
    return grid_rotations(side)


def best_reindexing(pred_m, gt_m, symmetries: torch.Tensor, subset=None, mask=None,
                    coordinate_mean: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
    """Returns, per sample, the symmetry re-indexing of the prediction with the least position error.

    `pred[:, symmetries[k]]` is the prediction re-indexed by symmetry k; with `subset` (vertex
    indices, e.g. the keypoints) only those re-indexed vertices are compared with `gt_m`.
    A sample whose error is NaN for every k (nothing labelled) keeps k = 0.

    Shapes: pred_m `[B, V, 3]`, gt_m `[B, K, 3]` (K = V without subset), symmetries `[S, V]`,
    subset `[K]`, mask `[B, K]` -> k `[B]` int64, error `[B]` mm.
    """
    p = _t(pred_m)
    errs = []
    for perm in symmetries:
        cand = p[:, perm]
        if subset is not None:
            cand = cand[:, torch.as_tensor(np.asarray(subset), dtype=torch.int64)]
        errs.append(position_error_mm(cand, gt_m, mask, coordinate_mean))
    stack = torch.stack(errs, dim=1)  # [B, S]
    k = torch.nan_to_num(stack, nan=float("inf")).argmin(dim=1)
    return k, stack[torch.arange(len(k)), k]


def _reindex(x: torch.Tensor, symmetries: torch.Tensor | None, k: torch.Tensor) -> torch.Tensor:
    if symmetries is None:
        return x
    return torch.stack([x[b, symmetries[int(k[b])]] for b in range(x.shape[0])])


@dataclass(frozen=True)
class PairMetrics:
    """Position (mm) and flag (%) errors of one metric family, per sample, and the re-indexing used."""

    position_mm: torch.Tensor   # [B]
    flag_pct: torch.Tensor      # [B]
    symmetry: torch.Tensor      # [B] int64


def vertex_metrics(pred_m, pred_visible, gt_m, gt_visible, symmetries: torch.Tensor | None = None,
                   coordinate_mean: bool = False) -> PairMetrics:
    """Returns L_vtx,p (mm) and L_vtx,f (%) per sample, at the best symmetry re-indexing by L_vtx,p.

    Shapes: pred_m, gt_m `[B, V, 3]` metres; pred_visible, gt_visible `[B, V]` bool; symmetries `[S, V]`.
    """
    p, vis = _t(pred_m), _b(pred_visible)
    if symmetries is None:
        k = torch.zeros(p.shape[0], dtype=torch.int64)
        pos = position_error_mm(p, gt_m, None, coordinate_mean)
    else:
        k, pos = best_reindexing(p, gt_m, symmetries, None, None, coordinate_mean)
    return PairMetrics(pos, flag_error(_reindex(vis, symmetries, k), gt_visible), k)


def keypoint_metrics(pred_m, pred_visible, gt_keypoints_m, gt_keypoints_visible, keypoints,
                     symmetries: torch.Tensor | None = None, position_mask=None, flag_mask=None,
                     coordinate_mean: bool = False) -> PairMetrics:
    """Returns L_key,p (mm) and L_key,f (%) per sample, at the best symmetry re-indexing by L_key,p.

    Labelled real images give 3D positions only of the keypoints seen (NaN rows or `position_mask`
    False elsewhere) but a flag for each: L_key,p averages over the positioned keypoints, L_key,f
    over the flagged ones (`flag_mask`, default all).

    Shapes: pred_m `[B, V, 3]` metres, pred_visible `[B, V]` bool, gt_keypoints_m `[B, 9, 3]`,
    gt_keypoints_visible `[B, 9]` bool, keypoints `[9]` vertex indices, symmetries `[S, V]`,
    position_mask / flag_mask `[B, 9]` bool -> PairMetrics of `[B]`.
    """
    kp = torch.as_tensor(np.asarray(keypoints), dtype=torch.int64)
    p, vis = _t(pred_m), _b(pred_visible)
    if symmetries is None:
        k = torch.zeros(p.shape[0], dtype=torch.int64)
        pos = position_error_mm(p[:, kp], gt_keypoints_m, position_mask, coordinate_mean)
    else:
        k, pos = best_reindexing(p, gt_keypoints_m, symmetries, kp, position_mask, coordinate_mean)
    flags = flag_error(_reindex(vis, symmetries, k)[:, kp], gt_keypoints_visible, flag_mask)
    return PairMetrics(pos, flags, k)


def chamfer_mm(points_m, pred_m, mask=None) -> torch.Tensor:
    """Returns the root of Eq. 12 per sample, mm: sqrt(mean over observed points of the squared
    distance to the nearest predicted vertex). A sample without points, or with a non-finite
    predicted vertex, gives NaN.

    The nearest vertex is found exactly with a k-d tree over the predicted vertices (float64), a
    720 px image having up to ~2e5 cloth pixels: 5-6x faster than the dense distance matrix on
    this project's CPU (`trtm-bench bench losses`).

    Shapes: points_m `[B, N, 3]` metres (padded clouds marked by `mask` `[B, N]` bool),
    pred_m `[B, V, 3]` metres -> `[B]`.
    """
    pts, p = _t(points_m).numpy(), _t(pred_m).numpy()
    m = np.ones(pts.shape[:2], dtype=bool) if mask is None else _b(mask).numpy()
    out = np.full(len(pts), np.nan)
    for i in range(len(pts)):
        cloud = pts[i][m[i]]
        if len(cloud) == 0 or p.shape[1] == 0 or not np.isfinite(p[i]).all():
            continue
        d, _ = cKDTree(p[i]).query(cloud, workers=-1)
        out[i] = 1000.0 * np.sqrt(np.mean(d * d))
    return torch.from_numpy(out)


def t_loss(l_key_p, l_sil, l_cham) -> torch.Tensor:
    """Returns T_loss per sample: L_key,p (mm) + 0.5 L_sil (%) + 0.5 L_cham (mm) (Eq. 8 without
    L_vtx,p and L_regu, as Sec. V-A defines it); NaN where a term is NaN.

    Shapes: `[B]` each -> `[B]`.
    """
    w = T_LOSS_WEIGHTS
    return w["L_key_p"] * _t(l_key_p) + w["L_sil"] * _t(l_sil) + w["L_cham"] * _t(l_cham)
