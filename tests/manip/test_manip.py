"""Manipulation: mesh groups, querying lists, metrics, the flip, and 2-trial runs of every command."""

from __future__ import annotations

import csv
import json
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from trtm_bench.cloth.templates import square
from trtm_bench.manip import groups as G
from trtm_bench.manip.cli import main
from trtm_bench.manip.metrics import (
    cloth_coverage,
    silhouette_similarity,
    target_vertices,
)
from trtm_bench.manip.policies import RandomPairPolicy
from trtm_bench.manip.querying import (
    MIN_PICK_SEPARATION_M,
    QueryingError,
    load_querying,
    query_candidates,
    query_pair,
)

SUBSET = list(G.CORNERS) + [10, 14]  # 15 pairs: corners, and one pair of opposite edge midpoints


@pytest.fixture(scope="module")
def template():
    return square()


@pytest.fixture(scope="module")
def querying(tmp_path_factory):
    """A tiny querying list (pairs among 6 groups), simulated once and cached as JSON."""
    path = tmp_path_factory.mktemp("manip") / "querying.json"
    assert main(["trial", "querying", "--groups", ",".join(map(str, SUBSET)), "--out", str(path)]) == 0
    return path


def test_groups_cover_the_template_as_designed(template):
    members = G.group_members(template)
    assert members.shape == (25, 25)
    assert set(members.ravel().tolist()) == set(range(template.n_vertices))  # every vertex in some group
    rc = template.grid_coords[members][..., 1:]  # [G, 25, (row, col)]
    for g in range(25):
        r, c = divmod(g, 5)
        assert rc[g, :, 0].min() == 4 * r and rc[g, :, 0].max() == 4 * r + 4
        assert rc[g, :, 1].min() == 4 * c and rc[g, :, 1].max() == 4 * c + 4
    # neighbours share one column (right) or one row (up) of 5 vertices; diagonal neighbours one vertex
    assert len(set(members[0]) & set(members[1])) == 5
    assert len(set(members[0]) & set(members[5])) == 5
    assert len(set(members[0]) & set(members[6])) == 1
    assert len(set(members[0]) & set(members[2])) == 0
    corners = template.corners.tolist()  # bl, br, tl, tr
    assert [corners[k] in members[g] for k, g in enumerate((0, 4, 20, 24))] == [True] * 4
    assert 220 in members[G.CENTRE]


def test_group_tips_are_where_the_groups_meet_the_rim(template):
    members = G.group_members(template)
    tips = G.group_tips(template, members)
    assert [int(tips[g]) for g in G.CORNERS] == template.corners.tolist()  # bl, br, tl, tr
    assert int(tips[G.CENTRE]) == 220
    rc = template.grid_coords[tips][:, 1:]  # (row, col)
    assert [tuple(rc[g]) for g in G.EDGE_MIDPOINTS] == [(0, 10), (10, 0), (10, 20), (20, 10)]
    assert all(int(tips[g]) in members[g] for g in range(25))
    assert tuple(rc[1]) == (0, 5) and tuple(rc[6]) == (4, 4)  # the rim's nearest member; an inner block's outer corner


def test_group_positions_and_visibility(template):
    members = G.group_members(template)
    pos = G.group_positions(template.vertices_rest, members)
    np.testing.assert_allclose(pos[0, :2], [-0.12, -0.12], atol=1e-12)  # mean of rows/cols 0-4
    np.testing.assert_allclose(pos[G.CENTRE], 0.0, atol=1e-12)
    visible = np.ones(template.n_vertices, bool)
    visible[members[3][:11]] = False  # 14 of 25 left: below the 15-vertex rule
    visible[members[7][:10]] = False  # 15 left: still visible
    vis = G.group_visibility(visible, members)
    assert not vis[3] and vis[7] and vis.sum() == 24


def test_flat_cloth_scores_one_against_itself(template):
    flat = target_vertices(template, "flat")
    assert cloth_coverage(flat, template) == pytest.approx(1.0, abs=2e-3)
    assert silhouette_similarity(flat, template, "flat") == pytest.approx(1.0, abs=1e-6)
    # wherever and however it lies
    c, s = np.cos(0.7), np.sin(0.7)
    moved = flat @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]]).T + np.array([0.2, -0.1, 0.0])
    assert silhouette_similarity(moved, template, "flat") > 0.97
    # a flat cloth is not a triangle; a folded one is, and covers half
    assert silhouette_similarity(flat, template, "triangle") < 0.2
    tri = target_vertices(template, "triangle")
    assert silhouette_similarity(tri, template, "triangle") == pytest.approx(1.0, abs=1e-6)
    assert cloth_coverage(tri, template) == pytest.approx(0.5, abs=0.01)


def test_trial_metrics_are_the_eval_measures_on_the_same_silhouettes(template):
    from trtm_bench.eval import metrics as EM
    from trtm_bench.manip.metrics import COVER_EXTENT_M, COVER_PIXEL_M, SIL_PIXEL_M, _centred_masks, target_masks
    from trtm_bench.render.raster import TopView, silhouette

    tri = target_vertices(template, "triangle")
    rumpled = tri + np.random.default_rng(0).normal(0.0, 0.01, tri.shape) * np.array([1.0, 1.0, 0.2])
    x = np.stack([tri, target_vertices(template, "flat"), rumpled])
    targets = target_masks(template, "triangle", n_angles=12)
    sil = _centred_masks(x, template.faces, SIL_PIXEL_M, targets.shape[-1])
    got = silhouette_similarity(x, template, targets)
    # the eval measure of every (cloth, pose) pair, and by hand: 1 - |S xor T| / |T|, at the best pose
    pairs = np.stack([EM.silhouette_similarity(sil, np.broadcast_to(t, sil.shape)).numpy() for t in targets])
    by_hand = np.array([max(1.0 - (s ^ t).sum() / t.sum() for t in targets) for s in sil])
    assert got.dtype == np.float64 and np.array_equal(got, pairs.max(axis=0)) and np.array_equal(got, by_hand)
    assert silhouette_similarity(x[2], template, targets) == got[2]
    n = int(round(COVER_EXTENT_M / COVER_PIXEL_M))
    footprint = silhouette(x, template.faces, TopView(n, n, COVER_PIXEL_M))
    cov = cloth_coverage(x, template)
    assert np.array_equal(cov, EM.coverage(footprint, COVER_PIXEL_M, template.area).numpy())
    assert np.array_equal(cov, footprint.sum(axis=(1, 2)) * COVER_PIXEL_M * COVER_PIXEL_M / template.area)
    assert cloth_coverage(x[1], template) == cov[1]


