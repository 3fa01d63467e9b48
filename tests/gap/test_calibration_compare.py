"""Meshes folders, per-cloth shape statistics, the energy test and the calibration report."""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import numpy as np
import pytest

from trtm_bench.cloth.templates import get_template
from trtm_bench.data.shards import DataError
from trtm_bench.gap.calibration import (
    STATISTICS,
    calibration_comparison,
    cloth_statistics,
    energy_test,
    read_simulated,
    split_halves,
    strain_by_turn,
)
from trtm_bench.gap.meshes import load_measured_meshes, write_meshes_from_release
from trtm_bench.manip.metrics import target_vertices

# the release beside the repository (parents[2]), or beside the folder of its worktrees (parents[3])
_HERE = Path(__file__).resolve()
RELEASE = Path(os.environ.get("TRTM_RELEASE_DIR", next(
    (c for c in (_HERE.parents[3] / "shared" / "trtm_release", _HERE.parents[4] / "shared" / "trtm_release")
     if c.is_dir()), _HERE.parents[3] / "shared" / "trtm_release")))
SQUARE = get_template("template_square")
THICKNESS = 0.005


def _yaw(x: np.ndarray, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return x @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]).T


def _flat_and_folded() -> np.ndarray:
    """[flat, folded once along y = 0 (top half 5 mm over the bottom), both turned by 0.5 rad and moved]."""
    flat = SQUARE.vertices_rest
    fold = target_vertices(SQUARE, "rectangle", thickness=THICKNESS)
    moved = np.array([0.2, -0.1, 0.03])
    return np.stack([flat, fold, _yaw(flat, 0.5) + moved, _yaw(fold, 0.5) + moved])


def test_flat_and_half_folded_statistics():
    s = cloth_statistics(_flat_and_folded(), SQUARE)
    assert set(s) == set(STATISTICS)
    for k in (0, 2):  # flat, as laid and turned + moved
        assert s["coverage"][k] == pytest.approx(1.0, abs=0.02)
        assert s["layer_count"][k] == 1 and s["mean_layers"][k] == pytest.approx(1.0)
        assert s["hidden_fraction"][k] == 0.0
        assert s["top_mm"][k] == pytest.approx(0.0, abs=1e-9) and s["mean_height_mm"][k] == pytest.approx(0.0, abs=1e-9)
        for name in ("strain_median", "strain_p10", "strain_min", "strain_max"):
            assert s[name][k] == pytest.approx(0.0, abs=1e-9)
        assert s["shape_ratio"][k] == pytest.approx(16.0, rel=0.02)   # (4 * 0.3)^2 / 0.09
        assert s["bend_mean_deg"][k] == pytest.approx(0.0, abs=1e-6)
    for k in (1, 3):  # folded once: half the footprint, two sheets, the bottom rows under the top ones
        assert s["coverage"][k] == pytest.approx(0.5, abs=0.02)
        assert s["layer_count"][k] == 2 and s["mean_layers"][k] == pytest.approx(2.0, abs=0.01)
        # rows 0-8 of 21 are covered by the folded half; row 9 lies within Eq. 7's reach of its cover
        assert 9 / 21 - 1e-9 <= s["hidden_fraction"][k] <= 10 / 21 + 1e-9
        assert s["top_mm"][k] == pytest.approx(1e3 * THICKNESS)
        assert s["mean_height_mm"][k] == pytest.approx(1e3 * THICKNESS * 210 / 441)
        # only the 21 edges across the crease change: rest 15 mm, now hypot(15, 5) mm
        assert s["strain_max"][k] == pytest.approx(np.hypot(1.0, 1.0 / 3.0) - 1.0)
        for name in ("strain_median", "strain_p10", "strain_min"):
            assert s[name][k] == pytest.approx(0.0, abs=1e-9)
        assert s["shape_ratio"][k] == pytest.approx(18.0, rel=0.02)   # 0.9^2 / 0.045
        assert s["bend_mean_deg"][k] > 1.0
    folded = target_vertices(SQUARE, "triangle", thickness=THICKNESS)
    tri = cloth_statistics(folded[None], SQUARE)
    assert tri["shape_ratio"][0] == pytest.approx((0.6 + 0.3 * np.sqrt(2)) ** 2 / 0.045, rel=0.02)
    assert tri["layer_count"][0] == 2


