"""`trtm-bench export-model` and the exported folder: safetensors weights, config.json, model card; read
back by `load_model` without pickle, refused with a named error when altered."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from trtm_bench.cli import main
from trtm_bench.model.checkpoint import (CONFIG_FILE, EXPORT_FORMAT, EXPORT_VERSION, WEIGHTS_FILE,
                                         ExportedModelError, load_model)
from trtm_bench.model.configs import CONFIGS
from trtm_bench.model.export import ExportError
from trtm_bench.report.model_card import EvaluationMismatchError, export_model

DATA_ID = "d" * 64  # the training data fingerprint the checkpoint records


def _checkpoint(path: Path, seed: int) -> Path:
    """A tiny checkpoint saved the way training saves one, with non-default batch-norm statistics."""
    from trtm_bench.model.gnn import TemplateGNN
    from trtm_bench.model.train import TrainConfig, save_checkpoint

    torch.manual_seed(seed)
    model = TemplateGNN(CONFIGS["tiny"])
    for name, buf in model.named_buffers():
        if name.endswith("running_mean") or name.endswith("running_var"):
            buf.copy_(torch.rand_like(buf) + 0.5)
    path.parent.mkdir(parents=True, exist_ok=True)
    save_checkpoint(path, model, torch.optim.Adam(model.parameters()), 4, 0.25, CONFIGS["tiny"],
                    TrainConfig(epochs=5, batch_size=8), data_id=DATA_ID)
    return path


@pytest.fixture(scope="module")
def world(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("export")
    ck = _checkpoint(root / "run" / "best.pt", 0)
    out = export_model(ck, root / "exported")
    return {"root": root, "ck": ck, "out": out, "other": _checkpoint(root / "other" / "best.pt", 1)}


def _copy(world, tmp_path) -> Path:
    dst = tmp_path / "model"
    shutil.copytree(world["out"], dst)
    return dst


def _snapshot(root: Path) -> dict[str, bytes | None]:
    return {p.relative_to(root).as_posix(): (p.read_bytes() if p.is_file() else None)
            for p in sorted(root.rglob("*"))}


def _evaluation(path: Path, sha256: str, **checkpoint) -> Path:
    """An evaluation result in the format of `eval.evaluate` (two sources, one metric missing)."""
    from trtm_bench.eval.evaluate import RESULT_SCHEMA, RESULT_VERSION
    from trtm_bench.eval.metrics import METRICS

    def cells(mean: float) -> dict:
        return {m: {"mean": mean + i, "ci_low": mean + i - 1.25, "ci_high": mean + i + 1.5, "n": 40, "missing": None}
                for i, m in enumerate(METRICS)}

    real = cells(20.0)
    for m in ("L_vtx_f", "L_vtx_p"):
        real[m] = {"mean": None, "ci_low": None, "ci_high": None, "n": 0,
                   "missing": "no ground-truth mesh for real images"}
    result = {"schema": RESULT_SCHEMA, "version": RESULT_VERSION, "variant": "synthetic_trained",
              "checkpoint": {"path": "some/best.pt", "sha256": sha256, "epoch": 4, **checkpoint},
              "test_rotations": 8, "tune_by_optimising": None,
              "settings": {"coordinate_mean": True, "bootstrap": {"n_resamples": 2000, "confidence": 0.95}},
              "sources": {"T_simu": {"available": True, "missing": None, "n_samples": 40, "metrics": cells(11.0),
                                     "samples": []},
                          "T_real": {"available": True, "missing": None, "n_samples": 40, "metrics": real,
                                     "samples": []}}}
    path.write_text(json.dumps(result))
    return path


def _sha(path: Path) -> str:
    import hashlib

    return hashlib.sha256(path.read_bytes()).hexdigest()


# --- the round trip --------------------------------------------------------------------------------

def test_exported_model_loads_with_identical_parameters_and_outputs(world):
    ref, ref_cfg, _ = load_model(world["ck"])
    for path in (world["out"], world["out"] / WEIGHTS_FILE):
        model, cfg, record = load_model(path)
        assert cfg == ref_cfg and not model.training
        a, b = ref.state_dict(), model.state_dict()
        assert list(a) == list(b)
        assert all(torch.equal(a[k], b[k]) and a[k].dtype == b[k].dtype for k in a)
        x = torch.rand(3, 1, cfg.image_size, cfg.image_size, generator=torch.Generator().manual_seed(5))
        with torch.no_grad():
            assert torch.equal(ref(x), model(x))
        assert record["epoch"] == 4 and record["train_config"]["data"] == DATA_ID


def test_export_records_format_hashes_and_training(world):
    from safetensors import safe_open

    config = json.loads((world["out"] / CONFIG_FILE).read_text())
    assert (config["format"], config["version"]) == (EXPORT_FORMAT, EXPORT_VERSION)
    assert config["template"] == "template_square"
    assert config["model_config"]["steps"] == CONFIGS["tiny"].steps and config["model_preset"] == "tiny"
    assert config["weights"]["sha256"] == _sha(world["out"] / WEIGHTS_FILE)
    assert config["checkpoint"] == {"file": "best.pt", "sha256": _sha(world["ck"]), "version": 1}
    assert config["training"]["epoch"] == 4 and config["training"]["data_fingerprint"] == DATA_ID
    assert config["training"]["best_val_vertex_l1"] == 0.25
    with safe_open(str(world["out"] / WEIGHTS_FILE), "pt") as fh:
        assert fh.metadata() == {"format": EXPORT_FORMAT, "format_version": str(EXPORT_VERSION)}
    card = (world["out"] / "README.md").read_text()
    header = card.split("---\n")[1]
    assert "license: mit" in header and "library_name: trtm-bench" in header and "datasets:" in header
    assert "Template-based Reconstruction and Target-oriented Manipulation of Crumpled Cloths" in card
    assert "ICRA 2024" in card and DATA_ID in card and "`[B, 441, 3]`" in card and "[B, 1, 64, 64]" in card
    assert "No evaluation was attached" in card and "L_key,p" not in card


def _depth_png(path: Path) -> Path:
    depth = np.full((64, 64), 255, np.uint8)
    depth[16:48, 12:44] = 193
    depth[24:30, 20:30] = 150
    Image.fromarray(np.stack([depth] * 3, -1)).save(path)
    return path


def test_reconstruct_on_the_export_writes_the_same_mesh_bytes(world, tmp_path, capsys):
    image = _depth_png(tmp_path / "000000.real_depth.png")
    for name, ck in (("pt", world["ck"]), ("folder", world["out"])):
        assert main(["reconstruct", str(image), "--checkpoint", str(ck),
                     "--out", str(tmp_path / name), "--no-test-aug"]) == 0
    a, b = _snapshot(tmp_path / "pt"), _snapshot(tmp_path / "folder")
    assert sorted(a) == ["000000.real.obj", "000000.real.txt"] and a == b


def test_evaluate_records_the_export_and_its_checkpoint(world):
    from trtm_bench.eval.evaluate import load_model as load_for_evaluation

    _, _, record = load_for_evaluation(world["out"])
    assert record["sha256"] == _sha(world["out"] / WEIGHTS_FILE)
    assert record["exported_from"]["sha256"] == _sha(world["ck"]) and record["epoch"] == 4


def test_export_with_an_evaluation_shows_its_numbers(world, tmp_path, capsys):
    ev = _evaluation(tmp_path / "synthetic_trained.json", _sha(world["ck"]))
    out = tmp_path / "model"
    assert main(["export-model", str(world["ck"]), str(out), "--eval", str(ev)]) == 0
    card = (out / "README.md").read_text()
    assert "No evaluation was attached" not in card
    assert "| L_vtx,f (%) | 11.0 [9.8, 12.5] (40) | missing [a] |" in card
    assert "| L_key,p (mm) | 14.0 [12.8, 15.5] (40) | 23.0 [21.8, 24.5] (40) |" in card
    assert "[a] no ground-truth mesh for real images" in card and "95%" in card
    # an evaluation run on the export itself names the checkpoint it was made from
    ev2 = _evaluation(tmp_path / "of_export.json", _sha(world["out"] / WEIGHTS_FILE),
                      exported_from={"file": "best.pt", "sha256": _sha(world["ck"])})
    assert main(["export-model", str(world["ck"]), str(out), "--eval", str(ev2)]) == 0
    assert "It records an export of this model's checkpoint" in (out / "README.md").read_text()


def test_an_earlier_export_is_replaced_and_other_files_kept(world, tmp_path, capsys):
    out = _copy(world, tmp_path)
    (out / ".gitattributes").write_text("*.safetensors filter=lfs\n")
    assert main(["export-model", str(world["other"]), str(out)]) == 0
    assert (out / ".gitattributes").read_text() == "*.safetensors filter=lfs\n"
    assert json.loads((out / CONFIG_FILE).read_text())["checkpoint"]["sha256"] == _sha(world["other"])
    model, _, _ = load_model(out)
    ref, _, _ = load_model(world["other"])
    assert all(torch.equal(v, model.state_dict()[k]) for k, v in ref.state_dict().items())
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model"]  # no temp folder left beside it


# --- refusals --------------------------------------------------------------------------------------

def _edit_config(folder: Path, edit) -> None:
    config = json.loads((folder / CONFIG_FILE).read_text())
    edit(config)
    (folder / CONFIG_FILE).write_text(json.dumps(config))


def test_a_folder_that_is_no_export_is_named(world):
    with pytest.raises(ExportedModelError, match=r"run: a folder without config\.json; expected a checkpoint file"):
        load_model(world["ck"].parent)


def test_a_missing_config_field_is_named(world, tmp_path):
    out = _copy(world, tmp_path)
    _edit_config(out, lambda c: c["model_config"].pop("steps"))
    with pytest.raises(ExportedModelError, match=r"config\.json: field 'model_config\.steps': expected present"):
        load_model(out)
    _edit_config(out, lambda c: c["model_config"].update(steps="2"))
    with pytest.raises(ExportedModelError, match=r"field 'model_config\.steps': expected an integer in \[0, 64\]"):
        load_model(out)


def test_a_config_of_another_network_is_refused_by_tensor_shape(world, tmp_path):
    out = _copy(world, tmp_path)
    _edit_config(out, lambda c: c["model_config"].update(width=24))
    with pytest.raises(ExportedModelError, match=r"model\.safetensors: field '[a-z_.0-9]+': expected F32 \[\d+"):
        load_model(out)


def test_a_tensor_of_the_wrong_shape_is_named(world, tmp_path):
    import safetensors.torch

    out = _copy(world, tmp_path)
    tensors = safetensors.torch.load_file(str(out / WEIGHTS_FILE))
    tensors["decoder.0.weight"] = torch.zeros(32, 17)
    data = safetensors.torch.save(tensors, metadata={"format": EXPORT_FORMAT, "format_version": str(EXPORT_VERSION)})
    (out / WEIGHTS_FILE).write_bytes(data)
    _edit_config(out, lambda c: c["weights"].update(sha256=_sha(out / WEIGHTS_FILE)))
    with pytest.raises(ExportedModelError,
                       match=r"model\.safetensors: field 'decoder\.0\.weight': expected F32 \[32, 16\]"
                             r".*got 'F32 \[32, 17\]'"):
        load_model(out)


def test_weights_that_do_not_match_the_sha256_are_refused(world, tmp_path, capsys):
    out = _copy(world, tmp_path)
    data = bytearray((out / WEIGHTS_FILE).read_bytes())
    data[-1] ^= 0xFF
    (out / WEIGHTS_FILE).write_bytes(bytes(data))
    with pytest.raises(ExportedModelError,
                       match=r"model\.safetensors: sha256 is [0-9a-f]{64}, expected .*'weights\.sha256'"):
        load_model(out)
    image = _depth_png(tmp_path / "000000.real_depth.png")
    assert main(["reconstruct", str(image), "--checkpoint", str(out), "--out", str(tmp_path / "rec")]) == 2
    assert "field 'weights.sha256'" in capsys.readouterr().err and not (tmp_path / "rec").exists()


def test_a_foreign_non_empty_out_is_left_untouched(world, tmp_path, capsys):
    out = tmp_path / "mine"
    (out / "sub").mkdir(parents=True)
    (out / "notes.txt").write_text("keep me")
    (out / "sub" / "model.safetensors").write_bytes(b"not ours")
    (out / CONFIG_FILE).write_text(json.dumps({"format": "someone-else"}))
    before = _snapshot(tmp_path)
    assert main(["export-model", str(world["ck"]), str(out)]) == 2
    assert "not an earlier export" in capsys.readouterr().err
    with pytest.raises(ExportError, match=r"mine: not empty \(config\.json, notes\.txt, sub\)"):
        export_model(world["ck"], out)
    assert _snapshot(tmp_path) == before


def test_an_evaluation_of_another_checkpoint_is_refused(world, tmp_path, capsys):
    ev = _evaluation(tmp_path / "other.json", _sha(world["other"]))
    out = tmp_path / "model"
    assert main(["export-model", str(world["ck"]), str(out), "--eval", str(ev)]) == 2
    err = capsys.readouterr().err
    assert f"other.json: field 'checkpoint.sha256': expected {_sha(world['ck'])}" in err
    assert "evaluation of another checkpoint" in err
    with pytest.raises(EvaluationMismatchError):
        export_model(world["ck"], out, evaluation=ev)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["other.json"]