def test_querying_list_for_flat_puts_adjacent_corners_first(querying, template):
    lists = load_querying(querying, template)
    flat0 = {tuple(p) for p in lists["targets"]["flat"]["levels"][0]}
    assert set(G.ADJACENT_CORNERS) <= flat0
    assert not flat0 & set(G.DIAGONAL_CORNERS)
    assert tuple(lists["targets"]["flat"]["levels"][0][0]) in G.ADJACENT_CORNERS
    # the folded targets' level 0 are the authors' too: diagonal corners, opposite edge midpoints
    assert {tuple(p) for p in lists["targets"]["triangle"]["levels"][0]} == set(G.DIAGONAL_CORNERS)
    assert (10, 14) in {tuple(p) for p in lists["targets"]["rectangle"]["levels"][0]}


def test_flip_through_adjacent_corners_stays_flat(querying):
    lists = json.loads(querying.read_text())
    for pair in G.ADJACENT_CORNERS:
        k = [tuple(p) for p in lists["pairs"]].index(pair)
        assert lists["sound"][k]
        assert lists["coverage"][k] > 0.97
        assert lists["targets"]["flat"]["scores"][k] > 0.95


def test_query_pair_takes_the_first_level_with_a_visible_pair():
    levels = [[[0, 4], [4, 24]], [[0, 24]]]
    vis = np.ones(25, bool)
    counts = np.full(25, 20)
    counts[24] = 25
    assert query_pair(levels, vis, counts) == ((4, 24), 0)  # most visible members within the level
    vis[4] = False
    assert query_pair(levels, vis, counts) == ((0, 24), 1)
    vis[:] = False
    assert query_pair(levels, vis, counts) == ((4, 24), -1)


def test_dual_arm_picks_closer_than_two_grippers_are_passed_over(template):
    levels = [[[0, 4]], [[0, 24]], [[4, 24]]]
    vis = np.ones(25, bool)
    counts = np.full(25, 20)
    pos = np.zeros((25, 3))
    pos[4, 0] = MIN_PICK_SEPARATION_M - 0.01  # groups 0 and 4 folded onto each other
    pos[24, 0] = 0.25
    assert query_pair(levels, vis, counts) == ((0, 4), 0)  # without positions: the list alone
    assert query_pair(levels, vis, counts, pos) == ((0, 24), 1)
    vis[:] = False  # nothing visible: the fallback still prefers a pair the grippers can hold
    assert query_pair(levels, vis, counts, pos) == ((0, 24), -1)
    assert query_pair([[[0, 4]]], np.ones(25, bool), counts, pos) == ((0, 4), 0)  # no pair apart: the list's
    # The random floor draws only pairs the grippers can hold.
    members = G.group_members(template)
    x = np.zeros((1, template.n_vertices, 3))
    x[0, :, :2] = template.vertices_rest[:, :2]
    far = np.isin(np.arange(template.n_vertices), members[24])
    x[0, ~far, :2] *= 0.1  # all but one corner group crumpled into a 3 cm patch
    view = SimpleNamespace(vertices=x, visible=np.ones((1, template.n_vertices), bool))  # what a policy reads
    choices = [c for seed in range(20) for c in RandomPairPolicy(template).choose(view, np.random.default_rng(seed))]
    assert all(24 in c.pair for c in choices)
    assert all(np.linalg.norm(c.picks[0] - c.picks[1]) >= MIN_PICK_SEPARATION_M for c in choices)
    assert any(c.pair[0] == 24 for c in choices) and any(c.pair[1] == 24 for c in choices)  # either order


def test_query_candidates_rank_as_query_pair_does():
    levels = [[[0, 4], [4, 24], [0, 20]], [[0, 24]], [[20, 24]]]
    vis = np.ones(25, bool)
    counts = np.full(25, 20)
    counts[24] = 25
    pos = np.zeros((25, 3))
    pos[[4, 20, 24], 0] = [0.25, 0.05, 0.25]  # group 20 too close to group 0 for two grippers
    pos[24, 1] = 0.25
    got = query_candidates(levels, vis, counts, pos)
    assert got == [((4, 24), 0), ((0, 4), 0), ((0, 24), 1), ((20, 24), 2)]
    assert got[0] == query_pair(levels, vis, counts, pos)
    assert query_candidates(levels, vis, counts, pos, k=2) == got[:2]
    vis[24] = False
    assert query_candidates(levels, vis, counts, pos) == [((0, 4), 0)]
    vis[:] = False
    assert query_candidates(levels, vis, counts, pos) == [query_pair(levels, vis, counts, pos)]


