"""The sim-to-real gap analysis: hide an effect in measured data and require finding it.

The measured folders come from `trtm_bench.bench.gap.write_world`, a rig written independently
of the analysis (it imports nothing from `trtm_bench.gap`): it builds its own modified
ClothParams, shortens the gripper paths itself for slip, and perturbs the rendered depth itself
for the sensor effects, then writes the documented format with json/csv/numpy. Magnitudes are
drawn by seed from realistic ranges (`bench.gap` docstring), with 1 mm depth and keypoint noise.

Tolerances on the recovered magnitude (stated here, asserted below): scale-like physical
parameters (thickness, bending rigidity, warp/weft ratio, friction, air drag, stretch
stiffness) within 25 % of the hidden value; gripper slip within 0.03; depth scale within 0.01
and offset within 0.3 mm; tilt gradients within 0.002 m/m; depth-noise growth within 25 %.
"""

from __future__ import annotations

import ast
import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

from trtm_bench.bench import gap as rig
from trtm_bench.cloth.params import ClothParams
from trtm_bench.data.shards import DataError
from trtm_bench.gap.fit import analyse_paired
from trtm_bench.gap.measured import load_measured

# Six single-cause cases drawn by seed from the ten hidden effects (a seeded permutation).
N_SINGLE = 6
SINGLE = [str(c) for c in np.random.default_rng(2024).permutation(rig.HIDDEN)[:N_SINGLE]]
PHYSICS = ("thickness", "bending", "anisotropy", "friction", "air_drag", "stretch", "gripper_slip")
SENSOR = ("depth_noise", "depth_calibration", "tilt")


def truth(name: str, effect: dict[str, float]) -> tuple[float, ...]:
    """The hidden magnitude in the analysis' parameterisation (test-side arithmetic)."""
    p = ClothParams()
    return {
        "thickness": lambda: (effect["thickness"],),
        "bending": lambda: (p.bend_rigidity_warp * effect["bend_factor"],),
        "anisotropy": lambda: (effect["warp_weft_ratio"],),
        "friction": lambda: (effect["friction"],),
        "air_drag": lambda: (effect["air_drag"],),
        "stretch": lambda: (p.stretch_stiffness * effect["stretch_factor"],),
        "gripper_slip": lambda: (effect["slip"],),
        "depth_noise": lambda: (effect["noise_b"],),
        "depth_calibration": lambda: (effect["depth_scale"], effect["depth_offset_m"]),
        "tilt": lambda: (effect["tilt_x"], effect["tilt_y"]),
    }[name]()


def within_tolerance(name: str, fitted: tuple[float, ...], true: tuple[float, ...]) -> bool:
    if name in ("thickness", "bending", "anisotropy", "friction", "air_drag", "stretch", "depth_noise"):
        return abs(math.log(fitted[0] / true[0])) <= math.log(1.25)
    if name == "gripper_slip":
        return abs(fitted[0] - true[0]) <= 0.03
    if name == "depth_calibration":
        return abs(fitted[0] - true[0]) <= 0.01 and abs(fitted[1] - true[1]) <= 0.0003
    return all(abs(f - t) <= 0.002 for f, t in zip(fitted, true))


@pytest.fixture(scope="module")
def cases(tmp_path_factory):
    """Every seeded case analysed once: name -> (hidden effects, result). One simulation cache for all."""
    cache: dict = {}
    out = {}
    plan = [(f"single_{c}", [c], 10 + k) for k, c in enumerate(SINGLE)]
    plan.append(("null", [], 50))
    rng = np.random.default_rng(77)
    plan.append(("two", [str(rng.choice(PHYSICS)), str(rng.choice(SENSOR))], 60))
    # two linear sensor effects: each fitted alone is biased by the other
    plan.append(("two_sensor", ["depth_calibration", "tilt"], 61))
    # effects outside the library (one optical, one physical): nothing to name, the gap unexplained
    plan += [(f"outside_{c}", [c], 70 + k) for k, c in enumerate(rig.OUTSIDE)]
    for label, names, seed in plan:
        rng = np.random.default_rng(seed)
        hidden = {n: rig.draw_effect(n, rng) for n in names}
        folder = tmp_path_factory.mktemp(label)
        rig.write_world(folder, hidden, seed=seed)
        out[label] = (hidden, analyse_paired(load_measured(folder), cache=cache, progress=False, seed=seed))
    return out


