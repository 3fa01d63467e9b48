"""The downstream gain of a fitted extension: does a reconstruction model trained on data of the
extended simulator explain the measured images better than one trained on the original?

An A/B in which only the simulator differs:

1. Generate `count` samples per tier twice with the same seeds, once with the original model and once
   with the extension (`extend.generation_model`: cloth layer, gripper slip, sensor calibration), so
   each pair of samples shares its draw and its action.
2. Fine-tune the same reference checkpoint on each set for the same epochs with the same settings
   (`model.train.train(init=...)`), so the two models differ only by the data they saw.
3. Reconstruct every measured image with both (the 8-rotation selection) and score the label-free
   pixel losses of Table 1 against the image (`eval.evaluate`): L_sil (%), the silhouette
   difference, and L_cham (mm), the chamfer distance from the observed depth points.
4. Per image, the paired difference original - extended (positive: the extension helps), its mean
   and a percentile bootstrap interval; the gain is significant when the interval excludes 0.

The result is a JSON (`downstream.json`) and a Markdown section the gap report links to.
"""

from __future__ import annotations

import logging
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import numpy as np

from trtm_bench.cloth.tiers import TIERS
from trtm_bench.eval.bootstrap import bootstrap_paired_difference
from trtm_bench.io import atomic_write_json, atomic_write_text

log = logging.getLogger(__name__)

ARMS = ("original", "extended")
METRICS = ("L_sil", "L_cham")
# Seeds of the fine-tuning sets: apart from the training set's (base seed 0, 1, ...).
SEED_OFFSET = 5_000


def paired_gain(before: np.ndarray, after: np.ndarray, n_resamples: int = 2000, seed: int = 0,
                confidence: float = 0.95) -> dict[str, Any]:
    """Mean of `before - after` over the pairs where both are finite, with a percentile bootstrap
    interval (`eval.bootstrap.bootstrap_paired_difference`; NaN bounds for fewer than 2 pairs).

    Shapes: before, after `[N]`, one value per image in the metric's unit (L_sil %, L_cham mm); mean
    and bounds in that unit.
    """
    iv = bootstrap_paired_difference(before, after, confidence=confidence, n_resamples=n_resamples, seed=seed,
                                     min_n=2)
    nan = float("nan")
    out: dict[str, Any] = {"n": iv.n, "mean": nan if iv.mean is None else iv.mean,
                           "ci_low": nan if iv.ci_low is None else iv.ci_low,
                           "ci_high": nan if iv.ci_high is None else iv.ci_high, "significant": False}
    if iv.ci_low is not None:
        out["significant"] = bool(out["ci_low"] > 0 or out["ci_high"] < 0)
    return out


