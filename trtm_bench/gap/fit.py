"""Fit every candidate cause on a training split, score it on held-out episodes, name the significant ones.

Paired analysis, forward stepwise:

1. Start from the un-extended model. Split the episodes (the table's `split` column, else a
   seeded half/half draw).
2. For every cause not yet named, fit its parameters on the training episodes, on top of the
   current model:
   - physics and gripper causes: one simulator per value of a fixed grid (`grid_n` values over
     the cause's range, baseline included), each batched over all episodes and cached, so the
     grid is simulated once for all rounds and analyses of the same episodes. Between grid
     values the end states and tracks are interpolated linearly in the parameter (log scale for
     scale-like parameters); on top of an already extended model the cause's change is added to
     the current prediction. The training NLL is minimised over a fine grid of `fine_n` values
     with a parabolic refinement.
   - sensor causes: depth scale/offset and tilt by weighted least squares (the NLL is quadratic
     in them), depth-dependent noise on a fine grid. The two linear ones are fitted jointly with
     each other while neither is named, and each is scored by its gain on top of the other's joint
     fit: fitted alone, an unmodelled tilt biases the calibration (the cloth's heights correlate
     with its image position) and the other way round, which can leave both insignificant.
   Parameter intervals: the 16th to 84th percentile (+-1 s.d. for a normal spread) of the fit over
   `PARAM_BOOT` bootstrap refits on resampled training episodes.
   Simulations can fail (`forward.failure_reason`: the simulator's status, or an edge strain above
   the analysis' `strain_bound`). A candidate value resting on a failed simulation of any episode
   (a grid node it is interpolated from, on train or held-out episodes: failure depends on the
   model and the programmes, not on what was measured) has loss +inf and is never chosen; a cause
   all of whose candidates fail is not fittable (reported as such, never significant), and one whose
   fitted value fails when simulated is not confirmed. Each fit counts its candidates, the excluded
   ones and the failed simulations with their episodes (`FailureTally`).
3. Simulate the fitted extension for real on the held-out episodes and score it: the gain of
   each episode is its NLL under the current model minus under the extension (nats). The gain's
   interval is a percentile bootstrap over held-out episodes at level alpha / m (Bonferroni over
   the m causes tried in the round, one-sided): a cause is significant when the lower bound is
   above zero, and when it explains at least `MIN_SHARE` of what the current model lacks: its summed
   held-out gain over the current model's held-out excess NLL above the noise floor
   (`forward.Scorer.noise_floor`). A cause that buys a significant but small part of a large misfit
   is a partial stand-in for something outside the library (a shrunk cloth is not a stiffer one),
   and is reported, not named.
4. Name the significant cause with the largest mean gain, make it part of the model, and go back
   to 2; stop when no cause is significant (or after `max_causes`). A variance-only cause (depth
   noise) is named only in a round where no cause that changes the prediction is significant: a
   mean misfit always also looks like extra noise, never the other way round. After each naming
   the earlier named simulated causes are refitted on top of the others (one backfitting sweep),
   and at the end a backward pass drops any named cause whose removal costs no significant
   held-out likelihood. The first round's table is the
   ranking of single causes; later rounds say what explains the gap left after the named ones.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from tqdm import tqdm

from trtm_bench.data.shards import DataError
from trtm_bench.errors import InputError
from trtm_bench.eval.bootstrap import bootstrap_mean
from trtm_bench.gap.adequacy import assess, depth_whiteness, ensemble
from trtm_bench.gap.causes import Cause, current_values, make_causes
from trtm_bench.gap.forward import (
    STRAIN_BOUND,
    EpisodeSimulator,
    ModelSpec,
    Observed,
    Prediction,
    Scorer,
    fit_noise_levels,
    inlier_weight,
)
from trtm_bench.gap.measured import MeasuredSet

log = logging.getLogger(__name__)

# Parameter intervals: percentiles of the fitted value over this many bootstrap refits.
PARAM_BOOT = 200
# The least share of the current model's held-out excess NLL over the noise floor that a named cause
# explains (step 3 above). In the suite's worlds a cause hidden in the data explains 0.65-1.0 of it when
# it is named; the stretch stiffness that stands in for a shrunk cloth (outside the library) 0.02.
MIN_SHARE = 0.1
PARAM_QUANTILES = (0.16, 0.84)


@dataclass
class FailureTally:
    """How one cause's fit met failed simulations.

    candidates: candidate values whose training loss the fit evaluated (fine grids, refinements);
    excluded: of them, those resting on a failed simulation (loss +inf, never chosen);
    simulations / failed_simulations: simulations of the cause's values the fit used (grid nodes,
    refinements, confirmation), and how many failed on at least one episode;
    episodes: episode id -> its first failure, "parameter = value: reason";
    fittable: False when every candidate of the screening fit was excluded;
    limited_by_failure: the cause's latest fit lies next to an excluded candidate (the loss may
    keep falling where the simulation fails; the interval cannot reach past it);
    note: what became of the fit because of a failure ("" when nothing did).
    """

    candidates: int = 0
    excluded: int = 0
    simulations: int = 0
    failed_simulations: int = 0
    episodes: dict[str, str] = field(default_factory=dict)
    fittable: bool = True
    limited_by_failure: bool = False
    note: str = ""

    def simulated(self, pred: Prediction, ids: list[str], label: str) -> bool:
        """Count one simulation of the value `label` ("name = value unit") of episodes `ids`; True when it failed."""
        self.simulations += 1
        failed = [(i, why) for i, why in zip(ids, pred.failures) if why]
        if failed:
            self.failed_simulations += 1
            for i, why in failed:
                self.episodes.setdefault(i, f"{label}: {why}")
        return bool(failed)

    def to_dict(self) -> dict[str, Any]:
        """The JSON-ready tally (a fit's `simulation_failures` in gap.json)."""
        return {"candidates_evaluated": self.candidates, "candidates_excluded": self.excluded,
                "simulations": self.simulations, "failed_simulations": self.failed_simulations,
                "failed_episodes": dict(self.episodes), "fittable": self.fittable,
                "limited_by_failure": self.limited_by_failure, "note": self.note}


def unit_suffix(unit: str) -> str:
    """A unit as printed after a value: " m", " N/m"; nothing for a dimensionless one ("1" or "")."""
    return "" if unit in ("", "1") else f" {unit}"


def quantity(name: str, value: float, unit: str) -> str:
    """`name = value unit`, e.g. "thickness = 0.005 m", "friction = 1.2"."""
    return f"{name} = {value:.4g}{unit_suffix(unit)}"


def _finite_or_none(values: list[float]) -> list[float | None]:
    return [float(v) if math.isfinite(v) else None for v in values]


@dataclass
class CauseFit:
    """One cause fitted in one round.

    Shapes: values, low, high `[P]` (one per parameter, each in its `units`); gains `[N_test]` nats
    (a held-out episode's NLL under the current model minus under the fit); train_gain: the same
    summed over the training episodes, nats; gain_low, gain_high: the bootstrap interval of the mean
    gain, nats/episode.
    """

    name: str
    round: int
    parameters: list[str]
    units: list[str]
    values: list[float]
    low: list[float]
    high: list[float]
    train_gain: float
    gains: np.ndarray
    gain_low: float
    gain_high: float
    significant: bool = False
    named: bool = False
    simulated: bool = True  # held-out gains from a simulation of the fit (else from the screening surrogate)
    failures: FailureTally = field(default_factory=FailureTally)
    refused: str = ""  # why a cause with a significant gain was still not significant ("": it was not refused)
    # the held-out gain as a share of the current model's held-out excess NLL over the noise floor
    # (`Scorer.noise_floor`); NaN where that excess is not positive
    share: float = float("nan")

    @property
    def fittable(self) -> bool:
        """False when every candidate of the screening fit rested on a failed simulation."""
        return self.failures.fittable

    @property
    def gain(self) -> float:
        """Mean held-out gain, nats/episode (NaN without gains)."""
        return float(np.mean(self.gains)) if len(self.gains) else float("nan")

    def to_dict(self) -> dict[str, Any]:
        """The JSON-ready record of a round in gap.json: parameters with units and intervals, gains in
        nats, the failure tally (non-finite numbers as None)."""
        values, low, high = (_finite_or_none(x) for x in (self.values, self.low, self.high))
        return {"cause": self.name, "round": self.round,
                "parameters": {p: {"value": v, "low": lo, "high": hi, "unit": u}
                               for p, u, v, lo, hi in zip(self.parameters, self.units, values, low, high)},
                "train_gain_nats": self.train_gain if math.isfinite(self.train_gain) else None,
                "heldout_gain_nats_per_episode": self.gain if math.isfinite(self.gain) else None,
                "heldout_gain_interval": _finite_or_none([self.gain_low, self.gain_high]),
                "significant": self.significant,
                "share_of_excess": self.share if math.isfinite(self.share) else None,
                "named": self.named, "heldout_gain_from": "simulation" if self.simulated else "screening surrogate",
                "fittable": self.fittable, "simulation_failures": self.failures.to_dict(),
                **({"refused": self.refused} if self.refused else {})}


@dataclass
class GapResult:
    """What the analysis found: named causes, the extended model, and errors before and after.

    Shapes: train `[N_train]`, test `[N_test]` episode indices into the measured set; depth_sigma_m,
    keypoint_sigma_m: the noise the scores used, m; errors: "baseline" / "extended" ->
    `PairedAnalysis.errors`.
    """

    kind: str
    named: list[str]
    base: ModelSpec
    extended: ModelSpec
    rounds: list[list[CauseFit]]
    train: np.ndarray
    test: np.ndarray
    alpha: float
    depth_sigma_m: float
    keypoint_sigma_m: float
    errors: dict[str, dict[str, float]] = field(default_factory=dict)
    extras: dict[str, Any] = field(default_factory=dict)
    # goodness of fit of the extended model and the episodes' sensitivity (`gap.adequacy.assess`)
    adequacy: dict[str, Any] = field(default_factory=dict)

    @property
    def unexplained(self) -> bool | None:
        """The extended model does not fit the held-out measurements down to their noise (None: not assessed)."""
        return self.adequacy.get("unexplained") if self.adequacy else None

    def fits(self, name: str) -> list[CauseFit]:
        """Every round's fit of cause `name`, in round order."""
        return [f for r in self.rounds for f in r if f.name == name]

    def named_fit(self, name: str) -> CauseFit:
        """The fit with which cause `name` was named (StopIteration when it was not named)."""
        return next(f for r in self.rounds for f in r if f.name == name and f.named)


def bootstrap_mean_interval(values: np.ndarray, level: float, rng: np.random.Generator,
                            n_boot: int = 2000) -> tuple[float, float]:
    """The percentile bootstrap interval of the mean with `level` in each tail (a one-sided test at
    `level` reads its lower bound): `eval.bootstrap.bootstrap_mean` at confidence 1 - 2 level, drawn
    from `rng`. Any non-finite value (an episode whose likelihood is undefined) leaves the interval
    undefined: (NaN, NaN), nothing drawn. Returns (low, high), in the unit of `values` `[N]`."""
    values = np.asarray(values, dtype=np.float64)
    if not np.isfinite(values).all():
        return float("nan"), float("nan")
    iv = bootstrap_mean(values, confidence=1.0 - 2.0 * level, n_resamples=n_boot, seed=rng)
    return iv.ci_low, iv.ci_high


def split_episodes(measured: MeasuredSet, seed: int = 0, test_fraction: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """Train and test episode indices, `[N_train]` and `[N_test]` int64: the table's split column, else
    a seeded draw of `test_fraction` of the episodes for test."""
    splits = [e.split for e in measured.episodes]
    if all(s in ("train", "test") for s in splits):
        train = np.flatnonzero([s == "train" for s in splits]); test = np.flatnonzero([s == "test" for s in splits])
    else:
        order = np.random.default_rng(seed).permutation(len(splits))
        n_test = max(1, int(round(test_fraction * len(splits))))
        test, train = np.sort(order[:n_test]), np.sort(order[n_test:])
    if len(train) < 2 or len(test) < 2:
        raise DataError(f"{measured.root / 'episodes.csv'}: field 'split': expected at least 2 train and 2 test "
                        f"episodes, got {len(train)} and {len(test)}")
    return train, test


def _interp_weights(nodes_u: np.ndarray, u: float) -> tuple[int, float]:
    """The grid interval around u and u's weight on its upper node: (k, w), u ~ (1 - w) node k + w node k + 1."""
    k = int(np.clip(np.searchsorted(nodes_u, u) - 1, 0, len(nodes_u) - 2))
    w = float(np.clip((u - nodes_u[k]) / (nodes_u[k + 1] - nodes_u[k]), 0.0, 1.0))
    return k, w


# An interpolation weight below this is a node the prediction does not rest on (rounding of grid values).
_WEIGHT_EPS = 1e-9


def _first_failure(*reasons: str) -> str:
    return next((r for r in reasons if r), "")


def _interp_prediction(nodes_u: np.ndarray, preds: list[Prediction], u: float) -> Prediction:
    """Prediction at u, linear between the two grid nodes around it (failed where a node it weighs failed)."""
    k, w = _interp_weights(nodes_u, u)
    a, b = preds[k], preds[k + 1]
    failures = [_first_failure(fa if w < 1 - _WEIGHT_EPS else "", fb if w > _WEIGHT_EPS else "")
                for fa, fb in zip(a.failures, b.failures)]
    return Prediction((1 - w) * a.vertices + w * b.vertices,
                      [(1 - w) * ta + w * tb for ta, tb in zip(a.tracks, b.tracks)], failures)


def _add(current: Prediction, delta_from: Prediction, delta_to: Prediction) -> Prediction:
    failures = [_first_failure(*r) for r in zip(current.failures, delta_from.failures, delta_to.failures)]
    return Prediction(current.vertices + delta_to.vertices - delta_from.vertices,
                      [c + t - f for c, f, t in zip(current.tracks, delta_from.tracks, delta_to.tracks)], failures)


def _select(pred: Prediction, index: np.ndarray) -> Prediction:
    return Prediction(pred.vertices[index], [pred.tracks[i] for i in index], [pred.failures[i] for i in index])


def _rests_on_failure(nodes_u: np.ndarray, node_failed: np.ndarray, u: float) -> bool:
    """Whether the interpolated prediction at u weighs a grid node whose simulation failed (`node_failed` `[K]`)."""
    k, w = _interp_weights(nodes_u, u)
    return bool((w < 1 - _WEIGHT_EPS and node_failed[k]) or (w > _WEIGHT_EPS and node_failed[k + 1]))


def _argmin_refined(u: np.ndarray, loss: np.ndarray) -> float:
    """Minimiser of a sampled 1-D loss with a parabola through the best sample and its neighbours.

    Samples with loss +inf (excluded candidates) are never the minimiser, and the parabola is drawn
    only through finite neighbours, so the refined value stays between valid candidates. Every
    sample +inf: NaN.
    """
    if not np.isfinite(loss).any():
        return float("nan")
    k = int(np.argmin(loss))
    if 0 < k < len(u) - 1 and np.isfinite(loss[k - 1]) and np.isfinite(loss[k + 1]):
        y0, y1, y2 = loss[k - 1], loss[k], loss[k + 1]
        denom = y0 - 2 * y1 + y2
        if denom > 0:
            step = 0.5 * (y0 - y2) / denom
            return float(u[k] + np.clip(step, -1, 1) * (u[k + 1] - u[k]))
    return float(u[k])


class PairedAnalysis:
    """The stepwise analysis of one paired measured set (module docstring)."""

    def __init__(self, measured: MeasuredSet, base: ModelSpec | None = None, *, grid_n: int = 7,
                 fine_n: int = 25, alpha: float = 0.05, max_causes: int = 3, n_boot: int = 2000,
                 seed: int = 0, cache: dict | None = None, causes: list[str] | None = None,
                 device: str = "cpu", progress: bool = True, refine_steps: int = 4, regrid_n: int = 5,
                 strain_bound: float = STRAIN_BOUND) -> None:
        if measured.kind != "paired":
            raise ValueError(f"{measured.root}: PairedAnalysis needs a paired set, got {measured.kind!r}")
        self.measured = measured
        self.base = base or ModelSpec()
        self.library = make_causes(self.base)
        unknown = sorted(set(causes or []) - set(self.library))
        if unknown:
            raise InputError(f"--causes: unknown cause(s) {unknown}; expected some of {sorted(self.library)}")
        self.candidates = [self.library[c] for c in (causes or self.library)]
        self.grid_n, self.fine_n, self.alpha = int(grid_n), int(fine_n), float(alpha)
        self.max_causes, self.n_boot = int(max_causes), int(n_boot)
        self.rng = np.random.default_rng(seed)
        self.seed = int(seed)
        self.progress = progress
        self.refine_steps = int(refine_steps)
        self.regrid_n = int(regrid_n)
        self.irls_steps = 6
        self.shrink_steps = 2
        self.train, self.test = split_episodes(measured, seed)
        self.strain_bound = float(strain_bound)
        self.sim = EpisodeSimulator(measured.template, measured.episodes, measured.frame_dt, device, cache,
                                    self.strain_bound)
        self.sim_test = self.sim.subset(self.test)
        self.obs_train, self.obs_test = Observed.of(measured, self.train), Observed.of(measured, self.test)
        self.keypoints = measured.template.keypoints
        base_pred = self.sim.run(self.base)
        # episode id -> why the un-extended model's simulation of it failed (its scores then mean nothing)
        self.base_failures = {i: why for i, why in zip(self.sim.episode_ids, base_pred.failures) if why}
        if self.base_failures:
            log.warning("the un-extended model's simulation failed on %d episode(s): %s", len(self.base_failures),
                        self.base_failures)
        if measured.depth_sigma_m is None or measured.keypoint_sigma_m is None:
            tr = _select(base_pred, self.train)
            scorer0 = Scorer(self.obs_train, measured.template.faces, 1e-3, 1e-3, measured.camera_height_m,
                             self.keypoints)
            d, k = fit_noise_levels(self.obs_train, scorer0.rendered(tr), tr, self.keypoints, self.base)
        self.depth_sigma = measured.depth_sigma_m if measured.depth_sigma_m is not None else d
        self.kp_sigma = measured.keypoint_sigma_m if measured.keypoint_sigma_m is not None else k
        faces = measured.template.faces
        self.score_train = Scorer(self.obs_train, faces, self.depth_sigma, self.kp_sigma, measured.camera_height_m,
                                  self.keypoints)
        self.score_test = Scorer(self.obs_test, faces, self.depth_sigma, self.kp_sigma, measured.camera_height_m,
                                 self.keypoints)

    # --- fitting one cause ------------------------------------------------------------------
    def _grid(self, cause: Cause) -> tuple[np.ndarray, np.ndarray, list[Prediction]]:
        par = cause.parameters[0]
        values = par.grid(self.grid_n)
        preds = [self.sim.run(cause.apply(self.base, (float(v),))) for v in values]
        u = np.log(values) if par.log else values
        return values, u, preds

    def _fine(self, cause: Cause) -> tuple[np.ndarray, np.ndarray]:
        par = cause.parameters[0]
        if par.log:
            u = np.linspace(math.log(par.low), math.log(par.high), self.fine_n)
            return u, np.exp(u)
        u = np.linspace(par.low, par.high, self.fine_n)
        return u, u

    def _bootstrap_argmin(self, u: np.ndarray, per_episode: np.ndarray, n: int = PARAM_BOOT) -> tuple[float, float]:
        """Interval (`PARAM_QUANTILES`, the 16th-84th percentile: +-1 s.d. for a normal spread) of the
        minimiser over `n` resampled sets of episodes."""
        idx = self.rng.integers(0, per_episode.shape[1], size=(n, per_episode.shape[1]))
        fits = [_argmin_refined(u, per_episode[:, i].sum(axis=1)) for i in idx]
        return float(np.nanquantile(fits, PARAM_QUANTILES[0])), float(np.nanquantile(fits, PARAM_QUANTILES[1]))

    def _surrogate(self, nodes_u: np.ndarray, preds: list[Prediction], offset: tuple[Prediction, Prediction] | None,
                   index: np.ndarray, u: float) -> Prediction:
        """Interpolated prediction of some episodes at u (plus the current model's departure from base)."""
        at = _interp_prediction(nodes_u, [_select(p, index) for p in preds], u)
        if offset is None:
            return at
        return _add(_select(offset[1], index), _select(offset[0], index), at)

    def _fit_on_nodes(self, cause: Cause, current: ModelSpec, nodes_u: np.ndarray, preds: list[Prediction],
                      offset, u_fine: np.ndarray,
                      tally: FailureTally) -> tuple[float, float, float, np.ndarray] | None:
        """Train fit over `u_fine` on a surrogate: (u_hat, u_lo, u_hi, per-episode train NLL `[fine, N]`).

        A candidate resting on a failed simulation (a node it weighs, or the offset's predictions,
        failed on any episode) has loss +inf on every episode; None when every candidate does.
        """
        node_failed = np.array([p.failed.any() for p in preds])
        offset_failed = offset is not None and bool(offset[0].failed.any() or offset[1].failed.any())
        excluded = np.array([offset_failed or _rests_on_failure(nodes_u, node_failed, u) for u in u_fine])
        tally.candidates += len(u_fine)
        tally.excluded += int(excluded.sum())
        if excluded.all():
            return None
        rows = [np.full(len(self.train), np.inf) if bad else
                self.score_train.nll(self._surrogate(nodes_u, preds, offset, self.train, u), current)
                for u, bad in zip(u_fine, excluded)]
        per_episode = np.array(rows)
        u_hat = _argmin_refined(u_fine, per_episode.sum(axis=1))
        lo, hi = self._bootstrap_argmin(u_fine, per_episode)
        # the latest fit (the one the cause ends with) stands next to an excluded candidate: the
        # optimum may lie where the simulation fails, and the interval cannot reach past it
        k = int(np.argmin(np.abs(u_fine - u_hat)))
        tally.limited_by_failure = bool((k > 0 and excluded[k - 1]) or (k < len(u_fine) - 1 and excluded[k + 1]))
        return u_hat, lo, hi, per_episode

    def _label(self, cause: Cause, value: float) -> str:
        par = cause.parameters[0]
        return quantity(par.name, value, par.unit)

    def _fit_simulated(self, cause: Cause, current: ModelSpec, full: Prediction, nll_test_cur: np.ndarray,
                       level: float, tally: FailureTally,
                       regrid: bool = False) -> tuple[tuple, tuple, tuple, float, np.ndarray, bool]:
        """Fit a physics/gripper cause; returns values, low, high, train gain, held-out gains, simulated?

        Screen on the shared coarse grid (interpolated, no new simulation); a cause whose screened
        held-out gain is significant is refined on three simulations around its fit on top of the
        current model and confirmed by simulating the refined value (the gains it reports then).
        Failed simulations go into `tally`; a cause with no candidate left comes back with NaN
        values and no gains (`tally.fittable` False), one whose fitted value fails when simulated
        as not confirmed.
        """
        par = cause.parameters[0]
        to_u = (lambda v: math.log(v)) if par.log else float
        to_v = (lambda u: float(math.exp(u))) if par.log else float
        if regrid:
            # a coarse grid of its own on top of the current model (no additive surrogate)
            values = par.grid(self.regrid_n)
            nodes_u = np.log(values) if par.log else values
            preds = [self.sim.run(cause.apply(current, (float(v),))) for v in values]
            offset = None
        else:
            values, nodes_u, preds = self._grid(cause)
            base_u = to_u(current_values(cause, self.base)[0])
            offset = None if current.physics_key == self.base.physics_key else (
                _interp_prediction(nodes_u, preds, base_u), full)
        for v, pred in zip(values, preds):
            tally.simulated(pred, self.sim.episode_ids, self._label(cause, float(v)))
        u_fine, _ = self._fine(cause)
        here_u = to_u(current_values(cause, current)[0])
        # the current model's own value is a candidate, so a fit never loses on train by construction
        u_fine = np.unique(np.concatenate([u_fine, [here_u]]))
        fitted = self._fit_on_nodes(cause, current, nodes_u, preds, offset, u_fine, tally)
        if fitted is None:
            tally.fittable = False
            tally.note = (f"not fittable: all {len(u_fine)} candidate values rest on a failed simulation "
                          f"(strain bound {self.strain_bound:g})")
            nan = (float("nan"),)
            return nan, nan, nan, float("nan"), np.zeros(0), False
        u_hat, lo, hi, per_ep = fitted
        train_cur = self.score_train.nll(_select(full, self.train), current)
        spec = cause.apply(current, (to_v(u_hat),))
        screened = self.score_test.nll(self._surrogate(nodes_u, preds, offset, self.test, u_hat), spec)
        gains = nll_test_cur - screened
        train_gain = float(np.sum(train_cur - per_ep[int(np.argmin(np.abs(u_fine - u_hat)))]))
        if bootstrap_mean_interval(gains, level, self.rng, self.n_boot)[0] <= 0:
            return (to_v(u_hat),), (to_v(lo),), (to_v(hi),), train_gain, gains, False
        u_hat, lo, hi, gain = self._refine(cause, current, u_hat, lo, hi, (nodes_u[1] - nodes_u[0]) / 3.0, train_cur,
                                           tally)
        if gain is not None:
            train_gain = gain
        spec = cause.apply(current, (to_v(u_hat),))
        confirming = self.sim_test.run(spec)
        if tally.simulated(confirming, self.sim_test.episode_ids, self._label(cause, to_v(u_hat))):
            tally.note = (f"its fitted value {self._label(cause, to_v(u_hat))} failed when simulated on held-out "
                          "episodes: not confirmed (held-out gains from the screening surrogate)")
            return (to_v(u_hat),), (to_v(lo),), (to_v(hi),), train_gain, gains, False
        gains = nll_test_cur - self.score_test.nll(confirming, spec)
        return (to_v(u_hat),), (to_v(lo),), (to_v(hi),), train_gain, gains, True

    def _refine(self, cause: Cause, current: ModelSpec, u_hat: float, lo: float, hi: float, step: float,
                train_cur: np.ndarray, tally: FailureTally) -> tuple[float, float, float, float | None]:
        """Refine a fit on three simulations on top of `current` around it, the window moving with
        the fit until the fit lies inside it: (u_hat, lo, hi, train gain). Where every candidate of a
        window rests on a failed simulation, the refinement stops at the fit it had."""
        par = cause.parameters[0]
        to_v = (lambda u: float(math.exp(u))) if par.log else float
        edge_lo, edge_hi = (math.log(par.low), math.log(par.high)) if par.log else (par.low, par.high)
        train_gain = None
        moves = 0
        shrinks = 0
        while moves < self.refine_steps and shrinks <= self.shrink_steps:
            moves += 1
            local_u = np.unique(np.clip(u_hat + step * np.array([-1.0, 0.0, 1.0]), edge_lo, edge_hi))
            if len(local_u) < 2:
                break
            local = [self.sim.run(cause.apply(current, (to_v(u),))) for u in local_u]
            for u, pred in zip(local_u, local):
                tally.simulated(pred, self.sim.episode_ids, self._label(cause, to_v(u)))
            fine = np.linspace(local_u[0], local_u[-1], 13)
            fitted = self._fit_on_nodes(cause, current, local_u, local, None, fine, tally)
            if fitted is None:
                break
            u_hat, lo_l, hi_l, per_ep = fitted
            train_gain = float(np.sum(train_cur - per_ep[int(np.argmin(np.abs(fine - u_hat)))]))
            # the wider interval stands where the local one reaches its edge (it cannot see past it)
            lo = lo_l if lo_l > local_u[0] + 1e-9 else min(lo, lo_l)
            hi = hi_l if hi_l < local_u[-1] - 1e-9 else max(hi, hi_l)
            at_edge = (u_hat <= local_u[0] + 1e-9 and local_u[0] > edge_lo) or (
                u_hat >= local_u[-1] - 1e-9 and local_u[-1] < edge_hi)
            if not at_edge:
                # inside the window: narrow it (responses to contact parameters can be sharp)
                step /= 3.0
                shrinks += 1
                moves = 0
        return u_hat, lo, hi, train_gain

    def _polish(self, current: ModelSpec, named: list[str], fits: dict[str, CauseFit]) -> ModelSpec:
        """Refit each earlier named simulated cause on top of the others (one backfitting sweep)."""
        for name in named[:-1]:
            cause = self.library[name]
            if not cause.simulated:
                continue
            par = cause.parameters[0]
            to_u = (lambda v: math.log(v)) if par.log else float
            to_v = (lambda u: float(math.exp(u))) if par.log else float
            u0 = to_u(current_values(cause, current)[0])
            span = (math.log(par.high) - math.log(par.low)) if par.log else par.high - par.low
            train_cur = self.score_train.nll(_select(self.sim.run(current), self.train), current)
            f = fits[name]
            u_hat, lo, hi, _ = self._refine(cause, current, u0, to_u(f.low[0]), to_u(f.high[0]),
                                             span / (3.0 * (self.grid_n - 1)) / 2.0, train_cur, f.failures)
            current = cause.apply(current, (to_v(u_hat),))
            f.values, f.low, f.high = [to_v(u_hat)], [min(to_v(lo), to_v(u_hat))], [max(to_v(hi), to_v(u_hat))]
        return current

    def _fit_noise(self, cause: Cause, current: ModelSpec, heights_train: np.ndarray,
                   current_train: Prediction, tally: FailureTally) -> tuple[tuple, tuple, tuple]:
        u, _ = self._fine(cause)
        tally.candidates += len(u)  # on the current prediction: nothing is simulated, nothing can fail
        per_episode = np.array([self.score_train.nll(current_train, current.replace(noise_b=float(b)), heights_train)
                                for b in u])
        b_hat = max(0.0, _argmin_refined(u, per_episode.sum(axis=1)))
        lo, hi = self._bootstrap_argmin(u, per_episode)
        return (b_hat,), (max(0.0, lo),), (max(0.0, hi),)

    LINEAR = ("depth_calibration", "tilt")  # sensor causes linear in the rendered heights

    def _fit_linear(self, names: list[str], current: ModelSpec,
                    heights_train: np.ndarray) -> dict[str, tuple[tuple, tuple, tuple]]:
        """Weighted least squares, jointly, for the linear sensor causes `names` (depth_calibration:
        scale, offset; tilt: gx, gy), the others held at `current`. Returns name -> (values, low, high)."""
        sc = self.score_train
        meas = self.obs_train.heights
        both = np.isfinite(meas) & np.isfinite(heights_train)
        _, sigma = sc.depth_terms(heights_train, current)
        h = np.where(both, heights_train, 0.0)
        x, y = sc.xy[..., 0], sc.xy[..., 1]
        columns = {"depth_calibration": [h, np.ones_like(h)], "tilt": [x, y]}
        target = meas - h
        if "depth_calibration" not in names:
            target = target - current.depth_scale * h - current.depth_offset_m
        if "tilt" not in names:
            target = target - current.tilt_x * x - current.tilt_y * y
        design = np.stack([c for n in names for c in columns[n]], axis=-1)
        k = design.shape[-1]
        target = np.where(both, target, 0.0)

        def normal_equations(fit: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
            """Every episode's weighted normal equations, A^T W A `[N, K, K]` and A^T W y `[N, K]` (y the
            height residual, m), K = 2 per cause; W = 1 / sigma^2, times each pixel's inlier probability
            at `fit` `[K]` when given."""
            # iteratively reweighted from plain least squares: pixels the mixture deems outliers at
            # the current fit weigh nothing
            if fit is None:
                w = np.where(both, 1.0 / sigma ** 2, 0.0)
            else:
                w = inlier_weight(np.where(both, target - design @ fit, np.nan), sigma) / sigma ** 2
            return (np.einsum("nhw,nhwi,nhwj->nij", w, design, design),
                    np.einsum("nhw,nhwi,nhw->ni", w, design, target))

        def solve(index: np.ndarray) -> np.ndarray:
            """Coefficients `[K]` from the normal equations summed over the episodes `index` `[M]` (repeats
            allowed: a bootstrap draw), two per cause in `names` order (depth_calibration: scale, offset m;
            tilt: gx, gy m/m)."""
            a, b = ata[index].sum(axis=0), atb[index].sum(axis=0)
            return np.linalg.lstsq(a + 1e-12 * np.eye(k), b, rcond=None)[0]

        fit = None
        for _ in range(self.irls_steps):
            ata, atb = normal_equations(fit)
            fit = solve(np.arange(len(meas)))
        boot = np.array([solve(self.rng.integers(0, len(meas), len(meas))) for _ in range(PARAM_BOOT)])
        lo, hi = np.quantile(boot, PARAM_QUANTILES[0], axis=0), np.quantile(boot, PARAM_QUANTILES[1], axis=0)
        return {n: (tuple(map(float, fit[2 * i:2 * i + 2])), tuple(map(float, lo[2 * i:2 * i + 2])),
                    tuple(map(float, hi[2 * i:2 * i + 2]))) for i, n in enumerate(names)}

    # --- the stepwise search ------------------------------------------------------------------
    def run(self) -> GapResult:
        """The stepwise search of the module docstring: named causes, the extended model, every round's
        fits, held-out errors of the baseline and the extension, and the extension's goodness of fit."""
        current = self.base
        named: list[str] = []
        rounds: list[list[CauseFit]] = []
        named_fits: dict[str, CauseFit] = {}
        excesses: list[float] = []  # each round's held-out excess NLL over the noise floor, nats
        full = self.sim.run(current)
        for r in range(self.max_causes + 1):
            remaining = [c for c in self.candidates if c.name not in named]
            if not remaining or len(named) >= self.max_causes:
                break
            cur_train, cur_test = _select(full, self.train), _select(full, self.test)
            h_train = self.score_train.rendered(cur_train)
            h_test = self.score_test.rendered(cur_test)
            nll_train_cur = self.score_train.nll(cur_train, current, h_train)
            nll_test_cur = self.score_test.nll(cur_test, current, h_test)
            excess = float(np.sum(nll_test_cur - self.score_test.noise_floor(current)))
            excesses.append(excess)
            level = self.alpha / len(remaining)
            fits = []
            bar = tqdm(remaining, desc=f"gap round {r + 1}", disable=not self.progress, leave=False)
            for cause in bar:
                confirmed = True
                tally = FailureTally()
                if cause.simulated:
                    values, lo, hi, train_gain, gains, confirmed = self._fit_simulated(
                        cause, current, full, nll_test_cur, level, tally)
                else:
                    ref, ref_train, ref_test = current, nll_train_cur, nll_test_cur
                    if cause.name == "depth_noise":
                        values, lo, hi = self._fit_noise(cause, current, h_train, cur_train, tally)
                    else:
                        # fitted jointly with the other linear sensor causes not yet named, and scored by
                        # its gain on top of them: an unmodelled tilt biases a calibration fitted alone
                        # (and the other way round), which can hide both
                        others = [c.name for c in remaining if c.name in self.LINEAR and c.name != cause.name]
                        joint = self._fit_linear([cause.name] + others, current, h_train)
                        values, lo, hi = joint[cause.name]
                        for o in others:
                            ref = self.library[o].apply(ref, joint[o][0])
                        if others:
                            ref_train = self.score_train.nll(cur_train, ref, h_train)
                            ref_test = self.score_test.nll(cur_test, ref, h_test)
                    spec = cause.apply(ref, values)
                    gains = ref_test - self.score_test.nll(cur_test, spec, h_test)
                    train_gain = float(np.sum(ref_train - self.score_train.nll(cur_train, spec, h_train)))
                fits.append(self._cause_fit(cause, r + 1, values, lo, hi, train_gain, gains, level, confirmed,
                                            tally, excess))
                if not cause.changes_prediction and fits[-1].significant:
                    # a variance-only cause claims i.i.d. noise: a structured residual is something else
                    white = depth_whiteness(self.score_train, h_train, current)
                    if white["structured"]:
                        fits[-1].significant = False
                        fits[-1].refused = (f"the extra depth variance is spatially structured (training residual's "
                                            f"lag-1 correlation {white['lag1_correlation']:.2f}, p = "
                                            f"{white['p_value']:.2g}): not i.i.d. sensor noise")
            # A mean misfit always also looks like extra noise, so a variance-only cause (which changes no
            # prediction) is named only when no cause that changes the prediction is significant.
            best = max((f for f in fits if f.significant and self.library[f.name].changes_prediction),
                       key=lambda f: f.gain, default=None)
            if best is None and current.physics_key != self.base.physics_key:
                # Later rounds screen simulated causes by adding their change on the base model to the
                # current prediction, which misses strong interactions (thickness changes contact, so
                # friction). Before concluding, the most promising simulated cause on train gets a
                # grid of its own on top of the current model.
                sims = [f for f in fits if self.library[f.name].simulated and np.isfinite(f.train_gain)]
                top = max(sims, key=lambda f: f.train_gain, default=None)
                if top is not None and top.train_gain > 0:
                    cause = self.library[top.name]
                    tally = top.failures  # the regrid adds to what the screening met
                    values, lo, hi, train_gain, gains, confirmed = self._fit_simulated(
                        cause, current, full, nll_test_cur, level, tally, regrid=True)
                    again = self._cause_fit(cause, r + 1, values, lo, hi, train_gain, gains, level, confirmed, tally,
                                            excess)
                    fits[fits.index(top)] = again
                    best = again if again.significant else None
            if best is None:
                best = max((f for f in fits if f.significant), key=lambda f: f.gain, default=None)
            rounds.append(fits)
            while best is not None:
                accepted = self._accept(best, current, named, named_fits, full)
                if accepted is not None:
                    current, full = accepted
                    break
                # the model with it failed when simulated: the next significant cause of the round
                best = max((f for f in fits if f.significant), key=lambda f: f.gain, default=None)
            if best is None:
                break
            log.info("round %d: named %s %s (held-out gain %.1f nats/episode)", r + 1, best.name, best.values,
                     best.gain)
        current, dropped, checks = self._backward(current, named, rounds)
        named = [n for n in named if n not in dropped]
        result = GapResult("paired", named, self.base, current, rounds, self.train, self.test, self.alpha,
                           self.depth_sigma, self.kp_sigma)
        result.extras["dropped_in_backward_pass"] = dropped
        result.extras["heldout_excess_over_noise_floor"] = {
            "nats_per_round": excesses, "episodes": int(len(self.test)), "min_share_to_name": MIN_SHARE}
        result.extras["backward_pass"] = checks
        result.extras["simulation"] = {"strain_bound": self.strain_bound,
                                       "baseline_failed_episodes": dict(self.base_failures)}
        result.extras["parameter_interval"] = {"lower_quantile": PARAM_QUANTILES[0],
                                               "upper_quantile": PARAM_QUANTILES[1], "bootstrap_refits": PARAM_BOOT,
                                               "resampled": "training episodes"}
        result.extras["gain_interval"] = {"bootstrap_resamples": self.n_boot, "resampled": "held-out episodes",
                                          "confidence": "1 - 2 alpha / m, m the causes tried in the round"}
        result.errors = {"baseline": self.errors(self.base), "extended": self.errors(current)}
        result.adequacy = self.adequacy(current)
        return result

    def adequacy(self, spec: ModelSpec) -> dict[str, Any]:
        """Goodness of fit of `spec` on the held-out episodes against the measurement noise, with each
        episode's sensitivity from a seeded ensemble around it (`gap.adequacy`)."""
        rng = np.random.default_rng([self.seed, 29])  # a stream of its own: the fit's draws stay as they were
        pred = self.sim_test.run(spec)
        members = [self.sim_test.run(m) for m in ensemble(spec, rng)]
        return assess(self.score_test, spec, pred, members, self.sim_test.episode_ids, self.measured.depth_sigma_m,
                      self.measured.keypoint_sigma_m)

    def _cause_fit(self, cause: Cause, round_: int, values: tuple, lo: tuple, hi: tuple, train_gain: float,
                   gains: np.ndarray, level: float, confirmed: bool, tally: FailureTally,
                   excess: float = float("nan")) -> CauseFit:
        """A round's fit of a cause, its held-out gain interval at `level` (none for a cause not fittable).

        `excess`: the current model's held-out NLL over its noise floor, summed over the held-out
        episodes (nats); the fit's `share` is its summed held-out gain over it."""
        if tally.fittable:
            g_lo, g_hi = bootstrap_mean_interval(gains, level, self.rng, self.n_boot)
        else:
            g_lo = g_hi = float("nan")
        share = float(np.sum(gains)) / excess if excess > 0 and len(gains) else float("nan")
        fit = CauseFit(cause.name, round_, [p.name for p in cause.parameters], [p.unit for p in cause.parameters],
                       list(values), list(lo), list(hi), train_gain, gains, g_lo, g_hi,
                       significant=bool(tally.fittable and confirmed and g_lo > 0), simulated=confirmed,
                       failures=tally, share=share)
        if fit.significant and share < MIN_SHARE:
            fit.significant = False
            fit.refused = (f"explains {100 * share:.1f} % of the current model's held-out excess over the noise "
                           f"floor (at least {100 * MIN_SHARE:.0f} % wanted): a partial stand-in for something "
                           "the library does not hold")
        return fit

    def _accept(self, best: CauseFit, current: ModelSpec, named: list[str], named_fits: dict[str, CauseFit],
                full: Prediction) -> tuple[ModelSpec, Prediction] | None:
        """Name `best` on top of `current` (and refit the earlier named causes): the new model and its
        prediction of every episode, or None, `best` then made insignificant, where the model with it
        fails when simulated. A refit that fails is undone."""
        cause = self.library[best.name]
        trial = cause.apply(current, tuple(best.values))
        if cause.simulated:
            full = self.sim.run(trial)
            label = ", ".join(quantity(p, v, u) for p, v, u in zip(best.parameters, best.values, best.units))
            if best.failures.simulated(full, self.sim.episode_ids, label):
                best.significant = False
                best.failures.note = f"the model with {label} failed when all episodes were simulated: not named"
                log.info("round %d: %s not named (%s)", best.round, best.name, best.failures.note)
                return None
        best.named = True
        named.append(best.name)
        named_fits[best.name] = best
        if len(named) > 1:
            kept = {n: (list(f.values), list(f.low), list(f.high)) for n, f in named_fits.items()}
            polished = self._polish(trial, named, named_fits)
            if polished.physics_key != trial.physics_key:
                pred = self.sim.run(polished)
                if pred.failed.any():
                    log.info("refit of the earlier named causes failed when simulated; kept the fits before it")
                    for n, (v, lo, hi) in kept.items():
                        named_fits[n].values, named_fits[n].low, named_fits[n].high = v, lo, hi
                    return trial, full if cause.simulated else self.sim.run(trial)
                return polished, pred
            trial = polished
        if cause.simulated or len(named) > 1:
            full = self.sim.run(trial)
        return trial, full

    def _backward(self, current: ModelSpec, named: list[str],
                  rounds: list[list[CauseFit]]) -> tuple[ModelSpec, list[str], list[dict[str, Any]]]:
        """Backward elimination: drop a named cause whose removal from the final model costs no
        significant held-out likelihood (a cause named early can be made redundant by later ones).

        Returns the model, the dropped causes and one record per comparison: the cause, the causes in
        the model compared, the held-out NLL without it minus with it (mean, nats/episode, and its
        two-sided bootstrap interval at `level` = alpha / named), and the decision with its reason.
        A cause whose removal makes the simulation fail is kept."""
        dropped: list[str] = []
        checks: list[dict[str, Any]] = []
        if len(named) < 2:
            return current, dropped, checks
        for name in reversed(list(named)):
            cause = self.library[name]
            model = [n for n in named if n not in dropped]
            without = cause.apply(current, current_values(cause, self.base))
            pred_without = self.sim_test.run(without)
            level = self.alpha / len(named)
            record: dict[str, Any] = {"cause": name, "model": model, "level": level}
            failed = {i: why for i, why in zip(self.sim_test.episode_ids, pred_without.failures) if why}
            if failed:
                record.update(dropped=False, reason=f"kept: the model without it failed when simulated on "
                                                    f"held-out episodes {failed}", failed_episodes=failed)
                checks.append(record)
                continue
            nll_with = self.score_test.nll(self.sim_test.run(current), current)
            nll_without = self.score_test.nll(pred_without, without)
            cost = nll_without - nll_with
            lo, hi = bootstrap_mean_interval(cost, level, self.rng, self.n_boot)
            record.update(cost_nats_per_episode=float(np.mean(cost)), cost_interval=[lo, hi], dropped=bool(lo <= 0))
            if lo <= 0:
                dropped.append(name)
                current = without
                for r in rounds:
                    for f in r:
                        if f.name == name and f.named:
                            f.named = False
                record["reason"] = (f"dropped: removing it from the model of {' + '.join(model)} changes the held-out "
                                    f"NLL by {np.mean(cost):+.2f} nats/episode, interval [{lo:.2f}, {hi:.2f}] at "
                                    f"level {level:.3g}: the lower bound is not above 0 (no significant loss)")
                log.info("backward pass: dropped %s (no significant loss without it)", name)
            else:
                record["reason"] = (f"kept: removing it from the model of {' + '.join(model)} costs "
                                    f"{np.mean(cost):+.2f} nats/episode, interval [{lo:.2f}, {hi:.2f}] at level "
                                    f"{level:.3g}: the lower bound is above 0")
            checks.append(record)
        return current, dropped, checks

    def errors(self, spec: ModelSpec) -> dict[str, float]:
        """Held-out errors of a model: NLL per episode, depth rms (m), keypoint and track rms (m), silhouette IoU,
        and how many held-out episodes its simulation failed on (their errors then mean nothing)."""
        pred = self.sim_test.run(spec)
        heights = self.score_test.rendered(pred)
        resid, _ = self.score_test.depth_terms(heights, spec)
        meas = self.obs_test.heights
        pred_s = np.isfinite(heights)
        inter = (np.isfinite(meas) & pred_s).sum(axis=(1, 2)); union = (np.isfinite(meas) | pred_s).sum(axis=(1, 2))
        kp = np.linalg.norm(self.obs_test.keypoints - pred.vertices[:, self.keypoints], axis=-1)
        tr = [np.linalg.norm(m - p, axis=-1).ravel() for m, p in zip(self.obs_test.tracks, pred.tracks) if len(m)]
        tr = np.concatenate(tr) if tr else np.array([np.nan])
        has = self.obs_test.has_image
        return {"nll_per_episode": float(np.mean(self.score_test.nll(pred, spec, heights))),
                "depth_rms_m": float(np.sqrt(np.nanmean(resid[has] ** 2))) if has.any() else float("nan"),
                "silhouette_iou": float(np.mean(inter[has] / np.maximum(union[has], 1))) if has.any() else float("nan"),
                "keypoint_rms_m": float(np.sqrt(np.nanmean(kp ** 2))),
                "track_rms_m": float(np.sqrt(np.nanmean(tr ** 2))),
                "failed_episodes": int(pred.failed.sum())}


def analyse_paired(measured: MeasuredSet, **kwargs: Any) -> GapResult:
    """Run the stepwise paired analysis (`PairedAnalysis` arguments) and return its result."""
    return PairedAnalysis(measured, **kwargs).run()