@pytest.mark.parametrize("cause", SINGLE)
def test_hidden_cause_is_named_first_with_its_magnitude(cases, cause):
    hidden, result = cases[f"single_{cause}"]
    assert result.named, f"{cause} hidden, nothing named"
    assert result.named[0] == cause, f"{cause} hidden, {result.named} named"
    fit = result.named_fit(cause)
    true = truth(cause, hidden[cause])
    assert within_tolerance(cause, tuple(fit.values), true), f"{cause}: fitted {fit.values}, hidden {true}"
    assert fit.significant and fit.gain_low > 0, "the held-out gain must be significant"
    assert result.errors["extended"]["nll_per_episode"] < result.errors["baseline"]["nll_per_episode"]


def test_null_case_names_nothing(cases):
    _, result = cases["null"]
    assert result.named == []
    assert len(result.rounds) == 1 and not any(f.significant for f in result.rounds[0])


def test_named_causes_explain_most_of_the_excess_and_the_null_has_none(cases):
    """The true model of the null world sits on its noise floor; a cause hidden and named explains most of what
    the model before it lacked."""
    _, null = cases["null"]
    excess = null.extras["heldout_excess_over_noise_floor"]
    values = null.adequacy["observables"]["depth"]["values"] + null.adequacy["observables"]["keypoints"]["values"]
    assert abs(excess["nats_per_round"][0]) < 0.05 * values, excess
    for label, (hidden, result) in cases.items():
        for rnd in result.rounds:
            for f in rnd:
                if f.named and f.name in hidden:
                    assert f.share > 0.5, (label, f.name, f.share)


def test_null_case_is_explained_down_to_its_noise(cases):
    _, result = cases["null"]
    assert result.unexplained is False
    gof = result.adequacy
    assert all(r["ratio"] < 1.1 for r in gof["observables"].values())
    assert not gof["observables"]["depth"]["whiteness"]["structured"]
    assert gof["unexplained_episodes"] == []


def test_a_sensor_effect_outside_the_library_names_nothing_and_is_unexplained(cases):
    """Fringes look like extra depth noise to the likelihood, but they are not white: the noise cause is
    refused for a structured residual, nothing is named, and the verdict says where the residual sits."""
    _, result = cases["outside_stripes"]
    assert result.named == [], f"stripes (outside the library) hidden, {result.named} named"
    noise = next(f for f in result.rounds[0] if f.name == "depth_noise")
    assert noise.gain_low > 0 and not noise.significant and "structured" in noise.refused
    assert result.unexplained is True
    gof = result.adequacy
    assert gof["unexplained_observables"] == ["depth"] and gof["observables"]["depth"]["whiteness"]["structured"]
    assert gof["where"]["pattern"] == "periodic"
    assert set(gof["unexplained_episodes"]) == {e["episode"] for e in gof["episodes"] if e["depth"].get("values")}


def test_a_physical_effect_outside_the_library_names_nothing_and_is_unexplained(cases):
    """A shrunk cloth: stretch stiffness buys a significant but small part of the misfit; it is refused as a
    partial stand-in, nothing is named, and the model does not reach the noise."""
    hidden, result = cases["outside_shrinkage"]
    assert result.named == [], f"shrinkage (outside the library) hidden, {result.named} named"
    partial = [f for f in result.rounds[0] if "partial stand-in" in f.refused]
    assert partial and all(f.gain_low > 0 and f.share < 0.1 for f in partial)
    assert result.unexplained is True
    gof = result.adequacy
    assert {"keypoints", "tracks"} <= set(gof["unexplained_observables"])
    assert gof["observables"]["keypoints"]["ratio"] > 3


@pytest.mark.parametrize("case", ["two", "two_sensor"])
def test_two_hidden_effects_are_both_named(cases, case):
    hidden, result = cases[case]
    assert set(result.named) == set(hidden), f"hidden {sorted(hidden)}, named {result.named}"
    for name in hidden:
        assert within_tolerance(name, tuple(result.named_fit(name).values), truth(name, hidden[name]))


def test_false_positive_rate_at_most_five_percent(cases):
    trials = false = 0
    for hidden, result in cases.values():
        for name in rig.HIDDEN:
            if name not in hidden:
                trials += 1
                false += name in result.named
    assert trials >= 60
    assert false / trials <= 0.05, f"{false} false namings in {trials}"


def test_rig_is_independent_of_the_analysis():
    """The rig's module imports nothing of `trtm_bench.gap`; only the sweep runner calls the analysis."""
    tree = ast.parse(Path(rig.__file__).read_text())

    def gap_imports(node) -> list[str]:
        found = [n.module for n in ast.walk(node) if isinstance(n, ast.ImportFrom)]
        found += [a.name for n in ast.walk(node) if isinstance(n, ast.Import) for a in n.names]
        return [m for m in found if m and m.startswith("trtm_bench.gap")]

    top = [n for n in tree.body if isinstance(n, (ast.Import, ast.ImportFrom))]
    assert not [m for n in top for m in gap_imports(n)]
    for fn in (n for n in tree.body if isinstance(n, ast.FunctionDef) and n.name != "run_bench"):
        assert not gap_imports(fn), fn.name


