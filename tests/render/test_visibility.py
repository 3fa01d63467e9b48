from __future__ import annotations

import numpy as np

from trtm_bench.cloth.templates import square
from trtm_bench.render.visibility import visibility


def test_flat_cloth_is_all_visible():
    t = square()
    assert visibility(t.vertices_rest, t).all()


def test_folded_half_is_hidden_under_the_top_layer():
    t = square()
    x = t.vertices_rest.copy()
    top = x[:, 1] > 1e-9        # rows 11..20 fold over onto rows 9..0
    x[top, 1] = -x[top, 1]
    x[top, 2] = 0.005
    vis = visibility(x, t)
    rows = t.grid_coords[:, 1]
    assert vis[top].all()                      # the folded-over layer is on top
    assert not vis[rows < 9].any()             # what lies under it is hidden
    assert vis[rows == 10].all()               # the fold line itself is seen
    batch = visibility(np.stack([t.vertices_rest, x]), t)
    assert batch.shape == (2, 441) and batch[0].all() and (batch[1] == vis).all()
