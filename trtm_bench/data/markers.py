"""Keypoint label proposals from the coloured markers sewn or drawn on the real cloths.

The release's real cloths carry coloured patches at their 9 keypoints (`real_color.png`): the
four corners in green, the centre in yellow (olive on the template square), and the two pairs of
edge midpoints in orange and pink. Which pair is which differs by cloth (`SCHEMES`).

Detection (OpenCV): on the cloth's pixels (the depth image's non-background), a pixel is a marker
pixel when its saturation (`cv2.cvtColor` to HSV) exceeds the cloth's median saturation by
`saturation_margin` and its chroma (max - min channel) is at least `min_chroma`; it belongs to the
hue band it falls in. Each band's mask is closed twice and opened once with a 3 x 3 square
(speckle of the printed pattern goes); a 4-connected component
(`cv2.connectedComponentsWithStats`) is a marker blob when it is large enough (`min_area_px`),
compact (`max_elongation`), wide enough (`min_width_px`) and saturated enough on average
(`blob_saturation_margin`, a hysteresis: faint rims join a patch, faint patches alone do not
count). Blobs closer than `merge_px` are one marker (the largest stays), and per colour the
largest ones up to its number of keypoints are kept. A blob's keypoint is its area centroid.
Sizes are given at 720 px and scale with the image. The colour image is RGB (`data.images.read_rgb`
turns OpenCV's blue-green-red order around when it reads the file).

What it finds in the release (10 photos per cloth): 61 / 68 / 64 / 84 markers on the template
square / larger square / rectangle / shirt, all 9 on each flat photo. Checked by eye on the
template square, about 6 visible markers are missed (pale or half-hidden patches) and no blob is
a false marker; on the striped larger square some stripe fragments still pass. The smaller
square has no scheme (see `SCHEMES`).

Naming: a square's corners look alike, so the blobs of each colour are assigned to that colour's
keypoints by the assignment whose keypoints best fit the flat template under a rigid motion of
the image plane (rotation + translation, no mirror, the registered scale): the flat-most reading.
It is a proposal for a person to check and correct in their labelling tool (COCO JSON, as
`propose_labels` writes it), then import like any other labels.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import cv2
import numpy as np

from trtm_bench.cloth.templates import KEYPOINT_NAMES, get_template
from trtm_bench.data.labels import N_KEYPOINTS, RawLabel, read_depth, write_coco
from trtm_bench.render.depth import BACKGROUND

# Hue bands (degrees) of the marker colours; [start, end), start > end wraps through 0.
BANDS: dict[str, tuple[float, float]] = {
    "orange": (0.0, 40.0),
    "yellow": (40.0, 74.0),
    "green": (74.0, 175.0),
    "pink": (290.0, 360.0),
}


@dataclass(frozen=True)
class MarkerScheme:
    """Which marker colour sits on which keypoints of a cloth.

    Args:
        colours: band name -> keypoint names of that colour.
        saturation_margin: a marker pixel's saturation exceeds the cloth's median by this much.
        blob_saturation_margin: a blob's mean saturation exceeds the cloth's median by this much
            (hysteresis: faint rims join a patch, faint patches alone do not count).
        min_width_px: least width of a blob across its minor axis (sqrt(12 x its smaller second
            moment), px at 720): fragments of printed stripes are thinner.
        min_chroma: least max - min channel (0-1) of a marker pixel.
        min_area_px: least blob area at a 720 px image (scaled by (side / 720)^2).
        max_elongation: largest ratio of a blob's principal axes (its second moments).
        merge_px: blobs closer than this (px at 720) are one marker; the largest stays.
    """

    colours: dict[str, tuple[str, ...]]
    saturation_margin: float = 0.12
    blob_saturation_margin: float = 0.1
    min_width_px: float = 4.0
    min_chroma: float = 0.12
    min_area_px: float = 40.0
    max_elongation: float = 6.0
    merge_px: float = 36.0


_CORNERS = ("corner_bl", "corner_br", "corner_tl", "corner_tr")
_VERTICAL = ("mid_bottom", "mid_top")   # midpoints of the bottom and top edges
_HORIZONTAL = ("mid_left", "mid_right")

# Read off the flat configuration (image 000000) of each cloth in the release. The smaller square
# has none: its pale markers on a pink cloth wash out under the exposure of most of its photos
# (hue and saturation of its markers overlap its shading), so a person labels it.
SCHEMES: dict[str, MarkerScheme] = {
    "template_square": MarkerScheme({"green": _CORNERS, "yellow": ("centre",), "orange": _VERTICAL,
                                     "pink": _HORIZONTAL}),
    # its printed stripes (dark red-brown on white) break into short reddish fragments: the
    # markers are vivid and large, so ask more of a blob
    "larger_square": MarkerScheme({"green": _CORNERS, "yellow": ("centre",), "orange": _VERTICAL,
                                   "pink": _HORIZONTAL}, blob_saturation_margin=0.18, min_width_px=7.0),
    "rectangle": MarkerScheme({"green": _CORNERS, "yellow": ("centre",), "pink": _VERTICAL,
                               "orange": _HORIZONTAL}),
    # the shirt's template runs hem (y = -1) to neck (y = +1): its orange patches sit mid-hem and
    # mid-neckline (the photos show the neck to the right), the pink ones mid-side
    "shirt": MarkerScheme({"green": _CORNERS, "yellow": ("centre",), "orange": _VERTICAL,
                           "pink": _HORIZONTAL}),
}


# OpenCV's float HSV is a float32 computation: an 8-bit colour whose exact hue lies on a band's edge
# (40 degrees: (g - b) / chroma = 2/3) can come back up to about 1e-4 degrees below it. The exact hue
# of an 8-bit colour off an edge of `BANDS` is more than 0.007 degrees from it (74 = 60 (2 - 23/30)
# is the tightest), so a hue this close below an edge is taken as on it: each pixel falls in the band
# of its exact hue.
HUE_EDGE_TOLERANCE_DEG = 1e-3


def rgb_to_hsv(rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Return hue (degrees, [0, 360)), saturation, value and chroma (0-1) of an RGB image.

    Hue and saturation come from `cv2.cvtColor` (`COLOR_RGB2HSV`) in float32 on the pixel values
    0-255 (8-bit HSV would round hue to 2 degrees; at 0-255 the small constant OpenCV adds to its
    divisors is negligible); value and chroma (max - min channel) are exact from the 8-bit values.

    Shapes: `[H, W, 3]` uint8 RGB -> four `[H, W]` float32.
    """
    rgb = np.ascontiguousarray(rgb, dtype=np.uint8)
    hsv = cv2.cvtColor(rgb.astype(np.float32), cv2.COLOR_RGB2HSV)
    hue = np.where(hsv[..., 0] >= 360.0, hsv[..., 0] - 360.0, hsv[..., 0])  # a rounding below 0 wraps to 360
    top, bottom = rgb.max(axis=-1), rgb.min(axis=-1)
    scale = np.float32(1.0 / 255.0)
    return hue, hsv[..., 1], top.astype(np.float32) * scale, (top - bottom).astype(np.float32) * scale


