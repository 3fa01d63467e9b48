"""The typed sections of params.yaml: one frozen dataclass per section, read and checked in one place.

`load_params(path)` reads the file with `yaml.safe_load` and checks every field against its dataclass:
its type, that it is there (a field with a default may be left out), that a section holds no key it does
not know (a misspelt knob is an error, not a setting silently ignored), that `base.profile` names a
profile and that the per-profile values (`manip.counts: {smoke: 1, cpu: 20, paper: 500}`) name only
profiles. Every error is a `ParamsError` whose message names the file, the dotted field and what was
expected, e.g. ``params.yaml: profiles.cpu.epochs: expected an integer, got 'x'``.

A stage reads its knobs as attributes (`params.profile.count`, `params.gap.n_sim`); `Params.profile` is the
active profile and `Params.active` picks a per-profile value for it.
"""

from __future__ import annotations

import dataclasses
import re
import types
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Generic, TypeVar, Union, get_args, get_origin, get_type_hints

from trtm_bench.errors import InputError

T = TypeVar("T")


class ParamsError(InputError):
    """A params.yaml that is unreadable, or a field of it that is missing, unknown or of the wrong type."""


@dataclass(frozen=True)
class PerProfile(Generic[T]):
    """A value per profile name, for some of the profiles (e.g. `manip.tiers: {smoke: [drag]}`)."""

    values: Mapping[str, T]

    def get(self, profile: str, default: T | None = None) -> T | None:
        """The value of `profile`, or `default` where the mapping gives none."""
        return self.values.get(profile, default)

    def __getitem__(self, profile: str) -> T:
        return self.values[profile]


@dataclass(frozen=True)
class EveryProfile(PerProfile[T]):
    """A value per profile name for every profile (e.g. `manip.counts`); loading checks that none is missing."""


# --- the sections ----------------------------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class Base:
    """`base`: what every stage reads."""

    profile: str   # the name of one of `profiles`
    seed: int


@dataclass(frozen=True, kw_only=True)
class Profile:
    """One entry of `profiles`: the scale of the whole pipeline."""

    count: int          # samples per tier
    shard_size: int     # samples per shard
    batch: int          # cloths simulated together
    model: str          # a preset of model/configs.py
    epochs: int
    train_batch: int
    tune_steps: int     # tuning by optimising (Table 2)
    tune_epochs: int    # tuning by training (Table 2)
    eval_limit: int | None = None      # samples per evaluated source (None: all); absent: evaluate.limit
    lr: float | None = None            # None: train.lr
    lr_decay_every: int | None = None  # epochs; None: train.lr_decay_every


@dataclass(frozen=True, kw_only=True)
class Generate:
    """`generate`: the simulated cloths and their images."""

    template: str
    cloth_params: str | None   # a YAML file of ClothParams fields
    cloth_model: str | None    # a named cloth model (cloth/params.py CLOTH_MODELS)
    tier_ranges: str | None    # named action ranges (cloth/tiers.py TIER_RANGES); None: paper
    extension: str | None      # an extension.yaml of the gap stage
    device: str
    image_size: int            # px


@dataclass(frozen=True, kw_only=True)
class Publish:
    """`publish`: the Parquet layout of the published set."""

    rows_per_file: int
    rows_per_group: int


@dataclass(frozen=True, kw_only=True)
class Train:
    """`train`: the reconstruction model's training, and where its best model lies."""

    lr: float
    lr_decay_every: int         # epochs
    keypoint_weight: float
    augment: bool
    noise: str | None           # a sensor model of render/sensor.py; None: no training noise
    checkpoint: str             # the train stage's best model, `<run folder>/best.pt`, as the later stages read it

    @property
    def run_dir(self) -> Path:
        """The train stage's run folder: the folder of `checkpoint`."""
        return Path(self.checkpoint).parent


@dataclass(frozen=True, kw_only=True)
class ImportReal:
    """`import_real`: the release's real images and their keypoint labels."""

    release: str
    split: str
    cloths: tuple[str, ...]
    checked_labels: str


@dataclass(frozen=True, kw_only=True)
class EvalVariant:
    """One entry of `evaluate.variants`: how the train stage's model is evaluated."""

    test_aug: bool = True           # the 8-rotation test-time selection
    tune_steps: int | None = None   # tuning by optimising each prediction; None: none


