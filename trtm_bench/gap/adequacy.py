"""Does the final model explain the measurements down to their noise? Episode sensitivity and goodness of fit.

Sensitivity (every held-out episode): an ensemble of `ENSEMBLE_SIZE` copies of the final model, each
physical parameter (and the gripper slip, when there is one) multiplied by exp(N(0, ENSEMBLE_SPREAD^2)),
seeded, is simulated beside the model. The spread of the predictions (per depth pixel, per keypoint
coordinate, per track value: the standard deviation over the ensemble and the model) is how far
parameters known to about `ENSEMBLE_SPREAD` move that episode. An episode whose spread exceeds its
measurement noise is chaotic: tiny parameter changes move it more than the sensor does, so its
residual says little about the model.

Goodness of fit (held-out episodes, per observable): standardised residuals
z = r / sqrt(sigma^2 + s^2), with sigma the measurement noise and s the ensemble spread. Under the
model, sum z^2 follows chi^2 with one degree of freedom per value:

- depth: the pixels where the measurement, the model and every ensemble member see cloth, at least
  `EDGE_PX` pixels inside every silhouette (a silhouette edge a pixel off is a large height step,
  not noise); sigma the noise model of the depth scorer (stated sigma0, plus a fitted distance
  growth where named);
- keypoints after the episode and tracks during it: 3 values a measured keypoint.

An observable is unexplained when the test rejects at `GOF_ALPHA` and the residual is materially
above what noise and sensitivity allow, sqrt(mean z^2) > `MATERIAL_RATIO`; the model is unexplained
when any observable is. Depth is also unexplained when its standardised residual is not white
(`whiteness`): i.i.d. sensor noise leaves neighbouring pixels uncorrelated, while an effect the model
lacks (a fringe pattern, a misplaced fold) leaves a residual correlated between neighbours; a
lag-1 correlation above `STRUCTURE_MATERIAL`, significant at `GOF_ALPHA`, is structure, however
large the noise model is made. The same check keeps a variance-only cause (depth noise) from
being named for a structured residual (`gap.fit`). An episode holds the unexplained part when its own test rejects at
`GOF_ALPHA` / (episodes x observables) with the same material size.

Noise: the measured folder's stated sigma (measured.json `noise`). Without one, the depth sigma is
estimated from the measured images alone (`image_noise_sigma`: each interior pixel against the mean
of its four neighbours, a robust spread), so the test stays independent of any model; keypoint
and track noise cannot be estimated without a model, and those observables are then not tested.

Where the unexplained depth residual sits: the held-out mean residual image is decomposed by least
squares into a uniform offset, a plane (tilt-like), a radial term (r^2 about the image centre) and
what is left; its mean |residual| is profiled against the distance to the cloth's edge. The largest
share names the pattern.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import stats

from trtm_bench.gap.forward import ModelSpec, Prediction, Scorer, pixel_world_xy, sensor_heights

ENSEMBLE_SIZE = 4
ENSEMBLE_SPREAD = 0.01
GOF_ALPHA = 0.01
MATERIAL_RATIO = 1.1
STRUCTURE_MATERIAL = 0.1
EDGE_PX = 2
PERTURBED = ("stretch_stiffness", "shear_stiffness", "bend_rigidity_warp", "bend_rigidity_weft", "damping",
             "internal_damping", "air_drag", "thickness", "friction", "self_friction")
OBSERVABLES = ("depth", "keypoints", "tracks")
PATTERNS = {"offset": "a uniform offset over the cloth", "planar": "a plane across the image (tilt-like)",
            "radial": "a radial pattern (growing or shrinking with the distance from the image centre)",
            "periodic": "a periodic pattern in image space (fringes: see the period and direction)",
            "local": "a local or structured pattern (neither offset, plane, radial nor periodic: see the map)"}
PERIODIC_SHARE = 0.3  # of the residual image's power in its strongest spatial frequency (+-1 bin) to call it periodic


def ensemble(spec: ModelSpec, rng: np.random.Generator, size: int = ENSEMBLE_SIZE,
             spread: float = ENSEMBLE_SPREAD) -> list[ModelSpec]:
    """`size` copies of `spec` with each physical parameter (and a nonzero slip) scaled by exp(N(0, spread^2))."""
    out = []
    for _ in range(size):
        factors = np.exp(spread * rng.standard_normal(len(PERTURBED) + 1))
        changes = {name: getattr(spec.params, name) * float(f) for name, f in zip(PERTURBED, factors)}
        params = spec.params.replace(**changes)
        out.append(spec.replace(params=params, slip=min(spec.slip * float(factors[-1]), 0.99)))
    return out


def erode(mask: np.ndarray, px: int) -> np.ndarray:
    """`[..., H, W]` bool masks eroded by `px` pixels (4-neighbourhood; outside the image counts as empty)."""
    out = mask.copy()
    for _ in range(px):
        m = np.pad(out, [(0, 0)] * (out.ndim - 2) + [(1, 1), (1, 1)], constant_values=False)
        out = out & m[..., :-2, 1:-1] & m[..., 2:, 1:-1] & m[..., 1:-1, :-2] & m[..., 1:-1, 2:]
    return out


def image_noise_sigma(heights: np.ndarray) -> float | None:
    """White depth noise of measured images `[N, H, W]` (m; -inf/NaN off cloth), from the images alone.

    For i.i.d. noise of sigma, a pixel minus the mean of its four neighbours has variance
    1.25 sigma^2; its robust spread (1.4826 x median absolute deviation) over every pixel whose
    neighbours all see cloth gives sigma. A smooth surface adds little at cloth-sized pixels;
    None when no such pixel exists.
    """
    h = np.where(np.isfinite(heights), heights, np.nan)
    inner = erode(np.isfinite(h), 1)
    if not inner.any():
        return None
    p = np.pad(h, [(0, 0), (1, 1), (1, 1)], constant_values=np.nan)
    mean4 = (p[:, :-2, 1:-1] + p[:, 2:, 1:-1] + p[:, 1:-1, :-2] + p[:, 1:-1, 2:]) / 4
    d = (h - mean4)[inner]
    mad = float(np.median(np.abs(d - np.median(d))))
    return 1.4826 * mad / math.sqrt(1.25)


def whiteness(z: np.ndarray, alpha: float = GOF_ALPHA) -> dict[str, Any]:
    """Lag-1 correlation of standardised residual images `[N, H, W]` (NaN where not tested) between
    horizontally and vertically adjacent tested pixels, with its one-sided p-value under independence
    (N(0, 1 / pairs)); `structured` when p < alpha and the correlation exceeds `STRUCTURE_MATERIAL`."""
    a = np.concatenate([z[:, :, :-1].ravel(), z[:, :-1, :].ravel()])
    b = np.concatenate([z[:, :, 1:].ravel(), z[:, 1:, :].ravel()])
    ok = np.isfinite(a) & np.isfinite(b)
    n = int(ok.sum())
    if n < 10:
        return {"pairs": n, "lag1_correlation": None, "p_value": None, "structured": False}
    a, b = a[ok] - a[ok].mean(), b[ok] - b[ok].mean()
    denom = math.sqrt(float(np.sum(a ** 2) * np.sum(b ** 2)))
    corr = float(np.sum(a * b) / denom) if denom > 0 else 0.0
    p = float(stats.norm.sf(corr * math.sqrt(n)))
    return {"pairs": n, "lag1_correlation": corr, "p_value": p,
            "structured": bool(p < alpha and corr > STRUCTURE_MATERIAL)}


def depth_whiteness(scorer: Scorer, heights: np.ndarray, spec: ModelSpec, alpha: float = GOF_ALPHA) -> dict[str, Any]:
    """`whiteness` of the depth residual of the model's rendered `heights` `[N, H, W]` (m) on `scorer`'s
    episodes, standardised by the scorer's noise model, on pixels `EDGE_PX` inside both silhouettes."""
    resid, sigma = scorer.depth_terms(heights, spec)
    meas = scorer.observed.heights
    pred = sensor_heights(heights, scorer.xy, spec)
    inside = erode(np.isfinite(meas), EDGE_PX) & erode(np.isfinite(pred), EDGE_PX) & np.isfinite(resid)
    return whiteness(np.where(inside, resid / sigma, np.nan), alpha)


