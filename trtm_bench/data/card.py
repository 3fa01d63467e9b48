"""The dataset card: one text for the shards under `data/` (`data/README.md`) and for the published set.

`dataset_card()` is `data/README.md` (a test keeps the two equal; `trtm-bench card` rewrites the file);
`dataset_card(published)` is the body of the published folder's `README.md`, which `data.publish` heads
with the Hugging Face YAML header. Both take the field table from `schema.FIELDS` and share every
paragraph about what the data are; only the layout and the way to read them differ.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from trtm_bench.data import schema
from trtm_bench.io import atomic_write_text

# The published set's split names (the ones `datasets` expects) for the loader's.
PUBLISHED_SPLITS = {"train": "train", "val": "validation", "test": "test"}
# The published rows' column naming each sample's tier.
TIER = "tier"
PAPER_TITLE = "TRTM: Template-based Reconstruction and Target-oriented Manipulation of Crumpled Cloths"
PAPER_URL = "https://wenbwa.github.io/TRTM/"
CITATION = """@inproceedings{wang2024trtm,
  title     = {{TRTM}: Template-based Reconstruction and Target-oriented Manipulation of Crumpled Cloths},
  author    = {Wang, Wenbo and Li, Gen and Zamora, Miguel and Coros, Stelian},
  booktitle = {IEEE International Conference on Robotics and Automation (ICRA)},
  year      = {2024}
}"""
# How each field is stored in the published Parquet files: the same arrays come back byte for byte.
PUBLISHED_STORAGE = {
    schema.VERTICES: "nested list, float32",
    schema.SEED: "int64",
    schema.ATTEMPTS: "int64",
    schema.ACTIONS: "string (JSON)",
    schema.SAMPLE_INDEX: "int64",
    schema.HEIGHT: "nested list, float16 (the stored bits; no PNG holds them exactly)",
    schema.DEPTH_U8: "8-bit grayscale PNG (lossless)",
    schema.SILHOUETTE: "nested list, bool",
    schema.CAMERA: "list of 4, float64",
    schema.VISIBLE: "list of V, bool",
    schema.KEYPOINTS: "list of 9, int64 (in every row)",
    schema.FACES: "nested list, int64 (in every row)",
}


@dataclass(frozen=True)
class PublishedLayout:
    """What the published card says about its own folder.

    Args:
        counts: samples per tier and published split (`PUBLISHED_SPLITS` values), tiers in order.
        shapes: the size of each symbolic dimension of `schema.FIELDS` (V, F, H, W).
        template: the cloth template of every sample.
        rows_per_file: at most this many rows in one Parquet file.
        rows_per_group: rows in one Parquet row group (what a streaming reader holds at a time).
    """

    counts: dict[str, dict[str, int]]
    shapes: dict[str, int]
    template: str
    rows_per_file: int
    rows_per_group: int
    generator_versions: tuple[str, ...] = field(default=())


def _shape(name: str, published: bool) -> str:
    doc = schema.FIELDS[name]
    dims = [str(d) for d in doc.shape]
    if not published and not doc.per_shard:
        dims = ["N", *dims]
    return f"`[{', '.join(dims)}]`" if dims else "scalar"


def field_table(published: bool = False) -> str:
    """The markdown table of the fields (`schema.FIELDS`): key, shape, dtype and meaning, and for the
    published set the `tier` column and how each is stored."""
    if not published:
        lines = ["| key | shape | meaning |", "|---|---|---|"]
    else:
        lines = ["| column | shape | meaning | stored as |", "|---|---|---|---|",
                 f"| `{TIER}` | scalar str | the sample's tier: drag, fold or drop | string |"]
    for name, doc in schema.FIELDS.items():
        cells = [f"`{name}`", f"{_shape(name, published)} {doc.dtype}", doc.meaning]
        if published:
            cells.append(PUBLISHED_STORAGE[name])
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


_SHARDS_HEAD = """# data/ (DVC outputs, never in git)

`dvc repro` writes here; git tracks only this card. Layout:

```
data/synthetic/{drag,fold,drop}/
    manifest.json           schema version, generator version and settings, seed, per-shard sha256,
                            code_sha256 (the generator's source: shards made by other code are remade)
    shard-00000.npz         one shard: the arrays below for up to `shard_size` samples
    shard-00000.json        the shard's sidecar: sha256, count, first sample, settings hash
data/published/             the same samples as a Hugging Face dataset folder (`trtm-bench publish`)
```

