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
   Parameter intervals: a bootstrap over training episodes (refitting on resampled episodes).
3. Simulate the fitted extension for real on the held-out episodes and score it: the gain of
   each episode is its NLL under the current model minus under the extension (nats). The gain's
   interval is a percentile bootstrap over held-out episodes at level alpha / m (Bonferroni over
   the m causes tried in the round, one-sided): a cause is significant when the lower bound is
   above zero.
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
from trtm_bench.gap.causes import Cause, current_values, make_causes
from trtm_bench.gap.forward import (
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


@dataclass
class CauseFit:
    """One cause fitted in one round.

    Shapes: values, low, high `[P]` (one per parameter); gains `[N_test]` nats.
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

    @property
    def gain(self) -> float:
        return float(np.mean(self.gains))

    def to_dict(self) -> dict[str, Any]:
        return {"cause": self.name, "round": self.round,
                "parameters": {p: {"value": v, "low": lo, "high": hi, "unit": u}
                               for p, u, v, lo, hi in zip(self.parameters, self.units, self.values, self.low, self.high)},
                "train_gain_nats": self.train_gain, "heldout_gain_nats_per_episode": self.gain,
                "heldout_gain_interval": [self.gain_low, self.gain_high], "significant": self.significant,
                "named": self.named, "heldout_gain_from": "simulation" if self.simulated else "screening surrogate"}


@dataclass
class GapResult:
    """What the analysis found: named causes, the extended model, and errors before and after."""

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

    def fits(self, name: str) -> list[CauseFit]:
        return [f for r in self.rounds for f in r if f.name == name]

    def named_fit(self, name: str) -> CauseFit:
        return next(f for r in self.rounds for f in r if f.name == name and f.named)


def bootstrap_mean_interval(values: np.ndarray, level: float, rng: np.random.Generator,
                            n_boot: int = 2000) -> tuple[float, float]:
    """Two-sided percentile bootstrap interval of the mean at confidence 1 - 2 level: (low, high)."""
    values = np.asarray(values, dtype=np.float64)
    idx = rng.integers(0, len(values), size=(n_boot, len(values)))
    means = values[idx].mean(axis=1)
    return float(np.quantile(means, level)), float(np.quantile(means, 1 - level))


def split_episodes(measured: MeasuredSet, seed: int = 0, test_fraction: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    """Train and test episode indices: the table's split column, else a seeded draw."""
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


def _interp_prediction(nodes_u: np.ndarray, preds: list[Prediction], u: float) -> Prediction:
    """Prediction at u, linear between the two grid nodes around it."""
    k = int(np.clip(np.searchsorted(nodes_u, u) - 1, 0, len(nodes_u) - 2))
    w = float(np.clip((u - nodes_u[k]) / (nodes_u[k + 1] - nodes_u[k]), 0.0, 1.0))
    a, b = preds[k], preds[k + 1]
    return Prediction((1 - w) * a.vertices + w * b.vertices,
                      [(1 - w) * ta + w * tb for ta, tb in zip(a.tracks, b.tracks)])


def _add(current: Prediction, delta_from: Prediction, delta_to: Prediction) -> Prediction:
    return Prediction(current.vertices + delta_to.vertices - delta_from.vertices,
                      [c + t - f for c, f, t in zip(current.tracks, delta_from.tracks, delta_to.tracks)])


def _select(pred: Prediction, index: np.ndarray) -> Prediction:
    return Prediction(pred.vertices[index], [pred.tracks[i] for i in index])


def _argmin_refined(u: np.ndarray, loss: np.ndarray) -> float:
    """Minimiser of a sampled 1-D loss with a parabola through the best sample and its neighbours."""
    k = int(np.argmin(loss))
    if 0 < k < len(u) - 1:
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
                 device: str = "cpu", progress: bool = True, refine_steps: int = 4, regrid_n: int = 5) -> None:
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
        self.progress = progress
        self.refine_steps = int(refine_steps)
        self.regrid_n = int(regrid_n)
        self.irls_steps = 6
        self.shrink_steps = 2
        self.train, self.test = split_episodes(measured, seed)
        self.sim = EpisodeSimulator(measured.template, measured.episodes, measured.frame_dt, device, cache)
        self.sim_test = self.sim.subset(self.test)
        self.obs_train, self.obs_test = Observed.of(measured, self.train), Observed.of(measured, self.test)
        self.keypoints = measured.template.keypoints
        base_pred = self.sim.run(self.base)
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

    def _bootstrap_argmin(self, u: np.ndarray, per_episode: np.ndarray, n: int = 200) -> tuple[float, float]:
        """Interval (16th-84th percentile, i.e. +-1 sigma) of the minimiser over resampled episodes."""
        idx = self.rng.integers(0, per_episode.shape[1], size=(n, per_episode.shape[1]))
        fits = [_argmin_refined(u, per_episode[:, i].sum(axis=1)) for i in idx]
        return float(np.quantile(fits, 0.16)), float(np.quantile(fits, 0.84))

    def _surrogate(self, nodes_u: np.ndarray, preds: list[Prediction], offset: tuple[Prediction, Prediction] | None,
                   index: np.ndarray, u: float) -> Prediction:
        """Interpolated prediction of some episodes at u (plus the current model's departure from base)."""
        at = _interp_prediction(nodes_u, [_select(p, index) for p in preds], u)
        if offset is None:
            return at
        return _add(_select(offset[1], index), _select(offset[0], index), at)

    def _fit_on_nodes(self, cause: Cause, current: ModelSpec, nodes_u: np.ndarray, preds: list[Prediction],
                      offset, u_fine: np.ndarray) -> tuple[float, float, float, np.ndarray]:
        """Train fit over `u_fine` on a surrogate: (u_hat, u_lo, u_hi, per-episode train NLL `[fine, N]`)."""
        rows = [self.score_train.nll(self._surrogate(nodes_u, preds, offset, self.train, u), current)
                for u in u_fine]
        per_episode = np.array(rows)
        u_hat = _argmin_refined(u_fine, per_episode.sum(axis=1))
        lo, hi = self._bootstrap_argmin(u_fine, per_episode)
        return u_hat, lo, hi, per_episode

    def _fit_simulated(self, cause: Cause, current: ModelSpec, full: Prediction, nll_test_cur: np.ndarray,
                       level: float, regrid: bool = False) -> tuple[tuple, tuple, tuple, float, np.ndarray, bool]:
        """Fit a physics/gripper cause; returns values, low, high, train gain, held-out gains, simulated?

        Screen on the shared coarse grid (interpolated, no new simulation); a cause whose screened
        held-out gain is significant is refined on three simulations around its fit on top of the
        current model and confirmed by simulating the refined value (the gains it reports then).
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
        u_fine, _ = self._fine(cause)
        here_u = to_u(current_values(cause, current)[0])
        # the current model's own value is a candidate, so a fit never loses on train by construction
        u_fine = np.unique(np.concatenate([u_fine, [here_u]]))
        u_hat, lo, hi, per_ep = self._fit_on_nodes(cause, current, nodes_u, preds, offset, u_fine)
        train_cur = self.score_train.nll(_select(full, self.train), current)
        spec = cause.apply(current, (to_v(u_hat),))
        screened = self.score_test.nll(self._surrogate(nodes_u, preds, offset, self.test, u_hat), spec)
        gains = nll_test_cur - screened
        train_gain = float(np.sum(train_cur - per_ep[int(np.argmin(np.abs(u_fine - u_hat)))]))
        if bootstrap_mean_interval(gains, level, self.rng, self.n_boot)[0] <= 0:
            return (to_v(u_hat),), (to_v(lo),), (to_v(hi),), train_gain, gains, False
        u_hat, lo, hi, gain = self._refine(cause, current, u_hat, lo, hi, (nodes_u[1] - nodes_u[0]) / 3.0, train_cur)
        if gain is not None:
            train_gain = gain
        spec = cause.apply(current, (to_v(u_hat),))
        gains = nll_test_cur - self.score_test.nll(self.sim_test.run(spec), spec)
        return (to_v(u_hat),), (to_v(lo),), (to_v(hi),), train_gain, gains, True

    def _refine(self, cause: Cause, current: ModelSpec, u_hat: float, lo: float, hi: float, step: float,
                train_cur: np.ndarray) -> tuple[float, float, float, float | None]:
        """Refine a fit on three simulations on top of `current` around it, the window moving with
        the fit until the fit lies inside it: (u_hat, lo, hi, train gain)."""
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
            fine = np.linspace(local_u[0], local_u[-1], 13)
            u_hat, lo_l, hi_l, per_ep = self._fit_on_nodes(cause, current, local_u, local, None, fine)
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
                                             span / (3.0 * (self.grid_n - 1)) / 2.0, train_cur)
            current = cause.apply(current, (to_v(u_hat),))
            f.values, f.low, f.high = [to_v(u_hat)], [min(to_v(lo), to_v(u_hat))], [max(to_v(hi), to_v(u_hat))]
        return current

    def _fit_noise(self, cause: Cause, current: ModelSpec, heights_train: np.ndarray,
                   current_train: Prediction) -> tuple[tuple, tuple, tuple]:
        u, _ = self._fine(cause)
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
            # iteratively reweighted from plain least squares: pixels the mixture deems outliers at
            # the current fit weigh nothing
            if fit is None:
                w = np.where(both, 1.0 / sigma ** 2, 0.0)
            else:
                w = inlier_weight(np.where(both, target - design @ fit, np.nan), sigma) / sigma ** 2
            return (np.einsum("nhw,nhwi,nhwj->nij", w, design, design),
                    np.einsum("nhw,nhwi,nhw->ni", w, design, target))

        def solve(index: np.ndarray) -> np.ndarray:
            a, b = ata[index].sum(axis=0), atb[index].sum(axis=0)
            return np.linalg.lstsq(a + 1e-12 * np.eye(k), b, rcond=None)[0]

        fit = None
        for _ in range(self.irls_steps):
            ata, atb = normal_equations(fit)
            fit = solve(np.arange(len(meas)))
        boot = np.array([solve(self.rng.integers(0, len(meas), len(meas))) for _ in range(200)])
        lo, hi = np.quantile(boot, 0.16, axis=0), np.quantile(boot, 0.84, axis=0)
        return {n: (tuple(map(float, fit[2 * i:2 * i + 2])), tuple(map(float, lo[2 * i:2 * i + 2])),
                    tuple(map(float, hi[2 * i:2 * i + 2]))) for i, n in enumerate(names)}

    # --- the stepwise search ------------------------------------------------------------------
    def run(self) -> GapResult:
        current = self.base
        named: list[str] = []
        rounds: list[list[CauseFit]] = []
        named_fits: dict[str, CauseFit] = {}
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
            level = self.alpha / len(remaining)
            fits = []
            bar = tqdm(remaining, desc=f"gap round {r + 1}", disable=not self.progress, leave=False)
            for cause in bar:
                confirmed = True
                if cause.simulated:
                    values, lo, hi, train_gain, gains, confirmed = self._fit_simulated(
                        cause, current, full, nll_test_cur, level)
                else:
                    ref, ref_train, ref_test = current, nll_train_cur, nll_test_cur
                    if cause.name == "depth_noise":
                        values, lo, hi = self._fit_noise(cause, current, h_train, cur_train)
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
                g_lo, g_hi = bootstrap_mean_interval(gains, level, self.rng, self.n_boot)
                fits.append(CauseFit(cause.name, r + 1, [p.name for p in cause.parameters],
                                     [p.unit for p in cause.parameters], list(values), list(lo), list(hi),
                                     train_gain, gains, g_lo, g_hi, significant=confirmed and g_lo > 0,
                                     simulated=confirmed))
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
                    values, lo, hi, train_gain, gains, confirmed = self._fit_simulated(
                        cause, current, full, nll_test_cur, level, regrid=True)
                    g_lo, g_hi = bootstrap_mean_interval(gains, level, self.rng, self.n_boot)
                    again = CauseFit(cause.name, r + 1, top.parameters, top.units, list(values), list(lo), list(hi),
                                     train_gain, gains, g_lo, g_hi, significant=confirmed and g_lo > 0,
                                     simulated=confirmed)
                    fits[fits.index(top)] = again
                    best = again if again.significant else None
            if best is None:
                best = max((f for f in fits if f.significant), key=lambda f: f.gain, default=None)
            rounds.append(fits)
            if best is None:
                break
            best.named = True
            named.append(best.name)
            current = self.library[best.name].apply(current, tuple(best.values))
            named_fits[best.name] = best
            if len(named) > 1:
                current = self._polish(current, named, named_fits)
            if self.library[best.name].simulated or len(named) > 1:
                full = self.sim.run(current)
            log.info("round %d: named %s %s (held-out gain %.1f nats/episode)", r + 1, best.name, best.values,
                     best.gain)
        current, dropped = self._backward(current, named, rounds)
        named = [n for n in named if n not in dropped]
        result = GapResult("paired", named, self.base, current, rounds, self.train, self.test, self.alpha,
                           self.depth_sigma, self.kp_sigma)
        result.extras["dropped_in_backward_pass"] = dropped
        result.errors = {"baseline": self.errors(self.base), "extended": self.errors(current)}
        return result

    def _backward(self, current: ModelSpec, named: list[str], rounds: list[list[CauseFit]]) -> tuple[ModelSpec, list[str]]:
        """Backward elimination: drop a named cause whose removal from the final model costs no
        significant held-out likelihood (a cause named early can be made redundant by later ones)."""
        dropped: list[str] = []
        if len(named) < 2:
            return current, dropped
        for name in reversed(list(named)):
            cause = self.library[name]
            without = cause.apply(current, current_values(cause, self.base))
            nll_with = self.score_test.nll(self.sim_test.run(current), current)
            nll_without = self.score_test.nll(self.sim_test.run(without), without)
            lo, _ = bootstrap_mean_interval(nll_without - nll_with, self.alpha / len(named), self.rng, self.n_boot)
            if lo <= 0:
                dropped.append(name)
                current = without
                for r in rounds:
                    for f in r:
                        if f.name == name and f.named:
                            f.named = False
                log.info("backward pass: dropped %s (no significant loss without it)", name)
        return current, dropped

    def errors(self, spec: ModelSpec) -> dict[str, float]:
        """Held-out errors of a model: NLL per episode, depth rms (m), keypoint and track rms (m), silhouette IoU."""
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
                "track_rms_m": float(np.sqrt(np.nanmean(tr ** 2)))}


def analyse_paired(measured: MeasuredSet, **kwargs: Any) -> GapResult:
    """Run the stepwise paired analysis (`PairedAnalysis` arguments) and return its result."""
    return PairedAnalysis(measured, **kwargs).run()