# --- the format ------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def world(tmp_path_factory):
    folder = tmp_path_factory.mktemp("world")
    rig.write_world(folder, {}, seed=3)
    return folder


def _copy(src: Path, dst: Path) -> Path:
    import shutil
    shutil.copytree(src, dst)
    return dst


def test_importer_reads_the_documented_format(world):
    m = load_measured(world)
    assert m.kind == "paired" and len(m) == 16 and m.template.n_vertices == 121
    e = m.episodes[0]
    assert e.heights_m.shape == (64, 64) and np.isfinite(e.heights_m).any()
    assert e.initial_vertices_m.shape == (121, 3) and e.keypoints_m.shape == (9, 3)
    assert e.tracks_m.shape[1:] == (9, 3) and e.camera.camera_height == rig.CAMERA_HEIGHT_M
    assert m.depth_sigma_m == rig.DEPTH_SIGMA_M and {x.split for x in m.episodes} == {"train", "test"}


def test_encoded_png_images_decode_to_metres(tmp_path, world):
    rig.write_world(tmp_path / "png", {}, seed=3, depth_png=True)
    a, b = load_measured(world), load_measured(tmp_path / "png")
    ha, hb = a.episodes[4].heights_m, b.episodes[4].heights_m
    both = np.isfinite(ha) & np.isfinite(hb)
    assert (np.isfinite(ha) == np.isfinite(hb)).all()
    assert np.abs(ha[both] - hb[both]).max() <= 0.5 / 1700 + 1e-6


@pytest.mark.parametrize("breakage, file, field", [
    (lambda d: _edit_json(d / "measured.json", kind="both"), "measured.json", "kind"),
    (lambda d: _edit_json(d / "measured.json", cloth={"shape": "circle"}), "measured.json", "cloth"),
    (lambda d: _edit_json(d / "measured.json", depth={"quantity": "furlongs"}), "measured.json", "depth.quantity"),
    (lambda d: _edit_label(d, "initial_vertices_m", [[0, 0, 0]]), "labels/hang00.json", "initial_vertices_m"),
    (lambda d: _edit_label(d, "action", {"grippers": [{"vertices": [999], "positions_m": [[0, 0, 0]],
                                                       "active": [True]}]}), "labels/hang00.json",
     "action.grippers[0].vertices"),
    (lambda d: _edit_label(d, "tracks", {"frames": [5, 3], "xyz_m": []}), "labels/hang00.json", "tracks.frames"),
    (lambda d: np.save(d / "depth" / "hang00.npy", np.zeros((3, 4), np.float32)), "depth/hang00.npy", "shape"),
    (lambda d: _drop_column(d, "labels"), "episodes.csv", "labels"),
])
def test_importer_rejects_a_malformed_folder_naming_file_and_field(tmp_path, world, breakage, file, field):
    folder = _copy(world, tmp_path / "broken")
    breakage(folder)
    with pytest.raises(DataError) as err:
        load_measured(folder)
    assert file in str(err.value) and f"'{field}'" in str(err.value), str(err.value)


def _edit_json(path: Path, **changes) -> None:
    data = json.loads(path.read_text()); data.update(changes); path.write_text(json.dumps(data))


def _edit_label(folder: Path, key, value) -> None:
    _edit_json(folder / "labels" / "hang00.json", **{key: value})


