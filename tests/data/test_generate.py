from __future__ import annotations

import json

import numpy as np
import pytest

from trtm_bench.data import schema
from trtm_bench.data.generate import generate_tier
from trtm_bench.data.shards import DataError, read_shard, shard_name


def _small(tmp_path, **kw):
    args = dict(count=5, seed=3, shard_size=2, batch=2, template="smaller_square", progress=False, image_size=64)
    args.update(kw)
    return generate_tier("drag", out=tmp_path, **args)


def test_generate_writes_verified_shards_and_manifest(tmp_path):
    manifest = _small(tmp_path)
    assert manifest["samples"] == 5 and len(manifest["shards"]) == 3
    assert manifest["rejected_draws"] == sum(s["rejected_draws"] for s in manifest["shards"])
    on_disk = json.loads((tmp_path / "manifest.json").read_text())
    assert on_disk == manifest
    arrays = read_shard(tmp_path / shard_name(0))
    assert arrays[schema.VERTICES].shape == (2, 441, 3)
    assert arrays[schema.DEPTH_U8].shape == (2, 64, 64) and arrays[schema.DEPTH_U8].dtype == np.uint8
    sil = arrays[schema.SILHOUETTE]
    assert ((arrays[schema.DEPTH_U8] != 255) == sil).all() and sil.any(axis=(1, 2)).all()
    assert (arrays[schema.HEIGHT][sil] > 0).all() and (arrays[schema.HEIGHT][~sil] == 0).all()
    assert arrays[schema.VISIBLE].shape == (2, 441) and arrays[schema.VISIBLE].any(axis=1).all()
    assert arrays[schema.CAMERA].shape == (2, 4)
    assert json.loads(str(arrays[schema.ACTIONS][0]))[1]["action"] == "drag"
    assert arrays[schema.SAMPLE_INDEX].tolist() == [0, 1]


