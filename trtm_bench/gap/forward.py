"""The forward model of a paired measurement: simulate, render, pass through the sensor, score.

A `ModelSpec` is everything the gap analysis may change about the toolkit's model, in three
layers: the simulator's `ClothParams` (physics), the gripper (`slip`: the fraction of the
gripper's displacement the pinch loses), and the sensor/registration (depth scale and offset,
a tilt of the camera against the table, depth-dependent noise). The baseline spec is the
un-extended model: default parameters, a perfect grasp, an ideal calibrated sensor whose only
noise is the rig's stated (or fitted) i.i.d. sigma.

Scores are negative log-likelihoods per episode (nats), so sensor-noise extensions, which change
no prediction, compete with the others on the same scale:

- depth, every pixel of the image: where both the measurement and the prediction see cloth, a
  Gaussian with sigma(d) = sigma0 + b d^2 (d the distance from the camera) mixed with a 2 %
  uniform outlier density over 0.1 m; where exactly one sees cloth, the outlier cost
  `MISMATCH_NATS`; where neither does, 0. Every model scores the same pixels.
- keypoints (after the episode) and tracks (during): isotropic 3-D Gaussians, sigma_kp, with the
  same 2 % outlier mixture.

A simulation can fail: the simulator reports a cloth as non-finite or exploded (`SimResult.status`),
or a structural edge ends a chunk stretched by more than `STRAIN_BOUND` (the tiers' health bound).
`EpisodeSimulator` checks every episode at every stop and reports why it failed in
`Prediction.failures`; a failed episode is no longer simulated (its state stays at the last sound
stop), and its scores mean nothing: the fit excludes every candidate model resting on it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
from dataclasses import dataclass, field

import numpy as np
from scipy.stats import chi2, norm

from trtm_bench.cloth.health import edge_strain
from trtm_bench.cloth.params import ClothParams, StepParams
from trtm_bench.cloth.simulator import STATUS_NAMES, ClothSimulator
from trtm_bench.cloth.templates import ClothTemplate
from trtm_bench.cloth.trajectory import GripperTrajectory
from trtm_bench.gap.measured import MeasuredEpisode, MeasuredSet
from trtm_bench.render.depth import render_heights
from trtm_bench.render.registration import Registration
from trtm_bench.render.sensor import Calibration, pixel_xy

# Outliers: a fraction OUTLIER_FRACTION of depth pixels (and keypoints) may be anything within
# DEPTH_RANGE_M (KEYPOINT_RANGE_M per coordinate), so one chaotic episode or a flap landing a pixel
# off cannot dominate a fit. A silhouette mismatch costs what an outlier does.
OUTLIER_FRACTION = 0.02
DEPTH_RANGE_M = 0.1
KEYPOINT_RANGE_M = 0.3
MISMATCH_NATS = math.log(DEPTH_RANGE_M / OUTLIER_FRACTION)
_LOG_INLIER = math.log(1.0 - OUTLIER_FRACTION)
_LOG_OUT_DEPTH = math.log(OUTLIER_FRACTION / DEPTH_RANGE_M)
_LOG_OUT_KP = math.log(OUTLIER_FRACTION) - 3 * math.log(KEYPOINT_RANGE_M)
_LOG_SQRT_2PI = 0.5 * math.log(2 * math.pi)

# The largest relative stretch of a structural edge a sound simulated cloth shows at a stop (the
# tiers' health bound, `trtm_bench.cloth.tiers.health_reasons`); beyond it the episode has failed.
STRAIN_BOUND = 0.25


@dataclass(frozen=True)
class ModelSpec:
    """The model the analysis simulates: physics + gripper + sensor.

    Args:
        params: the simulator's cloth parameters.
        slip: fraction of the gripper's displacement the pinch loses (0: a perfect grasp).
        depth_scale: relative depth-scale error s: measured height = (1 + s) h + offset + tilt.
        depth_offset_m: depth offset, m.
        tilt_x, tilt_y: height gradient of the camera's reference plane against the table, m/m
            (a tilt of angle atan(g)), along world x and y through the image centre.
        noise_b: growth of the depth noise with distance, sigma = sigma0 + noise_b d^2 (m per m^2).
    """

    params: ClothParams = field(default_factory=ClothParams)
    slip: float = 0.0
    depth_scale: float = 0.0
    depth_offset_m: float = 0.0
    tilt_x: float = 0.0
    tilt_y: float = 0.0
    noise_b: float = 0.0

    def replace(self, **changes) -> ModelSpec:
        """A copy with the fields named in `changes` set (`dataclasses.replace`)."""
        return dataclasses.replace(self, **changes)

    @property
    def physics_key(self) -> tuple:
        """What a simulation depends on (the sensor layer changes none of it)."""
        return tuple(sorted(self.params.to_dict().items())) + (("slip", round(self.slip, 12)),)

    @property
    def calibration(self) -> Calibration:
        """The sensor layer's systematic part (noise aside)."""
        return Calibration(self.depth_scale, self.depth_offset_m, self.tilt_x, self.tilt_y)


