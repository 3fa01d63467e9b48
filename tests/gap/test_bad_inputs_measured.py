"""Bad measured folders and bad extension files: each is refused with a `DataError` naming the file and
the field, nothing is written, and no reader crashes, hangs or allocates what a header claims.

The folders are tiny (a 3 x 3 cloth, 8 px images) and written here with plain json/csv/numpy in the
documented format (docs/measured_format.md); each case breaks one thing in them.
"""

from __future__ import annotations

import json
import os
import shutil
import struct
import threading
from pathlib import Path
from typing import Callable

import numpy as np
import pytest

from trtm_bench.data.shards import DataError
from trtm_bench.gap import measured as measured_module
from trtm_bench.gap.pipeline import run_gap
from trtm_bench.gap.measured import load_measured

N_KEYPOINTS = 9


def _grid(side_m: float = 0.30, resolution: int = 3) -> list[list[float]]:
    xs = np.linspace(-side_m / 2, side_m / 2, resolution)
    return [[float(x), float(y), 0.0025] for y in xs for x in xs]


def write_folder(root: Path, kind: str = "paired", n: int = 2, px: int = 8) -> Path:
    """A valid measured folder of `n` episodes of a 3 x 3 square (paired: with actions and tracks)."""
    (root / "depth").mkdir(parents=True)
    (root / "labels").mkdir()
    meta = {"format": "trtm-bench-measured", "version": 1, "kind": kind,
            "cloth": {"shape": "square", "side_m": 0.30, "resolution": 3}, "depth": {"quantity": "height_m"}}
    if kind == "unpaired":
        meta["tier"] = "drop"
    (root / "measured.json").write_text(json.dumps(meta))
    rows = ["episode_id,depth,labels,split,tier"]
    for i in range(n):
        img = np.full((px, px), np.nan, np.float32)
        img[2:6, 2:6] = 0.0025
        np.save(root / "depth" / f"e{i}.npy", img)
        labels = {"camera": {"centre_m": [0.0, 0.0], "pixel_m": 0.6 / px, "camera_height_m": 0.75},
                  "keypoints": {"xyz_m": _grid(), "visible": [True] * N_KEYPOINTS}}
        if kind == "paired":
            labels["initial_vertices_m"] = _grid()
            labels["action"] = {"frame_dt": 1 / 240, "settle_frames": 2, "grippers": [
                {"vertices": [0], "positions_m": [[-0.15, -0.15, 0.0025], [-0.15, -0.15, 0.05]],
                 "active": [True, True]}]}
            labels["tracks"] = {"frames": [1, 4], "xyz_m": [_grid(), _grid()]}
        (root / "labels" / f"e{i}.json").write_text(json.dumps(labels))
        rows.append(f"e{i},depth/e{i}.npy,labels/e{i}.json,{'train' if i % 2 == 0 else 'test'},")
    (root / "episodes.csv").write_text("\n".join(rows) + "\n")
    return root


# --- small editors of a folder ---------------------------------------------------------------
def _edit(path: Path, dotted: str, value) -> None:
    data = json.loads(path.read_text())
    node, keys = data, dotted.split(".")
    for key in keys[:-1]:
        node = node[key]
    node[keys[-1]] = value
    path.write_text(json.dumps(data))


def label(dotted: str, value) -> Callable[[Path], None]:
    return lambda d: _edit(d / "labels" / "e0.json", dotted, value)


def meta(dotted: str, value) -> Callable[[Path], None]:
    return lambda d: _edit(d / "measured.json", dotted, value)


def row(text: str) -> Callable[[Path], None]:
    """Replace the first episode's row of episodes.csv ({out} = the folder's parent)."""
    def apply(d: Path) -> None:
        lines = (d / "episodes.csv").read_text().splitlines()
        lines[1] = text.format(out=d.parent)
        (d / "episodes.csv").write_text("\n".join(lines) + "\n")
    return apply


def outside(name: str, src: str) -> Callable[[Path], None]:
    """Copy one of the folder's files next to the folder (outside it), as `name`."""
    return lambda d: shutil.copy(d / src, d.parent / name)


def both(*steps: Callable[[Path], None]) -> Callable[[Path], None]:
    def apply(d: Path) -> None:
        for step in steps:
            step(d)
    return apply