def test_rollout_policy_takes_the_best_simulated_candidate(querying, template):
    from trtm_bench.cloth.simulator import ClothSimulator
    from trtm_bench.cloth.tiers import simulate_tier
    from trtm_bench.manip.observe import GroundTruthSource
    from trtm_bench.manip.policies import QueryingPolicy, RolloutQueryingPolicy
    from trtm_bench.manip.querying import MANIP_FLING, action_simulator, flip_programmes

    sim = ClothSimulator(template)
    lists = load_querying(querying, template)
    x = simulate_tier(sim, "drag", [7_000_000]).vertices
    view = GroundTruthSource(template, noise=None)(x, np.random.default_rng(0))
    policy = RolloutQueryingPolicy(lists, "triangle", template, sim, MANIP_FLING, candidates=3)
    choice = policy.choose(view, np.random.default_rng(0))[0]
    # every candidate flipped on its own from the same cloth: the policy kept the best of them
    ours = QueryingPolicy(lists, "triangle", template)
    pos = G.group_positions(x, ours.members)[0]
    counts = G.group_visible_counts(view.visible, ours.members)[0]
    cands = query_candidates(ours.levels, counts >= G.MIN_VISIBLE, counts, pos, k=3)
    assert len(cands) == 3 == choice.info["n_candidates"]
    assert cands[0][0] == ours.choose(view, np.random.default_rng(0))[0].pair
    picks = np.stack([[pos[i, :2], pos[j, :2]] for (i, j), _ in cands])
    start = np.repeat(x, 3, axis=0)
    end = action_simulator(sim).run(start, flip_programmes(start, template, picks, MANIP_FLING)).vertices
    scores = silhouette_similarity(end, template, "triangle")
    assert int(np.argmax(scores)) != 0  # on this cloth the list's first pair is not the best flip
    assert choice.pair == cands[int(np.argmax(scores))][0] and choice.info["rank"] == int(np.argmax(scores))
    assert choice.info["predicted"] == pytest.approx(float(scores.max()), abs=1e-6)
    assert np.array_equal(choice.picks, picks[int(np.argmax(scores))])
    with pytest.raises(ValueError, match="candidates"):
        RolloutQueryingPolicy(lists, "triangle", template, sim, MANIP_FLING, candidates=0)


def test_rollout_policy_tries_fling_variants_and_the_trials_carry_out_the_chosen_one(querying, template):
    from dataclasses import replace

    from trtm_bench.cloth.simulator import ClothSimulator
    from trtm_bench.cloth.tiers import simulate_tier
    from trtm_bench.manip.observe import GroundTruthSource
    from trtm_bench.manip.policies import QueryingPolicy, RolloutQueryingPolicy
    from trtm_bench.manip.querying import MANIP_FLING, action_simulator, flip_programmes
    from trtm_bench.manip.trials import TrialSpec, act

    sim = ClothSimulator(template)
    lists = load_querying(querying, template)
    x = simulate_tier(sim, "drag", [7_000_000]).vertices
    view = GroundTruthSource(template, noise=None)(x, np.random.default_rng(0))
    variant = {"forward": 0.10}
    policy = RolloutQueryingPolicy(lists, "triangle", template, sim, MANIP_FLING, candidates=2, variants=[variant])
    choice = policy.choose(view, np.random.default_rng(0))[0]
    # each of the 2 pairs flipped with the trials' fling and with the variant, on its own
    ours = QueryingPolicy(lists, "triangle", template)
    pos = G.group_positions(x, ours.members)[0]
    counts = G.group_visible_counts(view.visible, ours.members)[0]
    cands = query_candidates(ours.levels, counts >= G.MIN_VISIBLE, counts, pos, k=2)
    picks = np.stack([[pos[i, :2], pos[j, :2]] for (i, j), _ in cands for _ in range(2)])
    flings = [MANIP_FLING, replace(MANIP_FLING, **variant)] * 2
    start = np.repeat(x, 4, axis=0)
    end = action_simulator(sim).run(start, flip_programmes(start, template, picks, flings)).vertices
    scores = silhouette_similarity(end, template, "triangle")
    best = int(np.argmax(scores))
    assert best % 2 == 1  # on this cloth a variant flip beats every flip of the trials' own fling
    assert choice.info["variant"] == 1 and choice.info["fling"] == variant
    assert choice.info["rank"] == best // 2 and choice.info["n_candidates"] == 2
    assert choice.info["predicted"] == pytest.approx(float(scores.max()), abs=1e-6)
    # the trials carry out the chosen fling, not their own
    spec = TrialSpec(kind="dual-arm", policy="rollout", target="triangle", mesh="gt", tiers=["drag"], count=1)
    done = act(spec, sim, x, [choice], MANIP_FLING, None)
    assert float(silhouette_similarity(done.result.vertices, template, "triangle")[0]) == pytest.approx(
        float(scores.max()), abs=1e-6)
    with pytest.raises(ValueError, match="unknown FlingRanges fields"):
        RolloutQueryingPolicy(lists, "triangle", template, sim, MANIP_FLING, variants=[{"swing": 1.0}])
    with pytest.raises(ValueError, match="finite number"):
        RolloutQueryingPolicy(lists, "triangle", template, sim, MANIP_FLING, variants=[{"forward": "far"}])


