"""A quick look at a generated set: depth images and meshes of a few samples per tier as one PNG, and
the shape statistics of its cloths beside the authors' Blender samples."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from trtm_bench.cloth.health import edge_strain
from trtm_bench.cloth.templates import ClothTemplate, get_template
from trtm_bench.cloth.tiers import TIERS
from trtm_bench.data import schema
from trtm_bench.data.loaders import load_dataset
from trtm_bench.data.shards import DataError
from trtm_bench.manip.metrics import cloth_coverage

# Per-cloth statistics of `cloth_statistics`, with what each measures (heights from the cloth's lowest
# vertex, so that a table level or a cloth offset of either data source does not enter).
STATISTICS = {
    "coverage": "top-view footprint / flat area",
    "top_mm": "highest vertex above the lowest, mm",
    "mean_height_mm": "mean vertex height above the lowest, mm",
    "max_stretch": "largest structural edge strain (length / rest - 1)",
    "median_edge_strain": "median structural edge strain",
    "max_compression": "smallest structural edge strain (most compressed edge)",
}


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


def cloth_statistics(vertices: np.ndarray, template: ClothTemplate) -> dict[str, np.ndarray]:
    """Shape statistics of cloths on the table (`STATISTICS`): `[B, V, 3]` metres -> name -> `[B]`."""
    x = np.asarray(vertices, dtype=np.float64)
    if x.ndim != 3 or x.shape[1:] != (template.n_vertices, 3):
        raise ValueError(f"vertices: expected [B, {template.n_vertices}, 3], got {list(x.shape)}")
    z = x[..., 2] - x[..., 2].min(axis=1, keepdims=True)
    strain = edge_strain(x, template)
    return {"coverage": np.asarray(cloth_coverage(x, template), dtype=np.float64).reshape(-1),
            "top_mm": 1e3 * z.max(axis=1), "mean_height_mm": 1e3 * z.mean(axis=1),
            "max_stretch": strain.max(axis=1), "median_edge_strain": np.median(strain, axis=1),
            "max_compression": strain.min(axis=1)}


def _summary(values: dict[str, np.ndarray]) -> dict[str, Any]:
    n = len(next(iter(values.values())))
    out: dict[str, Any] = {"n": n}
    for name, v in values.items():
        out[name] = {"mean": float(v.mean()), "sd": float(v.std(ddof=1)) if n > 1 else 0.0,
                     "p10": float(np.quantile(v, 0.1)), "median": float(np.median(v)),
                     "p90": float(np.quantile(v, 0.9))}
    return out


def _tier_vertices(root: Path) -> tuple[dict[str, np.ndarray], ClothTemplate]:
    order = {t: k for k, t in enumerate(TIERS)}
    tiers = sorted((p.parent.name for p in root.glob("*/manifest.json")), key=lambda t: (order.get(t, len(order)), t))
    folders = {t: root / t for t in tiers} if tiers else {root.name: root}
    out, template = {}, None
    for tier, folder in folders.items():
        ds = load_dataset(folder)
        name = json.loads((folder / "manifest.json").read_text()).get("template", "template_square")
        if template is not None and name != template.name:
            raise DataError(f"{folder}/manifest.json: field template: {name}, expected {template.name} as the other "
                            f"tiers under {root}")
        if template is None:
            try:
                template = get_template(name)
            except ValueError as exc:
                raise DataError(f"{folder}/manifest.json: field template: {exc}") from None
        rows = tqdm(range(len(ds)), desc=f"stats {tier}", unit="sample", leave=False, disable=len(ds) < 1000)
        out[tier] = np.stack([ds[i][schema.VERTICES].numpy() for i in rows]) if len(ds) else \
            np.zeros((0, template.n_vertices, 3))
    return out, template


def release_vertices(release: str | Path, split: str = "test") -> np.ndarray:
    """The ground-truth meshes of the authors' Blender samples (`template_square/simu/<split>`) in metres:
    `[N, 441, 3]`; errors name the folder or file."""
    from trtm_bench.data.release import load_trtm_release, read_mesh
    from trtm_bench.render.registration import template_units_to_metres

    ds = load_trtm_release(release, "template_square", "simu", split)
    meshes = [read_mesh(ds.folder / f"{i:06d}.simu_mesh.txt", ds.template.n_vertices) for i in ds.indices]
    return template_units_to_metres(np.stack(meshes), ds.template)


def dataset_statistics(root: str | Path, release: str | Path | None = None, split: str = "test") -> dict[str, Any]:
    """Per tier of the generated set under `root` (a tier folder or a folder of tiers), all tiers
    pooled, and, where `release` is given and holds them, the authors' Blender samples: the summary
    (mean, sd, p10, median, p90) of each of `STATISTICS`. A missing release is reported under
    `"blender_missing"`, not raised."""
    per_tier, template = _tier_vertices(Path(root))
    out: dict[str, Any] = {"statistics": STATISTICS, "template": template.name, "sources": {}}
    for tier, x in per_tier.items():
        if len(x):
            out["sources"][tier] = _summary(cloth_statistics(x, template))
    pooled = [x for x in per_tier.values() if len(x)]
    if len(pooled) > 1:
        out["sources"]["all tiers"] = _summary(cloth_statistics(np.concatenate(pooled), template))
    if release is not None:
        from trtm_bench.data.release import DataError

        try:
            xb = release_vertices(release, split)
        except (DataError, OSError) as exc:
            out["blender_missing"] = str(exc)
        else:
            if template.name == "template_square":
                out["sources"][f"authors' Blender ({split})"] = _summary(cloth_statistics(xb, template))
            else:
                out["blender_missing"] = f"the Blender samples are of template_square, this set of {template.name}"
    return out


def statistics_markdown(stats: dict[str, Any]) -> str:
    """`dataset_statistics` as a markdown table: one row per source, mean (sd) per statistic."""
    names = list(stats["statistics"])
    lines = ["| source | n | " + " | ".join(names) + " |", "|---|---|" + "---|" * len(names)]
    for source, s in stats["sources"].items():
        cells = [f"{s[k]['mean']:.4f} ({s[k]['sd']:.4f})" if "strain" in k or "stretch" in k or "compression" in k
                 else f"{s[k]['mean']:.3f} ({s[k]['sd']:.3f})" if k == "coverage"
                 else f"{s[k]['mean']:.1f} ({s[k]['sd']:.1f})" for k in names]
        lines.append(f"| {source} | {s['n']} | " + " | ".join(cells) + " |")
    lines.append("")
    lines.append("Mean (sd) per cloth. " + "; ".join(f"{k}: {v}" for k, v in stats["statistics"].items()) + ".")
    if "blender_missing" in stats:
        lines.append(f"The authors' Blender samples are left out: {stats['blender_missing']}.")
    return "\n".join(lines) + "\n"


def write_statistics(root: str | Path, out_json: str | Path | None = None, out_md: str | Path | None = None,
                     release: str | Path | None = None, split: str = "test") -> dict[str, Any]:
    """`dataset_statistics` written atomically as JSON and / or markdown (where given); returns it."""
    from trtm_bench.io import atomic_write_bytes

    stats = dataset_statistics(root, release, split)
    if out_json is not None:
        atomic_write_bytes(out_json, (json.dumps(stats, indent=2) + "\n").encode())
    if out_md is not None:
        atomic_write_bytes(out_md, statistics_markdown(stats).encode())
    return stats
