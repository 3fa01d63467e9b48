"""Tuning on measured depth images without labels (the paper's Table 2, Sec. V-A): pixel-wise losses only.

- `tune_by_optimising`: the prediction for one image is refined in place by gradient descent on
  the silhouette loss (Eq. 11, soft rasteriser), the unidirectional chamfer loss from the observed
  depth points (Eq. 12) and the edge-length regulariser towards the template (Eq. 13).
- `tune_by_training`: the network itself is fine-tuned on unlabelled measured images with the same
  losses (no vertex or keypoint term, since measured images have no ground-truth mesh).

Positions are template units in the registered image-centred frame (as `model.infer.predict`
returns them); the observation's camera is the registration's (`render.registration`), so a
rendered prediction and the image it came from line up.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from tqdm import tqdm

from trtm_bench.cloth.templates import ClothTemplate, square
from trtm_bench.model.losses import chamfer_loss, edge_length_loss, silhouette_loss
from trtm_bench.render.depth import back_project
from trtm_bench.render.registration import registered_view, template_unit_m


@dataclass(frozen=True)
class TuneConfig:
    """Weights and schedule of label-free tuning.

    image_size: the silhouette term is evaluated at this resolution (the soft rasteriser is dense in
        pixels x triangles); the chamfer term uses `max_points` observed points.
    sigma_cells: the soft rasteriser's edge blur in grid cells of the template (a blur of a fixed
        number of pixels would spread over several triangles at low resolution and widen the
        silhouette).
    """

    silhouette: float = 0.5
    chamfer: float = 0.5
    regularizer: float = 1.0
    steps: int = 100
    lr: float = 2e-3
    image_size: int = 64
    max_points: int = 1024
    sigma_cells: float = 0.1
    seed: int = 0


@dataclass
class Observation:
    """What an image says without labels, in the prediction's frame.

    Shapes: silhouette `[B, S, S]` float (at `TuneConfig.image_size`), points `[B, N, 3]` template
    units, mask `[B, N]` bool (valid points of the padded clouds).
    """

    silhouette: torch.Tensor
    points: torch.Tensor
    mask: torch.Tensor


def observe(images: torch.Tensor, template: ClothTemplate | None = None, image_size: int = 64,
            max_points: int = 1024, seed: int = 0, encoding: str = "authors_simu") -> Observation:
    """Silhouettes and back-projected depth points of registered 8-bit depth images.

    Shapes: images `[B, 1, S, S]` (pixel values / 255, background 1.0) -> Observation.
    """
    template = template or square()
    unit = template_unit_m(template)
    values = images[:, 0].double().cpu().numpy() * 255.0
    size = values.shape[-1]
    view = registered_view(template, size)
    rng = np.random.default_rng(seed)
    clouds = []
    for v in values:
        pts = back_project(v, view, encoding)
        if len(pts) > max_points:
            pts = pts[np.sort(rng.choice(len(pts), max_points, replace=False))]
        clouds.append(pts / unit)
    n = max(1, max(len(c) for c in clouds))
    points = torch.zeros(len(clouds), n, 3, dtype=torch.float32)
    mask = torch.zeros(len(clouds), n, dtype=torch.bool)
    for i, c in enumerate(clouds):
        points[i, :len(c)] = torch.from_numpy(c).float()
        mask[i, :len(c)] = True
    sil = (images[:, :1].float() < 1.0 - 0.5 / 255).float()
    if size != image_size:
        sil = F.interpolate(sil, size=(image_size, image_size), mode="area")
    return Observation(silhouette=sil[:, 0], points=points, mask=mask)


def pixel_losses(pred: torch.Tensor, obs: Observation, template: ClothTemplate, cfg: TuneConfig) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """Weighted label-free loss of predictions against their observations, and its terms.

    Shapes: pred `[B, V, 3]` template units -> scalar, {name: scalar}.
    """
    unit = template_unit_m(template)
    view = registered_view(template, cfg.image_size)
    pixel, height = view.pixel, view.camera_height
    faces = torch.as_tensor(template.faces)
    rest = torch.as_tensor(template.vertices_rest / unit, dtype=pred.dtype)
    sigma = cfg.sigma_cells * min(template.spacing) / pixel
    terms = {
        "silhouette": silhouette_loss(pred, obs.silhouette, faces, pixel, height, scale=unit, sigma=sigma),
        "chamfer": chamfer_loss(obs.points.to(pred.dtype), pred, obs.mask),
        "regularizer": edge_length_loss(pred, rest, torch.as_tensor(template.edges)),
    }
    total = cfg.silhouette * terms["silhouette"] + cfg.chamfer * terms["chamfer"] + cfg.regularizer * terms["regularizer"]
    return total, terms


def tune_by_optimising(pred: torch.Tensor, images: torch.Tensor, template: ClothTemplate | None = None,
                       cfg: TuneConfig = TuneConfig(), progress: bool = False) -> tuple[torch.Tensor, dict[str, float]]:
    """Refine predicted meshes against their own observations (Adam on the vertex positions).

    Returns the refined meshes and the loss before and after.

    Shapes: pred `[B, V, 3]` template units, images `[B, 1, S, S]` -> `[B, V, 3]`.
    """
    template = template or square()
    obs = observe(images, template, cfg.image_size, cfg.max_points, cfg.seed)
    verts = pred.detach().clone().float().requires_grad_(True)
    opt = torch.optim.Adam([verts], lr=cfg.lr)
    with torch.no_grad():
        before = float(pixel_losses(verts, obs, template, cfg)[0])
    for _ in tqdm(range(cfg.steps), desc="tune by optimising", unit="step", disable=not progress):
        loss, _ = pixel_losses(verts, obs, template, cfg)
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        after = float(pixel_losses(verts, obs, template, cfg)[0])
    return verts.detach(), {"loss_before": before, "loss_after": after}


def tune_by_training(model: torch.nn.Module, images: torch.Tensor, template: ClothTemplate | None = None,
                     cfg: TuneConfig = TuneConfig(), epochs: int = 10, batch_size: int = 8,
                     progress: bool = False) -> list[float]:
    """Fine-tune `model` in place on unlabelled measured images with the pixel-wise losses; the
    backbone's batch-norm statistics stay frozen (few images, one domain). Returns the mean loss of
    each epoch.

    Shapes: images `[N, 1, S, S]` at the model's input size (pixel values / 255).
    """
    template = template or square()
    obs = observe(images, template, cfg.image_size, cfg.max_points, cfg.seed)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr * 0.05)
    gen = torch.Generator().manual_seed(cfg.seed)
    history = []
    for _ in tqdm(range(epochs), desc="tune by training", unit="epoch", disable=not progress):
        model.train()
        for m in model.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                m.eval()
        order = torch.randperm(len(images), generator=gen)
        total = 0.0
        for i in range(0, len(images), batch_size):
            idx = order[i:i + batch_size]
            sub = Observation(obs.silhouette[idx], obs.points[idx], obs.mask[idx])
            loss, _ = pixel_losses(model(images[idx]), sub, template, cfg)
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += float(loss.detach()) * len(idx)
        history.append(total / len(images))
    model.eval()
    return history
