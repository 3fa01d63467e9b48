"""The paper's ablations (Table 2): one named variant of the reconstruction model each, prepared
(trained, fine-tuned or reused) and evaluated on the same sources.

| key                 | what changes                                                   | model used              |
|---------------------|----------------------------------------------------------------|-------------------------|
| `synthetic_trained` | nothing: the reference, trained on synthetic data only         | the reference checkpoint |
| `no_attention`      | Eq. 4's learned weights replaced by the vanilla mean           | trained afresh           |
| `no_train_aug`      | no random rotations and no sensor noise in training            | trained afresh           |
| `no_test_aug`       | no 8-rotation test-time selection                              | the reference checkpoint |
| `tune_training`     | the reference fine-tuned on unlabelled measured images with    | fine-tuned copy          |
|                     | pixel-wise losses only (silhouette, chamfer, edge regulariser) |                          |
| `tune_optimising`   | each prediction refined against its own observation by the     | the reference checkpoint |
|                     | same losses                                                    |                          |

Tuning by training uses the measured images it is later evaluated on, without their labels (the
release publishes no other real images); the result says so in its `tuning` record.
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from trtm_bench.model.gnn import GNNConfig, TemplateGNN
from trtm_bench.model.checkpoint import load_model
from trtm_bench.model.train import TrainConfig, save_checkpoint, train
from trtm_bench.model.tune import TuneConfig, tune_by_training

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Variant:
    """One row of Table 2."""

    key: str
    label: str
    retrain: bool = False          # trained afresh with the changes below
    attention: bool = True
    train_augment: bool = True
    test_rotations: int = 8
    tune: str | None = None        # "training" | "optimising"


VARIANTS: dict[str, Variant] = {v.key: v for v in (
    Variant("no_attention", "No attention weights", retrain=True, attention=False),
    Variant("no_train_aug", "No train augmentation", retrain=True, train_augment=False),
    Variant("no_test_aug", "No test augmentation", test_rotations=1),
    Variant("synthetic_trained", "Synthetic-trained GNN"),
    Variant("tune_training", "Tune by training", tune="training"),
    Variant("tune_optimising", "Tune by optimizing", tune="optimising"),
)}
REFERENCE = "synthetic_trained"


def get_variant(key: str) -> Variant:
    try:
        return VARIANTS[key]
    except KeyError:
        raise ValueError(f"variant: expected one of {list(VARIANTS)}, got {key!r}") from None


def _model_from(checkpoint: Path) -> tuple[TemplateGNN, GNNConfig, dict[str, Any]]:
    return load_model(checkpoint)


def measured_images(release: str | Path, image_size: int, cloth: str = "template_square",
                    split: str = "test") -> torch.Tensor:
    """The release's real depth images of one cloth as model input, made as the authors' loader makes it
    (OpenCV bilinear to 720, then to `image_size`, / 255): `[N, 1, S, S]` in [0, 1]."""
    from trtm_bench.data.release import INPUT, load_trtm_release

    ds = load_trtm_release(release, cloth, kind="real", split=split, input_size=image_size)
    return torch.stack([ds[i][INPUT] for i in range(len(ds))])


def prepare(variant: Variant, out: str | Path, *, data: str | Path, reference: str | Path,
            model_cfg: GNNConfig, train_cfg: TrainConfig, release: str | Path | None = None,
            tune_cfg: TuneConfig | None = None, tune_epochs: int = 10, progress: bool = True) -> Path:
    """Make the checkpoint a variant is evaluated with; returns its path.

    `reference` is the reference run's folder (its `best.pt`); retrained variants train into `out`
    (resuming as `model.train.train` does), `tune_training` writes its fine-tuned copy there.
    """
    tune_cfg = tune_cfg or TuneConfig()
    out = Path(out)
    ref = Path(reference) / "best.pt"
    if variant.retrain:
        cfg = dataclasses.replace(model_cfg, attention=variant.attention)
        tcfg = train_cfg if variant.train_augment else dataclasses.replace(train_cfg, augment=False, noise=None)
        train(data, out, cfg, tcfg, progress=progress)
        return out / "best.pt"
    if not ref.exists():
        raise FileNotFoundError(f"{ref}: the reference model of variant {variant.key!r} is missing (run the train stage)")
    if variant.tune != "training":
        return ref
    if release is None:
        raise ValueError(f"variant {variant.key!r} needs measured images (release=...)")
    model, cfg, ck = _model_from(ref)
    images = measured_images(release, cfg.image_size)
    torch.manual_seed(tune_cfg.seed)
    history = tune_by_training(model, images, cfg=tune_cfg, epochs=tune_epochs, progress=progress)
    log.info("tune by training on %d images: pixel loss %.4f -> %.4f", len(images), history[0], history[-1])
    opt = torch.optim.Adam(model.parameters())
    out.mkdir(parents=True, exist_ok=True)
    save_checkpoint(out / "best.pt", model, opt, int(ck["epoch"]), float(ck["best_val"]), cfg)
    return out / "best.pt"


def describe(variant: Variant, tune_cfg: TuneConfig, tune_epochs: int) -> dict[str, Any]:
    """What a variant changed, for its evaluation record."""
    record: dict[str, Any] = dataclasses.asdict(variant)
    if variant.tune:
        record["tuning"] = {"config": dataclasses.asdict(tune_cfg),
                            "epochs": tune_epochs if variant.tune == "training" else None,
                            "images": "the evaluated measured images, without labels" if variant.tune == "training"
                            else "each evaluated image, its own observation only"}
    return record


def run(variant: Variant | str, out: str | Path, result: str | Path, *, data: str | Path, reference: str | Path,
        model_cfg: GNNConfig, train_cfg: TrainConfig, release: str | Path | None = None,
        labels: str | Path | None = None, tune_cfg: TuneConfig | None = None, tune_epochs: int = 10,
        eval_limit: int | None = None, sources: tuple[str, ...] | None = None, synthetic_split: str = "test",
        progress: bool = True) -> dict[str, Any]:
    """Prepare a variant's model and evaluate it on the Table 1 sources; writes the evaluation JSON
    (`eval.evaluate` schema, plus an `ablation` record) atomically to `result` and returns it."""
    from trtm_bench.eval.evaluate import evaluate
    from trtm_bench.io import atomic_write_json

    variant = get_variant(variant) if isinstance(variant, str) else variant
    tune_cfg = tune_cfg or TuneConfig()
    checkpoint = prepare(variant, out, data=data, reference=reference, model_cfg=model_cfg, train_cfg=train_cfg,
                         release=release, tune_cfg=tune_cfg, tune_epochs=tune_epochs, progress=progress)
    record = evaluate(checkpoint, variant.key, synthetic=data, release=release, labels=labels,
                      test_rotations=variant.test_rotations, limit=eval_limit, sources=sources,
                      synthetic_split=synthetic_split,
                      tune_steps=tune_cfg.steps if variant.tune == "optimising" else None, progress=progress)
    record["ablation"] = describe(variant, tune_cfg, tune_epochs)
    atomic_write_json(result, record)
    return record