def test_stretched_and_compressed_strains():
    rest = SQUARE.vertices_rest
    stretched = rest * np.array([1.1, 1.1, 1.0])
    # columns squeezed by 20 %, rows kept: half the structural edges compressed
    squeezed = rest * np.array([0.8, 1.0, 1.0])
    s = cloth_statistics(np.stack([stretched, squeezed]), SQUARE)
    for name in ("strain_median", "strain_p10", "strain_min", "strain_max"):
        assert s[name][0] == pytest.approx(0.1)
    assert s["strain_min"][1] == pytest.approx(-0.2) and s["strain_p10"][1] == pytest.approx(-0.2)
    assert s["strain_max"][1] == pytest.approx(0.0, abs=1e-12)
    assert s["coverage"][0] == pytest.approx(1.21, abs=0.03) and s["coverage"][1] == pytest.approx(0.8, abs=0.02)


def _creased(theta: float, shorten: float) -> np.ndarray:
    """The square with its right half (x > 0) turned up by `theta` about the middle column, then moved
    back towards the crease along itself by `shorten` of an edge: the edges next to the crease turn the
    row by theta, and the right one of them is `shorten` short."""
    x = SQUARE.vertices_rest.copy()
    dx = SQUARE.spacing[0]
    right = x[:, 0] > 1e-9
    u = np.array([np.cos(theta), 0.0, np.sin(theta)])
    x[right] = (x[right, 0:1] - shorten * dx) * u[None] + x[right] * np.array([0.0, 1.0, 0.0])
    return x


def test_strain_by_turn_tells_a_fold_within_an_edge_from_a_fold_at_a_vertex():
    theta = np.radians(120.0)
    kept, short = _creased(theta, 0.0), _creased(theta, 0.3)
    n_edges = 2 * SQUARE.rows * (SQUARE.cols - 3)  # edges with a neighbour on either side, both directions
    for x, strain, share_short in ((kept, 0.0, 0.0), (short, -0.15, 0.5)):
        bins = strain_by_turn(x[None], SQUARE, n_boot=50)
        by = {tuple(b["turn_deg"]): b for b in bins}
        sharp, straight = by[(90.0, 180.0)], by[(0.0, 10.0)]
        # the two edges of every row at the crease turn by 120 degrees; every other edge runs straight on
        assert sharp["n_edges"] == 2 * SQUARE.rows and straight["n_edges"] == n_edges - 2 * SQUARE.rows
        assert sharp["share"]["mean"] == pytest.approx(2 * SQUARE.rows / n_edges)
        assert sharp["strain"]["mean"] == pytest.approx(strain, abs=1e-9)
        assert sharp["short"]["mean"] == pytest.approx(share_short)
        assert straight["strain"]["mean"] == pytest.approx(0.0, abs=1e-9)
        # bins without an edge carry no strain
        assert by[(30.0, 60.0)]["n_edges"] == 0 and by[(30.0, 60.0)]["strain"]["mean"] is None
    both = {tuple(b["turn_deg"]): b for b in strain_by_turn(np.stack([kept, short]), SQUARE, n_boot=50)}
    assert both[(90.0, 180.0)]["strain"]["mean"] == pytest.approx(-0.075, abs=1e-9)


def test_energy_test_same_and_shifted():
    rng = np.random.default_rng(3)
    a = rng.normal(size=(40, 4))
    b = rng.normal(size=(40, 4))
    same = energy_test(a, b, n_perm=500, seed=1)
    assert same.p_value > 0.2
    shifted = energy_test(a + np.array([1.5, 0.0, 0.0, 0.0]), b, n_perm=500, seed=1)
    assert shifted.p_value <= 2 / 501 and shifted.distance > same.distance
    # seeded: the same call gives the same answer
    assert energy_test(a, b, n_perm=500, seed=1) == same
    # a spread difference alone (same means) is found too
    wide = energy_test(a * 3.0, b, n_perm=500, seed=1)
    assert wide.p_value < 0.01