Arrays of a shard (`trtm_bench/data/schema.py` names them):
"""

_EXTENSION = """Data of an extended model (`generate.extension`, an `extension.yaml` of the gap stage) say so in
the manifest: `cloth_params` are the extension's, `gripper_slip` (the fraction of each gripper's
displacement the pinch loses) and `sensor_calibration` (`scale`, `offset_m`, `tilt_x`, `tilt_y`:
the sensor reports (1 + scale) h + offset + tilt . xy on cloth pixels, so `height_m` and
`depth_u8` are what that sensor measures while `silhouette` and `vertices` stay the truth) appear
only when they differ from a perfect gripper and sensor.
"""

_REGISTRATION = """Images are registered as the paper prescribes and as the authors' data bears out
(`trtm_bench/render/registration.py`): centred on the silhouette's centroid (floored to a whole
pixel), the template's longest edge spanning 2/3 of the image side, seen by a pinhole 2.5 longest
edges above the table; `depth_u8` is the authors' quantised encoding (17 values per cm, 204 at the
table). The renderer reproduces the authors' simulated release PNGs (silhouette IoU >= 0.98, mean
absolute difference <= 1.5 values on every one of the 60 samples; `tests/render/test_render_release.py`).
"""

_SHARDS_READING = """`from trtm_bench.data import load_dataset` reads a tier folder or a folder of tiers as a PyTorch
dataset (splits `train`/`val`/`test` by a seeded hash of the sample index, 90/5/5), adding
`keypoints_xyz` and `keypoints_visible`; `load_trtm_release` reads the authors' layout, and
`trtm-bench export --format trtm SRC OUT` writes ours in it. `trtm-bench publish data/synthetic OUT`
writes them as Parquet with a Hugging Face card and a Croissant description (`data/published`, the
`publish` stage).

Why `.npz` shards: each shard is one file that streams (a loader opens one shard at a time, never the
whole set), gives random access within it, loads without pickle (`allow_pickle=False`), and is
independent of every other shard, so shards are separate jobs that can run anywhere and be checked by
their sha256. Same params + seed give the same bytes, whatever the job layout or batch size.
"""

_COMPARISON = """## How the cloths compare with the authors' Blender samples

`trtm-bench stats DIR --release ../shared/trtm_release` (and the `look` stage, into
`reports/dataset_stats.md`) summarises the cloths of a generated set per tier beside the ground-truth
meshes of the authors' 60 Blender test samples: coverage (top-view footprint over the flat area),
highest and mean vertex height above the cloth's lowest vertex, and the structural edges' strain
(largest, median, smallest). On the first 256 samples a tier of the `cpu`/`paper` profiles (the same
seeds; `trtm-bench generate --tier T --count 256 --shard-size 256 --batch 256`, then `trtm-bench stats`),
mean (sd) per cloth:

| source | n | coverage | top (mm) | mean height (mm) | largest stretch | median edge strain | most compressed edge |
|---|---|---|---|---|---|---|---|
| drag | 256 | 0.812 (0.196) | 20.2 (23.2) | 4.2 (5.4) | 0.0189 (0.0232) | 0.0001 (0.0003) | -0.0090 (0.0112) |
| fold | 256 | 0.655 (0.161) | 25.2 (17.4) | 5.0 (3.8) | 0.0229 (0.0244) | 0.0001 (0.0002) | -0.0121 (0.0177) |
| drop | 256 | 0.601 (0.123) | 44.7 (24.6) | 11.0 (7.3) | 0.0508 (0.0327) | 0.0006 (0.0006) | -0.0218 (0.0157) |
| all tiers | 768 | 0.689 (0.186) | 30.0 (24.4) | 6.7 (6.5) | 0.0309 (0.0306) | 0.0003 (0.0005) | -0.0143 (0.0161) |
| authors' Blender (test) | 60 | 0.433 (0.141) | 51.6 (13.0) | 12.9 (4.5) | 0.0017 (0.0039) | -0.0428 (0.0059) | -0.5241 (0.0855) |

What this says about our set against theirs:
- Theirs are more crumpled: under half the flat area covered on average (0.43 against 0.69 over our
  three tiers; their test split mixes the tiers in proportions the release does not give) and piled
  higher (52 mm against 30 mm at the top).
