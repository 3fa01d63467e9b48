from __future__ import annotations

import json
from pathlib import Path

import numpy as np

import pytest

from trtm_bench.data.generate import generate_tier
from trtm_bench.model.gnn import GNNConfig
from trtm_bench.model.checkpoint import CheckpointError, load_checkpoint
from trtm_bench.model.train import TrainConfig, train

TINY = GNNConfig(backbone_depth=18, backbone_width=8, image_size=32, width=16, encoder_hidden=16,
                 decoder_hidden=16, steps=2)


@pytest.fixture(scope="module")
def tiny_set(tmp_path_factory):
    root = tmp_path_factory.mktemp("set")
    generate_tier("drag", 8, root / "drag", shard_size=8, batch=8, progress=False, image_size=32)
    return root


def test_training_lowers_the_loss_and_resumes(tiny_set, tmp_path):
    cfg = TrainConfig(epochs=2, batch_size=4, lr=3e-3, augment=False, noise=None)
    m = train(tiny_set, tmp_path, TINY, cfg, progress=False)
    assert m["epoch"] == 1
    rows = (tmp_path / "history.csv").read_text().splitlines()
    assert len(rows) == 3
    first, second = (float(r.split(",")[1]) for r in rows[1:])
    assert second < first
    # resume: a longer run continues from epoch 2, keeping the two epochs already done
    m = train(tiny_set, tmp_path, TINY, TrainConfig(epochs=3, batch_size=4, lr=3e-3, augment=False, noise=None),
              progress=False)
    resumed = (tmp_path / "history.csv").read_text().splitlines()
    assert m["epoch"] == 2 and len(resumed) == 4 and resumed[:3] == rows
    assert json.loads((tmp_path / "metrics.json").read_text())["best_val_vertex_l1"] > 0
    # other settings do not resume a run made under different ones: it starts afresh
    first_row = (tmp_path / "history.csv").read_text().splitlines()[1]
    m = train(tiny_set, tmp_path, TINY, TrainConfig(epochs=3, batch_size=4, lr=1e-3, augment=False, noise=None),
              progress=False)
    rows = (tmp_path / "history.csv").read_text().splitlines()
    assert m["epoch"] == 2 and len(rows) == 4 and rows[1] != first_row


def test_checkpoints_load_safely_and_check_the_config(tiny_set, tmp_path):
    train(tiny_set, tmp_path, TINY, TrainConfig(epochs=1, batch_size=4), progress=False)
    ck = load_checkpoint(tmp_path / "last.pt", TINY)
    assert ck["epoch"] == 0
    other = GNNConfig(backbone_depth=18, backbone_width=8, image_size=32, width=8, encoder_hidden=16,
                      decoder_hidden=16, steps=2)
    with pytest.raises(CheckpointError, match="model_config"):
        load_checkpoint(tmp_path / "last.pt", other)
    truncated = tmp_path / "cut.pt"
    truncated.write_bytes((tmp_path / "last.pt").read_bytes()[:1000])
    with pytest.raises(CheckpointError, match="cut.pt"):
        load_checkpoint(truncated)


def test_reconstruct_the_authors_release_images(tiny_set, tmp_path):
    from pathlib import Path

    from trtm_bench.cli import main

    release = Path(__file__).resolve().parents[3] / "shared" / "trtm_release" / "template_square" / "real" / "test"
    train(tiny_set, tmp_path / "model", TINY, TrainConfig(epochs=1, batch_size=4), progress=False)
    if release.is_dir():
        src = release / "000000.real_depth.png"
    else:  # no release here: reconstruct one of our own renders
        from PIL import Image

        from trtm_bench.data.loaders import load_dataset
        src = tmp_path / "000000.simu_depth.png"
        Image.fromarray(load_dataset(tiny_set)[0]["depth_u8"].numpy()).save(src)
    assert main(["reconstruct", str(src), "--checkpoint", str(tmp_path / "model" / "last.pt"),
                 "--out", str(tmp_path / "rec"), "--no-test-aug"]) == 0
    rows = (tmp_path / "rec" / "000000.real.txt" if release.is_dir() else tmp_path / "rec" / "000000.simu.txt")
    values = np.loadtxt(rows)
    assert values.shape == (441, 4) and set(np.unique(values[:, 3])) <= {0.0, 1.0}
    assert any(p.suffix == ".obj" for p in (tmp_path / "rec").iterdir())


