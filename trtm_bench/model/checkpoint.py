"""Reconstruction checkpoints and exported models: reading them safely and the network they hold.

A checkpoint is a `torch.save` dict written by `model.train.save_checkpoint`: `version`,
`model_config` (the `GNNConfig` fields), `model` (the weights), `epoch`, `best_val`, `train_config`,
`optimizer`. Every reader goes through `load_checkpoint` (`weights_only=True`, no pickle) and the
network through `load_model`.

An exported model (`model.export`, `trtm-bench export-model`) is a folder of
`model.safetensors` (the weights, with the format and its version in the file's metadata),
`config.json` (format, version, template, the `GNNConfig` fields, the sha256 of the weights and what
the checkpoint recorded about its training) and a model card `README.md`. `load_model` reads such a
folder (or its `model.safetensors`) without pickle: json and safetensors only, checking the sha256,
every config field and every tensor's name, dtype and shape against the config before a weight is
read.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import os
import stat
from dataclasses import asdict, fields
from pathlib import Path
from typing import Any

import torch

from trtm_bench.errors import InputError
from trtm_bench.model.gnn import GNNConfig, TemplateGNN

CHECKPOINT_VERSION = 1

# The exported folder (`model.export`).
EXPORT_FORMAT = "trtm-bench/template-gnn"
EXPORT_VERSION = 1
WEIGHTS_FILE = "model.safetensors"
CONFIG_FILE = "config.json"
CARD_FILE = "README.md"
EXPORT_TEMPLATE = "template_square"  # the template `load_model` builds the network on when none is given
MAX_CONFIG_BYTES = 1 << 20
MAX_WEIGHTS_BYTES = 8 << 30
# Bounds of the integer `GNNConfig` fields an exported config may hold: several times the paper's
# network (64, 224, 128, 256, 128, 15, 21), yet small enough that the network a config describes, built
# to check the file's tensors against it, stays within a few GB whatever the config says.
_INT_BOUNDS = {"backbone_depth": (18, 34), "backbone_width": (1, 256), "image_size": (8, 2048),
               "width": (1, 512), "encoder_hidden": (1, 1024), "decoder_hidden": (1, 1024), "steps": (0, 64),
               "resolution": (2, 101)}
# safetensors' dtype names of the tensors a `TemplateGNN` holds.
_DTYPE_NAMES = {torch.float32: "F32", torch.float64: "F64", torch.float16: "F16", torch.bfloat16: "BF16",
                torch.int64: "I64", torch.int32: "I32", torch.uint8: "U8", torch.bool: "BOOL"}


class CheckpointError(InputError):
    """A checkpoint file is unreadable, truncated or from another model config."""


class ExportedModelError(CheckpointError):
    """An exported model folder is incomplete, altered or not what its `config.json` says."""


def _load_failure(exc: BaseException) -> str:
    """One line saying why `torch.load` refused a file: the unpickler's own reason, not torch's advice to
    load it unsafely."""
    text = str(exc)
    if "WeightsUnpickler error:" in text:
        text = text.split("WeightsUnpickler error:", 1)[1].split("Check the documentation", 1)[0]
        return f"not plain tensors and numbers: {' '.join(text.split())}"
    return " ".join(text.split()) or type(exc).__name__


def read_checkpoint(path: str | Path, cfg: GNNConfig | None = None) -> tuple[dict[str, Any], str]:
    """A checkpoint loaded safely (`weights_only=True`) and the sha256 of the very bytes it was read from;
    errors name the file and what is wrong."""
    path = Path(path)
    try:
        data = path.read_bytes()
        ck = torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    except Exception as exc:  # truncated zip, not a torch file, unsafe content, a folder
        raise CheckpointError(f"{path}: not a readable checkpoint ({_load_failure(exc)})") from exc
    if not isinstance(ck, dict) or ck.get("version") != CHECKPOINT_VERSION:
        raise CheckpointError(f"{path}: expected a checkpoint of version {CHECKPOINT_VERSION}")
    if cfg is not None and ck.get("model_config") != asdict(cfg):
        raise CheckpointError(f"{path}: model_config {ck.get('model_config')} differs from the requested {asdict(cfg)}")
    return ck, hashlib.sha256(data).hexdigest()


def load_checkpoint(path: str | Path, cfg: GNNConfig | None = None) -> dict[str, Any]:
    """Load a checkpoint safely (`weights_only=True`); errors name the file and what is wrong."""
    return read_checkpoint(path, cfg)[0]


def network(ck: dict[str, Any], path: str | Path, template=None) -> tuple[TemplateGNN, GNNConfig]:
    """The `TemplateGNN` of a loaded checkpoint `ck` (read from `path`) in eval mode, and its config; a
    checkpoint that holds no `TemplateGNN` is a `CheckpointError` naming `path`."""
    try:
        cfg = GNNConfig(**ck["model_config"])
        model = TemplateGNN(cfg) if template is None else TemplateGNN(cfg, template)
        model.load_state_dict(ck["model"])
    except (KeyError, TypeError, ValueError, RuntimeError) as exc:  # a checkpoint of something else
        raise CheckpointError(f"{path}: field model_config/model: expected a TemplateGNN and its weights "
                              f"({type(exc).__name__}: {exc})") from exc
    return model.eval(), cfg


def exported_folder(path: str | Path) -> Path | None:
    """The exported model folder `path` names (the folder itself or its `model.safetensors`), or None for
    any other path (a checkpoint file)."""
    path = Path(path)
    if path.is_dir():
        return path
    if path.name == WEIGHTS_FILE or path.suffix == ".safetensors":
        return path.parent
    return None


def load_model(path: str | Path, template=None) -> tuple[TemplateGNN, GNNConfig, dict[str, Any]]:
    """The network of checkpoint `path` in eval mode (on `template`, default the square), its config and
    the checkpoint's record; a file that holds no `TemplateGNN` is a `CheckpointError` naming it.

    `path` is a training checkpoint (`.pt`, read with `weights_only=True`) or an exported model folder
    (or its `model.safetensors`), read without pickle (`load_exported`); for a folder the record holds
    `model_config`, `epoch`, `best_val`, `train_config` as the checkpoint had them and `export`, the
    folder's checked `config.json`.
    """
    folder = exported_folder(path)
    if folder is not None:
        return load_exported(folder, template)
    ck = load_checkpoint(path)
    model, cfg = network(ck, path, template)
    return model, cfg, ck


# --- the exported folder -------------------------------------------------------------------------

def _field(path: Path, name: str, expected: str, got: Any = None) -> ExportedModelError:
    tail = "" if got is None else f", got {got!r}"
    return ExportedModelError(f"{path}: field '{name}': expected {expected}{tail}")


def _read_limited(path: Path, what: str, max_bytes: int) -> bytes:
    """The bytes of regular file `path` of at most `max_bytes`; anything else is refused unread."""
    try:
        info = os.stat(path)
    except OSError:
        raise ExportedModelError(f"{path}: no such file (expected {what})") from None
    if not stat.S_ISREG(info.st_mode):
        raise _field(path, "file", what, "a folder" if stat.S_ISDIR(info.st_mode) else "a special file")
    if info.st_size > max_bytes:
        raise _field(path, "file", f"at most {max_bytes} bytes", f"{info.st_size} bytes")
    try:
        return path.read_bytes()
    except OSError as exc:
        raise ExportedModelError(f"{path}: not readable ({exc})") from exc


def check_model_config(value: Any, path: Path, name: str = "model_config") -> GNNConfig:
    """The `GNNConfig` of a JSON object `value` (field `name` of file `path`): exactly its fields, each
    of its type and within bounds; errors name the file, the field and what was expected."""
    if not isinstance(value, dict):
        raise _field(path, name, "an object of GNNConfig fields", type(value).__name__)
    known = {f.name for f in fields(GNNConfig)}
    unknown = sorted(set(value) - known)
    if unknown:
        raise _field(path, f"{name}.{unknown[0]}", f"only the GNNConfig fields {sorted(known)}")
    out: dict[str, Any] = {}
    for f in fields(GNNConfig):
        key = f"{name}.{f.name}"
        if f.name not in value:
            raise _field(path, key, "present (a GNNConfig field)")
        v = value[f.name]
        if f.name == "attention":
            if not isinstance(v, bool):
                raise _field(path, key, "true or false", v)
        elif f.name == "leaky_slope":
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise _field(path, key, "a finite number >= 0", v)
            v = float(v)
        else:
            lo, hi = _INT_BOUNDS[f.name]
            allowed = (18, 34) if f.name == "backbone_depth" else None
            if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi or (allowed and v not in allowed):
                raise _field(path, key, "18 or 34" if allowed else f"an integer in [{lo}, {hi}]", v)
        out[f.name] = v
    return GNNConfig(**out)


def _safetensors_header(data: bytes, path: Path) -> tuple[dict[str, dict[str, Any]], dict[str, str]]:
    """The tensor entries (name -> dtype, shape) and the metadata of a safetensors file's bytes."""
    if len(data) < 8:
        raise _field(path, "header", "a safetensors file (8-byte header length first)", f"{len(data)} bytes")
    n = int.from_bytes(data[:8], "little")
    if n > len(data) - 8 or n > MAX_CONFIG_BYTES * 16:
        raise _field(path, "header", f"a header of at most {len(data) - 8} bytes", f"{n} bytes")
    try:
        header = json.loads(data[8:8 + n])
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise _field(path, "header", "a JSON object", f"unreadable ({exc})") from None
    if not isinstance(header, dict):
        raise _field(path, "header", "a JSON object", type(header).__name__)
    meta = header.pop("__metadata__", None) or {}
    if not isinstance(meta, dict):
        raise _field(path, "__metadata__", "an object of strings", meta)
    for name, entry in header.items():
        if not isinstance(entry, dict) or not isinstance(entry.get("shape"), list) or \
                not isinstance(entry.get("dtype"), str):
            raise _field(path, name, "a tensor entry (dtype, shape, data_offsets)", entry)
    return header, meta


