"""Our renderer + registration + encoding reproduce the authors' simulated depth PNGs.

Every ``template_square/simu/test/*.simu_mesh.txt`` of the TRTM release (441 x 3, template units)
is converted to metres, registered at 552 px and rendered, then compared with its
``*.simu_depth.png`` (552 x 552, 3 equal channels). Conventions the data bears out:

- vertex index row * 21 + col, x = mesh column 0, y = column 1, z = column 2 is up (higher cloth
  is darker); no axis is flipped or swapped: image row = 276 - 184 y, col = 276 + 184 x for
  table-level points (the README's 360 -/+ 240 y at 720, scaled by 552 / 720);
- the meshes are stored in the registered frame: their rendered silhouette is centred (so our
  registration puts the camera within a pixel of the stored origin);
- the camera is a pinhole 5 template units above the table; the encoding is
  floor(5.1 floor(50 (0.8 - z))) (see `trtm_bench.render.depth` / `.registration` for the fits).

Skipped when the release is not on this machine (CI has it under /work/shared; set
TRTM_RELEASE_DIR to point elsewhere).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from trtm_bench.cloth.templates import square
from trtm_bench.render.depth import render_depth
from trtm_bench.render.registration import register, template_units_to_metres

RELEASE = Path(os.environ.get("TRTM_RELEASE_DIR", "/work/shared/trtm_release"))
SIMU_TEST = RELEASE / "template_square" / "simu" / "test"
IMAGE_PX = 552
MIN_IOU = 0.97
MAX_MAD = 3.0  # pixel values, over pixels that are cloth in both images


def _load_release() -> tuple[list[str], np.ndarray, np.ndarray]:
    """Return sample names, meshes `[N, 441, 3]` (template units) and images `[N, 552, 552]` uint8."""
    if not SIMU_TEST.is_dir():
        pytest.skip(f"TRTM release sample not found at {SIMU_TEST} (set TRTM_RELEASE_DIR)")
    image_mod = pytest.importorskip("PIL.Image", reason="Pillow is needed to read the release PNGs")
    mesh_paths = sorted(SIMU_TEST.glob("*.simu_mesh.txt"))
    if not mesh_paths:
        pytest.skip(f"no *.simu_mesh.txt under {SIMU_TEST}")
    names, meshes, images = [], [], []
    for path in mesh_paths:
        mesh = np.loadtxt(path)
        assert mesh.shape == (441, 3), f"{path}: expected 441 x 3 vertices, got {mesh.shape}"
        png = path.with_name(path.name.replace(".simu_mesh.txt", ".simu_depth.png"))
        assert png.exists(), f"{png} missing for {path.name}"
        rgb = np.asarray(image_mod.open(png))
        assert rgb.shape == (IMAGE_PX, IMAGE_PX, 3), f"{png}: expected 552 x 552 x 3, got {rgb.shape}"
        assert (rgb[..., 0] == rgb[..., 1]).all() and (rgb[..., 0] == rgb[..., 2]).all(), f"{png}: unequal channels"
        names.append(path.name.split(".")[0])
        meshes.append(mesh)
        images.append(rgb[..., 0])
    return names, np.stack(meshes), np.stack(images)


@pytest.fixture(scope="module")
def release():
    return _load_release()


@pytest.fixture(scope="module")
def rendered(release):
    _, meshes, _ = release
    template = square()
    vertices_w = template_units_to_metres(meshes, template)
    reg = register(vertices_w, template, IMAGE_PX)
    return reg, render_depth(vertices_w, template.faces, reg)


def test_registration_recovers_the_release_frame(release, rendered):
    reg, _ = rendered
    offset_px = np.abs(reg.centre) / reg.pixel
    print(f"\nregistered centre vs stored frame: {int((offset_px.max(axis=1) < 0.5).sum())}/{len(offset_px)} "
          f"samples exact, worst {offset_px.max():.2f} px")
    assert offset_px.max() <= 1.0 + 1e-9


def test_rendered_depth_matches_release_pngs(release, rendered, record_property):
    names, _, images = release
    _, ours = rendered
    ours_mask, theirs_mask = ours != 255, images != 255
    inter = (ours_mask & theirs_mask).sum(axis=(1, 2))
    iou = inter / (ours_mask | theirs_mask).sum(axis=(1, 2))
    diff = np.abs(ours.astype(np.float64) - images.astype(np.float64))
    mad = (diff * (ours_mask & theirs_mask)).sum(axis=(1, 2)) / inter
    worst_iou, worst_mad = int(np.argmin(iou)), int(np.argmax(mad))
    summary = (f"{len(names)} samples: IoU worst {iou[worst_iou]:.4f} ({names[worst_iou]}) mean {iou.mean():.4f}; "
               f"MAD worst {mad[worst_mad]:.3f} ({names[worst_mad]}) mean {mad.mean():.3f}")
    print("\n" + summary)
    record_property("release_summary", summary)
    bad_iou = [f"{n}: {v:.4f}" for n, v in zip(names, iou) if v < MIN_IOU]
    bad_mad = [f"{n}: {v:.3f}" for n, v in zip(names, mad) if v > MAX_MAD]
    assert not bad_iou, f"silhouette IoU < {MIN_IOU}: {bad_iou}"
    assert not bad_mad, f"MAD > {MAX_MAD}: {bad_mad}"
