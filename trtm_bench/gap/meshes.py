"""Measured final meshes: the "meshes" kind of measured folder and its validating importer.

A meshes folder holds final cloth configurations with no actions (e.g. the TRTM authors' Blender
test meshes, or meshes reconstructed on a rig): only the distribution of shapes can be compared
with simulated cloths (`gap.calibration`). Layout (every path relative to the folder)::

    measured.json       what the folder is (below)
    samples.csv         one row per sample: sample_id, mesh, depth, tier
    meshes/<id>.txt     V rows of x y z (whitespace or commas; '#' starts a comment), or
    meshes/<id>.npy     a float array [V, 3]
    depth/<id>.png      optional top-view depth image of the same cloth (or .npy)

``measured.json``::

    {"format": "trtm-bench-measured", "version": 1, "kind": "meshes",
     "cloth": "template_square",                  # a Table-1 name or a shape mapping (as gap.measured)
     "units": "m"                                 # mesh coordinates in metres, or
              | {"name": "template_units", "unit_m": 0.15},   # half the longest edge, stated in metres
     "depth": {"quantity": "encoded", "encoding": "authors_simu"},   # optional: how depth files read
     "tier": "mix",                               # optional: tier of every sample without its own
     "source": "..."}                             # optional: free text

Vertices are in the template's vertex order (row-major grid, `ClothTemplate`), z up. The importer
checks every mesh for the vertex count, finite coordinates and a sane size (structural edges of
the right length on the median, the cloth no wider than its stretched diagonal) so that a unit
mistake (millimetres, template units stated as metres) is named instead of compared.
``docs/measured_meshes.md`` carries the same description with an example.
"""

from __future__ import annotations

import csv
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from trtm_bench.cloth.templates import ClothTemplate
from trtm_bench.data.checks import field_error
from trtm_bench.data.shards import DataError
from trtm_bench.gap.measured import FORMAT, QUANTITIES, TIERS, VERSION, parse_cloth, read_header
from trtm_bench.render.depth import ENCODINGS
from trtm_bench.render.registration import template_unit_m, template_units_to_metres

KIND = "meshes"
COLUMNS = ("sample_id", "mesh", "depth", "tier")
UNITS = ("m", "template_units")
MESH_SUFFIXES = (".txt", ".csv", ".npy")
DEPTH_SUFFIXES = (".png", ".npy")
# A stated template unit may differ from the cloth's (half its longest edge) by this fraction.
UNIT_TOLERANCE = 0.01
# Sane sizes: the median structural edge within this factor range of its rest length, the largest
# vertex-to-vertex distance at most MAX_SPAN x the rest diagonal, every coordinate within MAX_COORD_M.
EDGE_SCALE_RANGE = (0.5, 2.0)
MAX_SPAN = 1.5
MAX_COORD_M = 10.0
_ID = re.compile(r"^[A-Za-z0-9_.-]+$")


@dataclass
class MeasuredMeshes:
    """A validated meshes folder.

    Shapes: vertices_m `[N, V, 3]` float64 metres (z up, the folder's own frame); names `[N]`;
    tiers `[N]` ("" for a sample without one) or None when no sample has a tier; depth_paths `[N]`
    (None where a sample has no depth file).
    """

    root: Path
    template: ClothTemplate
    vertices_m: np.ndarray
    names: list[str]
    tiers: list[str] | None = None
    depth_paths: list[Path | None] = field(default_factory=list)
    depth: dict[str, Any] | None = None
    meta: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.names)


_fail = field_error


def parse_units(spec: Any, path: Path, template: ClothTemplate) -> float:
    """Metres per mesh coordinate unit that the `units` field of `path` states for `template`."""
    if spec == "m":
        return 1.0
    if isinstance(spec, dict) and spec.get("name") == "template_units":
        unit = spec.get("unit_m")
        if isinstance(unit, bool) or not isinstance(unit, (int, float)) or not math.isfinite(unit) or unit <= 0:
            raise _fail(path, "units.unit_m", "a number > 0 (one template unit in metres)", unit)
        expected = template_unit_m(template)
        if abs(unit / expected - 1.0) > UNIT_TOLERANCE:
            raise _fail(path, "units.unit_m", f"{expected:g} (half the longest edge of {template.name}, "
                        f"{template.longest_edge:g} m)", unit)
        return float(unit)
    raise _fail(path, "units", "'m' or {'name': 'template_units', 'unit_m': <metres>}", spec)