def test_rollout_policy_tries_the_top_pairs_at_the_visible_part_of_partly_hidden_groups(querying, template):
    from trtm_bench.cloth.simulator import ClothSimulator
    from trtm_bench.cloth.tiers import simulate_tier
    from trtm_bench.manip.observe import GroundTruthSource
    from trtm_bench.manip.policies import RolloutQueryingPolicy
    from trtm_bench.manip.querying import MANIP_FLING

    sim = ClothSimulator(template)
    lists = load_querying(querying, template)
    x = simulate_tier(sim, "drag", [7_000_018]).vertices  # a drag that hides part of the diagonal's groups
    view = GroundTruthSource(template, noise=None)(x, np.random.default_rng(0))
    plain = RolloutQueryingPolicy(lists, "triangle", template, sim, MANIP_FLING, candidates=2)
    wider = RolloutQueryingPolicy(lists, "triangle", template, sim, MANIP_FLING, candidates=2, partial_levels=1)
    a = plain.choose(view, np.random.default_rng(0))[0]
    b = wider.choose(view, np.random.default_rng(0))[0]
    members = G.group_members(template)
    counts = G.group_visible_counts(view.visible, members)[0]
    assert a.info["level"] > 0 and "partial" not in a.info  # no level-0 pair has both groups visible
    assert b.info["partial"] and b.info["level"] == 0 and b.pair in [tuple(p) for p in lists["targets"]["triangle"]["levels"][0]]
    assert b.info["n_candidates"] > a.info["n_candidates"] and b.info["predicted"] > a.info["predicted"] + 0.05
    assert min(counts[g] for g in b.pair) < G.MIN_VISIBLE
    for g, pick in zip(b.pair, b.picks):  # each pick is the xy of a visible vertex of its group
        shown = members[g][view.visible[0][members[g]]]
        assert np.min(np.linalg.norm(x[0, shown, :2] - pick, axis=1)) == 0.0
    assert np.linalg.norm(b.picks[0] - b.picks[1]) >= wider.query.min_separation
    with pytest.raises(ValueError, match="partial_levels"):
        RolloutQueryingPolicy(lists, "triangle", template, sim, MANIP_FLING, partial_levels=-1)


def test_rollout_policy_tries_the_top_pairs_pinched_at_their_tips(querying, template):
    from trtm_bench.cloth.simulator import ClothSimulator
    from trtm_bench.cloth.tiers import simulate_tier
    from trtm_bench.manip.observe import GroundTruthSource
    from trtm_bench.manip.policies import RolloutQueryingPolicy
    from trtm_bench.manip.querying import MANIP_FLING

    sim = ClothSimulator(template)
    lists = load_querying(querying, template)
    x = simulate_tier(sim, "drag", [7_000_012]).vertices
    view = GroundTruthSource(template, noise=None)(x, np.random.default_rng(0))
    # the diagonal's groups are partly hidden: the partly visible pair wins without tips
    plain = RolloutQueryingPolicy(lists, "triangle", template, sim, MANIP_FLING, candidates=1, partial_levels=1)
    tipped = RolloutQueryingPolicy(lists, "triangle", template, sim, MANIP_FLING, candidates=1, partial_levels=1,
                                   tip_levels=1)
    a = plain.choose(view, np.random.default_rng(0))[0]
    b = tipped.choose(view, np.random.default_rng(0))[0]
    assert a.info["partial"] and "tip" not in a.info
    assert b.info["tip"] and not b.info["partial"] and b.info["level"] == 0 and set(b.pair) == set(a.pair)
    assert b.info["n_candidates"] == a.info["n_candidates"] + len(lists["targets"]["triangle"]["levels"][0])
    # on this cloth the same pair pinched at its corners lands better than at the visible members nearest its means
    assert b.info["predicted"] > a.info["predicted"] + 0.05
    members, tips = G.group_members(template), G.group_tips(template, G.group_members(template))
    rest = template.vertices_rest[:, :2]
    for g, pick in zip(b.pair, b.picks):  # each pick: the visible member of its group nearest the group's tip
        shown = members[g][view.visible[0][members[g]]]
        k = shown[np.argmin(np.linalg.norm(rest[shown] - rest[tips[g]], axis=1))]
        assert np.array_equal(x[0, k, :2], pick)
    with pytest.raises(ValueError, match="tip_levels"):
        RolloutQueryingPolicy(lists, "triangle", template, sim, MANIP_FLING, tip_levels=1.5)


def test_rollout_policy_with_the_robot_chooses_what_the_robot_carries_out_cleanly(querying, template):
    from dataclasses import replace

    from trtm_bench.cloth.simulator import ClothSimulator
    from trtm_bench.cloth.tiers import simulate_tier
    from trtm_bench.manip.execution import RobotExecutor
    from trtm_bench.manip.observe import GroundTruthSource
    from trtm_bench.manip.policies import (
        QueryingPolicy,
        RolloutQueryingPolicy,
        robot_clean,
    )
    from trtm_bench.manip.querying import MANIP_FLING, action_simulator, flip_programmes

    sim = ClothSimulator(template)
    lists = load_querying(querying, template)
    x = simulate_tier(sim, "drag", [7_000_004]).vertices
    view = GroundTruthSource(template, noise=None)(x, np.random.default_rng(0))
    variant = {"stretch": 1.0}  # the arms at full stretch: on this cloth the robot's IK switches branch
    seed = 7_000_004 * 16 + 1
    with RobotExecutor() as executor:
        policy = RolloutQueryingPolicy(lists, "triangle", template, sim, MANIP_FLING, candidates=2,
                                       variants=[variant], executor=executor)
        policy.ik_seeds = [seed]
        choice = policy.choose(view, np.random.default_rng(0))[0]
        # the 2 pairs x 2 flings through the robot, on their own
        ours = QueryingPolicy(lists, "triangle", template)
        pos = G.group_positions(x, ours.members)[0]
        counts = G.group_visible_counts(view.visible, ours.members)[0]
        cands = query_candidates(ours.levels, counts >= G.MIN_VISIBLE, counts, pos, k=2)
        picks = executor.order(np.stack([[pos[i, :2], pos[j, :2]] for (i, j), _ in cands for _ in range(2)]))[0]
        start = np.repeat(x, 4, axis=0)
        traj, reports = executor.execute(flip_programmes(start, template, picks, [MANIP_FLING, replace(
            MANIP_FLING, **variant)] * 2), [seed] * 4)
    scores = silhouette_similarity(action_simulator(sim).run(start, traj).vertices, template, "triangle")
    clean = np.array([robot_clean(r.metrics()) for r in reports])
    assert not clean[np.argmax(scores)] and clean.any()  # the best flip is not one the robot does cleanly
    best = int(np.flatnonzero(clean)[np.argmax(scores[clean])])
    assert (choice.info["rank"], choice.info["variant"]) == divmod(best, 2)
    assert choice.info["robot_clean_candidates"] == int(clean.sum())
    assert choice.info["predicted"] == pytest.approx(float(scores[best]), abs=1e-6)


