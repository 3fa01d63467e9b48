from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from PIL import Image
from scipy import ndimage

from trtm_bench.cloth.templates import KEYPOINT_NAMES
from trtm_bench.data import schema
from trtm_bench.data.labels import (LabelError, LabelImportError, RawLabel, import_labels, load_labels, read_labels,
                                    write_coco, write_cvat, write_labelme, write_trtm)
from trtm_bench.data.markers import SCHEMES, detect_markers, name_markers, propose_image, propose_labels

RELEASE = Path(os.environ.get("TRTM_RELEASE_DIR", Path(__file__).resolve().parents[3] / "shared" / "trtm_release"))
needs_release = pytest.mark.skipif(not (RELEASE / "template_square").is_dir(), reason=f"no release data at {RELEASE}")

SIZE = 96
FLAT_VALUE = 193      # flat-cloth pixel value in the authors' real depth images
LO, HI = 12, 84       # the fake cloth covers rows and cols [LO, HI)


def _images(folder: Path, n: int = 3, size: int = SIZE) -> Path:
    """A release-layout folder of n fake real images: flat cloth of value 193 on background 255."""
    folder.mkdir(parents=True, exist_ok=True)
    for i in range(n):
        depth = np.full((size, size), 255, np.uint8)
        depth[LO:HI, LO:HI] = FLAT_VALUE
        Image.fromarray(np.stack([depth] * 3, -1)).save(folder / f"{i:06d}.real_depth.png")
        color = np.zeros((size, size, 3), np.uint8)
        color[LO:HI, LO:HI] = (150, 150, 190)
        Image.fromarray(color).save(folder / f"{i:06d}.real_color.png")
    return folder


