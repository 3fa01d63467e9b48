"""Physical parameters of the simulated cloth, in SI units."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from trtm_bench.cloth.trajectory import FRAME_DT
from trtm_bench.errors import InputError

GRAVITY_M_S2 = 9.81
AIR_DENSITY_KG_M3 = 1.204


def read_yaml(path: str | Path) -> Any:
    """The parsed content of a YAML file (safe loader); a file that is not YAML raises `InputError` naming it."""
    path = Path(path)
    with path.open() as fh:  # a missing file or a folder raises the OS's own error, naming the path
        try:
            return yaml.safe_load(fh)
        except (yaml.YAMLError, UnicodeDecodeError) as exc:
            raise InputError(f"{path}: not valid YAML ({' '.join(str(exc).split())})") from None


@dataclass(frozen=True)
class ClothParams:
    """Material, contact and environment parameters of one cloth, all in SI units.

    The defaults are the registration to the paper's real 0.30 m template square (a VCD-style cotton
    cloth about 5 mm thick): areal density of a light towel, stretch springs stiff enough that a
    hanging cloth strains by under 2 %, and a bending rigidity that gives fold ridges of about
    1-2 cm radius, the wrinkle size the paper tunes to (Sec. III-A).

    Args:
        areal_density: mass per unit area, kg/m^2 (total mass = density x rest area).
        stretch_stiffness: structural spring stiffness, N/m (per unit strain of one grid edge).
        compression_ratio: a structural spring's stiffness while shorter than its rest length, as a
            fraction of `stretch_stiffness` (dimensionless, > 0). 1 is a symmetric spring; below 1
            the cloth shortens under compressive load, as woven cloth does by buckling below the
            grid's resolution (and as Blender's cloth does with its own compression stiffness).
        shear_stiffness: diagonal spring stiffness, N/m.
        bend_rigidity_warp: bending rigidity along grid rows (x), N*m.
        bend_rigidity_weft: bending rigidity along grid columns (y), N*m.
        damping: isotropic velocity damping, 1/s.
        internal_damping: material damping of relative motion between neighbouring vertices, 1/s
            (velocities relax towards their grid neighbours' mean at this rate; uniform motion is
            not damped).
        air_drag: drag coefficient C_d of the cloth surface moving along its normal (dimensionless);
            the force per area is 0.5 * rho_air * C_d * |v_n| v_n.
        rest_scale: the cloth's rest size as a fraction of its template's (dimensionless, in [0.5, 1.5]):
            its springs' rest lengths and its flat start are the template's scaled by this in the
            plane, its mass is the template's. 1 is the template's size; below 1 a cloth whose weave
            is drawn in, as the authors' Blender cloth is (its flattest samples' edges are ~3 % short).
        crease: how far a structural edge's rest length follows the chord of a cloth strip folded
            within it (dimensionless, in [0, 2]). Where the grid line turns by theta across an edge
            (the angle between the edge before and the edge after), the edge rests at
            L * (1 - crease * (1 - sinc(theta / 2))), sinc(u) = sin(u) / u; an edge at either end of
            a grid line keeps L. 0 keeps every edge at L at any turn (a cloth folding only at its
            vertices); 1 is the chord of a strip bent evenly through theta. The authors' Blender meshes
            shorten where their grid lines turn (`gap.calibration.strain_by_turn`).
        thickness: cloth thickness, m; layers keep this distance and the mid-surface rests at
            thickness / 2 above the table.
        friction: Coulomb friction coefficient cloth-table.
        self_friction: Coulomb friction coefficient cloth-cloth.
        gravity: gravitational acceleration, m/s^2.
        table_height: height of the table plane, m.
    """

    areal_density: float = 0.33
    stretch_stiffness: float = 2.0e4
    compression_ratio: float = 1.0
    shear_stiffness: float = 2.0e2
    bend_rigidity_warp: float = 4.0e-5
    bend_rigidity_weft: float = 4.0e-5
    damping: float = 1.0
    internal_damping: float = 20.0
    air_drag: float = 1.0
    rest_scale: float = 1.0
    crease: float = 0.0
    thickness: float = 0.005
    friction: float = 0.6
    self_friction: float = 0.4
    gravity: float = GRAVITY_M_S2
    table_height: float = 0.0

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"ClothParams.{f.name}: expected a finite number, got {value!r}")
        positive = ("areal_density", "stretch_stiffness", "compression_ratio", "shear_stiffness", "thickness")
        for name in positive:
            if getattr(self, name) <= 0:
                raise ValueError(f"ClothParams.{name}: expected > 0, got {getattr(self, name)!r}")
        non_negative = ("bend_rigidity_warp", "bend_rigidity_weft", "damping", "internal_damping", "air_drag", "friction",
                        "self_friction")
        for name in non_negative:
            if getattr(self, name) < 0:
                raise ValueError(f"ClothParams.{name}: expected >= 0, got {getattr(self, name)!r}")
        if not 0.0 <= self.crease <= 2.0:
            raise ValueError(f"ClothParams.crease: expected a factor in [0, 2], got {self.crease!r}")
        if not 0.5 <= self.rest_scale <= 1.5:
            raise ValueError(f"ClothParams.rest_scale: expected a fraction of the template's size in [0.5, 1.5], "
                             f"got {self.rest_scale!r}")

    def replace(self, **changes: Any) -> "ClothParams":
        """Return a copy with some fields changed."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, float]:
        return {f.name: float(getattr(self, f.name)) for f in dataclasses.fields(self)}

    @classmethod
    def from_dict(cls, values: dict[str, Any], *, source: str = "<dict>") -> "ClothParams":
        """Build from a mapping, rejecting unknown keys with the source named."""
        if not isinstance(values, dict):
            raise InputError(f"{source}: expected a mapping of cloth parameters, got {type(values).__name__}")
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise InputError(f"{source}: unknown cloth parameter(s) {unknown}; expected some of {sorted(known)}")
        try:
            return cls(**{k: float(v) for k, v in values.items()})
        except (TypeError, ValueError) as exc:
            raise InputError(f"{source}: {exc}") from exc

    @classmethod
    def load(cls, path: str | Path) -> "ClothParams":
        """Read a YAML file of parameters (a mapping, optionally under a `cloth:` key)."""
        values = read_yaml(path) or {}
        if isinstance(values, dict) and "cloth" in values:
            values = values["cloth"]
        return cls.from_dict(values, source=str(path))


