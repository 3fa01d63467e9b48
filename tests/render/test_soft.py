from __future__ import annotations

import numpy as np
import pytest
import torch

from trtm_bench.cloth.templates import square
from trtm_bench.render.depth import render_heights
from trtm_bench.render.registration import register
from trtm_bench.render.soft import rasterize

DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])


def _folded():
    t = square()
    x = t.vertices_rest.copy()
    top = x[:, 1] > 1e-9
    x[top, 1] = -x[top, 1]
    x[top, 2] = 0.005
    x[:, 2] += 0.0025
    return t, x


@pytest.mark.parametrize("device", DEVICES)
def test_hard_torch_raster_matches_the_kernel(device):
    t, x = _folded()
    reg = register(x, t, 64)
    ref = render_heights(x, t.faces, reg)
    xf = torch.tensor(reg.to_frame(x)[None], device=device)
    h, sil = rasterize(xf, torch.tensor(t.faces, device=device), reg.pixel, 64, reg.camera_height)
    h, sil = h[0].cpu().numpy(), sil[0].cpu().numpy() > 0.5
    same = (sil == np.isfinite(ref))
    assert same.mean() > 0.995
    both = sil & np.isfinite(ref)
    assert np.abs(h[both] - ref[both]).max() < 1e-4


def test_soft_silhouette_is_differentiable_and_tends_to_hard():
    t, x = _folded()
    reg = register(x, t, 32)
    xf = torch.tensor(reg.to_frame(x)[None], requires_grad=True)
    faces = torch.tensor(t.faces)
    hard_h, hard = rasterize(xf.detach(), faces, reg.pixel, 32, reg.camera_height)
    soft_h, soft = rasterize(xf, faces, reg.pixel, 32, reg.camera_height, sigma=0.05)
    assert (soft.detach() - hard).abs().mean() < 0.02
    # a loss on the soft silhouette moves the vertices
    target = torch.zeros_like(soft)
    ((soft - target) ** 2).mean().backward()
    assert xf.grad is not None and xf.grad.abs().sum() > 0
    covered = hard[0] > 0.5
    assert torch.allclose(soft_h[0][covered], hard_h[0][covered], atol=2e-3)


def test_silhouette_only_rasterisation_gives_the_same_silhouette_and_gradient():
    """`heights=False` skips the heights the silhouette does not depend on: the same silhouette, bit for bit,
    and the same gradient of a silhouette loss."""
    import torch

    from trtm_bench.cloth.templates import square
    from trtm_bench.render.soft import rasterize

    t = square(0.30, 11, "square_0.3m_11")
    faces = torch.as_tensor(t.faces)
    gen = torch.Generator().manual_seed(0)
    x = torch.as_tensor(t.vertices_rest)[None].repeat(2, 1, 1) + 0.01 * torch.randn(2, t.n_vertices, 3, generator=gen,
                                                                                      dtype=torch.float64)
    grads, sils = [], []
    for heights in (True, False):
        v = x.clone().requires_grad_(True)
        h, sil = rasterize(v, faces, 0.3 / 20, 32, 1.0, sigma=1.0, heights=heights, max_elements=2 ** 14)
        assert (h is None) == (not heights)
        ((sil - 0.5) ** 2).sum().backward()
        grads.append(v.grad)
        sils.append(sil.detach())
    assert torch.equal(sils[0], sils[1]) and torch.equal(grads[0], grads[1])
