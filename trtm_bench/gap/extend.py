"""Write a fitted extension as files the rest of the pipeline reads, and read it back.

Two files:

- ``cloth_params.yaml``: the extended model's `ClothParams` (every field, under ``cloth:``), which
  `ClothParams.load` reads, so the generation stage takes it as ``generate.cloth_params`` in
  params.yaml (the key `stages/generate.py` already reads) and ``dvc repro`` regenerates the data.
- ``extension.yaml``: all three layers — ``cloth`` (as above), ``gripper`` (slip) and ``sensor``
  (depth scale/offset, tilt, and the depth-dependent noise in `render.sensor.DepthDependentNoise`'s
  parameters: sigma = a_m + b_per_m2 (d - d0_m)^2 with d0_m = 0) — plus the named causes.
  Generation takes the whole file as ``generate.extension`` in params.yaml (or ``trtm-bench
  generate --extension``, `generation_model`): the cloth layer's parameters, the gripper's slip
  and the sensor's calibration (its depths are what that sensor reports). The noise layer is a
  training-time augmentation (``train.noise``), not part of the stored data.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from trtm_bench.cloth.params import ClothParams, read_yaml
from trtm_bench.errors import InputError
from trtm_bench.gap.forward import ModelSpec
from trtm_bench.io import atomic_write_text


def extension_dict(spec: ModelSpec, named: list[str], depth_sigma_m: float | None = None) -> dict[str, Any]:
    """The three layers of a model as plain data (SI units)."""
    return {
        "named_causes": list(named),
        "cloth": spec.params.to_dict(),
        "gripper": {"slip": float(spec.slip)},
        "sensor": {"depth_scale": float(spec.depth_scale), "depth_offset_m": float(spec.depth_offset_m),
                   "tilt_x": float(spec.tilt_x), "tilt_y": float(spec.tilt_y),
                   "noise": {"name": "depth_dependent", "a_m": float(depth_sigma_m or 0.0),
                             "b_per_m2": float(spec.noise_b), "d0_m": 0.0}},
    }


def write_extension(out: str | Path, spec: ModelSpec, named: list[str], depth_sigma_m: float | None = None
                    ) -> dict[str, Path]:
    """Write ``cloth_params.yaml`` and ``extension.yaml`` into `out`; returns their paths."""
    out = Path(out)
    data = extension_dict(spec, named, depth_sigma_m)
    header = ("# Written by `trtm-bench gap`: the simulator parameters of the extended model.\n"
              "# Named causes: " + (", ".join(named) or "none (the registered defaults)") + "\n")
    cloth = out / "cloth_params.yaml"
    atomic_write_text(cloth, header + yaml.safe_dump({"cloth": data["cloth"]}, sort_keys=False))
    ext = out / "extension.yaml"
    atomic_write_text(ext, header + yaml.safe_dump(data, sort_keys=False))
    return {"cloth_params": cloth, "extension": ext}


def load_extension(path: str | Path) -> ModelSpec:
    """Read an ``extension.yaml`` back into a `ModelSpec` (errors name the file and field)."""
    path = Path(path)
    data = read_yaml(path)
    if not isinstance(data, dict):
        raise InputError(f"{path}: expected a mapping with cloth, gripper, sensor")
    params = ClothParams.from_dict(data.get("cloth", {}), source=f"{path}: cloth")
    grip, sensor = data.get("gripper") or {}, data.get("sensor") or {}
    noise = sensor.get("noise") or {} if isinstance(sensor, dict) else {}
    for name, value in (("gripper", grip), ("sensor", sensor), ("sensor.noise", noise)):
        if not isinstance(value, dict):
            raise InputError(f"{path}: field {name}: expected a mapping, got {type(value).__name__}")
    try:
        return ModelSpec(params, float(grip.get("slip", 0.0)), float(sensor.get("depth_scale", 0.0)),
                         float(sensor.get("depth_offset_m", 0.0)), float(sensor.get("tilt_x", 0.0)),
                         float(sensor.get("tilt_y", 0.0)), float(noise.get("b_per_m2", 0.0)))
    except (TypeError, ValueError) as exc:
        raise InputError(f"{path}: gripper/sensor fields must be numbers ({exc})") from None


def generation_model(cloth_params: str | Path | None = None, extension: str | Path | None = None
                     ) -> dict[str, Any]:
    """The model `data.generate.generate_tier` simulates: keyword arguments `params`, `slip` and
    `calibration`, from a ClothParams YAML, an ``extension.yaml``, or neither (the defaults).
    Giving both is an error: the extension carries its own cloth layer."""
    from trtm_bench.render.sensor import Calibration

    if cloth_params and extension:
        raise InputError(f"--cloth-params {cloth_params} and --extension {extension}: give one, the extension "
                         "carries its own cloth parameters")
    if extension:
        spec = load_extension(extension)
        return {"params": spec.params, "slip": spec.slip, "calibration": spec.calibration}
    return {"params": ClothParams.load(cloth_params) if cloth_params else ClothParams(), "slip": 0.0,
            "calibration": Calibration()}