def test_noise_touches_only_cloth_pixels(tiny_set):
    from trtm_bench.data.loaders import collate, load_dataset
    from trtm_bench.model.train import _noisy
    from trtm_bench.render.sensor import make_sensor

    batch = collate([load_dataset(tiny_set)[i] for i in range(2)])
    noisy = _noisy(batch, make_sensor("two_scale"), 0, 0, [0, 1])
    before, after = batch["depth_u8"].numpy(), noisy["depth_u8"].numpy()
    cloth = before != 255
    assert (after[~cloth] == 255).all() and (after[cloth] != before[cloth]).any() and (after[cloth] < 255).all()


def test_two_processes_under_torchrun_train_as_one(tiny_set, tmp_path):
    """DDP over two CPU processes (gloo) on the same global batch gives the same losses and weights.

    One step on one global batch of 8 (4 a process): its training loss checks the shared batch-norm
    statistics, the weights and the validation after it the averaged gradients. (Adam's first step
    moves a weight by about lr * sign(gradient), so the few weights whose gradient is at rounding
    level step either way; a second step amplifies those by how much depends on the images: on the
    8-bit network input, two steps of 4 left 34 weights apart after the first step and 15k after the
    second, one step of 8 leaves 2.)"""
    import os
    import subprocess
    import sys
    from pathlib import Path

    import torch

    args = ["train", "--data", str(tiny_set), "--model", "tiny", "--epochs", "1", "--batch", "8",
            "--lr", "3e-3"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    one, two = tmp_path / "one", tmp_path / "two"
    subprocess.run([sys.executable, "-m", "trtm_bench.cli", *args, "--out", str(one)], check=True, env=env,
                   capture_output=True)
    torchrun = Path(sys.executable).with_name("torchrun")
    done = subprocess.run([str(torchrun), "--nproc-per-node", "2", "--master-port", "29517", "-m", "trtm_bench.cli",
                           *args, "--out", str(two)], env=env, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr[-3000:]
    h1 = np.loadtxt(one / "history.csv", delimiter=",", skiprows=1)
    h2 = np.loadtxt(two / "history.csv", delimiter=",", skiprows=1)
    np.testing.assert_allclose(h2, h1, rtol=1e-5, atol=1e-6)
    w1 = torch.load(one / "last.pt", weights_only=True)["model"]
    w2 = torch.load(two / "last.pt", weights_only=True)["model"]
    assert w1.keys() == w2.keys()
    # Adam's first steps move each weight by about lr * sign(gradient), so the few weights whose
    # gradient is at rounding level may step either way; a wrong gradient average moves most of them.
    off = sum(int(((w1[k].double() - w2[k].double()).abs() > 1e-4).sum()) for k in w1)
    total = sum(w1[k].numel() for k in w1)
    assert off <= 1e-3 * total, f"{off} of {total} weights differ by more than 1e-4"


def test_a_run_on_other_data_starts_afresh(tiny_set, tmp_path):
    cfg = TrainConfig(epochs=1, batch_size=4, lr=3e-3, augment=False, noise=None)
    train(tiny_set, tmp_path, TINY, cfg, progress=False)
    first = (tmp_path / "history.csv").read_text().splitlines()
    other = tmp_path / "other"
    generate_tier("drag", 8, other / "drag", shard_size=8, batch=8, seed=5, progress=False, image_size=32)
    m = train(other, tmp_path, TINY, TrainConfig(epochs=2, batch_size=4, lr=3e-3, augment=False, noise=None),
              progress=False)
    rows = (tmp_path / "history.csv").read_text().splitlines()
    assert m["epoch"] == 1 and len(rows) == 3 and rows[1] != first[1]


def test_profile_lr_overrides_the_train_section():
    import yaml

    from trtm_bench.model.train import train_config_from_params

    with open(Path(__file__).resolve().parents[2] / "params.yaml") as fh:
        params = yaml.safe_load(fh)
    params["base"]["profile"] = "cpu"
    params["profiles"]["cpu"].update(lr=3e-3, lr_decay_every=7)
    cfg = train_config_from_params(params)
    assert (cfg.lr, cfg.lr_decay_every, cfg.epochs) == (3e-3, 7, params["profiles"]["cpu"]["epochs"])
    params["base"]["profile"] = "paper"  # no override: the train section's
    cfg = train_config_from_params(params)
    assert (cfg.lr, cfg.lr_decay_every) == (params["train"]["lr"], params["train"]["lr_decay_every"])
    del params["train"]["keypoint_weight"]
    with pytest.raises(KeyError):
        train_config_from_params(params)
