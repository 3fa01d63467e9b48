"""The measures on top-view silhouettes, the toolkit's one copy of each (numpy arrays or torch
tensors in, float64 torch on the CPU out, one value per sample):

- `silhouette_error`: L_sil, Eq. 11, sum_p (S~_p - S^_p)^2 / ||S^||^2 in % (Table 1);
- `silhouette_similarity`: 1 - L_sil as a fraction, the paper's triangle / rectangle target score
  (Sec. V-B), and `best_silhouette_similarity`, its best over a set of target poses;
- `coverage`: footprint over the flat area (FlingBot's), the flat-target score.

Silhouettes from meshes are `render.raster.silhouette`'s; `manip.metrics` places a trial's cloth
and its target and scores them here, `eval.metrics` the reconstructions of Table 1.
"""

from __future__ import annotations

import numpy as np
import torch


def as_float64_tensor(x) -> torch.Tensor:
    """`x` (a numpy array or a torch tensor) as a float64 torch tensor on the CPU, detached."""
    return x.detach().to("cpu", torch.float64) if isinstance(x, torch.Tensor) else torch.as_tensor(
        np.asarray(x, dtype=np.float64))


def as_bool_tensor(x) -> torch.Tensor:
    """`x` (a numpy array or a torch tensor) as a bool torch tensor on the CPU, detached."""
    return x.detach().to("cpu").bool() if isinstance(x, torch.Tensor) else torch.as_tensor(np.asarray(x, dtype=bool))


def _silhouette_sums(pred_silhouette, gt_silhouette) -> tuple[torch.Tensor, torch.Tensor]:
    """The numerator and denominator of Eq. 11 per sample: sum (S~ - S^)^2 and ||S^||^2, `[B]` each."""
    p, g = as_float64_tensor(pred_silhouette), as_float64_tensor(gt_silhouette)
    if p.shape != g.shape:
        raise ValueError(f"silhouette shapes differ: prediction {tuple(p.shape)}, observation {tuple(g.shape)}")
    return ((p - g) ** 2).flatten(1).sum(-1), (g ** 2).flatten(1).sum(-1)


def _nan_where_empty(value: torch.Tensor, den: torch.Tensor) -> torch.Tensor:
    return torch.where(den > 0, value, torch.full_like(value, float("nan")))


def silhouette_error(pred_silhouette, gt_silhouette) -> torch.Tensor:
    """Returns Eq. 11 per sample, %: sum over pixels of (S~ - S^)^2 over ||S^||^2.

    Silhouettes may be soft (values in [0, 1]); an empty observed silhouette gives NaN.

    Shapes: pred_silhouette, gt_silhouette `[B, H, W]` -> `[B]`.
    """
    num, den = _silhouette_sums(pred_silhouette, gt_silhouette)
    return _nan_where_empty(100.0 * num / den.clamp_min(1e-12), den)


def coverage(silhouette, pixel_m: float, flat_area_m2: float) -> torch.Tensor:
    """Returns the top-view coverage per sample: the cloth's footprint over its flattened area
    (FlingBot's measure, the paper's flat-target score), a fraction (1 = flat). The toolkit's one
    coverage: `manip.metrics.cloth_coverage` is this measure on a mesh's rasterised footprint.

    A binary silhouette's footprint is its pixel count (counted exactly, without a float copy of the
    image), a soft one's the sum of its values, times the pixel area.

    Shapes: silhouette `[B, H, W]` (binary or soft) with pixels `pixel_m` wide on the table -> `[B]`.
    """
    if not (pixel_m > 0 and flat_area_m2 > 0):
        raise ValueError(f"pixel_m and flat_area_m2 must be > 0, got {pixel_m}, {flat_area_m2}")
    sil = silhouette.detach().cpu() if isinstance(silhouette, torch.Tensor) else torch.as_tensor(np.asarray(silhouette))
    if sil.dtype == torch.bool:
        area_px = sil.flatten(1).sum(-1).to(torch.float64)
    else:
        area_px = sil.to(torch.float64).flatten(1).sum(-1)
    return area_px * pixel_m * pixel_m / flat_area_m2


def silhouette_similarity(silhouette, target_silhouette) -> torch.Tensor:
    """Returns 1 - L_sil(S, S_target) per sample as a fraction (the paper's triangle / rectangle
    target score, Sec. V-B, with L_sil Eq. 11 as a fraction); not clipped, so a silhouette far off
    its target can score below 0. An empty target gives NaN.

    Shapes: `[B, H, W]` each -> `[B]`.
    """
    num, den = _silhouette_sums(silhouette, target_silhouette)
    return _nan_where_empty(1.0 - num / den.clamp_min(1e-12), den)


def best_silhouette_similarity(silhouette, target_silhouettes) -> torch.Tensor:
    """Returns per sample the best `silhouette_similarity` over a set of targets (the same target
    shape turned to several poses, `manip.metrics.target_masks`): max_a 1 - L_sil(S_b, T_a).

    Every (sample, target) pair at once through sum (S - T)^2 = sum S^2 + sum T^2 - 2 S.T, which
    counts exactly for binary silhouettes (so each pair's value equals `silhouette_similarity` of
    the pair) and agrees to rounding for soft ones. Targets must not be empty.

    Shapes: silhouette `[B, H, W]`, target_silhouettes `[A, H, W]` -> `[B]`.
    """
    s, t = as_float64_tensor(silhouette), as_float64_tensor(target_silhouettes)
    if s.shape[1:] != t.shape[1:]:
        raise ValueError(f"silhouette shapes differ: samples {tuple(s.shape[1:])}, targets {tuple(t.shape[1:])}")
    s, t = s.flatten(1), t.flatten(1)
    den = (t * t).sum(-1)
    if not bool((den > 0).all()):
        raise ValueError("best_silhouette_similarity: every target silhouette must cover a pixel")
    num = (s * s).sum(-1)[:, None] + den[None, :] - 2.0 * (s @ t.T)   # [B, A]
    return 1.0 - (num / den[None, :]).amin(dim=1)
