"""Bad input through `trtm-bench`: a named `error: ...` line, exit code 2, and nothing written or lost.

Each case runs `trtm_bench.cli.main` on tiny files made in tmp_path and compares a snapshot of the
whole tmp tree before and after: a refused command leaves every byte and every folder as it was.
"""

from __future__ import annotations

import argparse
import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from trtm_bench.cli import main
from trtm_bench.data.labels import IMPORT_MARKER, LABELS_FILE, MAX_NESTING, RawLabel, load_labels, write_coco
from trtm_bench.errors import run_command

SIZE = 96          # side of the fake real images, px
LO, HI = 12, 84    # the fake cloth covers rows and cols [LO, HI)


# --- tiny data -------------------------------------------------------------------------------------
def _real_images(folder: Path, n: int = 2) -> Path:
    """A release-layout folder of n fake real images (flat cloth of value 193 on background 255)."""
    folder.mkdir(parents=True, exist_ok=True)
    for i in range(n):
        depth = np.full((SIZE, SIZE), 255, np.uint8)
        depth[LO:HI, LO:HI] = 193
        Image.fromarray(np.stack([depth] * 3, -1)).save(folder / f"{i:06d}.real_depth.png")
        color = np.zeros((SIZE, SIZE, 3), np.uint8)
        color[LO:HI, LO:HI] = (150, 150, 190)
        Image.fromarray(color).save(folder / f"{i:06d}.real_color.png")
    return folder


def _coco(path: Path, n: int = 2, x: float = 40.0) -> Path:
    """A COCO keypoints file labelling images 0..n-1, every keypoint visible at (x, x + j)."""
    labels = []
    for i in range(n):
        xy = np.stack([np.full(9, x), x + np.arange(9.0)], 1)
        labels.append(RawLabel(f"{i:06d}.real_color.png", xy, np.ones(9, bool), (SIZE, SIZE), "memory"))
    write_coco(path, labels)
    return path


def _depth_png(path: Path, side: int = 64, width: int | None = None) -> Path:
    depth = np.full((side, width or side), 255, np.uint8)
    depth[side // 4:3 * side // 4, side // 4:3 * side // 4] = 193
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(np.stack([depth] * 3, -1)).save(path)
    return path


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory) -> Path:
    """A tiny, untrained reconstruction checkpoint (the test is of the files, not of the model)."""
    from trtm_bench.model.configs import CONFIGS
    from trtm_bench.model.gnn import TemplateGNN
    from trtm_bench.model.train import save_checkpoint

    torch.manual_seed(0)
    model = TemplateGNN(CONFIGS["tiny"])
    path = tmp_path_factory.mktemp("model") / "tiny.pt"
    save_checkpoint(path, model, torch.optim.Adam(model.parameters()), 0, float("inf"), CONFIGS["tiny"])
    return path


@pytest.fixture
def images(tmp_path) -> Path:
    folder = _real_images(tmp_path / "template_square" / "real" / "test")
    (folder / "unlabelled_notes.txt").write_text("not labelled, must stay")
    return folder


# --- running and comparing -------------------------------------------------------------------------
def _snapshot(root: Path) -> dict[str, str]:
    """Every file (sha256) and folder ("dir") under root, hidden ones included."""
    out = {}
    for p in sorted(root.rglob("*")):
        out[str(p.relative_to(root))] = hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else "dir"
    return out


def _run(argv: list[str], capsys) -> tuple[int, str]:
    """Exit code and stderr of `trtm-bench ARGV` (argparse's own exits included)."""
    try:
        code = main(argv)
    except SystemExit as exc:
        code = exc.code
    return code, capsys.readouterr().err


def _error_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.startswith("error: ") or ": error: " in ln]
    assert lines, f"no error line in stderr:\n{err}"
    return lines[-1]


def _refused(argv: list[str], tmp_path: Path, capsys, *named: str) -> str:
    """Run a command that must be refused: exit code 2, one error line naming each of `named`, no traceback,
    and the tmp tree unchanged. Returns the error line."""
    before = _snapshot(tmp_path)
    code, err = _run(argv, capsys)
    after = _snapshot(tmp_path)
    assert code == 2, err
    assert "Traceback" not in err, err
    line = _error_line(err)
    for word in named:
        assert word in line, (word, line)
    assert after == before, {k: (before.get(k), after.get(k)) for k in set(before) | set(after)
                             if before.get(k) != after.get(k)}
    return line


