"""Percentile bootstrap intervals of a mean, of a paired difference of means and of a difference of
two independent means: the toolkit's one bootstrap of these, seeded.

`confidence` is always the coverage of a two-sided interval: the bounds are the `(1 - confidence) / 2`
and `(1 + confidence) / 2` quantiles of the resampled means (0.95: the 2.5th and 97.5th percentiles).
A one-sided test at level `a` reads the lower bound of the interval at `confidence = 1 - 2 a`; a
+-1 s.d. interval is `confidence = 0.6827`.

`seed` is an int (a fresh stream per call) or a `numpy.random.Generator`, whose stream the call
draws from and moves on (an analysis that shares one stream between its bootstraps and its other
draws). The resampled indices of a sample of n values are one `integers(0, n, size=(n_resamples, n))`
draw; the difference of two samples draws the first sample's indices, then the second's.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

N_RESAMPLES = 2000
CONFIDENCE = 0.95


@dataclass(frozen=True)
class Interval:
    """A mean over the samples that have a value, its percentile bootstrap interval, and n.

    `mean` is None when no sample has a value; `ci_low` / `ci_high` are None when fewer than the
    call's `min_n` have one.
    """

    mean: float | None
    ci_low: float | None
    ci_high: float | None
    n: int

    def to_dict(self) -> dict:
        return asdict(self)


def _finite(values) -> np.ndarray:
    v = np.asarray(values, dtype=np.float64).ravel()
    return v[np.isfinite(v)]


def _check(confidence: float, n_resamples: int, min_n: int) -> None:
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    if n_resamples < 1:
        raise ValueError(f"n_resamples must be >= 1, got {n_resamples}")
    if min_n < 1:
        raise ValueError(f"min_n must be >= 1, got {min_n}")


def _resampled_means(v: np.ndarray, n_resamples: int, rng: np.random.Generator) -> np.ndarray:
    """The means of `n_resamples` resamples (with replacement) of `v`: `[N]` -> `[n_resamples]`."""
    return v[rng.integers(0, v.size, size=(n_resamples, v.size))].mean(axis=1)


def _percentile_interval(boots: np.ndarray, estimate: float, confidence: float) -> tuple[float, float]:
    """The two-sided percentile interval of coverage `confidence` of bootstrap replicates `boots`,
    widened to contain `estimate` (the percentile interval of a mean always does, up to float
    rounding): (low, high)."""
    alpha = (1.0 - confidence) / 2.0
    lo, hi = np.quantile(boots, [alpha, 1.0 - alpha])
    return float(min(lo, estimate)), float(max(hi, estimate))


def bootstrap_mean(values, *, confidence: float = CONFIDENCE, n_resamples: int = N_RESAMPLES,
                   seed: int | np.random.Generator = 0, min_n: int = 1) -> Interval:
    """Returns the mean of the finite `values` with a two-sided percentile bootstrap interval.

    NaN (or inf) marks a sample without a value (e.g. no labelled keypoint seen); it is left out,
    and n counts the rest. Fewer than `min_n` values give no interval (bounds None, nothing drawn);
    with `min_n = 1` one value gives a zero-width interval.

    Shapes: values `[N]` -> Interval.
    """
    _check(confidence, n_resamples, min_n)
    v = _finite(values)
    if v.size == 0:
        return Interval(None, None, None, 0)
    mean = float(v.mean())
    if v.size < min_n:
        return Interval(mean, None, None, int(v.size))
    rng = np.random.default_rng(seed)
    lo, hi = _percentile_interval(_resampled_means(v, n_resamples, rng), mean, confidence)
    return Interval(mean, lo, hi, int(v.size))


def bootstrap_paired_difference(a, b, *, confidence: float = CONFIDENCE, n_resamples: int = N_RESAMPLES,
                                seed: int | np.random.Generator = 0, min_n: int = 1) -> Interval:
    """Returns mean(a - b) over the samples where both have a value, with a paired bootstrap interval
    (the pairs resampled together: `bootstrap_mean` of the differences).

    Shapes: a, b `[N]` (the same samples in the same order) -> Interval.
    """
    a = np.asarray(a, dtype=np.float64).ravel()
    b = np.asarray(b, dtype=np.float64).ravel()
    if a.shape != b.shape:
        raise ValueError(f"paired values need equal lengths, got {a.size} and {b.size}")
    return bootstrap_mean(a - b, confidence=confidence, n_resamples=n_resamples, seed=seed, min_n=min_n)


def bootstrap_difference(a, b, *, confidence: float = CONFIDENCE, n_resamples: int = N_RESAMPLES,
                         seed: int | np.random.Generator = 0, min_n: int = 1) -> Interval:
    """Returns mean(a) - mean(b) of two independent samples (their finite values) with a percentile
    bootstrap interval, each sample resampled on its own; n counts the values of both.

    No value in either sample gives mean None; fewer than `min_n` values in either gives no interval.

    Shapes: a `[N_a]`, b `[N_b]` -> Interval.
    """
    _check(confidence, n_resamples, min_n)
    a, b = _finite(a), _finite(b)
    n = int(a.size + b.size)
    if a.size == 0 or b.size == 0:
        return Interval(None, None, None, n)
    diff = float(a.mean() - b.mean())
    if min(a.size, b.size) < min_n:
        return Interval(diff, None, None, n)
    rng = np.random.default_rng(seed)
    boots = _resampled_means(a, n_resamples, rng) - _resampled_means(b, n_resamples, rng)
    lo, hi = _percentile_interval(boots, diff, confidence)
    return Interval(diff, lo, hi, n)
