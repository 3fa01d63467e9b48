"""Distribution comparison of simulated cloths against measured final meshes (a "meshes" folder).

Every statistic is one number per cloth, computed from its final mesh (metres) alone, so that the
authors' Blender meshes and ours are measured the same way; all are invariant to a translation of
the cloth (heights count from its lowest vertex):

=================  ==========================================================================
statistic          what
=================  ==========================================================================
coverage           top-view footprint / flat area (FlingBot's, `manip.metrics.cloth_coverage`)
top_mm             highest vertex above the lowest, mm
mean_height_mm     mean vertex height above the lowest, mm
strain_median      median structural edge strain (length / rest - 1)
strain_p10         10th percentile of the structural edge strains
strain_min         smallest structural edge strain (most compressed edge)
strain_max         largest structural edge strain (most stretched edge)
hidden_fraction    fraction of vertices hidden from the top (Eq. 7, `render.visibility`)
layer_count        most cloth sheets over one whole 2 mm top-view cell
mean_layers        mean number of sheets over the footprint
shape_ratio        perimeter^2 / area of the top-view silhouette (16 flat square, 4 pi disc)
bend_mean_deg      mean dihedral angle between neighbouring triangles, degrees (0 flat)
bend_p90_deg       90th percentile of those dihedral angles, degrees
=================  ==========================================================================

Sheets over a point are counted as the triangles whose top-view projection holds it (a vertical
line through a flat cloth crosses one sheet, through a cloth folded once two), sampled on a 0.5 mm
grid offset from the template's lattice so that no sample falls on a shared triangle side; a 2 mm
cell counts the fewest sheets of its 16 samples, so a sliver at a crease does not add a layer.
The silhouette is the same grid's footprint, box-averaged to 2 mm cells; its perimeter is the
length of the marching-squares contour at one half (linearly interpolated, so a straight side is
measured at the same length in every direction).

Comparison (`compare_statistics`): for each statistic the mean of the simulated and of the target
cloths with percentile bootstrap intervals, their difference (simulated minus target) with an
interval from resampling each set on its own, a two-sided Mann-Whitney p-value (KS beside it) and
Holm's correction over the statistics. `energy_test` compares the whole statistic vectors at once:
the energy distance of the vectors standardised by the target's spread, with a permutation p-value.
`split_halves` splits the target into a fit half and a held-out half (a fit of the model uses only
the first; both are reported).

Where the edges are short (`strain_by_turn`): every edge's strain against the turning angle of its
grid line across it. A cloth finer than its grid, folding within an edge, shortens the edge's chord
where the line turns; a cloth that can fold only at its vertices keeps its edge lengths at any turn.

Tier mix (`fit_tier_mix`): the target's split may hold the three tiers in other proportions than a
generated set. Proportions on a simplex grid (steps of `MIX_STEP`) are scored by the energy distance
of the shape statistics between the largest subsample of the simulated set with those proportions
(`mix_subsample`: the first cloths of each tier) and the fit half; the best is tested on the held-out
half only.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from numba import njit, prange

from trtm_bench.cloth.health import edge_strain
from trtm_bench.cloth.templates import ClothTemplate
from trtm_bench.eval.bootstrap import N_RESAMPLES, Interval, bootstrap_difference, bootstrap_mean
from trtm_bench.manip.metrics import cloth_coverage
from trtm_bench.render.visibility import visibility

STATISTICS = {
    "coverage": "top-view footprint / flat area",
    "top_mm": "highest vertex above the lowest, mm",
    "mean_height_mm": "mean vertex height above the lowest, mm",
    "strain_median": "median structural edge strain (length / rest - 1)",
    "strain_p10": "10th percentile structural edge strain",
    "strain_min": "smallest structural edge strain (most compressed edge)",
    "strain_max": "largest structural edge strain (most stretched edge)",
    "hidden_fraction": "fraction of vertices hidden from the top (Eq. 7)",
    "layer_count": "most cloth sheets over one whole 2 mm top-view cell",
    "mean_layers": "mean number of sheets over the top-view footprint",
    "shape_ratio": "silhouette perimeter^2 / area (16 flat square, 4 pi disc)",
    "bend_mean_deg": "mean dihedral angle between neighbouring triangles, deg",
    "bend_p90_deg": "90th percentile dihedral angle between neighbouring triangles, deg",
}
# The statistics of the cloth's shape, without its edge lengths (the `strain_*` ones).
SHAPE_STATISTICS = tuple(name for name in STATISTICS if not name.startswith("strain_"))
N_PERMUTATIONS = 2000
# Top-view sampling: 0.5 mm samples, 4 x 4 to a 2 mm cell, offset by fractions of a sample that no
# lattice line of the template (side or diagonal) passes through.
SAMPLE_M = 0.0005
CELL_SAMPLES = 4
_OFFSET = (0.37, 0.61)
_CHUNK = 16
# Grid of the fitted tier proportions.
MIX_STEP = 0.1
# `strain_by_turn`: bins of the turning angle of a grid line across an edge (degrees), and the strain
# below which an edge counts as short.
TURN_BINS_DEG = (0.0, 10.0, 30.0, 60.0, 90.0, 180.0)
SHORT_STRAIN = -0.2


@njit(parallel=True, cache=True)
def _sheet_counts(x, faces, pitch, ox, oy, out):
    """Triangles over every sample point (x = ox + (col + 0.37) pitch, y = oy + (row + 0.61) pitch)."""
    n_rows, n_cols = out.shape[1], out.shape[2]
    for b in prange(x.shape[0]):
        for t in range(faces.shape[0]):
            i0 = faces[t, 0]; i1 = faces[t, 1]; i2 = faces[t, 2]
            u0 = (x[b, i0, 0] - ox[b]) / pitch - 0.37; v0 = (x[b, i0, 1] - oy[b]) / pitch - 0.61
            u1 = (x[b, i1, 0] - ox[b]) / pitch - 0.37; v1 = (x[b, i1, 1] - oy[b]) / pitch - 0.61
            u2 = (x[b, i2, 0] - ox[b]) / pitch - 0.37; v2 = (x[b, i2, 1] - oy[b]) / pitch - 0.61
            area = (u1 - u0) * (v2 - v0) - (u2 - u0) * (v1 - v0)
            if abs(area) < 1e-12:
                continue
            inv = 1.0 / area
            c_lo = max(int(np.ceil(min(u0, u1, u2))), 0)
            c_hi = min(int(np.floor(max(u0, u1, u2))), n_cols - 1)
            r_lo = max(int(np.ceil(min(v0, v1, v2))), 0)
            r_hi = min(int(np.floor(max(v0, v1, v2))), n_rows - 1)
            for r in range(r_lo, r_hi + 1):
                for c in range(c_lo, c_hi + 1):
                    w0 = ((u1 - c) * (v2 - r) - (u2 - c) * (v1 - r)) * inv
                    w1 = ((u2 - c) * (v0 - r) - (u0 - c) * (v2 - r)) * inv
                    if w0 >= 0.0 and w1 >= 0.0 and w0 + w1 <= 1.0:
                        out[b, r, c] += 1


def sheet_counts(vertices_m: np.ndarray, faces: np.ndarray, pitch: float = SAMPLE_M,
                 cell: int = CELL_SAMPLES) -> tuple[np.ndarray, float]:
    """Sheets (triangles) over a grid of top-view sample points around each cloth, and the grid's pitch, m.

    Each cloth gets its own grid from its xy bounding box with one empty 2 mm cell around it, rows
    growing with y; the grid side is a multiple of `cell`.

    Shapes: vertices_m `[B, V, 3]`, faces `[F, 3]` -> `[B, H, W]` int16.
    """
    x = np.ascontiguousarray(vertices_m, dtype=np.float64)
    lo = x[..., :2].min(axis=1)
    span = float((x[..., :2].max(axis=1) - lo).max())
    margin = cell * pitch
    n = int(np.ceil((span + 2 * margin) / (cell * pitch))) * cell + cell
    origin = np.floor((lo - margin) / pitch) * pitch
    out = np.zeros((len(x), n, n), dtype=np.int16)
    _sheet_counts(x, np.ascontiguousarray(faces, dtype=np.int64), float(pitch),
                  np.ascontiguousarray(origin[:, 0]), np.ascontiguousarray(origin[:, 1]), out)
    return out, pitch


def contour_length(fraction: np.ndarray) -> np.ndarray:
    """Length of the marching-squares contour at 1/2 of cell values, in cells: `[B, H, W]` -> `[B]`.

    Crossings sit on cell sides by linear interpolation; a saddle is split the way its centre
    value says. The field is padded with zeros, so every contour closes.
    """
    f = np.pad(np.asarray(fraction, dtype=np.float64), ((0, 0), (1, 1), (1, 1)))
    inside = f >= 0.5
    case = (inside[:, :-1, :-1].astype(np.int8) + 2 * inside[:, :-1, 1:] + 4 * inside[:, 1:, 1:]
            + 8 * inside[:, 1:, :-1])
    batch, row, col = np.nonzero((case > 0) & (case < 15))
    # corner values of the crossed squares only: top-left, top-right, bottom-right, bottom-left
    a, b = f[batch, row, col], f[batch, row, col + 1]
    c, d = f[batch, row + 1, col + 1], f[batch, row + 1, col]
    ia, ib, ic, id_ = a >= 0.5, b >= 0.5, c >= 0.5, d >= 0.5

    def cut(p, q):
        """Where the contour at 1/2 crosses the side from corner value p to q, as a fraction of the side
        from p in [0, 1] (1/2 where p == q): `[K]` for the `[K]` crossed squares."""
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.clip(np.where(p != q, (0.5 - p) / (q - p), 0.5), 0.0, 1.0)

    # crossing points in square coordinates (x right, y down); used only where the side is crossed
    zero, one = np.zeros_like(a), np.ones_like(a)
    points = [(cut(a, b), zero), (one, cut(b, c)), (cut(d, c), one), (zero, cut(a, d))]  # top right bottom left
    crossed = np.stack([ia != ib, ib != ic, id_ != ic, ia != id_])

    def dist(i, j):
        """Distance between the crossings of sides i and j (0 top, 1 right, 2 bottom, 3 left), cells: `[K]`."""
        return np.hypot(points[i][0] - points[j][0], points[i][1] - points[j][1])

    n_cross = crossed.sum(axis=0)
    length = np.zeros_like(a)
    for i, j in ((0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)):
        one_segment = (n_cross == 2) & crossed[i] & crossed[j]
        length[one_segment] = dist(i, j)[one_segment]
    # saddle: cut off the two corners that lie on the other side of the centre value
    saddle = n_cross == 4
    cut_ac = ia != ((a + b + c + d) / 4.0 >= 0.5)
    length[saddle] = np.where(cut_ac, dist(0, 3) + dist(1, 2), dist(0, 1) + dist(2, 3))[saddle]
    return np.bincount(batch, weights=length, minlength=len(f))


def _footprint_statistics(x: np.ndarray, template: ClothTemplate) -> dict[str, np.ndarray]:
    out: dict[str, list[float]] = {"layer_count": [], "mean_layers": [], "shape_ratio": []}
    for start in range(0, len(x), _CHUNK):
        counts, pitch = sheet_counts(x[start:start + _CHUNK], template.faces)
        b, h, w = counts.shape
        k = CELL_SAMPLES
        blocks = counts.reshape(b, h // k, k, w // k, k)
        out["layer_count"] += list(blocks.min(axis=4).min(axis=2).max(axis=(1, 2)).astype(np.float64))
        covered = (blocks > 0).sum(axis=4, dtype=np.int16).sum(axis=2, dtype=np.int16)
        n_covered = covered.sum(axis=(1, 2))
        out["mean_layers"] += list(counts.sum(axis=(1, 2)) / np.maximum(n_covered, 1))
        fraction = covered / float(k * k)
        cell = k * pitch
        area = fraction.sum(axis=(1, 2)) * cell ** 2
        perimeter = contour_length(fraction) * cell
        out["shape_ratio"] += list(perimeter ** 2 / np.maximum(area, 1e-12))
    return {name: np.asarray(v, dtype=np.float64) for name, v in out.items()}


_ADJACENCY: dict[tuple, np.ndarray] = {}


def face_pairs(template: ClothTemplate) -> np.ndarray:
    """Pairs of triangles sharing a side (the dihedral angles of the mesh): `[P, 2]` int64."""
    key = (template.rows, template.cols, template.layers)
    if key not in _ADJACENCY:
        f = template.faces
        sides = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
        owner = np.tile(np.arange(len(f)), 3)
        order = np.lexsort((sides[:, 1], sides[:, 0]))
        sides, owner = sides[order], owner[order]
        same = np.all(sides[1:] == sides[:-1], axis=1)
        _ADJACENCY[key] = np.stack([owner[:-1][same], owner[1:][same]], axis=1).astype(np.int64)
    return _ADJACENCY[key]


def dihedral_angles(vertices_m: np.ndarray, template: ClothTemplate) -> np.ndarray:
    """Angle between the normals of every pair of neighbouring triangles, degrees (0 = flat; NaN where a
    triangle has collapsed): `[B, V, 3]` m -> `[B, P]` (P the pairs of `face_pairs`)."""
    x = np.asarray(vertices_m, dtype=np.float64)
    f = template.faces
    n = np.cross(x[:, f[:, 1]] - x[:, f[:, 0]], x[:, f[:, 2]] - x[:, f[:, 0]])
    norm = np.linalg.norm(n, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        n = np.where(norm > 1e-14, n / norm, np.nan)
    p = face_pairs(template)
    cos = np.clip(np.sum(n[:, p[:, 0]] * n[:, p[:, 1]], axis=-1), -1.0, 1.0)
    return np.degrees(np.arccos(cos))


def cloth_statistics(vertices_m: np.ndarray, template: ClothTemplate) -> dict[str, np.ndarray]:
    """The statistics of `STATISTICS` for every cloth: `[B, V, 3]` metres -> name -> `[B]` float64."""
    x = np.array(vertices_m, dtype=np.float64)
    if x.ndim != 3 or x.shape[1:] != (template.n_vertices, 3):
        raise ValueError(f"vertices: expected [B, {template.n_vertices}, 3], got {list(x.shape)}")
    if len(x) == 0:
        return {name: np.zeros(0) for name in STATISTICS}
    # every statistic is translation invariant; centring keeps each cloth inside coverage's canvas
    x[..., :2] -= 0.5 * (x[..., :2].min(axis=1, keepdims=True) + x[..., :2].max(axis=1, keepdims=True))
    z = x[..., 2] - x[..., 2].min(axis=1, keepdims=True)
    strain = edge_strain(x, template)
    bend = dihedral_angles(x, template)
    out = {"coverage": np.asarray(cloth_coverage(x, template), dtype=np.float64).reshape(-1),
           "top_mm": 1e3 * z.max(axis=1), "mean_height_mm": 1e3 * z.mean(axis=1),
           "strain_median": np.median(strain, axis=1), "strain_p10": np.quantile(strain, 0.1, axis=1),
           "strain_min": strain.min(axis=1), "strain_max": strain.max(axis=1),
           "hidden_fraction": 1.0 - visibility(x, template).mean(axis=1)}
    out.update(_footprint_statistics(x, template))
    out["bend_mean_deg"] = np.nanmean(bend, axis=1)
    out["bend_p90_deg"] = np.nanquantile(bend, 0.9, axis=1)
    return {name: out[name] for name in STATISTICS}


def line_strain_and_turn(vertices_m: np.ndarray, template: ClothTemplate) -> tuple[np.ndarray, np.ndarray]:
    """The strain of every structural edge with a neighbour edge on either side along its grid line, and
    how far that line turns across it: the angle between the edge before and the edge after, degrees
    (0 where the line runs straight on). A fold within an edge, finer than the grid, shortens the edge's
    chord where the line turns; a cloth that folds only at its vertices keeps its edges at any turn.

    Shapes: vertices_m `[B, V, 3]` -> strains, turns `[B, E']` (E' the edges with both neighbours).
    """
    x = np.asarray(vertices_m, dtype=np.float64)
    b = len(x)
    grid = x.reshape(b, template.layers, template.rows, template.cols, 3)
    dx, dy = template.spacing
    strains, turns = [], []
    # edges along the columns (rest dx), then along the rows (rest dy)
    for g, rest in ((grid, dx), (np.swapaxes(grid, 2, 3), dy)):
        e = g[..., 1:, :] - g[..., :-1, :]
        length = np.linalg.norm(e, axis=-1)
        u = e / np.maximum(length, 1e-12)[..., None]
        cos = np.clip(np.sum(u[..., :-2, :] * u[..., 2:, :], axis=-1), -1.0, 1.0)
        strains.append((length[..., 1:-1] / rest - 1.0).reshape(b, -1))
        turns.append(np.degrees(np.arccos(cos)).reshape(b, -1))
    return np.concatenate(strains, axis=1), np.concatenate(turns, axis=1)


def strain_by_turn(vertices_m: np.ndarray, template: ClothTemplate, n_boot: int = N_RESAMPLES,
                   seed: int = 0) -> list[dict[str, Any]]:
    """Edge strain by the turning angle of the grid line across the edge (`line_strain_and_turn`), per bin
    of `TURN_BINS_DEG`: per cloth the share of its edges in the bin, their mean strain and the share of
    them shorter than `SHORT_STRAIN`; each averaged over the cloths with a bootstrap interval (a cloth
    without an edge in the bin is left out of that bin's strain and short share).

    Shapes: vertices_m `[B, V, 3]` metres -> one dict per bin.
    """
    strain, turn = line_strain_and_turn(vertices_m, template)
    out = []
    for k, (lo, hi) in enumerate(zip(TURN_BINS_DEG[:-1], TURN_BINS_DEG[1:])):
        inside = (turn >= lo) & ((turn < hi) if hi < TURN_BINS_DEG[-1] else (turn <= hi))
        count = inside.sum(axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            mean_strain = np.where(count > 0, np.where(inside, strain, 0.0).sum(axis=1) / count, np.nan)
            short = np.where(count > 0, (inside & (strain < SHORT_STRAIN)).sum(axis=1) / count, np.nan)
        s = seed + 10 * k
        out.append({"turn_deg": [lo, hi], "n_edges": int(count.sum()),
                    "share": bootstrap_mean(count / strain.shape[1], n_resamples=n_boot, seed=s).to_dict(),
                    "strain": bootstrap_mean(mean_strain, n_resamples=n_boot, seed=s + 1).to_dict(),
                    "short": bootstrap_mean(short, n_resamples=n_boot, seed=s + 2).to_dict()})
    return out


def statistic_matrix(stats: dict[str, np.ndarray]) -> np.ndarray:
    """Per-cloth statistics as a matrix, columns in `STATISTICS` order: `[N, S]`."""
    return np.stack([np.asarray(stats[name], dtype=np.float64) for name in STATISTICS], axis=1)


def split_halves(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A seeded split of n samples into a fit half (the larger by one for odd n) and a held-out half:
    two sorted, disjoint index arrays that together cover range(n), `[ceil(n / 2)]` and `[floor(n / 2)]`."""
    if n < 2:
        raise ValueError(f"n: expected at least 2 samples to split, got {n}")
    perm = np.random.default_rng(seed).permutation(n)
    k = (n + 1) // 2
    return np.sort(perm[:k]), np.sort(perm[k:])


@dataclass(frozen=True)
class EnergyTest:
    """Energy two-sample test of statistic vectors: the energy distance (standardised units) and its
    permutation p-value."""

    distance: float
    p_value: float
    n_perm: int
    n_a: int
    n_b: int

    def to_dict(self) -> dict[str, Any]:
        """The fields as a JSON-ready dict."""
        return asdict(self)


def _scale(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The target's (b's) sd per column; the pooled sd where b is constant; 1 where both are."""
    sd_b = b.std(axis=0, ddof=1) if len(b) > 1 else np.zeros(b.shape[1])
    pooled = np.concatenate([a, b]).std(axis=0, ddof=1)
    return np.where(sd_b > 1e-12, sd_b, np.where(pooled > 1e-12, pooled, 1.0))


def energy_test(a: np.ndarray, b: np.ndarray, n_perm: int = N_PERMUTATIONS, seed: int = 0,
                scale: np.ndarray | None = None) -> EnergyTest:
    """Energy distance between samples a and b of vectors with a permutation p-value.

    E = 2 mean|a_i - b_j| - mean|a_i - a_k| - mean|b_j - b_l| (Euclidean, all pairs), on the columns
    divided by `scale` (default: b's standard deviation, b being the target). The p-value is
    (1 + #{permuted E >= E}) / (1 + n_perm) over seeded relabellings of the pooled rows. Rows with a
    non-finite value are left out.

    Shapes: a `[N_a, S]`, b `[N_b, S]` (or `[N]` for one statistic), scale `[S]`.
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    a = a[:, None] if a.ndim == 1 else a
    b = b[:, None] if b.ndim == 1 else b
    if a.ndim != 2 or b.ndim != 2 or a.shape[1] != b.shape[1]:
        raise ValueError(f"a, b: expected [N, S] with one S, got {list(a.shape)} and {list(b.shape)}")
    if n_perm < 1:
        raise ValueError(f"n_perm: expected >= 1, got {n_perm}")
    a = a[np.isfinite(a).all(axis=1)]
    b = b[np.isfinite(b).all(axis=1)]
    if len(a) < 2 or len(b) < 2:
        return EnergyTest(float("nan"), float("nan"), int(n_perm), len(a), len(b))
    s = _scale(a, b) if scale is None else np.asarray(scale, dtype=np.float64)
    pooled = np.concatenate([a, b]) / s
    dist = np.sqrt(((pooled[:, None, :] - pooled[None, :, :]) ** 2).sum(axis=-1))
    n_a, n_b = len(a), len(b)
    total = dist.sum()

    def energy(labels: np.ndarray) -> np.ndarray:
        """E of every relabelling: labels `[P, N_a + N_b]` (1.0 for the rows taken as a) -> `[P]`,
        standardised units."""
        # block sums of dist from two matrix products
        in_a = labels @ dist
        s_aa = (in_a * labels).sum(axis=1)
        s_ab = (in_a * (1.0 - labels)).sum(axis=1)
        s_bb = total - s_aa - 2.0 * s_ab
        return 2.0 * s_ab / (n_a * n_b) - s_aa / n_a ** 2 - s_bb / n_b ** 2

    observed = float(energy(np.r_[np.ones(n_a), np.zeros(n_b)][None])[0])
    rng = np.random.default_rng(seed)
    exceed = 0
    for start in range(0, n_perm, 500):
        k = min(500, n_perm - start)
        labels = np.zeros((k, n_a + n_b))
        picks = np.argsort(rng.random((k, n_a + n_b)), axis=1)[:, :n_a]
        np.put_along_axis(labels, picks, 1.0, axis=1)
        exceed += int(np.sum(energy(labels) >= observed - 1e-12))
    return EnergyTest(observed, (1 + exceed) / (1 + n_perm), int(n_perm), n_a, n_b)


@dataclass(frozen=True)
class StatisticComparison:
    """One statistic, simulated against target: both means with intervals, the difference
    (simulated minus target) with its interval, and two-sample p-values. Means and differences are
    in the statistic's own unit (`STATISTICS`: mm, degrees, or dimensionless)."""

    statistic: str
    simulated: Interval
    target: Interval
    difference: float | None
    difference_low: float | None
    difference_high: float | None
    p_value: float
    p_ks: float
    p_holm: float = float("nan")

    def to_dict(self) -> dict[str, Any]:
        """The JSON-ready record: both means with intervals, the difference and its interval, and the
        Mann-Whitney, KS and Holm p-values."""
        return {"statistic": self.statistic, "simulated": self.simulated.to_dict(), "target": self.target.to_dict(),
                "difference": self.difference, "difference_interval": [self.difference_low, self.difference_high],
                "p_mann_whitney": self.p_value, "p_ks": self.p_ks, "p_holm": self.p_holm}


def _two_sample_p(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    from scipy.stats import ks_2samp, mannwhitneyu

    a, b = a[np.isfinite(a)], b[np.isfinite(b)]
    if a.size == 0 or b.size == 0:
        return float("nan"), float("nan")
    if np.ptp(np.concatenate([a, b])) == 0:
        return 1.0, 1.0
    return float(mannwhitneyu(a, b, alternative="two-sided").pvalue), float(ks_2samp(a, b).pvalue)


def compare_statistics(simulated: np.ndarray, target: np.ndarray, n_boot: int = N_RESAMPLES,
                       seed: int = 0) -> list[StatisticComparison]:
    """Compare statistic matrices `[N_s, S]` and `[N_t, S]` (columns in `STATISTICS` order) column by
    column (module docstring); Holm's correction runs over the columns."""
    from trtm_bench.gap.statistics import holm

    out = []
    for j, name in enumerate(STATISTICS):
        a, b = simulated[:, j], target[:, j]
        diff = bootstrap_difference(a, b, n_resamples=n_boot, seed=seed + 3 * j)
        p, p_ks = _two_sample_p(a, b)
        out.append(StatisticComparison(name, bootstrap_mean(a, n_resamples=n_boot, seed=seed + 3 * j + 1),
                                       bootstrap_mean(b, n_resamples=n_boot, seed=seed + 3 * j + 2),
                                       diff.mean, diff.ci_low, diff.ci_high, p, p_ks))
    ps = np.array([c.p_value for c in out])
    finite = np.isfinite(ps)
    adjusted = np.full(len(ps), np.nan)
    if finite.any():
        adjusted[finite] = holm(ps[finite])
    return [replace(c, p_holm=float(q)) for c, q in zip(out, adjusted)]


def same_cloth(a: ClothTemplate, b: ClothTemplate) -> bool:
    """Whether two templates describe one cloth (grid, sizes and layers; names may differ)."""
    return (a.rows, a.cols, a.layers) == (b.rows, b.cols, b.layers) and \
        np.allclose([a.size_x, a.size_y], [b.size_x, b.size_y], rtol=1e-6)


def energy_distance(a: np.ndarray, b: np.ndarray, scale: np.ndarray) -> float:
    """The energy distance of `energy_test` (all pairs, diagonal included) without its permutations.

    Shapes: a `[N_a, S]`, b `[N_b, S]`, scale `[S]` -> float (standardised units)."""
    a, b = np.asarray(a, np.float64) / scale, np.asarray(b, np.float64) / scale

    def mean_dist(x: np.ndarray, y: np.ndarray) -> float:
        """Mean Euclidean distance over all pairs of rows of x and y."""
        return float(np.sqrt(((x[:, None, :] - y[None, :, :]) ** 2).sum(-1)).mean())

    return 2.0 * mean_dist(a, b) - mean_dist(a, a) - mean_dist(b, b)


def mix_subsample(tiers: list[str], weights: dict[str, float]) -> np.ndarray:
    """Indices of the largest subsample with the tier proportions `weights` (tier -> share, summing to
    1): of each tier its first cloths, in the set's order. Empty when a tier with a share has no cloth.

    Shapes: tiers `[N]` -> sorted indices `[M]`."""
    tiers = list(tiers)
    by_tier = {t: [i for i, x in enumerate(tiers) if x == t] for t in weights}
    shares = {t: w for t, w in weights.items() if w > 1e-9}
    if not shares or any(not by_tier[t] for t in shares):
        return np.zeros(0, dtype=np.int64)
    total = min(len(by_tier[t]) / w for t, w in shares.items())
    idx = [i for t, w in shares.items() for i in by_tier[t][: int(np.floor(w * total + 1e-9))]]
    return np.sort(np.asarray(idx, dtype=np.int64))


def mix_grid(names: list[str], step: float = MIX_STEP) -> list[dict[str, float]]:
    """Every proportion of the tiers `names` on a simplex grid of `step` (shares summing to 1)."""
    k = int(round(1.0 / step))
    if k < 1 or abs(k * step - 1.0) > 1e-9:
        raise ValueError(f"step: expected 1 / an integer, got {step}")

    def parts(n: int, left: int) -> list[list[int]]:
        """Every way of writing `left` as n non-negative integers, in order."""
        return [[left]] if n == 1 else [[i] + rest for i in range(left + 1) for rest in parts(n - 1, left - i)]

    return [{t: c / k for t, c in zip(names, combo)} for combo in parts(len(names), k)]


def fit_tier_mix(stats: np.ndarray, tiers: list[str], target_fit: np.ndarray, columns: list[int],
                 step: float = MIX_STEP, min_n: int = 6) -> dict[str, Any] | None:
    """The tier proportions whose subsample (`mix_subsample`) is nearest the fit half of the target by
    the energy distance of the statistic columns `columns` (standardised by the fit half's sd).

    Returns {weights, counts, indices, distance, scored} or None (one tier only, or no proportion
    leaves `min_n` cloths). Shapes: stats `[N, S]`, tiers `[N]`, target_fit `[N_t, S]`."""
    names = [t for t in ("drag", "fold", "drop") if t in tiers] + sorted(set(tiers) - {"drag", "fold", "drop"})
    if len(names) < 2:
        return None
    fit = target_fit[np.isfinite(target_fit).all(axis=1)][:, columns]
    scale = _scale(fit, fit)
    best: dict[str, Any] | None = None
    scored = 0
    for weights in mix_grid(names, step):
        idx = mix_subsample(tiers, weights)
        idx = idx[np.isfinite(stats[idx]).all(axis=1)]
        if len(idx) < min_n:
            continue
        scored += 1
        d = energy_distance(stats[idx][:, columns], fit, scale)
        if best is None or d < best["distance"] - 1e-12:
            counts = {t: int(sum(1 for i in idx if tiers[i] == t)) for t in names}
            best = {"weights": weights, "counts": counts, "indices": idx.tolist(), "distance": d}
    if best is not None:
        best["scored"] = scored
    return best


def calibration_comparison(simulated: dict[str, np.ndarray], target_m: np.ndarray, template: ClothTemplate, *,
                           target_name: str = "target", seed: int = 0, n_perm: int = N_PERMUTATIONS,
                           n_boot: int = N_RESAMPLES, tiers: dict[str, list[str]] | None = None) -> dict[str, Any]:
    """Compare named sets of simulated cloths with target meshes, against each half of the target.

    The target is split by `split_halves(len(target), seed)`; each set is compared with the fit half
    and with the held-out half (`compare_statistics`, and `energy_test` on the statistic vectors
    standardised by that half's spread); the two halves are also tested against each other, the
    reference for what one distribution gives. Returns a JSON-ready dict: statistics (descriptions),
    halves (target indices), per-cloth values, per set and half the comparisons and the test, and
    `strain_by_turn` for each half of the target and each set.
    With `tiers` (set name -> the tier of each cloth), a set of several tiers also gets `tier_mix`: the
    proportions fitted on the fit half (`fit_tier_mix`, shape statistics) and that subsample's tests
    on the held-out half.

    Shapes: simulated name -> `[N, V, 3]` metres; target_m `[N_t, V, 3]` metres.
    """
    if not simulated:
        raise ValueError("simulated: expected at least one named set")
    target_stats = statistic_matrix(cloth_statistics(target_m, template))
    fit, held = split_halves(len(target_stats), seed)
    halves = {"fit": fit, "held": held}
    result: dict[str, Any] = {
        "statistics": STATISTICS, "template": template.name, "target": target_name, "seed": seed,
        "n_perm": n_perm, "n_boot": n_boot,
        "halves": {h: idx.tolist() for h, idx in halves.items()},
        "target_halves_energy": energy_test(target_stats[held], target_stats[fit], n_perm, seed).to_dict(),
        "shape_statistics": list(SHAPE_STATISTICS),
        "values": {target_name: {name: target_stats[:, j].tolist() for j, name in enumerate(STATISTICS)}},
        "sets": {}}
    shape = [j for j, name in enumerate(STATISTICS) if name in SHAPE_STATISTICS]
    # where the edges are short: the target's halves apart, then each set
    result["strain_by_turn"] = {f"{target_name} {h}": strain_by_turn(target_m[idx], template, n_boot, seed)
                                for h, idx in halves.items()}
    for k, (name, vertices) in enumerate(simulated.items()):
        if name == target_name:
            raise ValueError(f"simulated: set name {name!r} is the target's")
        stats = statistic_matrix(cloth_statistics(vertices, template))
        result["values"][name] = {s: stats[:, j].tolist() for j, s in enumerate(STATISTICS)}
        entry: dict[str, Any] = {"n": len(stats), "halves": {}}
        for h, idx in halves.items():
            sub_seed = seed + 1000 * (k + 1) + (0 if h == "fit" else 500)
            entry["halves"][h] = {
                "n_target": len(idx),
                "statistics": [c.to_dict() for c in compare_statistics(stats, target_stats[idx], n_boot, sub_seed)],
                "energy": energy_test(stats, target_stats[idx], n_perm, sub_seed).to_dict(),
                # the same test without the edge-strain statistics: what is left of the gap besides edge lengths
                "energy_shape": energy_test(stats[:, shape], target_stats[idx][:, shape], n_perm, sub_seed).to_dict()}
        mix = fit_tier_mix(stats, tiers[name], target_stats[fit], shape) if tiers and name in tiers else None
        if mix is not None:
            sub, mix_seed = stats[mix["indices"]], seed + 1000 * (k + 1) + 700
            mix["held"] = {
                "n_target": len(held),
                "statistics": [c.to_dict() for c in compare_statistics(sub, target_stats[held], n_boot, mix_seed)],
                "energy": energy_test(sub, target_stats[held], n_perm, mix_seed).to_dict(),
                "energy_shape": energy_test(sub[:, shape], target_stats[held][:, shape], n_perm, mix_seed).to_dict()}
            entry["tier_mix"] = mix
        result["sets"][name] = entry
        result["strain_by_turn"][name] = strain_by_turn(vertices, template, n_boot, seed)
    return result


def read_simulated(root: str | Path, per_tier: int | None = None) -> tuple[np.ndarray, ClothTemplate, list[str]]:
    """The final meshes of a generated set (a tier folder or a folder of tiers), pooled over its tiers;
    with `per_tier`, the first `per_tier` samples of each tier folder only.

    Returns vertices `[N, V, 3]` metres, the set's template (from the manifests; one for all tiers)
    and the tier of every sample `[N]`; errors name the folder.
    """
    import json

    from trtm_bench.cloth.templates import get_template
    from trtm_bench.data import schema
    from trtm_bench.data.loaders import load_dataset
    from trtm_bench.data.shards import DataError

    root = Path(root)
    folders = [root] if (root / "manifest.json").is_file() else sorted(p.parent for p in root.glob("*/manifest.json"))
    if not folders:
        raise DataError(f"{root}: no manifest.json here or in a sub-folder (expected a generated tier)")
    names = set()
    for folder in folders:
        try:
            names.add(json.loads((folder / "manifest.json").read_text()).get("template", "template_square"))
        except json.JSONDecodeError as exc:
            raise DataError(f"{folder / 'manifest.json'}: not valid JSON ({exc})") from None
    if len(names) != 1:
        raise DataError(f"{root}: field 'template': expected one template for every tier, got {sorted(names)}")
    try:
        template = get_template(names.pop())
    except ValueError as exc:
        raise DataError(f"{root}: field 'template': {exc}") from None
    if per_tier is not None and per_tier < 1:
        raise ValueError(f"per_tier: expected a positive count, got {per_tier}")
    if per_tier is None:
        ds = load_dataset(root)
        samples = [ds[i] for i in range(len(ds))]
    else:
        samples = []
        for folder in folders:
            ds = load_dataset(folder)
            samples += [ds[i] for i in range(min(per_tier, len(ds)))]
    if not samples:
        raise DataError(f"{root}: no samples")
    vertices = np.stack([s[schema.VERTICES].numpy().astype(np.float64) for s in samples])
    return vertices, template, [s["tier"] for s in samples]
