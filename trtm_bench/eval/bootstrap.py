"""Percentile bootstrap intervals of a mean (and of a paired difference of means), seeded."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

N_RESAMPLES = 2000
CONFIDENCE = 0.95


@dataclass(frozen=True)
class Interval:
    """A mean over the samples that have a value, its percentile bootstrap interval, and n.

    Fields are None when no sample has a value.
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


def bootstrap_mean(values, n_resamples: int = N_RESAMPLES, confidence: float = CONFIDENCE,
                   seed: int = 0) -> Interval:
    """Returns the mean of the finite `values` with a percentile bootstrap interval.

    NaN marks a sample without a value (e.g. no labelled keypoint seen); it is left out, and n
    counts the rest. One value gives a zero-width interval.

    Shapes: values `[N]` -> Interval.
    """
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    if n_resamples < 1:
        raise ValueError(f"n_resamples must be >= 1, got {n_resamples}")
    v = _finite(values)
    if v.size == 0:
        return Interval(None, None, None, 0)
    rng = np.random.default_rng(seed)
    means = v[rng.integers(0, v.size, size=(n_resamples, v.size))].mean(axis=1)
    alpha = (1.0 - confidence) / 2.0
    lo, hi = np.quantile(means, [alpha, 1.0 - alpha])
    mean = float(v.mean())
    # the percentile interval of a mean always brackets it up to float rounding; make it exact
    return Interval(mean, float(min(lo, mean)), float(max(hi, mean)), int(v.size))


def bootstrap_paired_difference(a, b, n_resamples: int = N_RESAMPLES, confidence: float = CONFIDENCE,
                                seed: int = 0) -> Interval:
    """Returns mean(a - b) over the samples where both have a value, with a paired bootstrap interval.

    Shapes: a, b `[N]` (the same samples in the same order) -> Interval.
    """
    a = np.asarray(a, dtype=np.float64).ravel()
    b = np.asarray(b, dtype=np.float64).ravel()
    if a.shape != b.shape:
        raise ValueError(f"paired values need equal lengths, got {a.size} and {b.size}")
    return bootstrap_mean(a - b, n_resamples, confidence, seed)
