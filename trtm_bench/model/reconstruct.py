"""`trtm-bench reconstruct`: meshes from depth images (files, folders, or the authors' release)."""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from trtm_bench.cloth.templates import square
from trtm_bench.data.images import AUTHORS_LOAD_PX, network_input, read_depth_u8
from trtm_bench.data.shards import DataError
from trtm_bench.io import atomic_write_bytes, atomic_write_text
from trtm_bench.model.gnn import TemplateGNN
from trtm_bench.model.infer import predict
from trtm_bench.model.checkpoint import load_model
from trtm_bench.render.registration import template_units_to_metres
from trtm_bench.render.visibility import visibility


def _images(path: Path) -> tuple[list[Path], Path]:
    """The depth PNGs under `path` (sorted) and the folder their output tree mirrors."""
    if path.is_file():
        return [path], path.parent
    if path.is_dir():
        files = sorted(p for p in path.rglob("*depth.png") if p.is_file())
        if files:
            return files, path
    raise DataError(f"{path}: expected a depth PNG or a folder holding *depth.png files")


def _output_stem(path: Path, root: Path) -> Path:
    """Where the meshes of depth image `path` go, relative to the output folder (without suffix): the input's
    place under `root`, e.g. `shirt/real/test/000000.real_depth.png` -> `shirt/real/test/000000.real`."""
    rel = path.relative_to(root)
    return rel.with_name(rel.name.replace("_depth.png", "").replace(".png", ""))


def _read_depth(path: Path) -> np.ndarray:
    """A square 8-bit depth image, `[S, S]` uint8 (grey or three equal channels); errors name the file."""
    depth = read_depth_u8(path)
    if depth.shape[0] != depth.shape[1] or depth.shape[0] == 0:
        raise DataError(f"{path}: image is {depth.shape[1]}x{depth.shape[0]}, expected a square top view")
    return depth


def _load_image(path: Path, size: int) -> torch.Tensor:
    """The network's input from a depth file as the authors' loader makes it (resized to 720, then to
    `size`, / 255): `[1, size, size]` float32."""
    return network_input(_read_depth(path)[None], size, load_px=AUTHORS_LOAD_PX)[0]


def _load_model(checkpoint: str | Path) -> TemplateGNN:
    return load_model(checkpoint)[0]


def _move_into(tmp: Path, out: Path) -> None:
    """Move the finished tree `tmp` to `out`: renamed whole where `out` is new, else file by file (each
    atomically), leaving every other file of `out` as it was."""
    if not out.exists():
        os.replace(tmp, out)
        return
    for src in sorted(p for p in tmp.rglob("*") if p.is_file()):
        dst = out / src.relative_to(tmp)
        dst.parent.mkdir(parents=True, exist_ok=True)
        os.replace(src, dst)
    for folder in sorted((p for p in tmp.rglob("*") if p.is_dir()), key=lambda p: len(p.parts), reverse=True):
        folder.rmdir()
    tmp.rmdir()


def reconstruct(inputs: str | Path, checkpoint: str | Path, out: str | Path, test_rotations: int = 8) -> int:
    """Write `<name>.obj` and the authors' `<name>.txt` (441 rows: x y z visible, template units)
    for every depth image under `inputs`, at the image's place in the input tree mirrored under `out`
    (`inputs/a/000000.real_depth.png` -> `out/a/000000.real.{obj,txt}`); returns the number of images.

    `checkpoint`: a training checkpoint (`.pt`) or an exported model folder (`model.checkpoint.load_model`).
    Every image is read and checked before the model runs, and the meshes are written beside `out`
    first and moved in at the end: a bad image or a failure writes nothing.
    """
    inputs, out = Path(inputs), Path(out)
    files, root = _images(inputs)
    stems = [_output_stem(f, root) for f in files]
    if out.exists() and not out.is_dir():
        raise DataError(f"{out}: --out is a file, expected a folder for the meshes")
    for f in tqdm(files, desc="check images", unit="image", disable=len(files) < 100):
        _read_depth(f)
    model = _load_model(checkpoint)
    image_size = model.config.image_size
    template = square()
    import trimesh

    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}.", suffix=".tmp"))
    try:
        for path, stem in tqdm(list(zip(files, stems)), desc="reconstruct", unit="image"):
            img = _load_image(path, image_size)[None]
            verts_tu = predict(model, img, test_rotations=test_rotations, template=template)[0].numpy()
            vis = visibility(template_units_to_metres(verts_tu, template), template)
            mesh = trimesh.Trimesh(verts_tu, template.faces, process=False)
            target = tmp / stem
            target.parent.mkdir(parents=True, exist_ok=True)
            atomic_write_bytes(target.with_name(target.name + ".obj"), mesh.export(file_type="obj").encode())
            rows = "\n".join(f"{x:.6f} {y:.6f} {z:.6f} {int(v)}" for (x, y, z), v in zip(verts_tu, vis))
            atomic_write_text(target.with_name(target.name + ".txt"), rows + "\n")
        _move_into(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return len(files)
