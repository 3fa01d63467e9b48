from __future__ import annotations

import numpy as np
import pytest

from trtm_bench.cloth.templates import TEMPLATES, ClothTemplate, get_template, square


def test_paper_template_matches_authors_layout():
    t = square()
    assert t.n_vertices == 441 and len(t.faces) == 800 and len(t.structural_edges) == 840
    assert t.keypoints.tolist() == [0, 10, 20, 210, 220, 230, 420, 430, 440]
    # vertex index = row * 21 + col, x grows with col, y with row, side 0.30 m
    v = t.vertices_rest
    assert np.allclose(v[0], [-0.15, -0.15, 0]) and np.allclose(v[20], [0.15, -0.15, 0])
    assert np.allclose(v[420], [-0.15, 0.15, 0]) and np.allclose(v[220], [0, 0, 0])
    lengths = np.linalg.norm(v[t.structural_edges[:, 0]] - v[t.structural_edges[:, 1]], axis=1)
    assert np.allclose(lengths, 0.015)


def test_faces_are_counter_clockwise_from_above():
    t = square()
    v = t.vertices_rest
    a, b, c = v[t.faces[:, 0]], v[t.faces[:, 1]], v[t.faces[:, 2]]
    normal_z = np.cross(b - a, c - a)[:, 2]
    assert (normal_z > 0).all()


@pytest.mark.parametrize("name", sorted(TEMPLATES))
def test_table1_cloths(name):
    t = get_template(name)
    assert t.vertices_rest.shape == (t.n_vertices, 3)
    assert t.faces.max() == t.n_vertices - 1
    # every edge of the mesh is a structural or a shear spring
    springs = {tuple(sorted(e)) for e in np.concatenate([t.structural_edges, t.shear_edges]).tolist()}
    assert {tuple(e) for e in t.edges.tolist()} <= springs
    span = t.vertices_rest.max(0) - t.vertices_rest.min(0)
    assert np.allclose(span[:2], [t.size_x, t.size_y])
    assert len(t.keypoints) == 9 and len(set(t.keypoints.tolist())) == 9


def test_sizes_of_table1():
    assert get_template("smaller_square").size_x == pytest.approx(0.25)
    assert get_template("larger_square").size_x == pytest.approx(0.40)
    rect = get_template("rectangle")
    assert (rect.size_x, rect.size_y) == pytest.approx((0.30, 0.20))  # the paper's Fig. 6, the flat real image


def test_shirt_is_two_sewn_layers():
    t = get_template("shirt")
    assert t.layers == 2 and t.n_vertices == 2 * t.rows * t.cols
    s = t.stitches
    assert len(s) > 0
    a, b = t.grid_coords[s[:, 0]], t.grid_coords[s[:, 1]]
    assert (a[:, 0] == 0).all() and (b[:, 0] == 1).all() and (a[:, 1:] == b[:, 1:]).all()
    # hem open, neck open: no stitch on row 0, a gap in the middle of the top row
    assert not ((a[:, 1] == 0) & (a[:, 2] > 0) & (a[:, 2] < t.cols - 1)).any()
    assert not ((a[:, 1] == t.rows - 1) & (a[:, 2] == t.cols // 2)).any()
    # keypoints on the top layer
    assert (t.grid_coords[t.keypoints][:, 0] == 1).all()


def test_bad_template_is_refused():
    with pytest.raises(ValueError, match="rows and cols"):
        ClothTemplate("x", rows=2, cols=5, size_x=0.1, size_y=0.1)
    with pytest.raises(ValueError, match="unknown template"):
        get_template("towel")
