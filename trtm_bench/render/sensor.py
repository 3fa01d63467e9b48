"""Depth-sensor noise models for encoded top-view images, chosen by name.

Every model perturbs cloth pixels only (the background stays exactly 255, as in the release)
and works in pixel values of the 8-bit encoding, the unit the authors' augmentation uses.
Randomness comes from the numpy Generator passed in: the same seed gives the same bytes.

- "gaussian": the paper's (Sec. III-A): i.i.d. Gaussian noise on cloth pixels.
- "two_scale": the authors' training augmentation (their released code): two Gaussian fields,
  mean -2 / sigma 3 drawn on a 1/2-resolution grid and mean -2 / sigma 9 on a 1/36-resolution
  grid, each bilinearly upsampled to the image and added.
- "depth_dependent": Kinect-like axial noise whose sigma grows with the distance d from the
  camera, sigma(d) = a + b (d - d0)^2 (metres; Nguyen, Izadi & Lovell 2012 fit a = 1.2 mm,
  b = 1.9 mm/m^2, d0 = 0.4 m for the Kinect v1; d0 = 0 gives the plain a + b d^2 form).
  Distances come from decoding the image, so the model needs the encoding and camera height.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from trtm_bench.render.depth import BACKGROUND, DEFAULT_ENCODING, DepthEncoding, get_encoding
from trtm_bench.render.registration import AUTHORS_CAMERA_HEIGHT_EDGES


def _resize_bilinear(grid: np.ndarray, height: int, width: int) -> np.ndarray:
    """Return `grid` resized bilinearly with pixel-centre alignment (edges clamp).

    Output pixel i samples the source at (i + 0.5) * h / H - 0.5, the convention of common
    image resizers, so a coarse cell's value sits at its centre.

    Shapes: `[..., h, w]` -> `[..., height, width]`.
    """
    h, w = grid.shape[-2:]

    def axis(n_in: int, n_out: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        src = np.clip((np.arange(n_out) + 0.5) * n_in / n_out - 0.5, 0.0, n_in - 1)
        lo = np.floor(src).astype(np.int64)
        hi = np.minimum(lo + 1, n_in - 1)
        return lo, hi, src - lo

    r0, r1, fr = axis(h, height)
    c0, c1, fc = axis(w, width)
    top = grid[..., r0, :] * (1 - fr)[:, None] + grid[..., r1, :] * fr[:, None]
    return top[..., c0] * (1 - fc) + top[..., c1] * fc


class SensorNoise(ABC):
    """A noise model on encoded depth images; subclasses register themselves by `name`."""

    name: ClassVar[str]
    background: ClassVar[float] = float(BACKGROUND)

    @abstractmethod
    def sample(self, image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Return the additive noise for every pixel of `image` (pixel values).

        Shapes: `[..., H, W]` -> same, float64.
        """

    def apply(self, image: np.ndarray, rng: np.random.Generator, mask: np.ndarray | None = None) -> np.ndarray:
        """Return `image` with noise added on cloth pixels, clipped to [0, 254] there.

        The clip keeps noisy cloth from reading as background; background pixels are returned
        unchanged.

        Args:
            image: encoded depth image(s), pixel values (uint8 or float).
            rng: the source of randomness.
            mask: cloth pixels; by default every pixel that is not the background value.

        Shapes: image `[..., H, W]`, mask same -> `[..., H, W]` float64.
        """
        image = np.asarray(image, dtype=np.float64)
        if image.ndim < 2:
            raise ValueError(f"image must be [..., H, W], got shape {image.shape}")
        cloth = image != self.background if mask is None else np.asarray(mask, dtype=bool)
        if cloth.shape != image.shape:
            raise ValueError(f"mask shape {cloth.shape} does not match image shape {image.shape}")
        noisy = np.clip(image + self.sample(image, rng), 0.0, self.background - 1.0)
        return np.where(cloth, noisy, image)


