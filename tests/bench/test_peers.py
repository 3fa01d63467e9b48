"""Peer engines (pybullet, MuJoCo, Blender) on the benchmark episodes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from trtm_bench.bench import peers
from trtm_bench.bench.episodes import drop_episode, fold_episode
from trtm_bench.bench.peers import common
from trtm_bench.cloth.params import ClothParams
from trtm_bench.cloth.templates import ClothTemplate, square


@pytest.fixture(scope="module")
def tiny() -> ClothTemplate:
    return ClothTemplate(name="t", rows=5, cols=5, size_x=0.1, size_y=0.1)


@pytest.fixture(scope="module")
def tiny_drop(tiny: ClothTemplate):
    return drop_episode(tiny, height=0.1, hold_s=0.05, settle_s=0.3)


def _check_fell(result: peers.PeerResult, episode, template: ClothTemplate) -> None:
    """Assert a finite result in template order whose cloth dropped onto the table."""
    x = result.final_vertices
    assert x.shape == (template.n_vertices, 3) and x.dtype == np.float64
    assert np.isfinite(x).all()
    assert x[:, 2].mean() < episode.initial_vertices[:, 2].mean() - 0.05
    report = peers.plausibility(episode, template, x)
    assert report["plausible"], report
    # Template order: the grid's xy layout survives a short straight drop (x grows with col, y with row).
    g = x.reshape(template.rows, template.cols, 3)
    assert (np.diff(g[:, :, 0], axis=1) > 0).all() and (np.diff(g[:, :, 1], axis=0) > 0).all()
    assert result.sim_steps > 0 and result.timestep > 0 and result.wall_s > 0 and result.notes


# --- shared helpers (no engine needed) ------------------------------------------------------------

def test_match_vertices_recovers_a_permutation(tiny: ClothTemplate) -> None:
    rng = np.random.default_rng(0)
    perm = rng.permutation(tiny.n_vertices)
    engine = tiny.vertices_rest[perm] + 1e-9
    idx = peers.match_vertices(engine, tiny.vertices_rest, tol=1e-6)
    np.testing.assert_array_equal(engine[idx], tiny.vertices_rest + 1e-9)
    np.testing.assert_array_equal(perm[idx], np.arange(tiny.n_vertices))


def test_match_vertices_rejects_non_bijection_and_far_matches(tiny: ClothTemplate) -> None:
    engine = tiny.vertices_rest.copy()
    engine[1] = engine[0]
    with pytest.raises(ValueError, match="bijection"):
        peers.match_vertices(engine, tiny.vertices_rest, tol=1.0)
    with pytest.raises(ValueError, match="exceeds"):
        peers.match_vertices(tiny.vertices_rest + 0.01, tiny.vertices_rest, tol=1e-6)


def test_substeps_never_exceed_the_requested_step() -> None:
    n, dt = common._substeps(1 / 240, 1e-3)
    assert n == 5 and dt <= 1e-3 and abs(n * dt - 1 / 240) < 1e-15
    assert common._substeps(1 / 240, 1 / 240) == (1, 1 / 240)


def test_mappings_hit_their_targets() -> None:
    tpl, prm = square(), ClothParams()
    mj = peers.mujoco_mapping(tpl, prm, 1e-3)
    assert mj["membrane"] == pytest.approx((prm.stretch_stiffness + prm.shear_stiffness)
                                           * (1 - mj["poisson"] ** 2))
    assert mj["bending"] == pytest.approx(prm.bend_rigidity_warp)
    pb = peers.pybullet_mapping(tpl, prm, 1e-3)
    m = prm.areal_density * tpl.area / tpl.n_vertices
    assert pb["elastic"] == pytest.approx(peers.PYBULLET_STIFFNESS_CAP * m / 1e-6)
    assert pb["mass"] == pytest.approx(prm.areal_density * tpl.area)
    assert 0 < pb["bending"] < pb["elastic"]


def test_plausibility_flags_explosions_and_unfolded_cloth() -> None:
    tpl = square()
    ep = fold_episode(tpl)
    flat = ep.initial_vertices
    report = peers.plausibility(ep, tpl, flat)
    assert report["on_table"] and report["not_exploded"] and not report["folded"]
    assert not report["plausible"]
    assert not peers.plausibility(ep, tpl, flat * 2.0)["not_exploded"]
    assert not peers.plausibility(ep, tpl, np.full_like(flat, np.nan))["plausible"]


def test_available_engines_reports_blender_only_with_a_path(tmp_path) -> None:
    out = peers.available_engines()
    assert set(out) == {"pybullet", "mujoco", "blender"} and out["blender"] is False
    assert peers.available_engines(str(tmp_path / "missing-python"))["blender"] is False


def test_run_blender_needs_an_interpreter(tiny: ClothTemplate, tiny_drop, tmp_path) -> None:
    with pytest.raises(peers.PeerUnavailableError, match="bpy"):
        peers.run_blender(tiny_drop, tiny, blender_python=str(tmp_path / "no-python"))


def test_blender_script_compiles() -> None:
    compile(peers.BLENDER_SCRIPT, "trtm_blender_peer.py", "exec")


def test_run_blender_hands_the_package_script_to_the_interpreter(tiny: ClothTemplate, tiny_drop, tmp_path) -> None:
    # An interpreter that keeps the script it is given and fails: the script Blender would run is the
    # package's `blender_cloth_script.py`, byte for byte, written as trtm_blender_peer.py.
    kept = tmp_path / "kept.py"
    exe = tmp_path / "python"
    exe.write_text(f'#!/bin/sh\nbasename "$1" > "{tmp_path}/name"\ncp "$1" "{kept}"\nexit 3\n')
    exe.chmod(0o755)
    with pytest.raises(RuntimeError, match="exit 3"):
        peers.run_blender(tiny_drop, tiny, blender_python=str(exe))
    assert (tmp_path / "name").read_text().strip() == "trtm_blender_peer.py"
    assert kept.read_bytes() == peers.BLENDER_SCRIPT_PATH.read_bytes() == peers.BLENDER_SCRIPT.encode()
    assert peers.BLENDER_SCRIPT_PATH.parent == Path(peers.__file__).parent


def test_missing_engine_names_its_package(monkeypatch) -> None:
    monkeypatch.setitem(common._PACKAGES, "mujoco", "no_such_mujoco_package")
    with pytest.raises(peers.PeerUnavailableError, match="no_such_mujoco_package"):
        common._require("mujoco")


def test_regrasp_is_rejected(tiny: ClothTemplate, tiny_drop) -> None:
    ep = drop_episode(tiny, height=0.1, hold_s=0.05, settle_s=0.01)
    ep.trajectory.active[0, 0, 3] = False
    with pytest.raises(ValueError, match="one grasp interval"):
        common._check_inputs(ep, tiny)


def test_sewn_templates_are_rejected() -> None:
    from trtm_bench.cloth.templates import shirt
    tpl = shirt()
    with pytest.raises(NotImplementedError, match="seams"):
        common._check_inputs(drop_episode(tpl), tpl)


# --- pybullet ---------------------------------------------------------------------------------------

def test_pybullet_tiny_drop(tiny: ClothTemplate, tiny_drop) -> None:
    pytest.importorskip("pybullet")
    result = peers.run_pybullet(tiny_drop, tiny)
    assert result.engine == "pybullet"
    _check_fell(result, tiny_drop, tiny)


def test_pybullet_tiny_drop_from_a_non_rest_state(tiny: ClothTemplate) -> None:
    pytest.importorskip("pybullet")
    ep = drop_episode(tiny, height=0.1, hold_s=0.05, settle_s=0.3)
    # A slight in-plane squeeze: the rest lengths stay the template's, the start is the episode's.
    ep.initial_vertices[:, :2] *= 0.98
    ep.trajectory.positions[:] = ep.initial_vertices[ep.grasped_vertex]
    result = peers.run_pybullet(ep, tiny, self_collision=False)
    _check_fell(result, ep, tiny)


@pytest.mark.slow
@pytest.mark.parametrize("make", [drop_episode, fold_episode], ids=["drop", "fold"])
def test_pybullet_benchmark_episode(make) -> None:
    pytest.importorskip("pybullet")
    tpl = square()
    ep = make(tpl)
    report = peers.plausibility(ep, tpl, peers.run_pybullet(ep, tpl).final_vertices)
    assert report["plausible"], report


# --- MuJoCo -----------------------------------------------------------------------------------------

def test_mujoco_tiny_drop(tiny: ClothTemplate, tiny_drop) -> None:
    pytest.importorskip("mujoco")
    result = peers.run_mujoco(tiny_drop, tiny)
    assert result.engine == "mujoco"
    _check_fell(result, tiny_drop, tiny)


def test_mujoco_tiny_drop_from_a_non_rest_state(tiny: ClothTemplate) -> None:
    pytest.importorskip("mujoco")
    ep = drop_episode(tiny, height=0.1, hold_s=0.05, settle_s=0.3)
    ep.initial_vertices[:, :2] *= 0.98
    ep.trajectory.positions[:] = ep.initial_vertices[ep.grasped_vertex]
    result = peers.run_mujoco(ep, tiny, self_collision=False)
    _check_fell(result, ep, tiny)


def test_mujoco_holds_the_grasped_vertex(tiny: ClothTemplate) -> None:
    pytest.importorskip("mujoco")
    # Held for the whole episode: the grasped vertex must stay at the gripper.
    ep = drop_episode(tiny, height=0.1, hold_s=0.2, settle_s=0.0)
    result = peers.run_mujoco(ep, tiny)
    v = ep.grasped_vertex
    assert np.linalg.norm(result.final_vertices[v] - ep.trajectory.positions[0, 0, -1]) < 2e-3


@pytest.mark.slow
@pytest.mark.parametrize("make", [drop_episode, fold_episode], ids=["drop", "fold"])
def test_mujoco_benchmark_episode(make) -> None:
    pytest.importorskip("mujoco")
    tpl = square()
    ep = make(tpl)
    report = peers.plausibility(ep, tpl, peers.run_mujoco(ep, tpl).final_vertices)
    if make is fold_episode and not report["plausible"]:
        # Known: the isotropic shell is 50x stiffer in shear than the project's cloth; the lifted
        # flap drags the whole sheet across the table instead of folding over it.
        pytest.xfail(f"MuJoCo fold not plausible: {report}")
    assert report["plausible"], report