@dataclass
class _Values:
    """Sums of one observable of one episode: z^2, values, residual^2, noise^2, spread^2."""

    z2: float = 0.0
    n: int = 0
    r2: float = 0.0
    sigma2: float = 0.0
    spread2: float = 0.0

    def add(self, r: np.ndarray, sigma2: np.ndarray, spread2: np.ndarray) -> None:
        """Add residuals `r` `[K]` (m) with their noise and ensemble variances `sigma2`, `spread2` `[K]` (m^2)."""
        self.z2 += float(np.sum(r ** 2 / (sigma2 + spread2)))
        self.n += int(r.size)
        self.r2 += float(np.sum(r ** 2))
        self.sigma2 += float(np.sum(sigma2))
        self.spread2 += float(np.sum(spread2))

    def merge(self, other: _Values) -> None:
        """Add the sums of `other` (another episode's values of the same observable)."""
        self.z2 += other.z2; self.n += other.n; self.r2 += other.r2
        self.sigma2 += other.sigma2; self.spread2 += other.spread2

    def record(self, alpha: float) -> dict[str, Any]:
        """The JSON-ready test of the values: chi^2 (one degree per value) and its p, the ratio
        sqrt(mean z^2), rms residual / noise / spread (m), and whether it rejects at `alpha` by more than
        `MATERIAL_RATIO`; `{"values": 0}` when there are none."""
        if not self.n:
            return {"values": 0}
        ratio = math.sqrt(self.z2 / self.n)
        p = float(stats.chi2.sf(self.z2, self.n))
        return {"values": self.n, "chi2": self.z2, "p_value": p, "ratio": ratio,
                "residual_rms_m": math.sqrt(self.r2 / self.n), "noise_rms_m": math.sqrt(self.sigma2 / self.n),
                "spread_rms_m": math.sqrt(self.spread2 / self.n),
                "rejects": bool(p < alpha and ratio > MATERIAL_RATIO)}


