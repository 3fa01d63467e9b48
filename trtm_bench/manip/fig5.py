"""Fig. 5 regenerated from simulated trials: (a) dual-arm flips, (b) single-arm flattening.

Reads the `summary.json` of each trial folder under `trials/`:
`dual_arm/<target>/<method>/` with method gt (Simu-GT), re (Simu-RE), gt-rollout / re-rollout (the
rollout extension of ours on either mesh, `policies.RolloutQueryingPolicy`), value-net (Simu-VA) or
random (the floor), and `single_arm/<policy>/` with policy ours or vcd. Missing folders are left
out of the figure (and listed in the log), so a partial run still draws what it has.

The paper's reported values are drawn beside as hollow markers (`PAPER`): they are the paper's
numbers, mostly from the real robot, and are there for reference, not as what this simulator should
reproduce bar for bar.
"""

from __future__ import annotations

import io
import json
import logging
from pathlib import Path

import numpy as np
import pandas as pd

from trtm_bench.io import atomic_write_bytes, atomic_write_text

log = logging.getLogger(__name__)

DUAL_METHODS = {"gt": "Simu-GT", "re": "Simu-RE", "gt-rollout": "Simu-GT + rollouts", "re-rollout": "Simu-RE + rollouts",
                "value-net": "Simu-VA", "random": "Random pair"}
SINGLE_METHODS = {"ours": "Ours (drag)", "vcd": "VCD-style"}
TARGET_COLOURS = {"flat": "#d62728", "triangle": "#1f77b4", "rectangle": "#2ca02c"}
# (panel, target or "flat", method) -> (value %, where the paper reports it)
PAPER: dict[tuple[str, str, str], tuple[float, str]] = {
    ("a", "flat", "gt"): (97.6, "Sec. V-B: flat coverage within two flips"),
    ("a", "flat", "value-net"): (78.3, "Sec. V-B: FlingBot value network, real"),
    ("a", "triangle", "gt"): (90.8, "Sec. V-B: Simu-GT"),
    ("a", "triangle", "re"): (84.5, "Sec. V-B: Real-RE"),
    ("a", "rectangle", "gt"): (89.3, "Sec. V-B: Simu-GT"),
    ("a", "rectangle", "re"): (82.3, "Sec. V-B: Real-RE"),
    ("b", "flat", "ours"): (84.4, "project website: real single-arm after 4 drags, mean of 92.3 / 82.3 / 78.5"),
}


