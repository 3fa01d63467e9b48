"""A bank of interpretable statistics of top-view height images, and two-sample tests between image sets.

Every statistic is one number per image, in metres or a plain ratio, and each names what it would
betray when measured and simulated images disagree:

=====================  ===========================================================  ======================
statistic              what                                                         betrays
=====================  ===========================================================  ======================
footprint_area_m2      cloth pixels x pixel area                                    crumpling, stretch
footprint_solidity     area / convex-hull area                                      fold shapes, bending
footprint_elongation   sqrt(minor / major) second moment of the footprint           drag/fold asymmetry
boundary_ratio         boundary pixels / sqrt(area) (1-D boundary per 2-D size)     wrinkled outline
height_mean_m          mean height of cloth pixels                                  thickness, offset
height_std_m           spread of heights                                            depth scale, layering
height_p90_m           90th percentile height                                       depth scale, stacking
flat_level_m           mode of the heights (1 mm bins): a single flat layer         thickness, offset
layer_step_m           median height jump across step edges (jumps > 2 mm)          thickness
ridge_curvature_per_m  90th percentile of -Laplacian inside the cloth               bending
ridge_width_m          distance at which the height autocorrelation halves          bending, wrinkle size
roughness_m            rms of heights minus their 3x3 mean inside the cloth         sensor noise
edge_height_m          median height of boundary pixels                             thickness at the hem
tilt_gradient          |plane fit slope| of heights over the footprint (m/m)        camera/table tilt
=====================  ===========================================================  ======================

Two-sample comparison (`compare`): for each statistic the difference of means (measured minus
simulated) with a percentile bootstrap interval (each group resampled on its own), a
permutation p-value for the difference, and Holm's correction over the bank.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from trtm_bench.eval.bootstrap import bootstrap_difference

STATISTICS = ("footprint_area_m2", "footprint_solidity", "footprint_elongation", "boundary_ratio",
              "height_mean_m", "height_std_m", "height_p90_m", "flat_level_m", "layer_step_m",
              "ridge_curvature_per_m", "ridge_width_m", "roughness_m", "edge_height_m", "tilt_gradient")


def downsample(heights: np.ndarray, factor: int) -> np.ndarray:
    """Block means of cloth pixels over factor x factor blocks (cloth where at least half is cloth).

    Shapes: heights `[..., H, W]` m (-inf off cloth) -> `[..., H / factor, W / factor]` m (-inf off cloth).
    """
    if factor == 1:
        return heights
    *lead, h, w = heights.shape
    if h % factor or w % factor:
        raise ValueError(f"image side {h}x{w} is not a multiple of {factor}")
    blocks = heights.reshape(*lead, h // factor, factor, w // factor, factor)
    cloth = np.isfinite(blocks)
    count = cloth.sum(axis=(-3, -1))
    total = np.where(cloth, blocks, 0.0).sum(axis=(-3, -1))
    return np.where(count * 2 >= factor * factor, total / np.maximum(count, 1), -np.inf)


def _convex_area(rows: np.ndarray, cols: np.ndarray) -> float:
    from scipy.spatial import ConvexHull, QhullError

    pts = np.stack([rows, cols], axis=1).astype(np.float64)
    # pixel corners, so a hull of pixels covers whole pixels
    corners = np.concatenate([pts + d for d in ((0, 0), (0, 1), (1, 0), (1, 1))])
    try:
        return float(ConvexHull(corners).volume)
    except (QhullError, ValueError):
        return float(len(rows))


def image_statistics(heights: np.ndarray, pixel_m: float) -> dict[str, float]:
    """The bank of statistics of one height image (metres above the table, -inf off cloth).

    Shapes: heights `[H, W]`; pixel_m the pixel side on the table plane, m.
    """
    cloth = np.isfinite(heights)
    n = int(cloth.sum())
    if n < 9:
        return {k: float("nan") for k in STATISTICS}
    h = np.where(cloth, heights, 0.0)
    rows, cols = np.nonzero(cloth)
    vals = heights[cloth]
    out: dict[str, float] = {}
    out["footprint_area_m2"] = n * pixel_m ** 2
    interior = ndimage.binary_erosion(cloth)
    boundary = cloth & ~interior
    br, bc = np.nonzero(boundary)
    out["footprint_solidity"] = min(1.0, n / _convex_area(br, bc)) if len(br) >= 3 else 1.0
    cov = np.cov(np.stack([rows, cols]).astype(np.float64))
    ev = np.clip(np.linalg.eigvalsh(cov), 1e-12, None)
    out["footprint_elongation"] = float(np.sqrt(ev[0] / ev[1]))
    out["boundary_ratio"] = float(boundary.sum() / np.sqrt(n))
    out["height_mean_m"] = float(vals.mean())
    out["height_std_m"] = float(vals.std())
    out["height_p90_m"] = float(np.quantile(vals, 0.9))
    bins = np.arange(vals.min() - 0.0005, vals.max() + 0.0015, 0.001)
    hist, edges = np.histogram(vals, bins=bins)
    k = int(np.argmax(hist))
    out["flat_level_m"] = float(0.5 * (edges[k] + edges[k + 1]))
    jumps = []
    for axis in (0, 1):
        d = np.diff(h, axis=axis)
        both = np.diff(cloth.astype(np.int8), axis=axis) == 0
        both &= np.take(cloth, range(1, cloth.shape[axis]), axis=axis)
        jumps.append(np.abs(d[both]))
    jumps = np.concatenate(jumps)
    steps = jumps[jumps > 0.002]
    out["layer_step_m"] = float(np.median(steps)) if steps.size else 0.0
    inner = ndimage.binary_erosion(cloth, iterations=2)
    lap = ndimage.laplace(h) / pixel_m ** 2
    out["ridge_curvature_per_m"] = float(np.quantile(-lap[inner], 0.9)) if inner.sum() > 8 else float("nan")
    smooth = ndimage.uniform_filter(h, 3)
    out["roughness_m"] = float(np.sqrt(np.mean((h - smooth)[inner] ** 2))) if inner.sum() > 8 else float("nan")
    # autocorrelation of the height field over the footprint along rows and columns (pairs of cloth pixels)
    centred = np.where(cloth, h - vals.mean(), 0.0)
    var = float(np.mean(centred[cloth] ** 2)) or 1.0
    width_px = float(min(h.shape) // 2)
    for lag in range(1, min(h.shape) // 2):
        num = (centred[:, lag:] * centred[:, :-lag]).sum() + (centred[lag:, :] * centred[:-lag, :]).sum()
        pairs = (cloth[:, lag:] & cloth[:, :-lag]).sum() + (cloth[lag:, :] & cloth[:-lag, :]).sum()
        if pairs == 0 or num / pairs / var < 0.5:
            width_px = float(lag)
            break
    out["ridge_width_m"] = width_px * pixel_m
    out["edge_height_m"] = float(np.median(heights[boundary])) if boundary.any() else float("nan")
    design = np.stack([cols * pixel_m, -rows * pixel_m, np.ones(n)], axis=1)
    coef = np.linalg.lstsq(design, vals, rcond=None)[0]
    out["tilt_gradient"] = float(np.hypot(coef[0], coef[1]))
    return out


def bank(images: np.ndarray, pixel_m: float) -> np.ndarray:
    """Statistics of a stack of height images (m above the table, -inf off cloth; `pixel_m` the pixel
    side, m): `[N, H, W]` -> `[N, S]` (columns in `STATISTICS` order, each in its own unit)."""
    rows = []
    for im in images:
        stats = image_statistics(im, pixel_m)
        rows.append([stats[k] for k in STATISTICS])
    return np.array(rows).reshape(len(rows), len(STATISTICS))


@dataclass
class Comparison:
    """Two-sample comparison of one statistic: measured minus simulated.

    Means, difference and its interval (low, high) are in the statistic's own unit (by its name's
    suffix: _m m, _m2 m^2, _per_m 1/m; dimensionless otherwise); p_value from permutations, p_holm
    Holm-adjusted over the bank.
    """

    statistic: str
    measured_mean: float
    simulated_mean: float
    difference: float
    low: float
    high: float
    p_value: float
    p_holm: float = float("nan")

    @property
    def significant(self) -> bool:
        """Holm-adjusted p below 0.05."""
        return self.p_holm < 0.05

    def to_dict(self) -> dict[str, float | str | bool]:
        """The JSON-ready record (gap.json's `statistics`)."""
        return {"statistic": self.statistic, "measured_mean": self.measured_mean,
                "simulated_mean": self.simulated_mean, "difference": self.difference,
                "interval": [self.low, self.high], "p_value": self.p_value, "p_holm": self.p_holm,
                "significant": self.significant}


def holm(p_values: np.ndarray) -> np.ndarray:
    """Holm-adjusted p-values (family-wise error control over the tests): `[M]` -> `[M]`."""
    p = np.asarray(p_values, dtype=np.float64)
    order = np.argsort(p)
    m = len(p)
    adj = np.empty(m)
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, (m - rank) * p[i])
        adj[i] = min(1.0, running)
    return adj