@dataclass(frozen=True, kw_only=True)
class Evaluate:
    """`evaluate`: the Table 1 sources."""

    synthetic: str | None
    synthetic_split: str
    release: str | None
    release_split: str
    labels: str | None        # import_real's folders
    image_size: int | None    # px; None: native size
    batch: int
    limit: int | None         # samples per source where a profile sets no `eval_limit` (None: all)
    variants: Mapping[str, EvalVariant]


@dataclass(frozen=True, kw_only=True)
class Calibration:
    """`calibration`: the generated set beside the authors' Blender samples."""

    split: str
    seed: int
    n_perm: int | None
    n_boot: int | None = None


@dataclass(frozen=True, kw_only=True)
class Ablation:
    """`ablation`: Table 2."""

    tune_image_size: int   # px


@dataclass(frozen=True, kw_only=True)
class Report:
    """`report`: Tables 1 and 2."""

    table1_variant: str    # one of `evaluate.variants`


@dataclass(frozen=True, kw_only=True)
class Robot:
    """`robot`: the dual-arm check of the trials' gripper programmes."""

    check_trials: int
    seed: int


@dataclass(frozen=True, kw_only=True)
class Rollout:
    """`manip.rollout`: the rollout extension of ours."""

    candidates: int
    variants: tuple[Mapping[str, float], ...]   # overrides of `manip.fling`
    partial_levels: int
    tip_levels: int
    targets: tuple[str, ...]


@dataclass(frozen=True, kw_only=True)
class RolloutOverride:
    """One entry of `manip.rollout_profiles`: the fields of `Rollout` a profile changes (None: kept)."""

    candidates: int | None = None
    variants: tuple[Mapping[str, float], ...] | None = None
    partial_levels: int | None = None
    tip_levels: int | None = None
    targets: tuple[str, ...] | None = None


@dataclass(frozen=True, kw_only=True)
class Baselines:
    """One entry of `manip.baselines`: the baselines' training in the simulator."""

    value_net_samples: int
    value_net_epochs: int
    vcd_samples: int
    vcd_epochs: int
    vcd_shots: int


@dataclass(frozen=True, kw_only=True)
class Manip:
    """`manip`: the querying lists and the Fig. 5 trials."""

    template: str
    tolerance: float
    fling: Mapping[str, float]     # m/s where a speed
    noise: str | None
    test_rotations: int
    counts: EveryProfile[int]      # crumpled cloths per tier and target
    tiers: PerProfile[tuple[str, ...]]   # the tiers crumpled, where not all three
    querying_groups: PerProfile[tuple[int, ...]]  # the groups the querying lists pair, where not all 25
    cloth_model: str | None
    tier_ranges: str | None
    rollout: Rollout
    rollout_profiles: PerProfile[RolloutOverride]
    baselines: EveryProfile[Baselines]

    def rollout_at(self, profile: str) -> Rollout:
        """`rollout` with the overrides of `profile` (`rollout_profiles`)."""
        override = self.rollout_profiles.get(profile)
        if override is None:
            return self.rollout
        changed = {f.name: getattr(override, f.name) for f in dataclasses.fields(override)}
        return dataclasses.replace(self.rollout, **{k: v for k, v in changed.items() if v is not None})


@dataclass(frozen=True, kw_only=True)
class GapDownstream:
    """`gap.downstream`: the fitted extension's gain downstream."""

    counts: EveryProfile[int]   # samples per tier
    epochs: EveryProfile[int]
    sources: tuple[str, ...]


@dataclass(frozen=True, kw_only=True)
class Gap:
    """`gap`: measured images against the simulator."""

    release: str
    cloth: str
    measured: str               # where the measured folder is written from the release
    measured_dir: str | None    # a measured folder of one's own instead
    out: str
    causes: tuple[str, ...] | None   # None: every named cause
    alpha: float
    grid_n: EveryProfile[int]   # grid values per simulated cause
    n_sim: EveryProfile[int]    # simulated cloths per model
    image_px: int
    device: str
    downstream: GapDownstream


