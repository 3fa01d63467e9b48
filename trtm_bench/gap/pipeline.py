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
            max_causes: int = 3, progress: bool = True, strain_bound: float | None = None) -> dict[str, Any]:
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
    """
    from trtm_bench.gap.forward import STRAIN_BOUND
    from trtm_bench.gap.extend import write_extension
    from trtm_bench.gap.measured import load_measured

    measured = load_measured(measured_dir)
    out = Path(out)
    source = str(measured_dir)
    if measured.kind == "paired":
        from trtm_bench.gap.fit import PairedAnalysis
        from trtm_bench.gap.report import write_paired_report

        analysis = PairedAnalysis(measured, grid_n=grid_n, alpha=alpha, seed=seed, causes=causes, device=device,
                                  max_causes=max_causes, progress=progress,
                                  strain_bound=STRAIN_BOUND if strain_bound is None else strain_bound)
        result = analysis.run()
        paths = write_extension(out, result.extended, result.named, result.depth_sigma_m)
        return write_paired_report(out, analysis, result, source, paths)
    from trtm_bench.gap.report import write_unpaired_report
    from trtm_bench.gap.unpaired import UnpairedAnalysis

    analysis = UnpairedAnalysis(measured, n_sim=n_sim, grid_n=min(grid_n, 5), image_px=image_px, alpha=alpha,
                                seed=seed, causes=causes, device=device, progress=progress)
    result = analysis.run()
    paths = write_extension(out, result.extended, result.named)
    return write_unpaired_report(out, result, source, analysis.meas, analysis.sim.observed(result.base), paths)
