"""Exporting a training checkpoint as a model folder: weights as safetensors and a JSON config.

The folder's layout and its reader are `model.checkpoint` (`load_model` takes the folder); the model
card beside them is written by `report.model_card`, which also drives the `export-model` verb. This
module makes the two files of the network (`export_files`) and writes a finished folder atomically
(`write_export`): built beside the destination and renamed into place, never over a folder that
holds anything but an earlier export.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import secrets
import shutil
from dataclasses import asdict
from pathlib import Path
from typing import Any

from trtm_bench.errors import InputError
from trtm_bench.io import atomic_write_bytes
from trtm_bench.model.checkpoint import (CARD_FILE, CONFIG_FILE, EXPORT_FORMAT, EXPORT_TEMPLATE, EXPORT_VERSION,
                                         MAX_CONFIG_BYTES, WEIGHTS_FILE, CheckpointError, network,
                                         read_checkpoint)
from trtm_bench.model.configs import CONFIGS

EXPORT_FILES = (WEIGHTS_FILE, CONFIG_FILE, CARD_FILE)


class ExportError(InputError):
    """An export that cannot be written where it was asked to go."""


def model_preset(model_config: dict[str, Any]) -> str | None:
    """The name of the preset of `model.configs.CONFIGS` whose fields are `model_config` (up to the
    attention switch, the Table 2 ablation of a preset), or None."""
    for name, cfg in CONFIGS.items():
        fields = asdict(cfg)
        if fields == model_config or {**fields, "attention": model_config.get("attention")} == model_config:
            return name
    return None


def _plain(value: Any, path: Path, name: str) -> Any:
    """`value` as JSON: objects, lists, strings, booleans, integers and finite numbers (others: null)."""
    if isinstance(value, dict):
        return {str(k): _plain(v, path, f"{name}.{k}") for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v, path, f"{name}[{i}]") for i, v in enumerate(value)]
    if value is None or isinstance(value, (str, bool, int)):
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    raise CheckpointError(f"{path}: field '{name}': expected plain numbers and strings, got {type(value).__name__}")


def export_files(checkpoint: str | Path) -> tuple[dict[str, bytes], dict[str, Any]]:
    """The weights (`model.safetensors`) and config (`config.json`) of training checkpoint `checkpoint`
    as file bytes by name, and the config as an object.

    The weights are the state dict of the checkpoint's `TemplateGNN` (loaded and checked first), with
    the format and its version in the safetensors metadata; the config holds the format, the template,
    the `GNNConfig` fields, the matching preset name, the weights' sha256, the checkpoint's file name
    and sha256, and its training record: epoch, best validation vertex L1 (template units), the
    training settings with the data fingerprint (`data`: sha256 over the shards trained on) and the
    sha256 of a starting checkpoint (`init`) where the run had one.
    """
    import safetensors.torch

    path = Path(checkpoint)
    ck, ck_sha = read_checkpoint(path)
    model, cfg = network(ck, path)
    tensors = {name: t.detach().contiguous() for name, t in model.state_dict().items()}
    weights = safetensors.torch.save(tensors, metadata={"format": EXPORT_FORMAT,
                                                        "format_version": str(EXPORT_VERSION)})
    model_config = asdict(cfg)
    train_config = _plain(ck.get("train_config") or {}, path, "train_config")
    epoch, best_val = ck.get("epoch"), ck.get("best_val")
    config = {
        "format": EXPORT_FORMAT,
        "version": EXPORT_VERSION,
        "architecture": "TemplateGNN",
        "template": EXPORT_TEMPLATE,
        "model_config": model_config,
        "model_preset": model_preset(model_config),
        "weights": {"file": WEIGHTS_FILE, "sha256": hashlib.sha256(weights).hexdigest()},
        "checkpoint": {"file": path.name, "sha256": ck_sha, "version": ck["version"]},
        "training": {
            "epoch": epoch if isinstance(epoch, int) and not isinstance(epoch, bool) else None,
            "best_val_vertex_l1": _plain(float(best_val), path, "best_val")
            if isinstance(best_val, (int, float)) and not isinstance(best_val, bool) else None,
            "data_fingerprint": train_config.get("data"),
            "init_sha256": train_config.get("init"),
            "train_config": train_config,
        },
    }
    text = json.dumps(config, indent=2) + "\n"
    return {WEIGHTS_FILE: weights, CONFIG_FILE: text.encode()}, config


def is_export(folder: str | Path) -> bool:
    """True when `folder/config.json` is a regular file saying it is an exported model of this format."""
    config = Path(folder) / CONFIG_FILE
    try:
        if not config.is_file() or config.is_symlink() or config.stat().st_size > MAX_CONFIG_BYTES:
            return False
        data = json.loads(config.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return False
    return isinstance(data, dict) and data.get("format") == EXPORT_FORMAT


def check_destination(out: str | Path) -> None:
    """Refuse `out` unless it is new, an empty folder, or an earlier export (whose own files are then
    replaced and anything else in it kept): an `ExportError` naming it and what it holds."""
    out = Path(out)
    if not out.exists() and not out.is_symlink():
        return
    if not out.is_dir():
        raise ExportError(f"{out}: is a file; expected a new folder, an empty one or an earlier export")
    entries = sorted(p.name for p in out.iterdir())
    if not entries:
        return
    if not is_export(out):
        shown = ", ".join(entries[:5]) + (", ..." if len(entries) > 5 else "")
        raise ExportError(f"{out}: not empty ({shown}) and not an earlier export (no {CONFIG_FILE} of format "
                          f"{EXPORT_FORMAT!r}); expected a new folder, an empty one or an earlier export")
    for name in EXPORT_FILES:
        p = out / name
        if (p.exists() or p.is_symlink()) and (p.is_symlink() or not p.is_file()):
            raise ExportError(f"{p}: field 'file': expected a regular file of the earlier export to replace")


def _temp_folder(out: Path) -> Path:
    # os.mkdir with 0o777: the umask decides the mode, as for a folder made by hand (mkdtemp gives 0700).
    while True:
        tmp = out.parent / f".{out.name}.{secrets.token_hex(4)}.tmp"
        try:
            os.mkdir(tmp, 0o777)
            return tmp
        except FileExistsError:
            continue


def write_export(out: str | Path, files: dict[str, bytes]) -> Path:
    """Write `files` (name -> bytes) as folder `out`, atomically; returns `out`.

    The files are written and flushed in a new folder beside `out`, which is then renamed to `out`
    (a new or empty `out`); into an earlier export the files are moved one by one (each rename
    atomic; the weights last, so a reader sees the new config with the old weights only in between,
    which their sha256 refuses), keeping every other file there. `check_destination` runs first.
    """
    out = Path(out)
    check_destination(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = _temp_folder(out)
    try:
        for name, data in files.items():
            atomic_write_bytes(tmp / name, data)
        if out.is_dir() and any(out.iterdir()):
            check_destination(out)  # again: it may have changed while the files were written
            for name in sorted(files, key=lambda n: n == WEIGHTS_FILE):
                os.replace(tmp / name, out / name)
            tmp.rmdir()
        else:
            os.rename(tmp, out)  # onto a non-empty folder that appeared meanwhile this fails, losing nothing
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out