- Their cloth does not stretch but is shorter than the template almost everywhere: the median edge is
  4.3 % shorter than its rest length, 95 % of all edges at least 1.05 % shorter, and the flattest
  samples too (median -3.1 % at coverage 0.85), with single edges down to half their length (buckled
  below the grid's resolution). Ours hold their edge lengths (median strain under 0.1 %) and stretch
  by a few per cent at the most loaded edge. A cloth 4.3 % short in length has 0.92 of the template's
  area, so their coverage against the template's area reads ~8 % low from the shrinkage alone: far
  less than the gap above.
- Models trained on our set meet a harder, differently shaped distribution on the Blender samples:
  the `cpu`-profile model's mean vertex error is 10.9 mm on our test split and 17.9 mm on them (README).

The table above is the model every set before the calibration used (`--cloth-model symmetric
--tier-ranges paper`). The default now is the calibrated model: the cloth model `blender_crease` with the
tier ranges `blender_fit` (params `generate.cloth_model`, `generate.tier_ranges`; levers and values
chosen on one seeded half of the Blender samples). Against the other half, on 32 seeds a tier: coverage
0.457 (before 0.674, theirs 0.421), top 48.1 mm (33.1, 53.3), mean height 12.8 mm (7.3, 13.4), most
layers 4.25 (2.57, 4.37). Its edges shorten where the cloth folds, as theirs do (13 % where a grid line
turns by more than 90 degrees), and the test of the shape statistics without the edge strains no longer
rejects at 0.01 (p = 0.015); with them it still does: their outer ring of edges is a quarter short in
every sample, and their edges never stretch (`reports/calibration/models/`, docs/results.md).
"""

_CITATION = f"""## Citation

The tiers, the registration and the depth encoding follow the paper ({PAPER_URL}):

```bibtex
{CITATION}
```
"""


def _published_head(layout: PublishedLayout) -> str:
    splits = list(PUBLISHED_SPLITS.values())
    rows = [f"| {tier} | " + " | ".join(str(counts.get(s, 0)) for s in splits) + f" | {sum(counts.values())} |"
            for tier, counts in layout.counts.items()]
    total = {s: sum(c.get(s, 0) for c in layout.counts.values()) for s in splits}
    rows.append("| all tiers | " + " | ".join(str(total[s]) for s in splits) + f" | {sum(total.values())} |")
    dims = ", ".join(f"{k} = {v}" for k, v in layout.shapes.items())
    made_by = ", ".join(layout.generator_versions) or "unknown"
    return f"""# Crumpled cloths in simulation: the TRTM tiers (trtm-bench)

Simulated crumpled cloths of the `{layout.template}` template in the three tiers of the TRTM paper
(`drag`: dragged, `fold`: folded, `drop`: dropped), each sample a registered top-view depth image
with its silhouette, the cloth's final mesh and the visibility of each vertex, made by the trtm-bench
generator (version {made_by}; settings and checksums of the source shards in `trtm_publish.json`).
Sizes: {dims}.

| tier | train | validation | test | all |
|---|---|---|---|---|
{chr(10).join(rows)}

## Files and how to read them

```
README.md             this card; its YAML header declares the configs and features
croissant.json        Croissant 1.0 description of the same records (mlcroissant)
trtm_publish.json     the files publish wrote (sha256) and the source manifests (`sources`)
data/<tier>/<split>-NNNNN-of-MMMMM.parquet
                      one row per sample: at most {layout.rows_per_file} a file, {layout.rows_per_group} a row group
```

Configs: `default` (all tiers; the `tier` column says which) and one per tier. Splits `train`,
`validation`, `test` are trtm-bench's `train`, `val`, `test` (a seeded hash of the sample index within
its tier, 90/5/5), so a model trained on either form sees the same samples.

```python
import datasets
ds = datasets.load_dataset("PATH", "fold", split="train")        # PATH: this folder
row = ds.with_format("numpy", dtype=None)[0]    # dtype=None: every array in its stored dtype
row["vertices"]                                 # [V, 3] float32, metres; row["camera"]: [4] float64
for row in datasets.load_dataset("PATH", split="train", streaming=True):
    ...                                         # a row group at a time: a set larger than memory works

import mlcroissant as mlc
for record in mlc.Dataset(jsonld="PATH/croissant.json").records(record_set="samples"):
    record["samples/vertices"]                  # the same arrays, keys "samples/<column>"
```

The numpy format of `datasets` casts every float to float32 unless given `dtype=None`: harmless for
`vertices` and `height_m`, but it rounds `camera` (float64). Streaming reads the Parquet files one
after the other, a row group at a time, so it never holds more than a few row groups; mlcroissant
(1.1) instead reads the whole file set into one table and converts each value in Python, which suits
small sets and checks (about half a second a sample at 224 px).

The arrays come back byte for byte as the generator stored them (trtm-bench's `tests/data/test_publish.py`
checks all three readers against the shards): `depth_u8` is a lossless 8-bit PNG; `height_m` keeps its float16
values as numbers, since a 16-bit PNG of millimetres would round them; `silhouette` is a list of
booleans, since a 1-bit PNG decodes to booleans stored as 0/255.

Columns (`trtm_bench/data/schema.py` names them; V vertices, F triangles, H x W pixels):
"""


_PUBLISHED_WHY = """Why Parquet: it is what the Hugging Face hub and `datasets` read natively (the viewer,
`load_dataset`, streaming), typed, compressed and split into row groups, so a reader takes a row group
at a time and never needs the whole set in memory. The same samples, seeds and splits are in the trtm-bench shards
(`from trtm_bench.data import load_dataset` on the generated folder).
"""


def dataset_card(published: PublishedLayout | None = None) -> str:
    """The dataset card as markdown: `data/README.md` without `published`, else the body of the published
    folder's `README.md` (its layout, counts and readers; the YAML header is not part of it)."""
    if published is None:
        parts = [_SHARDS_HEAD, field_table(), _EXTENSION, _REGISTRATION, _SHARDS_READING,
                 _COMPARISON, _CITATION]
    else:
        parts = [_published_head(published), field_table(published=True),
                 _EXTENSION, _REGISTRATION, _PUBLISHED_WHY,
                 _COMPARISON, _CITATION]
    return "\n".join(parts)


def write_card(path: str | Path = "data/README.md") -> Path:
    """Write `dataset_card()` to `path` atomically; returns the path."""
    atomic_write_text(path, dataset_card())
    return Path(path)
