from __future__ import annotations

import json

import numpy as np
import pytest

from trtm_bench.bench.sim import format_table, run_bench
from trtm_bench.cli import main
from trtm_bench.cloth.simulator import CAN_PROFILE

x86_only = pytest.mark.skipif(not CAN_PROFILE, reason="the kernel profile counts x86 cycles")


def test_bench_sim_reports_ours_per_batch(small_square):
    report = run_bench(batches=(1, 2), episodes=("drop",), peers=(), template=small_square)
    rows = report["episodes"]["drop"]["ours"]
    assert [r["batch"] for r in rows] == [1, 2]
    for r in rows:
        assert r["episodes_per_s"] > 0 and r["unhealthy"] == 0
        assert 0 < r["stats"]["coverage"] <= 1.05
    assert "drop" in format_table(report)


def test_bench_sim_command_writes_json(tmp_path, capsys):
    out = tmp_path / "bench.json"
    assert main(["bench", "sim", "--batch", "1", "--episodes", "fold", "--peers", "", "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    assert report["episodes"]["fold"]["ours"][0]["crossings_max"] == 0
    assert "fold" in capsys.readouterr().out


def test_bench_generate_projects_profiles(tmp_path, monkeypatch):
    from trtm_bench.bench.generate import format_table
    from trtm_bench.bench.generate import run_bench as run_generate

    params = tmp_path / "params.yaml"
    params.write_text("profiles:\n  smoke: {count: 4, batch: 2}\n  paper: {count: 400, batch: 3}\n")
    report = run_generate(batch=2, samples=2, image_size=64, template="smaller_square", params_file=params)
    assert set(report["tiers"]) == {"drag", "fold", "drop"}
    assert report["render_ms_per_image"] > 0
    assert report["projected_hours"]["paper"] > report["projected_hours"]["smoke"] > 0
    assert "profile paper" in format_table(report)
    for r in report["tiers"].values():
        assert r["lanes_speedup"] == r["samples_per_s"] / r["one_lane_samples_per_s"] > 0
    # The paper profile's larger batch is measured at that batch and projected from its own rate.
    assert set(report["at_profile_batch"]) == {"paper"}
    paper = report["at_profile_batch"]["paper"]
    assert paper["batch"] == 3 and all(t["draws"] >= 3 for t in paper["tiers"].values())
    assert report["projected_hours"]["paper"] == 3 * 400 / paper["samples_per_s_all_tiers"] / 3600
    assert report["projected_hours"]["smoke"] == 3 * 4 / report["samples_per_s_all_tiers"] / 3600
    assert "profile paper at its batch 3" in format_table(report)
    # the default model measured beside the model before the calibration, same seeds, same run
    assert report["model"] == {"cloth": "blender_crease", "ranges": "blender_fit"}
    for r in report["tiers"].values():
        assert r["cost_ratio"] == r["baseline_samples_per_s"] / r["samples_per_s"] > 0
    assert report["baseline"]["cloth"] == "symmetric" and "cost per sample against the baseline" in format_table(report)
    flat = run_generate(batch=2, samples=2, image_size=64, template="smaller_square", params_file=params,
                        one_lane=False, profile_batches=False, baseline=None)
    assert "at_profile_batch" not in flat and "baseline" not in flat
    assert flat["projected_hours"]["paper"] == 3 * 400 / flat["samples_per_s_all_tiers"] / 3600


@x86_only
def test_frame_breakdown_splits_a_frame_into_its_parts():
    from trtm_bench.bench.generate import format_table, frame_breakdown
    from trtm_bench.cloth._kernels import SECTIONS

    b = frame_breakdown("smaller_square", samples=2)
    assert set(b) == {"drag", "fold", "drop"}
    for tier, parts in b.items():
        assert abs(sum(parts[name] for name in SECTIONS) - 1.0) < 1e-9
        assert parts["constraints"] > 0 and parts["rebuild"] > 0 and parts["contacts"] > 0
        assert parts["rebuilds_per_frame"] > 0 and parts["frames"] > 0 and parts["thread_ms_per_frame"] > 0
    assert "drop frame (" in format_table({"tiers": {}, "image_size": 8, "render_ms_per_image": 1.0,
                                           "frame_breakdown": b})


@x86_only
def test_profiled_kernel_gives_the_same_results_and_counts_cycles():
    from trtm_bench.cloth import actions
    from trtm_bench.cloth._kernels import SECTIONS
    from trtm_bench.cloth.simulator import ClothSimulator
    from trtm_bench.cloth.templates import get_template
    from trtm_bench.cloth.tiers import initial_state
    from trtm_bench.cloth.trajectory import GripperTrajectory

    tmpl = get_template("smaller_square")
    plain, profiled = ClothSimulator(tmpl), ClothSimulator(tmpl, profile=True)
    xs, trajs = [], []
    for k in range(3):
        rng = np.random.default_rng([5, k])
        x, _ = initial_state(plain, rng)
        xs.append(x)
        trajs.append(actions.sample_drop(x, tmpl, rng)[0])
    x0, traj = np.stack(xs), GripperTrajectory.stack(trajs)
    a, b = plain.run(x0, traj), profiled.run(x0, traj)
    assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.frames, b.frames)
    assert profiled.profiled_frames == int(b.frames.sum()) and profiled.profiled_rebuilds == int(b.rebuilds.sum())
    assert profiled.cycles.min() >= 0 and profiled.cycles[SECTIONS.index("constraints")] > 0
    assert (plain.cycles == 0).all()
    with pytest.raises(ValueError, match="profile=True"):
        plain.profile_summary()
    profiled.reset_profile()
    assert profiled.profiled_frames == 0 and (profiled.cycles == 0).all()


def test_bench_model_reports_each_config(monkeypatch):
    import trtm_bench.bench.model as bm
    from trtm_bench.model.gnn import GNNConfig

    monkeypatch.setitem(bm.CONFIGS, "tiny", GNNConfig(backbone_depth=18, backbone_width=8, image_size=32, width=16,
                                                      encoder_hidden=16, decoder_hidden=16, steps=2))
    report = bm.run_bench(configs=("tiny",), batches=(1, 2), reps=2)
    e = report["configs"]["tiny"]
    assert e["forward_ms_per_image_b1"] > 0 and e["forward_ms_per_image_b2"] > 0 and e["train_samples_per_s"] > 0
    assert "tiny" in bm.format_table(report)


def test_bench_losses_compares_both_forms_on_the_same_inputs():
    from trtm_bench.bench.losses import format_table, run_bench

    report = run_bench(sizes=((1, 16),), points=500, cloud_batch=2, reps=1)
    (r,) = report["rasterize"]
    assert r["batch"] == 1 and r["image_px"] == 16 and r["ours_ms"] > 0 and r["dense_ms"] > 0
    assert r["silhouette_max_abs_diff"] < 1e-5 and r["gradient_max_rel_diff"] < 1e-4
    assert report["chamfer"]["max_abs_diff_mm"] < 1e-9
    assert "soft silhouette batch   1 at  16 px" in format_table(report)
