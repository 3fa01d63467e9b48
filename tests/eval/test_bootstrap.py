"""The one bootstrap of means (`eval.bootstrap`) and its callers: every interval is the percentile
interval of the seeded resamples, computed here by hand, and `confidence` is a two-sided coverage."""

from __future__ import annotations

import numpy as np
import pytest

from trtm_bench.eval.bootstrap import bootstrap_difference, bootstrap_mean, bootstrap_paired_difference


def _means(v: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    return v[rng.integers(0, v.size, size=(n, v.size))].mean(axis=1)


def _tails(confidence: float) -> list[float]:
    alpha = (1.0 - confidence) / 2.0
    return [alpha, 1.0 - alpha]


VALUES = np.random.default_rng(11).lognormal(0.0, 1.0, 37)


def test_bootstrap_mean_is_the_percentile_interval_of_its_seeded_resamples():
    for confidence, n in ((0.95, 2000), (0.6827, 500), (0.9, 1)):
        iv = bootstrap_mean(VALUES, confidence=confidence, n_resamples=n, seed=7)
        lo, hi = np.quantile(_means(VALUES, n, np.random.default_rng(7)), _tails(confidence))
        assert (iv.mean, iv.n) == (float(VALUES.mean()), 37)
        assert (iv.ci_low, iv.ci_high) == (min(lo, iv.mean), max(hi, iv.mean))
    wide, narrow = (bootstrap_mean(VALUES, confidence=c, seed=1) for c in (0.99, 0.5))
    assert wide.ci_low < narrow.ci_low < narrow.mean < narrow.ci_high < wide.ci_high
    with pytest.raises(ValueError, match="confidence"):
        bootstrap_mean(VALUES, confidence=95)


def test_a_generator_seed_draws_from_its_stream_and_moves_it_on():
    shared, mine = np.random.default_rng(3), np.random.default_rng(3)
    first = bootstrap_mean(VALUES, n_resamples=300, seed=shared)
    second = bootstrap_mean(VALUES, n_resamples=300, seed=shared)
    for iv in (first, second):
        lo, hi = np.quantile(_means(VALUES, 300, mine), _tails(0.95))
        assert (iv.ci_low, iv.ci_high) == (lo, hi)
    assert first != second and shared.integers(1 << 30) == mine.integers(1 << 30)


def test_missing_values_and_too_few_for_an_interval():
    assert bootstrap_mean([np.nan, 2.0, np.inf, 4.0], seed=2) == bootstrap_mean([2.0, 4.0], seed=2)
    assert bootstrap_mean([np.nan]).to_dict() == {"mean": None, "ci_low": None, "ci_high": None, "n": 0}
    assert bootstrap_mean([5.0]).to_dict() == {"mean": 5.0, "ci_low": 5.0, "ci_high": 5.0, "n": 1}
    assert bootstrap_mean([5.0], min_n=2).to_dict() == {"mean": 5.0, "ci_low": None, "ci_high": None, "n": 1}
    rng = np.random.default_rng(0)
    bootstrap_mean([5.0, np.nan], min_n=2, seed=rng)            # no interval: nothing drawn
    assert rng.integers(1 << 30) == np.random.default_rng(0).integers(1 << 30)


def test_paired_difference_resamples_the_pairs_together():
    b = VALUES + np.random.default_rng(4).normal(0.0, 0.2, VALUES.size)
    b[5] = np.nan
    iv = bootstrap_paired_difference(VALUES, b, n_resamples=400, seed=9)
    d = (VALUES - b)[np.isfinite(b)]
    lo, hi = np.quantile(_means(d, 400, np.random.default_rng(9)), _tails(0.95))
    assert (iv.mean, iv.ci_low, iv.ci_high, iv.n) == (float(d.mean()), lo, hi, 36)
    with pytest.raises(ValueError, match="equal lengths"):
        bootstrap_paired_difference([1.0, 2.0], [1.0])


def test_two_sample_difference_resamples_each_sample_on_its_own():
    a, b = VALUES, np.random.default_rng(5).normal(1.0, 1.0, 20)
    iv = bootstrap_difference(a, b, confidence=0.9, n_resamples=600, seed=12)
    rng = np.random.default_rng(12)
    boots = _means(a, 600, rng) - _means(b, 600, rng)           # the first sample's indices, then the second's
    lo, hi = np.quantile(boots, _tails(0.9))
    assert (iv.mean, iv.ci_low, iv.ci_high, iv.n) == (float(a.mean() - b.mean()), lo, hi, 57)
    assert bootstrap_difference(a, [np.nan]).mean is None
    assert bootstrap_difference(a, [1.0], min_n=2).ci_low is None


def test_the_gap_fit_reads_its_level_as_each_tail():
    from trtm_bench.gap.fit import bootstrap_mean_interval

    for level in (0.05, 0.05 / 3, 0.05 / 7):
        rng, mine = np.random.default_rng(21), np.random.default_rng(21)
        got = bootstrap_mean_interval(VALUES, level, rng, 800)
        want = np.quantile(_means(VALUES, 800, mine), [level, 1.0 - level])
        # confidence = 1 - 2 level and back moves the quantile's position by under 1e-16: the interval by far less
        np.testing.assert_allclose(got, want, rtol=1e-13)
        assert rng.integers(1 << 30) == mine.integers(1 << 30)   # the analysis' stream goes on alike
    rng = np.random.default_rng(0)
    assert np.isnan(bootstrap_mean_interval(np.r_[VALUES, np.nan], 0.05, rng)).all()   # undefined: no interval
    assert rng.integers(1 << 30) == np.random.default_rng(0).integers(1 << 30)


def test_the_statistics_comparison_reads_its_level_as_both_tails():
    from trtm_bench.gap.statistics import STATISTICS, compare

    gen = np.random.default_rng(8)
    measured, simulated = gen.normal(0.0, 1.0, (12, len(STATISTICS))), gen.normal(0.5, 1.0, (15, len(STATISTICS)))
    got = compare(measured, simulated, np.random.default_rng(2), n_boot=300, n_perm=50, level=0.1)
    rng = np.random.default_rng(2)
    for j, c in enumerate(got):
        a, b = measured[:, j], simulated[:, j]
        boots = _means(a, 300, rng) - _means(b, 300, rng)
        np.testing.assert_allclose([c.low, c.high], np.quantile(boots, [0.05, 0.95]), rtol=1e-13)
        assert c.difference == float(a.mean() - b.mean())
        [rng.permutation(np.r_[a, b]) for _ in range(50)]       # the permutations share the stream


def test_the_downstream_gain_and_the_calibration_difference_are_the_shared_intervals():
    from trtm_bench.gap.calibration import STATISTICS, compare_statistics
    from trtm_bench.gap.downstream import paired_gain

    after = VALUES - 0.3 + np.random.default_rng(6).normal(0.0, 0.1, VALUES.size)
    g = paired_gain(VALUES, after, n_resamples=500, seed=4)
    iv = bootstrap_paired_difference(VALUES, after, n_resamples=500, seed=4)
    assert (g["mean"], g["ci_low"], g["ci_high"], g["n"]) == (iv.mean, iv.ci_low, iv.ci_high, iv.n)
    assert g["significant"] and np.isnan(paired_gain([1.0], [0.0])["ci_low"])

    gen = np.random.default_rng(9)
    sim, target = gen.normal(0.0, 1.0, (10, len(STATISTICS))), gen.normal(0.2, 1.0, (14, len(STATISTICS)))
    for j, c in enumerate(compare_statistics(sim, target, n_boot=300, seed=5)):
        d = bootstrap_difference(sim[:, j], target[:, j], n_resamples=300, seed=5 + 3 * j)
        assert (c.difference, c.difference_low, c.difference_high) == (d.mean, d.ci_low, d.ci_high)
        assert c.simulated == bootstrap_mean(sim[:, j], n_resamples=300, seed=5 + 3 * j + 1)