@dataclass(frozen=True)
class GaussianNoise(SensorNoise):
    """I.i.d. Gaussian noise on cloth pixels (the paper's camera-noise model).

    Args:
        sigma: standard deviation, pixel values (3 = the authors' fine field; 1.7 values = 1 mm).
        mean: offset, pixel values.
    """

    name: ClassVar[str] = "gaussian"
    sigma: float = 3.0
    mean: float = 0.0

    def __post_init__(self) -> None:
        if self.sigma < 0:
            raise ValueError(f"gaussian noise: sigma must be >= 0, got {self.sigma}")

    def sample(self, image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        return rng.normal(self.mean, self.sigma, size=np.shape(image))


@dataclass(frozen=True)
class TwoScaleNoise(SensorNoise):
    """Two smooth Gaussian fields, a fine and a coarse one, as in the authors' training augmentation.

    Each field is drawn i.i.d. on a grid of round(H / factor) x round(W / factor) cells (at least
    1) and bilinearly upsampled to the image; a 720 px image gets 360 x 360 and 20 x 20 grids.

    Args:
        fine_mean, fine_sigma, fine_factor: the fine field (pixel values; grid at 1 / factor).
        coarse_mean, coarse_sigma, coarse_factor: the coarse field.
    """

    name: ClassVar[str] = "two_scale"
    fine_mean: float = -2.0
    fine_sigma: float = 3.0
    fine_factor: float = 2.0
    coarse_mean: float = -2.0
    coarse_sigma: float = 9.0
    coarse_factor: float = 36.0

    def __post_init__(self) -> None:
        if self.fine_sigma < 0 or self.coarse_sigma < 0:
            raise ValueError("two_scale noise: sigmas must be >= 0")
        if self.fine_factor < 1 or self.coarse_factor < 1:
            raise ValueError("two_scale noise: factors must be >= 1 (grids no finer than the image)")

    def _field(self, shape: tuple[int, ...], mean: float, sigma: float, factor: float,
               rng: np.random.Generator) -> np.ndarray:
        height, width = shape[-2:]
        h = max(1, int(round(height / factor)))
        w = max(1, int(round(width / factor)))
        grid = rng.normal(mean, sigma, size=shape[:-2] + (h, w))
        return _resize_bilinear(grid, height, width)

    def sample(self, image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        shape = np.shape(image)
        fine = self._field(shape, self.fine_mean, self.fine_sigma, self.fine_factor, rng)
        coarse = self._field(shape, self.coarse_mean, self.coarse_sigma, self.coarse_factor, rng)
        return fine + coarse


@dataclass(frozen=True)
class DepthDependentNoise(SensorNoise):
    """Gaussian noise whose sigma grows with the distance from the camera (a Kinect-like model).

    sigma_m(d) = a_m + b_per_m2 * (d - d0_m)^2 with d = camera_height_m - height, the height decoded
    from the pixel value; sigma is converted to pixel values with the encoding's scale.

    Args:
        a_m: sigma at d = d0, m (Kinect v1: 1.2 mm).
        b_per_m2: growth, m per m^2 (Kinect v1: 0.0019).
        d0_m: distance of least noise, m (Kinect v1: 0.4; 0 for sigma = a + b d^2).
        camera_height_m: camera above the table, m (0.75 = the registration's pinhole for the
            0.30 m template, 2.5 longest edges).
        encoding: the encoding of the images (name or `DepthEncoding`).
    """

    name: ClassVar[str] = "depth_dependent"
    a_m: float = 0.0012
    b_per_m2: float = 0.0019
    d0_m: float = 0.4
    camera_height_m: float = AUTHORS_CAMERA_HEIGHT_EDGES * 0.30
    encoding: str | DepthEncoding = DEFAULT_ENCODING

    def __post_init__(self) -> None:
        if self.a_m < 0 or self.b_per_m2 < 0:
            raise ValueError("depth_dependent noise: a_m and b_per_m2 must be >= 0")
        if not self.camera_height_m > 0:
            raise ValueError(f"depth_dependent noise: camera_height_m must be > 0, got {self.camera_height_m}")
        get_encoding(self.encoding)  # fail early on an unknown name

    def sigma_px(self, image: np.ndarray) -> np.ndarray:
        """Return the noise sigma of every pixel, pixel values (nan on background).

        Shapes: `[..., H, W]` -> same.
        """
        enc = get_encoding(self.encoding)
        distance = self.camera_height_m - enc.decode(image)
        return (self.a_m + self.b_per_m2 * (distance - self.d0_m) ** 2) * enc.values_per_m

    def sample(self, image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        sigma = np.nan_to_num(self.sigma_px(image), nan=0.0)
        return rng.standard_normal(size=np.shape(image)) * sigma


@dataclass(frozen=True)
class Calibration:
    """A depth sensor's systematic error, in metres: it reports the height h of a point at table
    position (x, y) (from the image centre, x right, y up the image) as
    (1 + scale) h + offset_m + tilt_x x + tilt_y y. The default is a perfect sensor.
    """

    scale: float = 0.0
    offset_m: float = 0.0
    tilt_x: float = 0.0
    tilt_y: float = 0.0

    @property
    def identity(self) -> bool:
        return self == Calibration()

    def apply(self, heights: np.ndarray, xy: np.ndarray) -> np.ndarray:
        """Reported heights of true `heights` (-inf, the background, stays -inf).

        Shapes: heights `[N, H, W]`, xy `[N, H, W, 2]` or broadcastable -> `[N, H, W]`.
        """
        ramp = self.tilt_x * xy[..., 0] + self.tilt_y * xy[..., 1]
        return np.where(np.isfinite(heights), (1.0 + self.scale) * heights + self.offset_m + ramp, -np.inf)


def pixel_xy(pixel_m: np.ndarray | float, image_px: int) -> np.ndarray:
    """Table-plane x, y of every pixel centre from the image centre (x right, y up), m.

    Shapes: pixel_m `[N]` (or a scalar) -> `[N, H, W, 2]` (`[H, W, 2]` for a scalar).
    """
    rows, cols = np.meshgrid(np.arange(image_px) + 0.5, np.arange(image_px) + 0.5, indexing="ij")
    half = image_px / 2.0
    unit = np.stack([cols - half, half - rows], axis=-1)
    pix = np.asarray(pixel_m, dtype=np.float64)
    return unit * pix[..., None, None, None] if pix.ndim else unit * float(pix)


SENSORS: dict[str, type[SensorNoise]] = {
    cls.name: cls for cls in (GaussianNoise, TwoScaleNoise, DepthDependentNoise)
}


def make_sensor(name: str, **params: object) -> SensorNoise:
    """Return the noise model registered under `name`, built with `params`."""
    try:
        cls = SENSORS[name]
    except KeyError:
        raise ValueError(f"unknown sensor noise {name!r}; expected one of {sorted(SENSORS)}") from None
    return cls(**params)