@dataclass
class Prediction:
    """Simulated end states and keypoint tracks of a set of episodes, with why any simulation failed.

    Shapes: vertices `[N, V, 3]` m; tracks: per episode `[F_e, 9, 3]` m (empty when not measured);
    failures `[N]` str: "" for a sound episode, else the reason and the frame (empty list: all sound).
    """

    vertices: np.ndarray
    tracks: list[np.ndarray]
    failures: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        if not self.failures:
            self.failures = [""] * len(self.vertices)

    @property
    def failed(self) -> np.ndarray:
        """`[N]` bool: the episode's simulation failed."""
        return np.array([bool(f) for f in self.failures], dtype=bool)


def failure_reason(status: int, vertices: np.ndarray, strain: float, strain_bound: float) -> str:
    """Why one simulated cloth has failed ("" when sound): the simulator's status, a non-finite
    state, or its largest structural edge strain `strain` above `strain_bound`.

    Shapes: vertices `[V, 3]` m; strain, strain_bound: relative stretch (length / rest - 1).
    """
    name = STATUS_NAMES.get(int(status), f"status {int(status)}")
    if name != "ok":
        return name
    if not np.isfinite(vertices).all():
        return "non-finite"
    if strain > strain_bound:
        return f"strain {strain:.3g} > {strain_bound:g}"
    return ""


def _chunk(traj: GripperTrajectory, a: int, b: int) -> GripperTrajectory:
    """Frames [a, b) of full-length (programme + settling) programmes, as a programme of b - a frames."""
    t = traj.n_frames
    idx = np.minimum(np.arange(a, b), t - 1)
    active = traj.active[:, :, idx].copy()
    frame = np.arange(a, b)[None, None, :]
    active &= frame < traj.lengths[:, None, None]
    return GripperTrajectory(traj.positions[:, :, idx], active, traj.vertices, traj.frame_dt, 0)


