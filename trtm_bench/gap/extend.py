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

Reading either file back (`load_extension`, `generation_model`) treats it as input from outside:
a regular UTF-8 file of at most 1 MiB, parsed by PyYAML's safe loader with anchors/aliases refused and
nesting bounded (`MAX_YAML_DEPTH`); the cloth layer's values must be finite numbers (`ClothParams`
checks their signs), and the gripper and sensor values finite numbers within `BOUNDS`. Every refusal
is a `DataError` naming the file and the field.
"""

from __future__ import annotations

import dataclasses
import io
import math
from pathlib import Path
from typing import Any

import yaml

from trtm_bench.cloth.params import ClothParams
from trtm_bench.data.checks import field_error, regular_file
from trtm_bench.data.shards import DataError
from trtm_bench.errors import InputError
from trtm_bench.gap.forward import ModelSpec
from trtm_bench.io import atomic_write_text

MAX_YAML_BYTES = 1 << 20
MAX_YAML_DEPTH = 8  # the files written here nest 3 deep (sensor.noise.b_per_m2)
# Accepted ranges of the gripper and sensor layers (the fitted causes' ranges, `causes.make_causes`, lie inside).
BOUNDS = {
    "gripper.slip": (0.0, 0.999),               # fraction of the gripper's displacement lost; 1 = nothing follows
    "sensor.depth_scale": (-0.9, 0.9),          # relative scale error
    "sensor.depth_offset_m": (-0.5, 0.5),       # m
    "sensor.tilt_x": (-1.0, 1.0),               # m/m (45 degrees)
    "sensor.tilt_y": (-1.0, 1.0),
    "sensor.noise.b_per_m2": (0.0, 1.0),        # m per m^2
}


def extension_dict(spec: ModelSpec, named: list[str], depth_sigma_m: float | None = None) -> dict[str, Any]:
    """The three layers of a model as plain data (SI units); `depth_sigma_m`, the i.i.d. depth noise
    sigma0 in m, becomes the noise's `a_m` (0 when None)."""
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
    """Write ``cloth_params.yaml`` and ``extension.yaml`` into `out` (`extension_dict`; `depth_sigma_m` in
    m); returns their paths."""
    out = Path(out)
    data = extension_dict(spec, named, depth_sigma_m)
    header = ("# Written by `trtm-bench gap`: the simulator parameters of the extended model.\n"
              "# Named causes: " + (", ".join(named) or "none (the registered defaults)") + "\n")
    cloth = out / "cloth_params.yaml"
    atomic_write_text(cloth, header + yaml.safe_dump({"cloth": data["cloth"]}, sort_keys=False))
    ext = out / "extension.yaml"
    atomic_write_text(ext, header + yaml.safe_dump(data, sort_keys=False))
    return {"cloth_params": cloth, "extension": ext}


_fail = field_error


class _BoundedSafeLoader(yaml.SafeLoader):
    """PyYAML's safe loader (plain data only) that refuses aliases and nesting past MAX_YAML_DEPTH while
    composing, before any recursion could run deep."""

    _depth = 0

    def compose_node(self, parent: Any, index: Any) -> Any:
        """PyYAML's node composer, refusing an alias or a node nested deeper than `MAX_YAML_DEPTH`."""
        if self.check_event(yaml.AliasEvent):
            raise yaml.composer.ComposerError(None, None, "an alias (*name); anchors and aliases are not used "
                                              "in these files", self.peek_event().start_mark)
        self._depth += 1
        try:
            if self._depth > MAX_YAML_DEPTH:
                raise yaml.composer.ComposerError(None, None, f"nesting deeper than {MAX_YAML_DEPTH} levels",
                                                  self.peek_event().start_mark)
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1


def read_yaml(path: str | Path) -> Any:
    """The plain data of a small YAML file from outside (module docstring); errors name the file."""
    path = Path(path)
    regular_file(path, "a regular YAML file", MAX_YAML_BYTES)
    with open(path, "rb") as fh:
        data = fh.read(MAX_YAML_BYTES + 1)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise _fail(path, "file", "UTF-8 text", f"byte {data[exc.start]:#04x} at offset {exc.start}") from None
    if len(data) > MAX_YAML_BYTES:
        raise _fail(path, "file", f"at most {MAX_YAML_BYTES} bytes", "a file still growing past it")
    stream = io.StringIO(text)
    stream.name = str(path)  # named in PyYAML's messages
    try:
        return yaml.load(stream, Loader=_BoundedSafeLoader)  # noqa: S506 - a SafeLoader subclass
    except yaml.YAMLError as exc:
        raise DataError(f"{path}: not valid YAML ({' '.join(str(exc).split())})") from None


def _mapping(value: Any, path: Path, field_name: str) -> dict[str, Any]:
    if value is None:
        return {}
    if not isinstance(value, dict):
        raise _fail(path, field_name, "a mapping", type(value).__name__)
    return value