def replace_text(file: str, old: str, new: str) -> Callable[[Path], None]:
    def apply(d: Path) -> None:
        text = (d / file).read_text()
        assert old in text
        (d / file).write_text(text.replace(old, new))
    return apply


def write_bytes(file: str, data: bytes) -> Callable[[Path], None]:
    return lambda d: (d / file).write_bytes(data)


def npy_header(shape: tuple[int, ...], descr: str = "<f4") -> bytes:
    """A .npy version 1.0 header alone (no data): 64 bytes for a 2-D float32 shape."""
    header = repr({"descr": descr, "fortran_order": False, "shape": shape}).encode()
    header += b" " * (63 - (10 + len(header)) % 64) + b"\n"
    return b"\x93NUMPY\x01\x00" + struct.pack("<H", len(header)) + header


def symlink_out(src: str) -> Callable[[Path], None]:
    """Move a file or folder of the folder out of it and leave a symlink to it in its place."""
    def apply(d: Path) -> None:
        target = d.parent / ("moved_" + src.replace("/", "_"))
        shutil.move(d / src, target)
        (d / src).symlink_to(target)
    return apply


def png_depth(mode: str = "L", side: int = 8) -> Callable[[Path], None]:
    """Turn the folder into 8-bit encoded PNGs; episode 0 gets the given mode and side."""
    def apply(d: Path) -> None:
        from PIL import Image

        _edit(d / "measured.json", "depth", {"quantity": "encoded", "encoding": "authors_formula"})
        for i, f in enumerate(sorted((d / "depth").glob("*.npy"))):
            values = np.full((side, side) if i == 0 else (8, 8), 255, np.uint8)
            values[2:6, 2:6] = 200
            image = Image.fromarray(values)
            (image.convert(mode) if i == 0 else image).save(f.with_suffix(".png"))
            f.unlink()
        replace_text("episodes.csv", ".npy", ".png")(d)
    return apply


def _snapshot(base: Path) -> dict[str, bytes | str]:
    """Everything under `base`: files by content, folders and links by kind (to see that nothing changed)."""
    out: dict[str, bytes | str] = {}
    for p in sorted(base.rglob("*")):
        key = str(p.relative_to(base))
        out[key] = ("link:" + os.readlink(p)) if p.is_symlink() else "dir" if p.is_dir() else \
            "special" if not p.is_file() else p.read_bytes()
    return out


def _assert_refused(base: Path, folder: Path, file: str, field: str | None, words: str,
                    error: type[Exception] = DataError, **kwargs) -> None:
    """`trtm-bench gap` on the folder raises a DataError naming file, field and `words`; nothing is written."""
    before = _snapshot(base)
    out = base / "gap_out"
    with pytest.raises(error) as err:
        run_gap(folder, out, progress=False, **kwargs)
    message = str(err.value)
    assert file in message, message
    if field is not None:
        assert f"'{field}'" in message, message
    assert words in message, message
    assert not out.exists()
    assert _snapshot(base) == before


# --- 1. paths that leave the folder ----------------------------------------------------------
PATHS = [
    ("depth ../outside.npy", both(outside("outside.npy", "depth/e0.npy"), row("e0,../outside.npy,labels/e0.json,,")),
     "episodes.csv:2", "depth", "stays inside"),
    ("depth absolute path", both(outside("outside.npy", "depth/e0.npy"), row("e0,{out}/outside.npy,labels/e0.json,,")),
     "episodes.csv:2", "depth", "stays inside"),
    ("labels ../outside.json", both(outside("outside.json", "labels/e0.json"),
                                    row("e0,depth/e0.npy,../outside.json,,")),
     "episodes.csv:2", "labels", "stays inside"),
    ("labels absolute path", both(outside("outside.json", "labels/e0.json"),
                                  row("e0,depth/e0.npy,{out}/outside.json,,")),
     "episodes.csv:2", "labels", "stays inside"),
    ("depth file symlinked out", symlink_out("depth/e0.npy"), "episodes.csv:2", "depth", "stays inside"),
    ("labels folder symlinked out", symlink_out("labels"), "episodes.csv:2", "labels", "stays inside"),
    ("NUL byte in a path", row("e0,depth/e0\x00.npy,labels/e0.json,,"), "episodes.csv:2", "depth", "stays inside"),
]


