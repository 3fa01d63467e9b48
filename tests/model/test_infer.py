from __future__ import annotations

import math

import torch

from trtm_bench.cloth.templates import square
from trtm_bench.model.infer import predict, render_observation, rotate_meshes
from trtm_bench.render.registration import template_unit_m


def _crumpled():
    t = square()
    x = t.vertices_rest / template_unit_m(t)
    x = x.copy()
    right = x[:, 0] > 0.3        # fold a strip on the right over, so the shape is not symmetric
    x[right, 0] = 0.6 - x[right, 0]
    x[right, 2] = 0.04
    x[:, 2] += 0.02
    return t, torch.tensor(x, dtype=torch.float32)


class FixedModel(torch.nn.Module):
    """Returns one mesh whatever the image: the test of the selection, not of learning."""

    def __init__(self, mesh):
        super().__init__()
        self.mesh = mesh

    def forward(self, images):
        return self.mesh.expand(images.shape[0], -1, -1)


def test_selection_picks_the_rotation_whose_render_matches():
    t, mesh = _crumpled()
    depth, _ = render_observation(mesh[None], 64, t)
    images = depth[:, None]
    # the model answers the true mesh turned by 90 degrees: rotated back by k * 45 degrees for
    # the k-th test rotation, it matches the observation for k = 2
    wrong = rotate_meshes(mesh[None], math.pi / 2)[0]
    best, k = predict(FixedModel(wrong), images, test_rotations=8, template=t, return_choice=True)
    assert k.tolist() == [2]
    plain = predict(FixedModel(wrong), images, test_rotations=1, template=t)
    # up to the square's symmetry (re-indexing), compare the point sets
    assert torch.cdist(best[0], mesh).min(dim=1).values.max() < 1e-3
    assert torch.cdist(plain[0], mesh).min(dim=1).values.max() > 0.1


def test_render_observation_matches_the_template_scale():
    t = square()
    flat = torch.tensor(t.vertices_rest / template_unit_m(t), dtype=torch.float32)[None]
    d, s = render_observation(flat, 72, t)
    assert abs(float(s.mean()) - (2 / 3) ** 2) < 0.03
    flat_value = float(d[0][s[0] > 0].mean()) * 255
    assert 190 <= flat_value <= 205                      # the authors' flat cloth reads 190-195
    raised, _ = render_observation(flat + torch.tensor([0.0, 0.0, 0.1]), 72, t)
    assert float(raised[0][s[0] > 0].mean()) * 255 < flat_value - 20   # higher is darker
