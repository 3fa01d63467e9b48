"""Publish a generated set the way the field reads it: a Hugging Face dataset folder of Parquet files
with a dataset card, and a Croissant 1.0 description of the same records.

`publish_dataset(DIR, OUT)` reads the tiers under DIR shard by shard (each shard checked against its
manifest) and writes, into a new folder beside OUT that is then renamed to OUT:

    README.md                                   `card.dataset_card` under the YAML header `datasets` reads
    croissant.json                              FileSet of the Parquet files, RecordSet `samples`
    trtm_publish.json                           the files written (sha256) and the source manifests
    data/<tier>/<split>-NNNNN-of-MMMMM.parquet  one row per sample, columns `COLUMNS`

Every array comes back byte for byte (`datasets`, `mlcroissant`, and our loader on DIR): the 8-bit
depth image is a lossless PNG, the rest are typed Parquet lists of the stored dtype.
OUT may be missing, empty, or a folder an earlier publish wrote (every file as it wrote it, checked by
sha256); any other folder is refused, untouched. Needs the `publish` extra (pyarrow).
"""

from __future__ import annotations

import importlib.util
import io
import json
import logging
import os
import re
import secrets
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from tqdm import tqdm

import trtm_bench
from trtm_bench.cloth.tiers import TIERS
from trtm_bench.data import schema
from trtm_bench.data.card import CITATION, PAPER_TITLE, PAPER_URL, PUBLISHED_SPLITS, TIER, PublishedLayout, dataset_card
from trtm_bench.data.checks import regular_file
from trtm_bench.data.loaders import SPLIT_FRACTIONS, SPLIT_SEED, split_of
from trtm_bench.data.shards import MANIFEST, DataError, read_manifest, read_shard, sha256_file
from trtm_bench.errors import InputError
from trtm_bench.io import atomic_write_json, atomic_write_text

log = logging.getLogger(__name__)

MARKER = "trtm_publish.json"
CROISSANT = "croissant.json"
CARD = "README.md"
MARKER_FORMAT = 1
MAX_MARKER_BYTES = 64 << 20
# Columns of a published row, in order: the sample's tier, then the shard arrays of `schema.FIELDS`.
COLUMNS = (TIER, schema.SAMPLE_INDEX, schema.SEED, schema.ATTEMPTS, schema.ACTIONS, schema.VERTICES, schema.VISIBLE,
           schema.KEYPOINTS, schema.FACES, schema.CAMERA, schema.HEIGHT, schema.DEPTH_U8, schema.SILHOUETTE)
# Images of 8-bit pixels are PNGs (the viewer shows them; lossless). Not the boolean silhouette: a PNG of
# mode 1 decodes (PIL, hence `datasets` and `mlcroissant`) to bool arrays holding bytes 0/255, not 0/1.
PNG_COLUMNS = (schema.DEPTH_U8,)
MAX_ROWS = 10_000_000
RECORD_SET = "samples"
FILE_SET = "parquet-files"
PARQUET_GLOB = "data/*/*.parquet"
_FILE_RE = r"^data/[^/]+/(train|validation|test)-\d+-of-\d+\.parquet$"
_TEMP_RE = re.compile(r"\.(?P<name>.+)\.publish-[0-9a-f]{8}\.tmp")
# Croissant 1.0's JSON-LD context, as the specification (and mlcroissant) writes it.
CROISSANT_CONTEXT = {
    "@language": "en", "@vocab": "https://schema.org/", "citeAs": "cr:citeAs", "column": "cr:column",
    "conformsTo": "dct:conformsTo", "cr": "http://mlcommons.org/croissant/",
    "rai": "http://mlcommons.org/croissant/RAI/",
    "data": {"@id": "cr:data", "@type": "@json"}, "dataType": {"@id": "cr:dataType", "@type": "@vocab"},
    "dct": "http://purl.org/dc/terms/", "equivalentProperty": "cr:equivalentProperty",
    "examples": {"@id": "cr:examples", "@type": "@json"}, "extract": "cr:extract", "field": "cr:field",
    "fileProperty": "cr:fileProperty", "fileObject": "cr:fileObject", "fileSet": "cr:fileSet", "format": "cr:format",
    "includes": "cr:includes", "isLiveDataset": "cr:isLiveDataset", "jsonPath": "cr:jsonPath", "key": "cr:key",
    "md5": "cr:md5", "parentField": "cr:parentField", "path": "cr:path", "recordSet": "cr:recordSet",
    "references": "cr:references", "regex": "cr:regex", "repeated": "cr:repeated", "replace": "cr:replace",
    "samplingRate": "cr:samplingRate", "sc": "https://schema.org/", "separator": "cr:separator", "source": "cr:source",
    "subField": "cr:subField", "transform": "cr:transform",
}
_CROISSANT_TYPES = {"float16": "cr:Float16", "float32": "cr:Float32", "float64": "cr:Float64", "int64": "cr:Int64",
                    "bool": "sc:Boolean", "str": "sc:Text"}