def test_same_params_same_bytes_whatever_the_job_layout(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    _small(a)
    _small(b, job=(1, 2), batch=1)
    _small(b, job=(0, 2), batch=1)
    for s in range(3):
        assert (a / shard_name(s)).read_bytes() == (b / shard_name(s)).read_bytes()


def test_resume_skips_verified_and_redoes_damaged_shards(tmp_path):
    _small(tmp_path)
    before = {s: (tmp_path / shard_name(s)).stat().st_mtime_ns for s in range(3)}
    # damage shard 1, remove shard 2 (a killed run): a rerun makes exactly those
    path1 = tmp_path / shard_name(1)
    path1.write_bytes(path1.read_bytes()[:-10])
    (tmp_path / shard_name(2)).unlink()
    with pytest.raises(DataError, match="sha256"):
        read_shard(path1)
    _small(tmp_path)
    assert (tmp_path / shard_name(0)).stat().st_mtime_ns == before[0]
    read_shard(path1)
    read_shard(tmp_path / shard_name(2))


def test_shards_made_by_other_code_are_remade(tmp_path, monkeypatch):
    import trtm_bench.data.generate as gen

    first = _small(tmp_path)
    before = {s: (tmp_path / shard_name(s)).stat().st_mtime_ns for s in range(3)}
    assert len(first["code_sha256"]) == 64 and _small(tmp_path)["config_sha256"] == first["config_sha256"]
    assert all((tmp_path / shard_name(s)).stat().st_mtime_ns == before[s] for s in range(3))
    monkeypatch.setattr(gen, "generator_code_sha256", lambda: "0" * 64)
    other = _small(tmp_path)
    assert other["code_sha256"] == "0" * 64 and other["config_sha256"] != first["config_sha256"]
    assert all((tmp_path / shard_name(s)).stat().st_mtime_ns != before[s] for s in range(3))


def test_bad_shards_are_named(tmp_path):
    _small(tmp_path, count=2)
    side = tmp_path / "shard-00000.json"
    meta = json.loads(side.read_text())
    meta["schema_version"] = 99
    side.write_text(json.dumps(meta))
    with pytest.raises(DataError, match=r"shard-00000\.json.*schema_version 99, expected 2"):
        read_shard(tmp_path / shard_name(0))
    with pytest.raises(DataError, match="shard file missing"):
        read_shard(tmp_path / shard_name(7))
    with pytest.raises(ValueError, match="tier"):
        generate_tier("crumple", 1, tmp_path)


@pytest.mark.slow  # starting a local Ray takes minutes on 2 cores
def test_ray_executor_makes_the_same_bytes(tmp_path):
    ray = pytest.importorskip("ray")
    local, remote = tmp_path / "local", tmp_path / "ray"
    _small(local)
    try:
        manifest = _small(remote, executor="ray", ray_workers=2)
    finally:
        ray.shutdown()
    assert manifest["samples"] == 5
    for s in range(3):
        assert (local / shard_name(s)).read_bytes() == (remote / shard_name(s)).read_bytes()


def test_load_dataset_streams_and_splits(tmp_path):
    from torch.utils.data import DataLoader

    from trtm_bench.data.loaders import collate, load_dataset

    generate_tier("drag", 6, tmp_path / "drag", shard_size=4, batch=4, template="smaller_square", progress=False,
                  image_size=32)
    generate_tier("drop", 3, tmp_path / "drop", shard_size=4, batch=4, template="smaller_square", progress=False,
                  image_size=32)
    ds = load_dataset(tmp_path)
    assert len(ds) == 9
    parts = [load_dataset(tmp_path, split=s, split_fractions=(0.5, 0.25)) for s in ("train", "val", "test")]
    assert sum(len(p) for p in parts) == 9
    batch = next(iter(DataLoader(ds, batch_size=4, collate_fn=collate)))
    assert batch[schema.VERTICES].shape == (4, 441, 3)
    assert batch[schema.DEPTH_U8].shape == (4, 32, 32) and batch[schema.KEYPOINTS_XYZ].shape == (4, 9, 3)
    assert batch["tier"] == ["drag"] * 4
    only_drop = load_dataset(tmp_path, tiers=("drop",))
    assert len(only_drop) == 3 and only_drop[0]["tier"] == "drop"
    with pytest.raises(DataError, match="no manifest"):
        load_dataset(tmp_path / "nothing")


def test_sample_grid_writes_a_png(tmp_path):
    from trtm_bench.report.dataset import sample_grid

    generate_tier("fold", 2, tmp_path / "fold", shard_size=2, batch=2, template="smaller_square", progress=False,
                  image_size=32)
    out = sample_grid(tmp_path, tmp_path / "grid.png", per_tier=3)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_extension_slips_the_grippers_and_calibrates_the_sensor(tmp_path):
    from trtm_bench.render.sensor import Calibration

    plain = _small(tmp_path / "plain", count=2)
    cal = Calibration(scale=0.1, offset_m=0.004, tilt_x=0.02)
    extended = _small(tmp_path / "ext", count=2, calibration=cal)
    slipped = _small(tmp_path / "slip", count=2, slip=0.3)
    # A perfect gripper and sensor leave the config (and so existing data) as it was.
    assert _small(tmp_path / "same", count=2, slip=0.0, calibration=Calibration())["config_sha256"] == plain["config_sha256"]
    assert extended["sensor_calibration"] == {"scale": 0.1, "offset_m": 0.004, "tilt_x": 0.02, "tilt_y": 0.0}
    assert slipped["gripper_slip"] == 0.3
    assert len({plain["config_sha256"], extended["config_sha256"], slipped["config_sha256"]}) == 3
    a, b = read_shard(tmp_path / "plain" / shard_name(0)), read_shard(tmp_path / "ext" / shard_name(0))
    # Same cloth, same silhouette; heights are what the calibrated sensor reports, computed here
    # from the pixel grid directly.
    np.testing.assert_array_equal(a[schema.VERTICES], b[schema.VERTICES])
    np.testing.assert_array_equal(a[schema.SILHOUETTE], b[schema.SILHOUETTE])
    sil = a[schema.SILHOUETTE]
    n = sil.shape[-1]
    x = (np.arange(n) + 0.5 - n / 2) * a[schema.CAMERA][:, 2][:, None, None]
    expect = 1.1 * a[schema.HEIGHT].astype(np.float64) + 0.004 + 0.02 * x
    np.testing.assert_allclose(b[schema.HEIGHT][sil].astype(np.float64), expect[sil], atol=2e-5, rtol=2e-3)
    # A slipping pinch drags the cloth a shorter way.
    c = read_shard(tmp_path / "slip" / shard_name(0))
    moved = np.linalg.norm(a[schema.VERTICES].mean(1) - c[schema.VERTICES].mean(1), axis=-1)
    assert (moved > 1e-3).all()
    with pytest.raises(ValueError, match="slip"):
        _small(tmp_path / "bad", count=1, slip=1.0)


def test_shuffled_training_access_reads_each_shard_once(tmp_path, monkeypatch):
    import torch

    from trtm_bench.data import loaders
    from trtm_bench.data.loaders import load_dataset
    from trtm_bench.model.train import _global_batches

    _small(tmp_path, count=9, shard_size=2)
    reads = []
    real = loaders.read_shard
    monkeypatch.setattr(loaders, "read_shard", lambda path, *a, **k: reads.append(path) or real(path, *a, **k))
    ds = load_dataset(tmp_path, cache_shards=None)
    order = torch.randperm(len(ds), generator=torch.Generator().manual_seed(0)).tolist()
    for i in order:
        ds[i]
    assert len(reads) == len(set(reads)) == 5          # all shards cached: each read once
    assert ds.memory_bytes() > 9 * 64 * 64
    # A set too big to cache: shards a window at a time, every sample once, and a cache of one
    # window (2 shards) reads each shard once.
    shards = ds.shard_ids()
    assert shards.tolist() == [0, 0, 1, 1, 2, 2, 3, 3, 4]
    batches = _global_batches(len(ds), 3, 1, torch.Generator().manual_seed(1), shards, window=2)
    flat = [i for b in batches for i in b]
    assert sorted(flat) == list(range(9))
    reads.clear()
    small = load_dataset(tmp_path, cache_shards=2)
    for i in flat:
        small[i]
    assert len(reads) == 5


def test_named_tier_ranges_reach_the_actions_and_the_manifest(tmp_path):
    from trtm_bench.cloth.actions import DragRanges
    from trtm_bench.cloth.tiers import TIER_RANGES, TierRanges, tier_ranges
    from trtm_bench.errors import InputError

    assert tier_ranges("paper") == TierRanges() and tier_ranges("paper").is_default
    assert not tier_ranges("blender_fit").is_default and set(TIER_RANGES) >= {"paper", "blender_fit"}
    with pytest.raises(InputError, match="tier ranges 'gentle'"):
        tier_ranges("gentle")
    plain = _small(tmp_path / "plain", count=2)
    named = _small(tmp_path / "named", count=2, ranges=TierRanges())
    assert "tier_ranges" not in plain and plain["config_sha256"] == named["config_sha256"]
    high = _small(tmp_path / "high", count=2, ranges=TierRanges(drag=DragRanges(lift_low=0.2, lift_high=0.2)))
    assert high["tier_ranges"]["drag"]["lift_high"] == 0.2 and high["config_sha256"] != plain["config_sha256"]
    acts = [json.loads(a) for a in read_shard(tmp_path / "high" / shard_name(0))[schema.ACTIONS]]
    assert [a[1]["lift_m"] for a in acts] == [0.2, 0.2]
    low = [json.loads(a)[1]["lift_m"] for a in read_shard(tmp_path / "plain" / shard_name(0))[schema.ACTIONS]]
    assert max(low) < 0.15
    with pytest.raises(InputError, match="ranges"):
        _small(tmp_path / "bad", count=2, ranges={"drag": {}})