def test_split_halves_disjoint_and_cover():
    for n in (2, 7, 60):
        fit, held = split_halves(n, seed=5)
        assert len(fit) + len(held) == n and len(fit) - len(held) in (0, 1)
        assert not set(fit) & set(held)
        assert sorted(np.concatenate([fit, held]).tolist()) == list(range(n))
    f1, _ = split_halves(60, 0)
    f2, _ = split_halves(60, 0)
    f3, _ = split_halves(60, 1)
    assert np.array_equal(f1, f2) and not np.array_equal(f1, f3)
    with pytest.raises(ValueError):
        split_halves(1, 0)


# --- meshes folders ------------------------------------------------------------------------------

def _write_folder(root: Path, meshes: dict[str, np.ndarray], units="m", rows: list[str] | None = None,
                  **meta) -> Path:
    root.mkdir(parents=True, exist_ok=True)
    (root / "meshes").mkdir(exist_ok=True)
    lines = ["sample_id,mesh,depth,tier"]
    for sid, x in meshes.items():
        np.savetxt(root / "meshes" / f"{sid}.txt", x)
        lines.append(f"{sid},meshes/{sid}.txt,,")
    lines += rows or []
    (root / "samples.csv").write_text("\n".join(lines) + "\n")
    spec = {"format": "trtm-bench-measured", "version": 1, "kind": "meshes", "cloth": "template_square",
            "units": units, **meta}
    (root / "measured.json").write_text(json.dumps(spec))
    return root


def test_meshes_folder_round_trip(tmp_path):
    x = _flat_and_folded()[:2]
    m = load_measured_meshes(_write_folder(tmp_path / "m", {"a": x[0], "b": x[1]}))
    assert m.names == ["a", "b"] and m.tiers is None and m.vertices_m.shape == (2, 441, 3)
    assert np.allclose(m.vertices_m, x)
    # template units with the unit stated: the same metres
    unit = {"name": "template_units", "unit_m": 0.15}
    tu = load_measured_meshes(_write_folder(tmp_path / "tu", {"a": x[0] / 0.15, "b": x[1] / 0.15}, units=unit,
                                            tier="drop"))
    assert np.allclose(tu.vertices_m, x) and tu.tiers == ["drop", "drop"]