def _finite(value: Any, path: Path, field_name: str) -> float:
    """A finite number; a numeric string is taken too, as YAML 1.1 reads ``1e-3`` (no dot) as a string."""
    if isinstance(value, bool) or not isinstance(value, (int, float, str)):
        raise _fail(path, field_name, "a number", value)
    try:
        number = float(value)
    except OverflowError:
        raise _fail(path, field_name, "a finite number", f"an integer of {len(str(value))} digits") from None
    except ValueError:
        raise _fail(path, field_name, "a number", value) from None
    if not math.isfinite(number):
        raise _fail(path, field_name, "a finite number", value)
    return number


def _cloth_params(values: Any, path: Path, prefix: str) -> ClothParams:
    """`ClothParams` from a mapping of its fields (under `prefix`, e.g. "cloth.", or at the top level)."""
    where = prefix.rstrip(".") or "<top level>"
    values = _mapping(values, path, where)
    known = sorted(f.name for f in dataclasses.fields(ClothParams))
    unknown = sorted(str(k) for k in set(values) - set(known))
    if unknown:
        raise _fail(path, where, f"cloth parameters, some of {known}", f"unknown {unknown}")
    numbers = {key: _finite(value, path, f"{prefix}{key}") for key, value in values.items()}
    try:
        return ClothParams(**numbers)
    except ValueError as exc:  # a sign ClothParams refuses ("ClothParams.<field>: expected > 0, ...")
        name, _, rest = str(exc).partition(": ")
        field_name = f"{prefix}{name.removeprefix('ClothParams.')}" if name.startswith("ClothParams.") else where
        raise DataError(f"{path}: field '{field_name}': {rest or exc}") from None


def _bounded(section: dict[str, Any], key: str, path: Path, field_name: str) -> float:
    low, high = BOUNDS[field_name]
    value = _finite(section.get(key, 0.0), path, field_name)
    if not low <= value <= high:
        raise _fail(path, field_name, f"a number in [{low:g}, {high:g}]", value)
    return value


def load_extension(path: str | Path) -> ModelSpec:
    """Read an ``extension.yaml`` back into a `ModelSpec` (errors name the file and field)."""
    path = Path(path)
    data = read_yaml(path)
    if not isinstance(data, dict):
        raise _fail(path, "<top level>", "a mapping with cloth, gripper, sensor", type(data).__name__)
    params = _cloth_params(data.get("cloth"), path, "cloth.")
    grip, sensor = _mapping(data.get("gripper"), path, "gripper"), _mapping(data.get("sensor"), path, "sensor")
    noise = _mapping(sensor.get("noise"), path, "sensor.noise")
    return ModelSpec(params, _bounded(grip, "slip", path, "gripper.slip"),
                     _bounded(sensor, "depth_scale", path, "sensor.depth_scale"),
                     _bounded(sensor, "depth_offset_m", path, "sensor.depth_offset_m"),
                     _bounded(sensor, "tilt_x", path, "sensor.tilt_x"), _bounded(sensor, "tilt_y", path, "sensor.tilt_y"),
                     _bounded(noise, "b_per_m2", path, "sensor.noise.b_per_m2"))


def load_cloth_params(path: str | Path) -> ClothParams:
    """Read a ``cloth_params.yaml`` (a mapping of `ClothParams` fields, optionally under ``cloth:``) safely."""
    path = Path(path)
    data = read_yaml(path)
    if data is None:
        return ClothParams()
    if isinstance(data, dict) and "cloth" in data:
        return _cloth_params(data["cloth"], path, "cloth.")
    return _cloth_params(data, path, "")


def generation_model(cloth_params: str | Path | None = None, extension: str | Path | None = None,
                     cloth_model: str | None = None) -> dict[str, Any]:
    """The model `data.generate.generate_tier` simulates: keyword arguments `params`, `slip` and
    `calibration`, from a ClothParams YAML, an ``extension.yaml``, a named cloth model
    (`cloth.params.CLOTH_MODELS`), or none of them (the defaults). Giving more than one is an error:
    each carries its own cloth layer."""
    from trtm_bench.cloth.params import cloth_model as named_model
    from trtm_bench.render.sensor import Calibration

    given = [f"--{k} {v}" for k, v in (("cloth-params", cloth_params), ("extension", extension),
                                       ("cloth-model", cloth_model)) if v]
    if len(given) > 1:
        raise InputError(f"{' and '.join(given)}: give one, each carries its own cloth parameters")
    if extension:
        spec = load_extension(extension)
        return {"params": spec.params, "slip": spec.slip, "calibration": spec.calibration}
    if cloth_model:
        return {"params": named_model(cloth_model), "slip": 0.0, "calibration": Calibration()}
    return {"params": load_cloth_params(cloth_params) if cloth_params else ClothParams(), "slip": 0.0,
            "calibration": Calibration()}