class EpisodeSimulator:
    """Replays the paired episodes of a measured set under any `ModelSpec`, with a result cache.

    Each call simulates the episodes as one batch on one `ClothSimulator` (one parameter set per
    simulator), stepping through the frames at which tracks were measured and stopping each
    episode at its own last frame. At every stop each episode is checked (`failure_reason`,
    largest structural edge strain against `strain_bound`); a failed one stops there. Results are
    cached by (physics, episodes, strain bound), so a grid of candidates shared by several analyses
    is simulated once.

    Args:
        template: the measured cloth; episodes: the paired episodes (initial state and programme each).
        frame_dt: the simulator's frame, s.
        device: "cpu" or "cuda"; cache: the shared result cache (a new one when None).
        strain_bound: the largest structural edge strain (length / rest - 1) of a sound stop.
    """

    def __init__(self, template: ClothTemplate, episodes: list[MeasuredEpisode], frame_dt: float,
                 device: str = "cpu", cache: dict | None = None, strain_bound: float = STRAIN_BOUND) -> None:
        self.template = template
        self.episodes = episodes
        self.step = StepParams(frame_dt=frame_dt)
        self.device = device
        self.cache = {} if cache is None else cache
        if not strain_bound > 0:
            raise ValueError(f"strain_bound: expected a positive fraction, got {strain_bound!r}")
        self.strain_bound = float(strain_bound)
        self.keypoints = template.keypoints
        self._traj = GripperTrajectory.stack([e.trajectory for e in episodes])
        self._x0 = np.stack([e.initial_vertices_m for e in episodes])
        self._ends = np.array([e.n_frames for e in episodes], np.int64)
        h = hashlib.sha256()
        for arr in (self._x0, self._traj.positions, self._traj.active, self._traj.vertices, self._ends,
                    np.array([frame_dt])):
            h.update(np.ascontiguousarray(arr).tobytes())
        for e in episodes:
            h.update(b"|" if e.track_frames is None else e.track_frames.tobytes())
        self._episodes_key = h.hexdigest()

    def subset(self, index: np.ndarray) -> EpisodeSimulator:
        """A simulator of the episodes at `index` `[M]`, sharing the cache."""
        return EpisodeSimulator(self.template, [self.episodes[i] for i in index], self.step.frame_dt,
                                self.device, self.cache, self.strain_bound)

    @property
    def episode_ids(self) -> list[str]:
        """The episodes' ids, in order: `[N]`."""
        return [e.episode_id for e in self.episodes]

    def run(self, spec: ModelSpec) -> Prediction:
        """Simulate every episode under `spec`'s physics and gripper (sensor layer ignored)."""
        key = (self._episodes_key, spec.physics_key, self.strain_bound)
        if key in self.cache:
            return self.cache[key]
        sim = ClothSimulator(self.template, spec.params, self.step, device=self.device, settle_dist=0.0)
        traj = self._traj.slipped(spec.slip)
        n = len(self.episodes)
        stops = set(int(f) for f in self._ends)
        for e in self.episodes:
            if e.track_frames is not None:
                stops.update(int(f) for f in e.track_frames)
        stops = sorted(stops)
        x = self._x0.copy()
        v = np.zeros_like(x)
        final = np.zeros_like(x)
        tracks = [np.zeros((0 if e.track_frames is None else len(e.track_frames), len(self.keypoints), 3))
                  for e in self.episodes]
        track_pos = {i: {int(f): k for k, f in enumerate(e.track_frames)} for i, e in enumerate(self.episodes)
                     if e.track_frames is not None}
        failures = [""] * n
        alive = np.arange(n)
        frame = 0
        for stop in stops:
            if not len(alive):
                break
            # a failed episode is simulated no further: its state stays at its last sound stop
            running = np.array([i for i in alive if not failures[i]], dtype=np.int64)
            if len(running):
                chunk = _chunk(traj.select(running), frame, stop)
                result = sim.run(x[running], chunk, v[running])
                strain = edge_strain(result.vertices, self.template).max(axis=-1)
                for k, i in enumerate(running):
                    why = failure_reason(int(result.status[k]), result.vertices[k], float(strain[k]),
                                         self.strain_bound)
                    if why:
                        failures[i] = f"{why} by frame {stop}"
                    else:
                        x[i], v[i] = result.vertices[k], result.velocities[k]
            frame = stop
            for i in alive:
                if i in track_pos and stop in track_pos[i]:
                    tracks[i][track_pos[i][stop]] = x[i, self.keypoints]
                if self._ends[i] == stop:
                    final[i] = x[i]
            alive = alive[self._ends[alive] > stop]
        pred = Prediction(final, tracks, failures)
        self.cache[key] = pred
        return pred


