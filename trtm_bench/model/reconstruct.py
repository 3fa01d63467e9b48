"""`trtm-bench reconstruct`: meshes from depth images (files, folders, or the authors' release)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from tqdm import tqdm

from trtm_bench.cloth.templates import square
from trtm_bench.data.shards import DataError
from trtm_bench.io import atomic_write_bytes, atomic_write_text
from trtm_bench.model.gnn import GNNConfig, TemplateGNN
from trtm_bench.model.infer import predict
from trtm_bench.model.train import load_checkpoint
from trtm_bench.render.registration import template_units_to_metres
from trtm_bench.render.visibility import visibility


def _images(path: Path) -> list[Path]:
    if path.is_file():
        return [path]
    if path.is_dir():
        files = sorted(p for p in path.rglob("*depth.png"))
        if files:
            return files
    raise DataError(f"{path}: expected a depth PNG or a folder holding *depth.png files")


def _load_image(path: Path, size: int) -> torch.Tensor:
    from PIL import Image

    try:
        with Image.open(path) as im:
            gray = np.array(im.convert("L"), dtype=np.float32) / 255.0
    except Exception as exc:
        raise DataError(f"{path}: not a readable image ({exc})") from exc
    if gray.shape[0] != gray.shape[1]:
        raise DataError(f"{path}: image is {gray.shape[1]}x{gray.shape[0]}, expected a square top view")
    img = torch.from_numpy(gray)[None, None]
    return F.interpolate(img, size=(size, size), mode="bilinear", align_corners=False)[0]


def reconstruct(inputs: str | Path, checkpoint: str | Path, out: str | Path, test_rotations: int = 8) -> int:
    """Write `<name>.obj` and the authors' `<name>.txt` (441 rows: x y z visible, template units)
    for every depth image under `inputs`; returns the number of images."""
    ck = load_checkpoint(checkpoint)
    cfg = GNNConfig(**ck["model_config"])
    model = TemplateGNN(cfg)
    model.load_state_dict(ck["model"])
    model.eval()
    template = square()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    files = _images(Path(inputs))
    import trimesh

    for path in tqdm(files, desc="reconstruct", unit="image"):
        img = _load_image(path, cfg.image_size)[None]
        verts_tu = predict(model, img, test_rotations=test_rotations, template=template)[0].numpy()
        vis = visibility(template_units_to_metres(verts_tu, template), template)
        stem = path.name.replace("_depth.png", "").replace(".png", "")
        mesh = trimesh.Trimesh(verts_tu, template.faces, process=False)
        atomic_write_bytes(out / f"{stem}.obj", mesh.export(file_type="obj").encode())
        rows = "\n".join(f"{x:.6f} {y:.6f} {z:.6f} {int(v)}" for (x, y, z), v in zip(verts_tu, vis))
        atomic_write_text(out / f"{stem}.txt", rows + "\n")
    return len(files)