def assess(scorer: Scorer, spec: ModelSpec, pred: Prediction, members: list[Prediction], episode_ids: list[str],
           depth_sigma_m: float | None, keypoint_sigma_m: float | None, alpha: float = GOF_ALPHA) -> dict[str, Any]:
    """Goodness of fit of `spec` (its prediction `pred`) on the episodes of `scorer`, with the ensemble
    predictions `members` for the sensitivity (module docstring). `depth_sigma_m` / `keypoint_sigma_m`:
    the measurement noise, m (None: depth estimated from the images, keypoints and tracks not tested).

    Returns the JSON-ready verdict: `unexplained`, per observable (chi^2, degrees, p, ratio, rms of
    residual / noise / spread), per episode (the same, chaotic or not, holds the unexplained part or
    not), where the depth residual sits, and how the noise was obtained.
    """
    obs = scorer.observed
    n = len(obs.heights)
    noise_from = {"depth": "stated", "keypoints": "stated", "tracks": "stated"}
    if depth_sigma_m is None:
        depth_sigma_m = image_noise_sigma(obs.heights[obs.has_image]) if obs.has_image.any() else None
        noise_from["depth"] = "estimated from the measured images" if depth_sigma_m is not None else "unknown"
    if keypoint_sigma_m is None:
        noise_from["keypoints"] = noise_from["tracks"] = "not stated: not tested"
    failed = pred.failed.copy()
    for m in members:
        failed |= m.failed
    per = [{o: _Values() for o in OBSERVABLES} for _ in range(n)]
    resid_sum = np.zeros(obs.heights.shape[1:])
    resid_count = np.zeros(obs.heights.shape[1:])
    edge_rows: list[tuple[np.ndarray, np.ndarray]] = []
    white = None
    if obs.has_image.any() and depth_sigma_m is not None:
        xy = scorer.xy
        all_h = [sensor_heights(scorer.rendered(p), xy, spec) for p in [pred] + members]
        stack = np.stack(all_h)
        meas = obs.heights
        seen = np.isfinite(meas) & np.isfinite(stack).all(axis=0)
        inside = erode(np.isfinite(meas), EDGE_PX) & erode(np.isfinite(stack), EDGE_PX).all(axis=0) & seen
        s2 = np.var(np.where(np.isfinite(stack), stack, 0.0), axis=0)
        dist = scorer.cam_h[:, None, None] - np.where(np.isfinite(meas), meas, 0.0)
        sigma = depth_sigma_m + spec.noise_b * dist ** 2
        z_img = np.full(meas.shape, np.nan)
        for i in range(n):
            if not obs.has_image[i] or failed[i]:
                continue
            px = inside[i]
            r = meas[i][px] - all_h[0][i][px]
            per[i]["depth"].add(r, sigma[i][px] ** 2, s2[i][px])
            z_img[i][px] = r / np.sqrt(sigma[i][px] ** 2 + s2[i][px])
            resid_sum[px] += r
            resid_count[px] += 1
            depth_from_edge = _edge_distance(np.isfinite(meas[i]))
            edge_rows.append((depth_from_edge[px], np.abs(r)))
        white = whiteness(z_img, alpha)
    if keypoint_sigma_m is not None:
        kp_pred = np.stack([p.vertices[:, scorer.keypoints] for p in [pred] + members])
        kp_s2 = np.var(kp_pred, axis=0)
        for i in range(n):
            if failed[i]:
                continue
            r = obs.keypoints[i] - kp_pred[0, i]
            ok = np.isfinite(r).all(axis=-1)
            per[i]["keypoints"].add(r[ok].ravel(), np.full(r[ok].size, keypoint_sigma_m ** 2), kp_s2[i][ok].ravel())
            if len(obs.tracks[i]):
                tr = np.stack([p.tracks[i] for p in [pred] + members])
                rt = obs.tracks[i] - tr[0]
                okt = np.isfinite(rt).all(axis=-1)
                per[i]["tracks"].add(rt[okt].ravel(), np.full(rt[okt].size, keypoint_sigma_m ** 2),
                                     np.var(tr, axis=0)[okt].ravel())
    n_tests = max(1, sum(1 for i in range(n) for o in OBSERVABLES if per[i][o].n))
    episodes = []
    for i in range(n):
        rec: dict[str, Any] = {"episode": episode_ids[i]}
        if failed[i]:
            rec.update(failed=True, chaotic=None, holds_unexplained=None,
                       note="the model's or an ensemble member's simulation failed: not tested")
            episodes.append(rec)
            continue
        chaotic = False
        holds = []
        for o in OBSERVABLES:
            r = per[i][o].record(alpha / n_tests)
            rec[o] = r
            if r["values"]:
                chaotic |= r["spread_rms_m"] > r["noise_rms_m"]
                if r["rejects"]:
                    holds.append(o)
        rec.update(failed=False, chaotic=bool(chaotic), holds_unexplained=holds)
        episodes.append(rec)
    overall = {}
    for o in OBSERVABLES:
        total = _Values()
        for i in range(n):
            if not failed[i]:
                total.merge(per[i][o])
        overall[o] = total.record(alpha)
    if white is not None and overall["depth"].get("values"):
        overall["depth"]["whiteness"] = white
        overall["depth"]["rejects"] = bool(overall["depth"]["rejects"] or white["structured"])
    unexplained = any(overall[o].get("rejects") for o in OBSERVABLES)
    where = _where(resid_sum, resid_count, scorer, edge_rows) if resid_count.any() else None
    return {"unexplained": bool(unexplained), "alpha": alpha, "material_ratio": MATERIAL_RATIO,
            "test": "chi-square of residuals standardised by measurement noise and ensemble spread, held-out episodes",
            "noise": {"depth_sigma_m": depth_sigma_m, "keypoint_sigma_m": keypoint_sigma_m, "source": noise_from},
            "ensemble": {"size": len(members), "relative_spread": ENSEMBLE_SPREAD, "perturbed": list(PERTURBED)},
            "observables": overall,
            "unexplained_observables": [o for o in OBSERVABLES if overall[o].get("rejects")],
            "episodes": episodes,
            "unexplained_episodes": [e["episode"] for e in episodes if e.get("holds_unexplained")],
            "chaotic_episodes": [e["episode"] for e in episodes if e.get("chaotic")],
            "failed_episodes": [e["episode"] for e in episodes if e.get("failed")],
            "where": where, "_mean_residual_image": (resid_sum / np.maximum(resid_count, 1),
                                                    resid_count > 0)}