# --- bad files and arguments, verb by verb ----------------------------------------------------------
def _files(tmp_path: Path) -> None:
    """The bad inputs the parametrised cases name (relative to tmp_path)."""
    (tmp_path / "bad.yaml").write_text("{{{: [\n")
    (tmp_path / "unknown.yaml").write_text("stiffnes: 1.0\n")
    (tmp_path / "ext.yaml").write_text("cloth: {}\ngripper: {slip: 0.1}\nsensor: [1, 2]\n")
    (tmp_path / "folder").mkdir()
    (tmp_path / "folder" / "keep.txt").write_text("x")
    (tmp_path / "a_file").write_text("x")
    (tmp_path / "garbage.pt").write_bytes(b"\x80\x02not a checkpoint")
    _depth_png(tmp_path / "wide" / "000000_depth.png", 64, 80)
    _depth_png(tmp_path / "square" / "000000_depth.png")
    (tmp_path / "labels.nested.json").write_text("[" * 100_000 + "]" * 100_000)
    (tmp_path / "labels.inner.json").write_text('{"images": [], "annotations": [' + "[" * 5000 + "]" * 5000 + "]}")
    (tmp_path / "labelme").mkdir()
    (tmp_path / "labelme" / "000000.real_color.json").write_text('{"shapes": ' + "[" * 3000 + "]" * 3000 + "}")
    (tmp_path / "labels.nested.xml").write_text("<annotations>" + "<a>" * 100_000 + "</a>" * 100_000 + "</annotations>")


IMAGES = "template_square/real/test"
CASES = {
    # name: (argv with paths relative to tmp_path, words the error line must hold)
    "generate --count < 0": (["generate", "--tier", "drop", "--count", "-1", "--out", "gen"], ["--count", ">= 0"]),
    "generate --batch 0": (["generate", "--tier", "drop", "--count", "2", "--out", "gen", "--batch", "0"],
                           ["--batch", ">= 1"]),
    "generate unknown --template": (["generate", "--tier", "drop", "--count", "2", "--out", "gen", "--template",
                                     "hexagon"], ["--template", "hexagon"]),
    "generate --cloth-params not YAML": (["generate", "--tier", "drop", "--count", "2", "--out", "gen",
                                          "--cloth-params", "bad.yaml"], ["bad.yaml", "not valid YAML"]),
    "generate --cloth-params unknown field": (["generate", "--tier", "drop", "--count", "2", "--out", "gen",
                                               "--cloth-params", "unknown.yaml"], ["unknown.yaml", "stiffnes"]),
    "generate --cloth-params a folder": (["generate", "--tier", "drop", "--count", "2", "--out", "gen",
                                          "--cloth-params", "folder"], ["folder", "regular YAML file"]),
    "generate --extension sensor not a mapping": (["generate", "--tier", "drop", "--count", "2", "--out", "gen",
                                                   "--extension", "ext.yaml"], ["ext.yaml", "sensor", "mapping"]),
    "stats no data": (["stats", "folder"], ["folder", "manifest.json"]),
    "train --lr nan": (["train", "--data", "folder", "--out", "model", "--lr", "nan"], ["--lr", "finite"]),
    "train no data": (["train", "--data", "folder", "--out", "model", "--model", "tiny"],
                      ["folder", "manifest.json"]),
    "reconstruct no images": (["reconstruct", "folder", "--checkpoint", "garbage.pt", "--out", "rec"],
                              ["folder", "depth PNG"]),
    "reconstruct not a checkpoint": (["reconstruct", "square", "--checkpoint", "garbage.pt", "--out", "rec"],
                                     ["garbage.pt", "not a readable checkpoint"]),
    "reconstruct non-square image": (["reconstruct", "wide", "--checkpoint", "CHECKPOINT", "--out", "rec"],
                                     ["000000_depth.png", "80x64", "square"]),
    "reconstruct --out a file": (["reconstruct", "square", "--checkpoint", "CHECKPOINT", "--out", "a_file"],
                                 ["a_file", "--out"]),
    "gap --measured a file": (["gap", "--measured", "a_file", "--out", "gap"], ["a_file", "measured.json"]),
    "episodes a file": (["episodes", "a_file"], ["a_file", "not a folder"]),
    "evaluate no source": (["evaluate", "--checkpoint", "garbage.pt", "--variant", "v", "--out", "ev.json"],
                           ["--synthetic", "--release"]),
    "import-labels coco labels a folder": (["import-labels", "--format", "coco", "folder", "--images", IMAGES,
                                            "--out", "real"], ["folder", "COCO keypoints JSON file"]),
    "import-labels cvat labels a folder": (["import-labels", "--format", "cvat", "folder", "--images", IMAGES,
                                            "--out", "real"], ["folder", "CVAT images XML file"]),
    "import-labels coco nested": (["import-labels", "--format", "coco", "labels.nested.json", "--images", IMAGES,
                                   "--out", "real"], ["labels.nested.json", "nesting", f"at most {MAX_NESTING}"]),
    "import-labels coco nested inside": (["import-labels", "--format", "coco", "labels.inner.json", "--images",
                                          IMAGES, "--out", "real"], ["labels.inner.json", "nesting", "5002 levels"]),
    "import-labels labelme nested": (["import-labels", "--format", "labelme", "labelme", "--images", IMAGES,
                                      "--out", "real"], ["labelme", "1 of 1 labelled images failed"]),
    "import-labels cvat nested": (["import-labels", "--format", "cvat", "labels.nested.xml", "--images", IMAGES,
                                   "--out", "real"], ["labels.nested.xml", "nesting", f"at most {MAX_NESTING}"]),
    "import-labels cloth not in the path": (["import-labels", "--format", "coco", "labels.inner.json", "--images",
                                             "folder", "--out", "real"], ["folder", "cloth"]),
    "propose-labels no marker scheme": (["propose-labels", "--images", IMAGES, "--cloth", "smaller_square", "--out",
                                         "p.json"], [IMAGES, "cloth", "no marker scheme"]),
}


