from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from trtm_bench.data import schema
from trtm_bench.data.release import COLOR, load_trtm_release, read_mesh
from trtm_bench.data.shards import DataError

RELEASE = Path(os.environ.get("TRTM_RELEASE_DIR", Path(__file__).resolve().parents[3] / "shared" / "trtm_release"))
needs_release = pytest.mark.skipif(not (RELEASE / "template_square").is_dir(), reason=f"no release data at {RELEASE}")


@needs_release
def test_simulated_samples_load_in_metres():
    ds = load_trtm_release(RELEASE, "template_square", "simu", "test")
    assert len(ds) == 60
    s = ds[0]
    assert s[schema.DEPTH_U8].shape == (720, 720) and s[schema.VERTICES].shape == (441, 3)
    x = s[schema.VERTICES].numpy()
    # a 0.30 m cloth, crumpled: its xy extent is at most its side, heights a few cm
    span = x[:, :2].max(0) - x[:, :2].min(0)
    assert 0.05 < span.max() <= 0.43 and 0 <= x[:, 2].min() and x[:, 2].max() < 0.15
    assert s[schema.SILHOUETTE].any()


@needs_release
@pytest.mark.parametrize("cloth", ["template_square", "smaller_square", "larger_square", "rectangle", "shirt"])
def test_real_samples_of_every_cloth(cloth):
    ds = load_trtm_release(RELEASE, cloth, "real", "test", image_size=224)
    assert len(ds) == 10
    s = ds[3]
    assert s[schema.DEPTH_U8].shape == (224, 224) and s[COLOR].shape == (224, 224, 3)
    assert 0.05 < s[schema.SILHOUETTE].float().mean() < 0.9


def _fake(tmp_path, kind="simu", size=552, mesh_rows=441, channels_equal=True):
    from PIL import Image

    folder = tmp_path / "template_square" / kind / "test"
    folder.mkdir(parents=True)
    img = np.full((size, size, 3), 255, np.uint8)
    img[100:200, 100:200] = 190
    if not channels_equal:
        img[150, 150, 1] = 10
    Image.fromarray(img).save(folder / f"000000.{kind}_depth.png")
    if kind == "simu":
        np.savetxt(folder / "000000.simu_mesh.txt", np.zeros((mesh_rows, 3)))
    else:
        Image.fromarray(img).save(folder / "000000.real_color.png")
    return tmp_path


def test_bad_release_files_are_named(tmp_path):
    root = _fake(tmp_path / "a", mesh_rows=440)
    with pytest.raises(DataError, match=r"000000\.simu_mesh\.txt: 440 rows .* expected 441"):
        load_trtm_release(root)[0]
    root = _fake(tmp_path / "b", size=500)
    with pytest.raises(DataError, match=r"000000\.simu_depth\.png: image is 500x500, expected 552x552"):
        load_trtm_release(root)[0]
    root = _fake(tmp_path / "c", kind="real", size=720, channels_equal=False)
    with pytest.raises(DataError, match="channels differ"):
        load_trtm_release(root, kind="real")[0]
    with pytest.raises(DataError, match="no such folder"):
        load_trtm_release(tmp_path / "nowhere")
    good = _fake(tmp_path / "d")
    assert load_trtm_release(good, image_size=720)[0][schema.DEPTH_U8].shape == (720, 720)
    (tmp_path / "e.txt").write_text("1 2\n3 4\n")
    with pytest.raises(DataError, match="expected 441 rows"):
        read_mesh(tmp_path / "e.txt")


def test_export_round_trips_through_the_release_loader(tmp_path):
    from trtm_bench.cli import main
    from trtm_bench.data.generate import generate_tier
    from trtm_bench.data.loaders import load_dataset
    from trtm_bench.render.registration import register
    from trtm_bench.cloth.templates import square

    generate_tier("drop", 2, tmp_path / "set" / "drop", shard_size=2, batch=2, progress=False, image_size=32)
    assert main(["export", "--format", "trtm", str(tmp_path / "set"), str(tmp_path / "out"), "--split", "test"]) == 0
    ours = load_dataset(tmp_path / "set")
    theirs = load_trtm_release(tmp_path / "out", "template_square", "simu", "test", image_size=552)
    assert len(theirs) == 2
    x = ours[1][schema.VERTICES].numpy().astype(np.float64)
    reg = register(x, square(), 552)
    expected = reg.to_frame(x)
    assert np.abs(theirs[1][schema.VERTICES].numpy() - expected).max() < 1e-6
    assert theirs[1][schema.SILHOUETTE].any()