# Named cloth models (`trtm-bench generate --cloth-model NAME`, params `generate.cloth_model`).
# symmetric: the registration to the real template square with symmetric springs at the template's
#   size, the defaults of `ClothParams` (the model every set before the Blender calibration used).
# blender_fit: towards the authors' Blender samples (reports/calibration/), levers chosen on the fit half
#   of their 60 test meshes (`gap.calibration.split_halves(60, seed=0)`), the held-out half reported
#   apart: a cloth 4.3 % smaller at rest (their fit half's median edge is 4.27 % short of the template),
#   bending x0.1, table friction 1.0, thickness 6 mm (with the blender_fit action ranges of
#   `cloth.tiers.TIER_RANGES`). It brings coverage, heights, layers and bending towards theirs, not
#   their spread of edge lengths (their 10th percentile is 22 % short, ours 4.5 %).
# blender_crease: blender_fit whose structural edges rest at the chord of a strip folded within them
#   (`ClothParams.crease`): where their grid lines turn by more than 90 degrees the Blender meshes' edges
#   are 13 % short (4 % where the lines run straight on), blender_fit's 4 % at every turn
#   (`gap.calibration.strain_by_turn`, reports/calibration/). The crease was chosen on the fit half.
CLOTH_MODELS: dict[str, ClothParams] = {
    "symmetric": ClothParams(),
    "blender_fit": ClothParams(bend_rigidity_warp=4.0e-6, bend_rigidity_weft=4.0e-6, friction=1.0, rest_scale=0.957,
                               thickness=0.006),
}
CLOTH_MODELS["blender_crease"] = CLOTH_MODELS["blender_fit"].replace(crease=0.75)
# What `trtm-bench generate` and the pipeline simulate unless told otherwise.
DEFAULT_CLOTH_MODEL = "blender_crease"


def cloth_model(name: str) -> ClothParams:
    """The named cloth model of `CLOTH_MODELS`."""
    try:
        return CLOTH_MODELS[name]
    except KeyError:
        raise InputError(f"cloth model {name!r}: expected one of {sorted(CLOTH_MODELS)}") from None


@dataclass(frozen=True)
class StepParams:
    """Time stepping of the solver.

    Args:
        frame_dt: duration of one frame (the rate at which trajectories are sampled), s.
        substeps: solver substeps per frame (one constraint iteration each, XPBD small steps).
        collision_margin: the largest skin of the self-collision candidate list beyond the
            thickness, m; the skin adapts to the fastest vertex (six frames of its motion plus 3 mm) up
            to this bound, which must exceed what two vertices approach each other in a frame.
        self_collision: whether to resolve cloth-cloth contact.
    """

    frame_dt: float = FRAME_DT
    substeps: int = 8
    collision_margin: float = 0.012
    self_collision: bool = True

    def __post_init__(self) -> None:
        if not (self.frame_dt > 0):
            raise ValueError(f"StepParams.frame_dt: expected > 0, got {self.frame_dt!r}")
        if int(self.substeps) != self.substeps or self.substeps < 1:
            raise ValueError(f"StepParams.substeps: expected an integer >= 1, got {self.substeps!r}")
        if not (self.collision_margin >= 0):
            raise ValueError(f"StepParams.collision_margin: expected >= 0, got {self.collision_margin!r}")