@dataclass
class Observed:
    """Measurements of a set of episodes stacked for scoring.

    Shapes: heights `[N, H, W]` m above the table (-inf off cloth; all -inf for an episode without
    image), keypoints `[N, 9, 3]` m (NaN = not measured), tracks per episode `[F_e, 9, 3]` m; cameras
    `[N]` (`Registration`, None without one), has_image `[N]` bool.
    """

    heights: np.ndarray
    keypoints: np.ndarray
    tracks: list[np.ndarray]
    cameras: list
    has_image: np.ndarray

    @staticmethod
    def of(measured: MeasuredSet, index: np.ndarray | None = None) -> Observed:
        """The measurements of `measured`'s episodes at `index` `[M]` (all when None), stacked; heights
        are `[N, 1, 1]`, all -inf, when no episode has an image."""
        eps = measured.episodes if index is None else [measured.episodes[i] for i in index]
        px = max((e.heights_m.shape[0] for e in eps if e.heights_m is not None), default=1)
        n_kp = len(measured.template.keypoints)
        heights = np.full((len(eps), px, px), -np.inf)
        kp = np.full((len(eps), n_kp, 3), np.nan)
        has = np.zeros(len(eps), bool)
        for i, e in enumerate(eps):
            if e.heights_m is not None:
                heights[i] = e.heights_m; has[i] = True
            if e.keypoints_m is not None:
                kp[i] = e.keypoints_m
        tracks = [np.zeros((0, n_kp, 3)) if e.tracks_m is None else e.tracks_m for e in eps]
        return Observed(heights, kp, tracks, [e.camera for e in eps], has)


def render_predictions(vertices: np.ndarray, faces: np.ndarray, cameras: list, has_image: np.ndarray) -> np.ndarray:
    """Heights the model's camera sees for each episode (the measured episode's camera): `[N, H, W]` m
    above the table, -inf off cloth and for an episode without image (`[N, 1, 1]` when none has one).

    Episodes whose cameras share pixel size, image size and height render as one batch.

    Shapes: vertices `[N, V, 3]` m, faces `[F, 3]`, cameras `[N]`, has_image `[N]` bool -> `[N, H, W]`.
    """
    groups: dict[tuple, list[int]] = {}
    for i, cam in enumerate(cameras):
        if has_image[i]:
            groups.setdefault((cam.pixel, cam.image_px, cam.camera_height), []).append(i)
    if not groups:
        return np.full((len(cameras), 1, 1), -np.inf)
    px = next(iter(groups))[1]
    out = np.full((len(cameras), px, px), -np.inf)
    for (pixel, image_px, height), idx in groups.items():
        reg = Registration(np.stack([cameras[i].centre for i in idx]), pixel, image_px, height)
        out[idx] = render_heights(vertices[idx], faces, reg)
    return out


def pixel_world_xy(cameras: list, image_px: int) -> np.ndarray:
    """Table-plane x, y of every pixel centre relative to each image centre: `[N, H, W, 2]` m
    (zeros for an episode without a camera)."""
    out = np.zeros((len(cameras), image_px, image_px, 2))
    for i, cam in enumerate(cameras):
        if cam is not None:
            out[i] = pixel_xy(cam.pixel, image_px)
    return out


def camera_heights(cameras: list, default: float) -> np.ndarray:
    """Camera height of each episode, m (`default` where unknown or orthographic): `[N]`."""
    return np.array([default if cam is None or math.isinf(cam.camera_height) else cam.camera_height
                     for cam in cameras])


def sensor_heights(heights: np.ndarray, xy: np.ndarray, spec: ModelSpec) -> np.ndarray:
    """Heights the modelled sensor reports for true heights (`ModelSpec.calibration`).

    Shapes: heights `[N, H, W]` m, xy `[N, H, W, 2]` m (`pixel_world_xy`) -> `[N, H, W]` m (-inf stays -inf).
    """
    return spec.calibration.apply(heights, xy)