def test_querying_file_errors_name_the_file(tmp_path, template):
    bad = tmp_path / "q.json"
    bad.write_text("{not json")
    with pytest.raises(QueryingError, match="q.json"):
        load_querying(bad)
    bad.write_text(json.dumps({"format": "trtm-bench querying list", "version": 1,
                               "targets": {"flat": {"levels": [[[0, 99]]]}}}))
    with pytest.raises(QueryingError, match="targets.flat.levels"):
        load_querying(bad)


def test_summary_interval_is_the_one_bootstrap_and_needs_two_trials():
    from trtm_bench.eval.bootstrap import bootstrap_mean
    from trtm_bench.manip.trials import _mean_entry

    assert _mean_entry(np.full(10, 0.8), 0) == {"mean": 0.8, "ci_low": 0.8, "ci_high": 0.8}
    half = np.r_[np.zeros(50), np.ones(50), np.nan]
    e = _mean_entry(half, 3)
    assert e["ci_low"] < 0.5 < e["ci_high"] and e["ci_high"] - e["ci_low"] < 0.3
    # the percentile interval of the seeded resamples of the finite values, the mean of those
    rng = np.random.default_rng(3)
    means = half[:100][rng.integers(0, 100, size=(2000, 100))].mean(axis=1)
    alpha = (1.0 - 0.95) / 2.0
    assert (e["ci_low"], e["ci_high"]) == tuple(np.quantile(means, [alpha, 1.0 - alpha]))
    assert e == {k: getattr(bootstrap_mean(half, seed=3), k) for k in ("mean", "ci_low", "ci_high")}
    one = _mean_entry(np.array([0.7, np.nan]), 0)  # one trial: its mean, no interval
    assert one["mean"] == 0.7 and np.isnan(one["ci_low"]) and np.isnan(one["ci_high"])
    assert all(np.isnan(v) for v in _mean_entry(np.array([np.nan]), 0).values())