@dataclass(frozen=True, kw_only=True)
class Params:
    """All of params.yaml; `file` is where it was read from (for error messages)."""

    base: Base
    profiles: Mapping[str, Profile]
    generate: Generate
    publish: Publish
    train: Train
    import_real: ImportReal
    evaluate: Evaluate
    calibration: Calibration
    ablation: Ablation
    report: Report
    robot: Robot
    manip: Manip
    gap: Gap
    file: str = dataclasses.field(default="params.yaml", compare=False)

    @property
    def profile(self) -> Profile:
        """The active profile: `profiles[base.profile]`."""
        return self.profiles[self.base.profile]

    def active(self, values: PerProfile[T], default: T | None = None) -> T | None:
        """The value of the active profile in `values` (an `EveryProfile` always has one), else `default`."""
        return values.get(self.base.profile, default)

    @property
    def eval_limit(self) -> int | None:
        """Samples per evaluated source at the active profile (None: all): its `eval_limit`, where the
        profile gives none `evaluate.limit` (filled in on loading)."""
        return self.profile.eval_limit

    def variant(self, name: str) -> EvalVariant:
        """The entry `name` of `evaluate.variants`."""
        try:
            return self.evaluate.variants[name]
        except KeyError:
            raise ParamsError(f"{self.file}: evaluate.variants.{name}: no such variant "
                              f"(expected one of {', '.join(sorted(self.evaluate.variants))})") from None


# --- reading ---------------------------------------------------------------------------------------------

# PyYAML reads `1e-4` (no dot) as a string, YAML 1.1's rule; a number field takes it as the number it reads as.
_EXPONENT = re.compile(r"[-+]?(\d+\.?\d*|\.\d+)[eE][-+]?\d+")


class _Reader:
    """Turns parsed YAML into the dataclasses above; knows the file and the profile names for its errors."""

    def __init__(self, file: str, profiles: tuple[str, ...] = ()):
        self.file, self.profiles = file, profiles

    def error(self, where: str, message: str) -> ParamsError:
        return ParamsError(f"{self.file}: {where}: {message}" if where else f"{self.file}: {message}")

    def describe(self, tp: Any) -> str:
        """What a value of type `tp` looks like, in words."""
        origin, args = get_origin(tp), get_args(tp)
        if origin in (Union, types.UnionType):
            return " or ".join(self.describe(a) if a is not type(None) else "null" for a in args)
        if origin is tuple:
            return f"a list, each {self.describe(args[0])}"
        if origin is Mapping:
            return f"a mapping of names to {self.describe(args[1])}"
        if origin in (PerProfile, EveryProfile):
            every = " (every profile)" if origin is EveryProfile else ""
            return f"a mapping of profile names{every} to {self.describe(args[0])}"
        if dataclasses.is_dataclass(tp):
            return "a mapping with keys " + ", ".join(f.name for f in dataclasses.fields(tp))
        return {int: "an integer", float: "a number", bool: "true or false", str: "a string"}[tp]

    def read(self, value: Any, tp: Any, where: str) -> Any:
        """`value` as type `tp`; `where` is its dotted field for errors."""
        origin, args = get_origin(tp), get_args(tp)
        if origin in (Union, types.UnionType):
            if value is None and type(None) in args:
                return None
            (inner,) = [a for a in args if a is not type(None)]
            if value is None:
                raise self.error(where, f"expected {self.describe(tp)}, got null")
            return self.read(value, inner, where)
        if origin is tuple:
            if not isinstance(value, list):
                raise self.error(where, f"expected {self.describe(tp)}, got {value!r}")
            return tuple(self.read(v, args[0], f"{where}[{i}]") for i, v in enumerate(value))
        if origin is Mapping:
            return types.MappingProxyType({k: self.read(v, args[1], f"{where}.{k}")
                                           for k, v in self._mapping(value, tp, where).items()})
        if origin in (PerProfile, EveryProfile):
            items = self._mapping(value, tp, where)
            unknown = [k for k in items if k not in self.profiles]
            if unknown:
                raise self.error(f"{where}.{unknown[0]}", f"not a profile (expected one of {', '.join(self.profiles)})")
            missing = [p for p in self.profiles if p not in items] if origin is EveryProfile else []
            if missing:
                raise self.error(f"{where}.{missing[0]}", f"missing (expected {self.describe(args[0])}: "
                                 f"{where} gives a value for every profile)")
            return origin(types.MappingProxyType({k: self.read(v, args[0], f"{where}.{k}") for k, v in items.items()}))
        if dataclasses.is_dataclass(tp):
            return self.section(value, tp, where)
        return self._scalar(value, tp, where)

    def _mapping(self, value: Any, tp: Any, where: str) -> dict[str, Any]:
        if not isinstance(value, dict):
            raise self.error(where, f"expected {self.describe(tp)}, got {value!r}")
        for k in value:
            if not isinstance(k, str):
                raise self.error(where, f"expected names as keys, got {k!r}")
        return value

    def _scalar(self, value: Any, tp: type, where: str) -> Any:
        if tp is float and isinstance(value, str) and _EXPONENT.fullmatch(value.strip()):
            return float(value)
        if tp is float and isinstance(value, int) and not isinstance(value, bool):
            return float(value)
        if isinstance(value, tp) and not (tp is not bool and isinstance(value, bool)):
            return value
        raise self.error(where, f"expected {self.describe(tp)}, got {value!r}")

    def section(self, value: Any, cls: type, where: str, skip: tuple[str, ...] = ()) -> Any:
        """The dataclass `cls` from the mapping `value`: unknown keys and missing fields are errors."""
        data = self._mapping(value, cls, where)
        hints = get_type_hints(cls)
        fields = [f for f in dataclasses.fields(cls) if f.name not in skip]
        known = {f.name for f in fields}
        unknown = [k for k in data if k not in known]
        prefix = f"{where}." if where else ""
        if unknown:
            raise self.error(where, f"unknown key{'s' if len(unknown) > 1 else ''} "
                             f"{', '.join(repr(k) for k in unknown)} (expected some of {', '.join(sorted(known))})")
        out = {}
        for f in fields:
            if f.name in data:
                out[f.name] = self.read(data[f.name], hints[f.name], prefix + f.name)
            elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise self.error(prefix + f.name, f"missing (expected {self.describe(hints[f.name])})")
        return cls(**out)


