from __future__ import annotations

import argparse
import json
import math
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from trtm_bench.cloth.templates import square
from trtm_bench.eval import metrics as M
from trtm_bench.eval.bootstrap import bootstrap_mean, bootstrap_paired_difference
from trtm_bench.render.registration import template_unit_m

RELEASE = Path(__file__).resolve().parents[3] / "shared" / "trtm_release"
needs_release = pytest.mark.skipif(not (RELEASE / "template_square").is_dir(), reason="TRTM release sample not here")


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    """Tiny models on a shared machine: one intra-op thread is ~100x faster than two fighting for cores."""
    saved = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(saved)


def _flat_m():
    t = square()
    return t, t.vertices_rest.copy()


# --- metrics on cases known by hand ----------------------------------------------------------------
def test_vertex_position_error_of_a_3mm_shift():
    t, x = _flat_m()
    shifted = x + np.array([0.003, 0.0, 0.0])
    vis = np.ones((1, t.n_vertices), dtype=bool)
    m = M.vertex_metrics(shifted[None], vis, x[None], vis)
    assert float(m.position_mm[0]) == pytest.approx(3.0, abs=1e-9)
    assert float(m.flag_pct[0]) == 0.0
    # Eq. 9's L1 norm sums over x, y, z; the authors' code averages over them too
    diag = x + 0.001
    assert float(M.position_error_mm(diag[None], x[None])[0]) == pytest.approx(3.0, abs=1e-9)
    assert float(M.position_error_mm(diag[None], x[None], coordinate_mean=True)[0]) == pytest.approx(1.0, abs=1e-9)


def test_flag_error_two_of_eight_wrong_is_25_percent():
    gt = np.array([[1, 1, 0, 0, 1, 0, 1, 0]], dtype=bool)
    pred = gt.copy()
    pred[0, [1, 6]] = ~pred[0, [1, 6]]
    assert float(M.flag_error(pred, gt)[0]) == pytest.approx(25.0)
    # only the flagged entries count: 1 wrong of 4 known
    known = np.array([[1, 1, 1, 1, 0, 0, 0, 0]], dtype=bool)
    assert float(M.flag_error(pred, gt, known)[0]) == pytest.approx(25.0)
    assert math.isnan(float(M.flag_error(pred, gt, np.zeros_like(known))[0]))


def test_silhouette_error_of_half_overlapping_squares():
    gt = np.zeros((1, 40, 40), dtype=bool)
    gt[0, 10:20, 10:20] = True                       # 100 px
    half = np.zeros_like(gt)
    half[0, 10:20, 15:25] = True                     # overlaps 50 px, 50 px outside
    assert float(M.silhouette_error(half, gt)[0]) == pytest.approx(100.0)   # (50 + 50) / 100
    inside = np.zeros_like(gt)
    inside[0, 10:20, 10:15] = True                   # half the square, nothing outside
    assert float(M.silhouette_error(inside, gt)[0]) == pytest.approx(50.0)
    assert float(M.silhouette_error(gt, gt)[0]) == 0.0
    assert float(M.silhouette_similarity(inside, gt)[0]) == pytest.approx(0.5)
    soft = gt.astype(float) * 0.5                    # Eq. 11 on soft silhouettes: 100 * 0.25 / 100
    assert float(M.silhouette_error(soft, gt)[0]) == pytest.approx(25.0)


