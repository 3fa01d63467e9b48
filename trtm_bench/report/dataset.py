"""A quick look at a generated set: depth images and meshes of a few samples per tier, as one PNG."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from trtm_bench.data import schema
from trtm_bench.data.loaders import load_dataset


def sample_grid(root: str | Path, out: str | Path, per_tier: int = 4) -> Path:
    """Write a grid (rows: tiers; each sample: its 8-bit depth image and its mesh from above,
    visible vertices blue, hidden red) to `out` (PNG); returns the path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from trtm_bench.io import atomic_write_bytes

    root = Path(root)
    tiers = sorted(p.parent.name for p in root.glob("*/manifest.json")) or [root.name]
    fig, axes = plt.subplots(len(tiers), 2 * per_tier, figsize=(2.2 * 2 * per_tier, 2.4 * len(tiers)),
                             squeeze=False)
    for r, tier in enumerate(tiers):
        ds = load_dataset(root / tier if (root / tier / "manifest.json").exists() else root)
        picks = np.linspace(0, len(ds) - 1, num=min(per_tier, len(ds))).astype(int) if len(ds) else []
        for k in range(per_tier):
            ax_img, ax_mesh = axes[r, 2 * k], axes[r, 2 * k + 1]
            for ax in (ax_img, ax_mesh):
                ax.set_xticks([]); ax.set_yticks([])
            if k >= len(picks):
                ax_img.axis("off"); ax_mesh.axis("off")
                continue
            s = ds[int(picks[k])]
            ax_img.imshow(s[schema.DEPTH_U8].numpy(), cmap="gray", vmin=150, vmax=255)
            ax_img.set_title(f"{tier} #{s[schema.SAMPLE_INDEX]}", fontsize=8)
            x = s[schema.VERTICES].numpy()
            vis = s[schema.VISIBLE].numpy()
            order = np.argsort(x[:, 2])
            ax_mesh.scatter(x[order, 0], x[order, 1], s=3, c=np.where(vis[order], "tab:blue", "tab:red"))
            ax_mesh.set_aspect("equal")
            ax_mesh.set_title(f"visible {vis.mean():.0%}", fontsize=8)
    fig.tight_layout()
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=80)
    plt.close(fig)
    atomic_write_bytes(out, buf.getvalue())
    return Path(out)