def params_from_dict(data: Any, file: str | Path = "params.yaml") -> Params:
    """The `Params` of a parsed params.yaml (`data`); errors name `file`.

    Raises ParamsError for a missing, unknown or malformed field, a `base.profile` that names no profile,
    a per-profile value of an unknown profile, a `report.table1_variant` that is no evaluated variant or a
    `train.checkpoint` that is not a `best.pt`.
    """
    reader = _Reader(str(file))
    if not isinstance(data, dict):
        raise reader.error("", f"expected a mapping of sections ({', '.join(_SECTIONS)}), got {data!r}")
    if "profiles" not in data:
        raise reader.error("profiles", f"missing (expected {reader.describe(Mapping[str, Profile])})")
    profiles = reader.read(data["profiles"], Mapping[str, Profile], "profiles")
    if not profiles:
        raise reader.error("profiles", "expected at least one profile, got none")
    reader.profiles = tuple(profiles)
    params = reader.section(data, Params, "", skip=("file",))
    # a profile that sets no eval_limit evaluates `evaluate.limit` samples per source
    profiles = types.MappingProxyType({
        name: p if "eval_limit" in data["profiles"][name] else dataclasses.replace(p, eval_limit=params.evaluate.limit)
        for name, p in params.profiles.items()})
    params = dataclasses.replace(params, profiles=profiles, file=str(file))
    if params.base.profile not in profiles:
        raise reader.error("base.profile", f"expected one of the profiles ({', '.join(profiles)}), "
                           f"got {params.base.profile!r}")
    if params.report.table1_variant not in params.evaluate.variants:
        raise reader.error("report.table1_variant", f"expected one of evaluate.variants "
                           f"({', '.join(params.evaluate.variants)}), got {params.report.table1_variant!r}")
    if Path(params.train.checkpoint).name != "best.pt":
        raise reader.error("train.checkpoint", "expected the best.pt of the train stage's run folder, "
                           f"got {params.train.checkpoint!r}")
    return params


_SECTIONS = tuple(f.name for f in dataclasses.fields(Params) if f.name != "file")


def load_params(path: str | Path = "params.yaml") -> Params:
    """The typed params.yaml at `path` (read with `yaml.safe_load`); see `params_from_dict` for its checks."""
    import yaml

    try:
        with open(path) as fh:
            data = yaml.safe_load(fh)
    except OSError as exc:
        raise ParamsError(f"{path}: cannot read the params file ({exc.strerror or exc})") from None
    except yaml.YAMLError as exc:
        raise ParamsError(f"{path}: not valid YAML ({exc})") from None
    return params_from_dict(data, path)
