"""The goodness-of-fit pieces of the gap analysis (`gap.adequacy`) on arrays made here."""

from __future__ import annotations

import numpy as np

from trtm_bench.cloth.params import ClothParams
from trtm_bench.gap.adequacy import PERTURBED, _Values, ensemble, erode, image_noise_sigma
from trtm_bench.gap.forward import ModelSpec


def test_image_noise_is_estimated_from_the_images_alone():
    rng = np.random.default_rng(0)
    yy, xx = np.mgrid[0:64, 0:64] * 0.0094
    surface = 0.01 + 0.004 * np.sin(xx / 0.05) + 0.02 * yy           # a smooth, tilted, wavy cloth
    heights = np.stack([surface + rng.normal(0, 0.001, surface.shape) for _ in range(4)])
    heights[:, :8] = -np.inf                                          # off cloth
    est = image_noise_sigma(heights)
    assert abs(est / 0.001 - 1) < 0.1, est
    assert image_noise_sigma(np.full((2, 5, 5), -np.inf)) is None


def test_erode_takes_one_pixel_a_step_and_the_image_border_counts_as_empty():
    m = np.zeros((7, 7), bool); m[1:6, 1:6] = True
    assert erode(m, 1).sum() == 9 and erode(m, 2).sum() == 1 and not erode(m, 3).any()
    assert erode(np.ones((3, 3), bool), 1).sum() == 1


def test_ensemble_perturbs_physics_by_about_the_spread_and_keeps_the_sensor():
    spec = ModelSpec(ClothParams(), slip=0.2, depth_offset_m=0.001)
    members = ensemble(spec, np.random.default_rng(1), size=64, spread=0.01)
    logs = np.array([[np.log(getattr(m.params, f) / getattr(spec.params, f)) for f in PERTURBED] for m in members])
    assert 0.007 < logs.std() < 0.013 and abs(logs.mean()) < 0.003
    assert all(m.depth_offset_m == 0.001 and m.params.gravity == spec.params.gravity for m in members)
    assert np.std([np.log(m.slip / 0.2) for m in members]) > 0.005


def test_chi_square_verdict_needs_both_rejection_and_a_material_size():
    rng = np.random.default_rng(2)
    good, noisy, slight = _Values(), _Values(), _Values()
    r = rng.normal(0, 1.0, 5000)
    good.add(r, np.ones_like(r), np.zeros_like(r))
    noisy.add(1.5 * r, np.ones_like(r), np.zeros_like(r))
    slight.add(1.04 * r, np.ones_like(r), np.zeros_like(r))     # rejected at 5000 values, yet not material
    assert not good.record(0.01)["rejects"]
    assert noisy.record(0.01)["rejects"] and noisy.record(0.01)["ratio"] > 1.4
    rec = slight.record(0.01)
    assert rec["p_value"] < 0.01 and not rec["rejects"]
    # the spread of the ensemble is part of what the residual may be
    spread = _Values()
    spread.add(1.5 * r, np.ones_like(r), np.full_like(r, 1.25))
    assert not spread.record(0.01)["rejects"]