@pytest.mark.parametrize("name", list(CASES))
def test_bad_input_is_a_named_error_and_writes_nothing(name, tmp_path, images, checkpoint, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    _files(tmp_path)
    argv, named = CASES[name]
    argv = [str(checkpoint) if a == "CHECKPOINT" else a for a in argv]
    _refused(argv, tmp_path, capsys, *named)


def test_nested_labelme_file_is_named_in_the_failure_list(tmp_path, images, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    _files(tmp_path)
    code, err = _run(["import-labels", "--format", "labelme", "labelme", "--images", IMAGES, "--out", "real"], capsys)
    assert code == 2 and "000000.real_color.json: nesting: arrays/objects nested 3001 levels deep" in err


# --- import-labels --out: never delete what the import did not write ---------------------------------
def test_import_refuses_a_folder_it_did_not_write(tmp_path, images, capsys):
    labels = _coco(tmp_path / "k.json")
    precious = tmp_path / "precious"
    precious.mkdir()
    (precious / "thesis.tex").write_text("years of work")
    for out in (precious, images, tmp_path / "k.json"):
        line = _refused(["import-labels", "--format", "coco", str(labels), "--images", str(images),
                         "--out", str(out)], tmp_path, capsys, str(out), "--out")
        assert "expected a new folder, an empty one or an earlier import's" in line
    assert (precious / "thesis.tex").read_text() == "years of work"


def test_reimport_replaces_only_the_files_of_the_earlier_import(tmp_path, images, capsys):
    out = tmp_path / "real"
    out.mkdir()  # an empty folder is fine
    first = _coco(tmp_path / "first.json", n=2, x=40.0)
    assert _run(["import-labels", "--format", "coco", str(first), "--images", str(images), "--out", str(out)],
                capsys)[0] == 0
    marker = json.loads((out / IMPORT_MARKER).read_text())
    assert sorted(marker["files"]) == sorted(p.name for p in out.iterdir() if p.name != IMPORT_MARKER)
    # a second import of one image: replaces the first import's files, the dropped image's copies go too
    second = _coco(tmp_path / "second.json", n=1, x=50.0)
    assert _run(["import-labels", "--format", "coco", str(second), "--images", str(images), "--out", str(out)],
                capsys)[0] == 0
    got = load_labels(out)
    assert got.indices.tolist() == [0] and got.keypoints_uv[0, 0, 0] == 50.0
    assert sorted(p.name for p in out.iterdir()) == sorted([IMPORT_MARKER, LABELS_FILE, "000000.real_color.png",
                                                            "000000.real_depth.png"])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["first.json", "real", "second.json", "template_square"]
    # a file the import did not write: the re-import is refused, the folder stays as it is
    (out / "notes.txt").write_text("mine")
    _refused(["import-labels", "--format", "coco", str(first), "--images", str(images), "--out", str(out)],
             tmp_path, capsys, str(out), "notes.txt", "did not write")
    assert load_labels(out).indices.tolist() == [0] and (out / "notes.txt").read_text() == "mine"


# --- reconstruct: mirrored output tree, all inputs checked first -----------------------------------
def test_reconstruct_mirrors_the_input_tree(tmp_path, checkpoint, capsys):
    src = tmp_path / "release"
    for cloth in ("rectangle", "shirt"):  # the release's cloth folders use the same file names
        _depth_png(src / cloth / "real" / "test" / "000000.real_depth.png")
    out = tmp_path / "meshes"
    assert main(["reconstruct", str(src), "--checkpoint", str(checkpoint), "--out", str(out), "--no-test-aug"]) == 0
    assert capsys.readouterr().out.strip() == f"{out}: 2 meshes"
    written = sorted(str(p.relative_to(out)) for p in out.rglob("*") if p.is_file())
    assert written == [f"{c}/real/test/000000.real.{s}" for c in ("rectangle", "shirt") for s in ("obj", "txt")]
    for cloth in ("rectangle", "shirt"):
        assert np.loadtxt(out / cloth / "real" / "test" / "000000.real.txt").shape == (441, 4)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["meshes", "release"]  # no temporary folder left


def test_reconstruct_with_a_bad_image_in_the_middle_writes_nothing(tmp_path, checkpoint, capsys):
    src = tmp_path / "in"
    _depth_png(src / "000000_depth.png")
    (src / "000001_depth.png").write_bytes(b"\x89PNG truncated")
    _depth_png(src / "000002_depth.png")
    out = tmp_path / "meshes"
    argv = ["reconstruct", str(src), "--checkpoint", str(checkpoint), "--out", str(out), "--no-test-aug"]
    _refused(argv, tmp_path, capsys, "000001_depth.png", "not a readable image")
    # into a folder of earlier meshes: they stay as they were
    out.mkdir()
    (out / "000000.obj").write_text("earlier mesh")
    (out / "notes.txt").write_text("mine")
    _refused(argv, tmp_path, capsys, "000001_depth.png")
    # fixed input: the new meshes replace the earlier ones; the rest of the folder is kept
    _depth_png(src / "000001_depth.png")
    assert _run(argv, capsys)[0] == 0
    assert sorted(p.name for p in out.iterdir()) == ["000000.obj", "000000.txt", "000001.obj", "000001.txt",
                                                     "000002.obj", "000002.txt", "notes.txt"]
    assert (out / "000000.obj").read_text() != "earlier mesh" and (out / "notes.txt").read_text() == "mine"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in", "meshes"]


# --- one mechanism: error line, -v, faults keep their traceback --------------------------------------
def test_verbose_shows_the_traceback_of_a_bad_input(tmp_path, capsys):
    code, err = _run(["-v", "stats", str(tmp_path / "nothing")], capsys)
    assert code == 2 and "Traceback" in err and "DataError" in err
    assert err.splitlines()[-1].startswith(f"error: {tmp_path / 'nothing'}")


def test_a_fault_of_the_toolkit_keeps_its_traceback(tmp_path):
    args = argparse.Namespace(out=str(tmp_path / "out"))

    def broken(_: argparse.Namespace) -> int:
        raise RuntimeError("a bug")

    def reads_its_own_file(_: argparse.Namespace) -> int:
        return len(Path(tmp_path / "package_data.json").read_text())  # not a path the person gave

    def reads_under_out(ns: argparse.Namespace) -> int:
        return len((Path(ns.out) / "x.json").read_text())

    with pytest.raises(RuntimeError, match="a bug"):
        run_command(broken, args)
    with pytest.raises(FileNotFoundError):
        run_command(reads_its_own_file, args)
    assert run_command(reads_under_out, args) == 2
