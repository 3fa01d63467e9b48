"""Bad inputs to the dataset pipeline: replaced shards, stray and stale files, absurd arguments.

Every case asserts the named error (or the logged warning) and that nothing outside the command's
own output was written or lost. Shards are made by hand from a template's rest mesh (no simulator
runs), so each case takes well under a second.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import stat
from pathlib import Path

import numpy as np
import pytest

from trtm_bench.cloth.templates import square
from trtm_bench.data import schema
from trtm_bench.data.generate import GenerateError, generate_tier
from trtm_bench.data.loaders import load_dataset
from trtm_bench.data.shards import DataError, read_shard, shard_name, write_manifest, write_shard
from trtm_bench.errors import InputError
from trtm_bench.io import atomic_write_bytes

IMAGE = 32


def _snapshot(root: Path) -> dict[str, bytes]:
    """Every file under `root` (relative posix path -> bytes)."""
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def _outside(snapshot: dict[str, bytes], own: str) -> dict[str, bytes]:
    return {k: v for k, v in snapshot.items() if not (k == own or k.startswith(own + "/"))}


def _fake_shard(folder: Path, index: int, shard_size: int, count: int, config_sha: str = "0" * 64,
                tier: str = "drag") -> None:
    # A shard of `count` rest-pose squares (the template `train` uses), slightly jittered.
    tmpl = square()
    first = index * shard_size
    rng = np.random.default_rng(index)
    n_vertices = len(tmpl.vertices_rest)
    vertices = (np.broadcast_to(tmpl.vertices_rest, (count, n_vertices, 3))
                + rng.normal(0, 1e-3, (count, n_vertices, 3))).astype(np.float32)
    depth = rng.integers(0, 255, (count, IMAGE, IMAGE), dtype=np.uint8)
    arrays = {
        schema.VERTICES: vertices, schema.SEED: np.arange(first, first + count, dtype=np.int64),
        schema.ATTEMPTS: np.ones(count, dtype=np.int64), schema.ACTIONS: np.array(["[]"] * count),
        schema.SAMPLE_INDEX: np.arange(first, first + count, dtype=np.int64),
        schema.HEIGHT: np.zeros((count, IMAGE, IMAGE), dtype=np.float16), schema.DEPTH_U8: depth,
        schema.SILHOUETTE: depth != 255,
        schema.CAMERA: np.tile([0.0, 0.0, 0.40 / IMAGE, 1.0], (count, 1)),
        schema.VISIBLE: np.ones((count, n_vertices), dtype=bool),
        schema.KEYPOINTS: tmpl.keypoints.astype(np.int64), schema.FACES: tmpl.faces.astype(np.int64),
    }
    write_shard(folder / shard_name(index), arrays, {"index": index, "first_sample": first, "tier": tier,
                                                     "config_sha256": config_sha, "rejected_draws": 0,
                                                     "rejections": []})


def _fake_set(folder: Path, count: int = 8, shard_size: int = 2, config_sha: str = "0" * 64,
              meta: dict | None = None) -> dict:
    folder.mkdir(parents=True, exist_ok=True)
    for s in range((count + shard_size - 1) // shard_size):
        _fake_shard(folder, s, shard_size, min(shard_size, count - s * shard_size), config_sha)
    return write_manifest(folder, {"tier": "drag", "count": count, "shard_size": shard_size, **(meta or {})})


def _replace_shard(folder: Path, dst: int, src: int) -> None:
    # A shard copied over another, its sidecar too: each file still verifies against its own sidecar.
    for suffix in (".npz", ".json"):
        shutil.copyfile((folder / shard_name(src)).with_suffix(suffix), (folder / shard_name(dst)).with_suffix(suffix))


def _generated_config(folder: Path, **kw) -> dict:
    # The manifest of an empty generate run: its config_sha256 is what fresh shards of these settings carry.
    return generate_tier("drag", 0, folder, progress=False, **kw)


# ---- 1. integrity: shards are checked against the manifest -------------------------------------------------

def test_a_shard_replaced_by_another_does_not_load(tmp_path):
    root = tmp_path / "set"
    _fake_set(root, count=4)
    _replace_shard(root, 0, 1)
    before = _snapshot(tmp_path)
    ds = load_dataset(root)
    with pytest.raises(DataError, match=r"shard-00000\.npz.*(field sha256|field file)"):
        [ds[i][schema.SAMPLE_INDEX] for i in range(len(ds))]
    with pytest.raises(DataError, match=r"shard-00000\.npz: field sha256 .* manifest"):
        load_dataset(root).fingerprint()
    # Alone (no manifest at hand) the copied sidecar names the other shard's file.
    with pytest.raises(DataError, match=r"shard-00000\.json: field file is 'shard-00001\.npz'"):
        read_shard(root / shard_name(0))
    assert _snapshot(tmp_path) == before


def test_a_manifest_rebuilt_over_a_replaced_shard_leaves_it_out(tmp_path):
    root = tmp_path / "set"
    _fake_set(root, count=4)
    _replace_shard(root, 0, 1)
    manifest = write_manifest(root, {"tier": "drag", "count": 4, "shard_size": 2})
    assert [s["file"] for s in manifest["shards"]] == [shard_name(1)]
    ds = load_dataset(root)
    assert sorted(ds[i][schema.SAMPLE_INDEX] for i in range(len(ds))) == [2, 3]


@pytest.mark.parametrize("field, value, message", [
    ("first_sample", 4, r"shards\[0\]: field first_sample is 4, expected 0"),
    ("file", "shard-00001.npz", r"shards\[0\]: field file is 'shard-00001\.npz', expected 'shard-00000\.npz'"),
    ("file", "../../elsewhere.npz", r"shards\[0\]: field file is '\.\./\.\./elsewhere\.npz'"),
    ("count", 3, r"shards\[0\]: field count is 3, expected at most shard_size 2"),
    ("count", -1, r"shards\[0\]: field count is -1, expected an integer >= 0"),
    ("sha256", "zz", r"shards\[0\]: field sha256 is 'zz', expected 64 hex digits"),
    ("index", "0", r"shards\[0\]: field index is '0', expected an integer"),
])
def test_a_manifest_entry_out_of_place_is_named(tmp_path, field, value, message):
    root = tmp_path / "set"
    _fake_set(root, count=4)
    path = root / "manifest.json"
    manifest = json.loads(path.read_text())
    manifest["shards"][0][field] = value
    path.write_text(json.dumps(manifest))
    before = _snapshot(tmp_path)
    with pytest.raises(DataError, match=rf"manifest\.json: {message}"):
        load_dataset(root)
    assert _snapshot(tmp_path) == before


def test_a_manifest_listing_a_shard_twice_or_overlapping_ranges_is_named(tmp_path):
    root = tmp_path / "set"
    _fake_set(root, count=4)
    path = root / "manifest.json"
    manifest = json.loads(path.read_text())
    manifest["shards"].append(dict(manifest["shards"][1]))
    manifest["samples"] = 6
    path.write_text(json.dumps(manifest))
    with pytest.raises(DataError, match=r"manifest\.json: shards\[2\] field file 'shard-00001\.npz' is listed twice"):
        load_dataset(root)
    # A manifest without shard_size can still not claim two shards for one range of samples.
    manifest["shards"] = manifest["shards"][:2]
    manifest["samples"] = 4
    del manifest["shard_size"]
    manifest["shards"][1]["first_sample"] = 1
    path.write_text(json.dumps(manifest))
    with pytest.raises(DataError, match=r"shards\[1\] field first_sample: samples 1-2 overlap those of shard-00000"):
        load_dataset(root)


def test_a_shard_holding_other_samples_than_the_manifest_says_is_named(tmp_path):
    # The manifest and sidecar agree on the checksum, but the samples inside are another range.
    root = tmp_path / "set"
    _fake_set(root, count=4)
    arrays = read_shard(root / shard_name(1))
    arrays[schema.SAMPLE_INDEX] = np.array([0, 1])
    side = json.loads((root / "shard-00001.json").read_text())
    write_shard(root / shard_name(1), arrays, {k: side[k] for k in ("index", "first_sample", "tier", "config_sha256",
                                                                      "rejected_draws", "rejections")})
    write_manifest(root, {"tier": "drag", "count": 4, "shard_size": 2})
    with pytest.raises(DataError, match=r"shard-00001\.npz: field sample_index holds samples 0-1, expected 2-3"):
        load_dataset(root)[2]


def test_the_fingerprint_and_the_reads_open_each_shard_once(tmp_path, monkeypatch):
    import builtins
    import io

    root = tmp_path / "set"
    _fake_set(root, count=6)
    opened = []
    real_open = io.open

    def counting_open(file, *args, **kwargs):
        if str(file).endswith(".npz"):
            opened.append(Path(file).name)
        return real_open(file, *args, **kwargs)

    monkeypatch.setattr(io, "open", counting_open)
    monkeypatch.setattr(builtins, "open", counting_open)
    ds = load_dataset(root, cache_shards=None)
    fp = ds.fingerprint()
    for i in range(len(ds)):
        ds[i]
    # Checked against the manifest and decoded from one read of each file.
    assert sorted(opened) == [shard_name(s) for s in range(3)]
    # A dataset that does not keep every shard hashes them (without decoding) and agrees.
    opened.clear()
    assert load_dataset(root, cache_shards=2).fingerprint() == fp
    assert sorted(opened) == [shard_name(s) for s in range(3)]


def test_train_does_not_resume_on_a_replaced_shard(tmp_path):
    from trtm_bench.model.gnn import GNNConfig
    from trtm_bench.model.train import TrainConfig, train

    tiny = GNNConfig(backbone_depth=18, backbone_width=8, image_size=IMAGE, width=16, encoder_hidden=16,
                     decoder_hidden=16, steps=2)
    data, out = tmp_path / "set" / "drag", tmp_path / "model"
    _fake_set(data, count=4, shard_size=2)
    train(data, out, tiny, TrainConfig(epochs=1, batch_size=2, augment=False, noise=None), progress=False)
    _replace_shard(data, 0, 1)
    before = _snapshot(tmp_path)
    with pytest.raises(DataError, match=r"shard-00000\.npz"):
        train(data, out, tiny, TrainConfig(epochs=2, batch_size=2, augment=False, noise=None), progress=False)
    assert _snapshot(tmp_path) == before  # last.pt, history and metrics as they were


# ---- 2. atomic writes: the umask's mode, the folder flushed -------------------------------------------------

@pytest.mark.skipif(os.name != "posix", reason="file modes and umask are POSIX")
@pytest.mark.parametrize("umask, mode", [(0o022, 0o644), (0o007, 0o660), (0o002, 0o664)])
def test_atomic_writes_take_the_umask(tmp_path, umask, mode):
    old = os.umask(umask)
    try:
        atomic_write_bytes(tmp_path / "new.bin", b"data")
        with open(tmp_path / "plain.bin", "wb") as fh:
            fh.write(b"data")
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "new.bin").stat().st_mode) == mode
    assert stat.S_IMODE((tmp_path / "plain.bin").stat().st_mode) == mode
    assert sorted(p.name for p in tmp_path.iterdir()) == ["new.bin", "plain.bin"]


@pytest.mark.skipif(os.name != "posix", reason="folders open only on POSIX")
def test_atomic_writes_flush_the_folder_after_the_rename(tmp_path, monkeypatch):
    synced = []
    real = os.fsync

    def fsync(fd):
        synced.append(stat.S_ISDIR(os.fstat(fd).st_mode))
        return real(fd)

    monkeypatch.setattr(os, "fsync", fsync)
    atomic_write_bytes(tmp_path / "a.json", b"{}")
    assert synced == [False, True]  # the data, then the folder that now names it


# ---- 3. a stray file named like a shard -------------------------------------------------------------------

def test_a_stray_shard_like_file_is_ignored_with_a_warning_and_kept(tmp_path, caplog):
    out = tmp_path / "gen"
    out.mkdir()
    (out / "shard-final.npz").write_bytes(b"a user's own file")
    (out / "shard-1.npz").write_bytes(b"not a name the generator writes")
    (out / "shard-final.json").write_text("{}")
    before = _snapshot(tmp_path)
    with caplog.at_level(logging.WARNING):
        manifest = _generated_config(out, shard_size=2, template="smaller_square", image_size=IMAGE)
    assert manifest["shards"] == []
    assert "shard-final.npz" in caplog.text and "shard-1.npz" in caplog.text and "left as they are" in caplog.text
    after = _snapshot(tmp_path)
    assert {k: after[k] for k in before} == before and set(after) - set(before) == {"gen/manifest.json"}
    assert load_dataset(out).fingerprint()


def test_a_manifest_naming_a_stray_file_is_a_data_error(tmp_path):
    root = tmp_path / "set"
    _fake_set(root, count=2)
    shutil.copyfile(root / shard_name(0), root / "shard-final.npz")
    shutil.copyfile(root / "shard-00000.json", root / "shard-final.json")
    path = root / "manifest.json"
    manifest = json.loads(path.read_text())
    manifest["shards"][0]["file"] = "shard-final.npz"
    path.write_text(json.dumps(manifest))
    before = _snapshot(tmp_path)
    with pytest.raises(DataError, match=r"field file is 'shard-final\.npz', expected 'shard-00000\.npz'"):
        load_dataset(root)
    assert _snapshot(tmp_path) == before


# ---- 4. a smaller count removes the higher shards, and says so -------------------------------------------

def test_a_smaller_count_removes_only_the_generators_higher_shards_and_says_so(tmp_path, caplog):
    out = tmp_path / "gen"
    kw = dict(shard_size=2, template="smaller_square", image_size=IMAGE, seed=3)
    config_sha = _generated_config(out, **kw)["config_sha256"]
    _fake_set(out, count=6, shard_size=2, config_sha=config_sha)
    (out / "notes.txt").write_text("keep me")
    (out / "shard-00009.npz.bak").write_bytes(b"keep me too")
    before = _snapshot(tmp_path)
    with caplog.at_level(logging.WARNING):
        manifest = generate_tier("drag", 2, out, progress=False, **kw)  # shard 0 is fresh: no simulation
    assert [s["file"] for s in manifest["shards"]] == [shard_name(0)]
    removed = {"shard-00001.npz", "shard-00001.json", "shard-00002.npz", "shard-00002.json"}
    for name in removed:
        assert name in caplog.text
    assert "larger count" in caplog.text
    after = _snapshot(tmp_path)
    assert set(before) - set(after) == {f"gen/{n}" for n in removed}
    assert {k: v for k, v in after.items() if k != "gen/manifest.json"} == \
        {k: v for k, v in before.items() if k != "gen/manifest.json" and k[4:] not in removed}


# ---- 5. stale temp files of killed writes ----------------------------------------------------------------

def test_generate_removes_its_own_stale_temp_files_only(tmp_path, caplog):
    out = tmp_path / "gen"
    out.mkdir()
    own = [".shard-00000.npz.abcd1234.tmp", ".shard-00003.json.k2_9xyzq.tmp", ".manifest.json.0123abcd.tmp"]
    others = [".notes.txt.abcd1234.tmp", ".shard-00000.npz.tmp", "shard-00000.npz.abcd1234.tmp",
              ".shard-final.npz.abcd1234.tmp"]
    for name in own + others:
        (out / name).write_bytes(b"partial")
    (tmp_path / ".shard-00000.npz.abcd1234.tmp").write_bytes(b"another folder's")
    before = _snapshot(tmp_path)
    with caplog.at_level(logging.WARNING):
        _generated_config(out, shard_size=2, template="smaller_square", image_size=IMAGE)
    after = _snapshot(tmp_path)
    assert set(before) - set(after) == {f"gen/{n}" for n in own}
    assert all(n in caplog.text for n in own)
    assert all(after[k] == v for k, v in before.items() if k in after)


def test_a_job_of_several_leaves_the_other_jobs_temp_files(tmp_path):
    out = tmp_path / "gen"
    out.mkdir()
    names = [".shard-00000.npz.abcd1234.tmp", ".shard-00001.npz.abcd1234.tmp", ".shard-00002.json.abcd1234.tmp",
             ".manifest.json.abcd1234.tmp"]
    for name in names:
        (out / name).write_bytes(b"partial")
    generate_tier("drag", 0, out, progress=False, job=(1, 2))
    # Only shard 1 is this job's; another job may be writing shards 0 and 2, or the manifest, now.
    assert sorted(p.name for p in out.glob(".*.tmp")) == sorted(set(names) - {".shard-00001.npz.abcd1234.tmp"})


# ---- 6. generate's arguments are bounded -----------------------------------------------------------------

@pytest.mark.parametrize("kw, message", [
    ({"count": 10 ** 12}, r"count: expected an integer in \[0, 10000000\], got 1000000000000"),
    ({"count": -1}, r"count: expected an integer in \[0, "),
    ({"count": 2.5}, r"count: expected an integer .* got 2\.5"),
    ({"count": True}, r"count: expected an integer .* got True"),
    ({"shard_size": 0}, r"shard_size: expected an integer in \[1, 4096\], got 0"),
    ({"shard_size": 10 ** 9}, r"shard_size: expected an integer in \[1, 4096\]"),
    ({"batch": 10 ** 9}, r"batch: expected an integer in \[1, 4096\]"),
    ({"image_size": 10 ** 6}, r"image_size: expected an integer in \[16, 2048\], got 1000000"),
    ({"image_size": 4}, r"image_size: expected an integer in \[16, 2048\], got 4"),
    ({"seed": -1}, r"seed: expected an integer in \[0, "),
    ({"job": (0, 0)}, r"job K: expected an integer in \[1, "),
    ({"job": (2, 2)}, r"job I: expected an integer in \[0, 1\], got 2"),
    ({"slip": float("nan")}, r"slip: expected 0 <= slip < 1"),
    ({"executor": "slurm"}, r"executor: expected 'local' or 'ray'"),
    ({"template": "hexagon"}, r"template: unknown template 'hexagon'"),
])
def test_absurd_generate_arguments_are_named_and_write_nothing(tmp_path, kw, message):
    args = dict(count=4, shard_size=2, batch=2, template="smaller_square", progress=False, image_size=IMAGE)
    args.update(kw)
    (tmp_path / "other.txt").write_text("untouched")
    before = _snapshot(tmp_path)
    with pytest.raises(GenerateError, match=message) as info:
        generate_tier("drag", out=tmp_path / "gen", **args)
    assert isinstance(info.value, InputError)
    assert _snapshot(tmp_path) == before and not (tmp_path / "gen").exists()