@dataclass
class Scorer:
    """Per-episode negative log-likelihoods of measurements under a model (module docstring).

    Args:
        observed: the measurements scored.
        faces: `[F, 3]` triangles of the template (to render predictions).
        depth_sigma_m, keypoint_sigma_m: the i.i.d. noise sigma0 of a depth pixel and sigma_kp of a
            keypoint coordinate, m.
        default_camera_height_m: the camera height where an episode's camera states none or is
            orthographic, m (the distance d of the depth noise sigma0 + b d^2 counts from it).
        keypoints: `[9]` vertex indices of the template's keypoints.
    """

    observed: Observed
    faces: np.ndarray
    depth_sigma_m: float
    keypoint_sigma_m: float
    default_camera_height_m: float
    keypoints: np.ndarray

    def __post_init__(self) -> None:
        px = self.observed.heights.shape[-1]
        self.xy = pixel_world_xy(self.observed.cameras, px)
        self.cam_h = camera_heights(self.observed.cameras, self.default_camera_height_m)

    def rendered(self, pred: Prediction) -> np.ndarray:
        """Heights each episode's camera sees of `pred`'s end states: `[N, H, W]` m (`render_predictions`)."""
        return render_predictions(pred.vertices, self.faces, self.observed.cameras, self.observed.has_image)

    def depth_terms(self, true_heights: np.ndarray, spec: ModelSpec) -> tuple[np.ndarray, np.ndarray]:
        """Residuals (m; NaN where not both cloth) and per-pixel sigma (m) of true heights `[N, H, W]` m
        (before `spec`'s sensor layer): `[N, H, W]` each."""
        meas = self.observed.heights
        pred = sensor_heights(true_heights, self.xy, spec)
        both = np.isfinite(meas) & np.isfinite(pred)
        resid = np.where(both, meas - np.where(both, pred, 0.0), np.nan)
        dist = self.cam_h[:, None, None] - np.where(np.isfinite(meas), meas, 0.0)
        sigma = self.depth_sigma_m + spec.noise_b * dist ** 2
        return resid, sigma

    def _kp_nll(self, meas: np.ndarray, pred: np.ndarray) -> np.ndarray:
        """Robust 3-D Gaussian NLL of keypoints `[..., 3]` -> `[...]` (0 where not measured)."""
        s = self.keypoint_sigma_m
        d2 = np.sum((meas - pred) ** 2, axis=-1)
        g = 0.5 * np.nan_to_num(d2) / s ** 2 + 3 * (math.log(s) + _LOG_SQRT_2PI)
        return np.where(np.isfinite(d2), -np.logaddexp(_LOG_INLIER - g, _LOG_OUT_KP), 0.0)

    def nll(self, pred: Prediction, spec: ModelSpec, heights: np.ndarray | None = None) -> np.ndarray:
        """Negative log-likelihood of every episode, nats: `[N]`.

        `heights`: `pred` as rendered (`rendered`), `[N, H, W]` m; rendered here when None.
        """
        heights = self.rendered(pred) if heights is None else heights
        meas = self.observed.heights
        out = np.zeros(len(meas))
        if self.observed.has_image.any():
            resid, sigma = self.depth_terms(heights, spec)
            both = np.isfinite(resid)
            g = 0.5 * (np.nan_to_num(resid) / sigma) ** 2 + np.log(sigma) + _LOG_SQRT_2PI
            robust = -np.logaddexp(_LOG_INLIER - g, _LOG_OUT_DEPTH)
            mismatch = np.isfinite(meas) ^ np.isfinite(sensor_heights(heights, self.xy, spec))
            out += np.where(both, robust, 0.0).sum(axis=(1, 2)) + MISMATCH_NATS * mismatch.sum(axis=(1, 2))
        kp_pred = pred.vertices[:, self.keypoints]
        out += self._kp_nll(self.observed.keypoints, kp_pred).sum(axis=1)
        for i, (meas_t, pred_t) in enumerate(zip(self.observed.tracks, pred.tracks)):
            if len(meas_t):
                out[i] += self._kp_nll(meas_t, pred_t).sum()
        return out

    def noise_floor(self, spec: ModelSpec) -> np.ndarray:
        """Expected NLL of every episode were its residuals measurement noise alone, nats: `[N]`.

        What `nll` gives, on average over the noise, for a model that is right but for the sensor's
        noise of `spec`: every measured cloth pixel a Gaussian residual of its sigma (no silhouette
        mismatch), every measured keypoint and track point an isotropic one of sigma_kp, through the
        same outlier mixture. `nll - noise_floor` is the model's excess over noise, what a cause can
        explain at most (up to the noise's own spread).
        """
        meas = self.observed.heights
        out = np.zeros(len(meas))
        if self.observed.has_image.any():
            cloth = np.isfinite(meas)
            dist = self.cam_h[:, None, None] - np.where(cloth, meas, 0.0)
            sigma = self.depth_sigma_m + spec.noise_b * dist ** 2
            out += np.where(cloth, _expected_depth_nll(sigma), 0.0).sum(axis=(1, 2))
        kp = _expected_keypoint_nll(self.keypoint_sigma_m)
        out += kp * np.isfinite(self.observed.keypoints).all(axis=-1).sum(axis=1)
        for i, meas_t in enumerate(self.observed.tracks):
            if len(meas_t):
                out[i] += kp * np.isfinite(meas_t).all(axis=-1).sum()
        return out


