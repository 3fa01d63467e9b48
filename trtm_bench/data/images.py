"""Image files and the network's input, read and resized as the TRTM authors' loader does (OpenCV).

The authors read every release image with `cv2.imread` and resize it with `cv2.resize` at its default
interpolation (bilinear, `cv2.INTER_LINEAR`): first to 720 x 720 (`AUTHORS_LOAD_PX`), then to the
network's input side, both times on the 8-bit pixels (each step rounds to integers), and divide the
result by 255. `network_input` makes the same calls in the same order, so it gives the same pixels.
OpenCV's bilinear resize samples the source at pixel centres with no antialiasing filter; PIL's
`BILINEAR` widens its kernel when it shrinks an image and torch's `interpolate` keeps fractions, so
both differ from the authors' input (`benchmarks/image_preprocessing.py` measures by how much).

Files are decoded as stored (`cv2.IMREAD_UNCHANGED`: a 16-bit PNG stays uint16, no EXIF rotation).
OpenCV orders colour channels blue, green, red; `read_image` turns them into red, green, blue, so
every array this module returns is RGB(A).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import torch

from trtm_bench.data.shards import DataError

AUTHORS_LOAD_PX = 720   # the side the authors' loader resizes every image to before anything else


def read_image(path: str | Path) -> np.ndarray:
    """The pixels of an image file as stored, channels in RGB(A) order; errors name the file.

    Shapes: -> `[H, W]` (grey) or `[H, W, 3|4]` (RGB, RGBA), uint8 or uint16 as the file holds them.
    """
    path = Path(path)
    try:
        data = np.fromfile(path, dtype=np.uint8)
    except OSError as exc:
        raise DataError(f"{path}: not a readable image ({exc})") from exc
    try:
        image = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    except cv2.error as exc:
        raise DataError(f"{path}: not a readable image ({exc.msg or exc})") from exc
    if image is None:
        raise DataError(f"{path}: not a readable image (expected a PNG)")
    if image.ndim == 3:
        if image.shape[2] == 3:
            image = cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
        elif image.shape[2] == 4:
            image = cv2.cvtColor(image, cv2.COLOR_BGRA2RGBA)
        else:
            raise DataError(f"{path}: image has {image.shape[2]} channels, expected grey, RGB or RGBA")
    return image


def _eight_bit(image: np.ndarray, path: Path, what: str) -> None:
    if image.dtype != np.uint8:
        bits = f"{8 * image.dtype.itemsize}-bit " if image.dtype.kind in "ui" else ""
        raise DataError(f"{path}: {bits}{image.dtype} pixels, expected an 8-bit {what}")


def read_rgb(path: str | Path) -> np.ndarray:
    """An 8-bit colour image: `[H, W, 3]` uint8, red-green-blue (grey repeated into three channels,
    alpha dropped); errors name the file."""
    path = Path(path)
    image = read_image(path)
    _eight_bit(image, path, "colour image")
    if image.ndim == 2:
        return np.repeat(image[..., None], 3, axis=2)
    return np.ascontiguousarray(image[..., :3])


def read_depth_u8(path: str | Path) -> np.ndarray:
    """An 8-bit depth image in the authors' encoding: `[H, W]` uint8 (background 255) from a grey
    image or one of three equal colour channels (alpha ignored); errors name the file."""
    path = Path(path)
    image = read_image(path)
    _eight_bit(image, path, "depth image")
    if image.ndim == 2:
        return image
    rgb = image[..., :3]
    if not (np.array_equal(rgb[..., 0], rgb[..., 1]) and np.array_equal(rgb[..., 0], rgb[..., 2])):
        raise DataError(f"{path}: depth channels differ, expected three equal channels")
    return np.ascontiguousarray(rgb[..., 0])


def resize_linear(image: np.ndarray, size: int) -> np.ndarray:
    """`image` resized to `size` x `size` by `cv2.resize` with `INTER_LINEAR`, in its own dtype
    (uint8 results are rounded, as OpenCV rounds them); an image already that size is returned as is.

    Shapes: `[H, W]` or `[H, W, C]` -> `[size, size]` or `[size, size, C]`.
    """
    size = int(size)
    if size <= 0:
        raise ValueError(f"size: expected a positive side in px, got {size}")
    if image.shape[:2] == (size, size):
        return image
    return cv2.resize(np.ascontiguousarray(image), (size, size), interpolation=cv2.INTER_LINEAR)


def network_input(depth_u8: np.ndarray | torch.Tensor, size: int, load_px: int | None = None) -> torch.Tensor:
    """The network's input from 8-bit depth images: each resized on its 8-bit pixels by `resize_linear`,
    first to `load_px` when given (`AUTHORS_LOAD_PX` for release images, as the authors' loader does),
    then to `size`, and divided by 255.

    Shapes: `[B, H, W]` uint8 -> `[B, 1, size, size]` float32 in [0, 1] (background 1.0).
    """
    images = depth_u8.numpy() if isinstance(depth_u8, torch.Tensor) else np.asarray(depth_u8)
    if images.ndim != 3 or images.dtype != np.uint8:
        raise ValueError(f"depth_u8: expected [B, H, W] uint8 images, got {images.dtype} {list(images.shape)}")
    out = np.empty((len(images), 1, int(size), int(size)), dtype=np.float32)
    for i, image in enumerate(images):
        if load_px is not None:
            image = resize_linear(image, load_px)
        out[i, 0] = resize_linear(image, size)
    return torch.from_numpy(out / np.float32(255.0))
