"""Failed simulations in the gap analysis: a candidate resting on one is never fitted, and is counted.

The world: the rig's four fold episodes with a hidden 20 mm thickness (the top of the thickness
grid), analysed with a strain bound of 0.04. Measured once (stated here, asserted below): with
the rig's protocol, thickness 0.02 m strains folds 05-07 by 0.047-0.094 by frame 168, while every
other grid value stays below 0.022 on every episode; without the exclusion the fit (at the
settings below) named thickness = 0.0184 m, whose simulation strains fold04 and fold07 by 0.043
and 0.058.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math

import numpy as np
import pytest

from trtm_bench.bench import gap as rig
from trtm_bench.cloth.params import ClothParams
from trtm_bench.gap.extend import write_extension
from trtm_bench.gap.fit import (
    CauseFit,
    FailureTally,
    PairedAnalysis,
    _argmin_refined,
    _interp_prediction,
    _rests_on_failure,
    quantity,
)
from trtm_bench.gap.forward import EpisodeSimulator, ModelSpec, Prediction, failure_reason
from trtm_bench.gap.measured import load_measured
from trtm_bench.gap.report import write_paired_report

BOUND = 0.04
FAILING_THICKNESS_M = 0.02
FAST = dict(causes=["thickness"], progress=False, n_boot=200, max_causes=1, grid_n=5, fine_n=13, refine_steps=2)


@pytest.fixture(scope="module")
def folds(tmp_path_factory):
    """A measured folder of the rig's fold episodes (2 train, 2 held out) with a 20 mm cloth."""
    folder = tmp_path_factory.mktemp("thick_folds")
    rig.write_world(folder, {"thickness": {"thickness": FAILING_THICKNESS_M}}, seed=5)
    rows = list(csv.DictReader((folder / "episodes.csv").open()))
    with (folder / "episodes.csv").open("w", newline="") as fh:
        writer = csv.DictWriter(fh, list(rows[0]))
        writer.writeheader()
        writer.writerows(r for r in rows if r["episode_id"].startswith("fold"))
    return load_measured(folder)


@pytest.fixture(scope="module")
def analysed(folds):
    analysis = PairedAnalysis(folds, strain_bound=BOUND, **FAST)
    return analysis, analysis.run()


# --- the forward model reports failures ---------------------------------------------------------
def test_forward_model_reports_which_episodes_failed_and_why(folds):
    sim = EpisodeSimulator(folds.template, folds.episodes, folds.frame_dt, strain_bound=BOUND)
    thick = sim.run(ModelSpec(params=ClothParams(thickness=FAILING_THICKNESS_M)))
    sound = sim.run(ModelSpec())
    assert not sound.failed.any(), sound.failures
    assert thick.failed.sum() >= 2, thick.failures
    assert all(f.startswith("strain ") and f"> {BOUND:g}" in f for f in thick.failures if f)
    assert np.isfinite(thick.vertices).all()  # a failed episode keeps its last sound state
    # the strain bound is part of the cache key: a looser bound does not inherit the failures
    loose = EpisodeSimulator(folds.template, folds.episodes, folds.frame_dt, cache=sim.cache, strain_bound=0.25)
    assert not loose.run(ModelSpec(params=ClothParams(thickness=FAILING_THICKNESS_M))).failed.any()


def test_failure_reason_names_status_non_finite_and_strain():
    x = np.zeros((4, 3))
    assert failure_reason(0, x, 0.01, 0.25) == ""
    assert failure_reason(2, x, 0.01, 0.25) == "exploded"
    assert failure_reason(1, x, 0.01, 0.25) == "non-finite"
    assert failure_reason(0, np.full((4, 3), np.nan), 0.01, 0.25) == "non-finite"
    assert failure_reason(0, x, 0.3, 0.25) == "strain 0.3 > 0.25"


# --- the fit excludes them ------------------------------------------------------------------------
def test_excluded_candidates_are_never_the_minimiser():
    u = np.linspace(0.0, 1.0, 7)
    loss = (u - 1.0) ** 2  # best at the last sample ...
    loss[5:] = np.inf  # ... which, like its neighbour, rests on a failed simulation
    assert _argmin_refined(u, loss) == pytest.approx(u[4])
    assert math.isnan(_argmin_refined(u, np.full(7, np.inf)))
    nodes = np.array([0.0, 0.5, 1.0])
    failed = np.array([False, False, True])
    assert not _rests_on_failure(nodes, failed, 0.5)  # exactly on a sound node
    assert _rests_on_failure(nodes, failed, 0.5 + 1e-6) and _rests_on_failure(nodes, failed, 1.0)
    a = Prediction(np.zeros((2, 3, 3)), [np.zeros((0, 9, 3))] * 2)
    b = Prediction(np.ones((2, 3, 3)), [np.zeros((0, 9, 3))] * 2, ["", "exploded by frame 24"])
    assert _interp_prediction(np.array([0.0, 1.0]), [a, b], 0.0).failures == ["", ""]
    assert _interp_prediction(np.array([0.0, 1.0]), [a, b], 0.25).failures == ["", "exploded by frame 24"]