@pytest.mark.parametrize("case, words", [
    ("vertex_count", ["a.txt", "'vertices'", "441 rows", "440 rows", "samples.csv: row 2"]),
    ("non_finite", ["a.txt", "row 7", "'y'", "finite"]),
    ("bad_number", ["a.txt", "row 3", "'z'", "number"]),
    ("leaves_folder", ["samples.csv", "row 3", "'mesh'", "inside"]),
    ("absolute", ["samples.csv", "row 3", "'mesh'", "relative"]),
    ("missing_file", ["nope.txt", "no such file", "row 3"]),
    ("unit_wrong", ["measured.json", "'units.unit_m'", "0.15"]),
    ("unit_name", ["measured.json", "'units'", "'mm'"]),
    ("millimetres", ["a.txt", "'vertices'", "check units"]),
    ("template_units_as_m", ["a.txt", "'vertices'", "check units"]),
    ("too_wide", ["a.txt", "'vertices'", "across"]),
    ("duplicate", ["samples.csv", "row 3", "'sample_id'", "unique"]),
    ("kind", ["measured.json", "'kind'", "'meshes'", "load_measured"]),
    ("depth_without_spec", ["measured.json", "'depth'"]),
    ("bad_encoding", ["measured.json", "'depth.encoding'", "authors_simu"]),
])
def test_meshes_folder_named_errors(tmp_path, case, words):
    flat = SQUARE.vertices_rest.copy()
    root = tmp_path / "m"
    meshes, units, rows, meta = {"a": flat}, "m", [], {}
    if case == "vertex_count":
        meshes = {"a": flat[:440]}
    elif case == "non_finite":
        bad = flat.copy(); bad[6, 1] = np.nan; meshes = {"a": bad}
    elif case == "leaves_folder":
        (tmp_path / "outside.txt").write_text("0 0 0\n")
        rows = ["b,../outside.txt,,"]
    elif case == "absolute":
        rows = [f"b,{tmp_path / 'm' / 'meshes' / 'a.txt'},,"]
    elif case == "missing_file":
        rows = ["b,meshes/nope.txt,,"]
    elif case == "unit_wrong":
        units = {"name": "template_units", "unit_m": 0.2}
    elif case == "unit_name":
        units = "mm"
    elif case == "millimetres":
        meshes = {"a": flat * 1e3}
    elif case == "template_units_as_m":
        meshes = {"a": flat / 0.15}
    elif case == "too_wide":
        # right structural edge lengths on the median, but one corner pulled 1 m away
        far = flat.copy(); far[0] = [-1.2, -1.2, 0.0]; meshes = {"a": far}
    elif case == "duplicate":
        rows = ["a,meshes/a.txt,,"]
    elif case == "kind":
        meta = {"kind": "unpaired"}
    elif case == "bad_encoding":
        meta = {"depth": {"quantity": "encoded", "encoding": "nope"}}
    elif case == "depth_without_spec":
        (root / "depth").mkdir(parents=True)
        (root / "depth" / "b.png").write_bytes(b"")
        rows = ["b,meshes/a.txt,depth/b.png,"]
    _write_folder(root, meshes, units=units, rows=rows, **meta)
    if case == "bad_number":
        text = (root / "meshes" / "a.txt").read_text().splitlines()
        text[2] = "0.1 0.2 zed"
        (root / "meshes" / "a.txt").write_text("\n".join(text) + "\n")
    with pytest.raises(DataError) as info:
        load_measured_meshes(root)
    message = str(info.value)
    for word in words:
        assert word in message, message


def _release_hashes(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir())}


@pytest.mark.skipif(not (RELEASE / "template_square" / "simu" / "test").is_dir(), reason="TRTM release not here")
def test_meshes_folder_from_release(tmp_path):
    from trtm_bench.report.dataset import release_vertices

    simu = RELEASE / "template_square" / "simu" / "test"
    before = _release_hashes(simu)
    n = write_meshes_from_release(RELEASE, tmp_path / "blender")
    m = load_measured_meshes(tmp_path / "blender")
    assert n == len(m) == 60
    assert np.allclose(m.vertices_m, release_vertices(RELEASE), atol=1e-9)
    assert all(p is not None and p.is_file() for p in m.depth_paths)
    assert m.depth == {"quantity": "encoded", "encoding": "authors_simu"}
    assert _release_hashes(simu) == before


# --- simulated sets and the report ---------------------------------------------------------------

def _crumples(n: int, seed: int, amplitude: float) -> np.ndarray:
    """Cloths flat or folded, with smooth random bumps of the given height (m): `[n, 441, 3]`."""
    rng = np.random.default_rng(seed)
    base = [SQUARE.vertices_rest, target_vertices(SQUARE, "rectangle")]
    out = []
    for k in range(n):
        x = _yaw(base[k % 2], rng.uniform(0, 2 * np.pi)).copy()
        fx, fy, ph = rng.uniform(5, 15), rng.uniform(5, 15), rng.uniform(0, 2 * np.pi)
        x[:, 2] += amplitude * rng.uniform(0.5, 1.0) * (1 + np.sin(fx * x[:, 0] + ph) * np.sin(fy * x[:, 1]))
        out.append(x)
    return np.stack(out)