def _in_band(hue: np.ndarray, band: tuple[float, float]) -> np.ndarray:
    start, end = band[0] - HUE_EDGE_TOLERANCE_DEG, band[1] - HUE_EDGE_TOLERANCE_DEG
    return (hue >= start) & (hue < end) if start < end else (hue >= start) | (hue < end)


@dataclass
class Marker:
    """One detected marker blob: colour band, centroid (x = col, y = row) px, area px."""

    colour: str
    x: float
    y: float
    area: int


def detect_markers(color: np.ndarray, cloth_mask: np.ndarray, scheme: MarkerScheme) -> list[Marker]:
    """Return the marker blobs of a colour image, at most as many per colour as it has keypoints.

    Shapes: color `[H, W, 3]` uint8, cloth_mask `[H, W]` bool.
    """
    color = np.asarray(color)
    cloth_mask = np.asarray(cloth_mask, dtype=bool)
    if color.ndim != 3 or color.shape[2] != 3 or color.shape[:2] != cloth_mask.shape:
        raise ValueError(f"color must be [H, W, 3] matching cloth_mask {cloth_mask.shape}, got {color.shape}")
    if not cloth_mask.any():
        return []
    side_px = color.shape[0]
    # work on the cloth's bounding box (plus a margin for the morphology): same result, less work
    rows_any, cols_any = np.nonzero(cloth_mask)
    pad = 4
    r0, c0 = max(rows_any.min() - pad, 0), max(cols_any.min() - pad, 0)
    r1, c1 = rows_any.max() + pad + 1, cols_any.max() + pad + 1
    color, cloth_mask = color[r0:r1, c0:c1], cloth_mask[r0:r1, c0:c1]
    hue, sat, _, chroma = rgb_to_hsv(color)
    base_sat = float(np.median(sat[cloth_mask]))
    candidate = cloth_mask & (sat >= base_sat + scheme.saturation_margin) & (chroma >= scheme.min_chroma)
    side = side_px / 720.0
    min_area = max(4.0, scheme.min_area_px * side ** 2)
    kernel = np.ones((3, 3), dtype=np.uint8)
    blobs: list[Marker] = []
    for colour in scheme.colours:
        mask = (candidate & _in_band(hue, BANDS[colour])).astype(np.uint8)
        if not mask.any():
            continue
        mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, kernel, iterations=2)
        mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, kernel)
        n, labelled, stats, centroids = cv2.connectedComponentsWithStats(mask, connectivity=4)
        if n <= 1:
            continue
        area = stats[:, cv2.CC_STAT_AREA].astype(np.float64)
        blob_sat = np.bincount(labelled.ravel(), sat.ravel().astype(np.float64), n) / np.maximum(area, 1)
        for i in range(1, n):
            if area[i] < min_area or blob_sat[i] < base_sat + scheme.blob_saturation_margin:
                continue
            x0, y0 = stats[i, cv2.CC_STAT_LEFT], stats[i, cv2.CC_STAT_TOP]
            w, h = stats[i, cv2.CC_STAT_WIDTH], stats[i, cv2.CC_STAT_HEIGHT]
            m = cv2.moments((labelled[y0:y0 + h, x0:x0 + w] == i).astype(np.uint8), binaryImage=True)
            # second moments: a marker patch is compact, a printed stripe or a fold's rim is long and thin;
            # a pixel's own extent adds 1/12 px^2 along each axis
            vxx, vyy, vxy = m["mu20"] / m["m00"], m["mu02"] / m["m00"], m["mu11"] / m["m00"]
            half_trace, det = (vxx + vyy) / 2.0, vxx * vyy - vxy ** 2
            root = np.sqrt(max(half_trace ** 2 - det, 0.0))
            minor, major = half_trace - root + 1.0 / 12.0, half_trace + root + 1.0 / 12.0
            if np.sqrt(major / minor) <= scheme.max_elongation and np.sqrt(12.0 * minor) >= scheme.min_width_px * side:
                # pixel (r, c) spans [r, r + 1): its centre is r + 0.5
                cx, cy = centroids[i]
                blobs.append(Marker(colour, float(cx) + c0 + 0.5, float(cy) + r0 + 0.5, int(area[i])))
    # one marker per place: a smaller blob near a larger one (a patch split by a crease, or its
    # rim falling into a neighbouring hue band) is part of it
    blobs.sort(key=lambda m: -m.area)
    found: list[Marker] = []
    for blob in blobs:
        if any(np.hypot(blob.x - m.x, blob.y - m.y) < scheme.merge_px * side for m in found):
            continue
        if sum(m.colour == blob.colour for m in found) >= len(scheme.colours[blob.colour]):
            continue
        found.append(blob)
    return found


