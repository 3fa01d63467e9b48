"""`trtm-bench publish`: the generated shards as a Hugging Face dataset folder and a Croissant description,
read back offline by `datasets`, `mlcroissant` and our own loader, array for array, byte for byte."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
import yaml

# Offline before `datasets` is imported: it reads these once, at import.
os.environ.setdefault("HF_DATASETS_OFFLINE", "1")
os.environ.setdefault("HF_HUB_OFFLINE", "1")

pytest.importorskip("pyarrow")
datasets = pytest.importorskip("datasets")
mlc = pytest.importorskip("mlcroissant")

from trtm_bench.cli import main  # noqa: E402
from trtm_bench.data import schema  # noqa: E402
from trtm_bench.data.card import PUBLISHED_SPLITS, dataset_card  # noqa: E402
from trtm_bench.data.loaders import load_dataset, split_of  # noqa: E402
from trtm_bench.data.publish import MARKER, PublishError, hf_features, publish_dataset  # noqa: E402
from trtm_bench.data.shards import (DataError, read_manifest, read_shard, shard_name, write_manifest,  # noqa: E402
                                    write_shard)

ROOT = Path(__file__).resolve().parents[2]
H, W, V, F = 6, 5, 12, 4  # H != W: a transposed image cannot pass
# drag's 30 samples fall in all three splits (val: 18, test: 26 and 28); drop's 12 are all train.
COUNTS = {"drag": (30, 8), "drop": (12, 5)}
ARRAY_FIELDS = [k for k in schema.FIELDS if k not in (schema.ACTIONS,)]


def _tier(folder: Path, tier: str, count: int, shard_size: int, seed: int) -> None:
    """A tier of random samples of every field, written with the generator's own shard writer."""
    rng = np.random.default_rng(seed)
    folder.mkdir(parents=True)
    faces = rng.integers(0, V, (F, 3)).astype(np.int64)
    keypoints = rng.choice(V, 9, replace=False).astype(np.int64)
    for index in range(-(-count // shard_size)):
        first = index * shard_size
        n = min(shard_size, count - first)
        heights = rng.normal(0.0, 0.02, (n, H, W)).astype(np.float16)
        arrays = {
            schema.VERTICES: rng.normal(0.0, 0.1, (n, V, 3)).astype(np.float32),
            schema.SEED: rng.integers(0, 2 ** 62, n, dtype=np.int64),
            schema.ATTEMPTS: rng.integers(1, 4, n).astype(np.int64),
            schema.ACTIONS: np.array([json.dumps([{"yaw": float(rng.random()), "note": "é"}]) for _ in range(n)]),
            schema.SAMPLE_INDEX: np.arange(first, first + n, dtype=np.int64),
            schema.HEIGHT: heights,
            schema.DEPTH_U8: rng.integers(0, 256, (n, H, W), dtype=np.uint8),
            schema.SILHOUETTE: heights > 0,
            schema.CAMERA: rng.normal(0.0, 1.0, (n, 4)),
            schema.VISIBLE: rng.random((n, V)) > 0.5,
            schema.KEYPOINTS: keypoints, schema.FACES: faces,
        }
        write_shard(folder / shard_name(index), arrays, {"index": index, "first_sample": first, "tier": tier,
                                                         "config_sha256": "0" * 64, "rejected_draws": 0})
    write_manifest(folder, {"tier": tier, "template": "template_square", "count": count, "shard_size": shard_size,
                            "version": "test"})


@pytest.fixture(scope="module")
def source(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("synthetic")
    for k, (tier, (count, size)) in enumerate(COUNTS.items()):
        _tier(root / tier, tier, count, size, seed=k)
    return root


@pytest.fixture(scope="module")
def published(source, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("pub") / "published"
    publish_dataset(source, out, rows_per_file=4, rows_per_group=3, progress=False)
    return out


@pytest.fixture(scope="module")
def expected(source) -> dict[tuple[str, int], dict[str, np.ndarray]]:
    """Every sample of the source shards, read by the shard reader: (tier, sample index) -> field -> array."""
    out = {}
    for tier in COUNTS:
        manifest = read_manifest(source / tier)
        for entry in manifest["shards"]:
            arrays = read_shard(source / tier / entry["file"], expect=entry)
            for row, index in enumerate(arrays[schema.SAMPLE_INDEX]):
                out[(tier, int(index))] = {k: (a if schema.FIELDS[k].per_shard else a[row]) for k, a in arrays.items()}
    return out


def _same(got: dict, want: dict[str, np.ndarray], where: str, fields: list[str] = ARRAY_FIELDS,
          native: bool = True) -> None:
    """`got` (field -> a reader's value) holds the stored arrays of `fields`: shape and bytes, and with
    `native` the stored dtype too (else Python values, which must convert to it without loss)."""
    for name in fields:
        stored = np.asarray(want[name])
        value = np.asarray(got[name])  # a decoded PNG too
        if native:
            assert value.dtype == stored.dtype, f"{where} {name}: dtype {value.dtype}, stored {stored.dtype}"
        else:
            assert np.array_equal(value, value.astype(stored.dtype)), f"{where} {name}: not exact in {stored.dtype}"
            value = value.astype(stored.dtype)
        assert value.shape == stored.shape, f"{where} {name}: shape {value.shape}, stored {stored.shape}"
        assert value.tobytes() == stored.tobytes(), f"{where} {name}: bytes differ"
    actions = got[schema.ACTIONS]
    assert (actions.decode() if isinstance(actions, bytes) else str(actions)) == str(want[schema.ACTIONS]), where


def _published_split(index: int) -> str:
    return PUBLISHED_SPLITS[split_of(index)]


def test_datasets_reads_every_config_and_split_byte_for_byte(published, expected, tmp_path):
    card = yaml.safe_load((published / "README.md").read_text().split("---\n")[1])
    configs = {c["config_name"]: [f["split"] for f in c["data_files"]] for c in card["configs"]}
    assert configs == {"default": ["train", "validation", "test"], "drag": ["train", "validation", "test"],
                       "drop": ["train"]}
    seen = set()
    for config, splits in configs.items():
        for split in splits:
            ds = datasets.load_dataset(str(published), config, split=split, cache_dir=str(tmp_path / "cache"))
            assert ds.features[schema.VERTICES] == datasets.Array2D(shape=(V, 3), dtype="float32")
            assert ds.features[schema.HEIGHT] == datasets.Array2D(shape=(H, W), dtype="float16")
            assert ds.features[schema.DEPTH_U8] == datasets.Image()
            for row in ds.with_format("numpy", dtype=None):
                key = (str(row["tier"]), int(row[schema.SAMPLE_INDEX]))
                assert config in ("default", key[0]) and _published_split(key[1]) == split
                _same(row, expected[key], f"datasets {config}/{split} {key}")
                if config == "default":
                    seen.add(key)
    assert seen == set(expected)


def test_parquet_files_read_alone_and_streaming(published, expected, tmp_path):
    files = sorted(p.relative_to(published).as_posix() for p in published.rglob("*.parquet"))
    # drag: 27 train rows in 7 files of 4, 1 validation row, 2 test rows; drop: 12 train rows in 3 files.
    assert files[0] == "data/drag/test-00000-of-00001.parquet" and len(files) == 1 + 7 + 1 + 3
    import pyarrow.parquet as pq

    meta = pq.ParquetFile(published / "data/drag/train-00000-of-00007.parquet").metadata
    assert [meta.row_group(i).num_rows for i in range(meta.num_row_groups)] == [3, 1]
    plain = datasets.load_dataset("parquet", data_files={"train": str(published / "data/*/train-*.parquet")},
                                  split="train", cache_dir=str(tmp_path / "cache"))
    assert plain.features[schema.DEPTH_U8] == datasets.Image()  # from the files' own schema metadata
    streamed = datasets.load_dataset(str(published), split="train", streaming=True)
    rows = {}
    for ds in (plain, streamed):
        for row in ds:
            rows[(ds is plain, row["tier"], row[schema.SAMPLE_INDEX])] = row
            _same(row, expected[(row["tier"], row[schema.SAMPLE_INDEX])], f"parquet {row['tier']}", native=False)
    train = {k for k in expected if _published_split(k[1]) == "train"}
    assert {k[1:] for k in rows if k[0]} == train == {k[1:] for k in rows if not k[0]}


def test_croissant_records_are_the_stored_arrays(published, expected):
    doc = json.loads((published / "croissant.json").read_text())
    assert doc["conformsTo"] == "http://mlcommons.org/croissant/1.0"
    assert doc["distribution"][0]["encodingFormat"] == "application/x-parquet"
    columns = [f["source"]["extract"].get("column") for f in doc["recordSet"][0]["field"]]
    assert columns[:-1] == list(hf_features({"V": V, "F": F, "H": H, "W": W})[0])
    seen = set()
    for record in mlc.Dataset(jsonld=published / "croissant.json").records(record_set="samples"):
        got = {k.split("/", 1)[1]: v for k, v in record.items()}
        key = (got["tier"].decode(), int(got[schema.SAMPLE_INDEX]))
        assert got["split"].decode() == _published_split(key[1])
        _same(got, expected[key], f"croissant {key}")
        seen.add(key)
    assert seen == set(expected)


def test_our_loader_on_the_source_serves_the_same_arrays(source, expected):
    ds = load_dataset(source)
    assert len(ds) == len(expected)
    for i in range(len(ds)):
        item = ds[i]
        got = {k: (v.numpy() if hasattr(v, "numpy") else v) for k, v in item.items()}
        # The loader serves every field but the attempts and the template's faces.
        # (it serves heights as float32 tensors, for the network)
        _same(got, expected[(item["tier"], item[schema.SAMPLE_INDEX])], f"loader {i}",
              [k for k in ARRAY_FIELDS if k not in (schema.ATTEMPTS, schema.FACES)], native=False)


def test_the_two_cards_come_from_one_function(published):
    assert (ROOT / "data" / "README.md").read_text() == dataset_card(), \
        "data/README.md is not dataset_card(): rewrite it with `trtm-bench card`"
    text = (published / "README.md").read_text()
    _, header, body = text.split("---\n", 2)
    header = yaml.safe_load(header)
    assert header["license"] == "mit" and header["pretty_name"] and header["task_categories"] and header["tags"]
    # The card's YAML features and the Parquet files' metadata are the same features.
    import pyarrow.parquet as pq

    meta = json.loads(pq.read_schema(next(published.rglob("*.parquet"))).metadata[b"huggingface"])
    for info in header["dataset_info"]:
        assert datasets.Features._from_yaml_list(info["features"]) == \
            datasets.Features.from_dict(meta["info"]["features"])
    shards_card = dataset_card()
    for paragraph in ("Images are registered as the paper prescribes", "## How the cloths compare",
                      "@inproceedings{wang2024trtm", "| `height_m` | `[H, W]` float16 |"):
        assert paragraph in body
    shared = [p for p in shards_card.split("\n\n")
              if p.startswith(("Images are registered", "| source | n | coverage"))]
    assert len(shared) == 2 and all(p in body for p in shared)


def test_republish_replaces_its_own_output_and_is_deterministic(source, tmp_path):
    out = tmp_path / "pub"
    publish_dataset(source, out, rows_per_file=4, rows_per_group=3, progress=False)
    first = {p.relative_to(out).as_posix(): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    publish_dataset(source, out, rows_per_file=100, rows_per_group=50, progress=False)
    second = sorted(p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file())
    assert "data/drag/train-00000-of-00001.parquet" in second and "data/drag/train-00006-of-00007.parquet" not in second
    assert sorted(json.loads((out / MARKER).read_text())["files"]) == [f for f in second if f != MARKER]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["pub"]  # no temp folder left beside
    publish_dataset(source, out, rows_per_file=4, rows_per_group=3, progress=False)
    again = {p.relative_to(out).as_posix(): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    assert again == first  # same shards and settings, same bytes


def _snapshot(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_a_foreign_out_folder_is_refused_untouched(source, tmp_path):
    out = tmp_path / "mine"
    (out / "data").mkdir(parents=True)
    (out / "notes.txt").write_text("my notes\n")
    (out / "data" / "train-00000-of-00001.parquet").write_bytes(b"not ours")
    before = _snapshot(tmp_path)
    with pytest.raises(PublishError, match=r"mine: not empty and not written by `trtm-bench publish`"):
        publish_dataset(source, out, progress=False)
    assert _snapshot(tmp_path) == before and sorted(p.name for p in tmp_path.iterdir()) == ["mine"]


def test_an_earlier_publish_with_a_file_added_or_changed_is_refused_untouched(source, tmp_path):
    out = tmp_path / "pub"
    publish_dataset(source, out, rows_per_file=100, rows_per_group=50, progress=False)
    (out / "data" / "drag" / "mine.txt").write_text("added by hand\n")
    before = _snapshot(tmp_path)
    with pytest.raises(PublishError, match=r"mine\.txt: not a file `trtm-bench publish` wrote"):
        publish_dataset(source, out, progress=False)
    assert _snapshot(tmp_path) == before
    (out / "data" / "drag" / "mine.txt").unlink()
    (out / "README.md").write_text("edited\n")
    before = _snapshot(tmp_path)
    with pytest.raises(PublishError, match=r"README\.md: field sha256 differs"):
        publish_dataset(source, out, progress=False)
    assert _snapshot(tmp_path) == before


def test_a_folder_without_manifest_is_refused_and_nothing_is_written(tmp_path):
    src = tmp_path / "synthetic"
    (src / "drag").mkdir(parents=True)
    (src / "drag" / "shard-00000.npz").write_bytes(b"")
    with pytest.raises(DataError, match=r"synthetic: no manifest\.json here or in a sub-folder"):
        publish_dataset(src, tmp_path / "out", progress=False)
    with pytest.raises(DataError, match=r"nowhere: no such folder"):
        publish_dataset(tmp_path / "nowhere", tmp_path / "out", progress=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["synthetic"]


def test_a_shard_that_fails_midway_leaves_out_as_it_was(source, tmp_path):
    import shutil

    src = tmp_path / "synthetic"
    shutil.copytree(source, src)
    last = src / "drop" / shard_name(2)
    data = bytearray(last.read_bytes())
    data[len(data) // 2] ^= 0xFF  # changed after the manifest was written
    last.write_bytes(bytes(data))
    out = tmp_path / "pub"
    publish_dataset(source, out, rows_per_file=100, rows_per_group=50, progress=False)
    before = _snapshot(out)
    with pytest.raises(DataError, match=r"shard-00002\.npz: field sha256 .* does not match the manifest"):
        publish_dataset(src, out, progress=False)
    assert _snapshot(out) == before and sorted(p.name for p in tmp_path.iterdir()) == ["pub", "synthetic"]


def test_tiers_of_other_shapes_are_refused(source, tmp_path):
    import shutil

    src = tmp_path / "synthetic"
    shutil.copytree(source / "drag", src / "drag")
    H2 = H + 1
    rng = np.random.default_rng(5)
    arrays = read_shard(source / "drop" / shard_name(0))
    arrays[schema.HEIGHT] = rng.normal(0, 0.01, (5, H2, W)).astype(np.float16)
    arrays[schema.DEPTH_U8] = np.zeros((5, H2, W), np.uint8)
    arrays[schema.SILHOUETTE] = np.zeros((5, H2, W), bool)
    (src / "drop").mkdir()
    write_shard(src / "drop" / shard_name(0), arrays, {"index": 0, "first_sample": 0, "tier": "drop",
                                                       "rejected_draws": 0})
    write_manifest(src / "drop", {"tier": "drop", "template": "template_square"})
    with pytest.raises(DataError, match=rf"drop/shard-00000\.npz: field height_m has shape \[5, {H2}, {W}\], "
                                        rf"expected \[5, {H}, {W}\]"):
        publish_dataset(src, tmp_path / "pub", progress=False)
    assert not (tmp_path / "pub").exists()


def test_publish_and_card_commands(source, tmp_path, capsys):
    out = tmp_path / "pub"
    assert main(["publish", str(source), str(out), "--rows-per-file", "50"]) == 0
    assert f"{out}: 42 samples of drag, drop in 4 Parquet files" in capsys.readouterr().out
    (tmp_path / "foreign").mkdir()
    (tmp_path / "foreign" / "a.txt").write_text("x")
    assert main(["publish", str(source), str(tmp_path / "foreign")]) == 2
    assert "error:" in capsys.readouterr().err and (tmp_path / "foreign" / "a.txt").read_text() == "x"
    assert main(["card", "--out", str(tmp_path / "card.md")]) == 0
    assert (tmp_path / "card.md").read_text() == dataset_card()


def test_republish_removes_only_the_files_it_found_not_those_its_marker_names(source, tmp_path):
    out = tmp_path / "pub"
    publish_dataset(source, out, rows_per_file=100, rows_per_group=50, progress=False)
    marker = json.loads((out / MARKER).read_text())
    marker["files"]["../victim.txt"] = {"sha256": "0" * 64, "bytes": 1}  # a marker that names a file outside
    (out / MARKER).write_text(json.dumps(marker))
    (tmp_path / "victim.txt").write_text("not publish's\n")
    publish_dataset(source, out, rows_per_file=100, rows_per_group=50, progress=False)
    assert (tmp_path / "victim.txt").read_text() == "not publish's\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["pub", "victim.txt"]