def _tiny_tier(folder: Path, vertices: np.ndarray, tier: str = "drop") -> Path:
    from trtm_bench.data import schema
    from trtm_bench.data.shards import write_manifest, write_shard

    n = len(vertices)
    arrays = {schema.VERTICES: vertices.astype(np.float32), schema.SEED: np.arange(n, dtype=np.int64),
              schema.ATTEMPTS: np.ones(n, np.int64), schema.ACTIONS: np.array(["[]"] * n),
              schema.SAMPLE_INDEX: np.arange(n, dtype=np.int64), schema.HEIGHT: np.zeros((n, 4, 4), np.float16),
              schema.DEPTH_U8: np.full((n, 4, 4), 255, np.uint8), schema.SILHOUETTE: np.zeros((n, 4, 4), bool),
              schema.CAMERA: np.zeros((n, 4)), schema.VISIBLE: np.ones((n, 441), bool),
              schema.KEYPOINTS: SQUARE.keypoints, schema.FACES: SQUARE.faces}
    folder.mkdir(parents=True)
    write_shard(folder / "shard-00000.npz", arrays, {"index": 0, "first_sample": 0, "rejected_draws": 0})
    write_manifest(folder, {"tier": tier, "template": "template_square"})
    return folder


def test_comparison_finds_the_shifted_set():
    target = _crumples(16, 0, 0.004)
    result = calibration_comparison({"alike": _crumples(12, 1, 0.004), "higher": _crumples(12, 2, 0.03)}, target,
                                    SQUARE, n_perm=300, n_boot=300)
    assert sorted(result["halves"]["fit"] + result["halves"]["held"]) == list(range(16))
    for half in ("fit", "held"):
        assert result["sets"]["higher"]["halves"][half]["energy"]["p_value"] < 0.01
        assert result["sets"]["alike"]["halves"][half]["energy"]["p_value"] > 0.05
        by_stat = {c["statistic"]: c for c in result["sets"]["higher"]["halves"][half]["statistics"]}
        top = by_stat["top_mm"]
        assert top["difference"] > 10 and top["difference_interval"][0] > 0 and top["p_mann_whitney"] < 0.01
        assert top["simulated"]["ci_low"] <= top["simulated"]["mean"] <= top["simulated"]["ci_high"]
    assert result["target_halves_energy"]["p_value"] > 0.05


