"""Training losses of TRTM (Eq. 8-13).

All positions share one frame: template units for the vertex, keypoint and edge terms; for the
silhouette term `scale` maps predictions to the image-centred frame in metres that
`render.soft.rasterize` expects; the chamfer term needs the observed points in the prediction's frame.
Note the release trains on simulated data with L1(vertices) + 0.1 L1(keypoints) only; the paper's
Eq. 8 defaults are the defaults of `LossWeights`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from ..render.soft import rasterize


def vertex_loss(pred: torch.Tensor, target: torch.Tensor, coordinate_mean: bool = False) -> torch.Tensor:
    """Returns the mean per-vertex L1 distance (Eq. 9).

    Eq. 9 sums |dx| + |dy| + |dz| per vertex and averages over vertices (and the batch);
    `coordinate_mean=True` averages over coordinates too (torch's L1Loss, 1/3 of Eq. 9).

    Shapes: pred, target `[B, V, 3]` -> scalar.
    """
    d = (pred - target).abs().sum(-1).mean()
    return d / pred.shape[-1] if coordinate_mean else d


def keypoint_loss(pred: torch.Tensor, target: torch.Tensor, keypoints: torch.Tensor,
                  coordinate_mean: bool = False) -> torch.Tensor:
    """Returns the mean L1 distance over the keypoint vertices (Eq. 10).

    Shapes: pred, target `[B, V, 3]`, keypoints `[K]` int (K = 9) -> scalar.
    """
    return vertex_loss(pred[:, keypoints], target[:, keypoints], coordinate_mean)


def silhouette_loss(pred: torch.Tensor, target_silhouette: torch.Tensor, faces: torch.Tensor, pixel: float,
                    camera_height: float = math.inf, scale: float = 1.0, sigma: float = 1.0) -> torch.Tensor:
    """Returns the squared silhouette error normalised by the observed silhouette area (Eq. 11).

    The prediction (times `scale`, giving metres in the image-centred frame) is rendered by the soft
    rasteriser; the squared error is summed over all pixels (so covering the background costs too)
    and divided by ||S_hat||^2 (the pixel count of a binary silhouette), then averaged over the batch.

    Shapes: pred `[B, V, 3]`, target_silhouette `[B, H, H]` in [0, 1], faces `[F, 3]` -> scalar.
    """
    image_px = int(target_silhouette.shape[-1])
    _, sil = rasterize(pred * scale, faces, pixel, image_px, camera_height, sigma=sigma, heights=False)
    tgt = target_silhouette.to(sil.dtype)
    err = ((sil - tgt) ** 2).sum(dim=(1, 2))
    return (err / (tgt ** 2).sum(dim=(1, 2)).clamp_min(1.0)).mean()


def chamfer_loss(points: torch.Tensor, pred: torch.Tensor, mask: torch.Tensor | None = None) -> torch.Tensor:
    """Returns the unidirectional chamfer distance from observed points to predicted vertices (Eq. 12).

    The mean, over observed points, of the squared distance to the nearest predicted vertex;
    `mask` marks the valid points of padded clouds. Averaged over the batch.

    Shapes: points `[B, N, 3]`, pred `[B, V, 3]`, mask `[B, N]` bool -> scalar.
    """
    d2 = torch.cdist(points, pred).pow(2).amin(dim=-1)  # [B, N]
    if mask is None:
        return d2.mean()
    m = mask.to(d2.dtype)
    return ((d2 * m).sum(-1) / m.sum(-1).clamp_min(1.0)).mean()


def edge_length_loss(pred: torch.Tensor, reference: torch.Tensor, edges: torch.Tensor) -> torch.Tensor:
    """Returns the mean absolute edge-length difference to a reference mesh (Eq. 13).

    `reference` is the ground truth (or the rest template, broadcast over the batch).

    Shapes: pred `[B, V, 3]`, reference `[B, V, 3]` or `[V, 3]`, edges `[E, 2]` int -> scalar.
    """
    lp = (pred[:, edges[:, 1]] - pred[:, edges[:, 0]]).norm(dim=-1)
    ref = reference.unsqueeze(0) if reference.dim() == 2 else reference
    lr = (ref[:, edges[:, 1]] - ref[:, edges[:, 0]]).norm(dim=-1)
    return (lp - lr).abs().mean()


@dataclass
class LossWeights:
    """Weights of Eq. 8 (the paper's defaults); a weight of 0 switches its term off."""

    vertex: float = 1.0
    keypoint: float = 1.0
    silhouette: float = 0.5
    chamfer: float = 0.5
    regularizer: float = 1.0


def total_loss(pred: torch.Tensor, target: torch.Tensor, *, keypoints: torch.Tensor | None = None,
               edges: torch.Tensor | None = None, faces: torch.Tensor | None = None,
               target_silhouette: torch.Tensor | None = None, pixel: float | None = None,
               camera_height: float = math.inf, scale: float = 1.0, sigma: float = 1.0,
               points: torch.Tensor | None = None, points_mask: torch.Tensor | None = None,
               weights: LossWeights | None = None,
               coordinate_mean: bool = False) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """Returns the weighted training loss (Eq. 8) and its active terms, unweighted.

    A term is active when its weight is > 0; an active term whose inputs are missing raises.
    The regulariser compares edge lengths with `target`.

    Shapes: pred, target `[B, V, 3]`; keypoints `[K]`; edges `[E, 2]`; faces `[F, 3]`;
    target_silhouette `[B, H, H]`; points `[B, N, 3]`, points_mask `[B, N]` -> scalar, {name: scalar}.
    """
    w = weights or LossWeights()
    terms: dict[str, torch.Tensor] = {}

    def need(name: str, **kw) -> None:
        missing = [k for k, v in kw.items() if v is None]
        if missing:
            raise ValueError(f"loss term {name!r} is on but {', '.join(missing)} is missing")

    if w.vertex > 0:
        terms["vertex"] = vertex_loss(pred, target, coordinate_mean)
    if w.keypoint > 0:
        need("keypoint", keypoints=keypoints)
        terms["keypoint"] = keypoint_loss(pred, target, keypoints, coordinate_mean)
    if w.silhouette > 0:
        need("silhouette", faces=faces, target_silhouette=target_silhouette, pixel=pixel)
        terms["silhouette"] = silhouette_loss(pred, target_silhouette, faces, pixel, camera_height, scale, sigma)
    if w.chamfer > 0:
        need("chamfer", points=points)
        terms["chamfer"] = chamfer_loss(points, pred, points_mask)
    if w.regularizer > 0:
        need("regularizer", edges=edges)
        terms["regularizer"] = edge_length_loss(pred, target, edges)
    factor = {"vertex": w.vertex, "keypoint": w.keypoint, "silhouette": w.silhouette,
              "chamfer": w.chamfer, "regularizer": w.regularizer}
    total = sum((factor[k] * v for k, v in terms.items()), start=pred.new_zeros(()))
    return total, terms
