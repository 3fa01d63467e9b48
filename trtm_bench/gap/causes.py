"""The library of named candidate causes of a sim-to-real gap, each a model extension with physical parameters.

A cause changes one layer of the `forward.ModelSpec`:

- physics (the simulator's `ClothParams`): thickness, bending stiffness, warp/weft anisotropy,
  table friction, air drag, stretch stiffness;
- gripper: slip (the pinch loses a fraction of the gripper's displacement);
- sensor / registration: depth-dependent noise, depth scale/offset calibration, camera/table tilt.

Physics and gripper causes need new simulations; they are fitted over a grid of values (one
simulator per value, batched over episodes), `log` grids for scale-like parameters. Sensor and
registration causes change only how true heights become measured heights, and are fitted without
simulating (closed-form least squares for the linear ones, a 1-D search for the noise).

Identifiability, and what each cause predicts that the others do not:

- thickness vs depth offset: thickness moves keypoints (seen by a second modality) and scales with
  the number of layers under a pixel; an offset moves every depth pixel alike and no keypoint.
- thickness vs depth scale: a scale error grows with height itself, not with layer count.
- bending vs anisotropy: an isotropic change widens ridges along both grid directions; anisotropy
  (a warp/weft ratio at a fixed geometric mean) widens one and narrows the other.
- friction vs slip: friction acts where the cloth touches the table and shows after release;
  slip shortens every grasped trajectory, also in the air (hang tracks).
- depth-dependent noise changes no prediction: it can only be found in the residuals' spread,
  which is why scores are likelihoods (`forward`), not squared errors.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from trtm_bench.gap.forward import ModelSpec

PHYSICS, GRIPPER, SENSOR = "physics", "gripper", "sensor"


@dataclass(frozen=True)
class Parameter:
    """One physical parameter of a cause: its name, unit, baseline value and search range."""

    name: str
    unit: str
    baseline: float
    low: float
    high: float
    log: bool = False

    def grid(self, n: int) -> np.ndarray:
        """`n` values spanning [low, high] (geometric when `log`), the baseline included: `[n]`."""
        if self.log:
            values = np.geomspace(self.low, self.high, n)
        else:
            values = np.linspace(self.low, self.high, n)
        nearest = int(np.argmin(np.abs(np.log(values / self.baseline)) if self.log else np.abs(values - self.baseline)))
        values[nearest] = self.baseline
        return values


@dataclass(frozen=True)
class Cause:
    """A named candidate cause: parameters, the layer it acts on and how it changes a model.

    Args:
        name: registry name.
        layer: "physics", "gripper" or "sensor".
        parameters: its physical parameters (1 for grid-fitted causes, 1-2 for sensor causes).
        apply: (model, values) -> extended model.
        description: what it is, one line.
        betrayed_by: the covariate its residuals grow with.
    """

    name: str
    layer: str
    parameters: tuple[Parameter, ...]
    apply: Callable[[ModelSpec, tuple[float, ...]], ModelSpec]
    description: str
    betrayed_by: str

    @property
    def simulated(self) -> bool:
        """Whether fitting the cause needs new simulations (a physics or gripper cause)."""
        return self.layer in (PHYSICS, GRIPPER)

    @property
    def changes_prediction(self) -> bool:
        """False for a variance-only cause (sensor noise): it changes the likelihood, not the prediction."""
        return self.name != "depth_noise"

    def baseline_values(self) -> tuple[float, ...]:
        """The parameters' baseline values, each in its `Parameter.unit`: `[P]`."""
        return tuple(p.baseline for p in self.parameters)


def _bend(spec: ModelSpec, values: tuple[float, ...]) -> ModelSpec:
    p = spec.params
    ratio = math.sqrt(p.bend_rigidity_warp / p.bend_rigidity_weft) if p.bend_rigidity_weft > 0 else 1.0
    b = values[0]
    return spec.replace(params=p.replace(bend_rigidity_warp=b * ratio, bend_rigidity_weft=b / ratio))


def _aniso(spec: ModelSpec, values: tuple[float, ...]) -> ModelSpec:
    p = spec.params
    mean = math.sqrt(p.bend_rigidity_warp * p.bend_rigidity_weft)
    r = math.sqrt(values[0])
    return spec.replace(params=p.replace(bend_rigidity_warp=mean * r, bend_rigidity_weft=mean / r))