@pytest.mark.parametrize("kind", ["paired", "unpaired"])
@pytest.mark.parametrize("name, breakage, file, field, words", PATHS, ids=[c[0] for c in PATHS])
def test_paths_out_of_the_folder_are_refused(tmp_path, kind, name, breakage, file, field, words):
    folder = write_folder(tmp_path / "measured", kind, n=4 if kind == "unpaired" else 2)
    breakage(folder)
    _assert_refused(tmp_path, folder, file, field, words)


def test_a_path_inside_the_folder_with_dots_is_read(tmp_path):
    folder = write_folder(tmp_path / "measured")
    row("e0,depth/../depth/e0.npy,./labels/e0.json,train,")(folder)
    assert len(load_measured(folder)) == 2


# --- 2. files that crashed the importer ------------------------------------------------------
CRASHES = [
    ("empty .npy", write_bytes("depth/e0.npy", b""), "depth/e0.npy", "file", "empty"),
    ("64-byte .npy claiming 100000 x 100000", write_bytes("depth/e0.npy", npy_header((100000, 100000))),
     "depth/e0.npy", "array.shape", "4096"),
    ("object-dtype .npy (a pickle)", lambda d: np.save(d / "depth" / "e0.npy", np.array([[1, None]], object),
                                                      allow_pickle=True),
     "depth/e0.npy", "array.dtype", "pickles"),
    (".npz under a .npy name", lambda d: np.savez(open(d / "depth" / "e0.npy", "wb"), a=np.zeros((8, 8))),
     "depth/e0.npy", "magic", ".npy"),
    (".npy header cut short", write_bytes("depth/e0.npy", b"\x93NUMPY\x01\x00\x10\x00{'descr': __imp\n"),
     "depth/e0.npy", "header", "header"),
    (".npy missing data", write_bytes("depth/e0.npy", npy_header((8, 8)) + b"\0" * 10),
     "depth/e0.npy", "array.data", "256 data bytes"),
    ("non-UTF-8 episodes.csv", lambda d: (d / "episodes.csv").write_bytes(
        (d / "episodes.csv").read_bytes().replace(b"e0,depth", b"\xff0,depth")),
     "episodes.csv:2", "episode_id", "UTF-8"),
    ("episodes.csv field past the csv limit", row("e0,depth/e0.npy,labels/e0.json,," + "x" * 200_000),
     "episodes.csv:2", "<row>", "field larger"),
    ("labels deeply nested", write_bytes("labels/e0.json", b'{"camera": ' + b"[" * 100_000 + b"]" * 100_000 + b"}"),
     "labels/e0.json", "camera", "nested at most 16"),
    ("labels nested 40 deep", label("keypoints.xyz_m", json.loads("[" * 40 + "]" * 40)),
     "labels/e0.json", "keypoints.xyz_m", "nested at most 16"),
    ("measured.json deeply nested", write_bytes("measured.json", b"[" * 100_000 + b"]" * 100_000),
     "measured.json", "<top level>", "nested at most 16"),
    ("labels file is a folder", lambda d: ((d / "labels" / "e0.json").unlink(), (d / "labels" / "e0.json").mkdir()),
     "labels/e0.json", "file", "a regular file"),
    ("measured.json is a folder", lambda d: ((d / "measured.json").unlink(), (d / "measured.json").mkdir()),
     "measured.json", "file", "a regular file"),
    ("integer literal of 400 digits", replace_text("measured.json", '"side_m": 0.3', '"side_m": 1' + "0" * 400),
     "measured.json", "cloth.side_m", "401 digits"),
    ("settle_frames of 400 digits", replace_text("labels/e0.json", '"settle_frames": 2',
                                                 '"settle_frames": 1' + "0" * 400),
     "labels/e0.json", "action.settle_frames", "401 digits"),
]


@pytest.mark.parametrize("name, breakage, file, field, words", CRASHES, ids=[c[0] for c in CRASHES])
def test_files_that_crashed_the_importer_get_named_errors(tmp_path, name, breakage, file, field, words):
    folder = write_folder(tmp_path / "measured")
    breakage(folder)
    _assert_refused(tmp_path, folder, file, field, words)


