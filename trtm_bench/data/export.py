"""Write this toolkit's shards in the TRTM authors' layout, so their code reads our data."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from tqdm import tqdm

from trtm_bench.cloth.templates import get_template
from trtm_bench.data import schema
from trtm_bench.data.loaders import load_dataset
from trtm_bench.io import atomic_write_bytes, atomic_write_text
from trtm_bench.render.depth import render_depth
from trtm_bench.render.registration import metres_to_template_units, register


def _png(gray: np.ndarray) -> bytes:
    import io

    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.repeat(gray[..., None], 3, axis=2)).save(buf, format="PNG")
    return buf.getvalue()


def export_trtm(src: str | Path, out: str | Path, cloth: str = "template_square", split: str = "train",
                image_size: int = 552, template: str = "template_square") -> int:
    """Export every sample under `src` to `out/<cloth>/simu/<split>/{:06d}.simu_{depth.png,mesh.txt}`.

    Depth is re-rendered at `image_size` (the authors' 552 px) under the registered camera; meshes
    are written in the registered, image-centred frame in template units, as the release stores
    them. Files are numbered in dataset order. Returns the number of samples written.
    """
    ds = load_dataset(src)
    tmpl = get_template(template)
    folder = Path(out) / cloth / "simu" / split
    folder.mkdir(parents=True, exist_ok=True)
    for i in tqdm(range(len(ds)), desc="export trtm", unit="sample"):
        x = ds[i][schema.VERTICES].numpy().astype(np.float64)
        reg = register(x, tmpl, image_size)
        depth = render_depth(x, tmpl.faces, reg)
        mesh = metres_to_template_units(reg.to_frame(x), tmpl)
        atomic_write_bytes(folder / f"{i:06d}.simu_depth.png", _png(depth))
        atomic_write_text(folder / f"{i:06d}.simu_mesh.txt", "\n".join(" ".join(f"{v:.6f}" for v in row)
                                                                    for row in mesh) + "\n")
    return len(ds)