def _flat_layout_px(cloth: str, image_px: int) -> np.ndarray:
    """Image-plane (x right, y up) positions of the flat template's keypoints, px: `[9, 2]`."""
    template = get_template(cloth)
    pixel = template.longest_edge / (2.0 / 3.0 * image_px)
    rest = template.vertices_rest[template.keypoints][:, :2]
    return (rest - rest.mean(axis=0)) / pixel


def _rigid_residual(src: np.ndarray, dst: np.ndarray) -> float:
    """Sum of squared distances after the best rotation + translation (no reflection) of src onto dst."""
    if len(src) == 1:
        return 0.0
    a, b = src - src.mean(axis=0), dst - dst.mean(axis=0)
    h = a.T @ b
    # 2D: the best rotation angle maximises trace(R^T h); no reflection by construction
    angle = np.arctan2(h[0, 1] - h[1, 0], h[0, 0] + h[1, 1])
    rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    return float(((a @ rot.T - b) ** 2).sum())


def name_markers(markers: Sequence[Marker], cloth: str, scheme: MarkerScheme,
                 image_px: int) -> tuple[np.ndarray, np.ndarray]:
    """Return keypoints (x, y) px and visibility from marker blobs: the flat-most assignment per colour.

    Shapes: -> `[9, 2]` float64 (nan where no marker), `[9]` bool.
    """
    flat = _flat_layout_px(cloth, image_px)
    index = {n: i for i, n in enumerate(KEYPOINT_NAMES)}
    per_colour = []
    for colour, names in scheme.colours.items():
        blobs = [m for m in markers if m.colour == colour]
        options = [list(zip(perm, blobs)) for perm in itertools.permutations([index[n] for n in names], len(blobs))]
        per_colour.append(options)
    best, best_score = None, np.inf
    for combo in itertools.product(*per_colour):
        pairs = [p for group in combo for p in group]
        if not pairs:
            continue
        src = flat[[k for k, _ in pairs]]
        # image rows grow downwards: y up = -row
        dst = np.array([[m.x, -m.y] for _, m in pairs])
        score = _rigid_residual(src, dst)
        if score < best_score - 1e-9:
            best, best_score = pairs, score
    xy = np.full((N_KEYPOINTS, 2), np.nan)
    visible = np.zeros(N_KEYPOINTS, dtype=bool)
    for k, m in best or []:
        xy[k] = (m.x, m.y)
        visible[k] = True
    return xy, visible


