"""Fig. 5 drawn: (a) dual-arm flips, bars per target and method with their bootstrap 95 % intervals,
(b) single-arm flattening, coverage per drag; the paper's values as hollow markers.

The table behind it (what the trials' summaries say, `manip.fig5.fig5_table`) is the manipulation
side's; this module draws it and writes the PNG and the CSV.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pandas as pd

from trtm_bench.io import atomic_write_bytes, atomic_write_text
from trtm_bench.manip.fig5 import DUAL_METHODS, PANEL_A_TARGETS, PAPER, SINGLE_METHODS, fig5_table

TARGET_COLOURS = {"flat": "#d62728", "triangle": "#1f77b4", "rectangle": "#2ca02c"}


def draw(table: pd.DataFrame):
    """The two-panel figure of a `manip.fig5` table (a matplotlib Figure)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_a, ax_b) = plt.subplots(1, 2, figsize=(11, 4.2), gridspec_kw={"width_ratios": [1.3, 1]})
    a = table[(table.panel == "a") & (table.tier == "all")]
    width = 0.8 / max(len(DUAL_METHODS), 1)
    for t, target in enumerate(PANEL_A_TARGETS):
        present = [m for m in DUAL_METHODS if len(a[(a.target == target) & (a.method == m)])]
        for k, method in enumerate(present):
            r = a[(a.target == target) & (a.method == method)].iloc[0]
            x = t + (k - (len(present) - 1) / 2) * width
            err = np.array([[r["mean"] - r["ci_low"]], [r["ci_high"] - r["mean"]]])
            ax_a.bar(x, r["mean"], width * 0.9, color=TARGET_COLOURS[target], alpha=max(0.2, 1.0 - 0.16 * k),
                     yerr=np.nan_to_num(err), capsize=3, edgecolor="k", linewidth=0.5)
            ax_a.text(x, 2, f"{DUAL_METHODS[method]} (n={int(r['n'])})", rotation=90, ha="center", va="bottom",
                      fontsize=7)
            paper = PAPER.get(("a", target, method))
            if paper:
                ax_a.plot(x, paper[0], marker="D", mfc="none", mec="k", ms=7, ls="none",
                          label="paper's value" if t == k == 0 else None)
    if ax_a.get_legend_handles_labels()[0]:  # a legend only where a paper marker is labelled
        ax_a.legend(fontsize=8, loc="upper right")
    ax_a.set_xticks(range(len(PANEL_A_TARGETS)))
    ax_a.set_xticklabels(["flat\n(coverage, 2 flips)", "triangle\n(similarity, 1 flip)",
                          "rectangle\n(similarity, 1 flip)"])
    ax_a.set_ylim(0, 105)
    ax_a.set_ylabel("%")
    ax_a.set_title("a) dual-arm flips (bars: simulated, 95% bootstrap CI; hollow: paper)", fontsize=9)

    b = table[(table.panel == "b") & (table.tier == "all")]
    for method, colour in (("ours", "#ff7f0e"), ("vcd", "#7f7f7f")):
        rows = b[b.method == method].sort_values("step")
        if not len(rows):
            continue
        ax_b.plot(rows.step, rows["mean"], marker="o", color=colour, label=SINGLE_METHODS[method])
        ax_b.fill_between(rows.step, rows.ci_low, rows.ci_high, color=colour, alpha=0.2)
        paper = PAPER.get(("b", "flat", method))
        if paper:
            ax_b.plot(rows.step.max(), paper[0], marker="D", mfc="none", mec=colour, ms=8, ls="none",
                      label=f"{SINGLE_METHODS[method]}, paper")
    ax_b.set_xlabel("drags")
    ax_b.set_ylabel("coverage %")
    ax_b.set_xticks(range(5))
    ax_b.set_ylim(0, 105)
    ax_b.legend(fontsize=8, loc="lower right")
    ax_b.set_title("b) single-arm flattening", fontsize=9)
    fig.tight_layout()
    return fig


def make_fig5(trials: str | Path, out_png: str | Path, out_csv: str | Path,
              base_table: str | Path | None = None) -> pd.DataFrame:
    """Write Fig. 5 (PNG) and the table behind it (CSV) atomically; returns the table's `all`-tier rows.

    `base_table`: an earlier Fig. 5 CSV whose bars and curves are kept where `trials` has no summary
    of the same (panel, target, method) (`manip.fig5.fig5_table`).
    """
    table = fig5_table(trials, base_table)
    atomic_write_text(out_csv, table.to_csv(index=False, float_format="%.3f"))
    fig = draw(table)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=150)
    atomic_write_bytes(out_png, buf.getvalue())
    import matplotlib.pyplot as plt

    plt.close(fig)
    cols = ["panel", "target", "method", "step", "mean", "ci_low", "ci_high", "n", "n_broken", "paper"]
    return table[table.tier == "all"][cols]
