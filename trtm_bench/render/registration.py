"""Sim-real registration of the top-view camera (paper Sec. III-A) and the template-unit conversion.

The paper centres every cloth in its image and scales the image once so that the template's
longest canonical edge spans 2/3 of the image side (the flat 0.30 m square spans 480 px of 720,
368 px of 552). This module turns that protocol into a camera per sample, and is the one place
where template units (the TRTM release's mesh unit: half the longest edge, 0.15 m for the
template square) are converted to metres and back.

What the authors' simulated release bears out (``template_square/simu/test``, 60 samples,
552 x 552 PNG against the 441-vertex meshes, measured with this package's rasteriser):

- **What is centred: the silhouette.** The area centroid of the rendered top-view footprint sits
  at the image centre: in template units its offset is (0.005, -0.006) on average with a spread
  of only 0.0015 (0.28 px, i.e. integer-pixel quantisation). Neither the xy bounding box centre
  (spread 0.07, up to 0.19 units = 35 px off) nor the vertex mean (spread 0.065, up to 0.16) is.
- **The crop is whole pixels, floored.** For all 60 samples the mean pixel index of the
  silhouette lies in [W/2, W/2 + 1) on both axes, spread uniformly over that cell: the authors
  floor the centroid's pixel index. ``register(..., snap=True)`` reproduces this.
- **Scale 2:3 on the table plane**, pixel (row, col) = (276 - 184 y, 276 + 184 x) for table-level
  points at 552 px (the README's 360 -/+ 240 at 720): free, flat cloth borders agree with the
  rendered mesh border to within half a pixel.
- **The camera is a pinhole, not orthographic.** Raised cloth appears pushed radially outwards:
  block matching (24 px blocks) finds local shifts of 3 px at 0.05-0.1 units height growing to
  5 px above 0.3 units, with mean cosine 0.73 to the outward radial direction. Rendering the
  release meshes orthographically in their stored frame gives worst/mean silhouette IoU
  0.960/0.976 and depth MAD 4.0/2.0 pixel values; a pinhole at height D over the image centre
  gives 0.976/0.989 and 1.8/0.73 at D = 5 template units (0.75 m for the 0.30 m square, i.e.
  2.5 longest edges). Registered with `register` (snap on) it is 0.980/0.991 and 1.5/0.66;
  centring the centroid exactly instead (snap off) drops to 0.964/0.982 and 1.9/1.0.
  The fit is a flat ridge in (D, px per unit at the table): D = 4.8-5.5 units with 183.6-184
  px/unit are within 0.02 MAD of each other, so D = 5 units is kept with the paper's exact 2:3.
  A principal point moved off the image centre by 0.05 units (9 px) in any direction does not
  help, so the camera sits over the image centre (the cloth is translated under a fixed camera).

Conventions follow `raster.TopView`: continuous pixel coordinates (row, col) where pixel (r, c)
spans [r, r + 1) x [c, c + 1); image rows grow as world y falls, columns grow with x, z is up
(nearer the camera) and the table is the plane z = 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from trtm_bench.cloth.templates import ClothTemplate
from trtm_bench.render.raster import TopView, height_map

# The paper's l_cloth : l_image.
CLOTH_TO_IMAGE = 2.0 / 3.0
# Camera height over the table in longest canonical edges (5 template units; 0.75 m for the
# 0.30 m square), fitted to the authors' simulated depth PNGs (module docstring).
AUTHORS_CAMERA_HEIGHT_EDGES = 2.5
# Image sizes the authors use: real images and their loader (720), simulated PNGs (552), network (224).
IMAGE_SIZES = (720, 552, 224)

_CENTRINGS = ("silhouette", "bbox", "vertices")
# The silhouette centroid is rendered in chunks of this many samples to bound memory.
_CHUNK = 16


def template_unit_m(template: ClothTemplate | float) -> float:
    """Return one template unit in metres: half the template's longest canonical edge.

    Args:
        template: the cloth template, or its longest edge in metres.
    """
    edge = template.longest_edge if isinstance(template, ClothTemplate) else float(template)
    if not edge > 0:
        raise ValueError(f"longest edge must be > 0 m, got {edge}")
    return edge / 2.0


def template_units_to_metres(values: np.ndarray, template: ClothTemplate | float) -> np.ndarray:
    """Return `values` given in template units (the release's mesh unit) in metres.

    Shapes: any -> same (every coordinate, z included, is scaled; no translation).
    """
    return np.asarray(values, dtype=np.float64) * template_unit_m(template)


def metres_to_template_units(values: np.ndarray, template: ClothTemplate | float) -> np.ndarray:
    """Return `values` given in metres in template units (half the longest edge = 1).

    Shapes: any -> same.
    """
    return np.asarray(values, dtype=np.float64) / template_unit_m(template)


@dataclass(frozen=True, eq=False)  # eq on array fields would be ambiguous
class Registration:
    """The registered top-view camera of one sample or of a batch.

    Args:
        centre: world xy (m) under the image centre, one row per sample: `[B, 2]` or `[2]`.
        pixel: pixel side on the table plane z = 0, m.
        image_px: image side, px (square images).
        camera_height: pinhole height above the table, m; `math.inf` for an orthographic camera.
    """

    centre: np.ndarray
    pixel: float
    image_px: int
    camera_height: float = math.inf

    def __post_init__(self) -> None:
        centre = np.asarray(self.centre, dtype=np.float64)
        if centre.ndim not in (1, 2) or centre.shape[-1] != 2:
            raise ValueError(f"centre must be [2] or [B, 2], got shape {centre.shape}")
        if not self.pixel > 0:
            raise ValueError(f"pixel must be > 0 m, got {self.pixel}")
        if int(self.image_px) != self.image_px or self.image_px < 1:
            raise ValueError(f"image_px must be a positive integer, got {self.image_px}")
        if not self.camera_height > 0:
            raise ValueError(f"camera_height must be > 0 m (inf for orthographic), got {self.camera_height}")
        object.__setattr__(self, "centre", centre)
        object.__setattr__(self, "image_px", int(self.image_px))

    # --- batch handling --------------------------------------------------------------------------
    @property
    def batched(self) -> bool:
        return self.centre.ndim == 2

    def __len__(self) -> int:
        if not self.batched:
            raise TypeError("a single-sample Registration has no len()")
        return self.centre.shape[0]

    def __getitem__(self, i: int) -> Registration:
        """Return sample `i` of a batched registration."""
        if not self.batched:
            raise TypeError("a single-sample Registration cannot be indexed")
        return Registration(self.centre[i], self.pixel, self.image_px, self.camera_height)

    def _centre_like(self, points: np.ndarray) -> np.ndarray:
        # A batched centre [B, 2] applies to points [B, ..., k]: insert singleton axes between.
        if not self.batched:
            return self.centre
        if points.ndim < 2 or points.shape[0] != self.centre.shape[0]:
            raise ValueError(f"batched registration of {self.centre.shape[0]} samples needs points "
                             f"[B, ..., k] with B = {self.centre.shape[0]}, got shape {points.shape}")
        return self.centre.reshape((self.centre.shape[0],) + (1,) * (points.ndim - 2) + (2,))

    # --- geometry ------------------------------------------------------------------------------
    @property
    def orthographic(self) -> bool:
        return math.isinf(self.camera_height)

    def magnification(self, z: np.ndarray | float) -> np.ndarray:
        """Return the image scale at height `z` relative to the table plane: D / (D - z) (1 if orthographic).

        Shapes: any -> same.
        """
        z = np.asarray(z, dtype=np.float64)
        if self.orthographic:
            return np.ones_like(z)
        if np.any(z >= self.camera_height):
            raise ValueError(f"points at or above the camera (z >= {self.camera_height} m) cannot be imaged")
        return self.camera_height / (self.camera_height - z)

    def world_to_pixel(self, points_w: np.ndarray) -> np.ndarray:
        """Return continuous pixel coordinates (row, col) of world points (floor gives the pixel).

        Shapes: points_w `[..., 3]` (or `[..., 2]` for table-level points) -> `[..., 2]`;
        for a batched registration points_w is `[B, ..., k]`.
        """
        points_w = np.asarray(points_w, dtype=np.float64)
        z = points_w[..., 2] if points_w.shape[-1] == 3 else np.zeros(points_w.shape[:-1])
        mag = self.magnification(z)
        rel = (points_w[..., :2] - self._centre_like(points_w)) * mag[..., None] / self.pixel
        half = self.image_px / 2.0
        return np.stack([half - rel[..., 1], half + rel[..., 0]], axis=-1)

    def pixel_to_world(self, rowcol: np.ndarray, z: np.ndarray | float = 0.0) -> np.ndarray:
        """Return the world point at height `z` seen at continuous pixel coordinates (row, col).

        Shapes: rowcol `[..., 2]`, z broadcastable to `[...]` -> `[..., 3]`;
        for a batched registration rowcol is `[B, ..., 2]`.
        """
        rowcol = np.asarray(rowcol, dtype=np.float64)
        z = np.broadcast_to(np.asarray(z, dtype=np.float64), rowcol.shape[:-1])
        mag = self.magnification(z)
        half = self.image_px / 2.0
        dx = (rowcol[..., 1] - half) * self.pixel / mag
        dy = (half - rowcol[..., 0]) * self.pixel / mag
        xy = np.stack([dx, dy], axis=-1) + self._centre_like(rowcol)
        return np.concatenate([xy, z[..., None]], axis=-1)

    def to_frame(self, vertices_w: np.ndarray) -> np.ndarray:
        """Return vertices relative to the image centre (the release meshes' frame, still in metres).

        Shapes: `[B, V, 3]` (batched) or `[V, 3]` -> same.
        """
        out = np.array(vertices_w, dtype=np.float64)
        out[..., :2] -= self._centre_like(out)
        return out

    def from_frame(self, vertices_f: np.ndarray) -> np.ndarray:
        """Return world vertices from vertices relative to the image centre (inverse of `to_frame`).

        Shapes: `[B, V, 3]` (batched) or `[V, 3]` -> same.
        """
        out = np.array(vertices_f, dtype=np.float64)
        out[..., :2] += self._centre_like(out)
        return out

    # --- the bridge to the orthographic rasteriser ----------------------------------------------
    def raster_camera(self) -> TopView:
        """Return the orthographic `TopView` that images `to_raster` vertices like this camera."""
        return TopView(self.image_px, self.image_px, self.pixel, 0.0, 0.0)

    def to_raster(self, vertices_w: np.ndarray) -> np.ndarray:
        """Return vertices warped so that `height_map(.., raster_camera())` renders this camera.

        A pinhole maps straight lines to straight lines, so projecting each vertex
        (x, y scaled by D / (D - z) about the centre) keeps triangles triangles; the third
        coordinate becomes 1 / (D - z), which grows with height (the z-buffer keeps the nearest
        surface) and is linear across the image (perspective-correct interpolation).
        Undo it on the rendered map with `heights_from_raster`.

        Shapes: `[B, V, 3]` (batched) or `[V, 3]` / `[B, V, 3]` (single) -> same.
        """
        out = self.to_frame(vertices_w)
        if self.orthographic:
            return out
        mag = self.magnification(out[..., 2])
        out[..., :2] *= mag[..., None]
        out[..., 2] = 1.0 / (self.camera_height - out[..., 2])
        return out

    def heights_from_raster(self, raster_values: np.ndarray) -> np.ndarray:
        """Return heights (m) from a `height_map` of `to_raster` vertices; -inf stays -inf.

        Shapes: any -> same.
        """
        if self.orthographic:
            return raster_values
        covered = np.isfinite(raster_values)
        safe = np.where(covered, raster_values, 1.0)
        return np.where(covered, self.camera_height - 1.0 / safe, -np.inf)


def registered_view(template: ClothTemplate, image_px: int,
                    camera_height_edges: float | None = AUTHORS_CAMERA_HEIGHT_EDGES) -> Registration:
    """The registered camera of an image of `template` (Sec. III-A): image-centred, the longest
    canonical edge 2/3 of the image side, a pinhole `camera_height_edges` longest edges above the
    table (None: orthographic). The frame every model prediction and measured image shares."""
    pixel = template.longest_edge / (CLOTH_TO_IMAGE * image_px)
    height = math.inf if camera_height_edges is None else camera_height_edges * template.longest_edge
    return Registration(np.zeros(2), pixel, int(image_px), height)


def _silhouette_moments(vertices_f: np.ndarray, faces: np.ndarray, reg: Registration,
                        canvas_px: int) -> tuple[np.ndarray, np.ndarray]:
    """Return the mean (row, col) pixel index of each sample's footprint and its pixel count.

    Vertices are already relative to each sample's provisional centre.

    Shapes: vertices_f `[B, V, 3]` -> `[B, 2]`, `[B]`.
    """
    probe = Registration(np.zeros(2), reg.pixel, canvas_px, reg.camera_height)
    cam = probe.raster_camera()
    rows = np.arange(canvas_px, dtype=np.float64)
    mean_idx = np.zeros((vertices_f.shape[0], 2))
    count = np.zeros(vertices_f.shape[0])
    for start in range(0, vertices_f.shape[0], _CHUNK):
        block = vertices_f[start:start + _CHUNK]
        covered = np.isfinite(height_map(probe.to_raster(block), faces, cam))
        n = covered.sum(axis=(1, 2)).astype(np.float64)
        safe = np.maximum(n, 1.0)
        mean_idx[start:start + _CHUNK, 0] = (covered.sum(axis=2) * rows).sum(axis=1) / safe
        mean_idx[start:start + _CHUNK, 1] = (covered.sum(axis=1) * rows).sum(axis=1) / safe
        count[start:start + _CHUNK] = n
    return mean_idx, count


def register(vertices_w: np.ndarray, template: ClothTemplate, image_px: int = 720, *,
             centring: str = "silhouette", snap: bool = True,
             camera_height_edges: float | None = AUTHORS_CAMERA_HEIGHT_EDGES,
             cloth_to_image: float = CLOTH_TO_IMAGE, faces: np.ndarray | None = None,
             max_iterations: int = 5) -> Registration:
    """Return the registered top-view camera of each mesh, as the paper's Sec. III-A prescribes.

    Scale: the template's longest canonical edge spans `cloth_to_image` of the image side on the
    table plane (pixel = longest_edge / (2/3 * image_px): 0.625 mm at 720 px for the 0.30 m
    square). Centre: by default the area centroid of the rendered silhouette, which is what the
    authors' data bears out (module docstring); "bbox" (xy bounding box centre) and "vertices"
    (vertex mean) are there for comparison. With `snap`, centres are whole pixels of a grid
    aligned with the world origin and the silhouette's mean pixel index is floored to the image
    centre, so it lands in [W/2, W/2 + 1) like the authors' crops; without it the centroid is
    centred exactly.

    The silhouette depends on the camera position under a pinhole (parallax), so the centre is
    refined by re-rendering until it stops moving (twice for an orthographic camera).

    Args:
        vertices_w: meshes in metres, world frame, z up, table at z = 0.
        template: the cloth template (its longest edge sets the scale, its faces the silhouette).
        image_px: image side, px (the authors use 720, 552 and 224).
        centring: "silhouette", "bbox" or "vertices".
        snap: put centres on the world-aligned pixel grid, flooring as the authors do.
        camera_height_edges: pinhole height in longest edges (2.5, i.e. 0.75 m for the 0.30 m
            square, fits the authors' renders); None for an orthographic camera.
        cloth_to_image: l_cloth : l_image.
        faces: triangles to render for the silhouette; the template's by default.
        max_iterations: cap on silhouette refinements.

    Shapes: vertices_w `[B, V, 3]` -> Registration with centre `[B, 2]`; `[V, 3]` -> centre `[2]`.
    """
    vertices_w = np.asarray(vertices_w, dtype=np.float64)
    if vertices_w.ndim not in (2, 3) or vertices_w.shape[-1] != 3:
        raise ValueError(f"vertices_w must be [V, 3] or [B, V, 3], got shape {vertices_w.shape}")
    if centring not in _CENTRINGS:
        raise ValueError(f"unknown centring {centring!r}; expected one of {_CENTRINGS}")
    if not 0 < cloth_to_image <= 1:
        raise ValueError(f"cloth_to_image must be in (0, 1], got {cloth_to_image}")
    single = vertices_w.ndim == 2
    batch = vertices_w[None] if single else vertices_w
    if not np.all(np.isfinite(batch)):
        raise ValueError("vertices_w holds non-finite values")

    pixel = template.longest_edge / (cloth_to_image * image_px)
    height = math.inf if camera_height_edges is None else camera_height_edges * template.longest_edge
    faces = template.faces if faces is None else np.asarray(faces)

    if centring == "vertices":
        centre = batch[..., :2].mean(axis=1)
    else:
        centre = 0.5 * (batch[..., :2].min(axis=1) + batch[..., :2].max(axis=1))
    if snap:
        centre = np.round(centre / pixel) * pixel

    if centring == "silhouette":
        for _ in range(max_iterations):
            reg = Registration(centre, pixel, image_px, height)
            rel = reg.to_frame(batch)
            # The canvas must hold the whole footprint, wherever the provisional centre left it.
            reach = np.abs(rel[..., :2]).max() * float(reg.magnification(batch[..., 2].max())) / pixel
            canvas = max(image_px, 2 * int(math.ceil(reach)) + 4)
            mean_idx, count = _silhouette_moments(rel, faces, reg, canvas)
            # offset of the centroid from the canvas centre, px (+col = +x, +row = -y)
            offset = mean_idx + 0.5 - canvas / 2.0
            if snap:
                offset = np.floor(offset - 0.5)
            offset[count == 0] = 0.0
            step = np.stack([offset[:, 1], -offset[:, 0]], axis=1) * pixel
            centre = centre + step
            if snap and not np.any(offset):
                break
            if not snap and np.abs(offset).max() < 1e-3:
                break

    return Registration(centre[0] if single else centre, pixel, image_px, height)