def _check_run(out, n_actions: int, dual: bool) -> list[dict]:
    from trtm_bench.log.read import read_mcap, read_rrd

    with open(out / "trials.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 2
    for r in rows:
        assert r["sound"] == "True"
        for k in range(n_actions + 1):
            assert 0.2 < float(r[f"coverage_{k}"]) < 1.05
        ep = read_mcap(out / "episodes" / "drag" / f"{int(r['index']):05d}.mcap")
        counts = ep.message_counts
        assert counts["/camera/depth"] == n_actions + 1 and counts["/metrics"] == n_actions + 1
        assert counts["/meshes/simulated"] == n_actions + 1 and counts["/grippers"] >= 2 * n_actions
        assert read_rrd(out / "episodes" / "drag" / f"{int(r['index']):05d}.rrd").rows["/metrics/coverage"] == n_actions + 1
    summary = json.loads((out / "summary.json").read_text())
    final = summary["tiers"]["all"][summary["final"]]
    assert summary["tiers"]["drag"]["n"] == 2 and final["ci_low"] <= final["mean"] <= final["ci_high"]
    if dual:
        assert all(float(r[f"similarity_{n_actions}"]) <= 1.0 for r in rows)
    return rows


def test_dual_arm_trials_gt(tmp_path, querying, capsys):
    out = tmp_path / "flat"
    args = ["trial", "dual-arm", "--target", "flat", "--mesh", "gt", "--count", "2", "--tiers", "drag",
            "--querying", str(querying), "--out", str(out)]
    assert main(args) == 0
    rows = _check_run(out, 2, True)
    assert all(r["pair_1"] for r in rows)
    assert read_groups_chosen(out)
    # a rerun finds every trial done; another spec is not mixed into the same folder
    before = (out / "trials.csv").read_text()
    assert main(args) == 0 and (out / "trials.csv").read_text() == before
    assert main(args[:3] + ["triangle"] + args[4:]) == 2
    assert "another spec" in capsys.readouterr().err


def read_groups_chosen(out) -> bool:
    from trtm_bench.log.read import read_mcap

    return read_mcap(out / "episodes" / "drag" / "00000.mcap").message_counts.get("/groups", 0) == 2


def test_dual_arm_trials_re_with_a_tiny_random_model(tmp_path, querying):
    from trtm_bench.model.configs import CONFIGS
    from trtm_bench.model.gnn import TemplateGNN
    from trtm_bench.model.train import save_checkpoint

    torch.manual_seed(0)
    cfg = CONFIGS["tiny"]
    model = TemplateGNN(cfg)
    ck = tmp_path / "tiny.pt"
    save_checkpoint(ck, model, torch.optim.Adam(model.parameters()), 0, float("inf"), cfg)
    out = tmp_path / "tri_re"
    assert main(["trial", "dual-arm", "--target", "triangle", "--mesh", "re", "--checkpoint", str(ck),
                 "--test-rotations", "2", "--count", "2", "--tiers", "drag", "--querying", str(querying),
                 "--out", str(out)]) == 0
    _check_run(out, 1, True)
    from trtm_bench.log.read import read_mcap

    assert read_mcap(out / "episodes" / "drag" / "00000.mcap").message_counts["/meshes/reconstructed"] == 2


@pytest.mark.slow  # the robot's IK for every candidate of every trial
def test_rollout_dual_arm_trials_with_the_robot(tmp_path, querying, capsys):
    out = tmp_path / "rollout"
    assert main(["trial", "dual-arm", "--target", "rectangle", "--policy", "rollout", "--candidates", "2",
                 "--variant", "forward=0.10", "--partial-levels", "1", "--tip-levels", "1", "--count", "2",
                 "--tiers", "drag", "--querying", str(querying), "--out", str(out)]) == 0
    rows = _check_run(out, 1, True)
    for r in rows:
        assert -1.0 <= float(r["predicted_1"]) <= 1.0 and r["variant_1"] in ("0", "1")
        assert r["partial_1"] in ("True", "False") and r["tip_1"] in ("True", "False")
        if r["partial_1"] == r["tip_1"] == "False":  # one of the list's first 2 visible pairs
            assert r["rank_1"] in ("0", "1")
        # the chosen candidate was carried out by the robot as the trial carries it out: its
        # rollout predicted the trial's outcome exactly
        assert float(r["predicted_1"]) == pytest.approx(float(r["similarity_1"]), abs=2e-6)
        assert r["picks_swapped_1"] == "False"  # the policy ordered its picks for the robot itself
    spec = json.loads((out / "spec.json").read_text())
    assert spec["candidates"] == 2 and spec["variants"] == [{"forward": 0.10}] and spec["partial_levels"] == 1
    assert spec["tip_levels"] == 1
    # other candidates are not resumed into it
    assert main(["trial", "dual-arm", "--target", "rectangle", "--policy", "rollout", "--candidates", "3",
                 "--variant", "forward=0.10", "--partial-levels", "1", "--tip-levels", "1", "--count", "2",
                 "--tiers", "drag", "--querying", str(querying), "--out", str(out)]) == 2
    assert "another spec" in capsys.readouterr().err
    # nor other flings or other partly visible pairs
    assert main(["trial", "dual-arm", "--target", "rectangle", "--policy", "rollout", "--candidates", "2",
                 "--partial-levels", "1", "--tip-levels", "1", "--count", "2", "--tiers", "drag",
                 "--querying", str(querying), "--out", str(out)]) == 2
    assert "another spec" in capsys.readouterr().err
    # nor without the tips
    assert main(["trial", "dual-arm", "--target", "rectangle", "--policy", "rollout", "--candidates", "2",
                 "--variant", "forward=0.10", "--partial-levels", "1", "--count", "2", "--tiers", "drag",
                 "--querying", str(querying), "--out", str(out)]) == 2
    assert "another spec" in capsys.readouterr().err
    for bad, why in (("forward", "FIELD=VALUE"), ("reach=0.1", "unknown FlingRanges")):
        with pytest.raises(SystemExit):
            main(["trial", "dual-arm", "--target", "rectangle", "--policy", "rollout", "--variant", bad,
                  "--querying", str(querying), "--out", str(out)])
        assert why in capsys.readouterr().err


def test_value_net_and_random_dual_arm(tmp_path):
    net = tmp_path / "vn.pt"
    assert main(["trial", "train", "--baseline", "value-net", "--samples", "4", "--epochs", "1", "--out", str(net)]) == 0
    out = tmp_path / "va"
    assert main(["trial", "dual-arm", "--target", "rectangle", "--policy", "value-net", "--value-net", str(net),
                 "--count", "2", "--tiers", "drag", "--no-robot", "--out", str(out)]) == 0
    _check_run(out, 1, True)
    out = tmp_path / "rand"
    assert main(["trial", "dual-arm", "--target", "rectangle", "--policy", "random", "--count", "2",
                 "--tiers", "drag", "--no-robot", "--out", str(out)]) == 0
    _check_run(out, 1, True)


def test_single_arm_trials(tmp_path):
    out = tmp_path / "ours"
    assert main(["trial", "single-arm", "--policy", "ours", "--count", "2", "--tiers", "drag", "--out", str(out)]) == 0
    _check_run(out, 4, False)
    dyn = tmp_path / "vcd.pt"
    assert main(["trial", "train", "--baseline", "vcd", "--samples", "4", "--epochs", "1", "--out", str(dyn)]) == 0
    out = tmp_path / "vcd"
    assert main(["trial", "single-arm", "--policy", "vcd", "--vcd", str(dyn), "--shots", "8", "--count", "2",
                 "--tiers", "drag", "--no-robot", "--out", str(out)]) == 0
    _check_run(out, 4, False)


def test_missing_inputs_are_named(tmp_path, capsys):
    assert main(["trial", "dual-arm", "--target", "flat", "--count", "1", "--querying",
                 str(tmp_path / "nothing.json"), "--out", str(tmp_path / "x")]) == 2
    last = capsys.readouterr().err.splitlines()[-1]
    assert last.startswith("error: ") and "nothing.json" in last and not (tmp_path / "x").exists()
    assert main(["trial", "single-arm", "--mesh", "re", "--count", "1", "--out", str(tmp_path / "y")]) == 2
    assert capsys.readouterr().err.splitlines()[-1].startswith("error: --mesh re needs --checkpoint")


def test_fig5_table_and_png(tmp_path):
    from trtm_bench.manip.fig5 import DUAL_METHODS, fig5_table
    from trtm_bench.manip.trials import TrialSpec, write_tables
    from trtm_bench.report.fig5 import make_fig5

    def rows(spec, values):
        return [{"tier": "drag", "index": i, "sound": True,
                 **{f"{key}_{k}": v[k] for key in ("coverage", "similarity") for k in range(len(v))}}
                for i, v in enumerate(values)]

    flat = TrialSpec("dual-arm", "ours", "flat", tiers=("drag",), count=2)
    (tmp_path / "dual_arm/flat/gt").mkdir(parents=True)
    write_tables(tmp_path / "dual_arm/flat/gt", rows(flat, [[0.6, 0.9, 0.96], [0.5, 0.8, 1.0]]), flat)
    single = TrialSpec("single-arm", "ours", tiers=("drag",), count=2)
    (tmp_path / "single_arm/ours").mkdir(parents=True)
    write_tables(tmp_path / "single_arm/ours", rows(single, [[0.6, 0.7, 0.8, 0.9, 0.9], [0.5, 0.6, 0.7, 0.8, 0.9]]),
                 single)
    tri = TrialSpec("dual-arm", "ours", "triangle", tiers=("drag",), count=2)
    for k, method in enumerate(DUAL_METHODS):  # every method of the triangle bars, the rollouts included
        (tmp_path / "dual_arm/triangle" / method).mkdir(parents=True)
        write_tables(tmp_path / "dual_arm/triangle" / method, rows(tri, [[0.1, 0.3 + 0.1 * k]] * 2), tri)
    table = make_fig5(tmp_path, tmp_path / "fig5.png", tmp_path / "fig5.csv")
    t = table[table.target == "triangle"].set_index("method")["mean"]
    assert list(t.index) == list(DUAL_METHODS) and t["gt-rollout"] == pytest.approx(50.0)
    a = table[(table.panel == "a")].iloc[0]
    assert a["mean"] == pytest.approx(98.0) and a["paper"] == pytest.approx(97.6)
    b = table[(table.panel == "b")].sort_values("step")
    assert list(b["mean"].round(3)) == [55.0, 65.0, 75.0, 85.0, 90.0]
    assert (tmp_path / "fig5.png").stat().st_size > 10_000 and (tmp_path / "fig5.csv").exists()
    # the CSV is the data side's table, as written
    assert (tmp_path / "fig5.csv").read_text() == fig5_table(tmp_path).to_csv(index=False, float_format="%.3f")

    # new runs added to that figure: its bars are kept where the new tree has none of the same method
    new = tmp_path / "new"
    (new / "dual_arm/triangle/gt-rollout").mkdir(parents=True)
    write_tables(new / "dual_arm/triangle/gt-rollout", rows(tri, [[0.1, 0.95]] * 2), tri)
    (new / "dual_arm/triangle/gt").mkdir(parents=True)
    write_tables(new / "dual_arm/triangle/gt", rows(tri, [[0.1, 0.2]] * 2), tri)
    merged = make_fig5(new, new / "fig5.png", new / "fig5.csv", base_table=tmp_path / "fig5.csv")
    m = merged[merged.target == "triangle"].set_index("method")["mean"]
    assert list(m.index) == list(DUAL_METHODS)  # in the figure's order
    assert m["gt-rollout"] == pytest.approx(95.0) and m["gt"] == pytest.approx(20.0)  # the new runs win
    assert m["re"] == pytest.approx(t["re"]) and len(merged[merged.panel == "b"]) == 5  # the rest kept
    (new / "bad.csv").write_text("panel,target\na,flat\n")
    with pytest.raises(ValueError, match=r"bad\.csv: not a Fig\. 5 table, missing column"):
        make_fig5(new, new / "fig5.png", new / "fig5.csv", base_table=new / "bad.csv")
    with pytest.raises(ValueError, match="no trial summaries"):
        fig5_table(tmp_path / "nothing")


def test_trial_fig5_verb_draws_the_figure(tmp_path, capsys):
    from trtm_bench.cli import main as cli_main
    from trtm_bench.manip.trials import TrialSpec, write_tables

    spec = TrialSpec("single-arm", "ours", tiers=("drag",), count=1)
    (tmp_path / "single_arm/ours").mkdir(parents=True)
    write_tables(tmp_path / "single_arm/ours", [{"tier": "drag", "index": 0, "sound": True,
                                                 **{f"coverage_{k}": 0.5 + 0.1 * k for k in range(5)}}], spec)
    assert cli_main(["trial", "fig5", "--trials", str(tmp_path), "--out", str(tmp_path / "f.png"),
                     "--csv", str(tmp_path / "f.csv")]) == 0
    assert (tmp_path / "f.png").stat().st_size > 10_000 and (tmp_path / "f.csv").exists()
    assert "ours" in capsys.readouterr().out
    # no summary under --trials: bad input, one error line, nothing written
    assert cli_main(["trial", "fig5", "--trials", str(tmp_path / "none"), "--out", str(tmp_path / "g.png"),
                     "--csv", str(tmp_path / "g.csv")]) == 2
    last = capsys.readouterr().err.splitlines()[-1]
    assert last.startswith("error: ") and "no trial summaries" in last
    assert not (tmp_path / "g.png").exists() and not (tmp_path / "g.csv").exists()


def test_summary_keeps_broken_trials_at_their_last_sound_state():
    from trtm_bench.manip.trials import TrialSpec, summarise

    rows = [{"tier": "drag", "sound": False, "coverage_0": 0.5, "coverage_1": 0.7, "coverage_2": None},
            {"tier": "drag", "sound": True, "coverage_0": 0.6, "coverage_1": 0.8, "coverage_2": 0.9}]
    entry = summarise(rows, TrialSpec("dual-arm", "ours", tiers=("drag",), count=2))["tiers"]["all"]
    assert entry["n_broken"] == 1
    assert entry["coverage_2"]["mean"] == pytest.approx(0.9)
    assert entry["coverage_last_sound"]["mean"] == pytest.approx(0.8)


def test_trials_stage_resumes_only_results_of_the_same_code_and_inputs(tmp_path, monkeypatch):
    import importlib.util
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    spec = importlib.util.spec_from_file_location("stage_trials", root / "stages" / "trials.py")
    stage = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(stage)
    monkeypatch.chdir(root)  # the code paths of the fingerprint are relative to the project
    listing = tmp_path / "querying.json"
    listing.write_text("{}")
    params = {"seed": 0, "count": 2, "counts": {"smoke": 2}, "fling": {"swing_speed": 0.6}}
    fp = stage.fingerprint(params, [listing, tmp_path / "missing.pt"])
    assert stage.fingerprint(dict(params, count=20, counts={"smoke": 20}), [listing]) == fp  # more trials resume
    assert stage.fingerprint(dict(params, seed=1), [listing]) != fp
    out, models = tmp_path / "trials", tmp_path / "baselines"
    (out / "dual_arm").mkdir(parents=True)
    models.mkdir()
    (out / "dual_arm" / "result.json").write_text("{}")
    (models / "value_net.pt").write_bytes(b"x")
    stage.start_or_resume(out, models, fp)  # earlier results of unknown provenance: start over
    assert not (out / "dual_arm").exists() and not any(models.iterdir())
    (out / "dual_arm").mkdir()
    (out / "dual_arm" / "result.json").write_text("{}")
    stage.start_or_resume(out, models, fp)  # same code and inputs: resume
    assert (out / "dual_arm" / "result.json").exists()
    listing.write_text('{"changed": 1}')
    stage.start_or_resume(out, models, stage.fingerprint(params, [listing]))  # another list: start over
    assert not (out / "dual_arm").exists()
    assert json.loads((out / "provenance.json").read_text())["fingerprint"] == stage.fingerprint(params, [listing])


def test_stage_params_take_the_profiles_counts_and_rollout_overrides(tmp_path):
    import yaml

    from trtm_bench.manip.params import stage_params

    manip = {"counts": {"smoke": 1, "cpu": 20}, "baselines": {"smoke": {"vcd_shots": 4}, "cpu": {"vcd_shots": 100}},
             "rollout": {"candidates": 8, "variants": [{"stretch": 1.0}], "targets": ["triangle"]},
             "rollout_profiles": {"smoke": {"candidates": 2, "variants": []}}}
    path = tmp_path / "params.yaml"
    for profile, count, candidates, variants in (("smoke", 1, 2, []), ("cpu", 20, 8, [{"stretch": 1.0}])):
        path.write_text(yaml.safe_dump({"base": {"profile": profile, "seed": 0}, "manip": manip}))
        p = stage_params(str(path))
        assert (p["count"], p["rollout"]["candidates"], p["rollout"]["variants"]) == (count, candidates, variants)
        assert p["rollout"]["targets"] == ["triangle"]
    with (tmp_path / "params.yaml").open("w") as fh:
        yaml.safe_dump({"base": {"profile": "paper", "seed": 0}, "manip": manip}, fh)
    with pytest.raises(SystemExit, match="manip.counts"):
        stage_params(str(path))


def test_trials_crumple_and_manipulate_the_named_cloth(tmp_path):
    from trtm_bench.errors import InputError
    from trtm_bench.manip.trials import TrialSpec

    with pytest.raises(InputError, match="cloth model 'linen'"):
        TrialSpec(kind="dual-arm", policy="random", cloth_model="linen")
    with pytest.raises(InputError, match="tier ranges 'wild'"):
        TrialSpec(kind="dual-arm", policy="random", tier_ranges="wild")
    first = {}
    for name, extra in (("before", []), ("calibrated", ["--cloth-model", "blender_fit", "--tier-ranges", "blender_fit"])):
        out = tmp_path / name
        assert main(["trial", "dual-arm", "--target", "flat", "--policy", "random", "--count", "1", "--tiers", "drag",
                     "--no-robot", "--writers", "mcap", *extra, "--out", str(out)]) == 0
        with open(out / "trials.csv") as fh:
            first[name] = float(next(csv.DictReader(fh))["coverage_0"])
        spec = json.loads((out / "spec.json").read_text())
        assert spec.get("cloth_model") == (None if name == "before" else "blender_fit")
    # the same seed crumples another cloth: the calibrated one (smaller, lifted higher) covers less
    assert first["calibrated"] < first["before"]


def test_trial_functions_refuse_bad_names_and_variants_before_any_trial(tmp_path):
    from trtm_bench.errors import InputError
    from trtm_bench.manip.pipeline import TrialOptions, run_dual_arm, run_single_arm, train_baseline

    out = tmp_path / "trials"
    with pytest.raises(InputError, match=r"rollout variant \{'speed': 1.0\}: .*unknown FlingRanges fields \['speed'\]"):
        run_dual_arm(out, "rectangle", TrialOptions(count=1), policy="rollout", variants=[{"speed": 1.0}])
    with pytest.raises(InputError, match="dual-arm policy: expected one of .*'greedy'"):
        run_dual_arm(out, "rectangle", TrialOptions(count=1, robot=False), policy="greedy")
    with pytest.raises(InputError, match="single-arm policy: expected one of .*'random'"):
        run_single_arm(out, TrialOptions(count=1, robot=False), policy="random")
    with pytest.raises(InputError, match="trial mesh: expected one of .*'sim'"):
        run_single_arm(out, TrialOptions(count=1, mesh="sim"))
    with pytest.raises(InputError, match="trial baseline: expected one of .*'flingbot'"):
        train_baseline("flingbot", tmp_path / "b.pt")
    assert not out.exists() and not (tmp_path / "b.pt").exists()


def test_metrics_measure_a_smaller_cloth_against_its_own_flat_shape():
    """A cloth smaller at rest (`ClothParams.rest_scale`) lying flat covers all of its own flat area and matches its
    own folds; measured against the full-size template it could never pass rest_scale^2 (the trials' bug before)."""
    from trtm_bench.cloth.templates import at_scale, square
    from trtm_bench.manip.metrics import cloth_coverage, silhouette_similarity, target_vertices

    t = square()
    small = at_scale(t, 0.957)
    assert at_scale(t, 1.0) is t and small.rows == t.rows and small.size_x == pytest.approx(0.957 * t.size_x)
    flat = small.vertices_rest
    assert cloth_coverage(flat, small) == pytest.approx(1.0, abs=0.02)
    assert cloth_coverage(flat, t) == pytest.approx(0.957 ** 2, abs=0.02)
    folded = target_vertices(small, "triangle")
    assert silhouette_similarity(folded, small, "triangle") > 0.97
    assert silhouette_similarity(folded, t, "triangle") < 0.93