def propose_image(color: np.ndarray, depth_u8: np.ndarray, cloth: str) -> tuple[np.ndarray, np.ndarray, list[Marker]]:
    """Return proposed keypoints (x, y) px, visibility and the blobs for one colour + depth image pair.

    The cloth's pixels are the depth image's non-background pixels.

    Shapes: color `[S, S, 3]` uint8, depth_u8 `[S, S]` -> `[9, 2]`, `[9]`, list.
    """
    if cloth not in SCHEMES:
        raise ValueError(f"no marker scheme for cloth {cloth!r}; known: {sorted(SCHEMES)}")
    scheme = SCHEMES[cloth]
    markers = detect_markers(color, np.asarray(depth_u8) != BACKGROUND, scheme)
    xy, visible = name_markers(markers, cloth, scheme, color.shape[0])
    return xy, visible, markers


def propose_labels(images_dir: str | Path, out_file: str | Path, cloth: str, progress: bool = True) -> list[RawLabel]:
    """Detect markers in every `{:06d}.real_color.png` of a folder; write COCO proposals; return them.

    Images with no marker found are written too, all keypoints v = 0, so a person sees them.
    """
    from tqdm import tqdm

    from trtm_bench.data.images import read_rgb
    from trtm_bench.data.labels.check import _index_images

    images_dir = Path(images_dir)
    available = _index_images(images_dir)
    indices = sorted(i for i, files in available.items() if "color" in files and "depth" in files)
    if not indices:
        raise FileNotFoundError(f"{images_dir}: no {{:06d}}.real_color.png + real_depth.png pairs")
    proposals = []
    for i in tqdm(indices, desc=f"markers {cloth}", unit="image", disable=not progress):
        color = read_rgb(available[i]["color"])
        depth = read_depth(available[i]["depth"])
        if color.shape[:2] != depth.shape:
            raise ValueError(f"{available[i]['color']}: {color.shape[1]}x{color.shape[0]}, but the depth image "
                             f"is {depth.shape[1]}x{depth.shape[0]}")
        xy, visible, _ = propose_image(color, depth, cloth)
        proposals.append(RawLabel(available[i]["color"].name, xy, visible, (color.shape[1], color.shape[0]),
                                  str(out_file)))
    write_coco(out_file, proposals, category=cloth)
    return proposals