def test_calibrate_compare_writes_report(tmp_path):
    from trtm_bench.report.calibration_cli import main

    _write_folder(tmp_path / "target", {f"t{k}": x for k, x in enumerate(_crumples(8, 0, 0.004))})
    _tiny_tier(tmp_path / "before" / "drop", _crumples(6, 1, 0.03))
    _tiny_tier(tmp_path / "before" / "drag", _crumples(6, 4, 0.004), tier="drag")
    _tiny_tier(tmp_path / "after", _crumples(6, 2, 0.004))
    vertices, template, tiers = read_simulated(tmp_path / "before")
    assert vertices.shape == (12, 441, 3) and template.name == "template_square"
    assert sorted(tiers) == ["drag"] * 6 + ["drop"] * 6
    few, _, few_tiers = read_simulated(tmp_path / "before", per_tier=2)
    assert few.shape == (4, 441, 3) and sorted(few_tiers) == ["drag", "drag", "drop", "drop"]
    np.testing.assert_array_equal(few[:2], vertices[:2])
    out = tmp_path / "report"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    rc = main(["calibrate", "compare", str(tmp_path / "before"), str(tmp_path / "after"), "--name", "before",
               "--name", "after", "--measured", str(tmp_path / "target"), "--out", str(out),
               "--n-perm", "200", "--n-boot", "200"])
    assert rc == 0
    assert (out / "keep.txt").read_text() == "mine"
    data = json.loads((out / "calibration.json").read_text())
    assert set(data["sets"]) == {"before", "after"}
    assert set(data["sets"]["before"]["halves"]) == {"fit", "held"}
    assert len(data["values"]["before"]["coverage"]) == 12
    # two tiers: their proportions fitted on the fit half, tested on the held-out one; one tier: none
    mix = data["sets"]["before"]["tier_mix"]
    assert abs(sum(mix["weights"].values()) - 1) < 1e-9 and len(mix["indices"]) >= 6
    assert set(mix["held"]) == {"n_target", "statistics", "energy", "energy_shape"}
    assert "tier_mix" not in data["sets"]["after"]
    md = (out / "calibration.md").read_text()
    assert "## before (12 cloths)" in md and "## after (6 cloths)" in md
    assert "## Tier mix fitted on the fit half" in md and "| before | drag " in md
    assert all(f"| {name} |" in md for name in STATISTICS)
    assert (out / "calibration_hist.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "## Where the edges are short" in md and "| 90-180 |" in md
    assert set(data["strain_by_turn"]) == {"target fit", "target held", "before", "after"}
    assert (out / "calibration_strain_turn.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not list(out.glob(".*.tmp"))
    # a set of another cloth is refused by name
    other = tmp_path / "other"
    _tiny_tier(other, _crumples(3, 3, 0.004))
    manifest = json.loads((other / "manifest.json").read_text())
    manifest["template"] = "larger_square"
    (other / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(DataError, match="larger_square"):
        main(["calibrate", "compare", str(other), "--measured", str(tmp_path / "target"), "--out", str(out)])


def test_the_gap_analysis_refuses_a_meshes_folder_by_name(tmp_path):
    import json

    from trtm_bench.data.shards import DataError
    from trtm_bench.gap.measured import FORMAT, VERSION, load_measured

    (tmp_path / "measured.json").write_text(json.dumps({"format": FORMAT, "version": VERSION, "kind": "meshes",
                                                        "cloth": "template_square", "units": "m"}))
    with pytest.raises(DataError, match="kind.*calibrate compare"):
        load_measured(tmp_path)


def test_mix_subsample_and_grid():
    from trtm_bench.gap.calibration import mix_grid, mix_subsample

    tiers = ["drag"] * 10 + ["fold"] * 4 + ["drop"] * 10
    idx = mix_subsample(tiers, {"drag": 0.5, "fold": 0.0, "drop": 0.5})
    assert idx.tolist() == list(range(10)) + list(range(14, 24))
    # the scarce tier bounds the subsample: 4 fold cloths at 0.2 -> 20 in all
    idx = mix_subsample(tiers, {"drag": 0.4, "fold": 0.2, "drop": 0.4})
    assert [tiers[i] for i in idx].count("fold") == 4 and len(idx) == 20
    assert mix_subsample(["drag"] * 3, {"drag": 0.5, "drop": 0.5}).size == 0
    grid = mix_grid(["drag", "fold", "drop"], 0.1)
    assert len(grid) == 66 and all(abs(sum(w.values()) - 1) < 1e-9 for w in grid)
    with pytest.raises(ValueError, match="step"):
        mix_grid(["drag", "drop"], 0.3)


def test_tier_mix_recovers_the_targets_proportions():
    from trtm_bench.gap.calibration import SHAPE_STATISTICS, cloth_statistics, fit_tier_mix, statistic_matrix

    low, high = _crumples(40, 5, 0.003), _crumples(40, 6, 0.03)
    target = np.concatenate([low[:32], high[:8]])          # 0.8 low, 0.2 high
    stats = statistic_matrix(cloth_statistics(np.concatenate([low[20:], high[20:]]), SQUARE))
    tiers = ["drag"] * 20 + ["drop"] * 20
    target_stats = statistic_matrix(cloth_statistics(target, SQUARE))
    shape = [j for j, s in enumerate(STATISTICS) if s in SHAPE_STATISTICS]
    mix = fit_tier_mix(stats, tiers, target_stats, shape)
    assert abs(mix["weights"]["drag"] - 0.8) <= 0.1 + 1e-9, mix["weights"]
    assert mix["counts"]["drop"] >= 1 and mix["scored"] >= 8
    assert fit_tier_mix(stats[:20], tiers[:20], target_stats, shape) is None   # one tier: nothing to fit