def test_chamfer_of_known_point_sets():
    pred = np.array([[[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]])
    points = np.array([[[0.0, 0.0, 0.0], [0.003, 0.004, 0.0], [1.0, 0.0, 0.0], [9.0, 9.0, 9.0]]])
    mask = np.array([[True, True, True, False]])     # the last point is padding
    # squared distances 0, 25e-6, 0 -> mean 25e-6 / 3 -> root in mm
    assert float(M.chamfer_mm(points, pred, mask)[0]) == pytest.approx(math.sqrt(25.0 / 3.0))
    assert float(M.chamfer_mm(points[:, :3], pred)[0]) == pytest.approx(math.sqrt(25.0 / 3.0))
    assert math.isnan(float(M.chamfer_mm(points, pred, np.zeros((1, 4), dtype=bool))[0]))


def test_chamfer_equals_the_dense_distance_matrix():
    rng = np.random.default_rng(3)
    points, pred = rng.normal(size=(3, 500, 3)), rng.normal(size=(3, 40, 3))
    mask = rng.random((3, 500)) < 0.7
    d2 = ((points[:, :, None] - pred[:, None]) ** 2).sum(-1).min(-1)
    dense = 1000.0 * np.sqrt((d2 * mask).sum(-1) / mask.sum(-1))
    np.testing.assert_allclose(M.chamfer_mm(points, pred, mask).numpy(), dense, rtol=1e-12)


def test_corner_swapped_keypoints_score_zero_with_symmetry():
    t, x = _flat_m()
    sym = M.square_symmetries(t.n_vertices)
    gt = x[sym[1].numpy()]                           # the same cloth with its corners renamed
    gt_vis = np.zeros(t.n_vertices, dtype=bool)
    gt_vis[gt[:, 0] > 0.1] = True                    # flags follow the geometry
    pred_vis = np.zeros(t.n_vertices, dtype=bool)
    pred_vis[x[:, 0] > 0.1] = True
    kp = t.keypoints
    with_sym = M.keypoint_metrics(x[None], pred_vis[None], gt[kp][None], gt_vis[kp][None], kp, sym)
    assert float(with_sym.position_mm[0]) == pytest.approx(0.0, abs=1e-9)
    assert float(with_sym.flag_pct[0]) == 0.0
    assert int(with_sym.symmetry[0]) != 0
    plain = M.keypoint_metrics(x[None], pred_vis[None], gt[kp][None], gt_vis[kp][None], kp, None)
    assert float(plain.position_mm[0]) > 100.0
    assert float(M.vertex_metrics(x[None], pred_vis[None], gt[None], gt_vis[None], sym).position_mm[0]) < 1e-9


def test_keypoint_positions_only_where_labelled():
    t, x = _flat_m()
    kp = t.keypoints
    gt = x[kp].copy() + np.array([0.0, 0.0, 0.002])  # 2 mm higher
    gt[[0, 4]] = np.nan                               # hidden: no 3D position
    vis = np.ones(9, dtype=bool)
    vis[[0, 4]] = False
    m = M.keypoint_metrics(x[None], np.ones((1, t.n_vertices), bool), gt[None], vis[None], kp, None)
    assert float(m.position_mm[0]) == pytest.approx(2.0)
    assert float(m.flag_pct[0]) == pytest.approx(200.0 / 9.0)
    none = np.full((1, 9, 3), np.nan)
    assert math.isnan(float(M.keypoint_metrics(x[None], np.ones((1, t.n_vertices), bool), none, vis[None], kp,
                                               M.square_symmetries(t.n_vertices)).position_mm[0]))


def test_t_loss_reproduces_the_papers_row():
    # Table 1, T_simu: L_key,p 12.6, L_sil 5.8, L_cham 7.3 -> T_loss 19.2
    assert float(M.t_loss(torch.tensor([12.6]), torch.tensor([5.8]), torch.tensor([7.3]))[0]) == pytest.approx(19.15)
    assert math.isnan(float(M.t_loss([float("nan")], [1.0], [1.0])[0]))


def test_coverage_of_a_known_footprint():
    sil = np.zeros((1, 50, 50), dtype=bool)
    sil[0, :10, :10] = True                          # 100 px of 1 cm^2
    assert float(M.coverage(sil, 0.01, 0.02)[0]) == pytest.approx(0.5)
    with pytest.raises(ValueError, match="pixel_m"):
        M.coverage(sil, 0.0, 0.02)


def test_shape_mismatch_is_an_error():
    with pytest.raises(ValueError, match="differ"):
        M.flag_error(np.zeros((1, 9), bool), np.zeros((1, 8), bool))
    with pytest.raises(ValueError, match="differ"):
        M.silhouette_error(np.zeros((1, 4, 4)), np.zeros((1, 5, 5)))


# --- bootstrap --------------------------------------------------------------------------------------
def test_bootstrap_contains_the_mean_and_shrinks_with_n():
    rng = np.random.default_rng(0)
    small = bootstrap_mean(rng.normal(10.0, 2.0, 10), seed=1)
    large = bootstrap_mean(rng.normal(10.0, 2.0, 1000), seed=1)
    for iv in (small, large):
        assert iv.ci_low <= iv.mean <= iv.ci_high
    assert (large.ci_high - large.ci_low) < 0.5 * (small.ci_high - small.ci_low)
    assert abs(large.mean - 10.0) < 0.3
    withnan = bootstrap_mean([1.0, float("nan"), 3.0])
    assert withnan.n == 2 and withnan.mean == pytest.approx(2.0)
    assert bootstrap_mean([float("nan")]).mean is None
    assert bootstrap_mean([1.0, 2.0], seed=3) == bootstrap_mean([1.0, 2.0], seed=3)   # seeded
    d = bootstrap_paired_difference([2.0, 3.0, 4.0], [1.0, 2.0, 3.0])
    assert (d.mean, d.ci_low, d.ci_high) == pytest.approx((1.0, 1.0, 1.0))


# --- the evaluation driver --------------------------------------------------------------------------
class FixedModel(torch.nn.Module):
    """Answers a fixed mesh (template units) whatever the image."""

    def __init__(self, mesh_tu: torch.Tensor) -> None:
        super().__init__()
        self.mesh = mesh_tu

    def forward(self, images):
        return self.mesh.expand(images.shape[0], -1, -1)


class _Cfg:
    image_size = 32


@needs_release
def test_ground_truth_as_prediction_scores_its_floor_on_blender_samples():
    """The frames line up: the true mesh scores 0 mm, a 3 mm shift 3 mm, and the pixel-wise
    losses only their rendering and sampling floor (which the paper's numbers include too)."""
    from trtm_bench.data.release import load_trtm_release
    from trtm_bench.eval.evaluate import SOURCES, _release_batches, evaluate_source

    ds = load_trtm_release(RELEASE, "template_square", kind="simu", split="test", image_size=552)
    ds.indices = ds.indices[:1]
    t = square()
    gt_tu = torch.as_tensor(ds[0]["vertices"].numpy() / template_unit_m(t), dtype=torch.float32)
    unit = template_unit_m(t)
    batches = lambda: _release_batches(ds, SOURCES["T_blender"], "test", 1, None)  # noqa: E731
    exact = evaluate_source(FixedModel(gt_tu[None]), _Cfg(), batches(), unit, 1, progress=False)[0]
    assert exact["L_vtx_p"] == pytest.approx(0.0, abs=0.01) and exact["L_key_p"] == pytest.approx(0.0, abs=0.01)
    assert exact["L_vtx_f"] == 0.0 and exact["L_key_f"] == 0.0
    assert 0.0 < exact["L_sil"] < 2.5
    assert 4.0 < exact["L_cham"] < 7.0     # a 15 mm vertex grid: ~6 mm from a surface point to its nearest vertex
    assert exact["T_loss"] == pytest.approx(exact["L_key_p"] + 0.5 * exact["L_sil"] + 0.5 * exact["L_cham"])
    shift = gt_tu + torch.tensor([0.003 / unit, 0.0, 0.0])
    moved = evaluate_source(FixedModel(shift[None]), _Cfg(), batches(), unit, 1, progress=False)[0]
    assert moved["L_vtx_p"] == pytest.approx(3.0, abs=0.01)


@pytest.fixture(scope="module")
def tiny_world(tmp_path_factory):
    """A tiny generated set, a random tiny model's checkpoint, a 2+2 image release copy, and labels."""
    from trtm_bench.data.generate import generate_tier
    from trtm_bench.model.gnn import GNNConfig, TemplateGNN
    from trtm_bench.model.train import TrainConfig, save_checkpoint

    root = tmp_path_factory.mktemp("eval")
    generate_tier("drag", 4, root / "set" / "drag", shard_size=4, batch=4, progress=False, image_size=32)
    cfg = GNNConfig(backbone_depth=18, backbone_width=8, image_size=32, width=16, encoder_hidden=16,
                    decoder_hidden=16, steps=2)
    torch.manual_seed(0)
    model = TemplateGNN(cfg)
    save_checkpoint(root / "best.pt", model, torch.optim.Adam(model.parameters()), 0, 1.0, cfg, TrainConfig())
    release = root / "release"
    if (RELEASE / "template_square").is_dir():
        files = {"simu": ("simu_depth.png", "simu_mesh.txt"), "real": ("real_depth.png", "real_color.png")}
        for kind, suffixes in files.items():
            dst = release / "template_square" / kind / "test"
            dst.mkdir(parents=True)
            for i in range(2):
                for s in suffixes:
                    shutil.copyfile(RELEASE / "template_square" / kind / "test" / f"{i:06d}.{s}", dst / f"{i:06d}.{s}")
        _label(release / "template_square" / "real" / "test", root / "labels" / "template_square")
    return root


def _label(images: Path, out: Path) -> None:
    """Labels for image 0 only (as a person would place them: on cloth pixels), imported for real."""
    from trtm_bench.data.labels import RawLabel, import_labels, read_depth, write_trtm

    depth = read_depth(images / "000000.real_depth.png")
    rows, cols = np.nonzero(depth != 255)
    pick = np.linspace(0, len(rows) - 1, 9).astype(int)
    xy = np.stack([cols[pick] + 0.5, rows[pick] + 0.5], axis=1).astype(float)
    visible = np.array([1, 1, 1, 0, 1, 1, 0, 1, 1], dtype=bool)
    xy[~visible] = np.nan
    src = out.parent / "raw"
    src.mkdir(parents=True)
    write_trtm(src, [RawLabel("000000.real_color.png", xy, visible, None, "test")])
    import_labels(src, "trtm", images, out, cloth="template_square", progress=False)


def _cli(argv: list[str]) -> int:
    from trtm_bench.eval.cli import register as register_evaluate
    from trtm_bench.report.cli import register as register_report

    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers(dest="command", required=True)
    register_evaluate(sub)
    register_report(sub)
    args = parser.parse_args(argv)
    return args.func(args)


def test_evaluate_writes_json_that_report_turns_into_tables(tiny_world, tmp_path, capsys):
    from trtm_bench.eval.evaluate import SOURCES
    from trtm_bench.report.tables import TABLE2_ROWS

    has_release = (tiny_world / "release").is_dir()
    common = ["--checkpoint", str(tiny_world / "best.pt"), "--synthetic", str(tiny_world / "set"), "--split", "all",
              "--image-size", "48"]
    if has_release:
        common += ["--release", str(tiny_world / "release"), "--labels", str(tiny_world / "labels")]
    results = tmp_path / "results"
    assert _cli(["evaluate", "--variant", "synthetic_trained", "--out", str(results / "a.json")] + common) == 0
    assert _cli(["evaluate", "--variant", "no_test_aug", "--no-test-aug", "--sources", "T_simu,T_real",
                 "--limit", "3", "--out", str(results / "b.json")] + common) == 0
    assert json.loads((results / "b.json").read_text())["sources"]["T_simu"]["n_samples"] == 3
    res = json.loads((results / "a.json").read_text())
    assert res["schema"] == "trtm-bench/evaluation" and res["variant"] == "synthetic_trained"
    assert res["test_rotations"] == 8 and len(res["checkpoint"]["sha256"]) == 64
    assert list(res["sources"]) == list(SOURCES)
    simu = res["sources"]["T_simu"]
    assert simu["available"] and simu["n_samples"] == 4 and len(simu["samples"]) == 4
    for k in M.METRICS:
        cell = simu["metrics"][k]
        assert cell["missing"] is None and cell["n"] == 4 and cell["ci_low"] <= cell["mean"] <= cell["ci_high"]
    assert "--release" in res["sources"]["Sq_s"]["missing"] or not res["sources"]["Sq_s"]["available"]
    if has_release:
        real = res["sources"]["T_real"]
        assert real["n_samples"] == 2 and real["labelled"] == 1
        assert real["metrics"]["L_vtx_p"]["mean"] is None and "mesh" in real["metrics"]["L_vtx_p"]["missing"]
        assert real["metrics"]["L_key_p"]["n"] == 1 and real["metrics"]["L_sil"]["n"] == 2
        unlabelled = next(s for s in real["samples"] if s["id"].endswith("000001"))
        assert unlabelled["L_key_p"] is None and unlabelled["L_sil"] is not None
        assert res["sources"]["T_blender"]["metrics"]["L_vtx_p"]["n"] == 2
    capsys.readouterr()

    out = tmp_path / "reports"
    assert _cli(["report", "tables", "--results", str(results), "--out", str(out)]) == 0
    for name in ("table1", "table2"):
        for ext in ("md", "csv", "tex"):
            assert (out / f"{name}.{ext}").stat().st_size > 0
    t1 = (out / "table1.md").read_text()
    rows = [r for r in t1.splitlines() if r.startswith(("| L_", "| T_loss"))]
    assert len(rows) == len(M.METRICS)
    cell = re.compile(r"^(-?\d+\.\d \[-?\d+\.\d, -?\d+\.\d\]|missing \[[a-z]\])$")
    for r in rows:
        cells = [c.strip() for c in r.strip("|").split("|")][1:]
        ours = cells[0::2]
        assert len(ours) == len(SOURCES) and all(cell.match(c) for c in ours), r
    assert "10.5" in rows[0] and "39.8" in rows[-1]          # the paper's values beside ours
    t2 = (out / "table2.md").read_text()
    for _, label in TABLE2_ROWS:
        assert f"| {label} |" in t2
    assert "no evaluation of variant 'no_attention'" in t2
    import pandas as pd

    df = pd.read_csv(out / "table2.csv")
    assert len(df) == len(TABLE2_ROWS) * 4
    sil = df[(df.variant == "no_test_aug") & (df.metric == "L_sil")].iloc[0]
    assert (not math.isnan(sil.ours_mean)) == has_release and not math.isnan(sil.diff_n)



def test_position_errors_follow_the_papers_convention_and_tables_refuse_a_mix(tiny_world, tmp_path):
    # default: mean over points and x, y, z (the authors' code); --xyz-sum: Eq. 9 as printed, 3x that
    common = ["--checkpoint", str(tiny_world / "best.pt"), "--synthetic", str(tiny_world / "set"), "--split", "all",
              "--sources", "T_simu", "--no-test-aug"]
    mean_dir, sum_dir = tmp_path / "mean", tmp_path / "sum"
    assert _cli(["evaluate", "--variant", "synthetic_trained", "--out", str(mean_dir / "a.json")] + common) == 0
    assert _cli(["evaluate", "--variant", "no_test_aug", "--xyz-sum", "--out", str(sum_dir / "b.json")] + common) == 0
    a = json.loads((mean_dir / "a.json").read_text())
    b = json.loads((sum_dir / "b.json").read_text())
    assert a["settings"]["coordinate_mean"] is True and b["settings"]["coordinate_mean"] is False
    for key in ("L_vtx_p", "L_key_p"):
        xa = [s[key] for s in a["sources"]["T_simu"]["samples"]]
        xb = [s[key] for s in b["sources"]["T_simu"]["samples"]]
        assert xb == pytest.approx([3 * x for x in xa], rel=1e-9) and min(xa) > 0
    assert _cli(["report", "tables", "--results", str(mean_dir), "--out", str(tmp_path / "t")]) == 0
    assert "as the authors' code computes the paper's numbers" in (tmp_path / "t" / "table1.md").read_text()
    (mean_dir / "b.json").write_text((sum_dir / "b.json").read_text())
    from trtm_bench.report.tables import ResultError

    with pytest.raises(ResultError, match="settings.coordinate_mean differs"):
        _cli(["report", "tables", "--results", str(mean_dir), "--out", str(tmp_path / "u")])
    assert not (tmp_path / "u").exists()

@needs_release
def test_refinement_runs_before_the_metrics():
    from trtm_bench.data.release import load_trtm_release
    from trtm_bench.eval.evaluate import SOURCES, _release_batches, evaluate_source

    ds = load_trtm_release(RELEASE, "template_square", kind="simu", split="test", image_size=96)
    ds.indices = ds.indices[:1]
    t = square()
    unit = template_unit_m(t)
    gt_tu = torch.as_tensor(ds[0]["vertices"].numpy() / unit, dtype=torch.float32)
    far = FixedModel(gt_tu[None] + 1.0)
    seen = []

    def back_to_truth(pred, images):
        seen.append(tuple(images.shape))
        return pred - 1.0

    rec = evaluate_source(far, _Cfg(), _release_batches(ds, SOURCES["T_blender"], "test", 1, None), unit, 1,
                          progress=False, refine=back_to_truth)[0]
    assert seen == [(1, 1, 32, 32)] and rec["L_vtx_p"] == pytest.approx(0.0, abs=0.01)


@pytest.mark.slow
def test_tune_by_optimising_refines_before_the_metrics(tiny_world):
    pytest.importorskip("trtm_bench.model.tune")
    from trtm_bench.eval.evaluate import evaluate

    kw = {"synthetic": tiny_world / "set", "synthetic_split": "all", "sources": ("T_simu",), "test_rotations": 1,
          "progress": False, "n_resamples": 200}
    plain = evaluate(tiny_world / "best.pt", "synthetic_trained", **kw)
    tuned = evaluate(tiny_world / "best.pt", "tune_optimising", tune_steps=3, **kw)
    assert tuned["tune_by_optimising"] == {"steps": 3} and plain["tune_by_optimising"] is None
    a = [s["L_cham"] for s in plain["sources"]["T_simu"]["samples"]]
    b = [s["L_cham"] for s in tuned["sources"]["T_simu"]["samples"]]
    assert a != b


def test_bad_inputs_are_named(tiny_world, tmp_path):
    from trtm_bench.data.shards import DataError
    from trtm_bench.eval.evaluate import evaluate, load_label_sets
    from trtm_bench.model.checkpoint import CheckpointError
    from trtm_bench.report.tables import ResultError, load_result

    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="bad.pt"):
        evaluate(bad, "x", synthetic=tiny_world / "set")
    with pytest.raises(ValueError, match="sources"):
        evaluate(tiny_world / "best.pt", "x", sources=("T_nowhere",))
    with pytest.raises(ValueError, match="tune_steps"):
        evaluate(tiny_world / "best.pt", "x", tune_steps=0)
    with pytest.raises(DataError, match="labels.json"):
        load_label_sets(tmp_path)
    (tmp_path / "r.json").write_text(json.dumps({"schema": "something else"}))
    with pytest.raises(ResultError, match="r.json: field 'schema'"):
        load_result(tmp_path / "r.json")
    (tmp_path / "r.json").write_text("{")
    with pytest.raises(ResultError, match="not readable JSON"):
        load_result(tmp_path / "r.json")


