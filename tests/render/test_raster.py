from __future__ import annotations

import numpy as np
import pytest

from trtm_bench.cloth.templates import square
from trtm_bench.manip.metrics import cloth_coverage
from trtm_bench.render.raster import TopView, height_map, silhouette


def test_flat_square_covers_its_area_and_height():
    t = square(0.30, 21)
    x = t.vertices_rest + np.array([0.0, 0.0, 0.01])
    cam = TopView(200, 200, 0.002)
    h = height_map(x, t.faces, cam)
    covered = np.isfinite(h)
    assert covered.sum() * 0.002**2 == pytest.approx(0.09, rel=0.02)
    assert np.allclose(h[covered], 0.01)
    assert np.array_equal(silhouette(x, t.faces, cam), covered)
    assert silhouette(x[None], t.faces, cam).shape == (1, 200, 200)
    assert cloth_coverage(x, t) == pytest.approx(1.0, rel=0.02)


def test_orientation_of_the_image():
    # one triangle in the +x, +y quadrant shows in the top-right of the image
    x = np.array([[0.05, 0.05, 0.0], [0.09, 0.05, 0.0], [0.05, 0.09, 0.0]])
    h = height_map(x, np.array([[0, 1, 2]]), TopView(100, 100, 0.002))
    rows, cols = np.nonzero(np.isfinite(h))
    assert rows.max() < 50 and cols.min() >= 50


def test_top_layer_wins_and_folding_halves_coverage():
    t = square(0.30, 21)
    x = t.vertices_rest.copy()
    # fold the top half (y > 0) onto the bottom half, 5 mm above it
    top = x[:, 1] > 1e-9
    x[top, 1] = -x[top, 1]
    x[top, 2] = 0.005
    h = height_map(x, t.faces, TopView(200, 200, 0.002))
    assert np.nanmax(np.where(np.isfinite(h), h, np.nan)) == pytest.approx(0.005)
    assert cloth_coverage(x, t) == pytest.approx(0.5, rel=0.03)
