"""Reconstruction at test time: plain prediction and the 8-rotation selection by pixel-wise losses."""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F

from trtm_bench.cloth.templates import ClothTemplate, square
from trtm_bench.model.symmetry import reindex_to_closest_rotation
from trtm_bench.render.depth import get_encoding, render_heights
from trtm_bench.render.registration import registered_view, template_unit_m


def rotate_images(images: torch.Tensor, angle: float) -> torch.Tensor:
    """Images turned by `angle` (rad, counter-clockwise as seen from above) about their centre,
    background (1.0 = pixel value 255) filled in.

    Shapes: `[B, 1, S, S]` -> same.
    """
    c, s = math.cos(angle), math.sin(angle)
    # grid_sample maps output to input coordinates (x right, y down): the inverse rotation.
    theta = torch.tensor([[c, -s, 0.0], [s, c, 0.0]], dtype=images.dtype, device=images.device)
    grid = F.affine_grid(theta.expand(images.shape[0], 2, 3), list(images.shape), align_corners=False)
    out = F.grid_sample(images - 1.0, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
    return out + 1.0


def rotate_meshes(vertices: torch.Tensor, angle: float) -> torch.Tensor:
    """Meshes turned by `angle` (rad, counter-clockwise from above) about the image centre.

    Shapes: `[B, V, 3]` -> same.
    """
    c, s = math.cos(angle), math.sin(angle)
    rot = torch.tensor([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]], dtype=vertices.dtype, device=vertices.device)
    return vertices @ rot.T


def render_observation(vertices_tu: torch.Tensor, image_size: int, template: ClothTemplate) -> tuple[torch.Tensor, torch.Tensor]:
    """The registered 8-bit depth image (as values / 255) and silhouette of meshes in template units,
    rendered by the compiled z-buffer through the registered camera (`render.depth.render_heights`).

    Shapes: `[B, V, 3]` -> depth `[B, S, S]`, silhouette `[B, S, S]`.
    """
    v = vertices_tu.detach().double().cpu().numpy() * template_unit_m(template)
    h = render_heights(v, np.asarray(template.faces), registered_view(template, image_size))
    depth = get_encoding().encode(h)
    return torch.from_numpy(depth.astype(np.float32) / 255.0), torch.from_numpy(np.isfinite(h).astype(np.float32))


@torch.no_grad()
def predict(model, images: torch.Tensor, test_rotations: int = 8, template: ClothTemplate | None = None,
            return_choice: bool = False):
    """Vertices in template units for each depth image; with `test_rotations` > 1, the prediction
    at k * 360/n degrees (rotated back) whose render best matches the observation, by the authors'
    depth loss sum|D - D'| / sum D plus silhouette loss sum|S - S'| / sum S, re-indexed to the
    closest grid rotation.

    Shapes: images `[B, 1, S, S]` (pixel values / 255) -> `[B, V, 3]` (and the chosen k `[B]`).
    """
    template = template or square()
    rest = torch.as_tensor(template.vertices_rest / template_unit_m(template), dtype=torch.float32)
    n = max(1, int(test_rotations))
    size = images.shape[-1]
    obs_depth = 1.0 - images[:, 0].float()      # cloth > 0, background 0
    obs_sil = (images[:, 0] < 1.0 - 0.5 / 255).float()
    candidates, scores = [], []
    for k in range(n):
        angle = 2 * math.pi * k / n
        pred = model(rotate_images(images, angle) if k else images)
        pred = rotate_meshes(pred, -angle) if k else pred
        candidates.append(pred)
        if n > 1:
            d, s = render_observation(pred, size, template)
            depth_loss = (obs_depth - (1.0 - d)).abs().flatten(1).sum(-1) / obs_depth.flatten(1).sum(-1).clamp_min(1e-6)
            sil_loss = (obs_sil - s).abs().flatten(1).sum(-1) / obs_sil.flatten(1).sum(-1).clamp_min(1.0)
            scores.append(depth_loss + sil_loss)
    stack = torch.stack(candidates, dim=1)  # [B, n, V, 3]
    choice = torch.stack(scores, dim=1).argmin(dim=1) if n > 1 else torch.zeros(len(images), dtype=torch.long)
    best = stack[torch.arange(len(images)), choice]
    best, _ = reindex_to_closest_rotation(best, rest)
    return (best, choice) if return_choice else best