class PublishError(InputError):
    """An argument of `publish_dataset`, or its output folder, is refused."""


@dataclass
class _Tier:
    name: str
    folder: Path
    manifest: dict[str, Any]
    counts: dict[str, int] = field(default_factory=dict)  # published split -> rows


def _bounded(name: str, value: Any, low: int, high: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not low <= int(value) <= high:
        raise PublishError(f"{name}: expected an integer in [{low}, {high}], got {value!r}")
    return int(value)


def _find_tiers(src: Path) -> list[_Tier]:
    """The tier folders of `src` (itself, or its sub-folders with a manifest), checked, in `TIERS` order."""
    if not src.is_dir():
        raise DataError(f"{src}: no such folder (expected a generated set: tier folders with {MANIFEST})")
    folders = [src] if (src / MANIFEST).exists() else sorted(p.parent for p in src.glob(f"*/{MANIFEST}"))
    if not folders:
        raise DataError(f"{src}: no {MANIFEST} here or in a sub-folder (expected a generated tier)")
    tiers: dict[str, _Tier] = {}
    for folder in folders:
        manifest = read_manifest(folder)
        name = manifest["tier"]
        if not re.fullmatch(r"[A-Za-z0-9_]+", name):
            raise DataError(f"{folder / MANIFEST}: field tier is {name!r}, expected a name of letters, digits and _")
        if name in tiers:
            raise DataError(f"{folder / MANIFEST}: field tier is {name!r}, as in {tiers[name].folder / MANIFEST} "
                            "(expected one folder per tier)")
        tier = _Tier(name, folder, manifest)
        for shard in manifest["shards"]:
            for sample in range(shard["first_sample"], shard["first_sample"] + shard["count"]):
                split = PUBLISHED_SPLITS[split_of(sample)]
                tier.counts[split] = tier.counts.get(split, 0) + 1
        tiers[name] = tier
    order = {t: k for k, t in enumerate(TIERS)}
    found = sorted(tiers.values(), key=lambda t: (order.get(t.name, len(order)), t.name))
    if not any(t.counts for t in found):
        raise DataError(f"{src}: the manifests list no samples (expected a generated set)")
    templates = {t.manifest.get("template", "template_square") for t in found}
    if len(templates) > 1:
        raise DataError(f"{src}: field template differs between the tiers' manifests ({sorted(templates)}); "
                        "expected one template for the published set")
    return found


def _files_under(root: Path) -> list[str]:
    return sorted(p.relative_to(root).as_posix() for p in root.rglob("*") if not p.is_dir() or p.is_symlink())


def _check_out(out: Path) -> list[str] | None:
    """None when `out` is missing or an empty folder; the files in `out` (relative paths, the marker
    included) when each is one an earlier publish wrote, unchanged; else PublishError (nothing touched)."""
    if not out.exists() and not out.is_symlink():
        return None
    if out.is_symlink() or not out.is_dir():
        raise PublishError(f"{out}: expected a new or empty folder (or one `trtm-bench publish` wrote), got a file")
    files = _files_under(out)
    if not files and not any(out.iterdir()):
        return None
    marker = out / MARKER
    foreign = f"{out}: not empty and not written by `trtm-bench publish`"
    if not (marker.is_file() and not marker.is_symlink()):
        raise PublishError(f"{foreign} (no {MARKER}); expected a new or empty folder; nothing written")
    regular_file(marker, f"the {MARKER} of an earlier publish", MAX_MARKER_BYTES)
    try:
        written = json.loads(marker.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise PublishError(f"{marker}: not valid JSON ({exc}); {foreign}") from None
    listed = written.get("files") if isinstance(written, dict) else None
    if not isinstance(listed, dict) or written.get("format") != MARKER_FORMAT:
        raise PublishError(f"{marker}: field files: expected the files an earlier publish wrote; {foreign}")
    for name in files:
        if name == MARKER:
            continue
        entry = listed.get(name)
        path = out / name
        if not isinstance(entry, dict) or path.is_symlink() or not path.is_file():
            raise PublishError(f"{path}: not a file `trtm-bench publish` wrote (not in {marker}); "
                               "expected only its files in the folder; nothing written")
        if entry.get("sha256") != sha256_file(path):
            raise PublishError(f"{path}: field sha256 differs from {marker}'s (changed since it was published); "
                               "expected the file as publish wrote it; nothing written")
    return files


def _png(pixels: np.ndarray) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(pixels).save(buf, format="PNG")  # uint8 -> mode L, lossless
    return buf.getvalue()


def _bind_shapes(path: Path, arrays: dict[str, np.ndarray], shapes: dict[str, int]) -> None:
    """Check the dtype and shape of each array of a shard against `schema.FIELDS`, binding V, F, H, W
    at their first sight (`shapes`, updated) so that every shard of every tier agrees."""
    n = len(arrays[schema.SEED])
    for name, doc in schema.FIELDS.items():
        a = arrays[name]
        ok = a.dtype.kind == "U" if doc.dtype == "str" else a.dtype == np.dtype(doc.dtype)
        if not ok:
            raise DataError(f"{path}: field {name} has dtype {a.dtype}, expected {doc.dtype}")
        want = tuple(doc.shape) if doc.per_shard else (n, *doc.shape)
        if a.ndim != len(want):
            raise DataError(f"{path}: field {name} has shape {list(a.shape)}, expected {list(want)}")
        for dim, size in zip(want, a.shape):
            expected = shapes.setdefault(dim, size) if isinstance(dim, str) else dim
            if size != expected:
                where = f" (as {dim} = {expected} elsewhere in the set)" if isinstance(dim, str) else ""
                raise DataError(f"{path}: field {name} has shape {list(a.shape)}, expected "
                                f"{[shapes.get(d, d) if isinstance(d, str) else d for d in want]}{where}")


def _list_array(values: np.ndarray, fixed_last: bool):
    """`[n, d1, ..., dk]` -> an Arrow array of n nested lists (`datasets`' storage: variable lists for an
    ArrayND, a fixed-size list for a 1-D List of known length)."""
    import pyarrow as pa

    n, dims = values.shape[0], values.shape[1:]
    out = pa.array(np.ascontiguousarray(values).reshape(-1))
    for k, size in enumerate(reversed(dims)):
        outer = int(np.prod((n, *dims[:len(dims) - 1 - k])))
        if fixed_last and len(dims) == 1:
            out = pa.FixedSizeListArray.from_arrays(out, size)
        else:
            out = pa.ListArray.from_arrays(pa.array(np.arange(outer + 1, dtype=np.int32) * size), out)
    return out


def _fixed(name: str, shapes: dict[str, int]) -> list[int]:
    return [d if isinstance(d, int) else shapes[d] for d in schema.FIELDS[name].shape]


def _arrow_type(name: str, shapes: dict[str, int]):
    """The Arrow type of a column as `datasets` stores its feature: a fixed-size list for a 1-D List,
    nested variable lists for an ArrayND, a {bytes, path} struct for an Image."""
    import pyarrow as pa

    if name == TIER:
        return pa.string()
    if name in PNG_COLUMNS:
        return pa.struct([("bytes", pa.binary()), ("path", pa.string())])
    doc = schema.FIELDS[name]
    value = pa.string() if doc.dtype == "str" else pa.from_numpy_dtype(np.dtype(doc.dtype))
    shape = _fixed(name, shapes)
    if len(shape) == 1:
        return pa.list_(value, shape[0])
    for _ in shape:
        value = pa.list_(value)
    return value


def hf_features(shapes: dict[str, int]) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """The `datasets` features of a published row: as `Features.to_dict()` writes them (the Parquet
    schema's `huggingface` metadata) and as the card's YAML `dataset_info.features` list."""
    as_dict: dict[str, Any] = {}
    as_yaml: list[dict[str, Any]] = []
    for name in COLUMNS:
        if name == TIER:
            as_dict[name], entry = {"dtype": "string", "_type": "Value"}, {"dtype": "string"}
        elif name in PNG_COLUMNS:
            as_dict[name], entry = {"_type": "Image"}, {"dtype": "image"}
        else:
            doc = schema.FIELDS[name]
            dtype = "string" if doc.dtype == "str" else doc.dtype
            shape = _fixed(name, shapes)
            if not shape:
                as_dict[name], entry = {"dtype": dtype, "_type": "Value"}, {"dtype": dtype}
            elif len(shape) == 1:
                as_dict[name] = {"feature": {"dtype": dtype, "_type": "Value"}, "length": shape[0], "_type": "List"}
                entry = {"list": dtype, "length": shape[0]}
            else:
                as_dict[name] = {"shape": shape, "dtype": dtype, "_type": f"Array{len(shape)}D"}
                entry = {"dtype": {f"array{len(shape)}_d": {"shape": shape, "dtype": dtype}}}
        as_yaml.append({"name": name, **entry})
    return as_dict, as_yaml


def _arrow_schema(shapes: dict[str, int]):
    import pyarrow as pa

    features, _ = hf_features(shapes)
    return pa.schema([(name, _arrow_type(name, shapes)) for name in COLUMNS]).with_metadata(
        {"huggingface": json.dumps({"info": {"features": features}})})


def _rows(arrays: dict[str, np.ndarray], rows: np.ndarray, tier: str, arrow_schema):
    """The Arrow table of rows `rows` of a shard."""
    import pyarrow as pa

    n = len(rows)
    columns = []
    for name in COLUMNS:
        kind = arrow_schema.field(name).type
        if name == TIER:
            columns.append(pa.array([tier] * n, kind))
            continue
        doc = schema.FIELDS[name]
        a = arrays[name]
        a = np.broadcast_to(a, (n, *a.shape)) if doc.per_shard else a[rows]
        if name in PNG_COLUMNS:
            columns.append(pa.StructArray.from_arrays([pa.array([_png(p) for p in a], pa.binary()),
                                                       pa.nulls(n, pa.string())], names=["bytes", "path"]))
        elif doc.dtype == "str":
            columns.append(pa.array([str(v) for v in a], pa.string()))
        elif not doc.shape:
            columns.append(pa.array(a, kind))
        else:
            columns.append(_list_array(a, fixed_last=True))
    return pa.Table.from_arrays(columns, schema=arrow_schema)


class _SplitWriter:
    """Rows of one tier and split into `data/<tier>/<split>-NNNNN-of-MMMMM.parquet`: whole row groups of
    `rows_per_group`, at most `rows_per_file` a file; only the rows of one group are held at a time."""

    def __init__(self, root: Path, tier: str, split: str, total: int, rows_per_file: int, rows_per_group: int,
                 arrow_schema) -> None:
        self.root, self.tier, self.split, self.schema = root, tier, split, arrow_schema
        self.rows_per_file, self.rows_per_group = rows_per_file, rows_per_group
        self.n_files = -(-total // rows_per_file)
        self.pending: list = []
        self.held = 0
        self.file_index, self.file_rows, self.writer = 0, 0, None
        self.paths: list[Path] = []
        self.num_bytes = 0

    def add(self, table) -> None:
        self.pending.append(table)
        self.held += table.num_rows
        self._drain(final=False)

    def close(self) -> None:
        self._drain(final=True)
        if self.writer is not None:
            self.writer.close()
            self.writer = None

    def _drain(self, final: bool) -> None:
        import pyarrow as pa
        import pyarrow.parquet as pq

        while self.held >= self.rows_per_group or (final and self.held):
            if self.writer is None:
                name = f"{self.split}-{self.file_index:05d}-of-{self.n_files:05d}.parquet"
                path = self.root / "data" / self.tier / name
                path.parent.mkdir(parents=True, exist_ok=True)
                self.writer = pq.ParquetWriter(path, self.schema, compression="zstd")
                self.paths.append(path)
            take = min(self.rows_per_group, self.rows_per_file - self.file_rows, self.held)
            held = pa.concat_tables(self.pending)
            group = held.slice(0, take)
            self.writer.write_table(group, row_group_size=take)
            self.num_bytes += group.nbytes
            rest = held.slice(take)
            self.pending, self.held = ([rest] if rest.num_rows else []), rest.num_rows
            self.file_rows += take
            if self.file_rows == self.rows_per_file:
                self.writer.close()
                self.writer, self.file_rows, self.file_index = None, 0, self.file_index + 1


class _PlainDumper(yaml.SafeDumper):
    """YAML without anchors and aliases (each config spells its features out, as the hub writes them)."""

    def ignore_aliases(self, data: Any) -> bool:
        return True


def _size_category(n: int) -> str:
    for limit, name in ((1_000, "n<1K"), (10_000, "1K<n<10K"), (100_000, "10K<n<100K"), (1_000_000, "100K<n<1M"),
                        (10_000_000, "1M<n<10M")):
        if n < limit:
            return name
    return "n>1T" if n >= 10 ** 12 else "10M<n<100M"


def _card_header(tiers: list[_Tier], features_yaml: list[dict[str, Any]], split_bytes: dict[tuple[str, str], int],
                 file_bytes: dict[tuple[str, str], int]) -> dict[str, Any]:
    splits = list(PUBLISHED_SPLITS.values())
    configs, infos = [], []
    for config, members in [("default", tiers)] + [(t.name, [t]) for t in tiers]:
        present = [s for s in splits if any(t.counts.get(s) for t in members)]
        if not present:
            continue
        glob = "*" if config == "default" else config
        entry: dict[str, Any] = {"config_name": config}
        if config == "default":
            entry["default"] = True
        entry["data_files"] = [{"split": s, "path": f"data/{glob}/{s}-*.parquet"} for s in present]
        configs.append(entry)
        split_info = [{"name": s, "num_bytes": sum(split_bytes.get((t.name, s), 0) for t in members),
                       "num_examples": sum(t.counts.get(s, 0) for t in members)} for s in present]
        infos.append({"config_name": config, "features": features_yaml, "splits": split_info,
                      "download_size": sum(file_bytes.get((t.name, s), 0) for t in members for s in present),
                      "dataset_size": sum(s["num_bytes"] for s in split_info)})
    total = sum(sum(t.counts.values()) for t in tiers)
    return {"license": "mit", "pretty_name": "TRTM crumpled cloths in simulation (trtm-bench)",
            "task_categories": ["image-to-3d", "robotics"],
            "tags": ["cloth", "deformable-objects", "mesh-reconstruction", "depth", "synthetic", "simulation",
                     "robotic-manipulation", "trtm"],
            "size_categories": [_size_category(total)], "configs": configs, "dataset_info": infos}


def croissant(shapes: dict[str, int], layout: PublishedLayout) -> dict[str, Any]:
    """The Croissant 1.0 JSON-LD of the published folder: the Parquet files as one FileSet and the
    RecordSet `samples`, one field per column (plus `split`, from each file's path)."""
    fields = []
    for name in COLUMNS:
        if name == TIER:
            data_type, meaning, shape = "sc:Text", "the sample's tier (drag, fold or drop)", []
        else:
            doc = schema.FIELDS[name]
            shape = _fixed(name, shapes)
            data_type = "sc:ImageObject" if name in PNG_COLUMNS else _CROISSANT_TYPES[doc.dtype]
            meaning = doc.meaning
        source: dict[str, Any] = {"fileSet": {"@id": FILE_SET}, "extract": {"column": name}}
        described = meaning
        if name in PNG_COLUMNS:
            source["transform"] = {"jsonPath": "bytes"}
            described += f"; a lossless PNG of [{', '.join(map(str, shape))}] uint8 pixels (mode L)"
        elif shape:
            described += f"; shape [{', '.join(map(str, shape))}], {schema.FIELDS[name].dtype}"
        entry = {"@type": "cr:Field", "@id": f"{RECORD_SET}/{name}", "name": name, "description": described,
                 "dataType": data_type}
        if shape and name not in PNG_COLUMNS:
            entry["repeated"] = True
        entry["source"] = source
        fields.append(entry)
    fields.append({"@type": "cr:Field", "@id": f"{RECORD_SET}/split", "name": "split",
                   "description": "the sample's split (train, validation or test), from its file's name",
                   "dataType": "sc:Text",
                   "source": {"fileSet": {"@id": FILE_SET}, "extract": {"fileProperty": "fullpath"},
                              "transform": {"regex": _FILE_RE}}})
    total = sum(sum(c.values()) for c in layout.counts.values())
    return {
        "@context": CROISSANT_CONTEXT, "@type": "sc:Dataset", "name": "trtm-bench-crumpled-cloths",
        "description": (f"{total} simulated crumpled cloths of the {layout.template} template in the tiers of "
                        f"the TRTM paper ({', '.join(layout.counts)}): registered top-view depth images, "
                        "silhouettes, final meshes and vertex visibility, made by trtm-bench."),
        "conformsTo": "http://mlcommons.org/croissant/1.0", "citeAs": CITATION,
        "license": "https://opensource.org/licenses/MIT", "version": trtm_bench.__version__,
        "keywords": ["cloth", "deformable objects", "mesh reconstruction", "depth", "synthetic", "TRTM"],
        "isBasedOn": {"@type": "sc:ScholarlyArticle", "name": PAPER_TITLE, "url": PAPER_URL},
        "distribution": [{"@type": "cr:FileSet", "@id": FILE_SET, "name": FILE_SET,
                          "description": "the Parquet files, one row per sample",
                          "encodingFormat": "application/x-parquet", "includes": PARQUET_GLOB}],
        "recordSet": [{"@type": "cr:RecordSet", "@id": RECORD_SET, "name": RECORD_SET,
                       "description": "one record per sample: its tier, identity, arrays and split",
                       "field": fields}],
    }


def _stale_temps(out: Path) -> list[Path]:
    return sorted(p for p in out.parent.glob(f".{out.name}.publish-*.tmp")
                  if (m := _TEMP_RE.fullmatch(p.name)) and m.group("name") == out.name)


def _remove_written(folder: Path, files: list[str]) -> None:
    """Remove `files` (relative paths) under `folder`, then the folders left empty; anything else stays."""
    for name in files:
        (folder / name).unlink(missing_ok=True)
    for sub in sorted((p for p in folder.rglob("*") if p.is_dir() and not p.is_symlink()),
                      key=lambda p: len(p.parts), reverse=True):
        if not any(sub.iterdir()):
            sub.rmdir()
    if any(folder.iterdir()):
        log.warning("%s: left in place, it holds files publish did not write: %s", folder,
                    ", ".join(_files_under(folder)))
    else:
        folder.rmdir()


def publish_dataset(src: str | Path, out: str | Path, rows_per_file: int = 2000, rows_per_group: int = 100,
                    progress: bool = True) -> dict[str, Any]:
    """Write the generated set under `src` (a tier folder or a folder of tiers) as a Hugging Face dataset
    folder `out` with a Croissant description; returns the summary (`trtm_publish.json`'s content).

    Args:
        src: the generated set (`data/synthetic`); every shard is checked against its manifest.
        out: the folder to write: missing, empty, or written by an earlier publish (replaced whole).
        rows_per_file: at most this many rows in one Parquet file.
        rows_per_group: rows in one Parquet row group (at most `rows_per_file`), what a streaming reader
            holds at a time.

    Raises DataError for a bad `src` and PublishError for a refused `out` or argument, before anything is
    written; a shard that fails its checks midway leaves `out` as it was.
    """
    src, out = Path(src), Path(out)
    rows_per_file = _bounded("rows_per_file", rows_per_file, 1, MAX_ROWS)
    rows_per_group = min(_bounded("rows_per_group", rows_per_group, 1, MAX_ROWS), rows_per_file)
    tiers = _find_tiers(src)
    earlier = _check_out(out)
    if importlib.util.find_spec("pyarrow") is None:  # the publish extra: refused before anything is written
        raise PublishError("publish needs pyarrow: pip install 'trtm-bench[publish]'")
    stale = _stale_temps(out)
    if stale:
        log.warning("%s: temp folders of killed publish runs, left as they are: %s", out.parent,
                    ", ".join(p.name for p in stale))
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.parent / f".{out.name}.publish-{secrets.token_hex(4)}.tmp"
    tmp.mkdir()
    try:
        summary = _write(tiers, tmp, rows_per_file, rows_per_group, progress)
        _swap_in(tmp, out, earlier)
    except BaseException:
        if tmp.exists():
            shutil.rmtree(tmp)  # the folder this call made, holding only what it wrote
        raise
    return summary


def _write(tiers: list[_Tier], root: Path, rows_per_file: int, rows_per_group: int, progress: bool) -> dict[str, Any]:
    shapes: dict[str, int] = {}
    arrow_schema = None
    split_bytes: dict[tuple[str, str], int] = {}
    file_bytes: dict[tuple[str, str], int] = {}
    for tier in tiers:
        writers: dict[str, _SplitWriter] = {}
        shards = sorted(tier.manifest["shards"], key=lambda s: s["first_sample"])
        for entry in tqdm(shards, desc=f"publish {tier.name}", unit="shard", disable=not progress):
            path = tier.folder / entry["file"]
            arrays = read_shard(path, expect=entry)
            _bind_shapes(path, arrays, shapes)
            if arrow_schema is None:
                arrow_schema = _arrow_schema(shapes)
            splits = np.array([PUBLISHED_SPLITS[split_of(int(i))] for i in arrays[schema.SAMPLE_INDEX]])
            for split in PUBLISHED_SPLITS.values():
                rows = np.flatnonzero(splits == split)
                if not len(rows):
                    continue
                if split not in writers:
                    writers[split] = _SplitWriter(root, tier.name, split, tier.counts[split], rows_per_file,
                                                  rows_per_group, arrow_schema)
                writers[split].add(_rows(arrays, rows, tier.name, arrow_schema))
        for split, writer in writers.items():
            writer.close()
            split_bytes[(tier.name, split)] = writer.num_bytes
            file_bytes[(tier.name, split)] = sum(p.stat().st_size for p in writer.paths)
    _, features_yaml = hf_features(shapes)
    versions = tuple(sorted({str(t.manifest.get("version", "unknown")) for t in tiers}))
    layout = PublishedLayout(counts={t.name: {s: t.counts.get(s, 0) for s in PUBLISHED_SPLITS.values()} for t in tiers},
                             shapes={d: shapes[d] for d in sorted(shapes, key="VFHW".index)},
                             template=tiers[0].manifest.get("template", "template_square"),
                             rows_per_file=rows_per_file, rows_per_group=rows_per_group, generator_versions=versions)
    header = yaml.dump(_card_header(tiers, features_yaml, split_bytes, file_bytes), Dumper=_PlainDumper,
                       sort_keys=False, default_flow_style=None, width=120)
    atomic_write_text(root / CARD, f"---\n{header}---\n\n{dataset_card(layout)}")
    atomic_write_json(root / CROISSANT, croissant(shapes, layout))
    files = {name: {"sha256": sha256_file(root / name), "bytes": (root / name).stat().st_size}
             for name in _files_under(root)}
    summary = {"format": MARKER_FORMAT, "generator": "trtm-bench publish", "version": trtm_bench.__version__,
               "settings": {"rows_per_file": rows_per_file, "rows_per_group": rows_per_group,
                            "split_fractions": list(SPLIT_FRACTIONS), "split_seed": SPLIT_SEED},
               "counts": layout.counts, "shapes": layout.shapes, "files": files,
               "sources": {t.name: {"folder": t.folder.name, "manifest_sha256": sha256_file(t.folder / MANIFEST),
                                    "manifest": t.manifest} for t in tiers}}
    atomic_write_json(root / MARKER, summary)
    return summary


def _swap_in(tmp: Path, out: Path, earlier: list[str] | None) -> None:
    """Rename the finished folder `tmp` to `out`; an earlier publish there is moved aside first and then
    removed (only `earlier`, the files found there and checked against its marker)."""
    if earlier is None:
        if out.exists():
            out.rmdir()  # empty: checked by _check_out
        os.replace(tmp, out)
        return
    aside = out.parent / f".{out.name}.publish-{secrets.token_hex(4)}.tmp"
    os.replace(out, aside)
    try:
        os.replace(tmp, out)
    except BaseException:
        os.replace(aside, out)
        raise
    _remove_written(aside, earlier)