def test_a_labels_fifo_is_refused_unread(tmp_path):
    """A FIFO in place of a labels file: reading it would wait for a writer for ever."""
    folder = write_folder(tmp_path / "measured")
    fifo = folder / "labels" / "e0.json"
    fifo.unlink()
    os.mkfifo(fifo)
    outcome: list[BaseException | None] = []

    def load() -> None:
        try:
            load_measured(folder)
            outcome.append(None)
        except BaseException as exc:  # noqa: BLE001 - handed to the test thread
            outcome.append(exc)

    worker = threading.Thread(target=load, daemon=True)
    worker.start()
    worker.join(10)
    if worker.is_alive():  # release the blocked reader before failing
        os.close(os.open(fifo, os.O_WRONLY | os.O_NONBLOCK))
        worker.join(10)
        pytest.fail("load_measured blocked on a FIFO")
    assert isinstance(outcome[0], DataError) and "'file'" in str(outcome[0]) and "e0.json" in str(outcome[0])


def test_a_utf8_bom_in_episodes_csv_is_read(tmp_path):
    folder = write_folder(tmp_path / "measured")
    (folder / "episodes.csv").write_bytes(b"\xef\xbb\xbf" + (folder / "episodes.csv").read_bytes())
    assert len(load_measured(folder)) == 2


# --- 3. counts, durations and sizes past their bounds ----------------------------------------
def _gripper(frames: int, vertices: list[int] | None = None) -> list[dict]:
    return [{"vertices": vertices or [0], "positions_m": [[0.0, 0.0, 0.1]] * frames, "active": [True] * frames}]


BOUNDS = [
    ("settle_frames 10**12", label("action.settle_frames", 10 ** 12), "labels/e0.json", "action.settle_frames",
     "[0, 72000]"),
    ("positions_m of 72001 frames", label("action.grippers", _gripper(72_001)), "labels/e0.json",
     "action.grippers[0].positions_m", "at most 72000 rows"),
    ("9 grippers", label("action.grippers", _gripper(2) * 9), "labels/e0.json", "action.grippers", "at most 8"),
    ("a gripper's vertices repeated", label("action.grippers", _gripper(2, [0] * 1000)), "labels/e0.json",
     "action.grippers[0].vertices", "distinct"),
    ("action.frame_dt 1e-300 s", label("action.frame_dt", 1e-300), "labels/e0.json", "action.frame_dt", "[0.0001, 0.1]"),
    ("frame_dt 1e6 s", meta("frame_dt", 1e6), "measured.json", "frame_dt", "[0.0001, 0.1]"),
    ("tracks.frames 10**12", label("tracks", {"frames": [10 ** 12], "xyz_m": [_grid()]}), "labels/e0.json",
     "tracks.frames", "[1, 144000]"),
    ("cloth.resolution 10**6", meta("cloth.resolution", 10 ** 6), "measured.json", "cloth.resolution", "[3, 101]"),
    ("rectangle spacing 1e-7 m", meta("cloth", {"shape": "rectangle", "size_x_m": 0.3, "size_y_m": 0.3,
                                                "spacing_m": 1e-7}), "measured.json", "cloth.spacing_m", "101"),
    ("cloth.side_m 1e300", meta("cloth.side_m", 1e300), "measured.json", "cloth.side_m", "(0, 5]"),
    ("depth.camera_height_m 1e300", meta("depth.camera_height_m", 1e300), "measured.json", "depth.camera_height_m",
     "(0, 10]"),
    ("noise.depth_sigma_m 1e300", meta("noise", {"depth_sigma_m": 1e300}), "measured.json", "noise.depth_sigma_m",
     "(0, 0.1]"),
    ("camera.pixel_m 1e300", label("camera.pixel_m", 1e300), "labels/e0.json", "camera.pixel_m", "(0, 0.1]"),
    ("camera.camera_height_m 1e300", label("camera.camera_height_m", 1e300), "labels/e0.json",
     "camera.camera_height_m", "(0, 10]"),
    ("gripper positions 1e300 m", label("action.grippers", [{"vertices": [0], "positions_m": [[1e300, 0, 0]] * 2,
                                                              "active": [True, True]}]),
     "labels/e0.json", "action.grippers[0].positions_m", "[-10, 10] m"),
    ("initial vertices 1e300 m", label("initial_vertices_m", [[1e300, 0.0, 0.0]] * 9), "labels/e0.json",
     "initial_vertices_m", "[-10, 10] m"),
    ("encoding values_per_m 1e300", meta("depth", {"quantity": "encoded", "encoding": {
        "values_per_m": 1e300, "table_value": 204, "step_m": None}}), "measured.json",
     "depth.encoding.values_per_m", "(0, 100000]"),
    ("episode_id of 10000 characters", row("e" * 10_000 + ",depth/e0.npy,labels/e0.json,,"), "episodes.csv:2",
     "episode_id", "at most 128"),
    (".npy of 4097 x 4097 (header)", write_bytes("depth/e0.npy", npy_header((4097, 4097))), "depth/e0.npy",
     "array.shape", "[1, 4096]"),
    (".png of 4097 x 4097", png_depth("L", 4097), "depth/e0.png", "size", "at most 4096"),
    (".png with a palette", png_depth("P"), "depth/e0.png", "mode", "grey"),
    ("images of two sizes", lambda d: np.save(d / "depth" / "e1.npy", np.full((16, 16), 0.0025, np.float32)),
     "episodes.csv:3", "depth", "one size"),
]


