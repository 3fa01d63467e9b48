"""Label-free tuning: back-projected observations and refinement by the pixel-wise losses."""

from __future__ import annotations

import numpy as np
import torch

from trtm_bench.cloth.templates import square
from trtm_bench.model.gnn import GNNConfig, TemplateGNN
from trtm_bench.model.infer import render_observation
from trtm_bench.model.tune import (
    TuneConfig,
    observe,
    pixel_losses,
    tune_by_optimising,
    tune_by_training,
)
from trtm_bench.render.registration import template_unit_m

T = square()
UNIT = template_unit_m(T)


def _wavy(b: int = 2) -> torch.Tensor:
    rest = torch.as_tensor(T.vertices_rest / UNIT, dtype=torch.float32)
    out = rest.repeat(b, 1, 1)
    out[..., 2] = 0.02 / UNIT + 0.15 * torch.sin(2.0 * out[..., 0]) ** 2  # heights 3-25 mm
    return out


def _image(verts: torch.Tensor, size: int = 64) -> torch.Tensor:
    depth, _ = render_observation(verts, size, T)
    return depth[:, None]


def test_observed_points_lie_on_the_rendered_mesh():
    verts = _wavy()
    obs = observe(_image(verts, 96), T, image_size=48, max_points=600)
    assert obs.silhouette.shape == (2, 48, 48) and obs.points.shape[-1] == 3
    d = torch.cdist(obs.points, verts).amin(-1)[obs.mask]
    # within the depth quantisation (0.003 m) and a grid cell of the mesh
    assert float(d.max()) < 0.1 + 0.003 / UNIT
    assert obs.mask.sum(-1).min() > 300


def test_optimising_pulls_a_shifted_mesh_back_onto_its_observation():
    truth = _wavy(1)
    img = _image(truth)
    start = truth.clone()
    start[..., 0] += 0.12
    start[..., 2] += 0.05
    cfg = TuneConfig(steps=30, lr=1e-2, image_size=32, max_points=256)
    tuned, losses = tune_by_optimising(start, img, T, cfg)
    assert losses["loss_after"] < 0.5 * losses["loss_before"]

    # Pixel losses do not see vertices slide within the surface, so compare surfaces: the symmetric
    # chamfer distance between the vertex sets.
    def surface_gap(a):
        d = torch.cdist(a, truth)
        return float(d.amin(-1).mean() + d.amin(-2).mean())

    assert surface_gap(tuned) < 0.85 * surface_gap(start)


def test_training_on_unlabelled_images_lowers_the_pixel_loss():
    torch.manual_seed(0)
    cfg = GNNConfig(backbone_depth=18, backbone_width=8, image_size=32, width=16, encoder_hidden=16,
                    decoder_hidden=16, steps=2)
    model = TemplateGNN(cfg)
    imgs = _image(_wavy(4), 32)
    tc = TuneConfig(lr=0.1, image_size=32, max_points=256)
    history = tune_by_training(model, imgs, T, tc, epochs=6, batch_size=4)
    assert history[-1] < history[0]
    with torch.no_grad():
        loss, terms = pixel_losses(model(imgs), observe(imgs, T, 32, 256), T, tc)
    assert set(terms) == {"silhouette", "chamfer", "regularizer"} and np.isfinite(float(loss))
