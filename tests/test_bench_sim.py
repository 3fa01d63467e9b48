from __future__ import annotations

import json

from trtm_bench.bench.sim import format_table, run_bench
from trtm_bench.cli import main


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
    flat = run_generate(batch=2, samples=2, image_size=64, template="smaller_square", params_file=params,
                        one_lane=False, profile_batches=False)
    assert "at_profile_batch" not in flat
    assert flat["projected_hours"]["paper"] == 3 * 400 / flat["samples_per_s_all_tiers"] / 3600


def test_frame_breakdown_splits_a_frame_into_its_parts():
    import numba

    from trtm_bench.bench.generate import frame_breakdown

    threads = numba.get_num_threads()
    b = frame_breakdown("smaller_square", cloths=2)
    assert numba.get_num_threads() == threads      # the one-core measurement gives the threads back
    assert b["constraints_ms"] > 0 and b["rebuilds_per_frame"] > 0 and b["ms_per_rebuild"] > 0
    assert b["constraints_ms"] < b["frame_ms"]
    assert abs(b["constraints_ms"] + b["contacts_ms"] + b["rebuild_ms"] - b["frame_ms"]) < 1e-9


def test_bench_model_reports_each_config(monkeypatch):
    import trtm_bench.bench.model as bm
    from trtm_bench.model.gnn import GNNConfig

    monkeypatch.setitem(bm.CONFIGS, "tiny", GNNConfig(backbone_depth=18, backbone_width=8, image_size=32, width=16,
                                                      encoder_hidden=16, decoder_hidden=16, steps=2))
    report = bm.run_bench(configs=("tiny",), batches=(1, 2), reps=2)
    e = report["configs"]["tiny"]
    assert e["forward_ms_per_image_b1"] > 0 and e["forward_ms_per_image_b2"] > 0 and e["train_samples_per_s"] > 0
    assert "tiny" in bm.format_table(report)