def test_best_silhouette_similarity_is_the_best_pair():
    gen = np.random.default_rng(2)
    sil = gen.random((5, 12, 12)) < 0.5
    targets = gen.random((7, 12, 12)) < 0.4
    pairs = torch.stack([M.silhouette_similarity(sil, np.broadcast_to(t, sil.shape)) for t in targets])
    assert torch.equal(M.best_silhouette_similarity(sil, targets), pairs.amax(dim=0))   # exact counts
    soft = gen.random((5, 12, 12))
    pairs = torch.stack([M.silhouette_similarity(soft, np.broadcast_to(t, soft.shape)) for t in targets])
    torch.testing.assert_close(M.best_silhouette_similarity(soft, targets), pairs.amax(dim=0), rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="differ"):
        M.best_silhouette_similarity(sil, targets[:, :11])
    with pytest.raises(ValueError, match="cover a pixel"):
        M.best_silhouette_similarity(sil, np.zeros((1, 12, 12), bool))
    assert math.isnan(float(M.silhouette_similarity(sil[:1], np.zeros((1, 12, 12), bool))[0]))
    # a binary footprint is counted, a soft one summed: the same coverage for the same pixels
    assert torch.equal(M.coverage(sil, 0.01, 0.5), M.coverage(sil.astype(np.float32), 0.01, 0.5))
    assert torch.equal(M.coverage(torch.from_numpy(sil), 0.01, 0.5), M.coverage(sil, 0.01, 0.5))
