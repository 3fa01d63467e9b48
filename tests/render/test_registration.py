from __future__ import annotations

import math

import numpy as np
import pytest

from trtm_bench.cloth.templates import square
from trtm_bench.render.depth import (
    ENCODINGS,
    get_encoding,
    render_depth,
    render_heights,
    silhouette,
)
from trtm_bench.render.registration import (
    Registration,
    metres_to_template_units,
    register,
    template_unit_m,
    template_units_to_metres,
)
from trtm_bench.render.sensor import SENSORS, make_sensor


@pytest.fixture(scope="module")
def template():
    return square()


def _crumpled(template, rng: np.random.Generator, n: int = 3) -> np.ndarray:
    """A few smooth, raised, off-centre meshes: `[n, V, 3]` metres."""
    rest = template.vertices_rest
    out = []
    for _ in range(n):
        x = rest.copy()
        k = rng.uniform(5, 15, size=2)
        x[:, 2] = 0.004 + 0.03 * (1 + np.sin(k[0] * x[:, 0]) * np.cos(k[1] * x[:, 1]))
        x[:, :2] *= rng.uniform(0.7, 0.9)
        x[:, :2] += rng.uniform(-0.05, 0.05, size=2)
        out.append(x)
    return np.stack(out)


@pytest.mark.parametrize("snap", [False, True])
def test_flat_template_spans_480_of_720_px_centred(template, snap):
    reg = register(template.vertices_rest, template, 720, snap=snap)
    assert reg.pixel == pytest.approx(0.30 / 480)
    mask = silhouette(render_heights(template.vertices_rest, template.faces, reg))
    rows, cols = np.nonzero(mask)
    assert cols.max() - cols.min() + 1 == 480 and rows.max() - rows.min() + 1 == 480
    if snap:
        # the authors floor the centroid's pixel index to the centre: it lands in [360, 361)
        assert 360 <= cols.mean() < 361 and 360 <= rows.mean() < 361
    else:
        assert (cols.min(), rows.min()) == (120, 120)
        assert np.allclose(reg.centre, 0.0, atol=1e-12)


@pytest.mark.parametrize("image_px", [720, 552, 224])
def test_scale_follows_the_image_size(template, image_px):
    reg = register(template.vertices_rest, template, image_px, snap=False)
    corners = reg.world_to_pixel(template.vertices_rest[template.corners])
    span = corners[:, 1].max() - corners[:, 1].min()
    assert span == pytest.approx(image_px * 2 / 3)


def test_readme_pixel_convention_at_720(template):
    # row = 360 - 240 y, col = 360 + 240 x for table-level points, y and x in template units
    reg = Registration(np.zeros(2), 0.30 / 480, 720)
    pts = template_units_to_metres(np.array([[0.5, -0.25, 0.0], [-1.0, 1.0, 0.0]]), template)
    assert np.allclose(reg.world_to_pixel(pts), [[360 + 60, 360 + 120], [360 - 240, 360 - 240]])


def test_world_pixel_round_trip(template, rng):
    reg = register(_crumpled(template, rng, 4), template, 552)
    pts = np.concatenate([rng.uniform(-0.2, 0.2, (4, 50, 2)), rng.uniform(0, 0.3, (4, 50, 1))], axis=-1)
    back = reg.pixel_to_world(reg.world_to_pixel(pts), pts[..., 2])
    assert np.allclose(back, pts, atol=1e-12)
    single = reg[2]
    assert np.allclose(single.world_to_pixel(pts[2]), reg.world_to_pixel(pts)[2])


def test_pinhole_pushes_raised_points_outwards():
    reg = Registration(np.zeros(2), 0.001, 600, camera_height=0.75)
    ground, raised = reg.world_to_pixel(np.array([[0.1, 0.0, 0.0], [0.1, 0.0, 0.15]]))
    assert ground[1] == pytest.approx(400.0)
    assert raised[1] == pytest.approx(300 + 100 * 0.75 / 0.60)
    ortho = Registration(np.zeros(2), 0.001, 600)
    assert ortho.world_to_pixel(np.array([0.1, 0.0, 0.15]))[1] == pytest.approx(400.0)


def test_rendered_point_lands_where_world_to_pixel_says(template):
    reg = register(template.vertices_rest, template, 552)
    tri = np.array([[0.05, 0.04, 0.1], [0.056, 0.04, 0.1], [0.05, 0.046, 0.1]])
    h = render_heights(tri, np.array([[0, 1, 2]]), reg)
    rows, cols = np.nonzero(np.isfinite(h))
    rc = reg.world_to_pixel(tri)
    assert rows.min() >= np.floor(rc[:, 0].min()) and rows.max() <= np.ceil(rc[:, 0].max())
    assert cols.min() >= np.floor(rc[:, 1].min()) and cols.max() <= np.ceil(rc[:, 1].max())
    assert np.allclose(h[np.isfinite(h)], 0.1)