def _edge_distance(mask: np.ndarray, most: int = 12) -> np.ndarray:
    """Pixels from the edge of one silhouette `[H, W]` (1 at its border, `most` and beyond inside)."""
    out = np.zeros(mask.shape, np.int64)
    cur = mask.copy()
    for k in range(1, most + 1):
        out[cur] = k
        cur = erode(cur, 1)
        if not cur.any():
            break
    return out


def _where(resid_sum: np.ndarray, resid_count: np.ndarray, scorer: Scorer,
           edge_rows: list[tuple[np.ndarray, np.ndarray]]) -> dict[str, Any]:
    """The mean residual image decomposed (offset, plane, radial, rest) and profiled from the cloth's edge."""
    ok = resid_count > 0
    m = resid_sum[ok] / resid_count[ok]
    xy = scorer.xy[0][ok]
    x, y = xy[:, 0], xy[:, 1]
    r2 = x ** 2 + y ** 2
    total = float(np.sum(m ** 2))
    shares: dict[str, float] = {}
    if total > 0:
        basis = [np.ones_like(x), x, y, r2 - r2.mean()]
        explained = 0.0
        fits = {}
        # nested least squares: offset, then + plane, then + radial; each share is what its terms add
        for name, cols in (("offset", 1), ("planar", 3), ("radial", 4)):
            a = np.stack(basis[:cols], axis=1)
            coef, *_ = np.linalg.lstsq(a, m, rcond=None)
            e = total - float(np.sum((m - a @ coef) ** 2))
            shares[name] = max(e - explained, 0.0) / total
            explained = max(e, explained)
            fits[name] = coef
        shares["local"] = max(1.0 - explained / total, 0.0)
    periodic = _periodic(np.where(ok, resid_sum / np.maximum(resid_count, 1), 0.0)) if total > 0 else None
    if periodic is not None and shares.get("local", 0.0) > 0.5 and periodic["power_share"] > PERIODIC_SHARE:
        shares["periodic"] = shares["local"] * periodic["power_share"]
        shares["local"] -= shares["periodic"]
    pattern = max(shares, key=shares.get) if shares else None
    dist = np.concatenate([d for d, _ in edge_rows]) if edge_rows else np.zeros(0)
    absr = np.concatenate([a for _, a in edge_rows]) if edge_rows else np.zeros(0)
    profile = []
    for k in range(EDGE_PX + 1, int(dist.max(initial=0)) + 1):
        sel = dist == k
        if sel.any():
            profile.append({"pixels_from_edge": k, "mean_abs_residual_m": float(absr[sel].mean()),
                            "values": int(sel.sum())})
    return {"mean_residual_m": float(m.mean()), "mean_residual_rms_m": math.sqrt(total / m.size),
            "shares": shares, "pattern": pattern, "pattern_words": PATTERNS.get(pattern, ""),
            "periodic": periodic, "edge_profile": profile}