# Quadrature of the noise floor: the standard normal's and chi-square(3)'s values at K mid-quantiles.
_FLOOR_NODES = 64


def _expected_depth_nll(sigma: np.ndarray) -> np.ndarray:
    """E over z ~ N(0, 1) of the robust depth NLL of residual z sigma, per pixel (shape of `sigma`)."""
    z = norm.ppf((np.arange(_FLOOR_NODES) + 0.5) / _FLOOR_NODES)
    log_s = np.log(sigma)[..., None]
    g = 0.5 * z ** 2 + log_s + _LOG_SQRT_2PI
    return (-np.logaddexp(_LOG_INLIER - g, _LOG_OUT_DEPTH)).mean(axis=-1)


def _expected_keypoint_nll(s: float) -> float:
    """E over d^2 / s^2 ~ chi-square(3) of the robust keypoint NLL."""
    q = chi2.ppf((np.arange(_FLOOR_NODES) + 0.5) / _FLOOR_NODES, 3)
    g = 0.5 * q + 3 * (math.log(s) + _LOG_SQRT_2PI)
    return float(np.mean(-np.logaddexp(_LOG_INLIER - g, _LOG_OUT_KP)))


def inlier_weight(resid: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """Posterior probability that a depth residual is an inlier of the outlier mixture (0 where NaN).

    Shapes: resid, sigma `[N, H, W]` m (or any one shape) -> the same shape, in [0, 1].
    """
    g = 0.5 * (np.nan_to_num(resid) / sigma) ** 2 + np.log(sigma) + _LOG_SQRT_2PI
    w = np.exp((_LOG_INLIER - g) - np.logaddexp(_LOG_INLIER - g, _LOG_OUT_DEPTH))
    return np.where(np.isfinite(resid), w, 0.0)


def fit_noise_levels(observed: Observed, pred_heights: np.ndarray, pred: Prediction, keypoints: np.ndarray,
                     spec: ModelSpec) -> tuple[float, float]:
    """Root-mean-square depth and keypoint residuals (m) of a model: the i.i.d. noise it implies.

    Shapes: pred_heights `[N, H, W]` m (true heights, before `spec`'s sensor layer), keypoints `[9]`
    vertex indices -> (depth rms, keypoint and track rms per coordinate), m; 1e-3 where there is
    nothing to measure, at least 1e-5.
    """
    meas = observed.heights
    pred_s = sensor_heights(pred_heights, pixel_world_xy(observed.cameras, meas.shape[-1]), spec)
    both = np.isfinite(meas) & np.isfinite(pred_s)
    depth = float(np.sqrt(np.mean((meas[both] - pred_s[both]) ** 2))) if both.any() else 1e-3
    d = [np.sum((observed.keypoints - pred.vertices[:, keypoints]) ** 2, axis=-1).ravel()]
    for m, p in zip(observed.tracks, pred.tracks):
        if len(m):
            d.append(np.sum((m - p) ** 2, axis=-1).ravel())
    d2 = np.concatenate(d)
    d2 = d2[np.isfinite(d2)]
    kp = float(np.sqrt(np.mean(d2) / 3)) if d2.size else 1e-3
    return max(depth, 1e-5), max(kp, 1e-5)