def _known(n: int = 3, seed: int = 0) -> list[RawLabel]:
    """Labels with known positions: keypoint 4 hidden but placed, keypoint 7 hidden and unplaced."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        xy = rng.uniform(LO + 1, HI - 1, size=(9, 2)).round(3)
        visible = np.ones(9, bool)
        visible[[4, 7]] = False
        xy[7] = np.nan
        out.append(RawLabel(f"{i:06d}.real_color.png", xy, visible, (SIZE, SIZE), "memory"))
    return out


def _write(fmt: str, labels: list[RawLabel], where: Path, **kw) -> Path:
    if fmt == "coco":
        write_coco(where / "labels.coco.json", labels)
        return where / "labels.coco.json"
    if fmt == "labelme":
        write_labelme(where / "labelme", labels)
        return where / "labelme"
    if fmt == "cvat":
        write_cvat(where / "labels.xml", labels, **kw)
        return where / "labels.xml"
    write_trtm(where / "txt", labels)
    return where / "txt"


@pytest.fixture
def cloth_dir(tmp_path):
    return _images(tmp_path / "template_square" / "real" / "test")


def _expected_xyz(xy: np.ndarray) -> np.ndarray:
    """Back-projection written out by hand: 0.30 m over 2/3 of 96 px, pinhole 0.75 m up, 1700 values/m."""
    z = (204.0 - FLAT_VALUE) / 1700.0
    pixel = 0.30 / 64.0
    shrink = (0.75 - z) / 0.75
    return np.stack([(xy[:, 0] - 48) * pixel * shrink, (48 - xy[:, 1]) * pixel * shrink, np.full(len(xy), z)], 1)


# --- round trips -----------------------------------------------------------------------------------
@pytest.mark.parametrize("fmt,kw", [("coco", {}), ("labelme", {}), ("cvat", {}), ("cvat", {"skeleton": True}),
                                    ("trtm", {})])
def test_round_trip(tmp_path, cloth_dir, fmt, kw):
    known = _known()
    src = _write(fmt, known, tmp_path, **kw)
    report = import_labels(src, fmt, cloth_dir, tmp_path / "out", progress=False)
    assert report.imported == [0, 1, 2] and not report.skipped
    got = load_labels(tmp_path / "out")
    assert got.cloth == "template_square" and got.image_size == SIZE and len(got) == 3
    for i, label in enumerate(known):
        np.testing.assert_array_equal(got.visible[i], label.visible)
        vis = label.visible
        np.testing.assert_allclose(got.keypoints_uv[i][vis], label.xy[vis], atol=1e-9)
        if fmt != "trtm":  # the authors' text keeps no position for hidden rows
            np.testing.assert_allclose(got.keypoints_uv[i][4], label.xy[4], atol=1e-9)
        assert np.isnan(got.keypoints_uv[i][7]).all()
        np.testing.assert_allclose(got.keypoints_xyz[i][vis], _expected_xyz(label.xy[vis]), atol=1e-9)
        assert np.isnan(got.keypoints_xyz[i][~vis]).all()
    s = got.sample(1)
    assert s[schema.DEPTH_U8].shape == (SIZE, SIZE) and s[schema.KEYPOINTS_XYZ].shape == (9, 3)
    assert (tmp_path / "out" / "000001.real_depth.png").is_file()


def test_coco_maps_keypoints_by_name(tmp_path, cloth_dir):
    known = _known(1)
    path = tmp_path / "shuffled.json"
    write_coco(path, known)
    doc = json.loads(path.read_text())
    perm = np.random.default_rng(1).permutation(9)
    doc["categories"][0]["keypoints"] = [KEYPOINT_NAMES[p] for p in perm]
    kp = np.array(doc["annotations"][0]["keypoints"]).reshape(9, 3)
    doc["annotations"][0]["keypoints"] = kp[perm].ravel().tolist()
    path.write_text(json.dumps(doc))
    got = load_labels(import_labels(path, "coco", cloth_dir, tmp_path / "out", progress=False).out)
    vis = known[0].visible
    np.testing.assert_allclose(got.keypoints_uv[0][vis], known[0].xy[vis])
    # by order the same file reads differently
    raw, _ = read_labels(path, "coco", by_order=True)
    assert not np.allclose(raw[0].xy[vis], known[0].xy[vis])


def test_labelme_by_order(tmp_path, cloth_dir):
    known = _known(1)
    known[0].visible[:] = True
    known[0].xy[7] = (40.0, 41.0)
    folder = tmp_path / "lm"
    write_labelme(folder, known)
    doc = json.loads((folder / "000000.real_color.json").read_text())
    for k, shape in enumerate(doc["shapes"]):
        shape["label"] = f"point{k}"
    (folder / "000000.real_color.json").write_text(json.dumps(doc))
    with pytest.raises(LabelError, match="unknown keypoint name 'point0'"):
        import_labels(folder, "labelme", cloth_dir, tmp_path / "out", progress=False)
    got = load_labels(import_labels(folder, "labelme", cloth_dir, tmp_path / "out", by_order=True,
                                    progress=False).out)
    np.testing.assert_allclose(got.keypoints_uv[0], known[0].xy)


def test_cvat_by_order(tmp_path, cloth_dir):
    xy = np.random.default_rng(2).uniform(LO + 1, HI - 1, (9, 2))
    pts = ";".join(f"{x},{y}" for x, y in xy)
    path = tmp_path / "c.xml"
    path.write_text(f'<annotations><image id="0" name="000002.real_color.png" width="{SIZE}" height="{SIZE}">'
                    f'<points label="cloth" occluded="0" points="{pts}"/></image></annotations>')
    got = load_labels(import_labels(path, "cvat", cloth_dir, tmp_path / "out", by_order=True, progress=False).out)
    assert got.indices.tolist() == [2]
    np.testing.assert_allclose(got.keypoints_uv[0], xy)


# --- bad labels --------------------------------------------------------------------------------------
def _coco_doc(tmp_path) -> tuple[Path, dict]:
    path = tmp_path / "bad.json"
    write_coco(path, _known())
    return path, json.loads(path.read_text())


def _fails(path, fmt, cloth_dir, out, *must, by_order=False):
    with pytest.raises(LabelError) as info:
        import_labels(path, fmt, cloth_dir, out, by_order=by_order, progress=False)
    text = str(info.value)
    for piece in must:
        assert piece in text, f"{piece!r} not in {text!r}"
    assert not out.exists()
    return info.value


def test_coco_errors_name_file_image_field(tmp_path, cloth_dir):
    path, doc = _coco_doc(tmp_path)
    out = tmp_path / "out"
    # coordinate outside the image
    bad = json.loads(json.dumps(doc))
    bad["annotations"][1]["keypoints"][0] = SIZE + 3.0
    path.write_text(json.dumps(bad))
    _fails(path, "coco", cloth_dir, out, str(path), "000001.real_color.png", "corner_bl", "outside")
    # image-size mismatch
    bad = json.loads(json.dumps(doc))
    bad["images"][0]["width"] = 720
    path.write_text(json.dumps(bad))
    _fails(path, "coco", cloth_dir, out, "000000.real_color.png", "width/height", "720x96")
    # duplicate image id
    bad = json.loads(json.dumps(doc))
    bad["images"][2]["id"] = bad["images"][1]["id"]
    path.write_text(json.dumps(bad))
    _fails(path, "coco", cloth_dir, out, "000002.real_color.png", "images[2].id", "duplicate image id")
    # unknown image id
    bad = json.loads(json.dumps(doc))
    bad["annotations"][0]["image_id"] = 99
    path.write_text(json.dumps(bad))
    _fails(path, "coco", cloth_dir, out, "id 99", "annotations[0].image_id", "unknown image id")
    # an image that is not in the folder
    bad = json.loads(json.dumps(doc))
    bad["images"][0]["file_name"] = "000007.real_color.png"
    path.write_text(json.dumps(bad))
    _fails(path, "coco", cloth_dir, out, "000007.real_color.png", "unknown image")
    # wrong keypoint count
    bad = json.loads(json.dumps(doc))
    bad["annotations"][2]["keypoints"] = bad["annotations"][2]["keypoints"][:24]
    path.write_text(json.dumps(bad))
    _fails(path, "coco", cloth_dir, out, "000002.real_color.png", "annotations[2].keypoints", "24 values, expected 27")
    # missing keypoint: a visible keypoint with no number
    bad = json.loads(json.dumps(doc))
    bad["annotations"][0]["keypoints"][3] = None
    path.write_text(json.dumps(bad))
    _fails(path, "coco", cloth_dir, out, "annotations[0].keypoints[3]", "expected a number")
    # unknown keypoint name
    bad = json.loads(json.dumps(doc))
    bad["categories"][0]["keypoints"][8] = "sleeve"
    path.write_text(json.dumps(bad))
    _fails(path, "coco", cloth_dir, out, "categories[0].keypoints[8]", "unknown keypoint name 'sleeve'")


def test_labelme_cvat_trtm_errors(tmp_path, cloth_dir):
    out = tmp_path / "out"
    known = _known()
    # LabelMe: a keypoint neither placed nor declared hidden
    folder = _write("labelme", known, tmp_path)
    doc = json.loads((folder / "000001.real_color.json").read_text())
    doc["shapes"] = [s for s in doc["shapes"] if s["label"] != "mid_left"]
    (folder / "000001.real_color.json").write_text(json.dumps(doc))
    _fails(folder, "labelme", cloth_dir, out, "000001.real_color.json", "image 000001.real_color.png",
           "label=mid_left", "missing keypoint")
    # CVAT: missing keypoint, duplicate image id, size mismatch
    path = _write("cvat", known, tmp_path)
    text = path.read_text()
    bad = text.replace('<points label="corner_tr"', '<points label="corner_tr_x"', 1)
    path.write_text(bad)
    _fails(path, "cvat", cloth_dir, out, "image 000000.real_color.png", "unknown keypoint name 'corner_tr_x'")
    path.write_text(text.replace('id="2"', 'id="1"'))
    _fails(path, "cvat", cloth_dir, out, "000002.real_color.png", "image[2]@id", "duplicate image id")
    path.write_text(text.replace(f'width="{SIZE}"', 'width="100"', 1))
    _fails(path, "cvat", cloth_dir, out, "000000.real_color.png", "width/height", "100x96")
    path.write_text("<annotations><image")
    _fails(path, "cvat", cloth_dir, out, str(path), "not valid XML")
    # trtm: wrong row count, unknown image
    folder = _write("trtm", known, tmp_path)
    f = folder / "000002.real_keypoint.txt"
    f.write_text("\n".join(f.read_text().splitlines()[:8]) + "\n")
    _fails(folder, "trtm", cloth_dir, out, "000002.real_keypoint.txt", "rows", "8 rows, expected 9")
    f.unlink()
    (folder / "000005.real_keypoint.txt").write_text("20 20 1\n" * 9)
    _fails(folder, "trtm", cloth_dir, out, "000005.real_color.png", "unknown image")


def test_visible_keypoint_off_the_cloth(tmp_path, cloth_dir):
    known = _known(1)
    known[0].xy[0] = (2.0, 90.0)  # background corner of the fake image, 10 px from the cloth
    write_coco(tmp_path / "k.json", known)
    with pytest.raises(LabelError, match="corner_bl.*no cloth pixel within 6 px"):
        import_labels(tmp_path / "k.json", "coco", cloth_dir, tmp_path / "out", max_search_px=6, progress=False)
    assert not (tmp_path / "out").exists()
    # within reach, the border's cloth pixels give the height
    got = load_labels(import_labels(tmp_path / "k.json", "coco", cloth_dir, tmp_path / "out", progress=False).out)
    assert np.isclose(got.keypoints_xyz[0, 0, 2], (204.0 - FLAT_VALUE) / 1700.0)


def test_all_or_nothing(tmp_path):
    images = _images(tmp_path / "template_square" / "real" / "test", n=6)
    out = tmp_path / "out"
    good = _known(6)
    write_coco(tmp_path / "good.json", good[:4])
    import_labels(tmp_path / "good.json", "coco", images, out, progress=False)
    before = (out / "labels.json").read_bytes()
    labels = _known(6, seed=3)
    labels[2].xy[5] = (-4.0, 30.0)              # outside the image
    labels[4] = RawLabel(labels[4].image, labels[4].xy, labels[4].visible, (SIZE, 2 * SIZE), "memory")
    write_coco(tmp_path / "bad.json", labels)
    with pytest.raises(LabelImportError) as info:
        import_labels(tmp_path / "bad.json", "coco", images, out, progress=False)
    err = info.value
    assert sorted(f.image for f in err.failures) == ["000002.real_color.png", "000004.real_color.png"]
    assert "2 of 6 labelled images failed, nothing written" in str(err)
    assert "mid_right" in str(err) and "96x192" in str(err)
    assert (out / "labels.json").read_bytes() == before          # the previous import is untouched
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".out")]  # no half-built folder left
    report = import_labels(tmp_path / "bad.json", "coco", images, out, skip_bad=True, progress=False)
    assert report.imported == [0, 1, 3, 5]
    got = load_labels(out)
    assert got.indices.tolist() == [0, 1, 3, 5] and len(got.skipped) == 2
    assert not (out / "000002.real_depth.png").exists()


def test_load_labels_validates(tmp_path, cloth_dir):
    write_coco(tmp_path / "k.json", _known())
    out = import_labels(tmp_path / "k.json", "coco", cloth_dir, tmp_path / "out", progress=False).out
    doc = json.loads((out / "labels.json").read_text())
    cases = [("version", 7, "version"), ("cloth", "towel", "unknown cloth"),
             ("images", [dict(doc["images"][0], visible=[True] * 8)], "images[0].visible"),
             ("images", [dict(doc["images"][0], depth="../x.png")], "images[0].depth"),
             ("images", [doc["images"][0], doc["images"][0]], "duplicate image index")]
    for key, value, message in cases:
        bad = dict(doc, **{key: value})
        (out / "labels.json").write_text(json.dumps(bad))
        with pytest.raises(LabelError, match=message.replace("[", r"\[").replace("]", r"\]")):
            load_labels(out)


# --- fuzz: malformed files give LabelError, never a bare KeyError/IndexError/TypeError --------------
_json_values = st.recursive(st.none() | st.booleans() | st.integers(-10**6, 10**6) | st.floats(allow_nan=True)
                            | st.text(max_size=5), lambda inner: st.lists(inner, max_size=3)
                            | st.dictionaries(st.text(max_size=4), inner, max_size=3), max_leaves=6)


def _paths(obj, prefix=()):
    yield prefix
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _paths(v, prefix + (k,))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from _paths(v, prefix + (i,))


def _mutate(doc, data):
    doc = json.loads(json.dumps(doc))
    paths = [p for p in _paths(doc) if p]
    for _ in range(data.draw(st.integers(1, 3))):
        path = data.draw(st.sampled_from(paths))
        parent = doc
        try:
            for key in path[:-1]:
                parent = parent[key]
            if data.draw(st.booleans()):
                del parent[path[-1]]
            else:
                parent[path[-1]] = data.draw(_json_values)
        except (KeyError, IndexError, TypeError):
            pass  # an earlier mutation removed this place
    return doc


def _import_or_label_error(path, fmt, images, out, by_order=False):
    try:
        import_labels(path, fmt, images, out, by_order=by_order, progress=False)
    except LabelError as exc:
        assert str(exc).startswith(str(path)) or str(path) in str(exc)


_fuzz = settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture],
                 derandomize=True)


@pytest.fixture(scope="module")
def fuzz_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("fuzz")
    images = _images(root / "template_square" / "real" / "test", n=2)
    labels = _known(2)
    files = {"coco": root / "c.json", "labelme": root / "lm", "cvat": root / "c.xml", "trtm": root / "txt"}
    write_coco(files["coco"], labels)
    write_labelme(files["labelme"], labels)
    write_cvat(files["cvat"], labels, skeleton=True)
    write_trtm(files["trtm"], labels)
    return root, images, files


@_fuzz
@given(data=st.data())
def test_fuzz_coco(fuzz_dir, data):
    root, images, files = fuzz_dir
    doc = json.loads(files["coco"].read_text())
    path = root / "fuzz.json"
    path.write_text(json.dumps(_mutate(doc, data)))
    _import_or_label_error(path, "coco", images, root / "out-coco")


@_fuzz
@given(data=st.data())
def test_fuzz_labelme(fuzz_dir, data):
    root, images, files = fuzz_dir
    folder = root / "lm-fuzz"
    folder.mkdir(exist_ok=True)
    for f in sorted(files["labelme"].glob("*.json")):
        (folder / f.name).write_text(json.dumps(_mutate(json.loads(f.read_text()), data)))
    _import_or_label_error(folder, "labelme", images, root / "out-lm", by_order=data.draw(st.booleans()))


@_fuzz
@given(cut=st.integers(0, 4000), junk=st.text(alphabet='<>/="; ,.-0123456789abcdeflnoprstuxy', max_size=12),
       by_order=st.booleans())
def test_fuzz_cvat(fuzz_dir, cut, junk, by_order):
    root, images, files = fuzz_dir
    text = files["cvat"].read_text()
    cut = min(cut, len(text))
    path = root / "fuzz.xml"
    path.write_text(text[:cut] + junk + text[cut + len(junk):])
    _import_or_label_error(path, "cvat", images, root / "out-cvat", by_order=by_order)


@_fuzz
@given(rows=st.lists(st.lists(st.sampled_from(["1", "0", "-3", "2.5", "nan", "inf", "x", "1e9", "", "40"]),
                              max_size=4).map(" ".join), max_size=11))
def test_fuzz_trtm(fuzz_dir, rows):
    root, images, _ = fuzz_dir
    folder = root / "txt-fuzz"
    folder.mkdir(exist_ok=True)
    (folder / "000001.real_keypoint.txt").write_text("\n".join(rows))
    _import_or_label_error(folder, "trtm", images, root / "out-trtm")


# --- CLI ---------------------------------------------------------------------------------------------
def _cli(argv):
    from trtm_bench.cli import main

    return main(argv)


def test_cli_import(tmp_path, cloth_dir, capsys):
    write_coco(tmp_path / "k.json", _known())
    assert _cli(["import-labels", "--format", "coco", str(tmp_path / "k.json"), "--images", str(cloth_dir),
                 "--out", str(tmp_path / "out")]) == 0
    assert "3 labelled images" in capsys.readouterr().out
    assert _cli(["import-labels", "--format", "trtm", str(tmp_path / "k.json"), "--images", str(cloth_dir),
                 "--out", str(tmp_path / "out2")]) == 2
    err = capsys.readouterr().err
    assert "\nerror: " in "\n" + err and "real_keypoint.txt" in err and not (tmp_path / "out2").exists()


# --- markers ---------------------------------------------------------------------------------------
def _patch_image(positions: np.ndarray, colours: list[tuple[int, int, int]], size: int = 240):
    color = np.zeros((size, size, 3), np.uint8)
    mask = np.zeros((size, size), bool)
    mask[20:220, 20:220] = True
    color[mask] = (145, 150, 190)
    for (x, y), rgb in zip(positions, colours):
        r, c = int(round(y)), int(round(x))
        color[r - 5:r + 5, c - 5:c + 5] = rgb
    return color, mask


_RGB = {"green": (105, 150, 65), "yellow": (150, 155, 80), "orange": (240, 150, 130), "pink": (235, 115, 185)}


@pytest.mark.parametrize("quarter_turns", [0, 1])
def test_markers_found_and_named_on_a_drawn_cloth(quarter_turns):
    scheme = SCHEMES["template_square"]
    colour_of = {n: c for c, names in scheme.colours.items() for n in names}
    # the flat layout at 240 px: keypoints 80 px apart about the centre; image y runs down
    grid = np.array([[120 + 80 * (j % 3 - 1), 120 - 80 * (j // 3 - 1)] for j in range(9)], float)
    angle = quarter_turns * np.pi / 2
    rot = np.array([[np.cos(angle), np.sin(angle)], [-np.sin(angle), np.cos(angle)]])  # in (x, y-down)
    drawn = (grid - 120) @ rot.T + 120
    color, mask = _patch_image(drawn, [_RGB[colour_of[n]] for n in KEYPOINT_NAMES])
    markers = detect_markers(color, mask, scheme)
    assert len(markers) == 9
    xy, visible = name_markers(markers, "template_square", scheme, 240)
    assert visible.all()
    # the flat-most naming is the drawn one up to the square's half turn (colours fix the quarter turns)
    half_turn = [8, 7, 6, 5, 4, 3, 2, 1, 0]
    err = min(np.abs(xy - drawn).max(), np.abs(xy - drawn[half_turn]).max())
    assert err < 0.6


@needs_release
def test_markers_on_the_release_template_square(tmp_path):
    folder = RELEASE / "template_square" / "real" / "test"
    color = np.array(Image.open(folder / "000000.real_color.png").convert("RGB"))
    depth = np.array(Image.open(folder / "000000.real_depth.png"))[..., 0]
    sil = depth != 255
    xy, visible, markers = propose_image(color, depth, "template_square")
    assert visible.all() and len(markers) == 9           # the flat cloth shows all its markers
    rows, cols = np.nonzero(sil)
    box = np.array([[cols.min(), rows.max()], [cols.max(), rows.max()], [cols.min(), rows.min()],
                    [cols.max(), rows.min()]], float)   # bl, br, tl, tr in (x, y-down)
    corners = xy[[0, 2, 6, 8]]
    half_turn = corners[::-1]
    # each corner marker (a ~30 px patch) within 40 px of its silhouette corner and 25 px of the border
    assert min(np.linalg.norm(corners - box, axis=1).max(), np.linalg.norm(half_turn - box, axis=1).max()) < 40
    inside = ndimage.distance_transform_edt(sil)
    assert all(inside[int(y), int(x)] < 25 for x, y in corners)
    assert inside[int(xy[4, 1]), int(xy[4, 0])] > 150
    assert np.linalg.norm(xy[4] - [360, 360]) < 25        # the centre marker near the image centre
    # proposals for the ten images: every marker on the cloth; they import like any labels
    proposals = propose_labels(folder, tmp_path / "proposals.json", "template_square", progress=False)
    counts = [int(p.visible.sum()) for p in proposals]
    print("template_square markers per image:", counts)
    assert len(proposals) == 10 and counts[0] == 9 and sum(counts) >= 40
    for p in proposals:
        d = np.array(Image.open(folder / p.image.replace("color", "depth")))[..., 0] != 255
        for x, y in p.xy[p.visible]:
            assert d[int(y), int(x)]
    got = load_labels(import_labels(tmp_path / "proposals.json", "coco", folder, tmp_path / "real", progress=False).out)
    assert got.visible.sum() == sum(counts)
    z = got.keypoints_xyz[0][:, 2]
    assert np.all((z > 0.0) & (z < 0.03))                 # the flat cloth: within 3 cm of the table
    span = got.keypoints_xyz[0][[0, 2, 6, 8], :2]
    side = np.linalg.norm(span[1] - span[0])
    assert 0.22 < side < 0.30                              # markers sit a little inside the 0.30 m edge


@needs_release
@pytest.mark.parametrize("cloth", ["larger_square", "rectangle", "shirt"])
def test_markers_on_the_other_release_cloths(cloth):
    folder = RELEASE / cloth / "real" / "test"
    counts = []
    for i in (0, 4):
        color = np.array(Image.open(folder / f"{i:06d}.real_color.png").convert("RGB"))
        depth = np.array(Image.open(folder / f"{i:06d}.real_depth.png"))[..., 0]
        xy, visible, markers = propose_image(color, depth, cloth)
        counts.append(int(visible.sum()))
        for x, y in xy[visible]:
            assert depth[int(y), int(x)] != 255
    print(cloth, "markers in images 0 and 4:", counts)
    assert counts[0] == 9 and counts[1] >= 4


def test_cli_propose(tmp_path, capsys):
    # a plain cloth: no markers found, every keypoint proposed as not labelled, and the file imports
    images = _images(tmp_path / "template_square" / "real" / "test", n=2)
    out = tmp_path / "p.json"
    assert _cli(["propose-labels", "--images", str(images), "--out", str(out)]) == 0
    assert "2 images, 0 markers found" in capsys.readouterr().out
    doc = json.loads(out.read_text())
    assert [a["num_keypoints"] for a in doc["annotations"]] == [0, 0]
    got = load_labels(import_labels(out, "coco", images, tmp_path / "real", progress=False).out)
    assert len(got) == 2 and not got.visible.any()
    other = _images(tmp_path / "smaller_square" / "real" / "test", n=1)
    assert _cli(["propose-labels", "--images", str(other), "--out", str(tmp_path / "q.json")]) == 2
    assert "no marker scheme" in capsys.readouterr().err and not (tmp_path / "q.json").exists()


@needs_release
@pytest.mark.parametrize("cloth", ["rectangle", "shirt"])
def test_marker_scheme_fits_the_flat_cloth(cloth):
    """Which midpoint pair is orange and which pink: the registered scheme fits the flat photo better."""
    import dataclasses

    from trtm_bench.data.markers import _flat_layout_px, _rigid_residual

    folder = RELEASE / cloth / "real" / "test"
    color = np.array(Image.open(folder / "000000.real_color.png").convert("RGB"))
    depth = np.array(Image.open(folder / "000000.real_depth.png"))[..., 0]
    scheme = SCHEMES[cloth]
    swapped = dict(scheme.colours)
    swapped["orange"], swapped["pink"] = swapped["pink"], swapped["orange"]
    markers = detect_markers(color, depth != 255, scheme)
    flat = _flat_layout_px(cloth, 720)
    rms = []
    for s in (scheme, dataclasses.replace(scheme, colours=swapped)):
        xy, visible = name_markers(markers, cloth, s, 720)
        assert visible.all()
        rms.append(np.sqrt(_rigid_residual(flat, np.stack([xy[:, 0], -xy[:, 1]], 1)) / 9))
    assert rms[0] < 0.9 * rms[1]