def _field(name: str) -> Callable[[ModelSpec, tuple[float, ...]], ModelSpec]:
    def apply(spec: ModelSpec, values: tuple[float, ...]) -> ModelSpec:
        """`spec` with the cloth parameter `name` set to `values[0]` (in the parameter's unit)."""
        return spec.replace(params=spec.params.replace(**{name: float(values[0])}))
    return apply


def make_causes(base: ModelSpec | None = None) -> dict[str, Cause]:
    """The candidate causes, with baselines taken from the un-extended model `base`."""
    base = base or ModelSpec()
    p = base.params
    bend0 = math.sqrt(p.bend_rigidity_warp * p.bend_rigidity_weft)
    causes = [
        Cause("thickness", PHYSICS, (Parameter("thickness", "m", p.thickness, 0.001, 0.02, log=True),),
              _field("thickness"), "cloth thickness (layer spacing, rest height)",
              "number of layers under a pixel"),
        Cause("bending", PHYSICS, (Parameter("bend_rigidity", "N m", bend0, bend0 / 30, bend0 * 30, log=True),),
              _bend, "bending rigidity, both weave directions", "distance from a fold ridge"),
        Cause("anisotropy", PHYSICS, (Parameter("warp_weft_ratio", "1", 1.0, 1 / 15, 15.0, log=True),),
              _aniso, "warp/weft bending ratio at a fixed geometric mean", "fold direction"),
        Cause("friction", PHYSICS, (Parameter("friction", "1", p.friction, 0.05, 2.0, log=True),),
              _field("friction"), "Coulomb friction cloth-table", "contact with the table after release"),
        Cause("air_drag", PHYSICS, (Parameter("air_drag", "1", max(p.air_drag, 1e-3), 0.1, 10.0, log=True),),
              _field("air_drag"), "air drag coefficient of the cloth surface", "fall time"),
        Cause("stretch", PHYSICS, (Parameter("stretch_stiffness", "N/m", p.stretch_stiffness,
                                             p.stretch_stiffness / 100, p.stretch_stiffness * 10, log=True),),
              _field("stretch_stiffness"), "structural stretch stiffness", "hanging length (load)"),
        Cause("gripper_slip", GRIPPER, (Parameter("slip", "1", base.slip, 0.0, 0.5),),
              lambda s, v: s.replace(slip=float(v[0])), "fraction of the gripper's displacement the pinch loses",
              "distance from the grasp"),
        Cause("depth_noise", SENSOR, (Parameter("noise_b", "m/m^2", base.noise_b, 0.0, 0.05),),
              lambda s, v: s.replace(noise_b=float(v[0])), "depth noise growing with distance, sigma0 + b d^2",
              "distance from the camera"),
        Cause("depth_calibration", SENSOR, (Parameter("depth_scale", "1", base.depth_scale, -0.5, 0.5),
                                            Parameter("depth_offset", "m", base.depth_offset_m, -0.02, 0.02)),
              lambda s, v: s.replace(depth_scale=float(v[0]), depth_offset_m=float(v[1])),
              "depth scale and offset of the sensor", "height"),
        Cause("tilt", SENSOR, (Parameter("tilt_x", "m/m", base.tilt_x, -0.1, 0.1),
                               Parameter("tilt_y", "m/m", base.tilt_y, -0.1, 0.1)),
              lambda s, v: s.replace(tilt_x=float(v[0]), tilt_y=float(v[1])),
              "camera tilted against the table (a height ramp across the image)", "image position"),
    ]
    return {c.name: c for c in causes}


CAUSE_NAMES = tuple(make_causes())


def current_values(cause: Cause, spec: ModelSpec) -> tuple[float, ...]:
    """The values of a cause's parameters in a model (what `apply` would have set)."""
    p = spec.params
    if cause.name == "bending":
        return (math.sqrt(p.bend_rigidity_warp * p.bend_rigidity_weft),)
    if cause.name == "anisotropy":
        return (p.bend_rigidity_warp / p.bend_rigidity_weft if p.bend_rigidity_weft > 0 else 1.0,)
    table = {"thickness": (p.thickness,), "friction": (p.friction,), "air_drag": (p.air_drag,),
             "stretch": (p.stretch_stiffness,), "gripper_slip": (spec.slip,), "depth_noise": (spec.noise_b,),
             "depth_calibration": (spec.depth_scale, spec.depth_offset_m), "tilt": (spec.tilt_x, spec.tilt_y)}
    return table[cause.name]
