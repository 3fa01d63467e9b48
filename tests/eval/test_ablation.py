"""Table 2 variants: each prepares its own model (or reuses the reference) and is evaluated."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from trtm_bench.data.generate import generate_tier
from trtm_bench.eval.ablation import VARIANTS, get_variant, prepare, run
from trtm_bench.model.gnn import GNNConfig
from trtm_bench.model.checkpoint import load_checkpoint
from trtm_bench.model.train import TrainConfig, train
from trtm_bench.model.tune import TuneConfig

TINY = GNNConfig(backbone_depth=18, backbone_width=8, image_size=32, width=16, encoder_hidden=16,
                 decoder_hidden=16, steps=2)
CFG = TrainConfig(epochs=1, batch_size=4, lr=3e-3, noise=None)
RELEASE = Path(__file__).resolve().parents[3] / "shared" / "trtm_release"


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    root = tmp_path_factory.mktemp("ablation")
    generate_tier("drag", 8, root / "data" / "drag", shard_size=8, batch=8, progress=False, image_size=32)
    train(root / "data", root / "reference", TINY, CFG, progress=False)
    return root


def test_the_paper_rows_are_all_there():
    assert list(VARIANTS) == ["no_attention", "no_train_aug", "no_test_aug", "synthetic_trained",
                              "tune_training", "tune_optimising"]
    with pytest.raises(ValueError, match="variant"):
        get_variant("no_such_row")


def test_retrained_variants_change_only_what_they_name(world):
    ck = prepare(get_variant("no_attention"), world / "no_attention", data=world / "data",
                 reference=world / "reference", model_cfg=TINY, train_cfg=CFG, progress=False)
    saved = load_checkpoint(ck)
    assert saved["model_config"]["attention"] is False
    ck = prepare(get_variant("no_test_aug"), world / "x", data=world / "data", reference=world / "reference",
                 model_cfg=TINY, train_cfg=CFG, progress=False)
    assert ck == world / "reference" / "best.pt"
    with pytest.raises(FileNotFoundError, match="reference"):
        prepare(get_variant("no_test_aug"), world / "x", data=world / "data", reference=world / "missing",
                model_cfg=TINY, train_cfg=CFG, progress=False)


def test_variants_are_evaluated_with_their_own_settings(world):
    kw = dict(data=world / "data", reference=world / "reference", model_cfg=TINY, train_cfg=CFG,
              tune_cfg=TuneConfig(steps=2, image_size=32, max_points=128), eval_limit=2, sources=("T_simu",),
              synthetic_split="all",
              progress=False)
    plain = run("no_test_aug", world / "nta", world / "nta.json", **kw)
    assert plain["test_rotations"] == 1 and plain["ablation"]["key"] == "no_test_aug"
    assert json.loads((world / "nta.json").read_text())["variant"] == "no_test_aug"
    tuned = run("tune_optimising", world / "to", world / "to.json", **kw)
    assert tuned["test_rotations"] == 8 and tuned["ablation"]["tuning"]["config"]["steps"] == 2
    assert tuned["sources"]["T_simu"]["n_samples"] == 2


@pytest.mark.skipif(not RELEASE.is_dir(), reason="needs the TRTM release sample beside the project")
def test_tuning_by_training_changes_the_weights_on_measured_images(world):
    ck = prepare(get_variant("tune_training"), world / "tt", data=world / "data", reference=world / "reference",
                 model_cfg=TINY, train_cfg=CFG, release=RELEASE,
                 tune_cfg=TuneConfig(lr=0.05, image_size=32, max_points=128), tune_epochs=1, progress=False)
    before = load_checkpoint(world / "reference" / "best.pt")["model"]
    after = load_checkpoint(ck, TINY)["model"]
    changed = [k for k in before if before[k].dtype.is_floating_point and not torch.equal(before[k], after[k])]
    assert changed, "fine-tuning left every weight as it was"
