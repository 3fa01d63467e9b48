"""Unpaired analysis: measured images of a known tier against the same tier simulated and rendered.

With no actions to replay, only distributions can be compared. Both sets go through the bank of
image statistics (`statistics`); their difference is tested statistic by statistic (the residual
table). Causes are fitted to make the simulated distribution match: the discrepancy of a model
is the sum over statistics of the squared difference of means between measured and simulated
images, in units of each statistic's spread over the measured images. Each cause is fitted on a
training half of the measured images (a grid over its parameter; one simulator per value,
batched over the simulated episodes, whose seeds are shared by all values) and scored on the
held-out half: the gain is the held-out discrepancy of the baseline minus that of the fitted
model, with a bootstrap interval over held-out images at level alpha / m (Bonferroni over the m
causes). Only the best significant cause is named and used as the extension: causes are fitted
one at a time here, not stepwise, because a handful of images cannot support joint fits. Gripper
slip needs the actions, so it is not a candidate here. A fit at the edge of a cause's range, or a
gain carried by one statistic that sensor noise also moves (ridge curvature), is a lead to check
with paired data, not a finding.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from tqdm import tqdm

from trtm_bench.cloth.simulator import ClothSimulator
from trtm_bench.cloth.tiers import TierRanges, simulate_tier
from trtm_bench.data.shards import DataError
from trtm_bench.errors import InputError
from trtm_bench.gap.causes import Cause, make_causes
from trtm_bench.gap.forward import ModelSpec
from trtm_bench.gap.measured import MeasuredSet
from trtm_bench.gap.statistics import Comparison, bank, compare, distance, downsample
from trtm_bench.render.depth import render_heights
from trtm_bench.render.registration import register

log = logging.getLogger(__name__)

UNPAIRED_CAUSES = ("thickness", "bending", "anisotropy", "friction", "air_drag", "stretch", "depth_noise",
                   "depth_calibration", "tilt")


@dataclass
class UnpairedFit:
    """One cause fitted to the measured distribution.

    values: one per parameter, each in its `units`; train_gain, gain: the baseline's discrepancy
    (`statistics.distance`, dimensionless) minus the fit's on the training and the held-out images;
    gain_low, gain_high: the bootstrap quantiles alpha / m and 1 - alpha / m of the held-out gain (m
    the causes tried).
    """

    name: str
    parameters: list[str]
    units: list[str]
    values: list[float]
    train_gain: float
    gain: float
    gain_low: float
    gain_high: float
    significant: bool = False

    def to_dict(self) -> dict[str, Any]:
        """The JSON-ready record (gap.json's `causes`; gains in discrepancy units)."""
        return {"cause": self.name, "parameters": {p: {"value": v, "unit": u} for p, u, v in
                                                   zip(self.parameters, self.units, self.values)},
                "train_gain": self.train_gain, "heldout_gain": self.gain,
                "heldout_gain_interval": [self.gain_low, self.gain_high], "significant": self.significant}


@dataclass
class UnpairedResult:
    """Residual table, ranked causes and the named ones.

    Shapes: measured_stats `[N_m, S]`, simulated_stats `[N_s, S]` (the baseline's; `statistics.bank`,
    columns in `STATISTICS` order); image_px: the analysis images' side, px.
    """

    kind: str
    comparisons: list[Comparison]
    fits: list[UnpairedFit]
    named: list[str]
    base: ModelSpec
    extended: ModelSpec
    n_measured: int
    n_simulated: int
    image_px: int
    alpha: float
    measured_stats: np.ndarray
    simulated_stats: np.ndarray
    extras: dict[str, Any] = field(default_factory=dict)

    def named_fit(self, name: str) -> UnpairedFit:
        """The fit of cause `name` (e.g. the named one, `named[0]`: the significant cause of largest held-out gain)."""
        for f in self.fits:
            if f.name == name:
                return f
        raise KeyError(f"no fit of cause {name!r}")


def choose_named(fits: list[UnpairedFit]) -> UnpairedFit | None:
    """The cause to name of `fits` ranked by held-out gain: the first significant one (a larger gain
    whose interval reaches 0 is not named), or None."""
    return next((f for f in fits if f.significant), None)


class InfeasibleModel(RuntimeError):
    """A candidate model under which the simulator makes no sound cloth (it is skipped)."""


class DistributionSimulator:
    """Simulates and renders a tier distribution under a model, caching by physics."""

    def __init__(self, measured: MeasuredSet, n_sim: int, image_px: int, seed: int = 0, device: str = "cpu",
                 progress: bool = True, ranges: TierRanges | None = None) -> None:
        self.template = measured.template
        self.ranges = ranges  # the tiers' action ranges (None: the paper's, `cloth.tiers.TIER_RANGES`)
        self.tier = measured.tier or "mix"
        tiers = ("drag", "fold", "drop") if self.tier == "mix" else (self.tier,)
        per = [n_sim // len(tiers) + (1 if k < n_sim % len(tiers) else 0) for k in range(len(tiers))]
        self.plan = [(t, [seed * 100003 + 7919 * k + i for i in range(n)]) for k, (t, n) in enumerate(zip(tiers, per))]
        self.image_px = image_px
        self.device = device
        self.progress = progress
        self.cache: dict[tuple, tuple[np.ndarray, Any]] = {}
        self.pixel = self.template.longest_edge / (2.0 / 3.0 * image_px)

    def heights(self, spec: ModelSpec) -> np.ndarray:
        """True (sensor-free) registered heights of the simulated set: `[N, H, W]` m."""
        key = spec.physics_key
        if key not in self.cache:
            sim = ClothSimulator(self.template, spec.params, device=self.device)
            parts = []
            for tier, seeds in self.plan:
                try:
                    parts.append(simulate_tier(sim, tier, seeds, ranges=self.ranges).vertices)
                except RuntimeError:
                    # a model far from the baseline can break some draws (crossings); keep the sound ones
                    for s in seeds:
                        try:
                            parts.append(simulate_tier(sim, tier, [s], ranges=self.ranges).vertices)
                        except RuntimeError as exc:
                            log.warning("%s: dropped from the simulated set (%s)", s, exc)
            if not parts:
                raise InfeasibleModel(f"no sound simulated cloth under {spec.params}")
            verts = np.concatenate(parts)
            reg = register(verts, self.template, self.image_px)
            self.cache[key] = (render_heights(verts, self.template.faces, reg), reg)
        return self.cache[key][0]

    def observed(self, spec: ModelSpec, noise_seed: int = 1) -> np.ndarray:
        """Heights the modelled sensor reports for the simulated set (calibration, tilt, noise): `[N, H, W]`
        m, -inf off cloth; the noise drawn from `noise_seed`."""
        h = self.heights(spec)
        px = h.shape[-1]
        rows, cols = np.meshgrid(np.arange(px) + 0.5, np.arange(px) + 0.5, indexing="ij")
        x, y = (cols - px / 2) * self.pixel, (px / 2 - rows) * self.pixel
        cloth = np.isfinite(h)
        out = (1 + spec.depth_scale) * np.where(cloth, h, 0.0) + spec.depth_offset_m + spec.tilt_x * x + spec.tilt_y * y
        if spec.noise_b > 0:
            d = self.camera_height - out
            out = out + np.random.default_rng(noise_seed).standard_normal(out.shape) * spec.noise_b * d ** 2
        return np.where(cloth, out, -np.inf)

    @property
    def camera_height(self) -> float:
        """The modelled camera's height above the table, m: 2.5 longest edges of the cloth."""
        return 2.5 * self.template.longest_edge


def measured_heights(measured: MeasuredSet, image_px: int) -> np.ndarray:
    """Measured images at the analysis resolution: `[N, image_px, image_px]` m (-inf off cloth)."""
    stack = np.stack([e.heights_m for e in measured.episodes])
    px = stack.shape[-1]
    if px % image_px:
        raise DataError(f"{measured.root / 'episodes.csv'}: field 'depth': expected images whose side is a multiple "
                        f"of the analysis size (--image-px {image_px}), got {px} px")
    return downsample(stack, px // image_px)


class UnpairedAnalysis:
    """Fit and rank causes on an unpaired measured set (module docstring)."""

    def __init__(self, measured: MeasuredSet, base: ModelSpec | None = None, *, n_sim: int = 24, grid_n: int = 5,
                 image_px: int = 180, alpha: float = 0.05, seed: int = 0, n_boot: int = 2000,
                 causes: list[str] | None = None, device: str = "cpu", progress: bool = True,
                 ranges: TierRanges | None = None) -> None:
        if measured.kind != "unpaired":
            raise ValueError(f"{measured.root}: UnpairedAnalysis needs an unpaired set, got {measured.kind!r}")
        self.measured = measured
        self.base = base or ModelSpec()
        lib = make_causes(self.base)
        names = list(causes or UNPAIRED_CAUSES)
        bad = sorted(set(names) - set(UNPAIRED_CAUSES))
        if bad:
            raise InputError(f"--causes: cause(s) {bad} cannot be fitted without actions; expected some of "
                             f"{UNPAIRED_CAUSES}")
        self.candidates = [lib[n] for n in names]
        self.grid_n, self.alpha, self.n_boot = int(grid_n), float(alpha), int(n_boot)
        self.rng = np.random.default_rng(seed)
        self.progress = progress
        self.meas = measured_heights(measured, image_px)
        self.sim = DistributionSimulator(measured, n_sim, image_px, seed, device, progress, ranges)
        self.meas_stats = bank(self.meas, self.sim.pixel)
        n = len(self.meas)
        if n < 4:
            raise DataError(f"{measured.root / 'episodes.csv'}: field 'depth': expected at least 4 images for an "
                            f"unpaired analysis, got {n}")
        order = np.random.default_rng(seed).permutation(n)
        self.test, self.train = np.sort(order[: n // 2]), np.sort(order[n // 2:])
        scale = np.nanstd(self.meas_stats, axis=0)
        self.scale = np.where(np.isfinite(scale) & (scale > 0), scale, 1.0)

    def _stats(self, spec: ModelSpec) -> np.ndarray:
        return bank(self.sim.observed(spec), self.sim.pixel)

    def _d(self, index: np.ndarray, sim_stats: np.ndarray) -> float:
        return distance(self.meas_stats[index], sim_stats, self.scale)

    def _candidates(self, cause: Cause) -> list[tuple[float, ...]]:
        if len(cause.parameters) == 1:
            return [(float(v),) for v in cause.parameters[0].grid(self.grid_n if cause.simulated else 11)]
        a, b = (np.linspace(p.low / 5, p.high / 5, 7) for p in cause.parameters)
        return [(float(x), float(y)) for x in a for y in b]

    def run(self) -> UnpairedResult:
        """Compare the baseline's image statistics with the measured ones, fit every cause on the training
        images and score it on the held-out ones (module docstring); the best significant cause is named."""
        base_stats = self._stats(self.base)
        comparisons = compare(self.meas_stats, base_stats, self.rng, self.n_boot)
        d_train0 = self._d(self.train, base_stats)
        level = self.alpha / len(self.candidates)
        fits = []
        for cause in tqdm(self.candidates, desc="gap causes", disable=not self.progress, leave=False):
            best, best_d, best_stats = None, math.inf, None
            for values in self._candidates(cause):
                try:
                    stats = self._stats(cause.apply(self.base, values))
                except InfeasibleModel as exc:
                    log.warning("%s = %s skipped: %s", cause.name, values, exc)
                    continue
                d = self._d(self.train, stats)
                if d < best_d:
                    best, best_d, best_stats = values, d, stats
            idx = self.rng.integers(0, len(self.test), (self.n_boot, len(self.test)))
            gains = np.array([self._d(self.test[i], base_stats) - self._d(self.test[i], best_stats) for i in idx])
            gain = self._d(self.test, base_stats) - self._d(self.test, best_stats)
            lo, hi = float(np.quantile(gains, level)), float(np.quantile(gains, 1 - level))
            fits.append(UnpairedFit(cause.name, [p.name for p in cause.parameters], [p.unit for p in cause.parameters],
                                    list(best), d_train0 - best_d, float(gain), lo, hi, significant=lo > 0))
        fits.sort(key=lambda f: -f.gain)
        top = choose_named(fits)
        extended = self.base if top is None else make_causes(self.base)[top.name].apply(self.base, tuple(top.values))
        named = [] if top is None else [top.name]
        return UnpairedResult("unpaired", comparisons, fits, named, self.base, extended, len(self.meas),
                              len(base_stats), self.meas.shape[-1], self.alpha, self.meas_stats, base_stats)


def analyse_unpaired(measured: MeasuredSet, **kwargs: Any) -> UnpairedResult:
    """Run the unpaired analysis (`UnpairedAnalysis` arguments) and return its result."""
    return UnpairedAnalysis(measured, **kwargs).run()