def _summary(path: Path) -> dict | None:
    f = path / "summary.json"
    if not f.exists():
        log.info("fig5: no %s, left out", f)
        return None
    try:
        return json.loads(f.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{f}: not a readable trial summary ({exc})") from exc


# The columns of a Fig. 5 table, in order (what `collect_table` writes and `read_table` checks).
TABLE_COLUMNS = ("panel", "target", "method", "step", "tier", "metric", "mean", "ci_low", "ci_high", "n", "n_broken",
                 "paper", "paper_source")


def collect_table(trials: str | Path) -> pd.DataFrame:
    """One row per (panel, target, method, step, tier): mean, interval, n and the paper's value (%)."""
    trials = Path(trials)
    rows = []

    def add(panel: str, target: str, method: str, summary: dict, key: str, step: int) -> None:
        for tier, entry in summary["tiers"].items():
            m = entry.get(key) or {}
            paper = PAPER.get((panel, target, method), (np.nan, ""))
            rows.append({"panel": panel, "target": target, "method": method, "step": step, "tier": tier,
                         "metric": key.rsplit("_", 1)[0], "mean": _pct(m.get("mean")),
                         "ci_low": _pct(m.get("ci_low")), "ci_high": _pct(m.get("ci_high")),
                         "n": entry.get("n"), "n_broken": entry.get("n_broken"),
                         "paper": paper[0] if tier == "all" and step == _final(summary) else np.nan,
                         "paper_source": paper[1] if tier == "all" and step == _final(summary) else ""})

    for target in TARGET_COLOURS:
        for method in DUAL_METHODS:
            s = _summary(trials / "dual_arm" / target / method)
            if s is not None:
                add("a", target, method, s, s["final"], _final(s))
    for method in SINGLE_METHODS:
        s = _summary(trials / "single_arm" / method)
        if s is not None:
            for step in range(_final(s) + 1):
                add("b", "flat", method, s, f"coverage_{step}", step)
    return pd.DataFrame(rows, columns=list(TABLE_COLUMNS))


def _final(summary: dict) -> int:
    return int(summary["final"].rsplit("_", 1)[1])


def _pct(v) -> float:
    return float("nan") if v is None else 100.0 * float(v)


def draw(table: pd.DataFrame):
    """The two-panel figure of a `collect_table` table."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_a, ax_b) = plt.subplots(1, 2, figsize=(11, 4.2), gridspec_kw={"width_ratios": [1.3, 1]})
    a = table[(table.panel == "a") & (table.tier == "all")]
    width = 0.8 / max(len(DUAL_METHODS), 1)
    for t, target in enumerate(TARGET_COLOURS):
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
    ax_a.legend(fontsize=8, loc="upper right")
    ax_a.set_xticks(range(len(TARGET_COLOURS)))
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


def read_table(path: str | Path) -> pd.DataFrame:
    """A Fig. 5 table written by `make_fig5` (its CSV), checked for the columns it needs."""
    path = Path(path)
    try:
        table = pd.read_csv(path, keep_default_na=True)
    except (OSError, pd.errors.ParserError, pd.errors.EmptyDataError) as exc:
        raise ValueError(f"{path}: not a readable Fig. 5 table ({exc})") from exc
    missing = [c for c in TABLE_COLUMNS if c not in table.columns]
    if missing:
        raise ValueError(f"{path}: not a Fig. 5 table, missing column(s) {missing}; expected {list(TABLE_COLUMNS)}")
    table["paper_source"] = table["paper_source"].fillna("")
    return table[list(TABLE_COLUMNS)]


def make_fig5(trials: str | Path, out_png: str | Path, out_csv: str | Path,
              base_table: str | Path | None = None) -> pd.DataFrame:
    """Write Fig. 5 (PNG) and the table behind it (CSV) atomically; returns the table's `all`-tier rows.

    `base_table`: an earlier Fig. 5 CSV whose bars and curves are kept where `trials` has no summary
    of the same (panel, target, method), so new runs can be added to a figure whose other trials are
    no longer at hand.
    """
    table = collect_table(trials)
    if base_table is not None:
        base = read_table(base_table)
        have = set(map(tuple, table[["panel", "target", "method"]].values))
        kept = base[[tuple(k) not in have for k in base[["panel", "target", "method"]].values]]
        table = pd.concat([kept, table], ignore_index=True) if len(table) else kept.reset_index(drop=True)
        order = {"panel": {"a": 0, "b": 1}, "target": {t: k for k, t in enumerate(TARGET_COLOURS)},
                 "method": {m: k for k, m in enumerate([*DUAL_METHODS, *SINGLE_METHODS])}}
        table = table.sort_values(["panel", "target", "method", "step"], kind="stable",
                                  key=lambda c: c.map(order[c.name]) if c.name in order else c).reset_index(drop=True)
    if table.empty:
        raise ValueError(f"{trials}: no trial summaries found (expected dual_arm/<target>/<method>/summary.json "
                         "or single_arm/<policy>/summary.json)")
    atomic_write_text(out_csv, table.to_csv(index=False, float_format="%.3f"))
    fig = draw(table)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=150)
    atomic_write_bytes(out_png, buf.getvalue())
    import matplotlib.pyplot as plt

    plt.close(fig)
    cols = ["panel", "target", "method", "step", "mean", "ci_low", "ci_high", "n", "n_broken", "paper"]
    return table[table.tier == "all"][cols]
