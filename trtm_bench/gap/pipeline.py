"""The gap analysis end to end: a measured folder in, the fitted extension and the report out.

`run_gap` is what `trtm-bench gap` and the `gap` DVC stage run: it reads the measured folder
(`gap.measured`), analyses it as a paired (`gap.fit.PairedAnalysis`) or an unpaired
(`gap.unpaired.UnpairedAnalysis`) set, writes the extension files (`gap.extend.write_extension`) and
the report (`gap.report`), and returns what gap.json holds.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any


def run_gap(measured_dir: str | Path, out: str | Path, *, causes: list[str] | None = None, seed: int = 0,
            alpha: float = 0.05, grid_n: int = 7, n_sim: int = 24, image_px: int = 180, device: str = "cpu",
            max_causes: int = 3, progress: bool = True, strain_bound: float | None = None,
            cloth_model: str | None = None, tier_ranges: str | None = None) -> dict[str, Any]:
    """Analyse a measured folder (paired or unpaired), write the extension and the report; returns gap.json.

    Args:
        measured_dir: a measured folder (docs/measured_format.md), paired or unpaired.
        out: folder for gap.md, gap.json, the figures and the extension files (cloth_params.yaml, extension.yaml).
        causes: names of the candidate causes (`gap.causes.make_causes`; None: all of them).
        seed: seeds the episode split and the bootstraps.
        alpha: family-wise significance level of the tests that name a cause.
        grid_n: grid values per simulated cause (unpaired: at most 5).
        n_sim: simulated episodes per model (unpaired).
        image_px: side of the analysis images, px (unpaired).
        device: the simulator's device ("cpu" or "cuda").
        max_causes: the most causes named (paired).
        progress: progress bars on the loops.
        strain_bound: the largest structural edge strain a sound simulated cloth may show, a fraction (paired;
            default `gap.forward.STRAIN_BOUND`, the tiers' health bound); beyond it an episode's simulation has
            failed.
        cloth_model: the named cloth model (`cloth.params.CLOTH_MODELS`) the un-extended model simulates, and
            the causes' baseline values (None: the `ClothParams` defaults, `symmetric`).
        tier_ranges: the named tier ranges (`cloth.tiers.TIER_RANGES`) that crumple the simulated set of an
            unpaired analysis (None: `paper`); a paired analysis replays the measured actions.
    """
    from trtm_bench.gap.forward import STRAIN_BOUND
    from trtm_bench.gap.extend import write_extension
    from trtm_bench.gap.measured import load_measured

    from trtm_bench.cloth.params import cloth_model as named_cloth_model
    from trtm_bench.cloth.tiers import tier_ranges as named_tier_ranges
    from trtm_bench.gap.forward import ModelSpec

    base = ModelSpec(params=named_cloth_model(cloth_model)) if cloth_model else None
    ranges = named_tier_ranges(tier_ranges) if tier_ranges else None
    measured = load_measured(measured_dir)
    out = Path(out)
    source = str(measured_dir)
    if measured.kind == "paired":
        from trtm_bench.gap.fit import PairedAnalysis
        from trtm_bench.gap.report import write_paired_report

        analysis = PairedAnalysis(measured, base, grid_n=grid_n, alpha=alpha, seed=seed, causes=causes, device=device,
                                  max_causes=max_causes, progress=progress,
                                  strain_bound=STRAIN_BOUND if strain_bound is None else strain_bound)
        result = analysis.run()
        paths = write_extension(out, result.extended, result.named, result.depth_sigma_m)
        return write_paired_report(out, analysis, result, source, paths)
    from trtm_bench.gap.report import write_unpaired_report
    from trtm_bench.gap.unpaired import UnpairedAnalysis

    analysis = UnpairedAnalysis(measured, base, n_sim=n_sim, grid_n=min(grid_n, 5), image_px=image_px, alpha=alpha,
                                seed=seed, causes=causes, device=device, progress=progress, ranges=ranges)
    result = analysis.run()
    paths = write_extension(out, result.extended, result.named)
    return write_unpaired_report(out, result, source, analysis.meas, analysis.sim.observed(result.base), paths)
