"""The data of Fig. 5 from simulated trials: (a) dual-arm flips, (b) single-arm flattening.

`fig5_table` reads the `summary.json` of each trial folder under `trials/`:
`dual_arm/<target>/<method>/` with method gt (Simu-GT), re (Simu-RE), gt-rollout / re-rollout (the
rollout extension of ours on either mesh, `policies.RolloutQueryingPolicy`), value-net (Simu-VA) or
random (the floor), and `single_arm/<policy>/` with policy ours or vcd. Missing folders are left
out of the table (and listed in the log), so a partial run still draws what it has. The figure and
its files are `report.fig5`'s.

The paper's reported values are drawn beside as hollow markers (`PAPER`): they are the paper's
numbers, mostly from the real robot, and are there for reference, not as what this simulator should
reproduce bar for bar.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
import pandas as pd

from trtm_bench.errors import InputError

log = logging.getLogger(__name__)

DUAL_METHODS = {"gt": "Simu-GT", "re": "Simu-RE", "gt-rollout": "Simu-GT + rollouts", "re-rollout": "Simu-RE + rollouts",
                "value-net": "Simu-VA", "random": "Random pair"}
SINGLE_METHODS = {"ours": "Ours (drag)", "vcd": "VCD-style"}
# Panel a's targets, left to right.
PANEL_A_TARGETS = ("flat", "triangle", "rectangle")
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
        raise InputError(f"{f}: not a readable trial summary ({exc})") from exc


# The columns of a Fig. 5 table, in order (what `collect_table` writes and `read_table` checks).
TABLE_COLUMNS = ("panel", "target", "method", "step", "tier", "metric", "mean", "ci_low", "ci_high", "n", "n_broken",
                 "paper", "paper_source")


def collect_table(trials: str | Path) -> pd.DataFrame:
    """One row per (panel, target, method, step, tier): mean, interval, n and the paper's value (%)."""
    trials = Path(trials)
    rows = []

    def add(panel: str, target: str, method: str, summary: dict, key: str, step: int) -> None:
        """One row per tier of `summary` for metric `key` at `step`: mean and interval in %, and the
        paper's value (%) on the final step's row over all tiers."""
        for tier, entry in summary["tiers"].items():
            m = entry.get(key) or {}
            paper = PAPER.get((panel, target, method), (np.nan, ""))
            rows.append({"panel": panel, "target": target, "method": method, "step": step, "tier": tier,
                         "metric": key.rsplit("_", 1)[0], "mean": _pct(m.get("mean")),
                         "ci_low": _pct(m.get("ci_low")), "ci_high": _pct(m.get("ci_high")),
                         "n": entry.get("n"), "n_broken": entry.get("n_broken"),
                         "paper": paper[0] if tier == "all" and step == _final(summary) else np.nan,
                         "paper_source": paper[1] if tier == "all" and step == _final(summary) else ""})

    for target in PANEL_A_TARGETS:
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


def read_table(path: str | Path) -> pd.DataFrame:
    """A Fig. 5 table written by `report.fig5.make_fig5` (its CSV), checked for the columns it needs."""
    path = Path(path)
    try:
        table = pd.read_csv(path, keep_default_na=True)
    except (OSError, pd.errors.ParserError, pd.errors.EmptyDataError) as exc:
        raise InputError(f"{path}: not a readable Fig. 5 table ({exc})") from exc
    missing = [c for c in TABLE_COLUMNS if c not in table.columns]
    if missing:
        raise InputError(f"{path}: not a Fig. 5 table, missing column(s) {missing}; expected {list(TABLE_COLUMNS)}")
    table["paper_source"] = table["paper_source"].fillna("")
    return table[list(TABLE_COLUMNS)]


def fig5_table(trials: str | Path, base_table: str | Path | None = None) -> pd.DataFrame:
    """The table behind Fig. 5 (`collect_table` of `trials`), rows in panel, target, method, step order.

    `base_table`: an earlier Fig. 5 CSV whose bars and curves are kept where `trials` has no summary
    of the same (panel, target, method), so new runs can be added to a figure whose other trials are
    no longer at hand. A table with no row at all is an error naming `trials`.
    """
    table = collect_table(trials)
    if base_table is not None:
        base = read_table(base_table)
        have = set(map(tuple, table[["panel", "target", "method"]].values))
        kept = base[[tuple(k) not in have for k in base[["panel", "target", "method"]].values]]
        table = pd.concat([kept, table], ignore_index=True) if len(table) else kept.reset_index(drop=True)
        order = {"panel": {"a": 0, "b": 1}, "target": {t: k for k, t in enumerate(PANEL_A_TARGETS)},
                 "method": {m: k for k, m in enumerate([*DUAL_METHODS, *SINGLE_METHODS])}}
        table = table.sort_values(["panel", "target", "method", "step"], kind="stable",
                                  key=lambda c: c.map(order[c.name]) if c.name in order else c).reset_index(drop=True)
    if table.empty:
        raise InputError(f"{trials}: no trial summaries found (expected dual_arm/<target>/<method>/summary.json "
                         "or single_arm/<policy>/summary.json)")
    return table