@pytest.mark.parametrize("name, breakage, file, field, words", BOUNDS, ids=[c[0] for c in BOUNDS])
def test_counts_durations_and_sizes_past_their_bounds_are_refused(tmp_path, name, breakage, file, field, words):
    folder = write_folder(tmp_path / "measured")
    breakage(folder)
    _assert_refused(tmp_path, folder, file, field, words)


@pytest.mark.parametrize("bound, value, file, field, words", [
    ("MAX_TOTAL_PIXELS", 100, "episodes.csv:3", "depth", "at most 100 pixels"),
    ("MAX_EPISODES", 1, "episodes.csv", "<rows>", "at most 1 episodes"),
    ("MAX_JSON_BYTES", 300, "labels/e0.json", "file", "at most 300 bytes"),
    ("MAX_CSV_BYTES", 50, "episodes.csv", "file", "at most 50 bytes"),
])
def test_folder_wide_bounds_are_enforced(tmp_path, monkeypatch, bound, value, file, field, words):
    """The bounds too large to reach in a small test, lowered here to check that they are enforced."""
    folder = write_folder(tmp_path / "measured")
    monkeypatch.setattr(measured_module, bound, value)
    _assert_refused(tmp_path, folder, file, field, words)


def test_the_tiny_folders_are_valid(tmp_path):
    """The cases above break one thing each: unbroken, both kinds load."""
    paired = load_measured(write_folder(tmp_path / "paired"))
    unpaired = load_measured(write_folder(tmp_path / "unpaired", "unpaired", n=4))
    assert paired.kind == "paired" and paired.episodes[0].n_frames == 4 and len(unpaired) == 4
    png = write_folder(tmp_path / "png", "unpaired", n=4)
    png_depth("L")(png)
    assert load_measured(png).image_px == 8


# --- the analyses' own checks of a folder (after it loads) ------------------------------------
def test_a_paired_folder_without_two_train_and_two_test_episodes_is_refused(tmp_path):
    folder = write_folder(tmp_path / "measured", "paired", n=2)
    _assert_refused(tmp_path, folder, "episodes.csv", "split", "at least 2 train and 2 test")


@pytest.mark.parametrize("n, image_px, words", [(4, 180, "a multiple of the analysis size"), (2, 8, "at least 4 images")])
def test_an_unpaired_folder_the_analysis_cannot_use_is_refused(tmp_path, n, image_px, words):
    folder = write_folder(tmp_path / "measured", "unpaired", n=n)
    _assert_refused(tmp_path, folder, "episodes.csv", "depth", words, image_px=image_px)


@pytest.mark.parametrize("kind", ["paired", "unpaired"])
def test_unknown_causes_are_an_input_error(tmp_path, kind):
    from trtm_bench.errors import InputError

    folder = write_folder(tmp_path / "measured", kind, n=4)
    _assert_refused(tmp_path, folder, "--causes", None, "nope", error=InputError, causes=["nope"])


# --- 4. extension.yaml and cloth_params.yaml -------------------------------------------------
GOOD_EXTENSION = """named_causes: [thickness]
cloth: {thickness: 0.004}
gripper: {slip: 0.1}
sensor: {depth_scale: 0.01, depth_offset_m: 0.0, tilt_x: 0.0, tilt_y: 0.0,
         noise: {name: depth_dependent, a_m: 0.001, b_per_m2: 0.004, d0_m: 0.0}}
"""