def run_downstream(extension: str | Path, reference: str | Path, release: str | Path, out: str | Path, *,
                   count: int, epochs: int, model_cfg, train_cfg, sources: tuple[str, ...] = ("T_real",),
                   template: str = "template_square", shard_size: int = 64, batch: int = 32,
                   image_size: int = 224, test_rotations: int = 8, limit: int | None = None,
                   progress: bool = True) -> dict[str, Any]:
    """Run the A/B of the module docstring; writes `out/{original,extended}/<tier>` (data),
    `out/models/<arm>` (fine-tuned models) and `out/downstream.json`. Reruns reuse verified shards
    and resume the fine-tuning. Returns the result.

    Args:
        extension: an ``extension.yaml`` of `gap.extend.write_extension`.
        reference: the checkpoint both arms start from (a `best.pt` of `model_cfg`).
        release: the TRTM release root whose measured images score the models.
        count: samples per tier in each arm; epochs: fine-tuning epochs.
        train_cfg: the fine-tuning settings (its `epochs` is replaced by `epochs`).
        limit: score only the first `limit` measured images of each source (quick runs).
    """
    from trtm_bench.data.generate import generate_tier
    from trtm_bench.eval.evaluate import evaluate
    from trtm_bench.gap.extend import generation_model
    from trtm_bench.model.train import train

    out = Path(out)
    if count < 1 or epochs < 1:
        raise ValueError(f"downstream: count and epochs must be >= 1, got {count}, {epochs}")
    models = {"original": generation_model(), "extended": generation_model(extension=extension)}
    ft_cfg = replace(train_cfg, epochs=int(epochs))
    seed = int(train_cfg.seed) + SEED_OFFSET
    result: dict[str, Any] = {
        "extension": str(extension), "reference": str(reference), "count_per_tier": int(count),
        "epochs": int(epochs), "seed": seed, "limit": limit, "train_config": asdict(ft_cfg), "test_rotations": int(test_rotations),
        "arms": {}, "gain": {}, "sign": "original - extended (positive: the extended model's data helps)",
    }
    per_sample: dict[str, dict[str, dict[int, dict[str, float]]]] = {}
    for arm in ARMS:
        data = out / arm
        for tier in TIERS:
            generate_tier(tier, count, data / tier, seed=seed, shard_size=shard_size, batch=batch,
                          template=template, image_size=image_size, progress=progress, **models[arm])
        model_dir = out / "models" / arm
        metrics = train(data, model_dir, model_cfg, ft_cfg, progress=progress, init=reference)
        ev = evaluate(model_dir / "best.pt", f"downstream_{arm}", release=release, sources=sources,
                      test_rotations=test_rotations, limit=limit, progress=progress)
        result["arms"][arm] = {"val_vertex_mm": metrics.get("val_vertex_mm"),
                               "sources": {s: ev["sources"][s].get("metrics") for s in sources}}
        per_sample[arm] = {s: {str(r["id"]): r for r in ev["sources"][s].get("samples") or []} for s in sources}
    def column(arm: str, s: str, keys: list[str], m: str) -> np.ndarray:
        """Metric `m` of arm `arm` on source `s` for the images `keys`, in its unit (L_sil %, L_cham mm):
        `[K]` float64, NaN where missing."""
        vals = [per_sample[arm][s][k].get(m) for k in keys]
        return np.array([np.nan if v is None else v for v in vals], dtype=np.float64)

    for s in sources:
        keys = sorted(set(per_sample["original"][s]) & set(per_sample["extended"][s]))
        result["gain"][s] = {m: paired_gain(column("original", s, keys, m), column("extended", s, keys, m), seed=seed)
                             for m in METRICS}
    atomic_write_json(out / "downstream.json", result)
    return result


def downstream_markdown(result: dict[str, Any]) -> str:
    """The report section of a `run_downstream` result."""
    lines = ["## Downstream: reconstruction trained on the extended simulation", "",
             f"Both arms fine-tune `{result['reference']}` for {result['epochs']} epoch(s) on "
             f"{result['count_per_tier']} samples per tier generated with the same seeds, once with the "
             f"original simulator and once with `{result['extension']}`; the models reconstruct the measured "
             "images and are scored by label-free pixel losses (lower is better). Gain = original - extended "
             "per image, mean [bootstrap 95 %].", "",
             "| source | metric | original | extended | gain [95 %] | significant |", "|---|---|---|---|---|---|"]
    for s, gains in result["gain"].items():
        for m, g in gains.items():
            vals = [((result["arms"][a]["sources"].get(s) or {}).get(m) or {}).get("mean") for a in ARMS]
            cells = ["n/a" if v is None else f"{v:.2f}" for v in vals]
            lines.append(f"| {s} | {m} | {cells[0]} | {cells[1]} | {g['mean']:.2f} [{g['ci_low']:.2f}, "
                         f"{g['ci_high']:.2f}] (n={g['n']}) | {g['significant']} |")
    lines.append("")
    return "\n".join(lines)


def write_downstream_report(result: dict[str, Any], path: str | Path) -> None:
    """Write the report section of a `run_downstream` result (`downstream_markdown`) to `path`, atomically."""
    atomic_write_text(path, downstream_markdown(result))
