"""The TRTM authors' published layout (`<cloth>/{simu,real}/<split>/{:06d}.*`) as PyTorch datasets.

Files per sample (the release README): `simu_depth.png` (552x552) with `simu_mesh.txt` (441 rows of
x y z in template units), or `real_depth.png` + `real_color.png` (720x720). Depth PNGs carry three
equal channels. Images are read and resized with OpenCV as the authors' loader reads them
(`data.images`): every image to one size (720 by default), and, where `input_size` is given, the
network's input by their order of operations (native -> 720 -> input side, 8-bit, / 255).
Meshes are converted to metres here through `render.registration`, the toolkit's one conversion.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from trtm_bench.cloth.templates import TEMPLATES, get_template
from trtm_bench.data import schema
from trtm_bench.data.images import AUTHORS_LOAD_PX, network_input, read_depth_u8, read_rgb, resize_linear
from trtm_bench.data.shards import DataError
from trtm_bench.render.registration import template_units_to_metres

KINDS = ("simu", "real")
COLOR = "color"                  # [H, W, 3] uint8, RGB (real only)
INPUT = "input"                  # [1, S, S] float32, the network's input (with `input_size`)
NATIVE_SIZE = {"simu": 552, "real": 720}
_NAME = re.compile(r"^(\d{6})\.(simu|real)_depth\.png$")


def read_mesh(path: str | Path, n_vertices: int = 441) -> np.ndarray:
    """A release mesh file, template units: `[n_vertices, 3]` float64; errors name the file."""
    path = Path(path)
    try:
        values = np.loadtxt(path, dtype=np.float64, ndmin=2)
    except (OSError, ValueError) as exc:
        raise DataError(f"{path}: not a text table of floats ({exc})") from exc
    if values.shape != (n_vertices, 3):
        raise DataError(f"{path}: {values.shape[0]} rows x {values.shape[1] if values.ndim == 2 else 0} columns, "
                        f"expected {n_vertices} rows of x y z")
    if not np.isfinite(values).all():
        raise DataError(f"{path}: non-finite coordinates")
    return values


class ReleaseDataset(Dataset):
    """One cloth, kind and split of the authors' release.

    Samples are dicts: `depth_u8` `[S, S]` uint8 (background 255), `silhouette` `[S, S]` bool, and
    `vertices` `[441, 3]` metres (image-centred frame, z up; simu only) or `color` `[S, S, 3]` uint8
    RGB (real only), plus `sample_index` and `cloth`; with `input_size`, also `input` `[1, I, I]`
    float32, the network's input made from the file's own pixels as the authors make it (resized to
    720, then to `input_size`, / 255), whatever `image_size` is.
    """

    def __init__(self, root: str | Path, cloth: str = "template_square", kind: str = "simu",
                 split: str = "test", image_size: int = AUTHORS_LOAD_PX, input_size: int | None = None) -> None:
        if kind not in KINDS:
            raise ValueError(f"kind: expected one of {KINDS}, got {kind!r}")
        if cloth not in TEMPLATES:
            raise ValueError(f"cloth: expected one of {sorted(TEMPLATES)}, got {cloth!r}")
        self.folder = Path(root) / cloth / kind / split
        if not self.folder.is_dir():
            raise DataError(f"{self.folder}: no such folder (expected <root>/<cloth>/{kind}/{split})")
        self.cloth, self.kind, self.image_size = cloth, kind, int(image_size)
        self.input_size = None if input_size is None else int(input_size)
        self.template = get_template("template_square") if kind == "simu" else get_template(cloth)
        self.indices = sorted(int(m.group(1)) for p in self.folder.iterdir()
                              if (m := _NAME.match(p.name)) and m.group(2) == kind)
        if not self.indices:
            raise DataError(f"{self.folder}: no {{:06d}}.{kind}_depth.png files")

    def __len__(self) -> int:
        return len(self.indices)

    def _path(self, index: int, suffix: str) -> Path:
        return self.folder / f"{index:06d}.{self.kind}_{suffix}"

    def __getitem__(self, i: int) -> dict[str, Any]:
        index = self.indices[i]
        path = self._path(index, "depth.png")
        native_depth = read_depth_u8(path)
        native = NATIVE_SIZE[self.kind]
        if native_depth.shape != (native, native):
            raise DataError(f"{path}: image is {native_depth.shape[1]}x{native_depth.shape[0]}, "
                            f"expected {native}x{native}")
        depth = resize_linear(native_depth, self.image_size)
        out: dict[str, Any] = {schema.DEPTH_U8: torch.from_numpy(np.ascontiguousarray(depth)),
                               schema.SILHOUETTE: torch.from_numpy(depth != 255),
                               schema.SAMPLE_INDEX: index, "cloth": self.cloth}
        if self.input_size is not None:
            out[INPUT] = network_input(native_depth[None], self.input_size, load_px=AUTHORS_LOAD_PX)[0]
        if self.kind == "simu":
            mesh = read_mesh(self._path(index, "mesh.txt"), self.template.n_vertices)
            out[schema.VERTICES] = torch.from_numpy(template_units_to_metres(mesh, self.template))
        else:
            cpath = self._path(index, "color.png")
            color = read_rgb(cpath)
            if color.shape[:2] != (native, native):
                raise DataError(f"{cpath}: image is {color.shape[1]}x{color.shape[0]}, expected {native}x{native}")
            out[COLOR] = torch.from_numpy(np.ascontiguousarray(resize_linear(color, self.image_size)))
        return out


def load_trtm_release(root: str | Path, cloth: str = "template_square", kind: str = "simu",
                      split: str = "test", image_size: int = AUTHORS_LOAD_PX,
                      input_size: int | None = None) -> ReleaseDataset:
    """The authors' published samples of one cloth as a PyTorch Dataset (see `ReleaseDataset`)."""
    return ReleaseDataset(root, cloth, kind, split, image_size, input_size)