def _inside(root: Path, relative: str, where: str, column: str, suffixes: tuple[str, ...]) -> Path:
    """`root / relative`, refused if it is absolute, leaves the folder (.., links) or has another suffix."""
    rel = Path(relative)
    if rel.is_absolute() or relative.startswith(("/", "\\")):
        raise _fail(where, column, "a path relative to the folder", relative)
    path = root / rel
    try:
        path.resolve().relative_to(root.resolve())
    except ValueError:
        raise _fail(where, column, f"a path inside {root}", relative) from None
    if path.suffix.lower() not in suffixes:
        raise _fail(where, column, f"a {' or '.join(suffixes)} file", relative)
    if not path.is_file():
        raise DataError(f"{path}: no such file ({where}, column '{column}')")
    return path


def _parse_rows(path: Path, text: str) -> np.ndarray:
    rows = []
    for n, line in enumerate(text.splitlines(), start=1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        cells = [c for c in re.split(r"[\s,]+", line) if c]
        if len(cells) != 3:
            raise DataError(f"{path}: row {n}: field 'x y z': expected 3 numbers, got {len(cells)}")
        values = []
        for name, cell in zip("xyz", cells):
            try:
                values.append(float(cell))
            except ValueError:
                raise DataError(f"{path}: row {n}: field '{name}': expected a number, got {cell!r}") from None
        rows.append(values)
    return np.array(rows, dtype=np.float64).reshape(-1, 3)


def read_mesh_file(path: str | Path, n_vertices: int) -> np.ndarray:
    """A mesh file of a meshes folder, in its stated units: `[n_vertices, 3]` float64; errors name the file,
    the row and the field."""
    path = Path(path)
    if path.suffix.lower() == ".npy":
        try:
            arr = np.load(path, allow_pickle=False)
        except (ValueError, OSError) as exc:
            raise DataError(f"{path}: not a readable .npy array ({exc})") from None
        if arr.ndim != 2 or arr.shape[1] != 3 or not np.issubdtype(arr.dtype, np.number):
            raise _fail(path, "vertices", f"a numeric array [{n_vertices}, 3]", f"{arr.dtype} {list(arr.shape)}")
        values = arr.astype(np.float64)
    else:
        try:
            text = path.read_text()
        except UnicodeDecodeError:
            raise DataError(f"{path}: not a text file of x y z rows") from None
        values = _parse_rows(path, text)
    if len(values) != n_vertices:
        raise _fail(path, "vertices", f"{n_vertices} rows of x y z (the template's vertex count)",
                    f"{len(values)} rows")
    bad = ~np.isfinite(values)
    if bad.any():
        row, col = (int(i) for i in np.argwhere(bad)[0])
        raise DataError(f"{path}: row {row + 1}: field '{'xyz'[col]}': expected a finite number, "
                        f"got {values[row, col]!r}")
    return values


def check_size(vertices_m: np.ndarray, template: ClothTemplate, where: str) -> None:
    """Refuse a mesh `[V, 3]` (metres) whose size no cloth of `template` can have (a unit mistake)."""
    if np.abs(vertices_m).max() > MAX_COORD_M:
        raise _fail(where, "vertices", f"coordinates within {MAX_COORD_M:g} m of the origin (check units)",
                    float(np.abs(vertices_m).max()))
    e = template.structural_edges
    rest = np.linalg.norm(template.vertices_rest[e[:, 1]] - template.vertices_rest[e[:, 0]], axis=-1)
    scale = float(np.median(np.linalg.norm(vertices_m[e[:, 1]] - vertices_m[e[:, 0]], axis=-1) / rest))
    lo, hi = EDGE_SCALE_RANGE
    if not lo <= scale <= hi:
        raise _fail(where, "vertices", f"a median structural edge of {lo:g}-{hi:g} x its rest length "
                    f"({min(template.spacing) * 1e3:.1f} mm; check units)", f"{scale:.3g} x")
    span = float(np.ptp(vertices_m, axis=0).max())
    limit = MAX_SPAN * math.hypot(template.size_x, template.size_y)
    if span > limit:
        raise _fail(where, "vertices", f"a cloth at most {limit:.3f} m across ({MAX_SPAN:g} x its diagonal)",
                    f"{span:.3f} m")


def load_measured_meshes(root: str | Path) -> MeasuredMeshes:
    """Read and validate a meshes folder (format in the module docstring); errors name file, row and field."""
    root = Path(root)
    meta_path, meta = read_header(root)
    if meta.get("kind") != KIND:
        hint = " (paired and unpaired folders read with gap.measured.load_measured)" \
            if meta.get("kind") in ("paired", "unpaired") else ""
        raise _fail(meta_path, "kind", repr(KIND) + hint, meta.get("kind"))
    template = parse_cloth(meta.get("cloth"), meta_path)
    unit_m = parse_units(meta.get("units"), meta_path, template)
    depth = meta.get("depth")
    if depth is not None:
        if not isinstance(depth, dict) or depth.get("quantity") not in QUANTITIES:
            raise _fail(meta_path, "depth", f"a mapping with quantity one of {QUANTITIES} (or absent)", depth)
        encoding = depth.get("encoding")
        if depth["quantity"] == "encoded" and not isinstance(encoding, dict) and encoding not in ENCODINGS:
            raise _fail(meta_path, "depth.encoding", f"one of {sorted(ENCODINGS)} or a mapping of its numbers",
                        encoding)
    tier = meta.get("tier", "")
    if tier not in TIERS:
        raise _fail(meta_path, "tier", f"one of {TIERS[:-1]} (or absent)", tier)

    table = root / "samples.csv"
    if not table.is_file():
        raise DataError(f"{table}: no such file")
    with table.open(newline="") as fh:
        reader = csv.DictReader(fh)
        missing = [c for c in COLUMNS[:2] if c not in (reader.fieldnames or [])]
        if missing:
            raise _fail(table, ",".join(missing), f"columns {COLUMNS[:2]} in the header", reader.fieldnames)
        rows = list(reader)
    if not rows:
        raise _fail(table, "<rows>", "at least one sample")
    names, tiers, depth_paths, meshes, seen = [], [], [], [], set()
    for n, row in enumerate(rows, start=2):
        where = f"{table}: row {n}"
        sid = (row.get("sample_id") or "").strip()
        if not _ID.match(sid):
            raise _fail(where, "sample_id", "letters, digits and _-. only", sid)
        if sid in seen:
            raise _fail(where, "sample_id", "a unique id", sid)
        seen.add(sid)
        row_tier = (row.get("tier") or "").strip() or tier
        if row_tier not in TIERS:
            raise _fail(where, "tier", f"one of {TIERS[:-1]} or empty", row_tier)
        mesh_rel = (row.get("mesh") or "").strip()
        if not mesh_rel:
            raise _fail(where, "mesh", "the path of the sample's mesh file")
        mesh_path = _inside(root, mesh_rel, where, "mesh", MESH_SUFFIXES)
        try:
            x = read_mesh_file(mesh_path, template.n_vertices)
        except DataError as exc:
            raise DataError(f"{exc} ({where})") from None
        x = x if unit_m == 1.0 else template_units_to_metres(x, template)
        check_size(x, template, f"{mesh_path} ({where})")
        depth_rel = (row.get("depth") or "").strip()
        if depth_rel and depth is None:
            raise _fail(meta_path, "depth", f"a depth description for the depth files of {table}")
        depth_paths.append(_inside(root, depth_rel, where, "depth", DEPTH_SUFFIXES) if depth_rel else None)
        names.append(sid); tiers.append(row_tier); meshes.append(x)
    return MeasuredMeshes(root, template, np.stack(meshes), names, tiers if any(tiers) else None, depth_paths,
                          depth, meta)


def write_meshes_from_release(release_root: str | Path, out: str | Path, cloth: str = "template_square",
                              split: str = "test", depth: bool = True) -> int:
    """Write the authors' simulated meshes of one cloth as a meshes folder in metres; returns the count.

    Each `{:06d}.simu_mesh.txt` (template units) is read, converted to metres and written as
    `meshes/<id>.txt`; with `depth`, its `simu_depth.png` (authors' simulated encoding) is copied to
    `depth/<id>.png`. The release is only read.
    """
    from trtm_bench.data.release import load_trtm_release, read_mesh
    from trtm_bench.io import atomic_write_bytes, atomic_write_json, atomic_write_text

    ds = load_trtm_release(release_root, cloth, kind="simu", split=split)
    out = Path(out)
    lines = [",".join(COLUMNS)]
    for index in ds.indices:
        sid = f"{cloth}_{index:06d}"
        x = template_units_to_metres(read_mesh(ds._path(index, "mesh.txt"), ds.template.n_vertices), ds.template)
        text = "".join(f"{a:.9g} {b:.9g} {c:.9g}\n" for a, b, c in x)
        atomic_write_text(out / "meshes" / f"{sid}.txt", f"# {cloth}/simu/{split}/{index:06d}.simu_mesh.txt, m\n"
                          + text)
        depth_rel = ""
        if depth:
            depth_rel = f"depth/{sid}.png"
            atomic_write_bytes(out / depth_rel, ds._path(index, "depth.png").read_bytes())
        lines.append(f"{sid},meshes/{sid}.txt,{depth_rel},")
    atomic_write_text(out / "samples.csv", "\n".join(lines) + "\n")
    meta: dict[str, Any] = {"format": FORMAT, "version": VERSION, "kind": KIND, "cloth": ds.template.name,
                            "units": "m", "source": f"TRTM release {cloth}/simu/{split} (Blender)"}
    if depth:
        meta["depth"] = {"quantity": "encoded", "encoding": "authors_simu"}
    atomic_write_json(out / "measured.json", meta)
    return len(ds)