EXTENSIONS = [
    ("missing file", None, None, "no such file"),
    ("a folder", "DIR", "file", "regular"),
    ("non-UTF-8", b"cloth: {thickness: \xff}\n", "file", "UTF-8"),
    ("YAML syntax error", b"cloth: [thickness: 0.004\n", None, "line 1"),
    ("deeply nested flow", b"cloth: " + b"[" * 5000 + b"]" * 5000 + b"\n", None, "nesting deeper than 8"),
    ("deeply nested blocks", "".join(" " * i + "a:\n" for i in range(400)).encode(), None, "nesting deeper than 8"),
    ("aliases", b"a: &a [1, 2]\nb: [*a, *a]\n", None, "alias"),
    ("a python tag", b"cloth: !!python/object/apply:os.system ['echo hi']\n", None, "python/object"),
    ("sensor a list", b"sensor: [1, 2]\n", "sensor", "a mapping"),
    ("sensor.noise a string", b"sensor: {noise: abc}\n", "sensor.noise", "a mapping"),
    ("slip .nan", b"gripper: {slip: .nan}\n", "gripper.slip", "finite"),
    ("slip 5", b"gripper: {slip: 5}\n", "gripper.slip", "[0, 0.999]"),
    ("slip true", b"gripper: {slip: true}\n", "gripper.slip", "a number"),
    ("tilt 1e300", b"sensor: {tilt_x: 1.0e+300}\n", "sensor.tilt_x", "[-1, 1]"),
    ("thickness .inf", b"cloth: {thickness: .inf}\n", "cloth.thickness", "finite"),
    ("thickness '1e999'", b"cloth: {thickness: '1e999'}\n", "cloth.thickness", "finite"),
    ("thickness negative", b"cloth: {thickness: -0.001}\n", "cloth.thickness", "> 0"),
    ("cloth a list", b"cloth: [1]\n", "cloth", "a mapping"),
    ("top level a list", b"- 1\n", "<top level>", "a mapping"),
    ("2 MiB", b"a: '" + b"x" * (2 << 20) + b"'\n", "file", "at most 1048576 bytes"),
]


@pytest.mark.parametrize("name, content, field, words", EXTENSIONS, ids=[c[0] for c in EXTENSIONS])
def test_bad_extension_files_are_refused(tmp_path, name, content, field, words):
    from trtm_bench.gap.extend import generation_model

    path = tmp_path / "extension.yaml"
    if content == "DIR":
        path.mkdir()
    elif content is not None:
        path.write_bytes(content)
    before = _snapshot(tmp_path)
    with pytest.raises(DataError) as err:
        generation_model(extension=path)
    message = str(err.value)
    assert str(path) in message and words in message, message
    if field is not None:
        assert f"'{field}'" in message, message
    assert _snapshot(tmp_path) == before


@pytest.mark.parametrize("content, field, words", [
    (b"cloth: {thickness: .inf}\n", "cloth.thickness", "finite"),
    (b"thickness: [" + b"[" * 5000 + b"]" * 5000 + b"]\n", None, "nesting deeper than 8"),
    (b"\xff\xfe", "file", "UTF-8"),
])
def test_bad_cloth_params_files_are_refused(tmp_path, content, field, words):
    from trtm_bench.gap.extend import generation_model

    path = tmp_path / "cloth_params.yaml"
    path.write_bytes(content)
    with pytest.raises(DataError) as err:
        generation_model(cloth_params=path)
    message = str(err.value)
    assert str(path) in message and words in message and (field is None or f"'{field}'" in message), message


def test_a_good_extension_and_numeric_strings_are_read(tmp_path):
    """YAML 1.1 reads `5e-3` (no dot) as a string; a number written so is still taken."""
    from trtm_bench.gap.extend import generation_model

    (tmp_path / "extension.yaml").write_text(GOOD_EXTENSION)
    model = generation_model(extension=tmp_path / "extension.yaml")
    assert model["params"].thickness == 0.004 and model["slip"] == 0.1
    (tmp_path / "cloth_params.yaml").write_text("cloth:\n  thickness: 5e-3\n")
    assert generation_model(cloth_params=tmp_path / "cloth_params.yaml")["params"].thickness == 0.005
