"""The downstream A/B of a fitted extension: same seeds, same start, only the simulator differs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from trtm_bench.cloth.params import ClothParams
from trtm_bench.data import schema
from trtm_bench.data.shards import read_shard, shard_name
from trtm_bench.gap.downstream import downstream_markdown, paired_gain, run_downstream
from trtm_bench.gap.extend import write_extension
from trtm_bench.gap.forward import ModelSpec
from trtm_bench.model.gnn import GNNConfig
from trtm_bench.model.checkpoint import load_checkpoint
from trtm_bench.model.train import TrainConfig, train

TINY = GNNConfig(backbone_depth=18, backbone_width=8, image_size=32, width=16, encoder_hidden=16,
                 decoder_hidden=16, steps=2)
CFG = TrainConfig(epochs=1, batch_size=4, lr=3e-3, noise=None)
RELEASE = Path(__file__).resolve().parents[3] / "shared" / "trtm_release"


def test_paired_gain_is_the_mean_difference_with_an_interval():
    rng = np.random.default_rng(0)
    before = rng.normal(10.0, 1.0, 40)
    helped = paired_gain(before, before - 2.0 + rng.normal(0, 0.1, 40))
    assert helped["n"] == 40 and abs(helped["mean"] - 2.0) < 0.1 and helped["significant"]
    assert helped["ci_low"] < helped["mean"] < helped["ci_high"]
    same = paired_gain(before, before + rng.normal(0, 0.5, 40))
    assert same["ci_low"] < 0 < same["ci_high"] and not same["significant"]
    one = paired_gain(np.array([1.0, np.nan]), np.array([0.5, 2.0]))
    assert one["n"] == 1 and not one["significant"] and np.isnan(one["ci_low"])


def test_fine_tuning_starts_from_the_given_weights(tmp_path):
    from trtm_bench.data.generate import generate_tier

    generate_tier("drag", 4, tmp_path / "data" / "drag", shard_size=4, batch=4, progress=False, image_size=32)
    train(tmp_path / "data", tmp_path / "ref", TINY, CFG, progress=False)
    still = TrainConfig(epochs=1, batch_size=4, lr=0.0, noise=None, seed=5)
    train(tmp_path / "data", tmp_path / "ft", TINY, still, progress=False, init=tmp_path / "ref" / "best.pt")
    ref = load_checkpoint(tmp_path / "ref" / "best.pt")["model"]
    ft = load_checkpoint(tmp_path / "ft" / "best.pt")["model"]
    fresh_cfg = TrainConfig(epochs=1, batch_size=4, lr=0.0, noise=None, seed=5)
    train(tmp_path / "data", tmp_path / "fresh", TINY, fresh_cfg, progress=False)
    fresh = load_checkpoint(tmp_path / "fresh" / "best.pt")["model"]
    weights = [k for k in ref if k.endswith("weight") and ref[k].dtype.is_floating_point]
    assert all(torch.equal(ref[k], ft[k]) for k in weights)          # lr 0: the start is kept
    assert not all(torch.equal(ref[k], fresh[k]) for k in weights)   # without init: another start


@pytest.mark.skipif(not (RELEASE / "template_square" / "real").is_dir(), reason="needs the TRTM release sample")
def test_downstream_compares_models_that_differ_only_by_the_simulator(tmp_path):
    from trtm_bench.data.generate import generate_tier

    generate_tier("drag", 4, tmp_path / "ref_data" / "drag", shard_size=4, batch=4, progress=False, image_size=32)
    train(tmp_path / "ref_data", tmp_path / "ref", TINY, CFG, progress=False)
    spec = ModelSpec(ClothParams(thickness=0.008), depth_offset_m=0.01)
    ext = write_extension(tmp_path / "gap", spec, ["thickness", "depth_calibration"])["extension"]
    out = tmp_path / "downstream"
    kw = dict(count=2, epochs=1, model_cfg=TINY, train_cfg=CFG, shard_size=2, batch=2, image_size=32,
              test_rotations=1, limit=3, progress=False)
    result = run_downstream(ext, tmp_path / "ref" / "best.pt", RELEASE, out, **kw)
    # Same draws, other model: the cloths' seeds agree, their heights do not.
    a, b = read_shard(out / "original" / "drag" / shard_name(0)), read_shard(out / "extended" / "drag" / shard_name(0))
    np.testing.assert_array_equal(a[schema.SEED], b[schema.SEED])
    assert not np.array_equal(a[schema.HEIGHT], b[schema.HEIGHT])
    manifest = json.loads((out / "extended" / "drag" / "manifest.json").read_text())
    assert manifest["cloth_params"]["thickness"] == 0.008 and manifest["sensor_calibration"]["offset_m"] == 0.01
    for metric in ("L_sil", "L_cham"):
        g = result["gain"]["T_real"][metric]
        assert g["n"] == 3
        arms = [result["arms"][arm]["sources"]["T_real"][metric]["mean"] for arm in ("original", "extended")]
        assert g["mean"] == pytest.approx(arms[0] - arms[1], abs=1e-6)
    assert json.loads((out / "downstream.json").read_text())["gain"] == json.loads(json.dumps(result["gain"]))
    assert "| T_real | L_cham |" in downstream_markdown(result)
    # A rerun reuses the shards and the finished fine-tuning.
    before = (out / "extended" / "drag" / shard_name(0)).stat().st_mtime_ns
    again = run_downstream(ext, tmp_path / "ref" / "best.pt", RELEASE, out, **kw)
    assert (out / "extended" / "drag" / shard_name(0)).stat().st_mtime_ns == before
    assert again["gain"] == result["gain"]