def load_exported(folder: str | Path, template=None) -> tuple[TemplateGNN, GNNConfig, dict[str, Any]]:
    """The network of an exported model folder in eval mode, its config and record (see `load_model`).

    Read without pickle: `config.json` (format, version, template, every `GNNConfig` field), then
    `model.safetensors`, whose sha256 must be the config's `weights.sha256` and whose tensors must be
    exactly those of a `TemplateGNN` of that config (names, dtypes, shapes), checked before they are
    decoded (the header only). Errors (`ExportedModelError`) name the file, the field and what was expected.
    """
    import safetensors.torch

    from trtm_bench.cloth.templates import TEMPLATES, get_template, square

    folder = Path(folder)
    config_path, weights_path = folder / CONFIG_FILE, folder / WEIGHTS_FILE
    if folder.is_dir() and not config_path.exists() and not config_path.is_symlink():
        raise ExportedModelError(f"{folder}: a folder without {CONFIG_FILE}; expected a checkpoint file (.pt, e.g. "
                                 "best.pt of `trtm-bench train`) or a model folder of `trtm-bench export-model`")
    try:
        config = json.loads(_read_limited(config_path, "the exported model's config (JSON)", MAX_CONFIG_BYTES))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ExportedModelError(f"{config_path}: not readable JSON ({exc})") from None
    if not isinstance(config, dict):
        raise _field(config_path, "(top level)", "a JSON object", type(config).__name__)
    if config.get("format") != EXPORT_FORMAT:
        raise _field(config_path, "format", repr(EXPORT_FORMAT), config.get("format"))
    version = config.get("version")
    if isinstance(version, bool) or version != EXPORT_VERSION:
        raise _field(config_path, "version", str(EXPORT_VERSION), version)
    cfg = check_model_config(config.get("model_config"), config_path)
    template_name = config.get("template")
    if template_name not in TEMPLATES:
        raise _field(config_path, "template", f"one of {sorted(TEMPLATES)}", template_name)
    weights = config.get("weights")
    if not isinstance(weights, dict) or weights.get("file") != WEIGHTS_FILE:
        raise _field(config_path, "weights.file", repr(WEIGHTS_FILE),
                     weights.get("file") if isinstance(weights, dict) else weights)
    expected_sha = weights.get("sha256")
    if not isinstance(expected_sha, str) or len(expected_sha) != 64 or \
            any(c not in "0123456789abcdef" for c in expected_sha):
        raise _field(config_path, "weights.sha256", "64 lowercase hex digits", expected_sha)
    training = config.get("training", {})
    if not isinstance(training, dict):
        raise _field(config_path, "training", "an object", type(training).__name__)

    data = _read_limited(weights_path, "the exported model's weights (safetensors)", MAX_WEIGHTS_BYTES)
    sha = hashlib.sha256(data).hexdigest()
    if sha != expected_sha:
        raise ExportedModelError(f"{weights_path}: sha256 is {sha}, expected {expected_sha} "
                                 f"(field 'weights.sha256' of {config_path}): the weights were changed or replaced")
    header, meta = _safetensors_header(data, weights_path)
    if meta.get("format") != EXPORT_FORMAT:
        raise _field(weights_path, "__metadata__.format", repr(EXPORT_FORMAT), meta.get("format"))
    if meta.get("format_version") != str(EXPORT_VERSION):
        raise _field(weights_path, "__metadata__.format_version", repr(str(EXPORT_VERSION)), meta.get("format_version"))

    if template is None:
        template = (square(resolution=cfg.resolution) if template_name == EXPORT_TEMPLATE
                    else get_template(template_name))
    # The network of the config, built once as a checkpoint's is (the same random draws), gives the
    # tensors the file must hold; torch's meta device would avoid the allocation but imports its compiler.
    model = TemplateGNN(cfg, template)
    expected = model.state_dict()
    missing = [k for k in expected if k not in header]
    if missing:
        raise _field(weights_path, missing[0], f"a tensor {list(expected[missing[0]].shape)} "
                     f"(the GNNConfig of {config_path} has {len(expected)} tensors, {len(missing)} missing here)")
    extra = sorted(k for k in header if k not in expected)
    if extra:
        raise _field(weights_path, extra[0], f"no such tensor in a TemplateGNN of the GNNConfig of {config_path}")
    for name, want in expected.items():
        got = header[name]
        if got["shape"] != list(want.shape) or got["dtype"] != _DTYPE_NAMES.get(want.dtype):
            raise _field(weights_path, name, f"{_DTYPE_NAMES.get(want.dtype)} {list(want.shape)} (the GNNConfig of "
                         f"{config_path})", f"{got['dtype']} {got['shape']}")
    try:
        tensors = safetensors.torch.load(data)
    except Exception as exc:  # offsets outside the file, overlapping tensors
        raise _field(weights_path, "data", "tensors at the header's offsets", f"unreadable ({exc})") from exc
    model.load_state_dict(tensors)
    record = {"model_config": asdict(cfg), "epoch": training.get("epoch"),
              "best_val": training.get("best_val_vertex_l1"), "train_config": training.get("train_config", {}),
              "export": config}
    return model.eval(), cfg, record
