"""Reconstruction checkpoints: reading them safely and the network they hold.

A checkpoint is a `torch.save` dict written by `model.train.save_checkpoint`: `version`,
`model_config` (the `GNNConfig` fields), `model` (the weights), `epoch`, `best_val`, `train_config`,
`optimizer`. Every reader goes through `load_checkpoint` (`weights_only=True`, no pickle) and the
network through `load_model`.
"""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path
from typing import Any

import torch

from trtm_bench.errors import InputError
from trtm_bench.model.gnn import GNNConfig, TemplateGNN

CHECKPOINT_VERSION = 1


class CheckpointError(InputError):
    """A checkpoint file is unreadable, truncated or from another model config."""


def _load_failure(exc: BaseException) -> str:
    """One line saying why `torch.load` refused a file: the unpickler's own reason, not torch's advice to
    load it unsafely."""
    text = str(exc)
    if "WeightsUnpickler error:" in text:
        text = text.split("WeightsUnpickler error:", 1)[1].split("Check the documentation", 1)[0]
        return f"not plain tensors and numbers: {' '.join(text.split())}"
    return " ".join(text.split()) or type(exc).__name__


def load_checkpoint(path: str | Path, cfg: GNNConfig | None = None) -> dict[str, Any]:
    """Load a checkpoint safely (`weights_only=True`); errors name the file and what is wrong."""
    path = Path(path)
    try:
        ck = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # truncated zip, not a torch file, unsafe content
        raise CheckpointError(f"{path}: not a readable checkpoint ({_load_failure(exc)})") from exc
    if not isinstance(ck, dict) or ck.get("version") != CHECKPOINT_VERSION:
        raise CheckpointError(f"{path}: expected a checkpoint of version {CHECKPOINT_VERSION}")
    if cfg is not None and ck.get("model_config") != asdict(cfg):
        raise CheckpointError(f"{path}: model_config {ck.get('model_config')} differs from the requested {asdict(cfg)}")
    return ck


def load_model(path: str | Path, template=None) -> tuple[TemplateGNN, GNNConfig, dict[str, Any]]:
    """The network of checkpoint `path` in eval mode (on `template`, default the square), its config and
    the checkpoint's record; a file that holds no `TemplateGNN` is a `CheckpointError` naming it."""
    ck = load_checkpoint(path)
    try:
        cfg = GNNConfig(**ck["model_config"])
        model = TemplateGNN(cfg) if template is None else TemplateGNN(cfg, template)
        model.load_state_dict(ck["model"])
    except (KeyError, TypeError, ValueError, RuntimeError) as exc:  # a checkpoint of something else
        raise CheckpointError(f"{path}: field model_config/model: expected a TemplateGNN and its weights "
                              f"({type(exc).__name__}: {exc})") from exc
    return model.eval(), cfg, ck