def test_a_failing_candidate_is_never_fitted_and_is_counted(folds, analysed):
    analysis, result = analysed
    fit = result.rounds[0][0]
    assert fit.name == "thickness" and fit.fittable
    assert fit.values[0] < FAILING_THICKNESS_M * 0.95, fit.values
    t = fit.failures
    assert t.failed_simulations >= 1 and 0 < t.excluded < t.candidates
    failed_there = {e: why for e, why in t.episodes.items() if why.startswith(quantity("thickness", 0.02, "m"))}
    assert len(failed_there) >= 2, t.episodes
    # the model the analysis ends with simulates every episode soundly under the same bound
    check = EpisodeSimulator(folds.template, folds.episodes, folds.frame_dt, strain_bound=BOUND)
    assert not check.run(result.extended).failed.any()
    assert result.errors["extended"]["failed_episodes"] == 0
    assert result.extras["simulation"] == {"strain_bound": BOUND, "baseline_failed_episodes": {}}


def test_a_cause_whose_every_candidate_fails_is_not_fittable(folds):
    result = PairedAnalysis(folds, strain_bound=1e-6, **FAST).run()
    fit = result.rounds[0][0]
    assert result.extras["simulation"]["baseline_failed_episodes"], "precondition: everything fails at 1e-6"
    assert not fit.fittable and not fit.significant and result.named == []
    assert fit.failures.excluded == fit.failures.candidates > 0
    assert fit.failures.failed_simulations == fit.failures.simulations == 5
    assert all(math.isnan(v) for v in fit.values) and len(fit.gains) == 0
    assert fit.to_dict()["parameters"]["thickness"]["value"] is None and fit.to_dict()["fittable"] is False


# --- the report -----------------------------------------------------------------------------------
def test_report_counts_failures_labels_intervals_and_prints_units(tmp_path, analysed):
    analysis, result = analysed
    paths = write_extension(tmp_path, result.extended, result.named, result.depth_sigma_m)
    data = write_paired_report(tmp_path, analysis, result, "folds", paths)
    on_disk = json.loads((tmp_path / "gap.json").read_text())
    assert on_disk["simulation_failures"]["thickness"]["failed_simulations"] >= 1
    assert set(on_disk["simulation_failures"]["thickness"]["failed_episodes"]) >= {"fold05", "fold07"}
    assert on_disk["rounds"][0][0]["simulation_failures"]["candidates_excluded"] >= 1
    assert on_disk["parameter_interval"]["bootstrap_refits"] == 200
    assert data["simulation"]["strain_bound"] == BOUND
    md = (tmp_path / "gap.md").read_text()
    assert "## Failed simulations" in md and "simulations failed, on episodes" in md and "fold05" in md
    assert "over 200 bootstrap fits" in md and "±1 s.d." in md
    assert "thickness = 0.02 m" in md


def test_dimensionless_values_print_without_a_unit():
    assert quantity("friction", 1.2, "1") == "friction = 1.2"
    assert quantity("thickness", 0.005, "m") == "thickness = 0.005 m"


def test_backward_pass_says_why_a_cause_was_dropped(tmp_path, analysed):
    """Named thickness plus a depth calibration of zero (no change): the backward pass drops the
    calibration, and the report says which comparison did it, with its numbers."""
    analysis, result = analysed
    named = ["thickness", "depth_calibration"]
    zero_gain = np.zeros(len(result.test))
    calibration = CauseFit("depth_calibration", 2, ["depth_scale", "depth_offset"], ["1", "m"], [0.0, 0.0],
                           [0.0, 0.0], [0.0, 0.0], 1.0, zero_gain + 0.5, 0.1, 0.9, significant=True, named=True,
                           failures=FailureTally())
    rounds = [list(result.rounds[0]), [calibration]]
    current, dropped, checks = analysis._backward(result.extended, named, rounds)
    assert dropped == ["depth_calibration"] and not calibration.named
    first = checks[0]
    assert first["cause"] == "depth_calibration" and first["dropped"] and first["model"] == named
    assert first["cost_nats_per_episode"] == 0.0 and first["cost_interval"] == [0.0, 0.0]
    assert "+0.00 nats/episode" in first["reason"] and "thickness + depth_calibration" in first["reason"]
    assert checks[1]["cause"] == "thickness" and not checks[1]["dropped"] and checks[1]["cost_interval"][0] > 0
    extras = {**result.extras, "backward_pass": checks, "dropped_in_backward_pass": dropped}
    reported = dataclasses.replace(result, named=["thickness"], extended=current, rounds=rounds, extras=extras)
    paths = write_extension(tmp_path, current, reported.named, result.depth_sigma_m)
    data = write_paired_report(tmp_path, analysis, reported, "folds", paths)
    md = (tmp_path / "gap.md").read_text()
    assert "## Backward pass" in md
    assert "**depth_calibration** was significant in round 2" in md and "then dropped: removing it" in md
    assert data["backward_pass"][0]["reason"] == first["reason"]
