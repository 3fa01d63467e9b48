"""Metric top-view heights, silhouettes and the authors' 8-bit depth encoding.

Heights are metres above the table, rendered through a `Registration` (pinhole or orthographic)
with the z-buffer rasteriser; background pixels are -inf. The 8-bit images follow the TRTM
release: background 255, cloth darker the higher it is.

Which depth scale the data bears out
------------------------------------
The release README quotes two scales that disagree: "1 cm of height = 20 pixel values" and the
authors' renderer "200 - 250 z" (z in template units, 0.15 m for the template square, i.e.
16.7 values per cm). Rendering the 60 released meshes of ``template_square/simu/test`` with the
registered pinhole camera (`registration` module) and comparing with their 552 px PNGs, on
pixels inside both silhouettes:

- The PNGs hold only the values floor(5.1 k) for integers k (255/50 per level; 193 = level 38
  is the flat cloth, 255 = level 50 the background).
- The height at which the level steps from k + 1 to k is z = 0.78212 - 0.02004 k template units
  (26 level boundaries, each placed by least misclassification; rms deviation from the line
  0.0011 units = 0.16 mm). So one level is 0.0200 units = 3.0 mm and 5.1 values, i.e. **254.5
  values per template unit = 17.0 per cm**, with pixel = floor(5.1 floor(50 (0.80 - z))).
  A least-squares line through all pixels gives 201.0 - 252.4 z (rms 3.2, the quantisation).
- Mean absolute difference to the PNGs, mean (worst) over samples: this encoding 0.73 (1.76),
  exact on 90 % of pixels; continuous 200 - 250 z 1.58 (2.51); 20 per cm at its best offset
  (204.5 - 300 z) 4.87 (8.75). The README's 20 per cm does not hold for these images; the
  authors' formula does up to its rounded constants and the quantisation.
- Zero and thickness: the encoding refers to the mesh's own surface. Regions where the top
  layer faces down (a folded-over flap, whose upper side would be the shell's other face) fit
  the same offset as face-up regions to 0.001 units (0.15 mm), so no half-thickness (5 mm cloth:
  0.0167 units) is added on either side; the flat cloth's mesh lies 4-5 mm above the table and
  reads 193. In metres: 1700 values per m, 204 at the table plane (z = 0), 3 mm steps.

"authors_simu" (the default) is that encoding; "authors_formula" is the README's continuous
200 - 250 z; "readme_20_per_cm" is 20 values per cm from the same table value. The scales are
metric (the paper's "constant scale"), so a larger cloth is not made darker.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from trtm_bench.render.raster import height_map
from trtm_bench.render.registration import Registration

BACKGROUND = 255


@dataclass(frozen=True)
class DepthEncoding:
    """A height -> 8-bit pixel value map: value = table_value - values_per_m * height, optionally stepped.

    With `step_m`, heights are quantised the authors' way: level k = floor((table_value -
    values_per_m * z) / s) with s = values_per_m * step_m values per level, pixel = floor(k s).

    Args:
        name: registry name.
        values_per_m: pixel values per metre of height (darker = higher).
        table_value: pixel value of the table plane z = 0 (before stepping).
        step_m: height quantisation step, m; None for a continuous encoding.
        background: value of pixels no cloth covers.
    """

    name: str
    values_per_m: float
    table_value: float
    step_m: float | None = None
    background: float = float(BACKGROUND)

    def __post_init__(self) -> None:
        if not self.values_per_m > 0:
            raise ValueError(f"encoding {self.name}: values_per_m must be > 0, got {self.values_per_m}")
        if self.step_m is not None and not self.step_m > 0:
            raise ValueError(f"encoding {self.name}: step_m must be > 0 or None, got {self.step_m}")

    @property
    def level(self) -> float | None:
        """Pixel values per quantisation level (5.1 for the authors' PNGs), None if continuous."""
        return None if self.step_m is None else self.values_per_m * self.step_m

    def encode(self, heights_m: np.ndarray, as_uint8: bool = True) -> np.ndarray:
        """Return pixel values of a height map (-inf/nan = background).

        Cloth values are clipped to [0, background - 1] so a cloth pixel never reads as
        background; `as_uint8=False` keeps a continuous encoding's fractions (float64).

        Shapes: `[..., H, W]` -> same.
        """
        heights_m = np.asarray(heights_m, dtype=np.float64)
        covered = np.isfinite(heights_m)
        raw = self.table_value - self.values_per_m * np.where(covered, heights_m, 0.0)
        if self.level is not None:
            # the small epsilon keeps exact multiples (5.1 * 40 = 204) from flooring one below
            raw = np.floor(np.floor(raw / self.level) * self.level + 1e-6)
        values = np.where(covered, np.clip(raw, 0.0, self.background - 1.0), self.background)
        if as_uint8:
            return np.round(values).astype(np.uint8)
        return values

    def decode(self, values: np.ndarray) -> np.ndarray:
        """Return heights (m) of pixel values, the middle of each quantisation level; nan on background.

        Shapes: `[..., H, W]` -> same (float64).
        """
        values = np.asarray(values, dtype=np.float64)
        background = values >= self.background - 0.5
        if self.level is not None:
            # a stored value floor(k s) comes from level k, which spans raw values [k s, (k + 1) s)
            values = (np.round(values / self.level) + 0.5) * self.level
        heights = (self.table_value - values) / self.values_per_m
        return np.where(background, np.nan, heights)


# One template unit of the 0.30 m template square, m: the authors' renders are in these units.
_AUTHORS_UNIT_M = 0.15

ENCODINGS: dict[str, DepthEncoding] = {
    # what the released PNGs hold: floor(5.1 floor(50 (0.8 - z_units)))
    "authors_simu": DepthEncoding("authors_simu", values_per_m=255.0 / _AUTHORS_UNIT_M,
                                  table_value=0.8 * 255.0, step_m=0.02 * _AUTHORS_UNIT_M),
    # the README's statement of the authors' renderer: 200 - 250 z_units, continuous
    "authors_formula": DepthEncoding("authors_formula", values_per_m=250.0 / _AUTHORS_UNIT_M,
                                     table_value=200.0),
    # the README's "1 cm of height = 20 pixel values", anchored like authors_simu at the table
    "readme_20_per_cm": DepthEncoding("readme_20_per_cm", values_per_m=2000.0, table_value=0.8 * 255.0),
}
DEFAULT_ENCODING = "authors_simu"


def get_encoding(encoding: str | DepthEncoding = DEFAULT_ENCODING) -> DepthEncoding:
    """Return a registered encoding by name (an encoding passes through)."""
    if isinstance(encoding, DepthEncoding):
        return encoding
    try:
        return ENCODINGS[encoding]
    except KeyError:
        raise ValueError(f"unknown depth encoding {encoding!r}; expected one of {sorted(ENCODINGS)}") from None


def render_heights(vertices_w: np.ndarray, faces: np.ndarray, registration: Registration) -> np.ndarray:
    """Return the height (m above the table) of the visible surface under every pixel, -inf on background.

    Shapes: vertices_w `[B, V, 3]` (batched or single registration) or `[V, 3]` (single)
    -> `[B, H, W]` or `[H, W]` float64.
    """
    vertices_w = np.asarray(vertices_w, dtype=np.float64)
    warped = registration.to_raster(vertices_w)
    return registration.heights_from_raster(height_map(warped, faces, registration.raster_camera()))


def silhouette(heights_m: np.ndarray) -> np.ndarray:
    """Return the mask of pixels the cloth covers.

    Shapes: `[..., H, W]` -> same, bool.
    """
    return np.isfinite(heights_m)


def silhouette_from_image(image: np.ndarray, background: float = BACKGROUND) -> np.ndarray:
    """Return the mask of cloth pixels of an encoded depth image (anything but the background value).

    Shapes: `[..., H, W]` -> same, bool.
    """
    return np.asarray(image) != background


def depth_image(heights_m: np.ndarray, encoding: str | DepthEncoding = DEFAULT_ENCODING) -> np.ndarray:
    """Return the 8-bit depth image of a height map.

    Shapes: `[..., H, W]` -> same, uint8.
    """
    return get_encoding(encoding).encode(heights_m)


def render_depth(vertices_w: np.ndarray, faces: np.ndarray, registration: Registration,
                 encoding: str | DepthEncoding = DEFAULT_ENCODING) -> np.ndarray:
    """Return the 8-bit top-view depth image of meshes under their registered cameras.

    Shapes: vertices_w `[B, V, 3]` or `[V, 3]` -> `[B, H, W]` or `[H, W]` uint8.
    """
    return depth_image(render_heights(vertices_w, faces, registration), encoding)


def back_project(depth_u8: np.ndarray, registration: Registration,
                 encoding: str | DepthEncoding = DEFAULT_ENCODING) -> np.ndarray:
    """The cloth pixels of an 8-bit depth image as points: each pixel centre at its decoded height
    (clamped at the table), through `registration`'s camera.

    Shapes: depth_u8 `[S, S]` -> `[N, 3]` metres in the registration's frame.
    """
    heights = get_encoding(encoding).decode(depth_u8)
    rows, cols = np.nonzero(np.isfinite(heights))
    rowcol = np.stack([rows + 0.5, cols + 0.5], axis=-1)
    return registration.pixel_to_world(rowcol, np.maximum(heights[rows, cols], 0.0))