def _drop_column(folder: Path, column: str) -> None:
    rows = list(csv.DictReader((folder / "episodes.csv").open()))
    with (folder / "episodes.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, [c for c in rows[0] if c != column]); w.writeheader()
        for r in rows:
            r.pop(column); w.writerow(r)


# --- statistics, extension, command line, unpaired ------------------------------------------
def _blobs(rng: np.random.Generator, n: int, px: int = 64, offset: float = 0.0) -> np.ndarray:
    """Random crumpled-looking height images: a square footprint with Gaussian bumps (test-side)."""
    rows, cols = np.mgrid[0:px, 0:px]
    out = np.full((n, px, px), -np.inf)
    for i in range(n):
        h = np.full((px, px), 0.0025)
        for _ in range(4):
            r, c, s, a = rng.uniform(16, 48), rng.uniform(16, 48), rng.uniform(3, 8), rng.uniform(0.005, 0.03)
            h += a * np.exp(-((rows - r) ** 2 + (cols - c) ** 2) / (2 * s * s))
        lo, hi = int(rng.integers(8, 14)), int(rng.integers(50, 56))
        out[i, lo:hi, lo:hi] = h[lo:hi, lo:hi] + offset + rng.normal(0, 0.0005, (hi - lo, hi - lo))
    return out


def test_statistics_bank_finds_a_depth_offset_and_not_a_null():
    from trtm_bench.gap.statistics import STATISTICS, bank, compare

    rng = np.random.default_rng(5)
    sim = bank(_blobs(rng, 16), 0.005)
    same = compare(bank(_blobs(rng, 16), 0.005), sim, rng, n_boot=500, n_perm=500)
    shifted = compare(bank(_blobs(rng, 16, offset=0.004), 0.005), sim, rng, n_boot=500, n_perm=500)
    assert sim.shape == (16, len(STATISTICS))
    assert not any(c.significant for c in same)
    flat = next(c for c in shifted if c.statistic == "flat_level_m")
    assert flat.significant and flat.low < 0.004 < flat.high + 0.001


def test_extension_files_are_read_by_the_simulator_and_back(tmp_path):
    from trtm_bench.gap.extend import load_extension, write_extension
    from trtm_bench.gap.forward import ModelSpec

    spec = ModelSpec(ClothParams(thickness=0.0031, friction=0.25), slip=0.1, depth_scale=0.02, tilt_y=-0.01,
                     noise_b=0.004)
    paths = write_extension(tmp_path, spec, ["thickness", "friction"], depth_sigma_m=0.001)
    assert ClothParams.load(paths["cloth_params"]) == spec.params
    assert load_extension(paths["extension"]) == spec


def test_command_writes_report_json_figures_and_extension(tmp_path, world):
    import argparse

    from trtm_bench.gap.cli import register

    parser = argparse.ArgumentParser()
    register(parser.add_subparsers(dest="verb"))
    args = parser.parse_args(["gap", "--measured", str(world), "--out", str(tmp_path / "out"),
                              "--causes", "depth_calibration,tilt,depth_noise"])
    assert args.func(args) == 0
    data = json.loads((tmp_path / "out" / "gap.json").read_text())
    assert data["named_causes"] == [] and data["kind"] == "paired"
    assert data["unexplained"] is False and data["goodness_of_fit"]["observables"]["depth"]["values"] > 0
    for name in ("gap.md", "gap_ranking.png", "gap_residuals.png", "gap_unexplained.png", "cloth_params.yaml",
                 "extension.yaml"):
        assert (tmp_path / "out" / name).stat().st_size > 0
    md = (tmp_path / "out" / "gap.md").read_text()
    assert "No gap:" in md and "**Unexplained: no.**" in md
    assert ClothParams.load(tmp_path / "out" / "cloth_params.yaml") == ClothParams()


def _unpaired_folder(folder: Path, heights: np.ndarray, tier: str) -> Path:
    """An unpaired measured folder of height images `[N, H, W]` m (NaN off the cloth) of the 11 x 11 0.3 m square."""
    (folder / "depth").mkdir(exist_ok=True)
    lines = ["episode_id,depth,labels,split,tier"]
    for i, img in enumerate(heights):
        np.save(folder / "depth" / f"m{i}.npy", np.asarray(img, np.float32))
        lines.append(f"m{i},depth/m{i}.npy,,,")
    (folder / "episodes.csv").write_text("\n".join(lines) + "\n")
    (folder / "measured.json").write_text(json.dumps({
        "format": "trtm-bench-measured", "version": 1, "kind": "unpaired",
        "cloth": {"shape": "square", "side_m": 0.30, "resolution": 11}, "depth": {"quantity": "height_m"},
        "tier": tier}))
    return folder


def test_unpaired_analysis_runs_on_a_measured_folder(tmp_path):
    """Measured images: the drop cloths the analysis simulates itself (seed 0's plan: seeds 0-7),
    rendered and raised by a hidden 4 mm offset, so the offset is the only difference. (At other
    seeds, 8 drop cloths differ from 8 others by up to ~10 mm in mean height, one tall pile
    deciding: more than the offset; telling a cause from that spread is the sweep's job.)"""
    from trtm_bench.cloth.simulator import ClothSimulator
    from trtm_bench.cloth.templates import square
    from trtm_bench.cloth.tiers import simulate_tier
    from trtm_bench.gap.unpaired import analyse_unpaired
    from trtm_bench.render.depth import render_heights
    from trtm_bench.render.registration import register

    t = square(0.30, 11, "square_0.3m_11")
    verts = simulate_tier(ClothSimulator(t), "drop", list(range(8))).vertices
    h = render_heights(verts, t.faces, register(verts, t, 64))
    _unpaired_folder(tmp_path, np.where(np.isfinite(h), h + 0.004, np.nan), "drop")
    result = analyse_unpaired(load_measured(tmp_path), n_sim=8, image_px=64, causes=["depth_calibration"],
                              progress=False, n_boot=500)
    mean = next(c for c in result.comparisons if c.statistic == "height_mean_m")
    assert mean.difference > 0.002  # the hidden offset raises every height
    assert result.fits[0].name == "depth_calibration" and 0.002 < result.fits[0].values[1] < 0.006


def test_unpaired_simulated_set_follows_the_named_tier_ranges(tmp_path):
    """`gap --tier-ranges`: the unpaired analysis crumples its simulated cloths with the named ranges (drag
    lifts up to 0.30 m under blender_fit, 0.15 m under paper), and `--cloth-model` sets its baseline."""
    from trtm_bench.cloth.params import cloth_model
    from trtm_bench.cloth.tiers import tier_ranges
    from trtm_bench.gap.forward import ModelSpec
    from trtm_bench.gap.unpaired import DistributionSimulator, UnpairedAnalysis

    measured = load_measured(_unpaired_folder(tmp_path, np.full((4, 32, 32), 0.01), "drag"))
    spec = ModelSpec()
    paper = DistributionSimulator(measured, 2, 32, progress=False).heights(spec)
    fitted = DistributionSimulator(measured, 2, 32, progress=False, ranges=tier_ranges("blender_fit")).heights(spec)
    assert paper.shape == fitted.shape and not np.allclose(np.nan_to_num(paper), np.nan_to_num(fitted))
    analysis = UnpairedAnalysis(measured, ModelSpec(params=cloth_model("blender_fit")), n_sim=2, image_px=32,
                                progress=False, ranges=tier_ranges("blender_fit"))
    assert analysis.base.params.rest_scale == pytest.approx(0.957) and analysis.sim.ranges == tier_ranges("blender_fit")


@pytest.mark.slow
def test_sweep_confusion_matrix_and_false_positive_rate():
    """More seeds and magnitudes: every cause three times, two-effect and null cases (the benchmark)."""
    report = rig.run_bench(seeds=3, pairs=4, nulls=4)
    print(rig.format_table(report))
    assert report["false_positive_rate"] <= 0.05
    assert report["first_correct"] >= 0.9


def test_a_written_extension_is_the_model_generation_simulates(tmp_path):
    from trtm_bench.cloth.params import ClothParams
    from trtm_bench.gap.extend import generation_model, write_extension
    from trtm_bench.gap.forward import ModelSpec
    from trtm_bench.render.sensor import Calibration

    spec = ModelSpec(ClothParams(thickness=0.008), slip=0.12, depth_scale=-0.05, depth_offset_m=0.002, tilt_y=0.01)
    paths = write_extension(tmp_path, spec, ["thickness", "gripper_slip"])
    model = generation_model(extension=paths["extension"])
    assert model["params"].thickness == 0.008 and model["slip"] == 0.12
    assert model["calibration"] == Calibration(scale=-0.05, offset_m=0.002, tilt_x=0.0, tilt_y=0.01)
    assert generation_model(cloth_params=paths["cloth_params"])["params"].thickness == 0.008
    assert generation_model() == {"params": ClothParams(), "slip": 0.0, "calibration": Calibration()}
    with pytest.raises(ValueError, match="give one"):
        generation_model(paths["cloth_params"], paths["extension"])


def test_unpaired_names_the_significant_cause_not_the_largest_gain():
    """A cause of larger held-out gain whose interval reaches 0 is not named, nor does it make the extension."""
    from trtm_bench.gap.unpaired import UnpairedFit, UnpairedResult, choose_named

    loose = UnpairedFit("anisotropy", ["warp_weft_ratio"], [""], [0.07], 3.7, 2.14, -0.04, 4.24, significant=False)
    sure = UnpairedFit("depth_calibration", ["depth_scale", "depth_offset"], ["", "m"], [0.1, 0.001], 1.8, 2.03,
                       0.17, 4.0, significant=True)
    assert choose_named([loose, sure]) is sure
    assert choose_named([loose]) is None
    result = UnpairedResult("unpaired", [], [loose, sure], ["depth_calibration"], None, None, 10, 6, 180, 0.05,
                            np.zeros((10, 1)), np.zeros((6, 1)))
    assert result.named_fit("depth_calibration") is sure
    with pytest.raises(KeyError, match="tilt"):
        result.named_fit("tilt")