def _periodic(image: np.ndarray) -> dict[str, float] | None:
    """The strongest spatial frequency of a residual image `[H, W]` (0 where no data): its period (px),
    direction (degrees from the image's column axis) and share of the non-constant power (+-1 bin)."""
    f = np.fft.fft2(image - image[image != 0].mean() * (image != 0))
    power = np.abs(f) ** 2
    power[0, 0] = 0.0
    total = float(power.sum())
    if total <= 0:
        return None
    k = np.unravel_index(int(np.argmax(power)), power.shape)
    h, w = power.shape
    rows = [(k[0] + d) % h for d in (-1, 0, 1)]
    cols = [(k[1] + d) % w for d in (-1, 0, 1)]
    near = float(power[np.ix_(rows, cols)].sum())
    # a real image's spectrum is symmetric: count the mirrored peak too
    mrows = [(-k[0] + d) % h for d in (-1, 0, 1)]
    mcols = [(-k[1] + d) % w for d in (-1, 0, 1)]
    if set(rows) != set(mrows) or set(cols) != set(mcols):
        near += float(power[np.ix_(mrows, mcols)].sum())
    fy = (k[0] if k[0] <= h // 2 else k[0] - h) / h
    fx = (k[1] if k[1] <= w // 2 else k[1] - w) / w
    freq = math.hypot(fx, fy)
    return {"period_px": 1.0 / freq if freq > 0 else float("inf"),
            "direction_deg": math.degrees(math.atan2(fy, fx)) % 180.0, "power_share": min(near / total, 1.0)}