def test_unit_conversion_round_trip(template, rng):
    assert template_unit_m(template) == pytest.approx(0.15)
    x = rng.normal(size=(5, 441, 3))
    assert np.allclose(metres_to_template_units(template_units_to_metres(x, template), template), x)
    assert np.allclose(template_units_to_metres(np.ones(3), 0.40), 0.20)


def test_registration_follows_the_cloth_and_ignores_whole_pixel_moves(template, rng):
    base = _crumpled(template, rng, 1)[0]
    reg0 = register(base, template, 224)
    shift = np.array([7, -3]) * reg0.pixel
    moved = base.copy()
    moved[:, :2] += shift
    regs = register(np.stack([base, moved]), template, 224)
    assert np.allclose(regs.centre[1] - regs.centre[0], shift, atol=1e-9)
    images = render_depth(np.stack([base, moved]), template.faces, regs)
    assert np.array_equal(images[0], images[1])


def test_centrings_differ_and_unknown_is_rejected(template, rng):
    x = template.vertices_rest.copy()
    x[x[:, 0] > 0.05, 2] = 0.02  # a raised strip pulls nothing in xy ...
    x[x[:, 1] > 0.10, 1] += 0.08  # ... a stretched band pulls bbox and vertex mean differently
    by = {c: register(x, template, 552, centring=c, snap=False).centre for c in ("silhouette", "bbox", "vertices")}
    assert not np.allclose(by["bbox"], by["vertices"])
    assert not np.allclose(by["silhouette"], by["bbox"])
    with pytest.raises(ValueError, match="centring"):
        register(x, template, 552, centring="mean")


def test_orthographic_option(template):
    reg = register(template.vertices_rest, template, 552, camera_height_edges=None)
    assert math.isinf(reg.camera_height) and reg.orthographic


# --- depth encoding -----------------------------------------------------------------------------
def test_flat_cloth_reads_190_195_and_background_255():
    enc = get_encoding()
    img = enc.encode(np.array([[0.0045, -np.inf]]))
    assert 190 <= img[0, 0] <= 195 and img[0, 1] == 255 and img.dtype == np.uint8


def test_encodings_scale_and_decode():
    z = np.linspace(0.0, 0.10, 101)
    readme = get_encoding("readme_20_per_cm").encode(z, as_uint8=False)
    assert np.allclose(np.diff(readme) / np.diff(z), -2000.0)
    authors = get_encoding("authors_formula").encode(np.array([0.0, 0.06]), as_uint8=False)
    assert np.allclose(authors, [200.0, 200.0 - 250.0 * 0.4])  # 0.06 m = 0.4 template units
    simu = get_encoding("authors_simu")
    values = simu.encode(z)
    assert set(np.unique(values)) <= {int(np.floor(5.1 * k + 1e-6)) for k in range(51)}
    assert np.all(np.abs(simu.decode(values) - z) <= simu.step_m / 2 + 1e-9)
    assert np.isnan(simu.decode(np.array([255]))).all()
    with pytest.raises(ValueError, match="unknown depth encoding"):
        get_encoding("kinect")
    assert "authors_simu" in ENCODINGS


# --- sensor noise -------------------------------------------------------------------------------
@pytest.mark.parametrize("name", sorted(SENSORS))
def test_noise_is_seeded_and_touches_cloth_only(template, rng, name):
    reg = register(_crumpled(template, rng, 2), template, 224)
    image = render_depth(_crumpled(template, np.random.default_rng(1), 2), template.faces, reg)
    cloth = image != 255
    sensor = make_sensor(name)
    a = sensor.apply(image, np.random.default_rng(7))
    b = sensor.apply(image, np.random.default_rng(7))
    c = sensor.apply(image, np.random.default_rng(8))
    assert a.shape == image.shape
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    assert np.array_equal(a[~cloth], image[~cloth])
    assert (a[cloth] != image[cloth]).mean() > 0.9
    assert a[cloth].max() < 255 and a[cloth].min() >= 0


def test_two_scale_noise_statistics():
    image = np.full((1, 720, 720), 150.0)
    noise = make_sensor("two_scale").apply(image, np.random.default_rng(0)) - image
    assert noise.mean() == pytest.approx(-4.0, abs=3.0)
    # the coarse field makes neighbouring pixels share most of their noise
    assert np.corrcoef(noise[0, :, :-1].ravel(), noise[0, :, 1:].ravel())[0, 1] > 0.5


def test_depth_dependent_sigma_grows_with_distance():
    sensor = make_sensor("depth_dependent", d0_m=0.0)
    enc = get_encoding()
    near, far = sensor.sigma_px(enc.encode(np.array([0.10, 0.0])))
    assert far > near > 0
    with pytest.raises(ValueError, match="unknown sensor"):
        make_sensor("kinect")