def compare(measured: np.ndarray, simulated: np.ndarray, rng: np.random.Generator, n_boot: int = 2000,
            n_perm: int = 2000, level: float = 0.05) -> list[Comparison]:
    """Compare statistic banks `[N_m, S]` and `[N_s, S]` column by column (module docstring); the
    intervals are two-sided at confidence 1 - `level`, drawn from `rng` (as are the permutations)."""
    out = []
    for j, name in enumerate(STATISTICS):
        a = measured[:, j][np.isfinite(measured[:, j])]
        b = simulated[:, j][np.isfinite(simulated[:, j])]
        if len(a) < 2 or len(b) < 2:
            out.append(Comparison(name, float("nan"), float("nan"), float("nan"), float("nan"), float("nan"), 1.0))
            continue
        diff = a.mean() - b.mean()
        interval = bootstrap_difference(a, b, confidence=1.0 - level, n_resamples=n_boot, seed=rng)
        pooled = np.concatenate([a, b])
        perm = np.array([rng.permutation(pooled) for _ in range(n_perm)])
        pdiff = perm[:, :len(a)].mean(axis=1) - perm[:, len(a):].mean(axis=1)
        p = (1 + np.sum(np.abs(pdiff) >= abs(diff) - 1e-15)) / (n_perm + 1)
        out.append(Comparison(name, float(a.mean()), float(b.mean()), float(diff), interval.ci_low, interval.ci_high,
                              float(p)))
    adj = holm(np.array([c.p_value for c in out]))
    for c, q in zip(out, adj):
        c.p_holm = float(q)
    return out


def distance(measured: np.ndarray, simulated: np.ndarray, scale: np.ndarray) -> float:
    """Sum over statistics of the squared difference of means in units of `scale` (a discrepancy score).

    Shapes: measured `[N_m, S]`, simulated `[N_s, S]` (`bank`), scale `[S]` in each statistic's unit
    -> a dimensionless float (NaN values skipped).
    """
    d = (np.nanmean(measured, axis=0) - np.nanmean(simulated, axis=0)) / scale
    return float(np.nansum(d ** 2))
