"""Calibration report: simulated cloth sets against measured final meshes, per half of the target.

`write_calibration_report` writes `calibration.json` (everything `gap.calibration.calibration_comparison`
returns, per-cloth values included), `calibration.md` (the energy tests, then one table per set with
every statistic against both halves), `calibration_hist.png` (one panel per statistic: the
target's halves beside each set) and `calibration_strain_turn.png` (edge strain by the turning angle
of the grid line across the edge, every group), atomically. `run_calibration_compare` reads the folders and does it all.
"""

from __future__ import annotations

import io
import math
from pathlib import Path
from typing import Any

import numpy as np

from trtm_bench.gap.calibration import (SHORT_STRAIN, STATISTICS, calibration_comparison, read_simulated,
                                        same_cloth)
from trtm_bench.io import atomic_write_bytes, atomic_write_json, atomic_write_text

FILES = {"json": "calibration.json", "markdown": "calibration.md", "figure": "calibration_hist.png",
         "strain_figure": "calibration_strain_turn.png"}
HALVES = ("fit", "held")


def _jsonable(obj: Any) -> Any:
    """`obj` with numpy scalars as Python numbers and non-finite floats as null (strict JSON)."""
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, np.integer):
        return int(obj)
    return obj


def _num(v: float | None) -> str:
    if v is None or not math.isfinite(v):
        return "-"
    if v == 0:
        return "0"
    return f"{v:.3g}" if abs(v) >= 1e-3 else f"{v:.2e}"


def _p(v: float | None) -> str:
    if v is None or not math.isfinite(v):
        return "-"
    return f"{v:.2g}" if v >= 1e-3 else f"{v:.1e}"


def _interval(d: dict[str, Any]) -> str:
    return f"{_num(d['mean'])} [{_num(d['ci_low'])}, {_num(d['ci_high'])}]"


def calibration_markdown(result: dict[str, Any]) -> str:
    """`calibration_comparison`'s result as markdown: the energy tests, then every statistic per set."""
    target = result["target"]
    n_fit, n_held = len(result["halves"]["fit"]), len(result["halves"]["held"])
    lines = [f"# Simulated cloths against {target}", ""]
    if result.get("source"):
        lines += [f"Target: {result['source']}.", ""]
    lines += [f"Cloth {result['template']}; the target's {n_fit + n_held} meshes split (seed {result['seed']}) into a "
              f"fit half ({n_fit}) and a held-out half ({n_held}). Means with percentile bootstrap 95% intervals "
              f"({result['n_boot']} resamples), difference = simulated - target (each set resampled on its own), "
              f"two-sided Mann-Whitney p (Holm over the {len(STATISTICS)} statistics in brackets).", "",
              "## Energy test of the statistic vectors", "",
              f"Energy distance of the per-cloth vectors of all {len(STATISTICS)} statistics, each divided by its sd "
              f"over the target half; permutation p-value ({result['n_perm']} seeded relabellings).", "",
              "The last two columns repeat the test without the edge-strain statistics "
              f"({', '.join(result.get('shape_statistics') or [])}): the shape of the cloths apart from their "
              "edge lengths.", "",
              "| set | n | target half | n target | energy distance | p | without edge strains | p |",
              "|---|---|---|---|---|---|---|---|"]
    ref = result["target_halves_energy"]
    lines.append(f"| {target} held-out half (reference) | {ref['n_a']} | fit | {ref['n_b']} | "
                 f"{_num(ref['distance'])} | {_p(ref['p_value'])} | - | - |")
    for name, entry in result["sets"].items():
        for half in HALVES:
            e = entry["halves"][half]["energy"]
            es = entry["halves"][half].get("energy_shape") or {}
            lines.append(f"| {name} | {entry['n']} | {half} | {e['n_b']} | {_num(e['distance'])} | "
                         f"{_p(e['p_value'])} | {_num(es.get('distance'))} | {_p(es.get('p_value'))} |")
    mixes = {name: entry["tier_mix"] for name, entry in result["sets"].items() if entry.get("tier_mix")}
    if mixes:
        goal = ("coverage", "top_mm", "mean_height_mm")
        lines += ["", "## Tier mix fitted on the fit half", "",
                  "The tier proportions (simplex grid) whose subsample (the first cloths of each tier) is nearest "
                  "the fit half by the energy distance of the shape statistics; tested on the held-out half only. "
                  "Means on the held-out half: subsample against target.", "",
                  "| set | proportions | n | energy (fit, shape) | p held | p held, without edge strains | "
                  + " | ".join(goal) + " |",
                  "|---|---|---|---|---|---|" + "---|" * len(goal)]
        for name, mix in mixes.items():
            held = mix["held"]
            by = {c["statistic"]: c for c in held["statistics"]}
            props = ", ".join(f"{t} {w:.1f}" for t, w in mix["weights"].items())
            cells = [name, props, str(len(mix["indices"])), _num(mix["distance"]), _p(held["energy"]["p_value"]),
                     _p(held["energy_shape"]["p_value"])]
            cells += [f"{_num(by[g]['simulated']['mean'])} vs {_num(by[g]['target']['mean'])}" for g in goal if g in by]
            lines.append("| " + " | ".join(cells) + " |")
    by_turn = result.get("strain_by_turn") or {}
    if by_turn:
        groups = list(by_turn)
        bins = [f"{b['turn_deg'][0]:g}-{b['turn_deg'][1]:g}" for b in by_turn[groups[0]]]
        lines += ["", "## Where the edges are short", "",
                  "Every edge with a neighbour edge on either side along its grid line, binned by how far the line "
                  "turns across it (the angle between the edge before and the edge after, degrees). Per cloth: the "
                  "edges' mean strain in the bin and the share of them shorter than "
                  f"{-100 * SHORT_STRAIN:g} %; means over the cloths with bootstrap 95% intervals. A cloth that "
                  "folds within an edge (finer than its grid) shortens the edge where the line turns; one that "
                  "folds only at its vertices keeps its edge lengths at every turn.", "",
                  "| turn, deg | " + " | ".join(f"{g}: strain" for g in groups) + " | "
                  + " | ".join(f"{g}: short" for g in groups) + " |",
                  "|---|" + "---|" * (2 * len(groups))]
        for k, label in enumerate(bins):
            cells = [label] + [_interval(by_turn[g][k]["strain"]) for g in groups]
            cells += [_num(by_turn[g][k]["short"]["mean"]) for g in groups]
            lines.append("| " + " | ".join(cells) + " |")
    for name, entry in result["sets"].items():
        lines += ["", f"## {name} ({entry['n']} cloths)", "",
                  "| statistic | simulated | target fit | diff (fit) | p fit | target held | diff (held) | p held |",
                  "|---|---|---|---|---|---|---|---|"]
        by_half = {h: {c["statistic"]: c for c in entry["halves"][h]["statistics"]} for h in HALVES}
        for stat in STATISTICS:
            fit, held = by_half["fit"][stat], by_half["held"][stat]
            cells = [stat, _interval(fit["simulated"])]
            for c in (fit, held):
                lo, hi = c["difference_interval"]
                cells += [_interval(c["target"]), f"{_num(c['difference'])} [{_num(lo)}, {_num(hi)}]",
                          f"{_p(c['p_mann_whitney'])} ({_p(c['p_holm'])})"]
            lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "Statistics: " + "; ".join(f"{k}: {v}" for k, v in result["statistics"].items()) + "."]
    return "\n".join(lines) + "\n"


def calibration_figure(result: dict[str, Any]) -> bytes:
    """One panel per statistic: density histograms of the target's two halves and of each set (PNG bytes)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    values = result["values"]
    target = result["target"]
    t_all = {s: np.asarray(values[target][s], dtype=np.float64) for s in STATISTICS}
    groups = {f"{target} fit": result["halves"]["fit"], f"{target} held": result["halves"]["held"]}
    cols = 4
    rows = math.ceil(len(STATISTICS) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.5 * rows), squeeze=False)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for k, stat in enumerate(STATISTICS):
        ax = axes[k // cols, k % cols]
        series = {g: t_all[stat][idx] for g, idx in groups.items()}
        series.update({name: np.asarray(values[name][stat], dtype=np.float64) for name in result["sets"]})
        finite = [v[np.isfinite(v)] for v in series.values()]
        pooled = np.concatenate(finite) if finite else np.zeros(0)
        if pooled.size == 0:
            ax.set_title(stat, fontsize=9)
            continue
        lo, hi = float(pooled.min()), float(pooled.max())
        if np.all(pooled == np.round(pooled)) and hi - lo <= 20:
            bins = np.arange(lo - 0.5, hi + 1.5)
        else:
            bins = np.linspace(lo, hi if hi > lo else lo + 1.0, 16)
        for j, (label, v) in enumerate(series.items()):
            v = v[np.isfinite(v)]
            if not v.size:
                continue
            if j == 0:
                ax.hist(v, bins=bins, density=True, color="0.75", label=label)
            elif j == 1:
                ax.hist(v, bins=bins, density=True, histtype="step", color="0.2", linewidth=1.5, label=label)
            else:
                ax.hist(v, bins=bins, density=True, histtype="step", color=colours[(j - 2) % len(colours)],
                        linewidth=1.5, label=label)
        ax.set_title(stat, fontsize=9)
        ax.tick_params(labelsize=7)
    for k in range(len(STATISTICS), rows * cols):
        axes[k // cols, k % cols].axis("off")
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower right", fontsize=8, frameon=False)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    plt.close(fig)
    return buf.getvalue()


def strain_turn_figure(result: dict[str, Any]) -> bytes:
    """Mean edge strain (with its interval) by the turning angle of the grid line, one line per group (PNG
    bytes)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(9.0, 3.4))
    for g, bins in (result.get("strain_by_turn") or {}).items():
        centre = np.array([0.5 * (b["turn_deg"][0] + b["turn_deg"][1]) for b in bins])
        for ax, key in ((axes[0], "strain"), (axes[1], "short")):  # both in per cent
            mean, lo, hi = (100.0 * np.array([np.nan if b[key][f] is None else b[key][f] for b in bins])
                            for f in ("mean", "ci_low", "ci_high"))
            ax.errorbar(centre, mean, yerr=np.abs(np.stack([mean - lo, hi - mean])), marker="o", capsize=3, label=g)
    axes[0].set_ylabel("mean edge strain, %")
    axes[1].set_ylabel(f"edges shorter than {-100 * SHORT_STRAIN:g} %, %")
    for ax in axes:
        ax.set_xlabel("turn of the grid line across the edge, deg")
        ax.tick_params(labelsize=8)
    axes[0].legend(fontsize=7, frameon=False)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    plt.close(fig)
    return buf.getvalue()


def write_calibration_report(out: str | Path, result: dict[str, Any]) -> dict[str, Path]:
    """Write `calibration.json`, `calibration.md`, `calibration_hist.png` and `calibration_strain_turn.png`
    under `out` atomically; returns their paths by kind. Other files in `out` are left alone."""
    out = Path(out)
    paths = {kind: out / name for kind, name in FILES.items()}
    atomic_write_json(paths["json"], _jsonable(result))
    atomic_write_text(paths["markdown"], calibration_markdown(result))
    atomic_write_bytes(paths["figure"], calibration_figure(result))
    atomic_write_bytes(paths["strain_figure"], strain_turn_figure(result))
    return paths


def run_calibration_compare(simulated: dict[str, str | Path], measured: str | Path, out: str | Path, *,
                            seed: int = 0, n_perm: int | None = None, n_boot: int | None = None,
                            per_tier: int | None = None) -> dict[str, Any]:
    """Compare named generated sets (tier folders or folders of tiers; with `per_tier`, the first that many
    cloths of each tier) with a meshes folder and write the report under `out`; returns the result (see
    `gap.calibration.calibration_comparison`)."""
    from trtm_bench.data.shards import DataError
    from trtm_bench.gap.meshes import load_measured_meshes

    target = load_measured_meshes(measured)
    sets, tiers = {}, {}
    for name, folder in simulated.items():
        vertices, template, tiers[name] = read_simulated(folder, per_tier)
        if not same_cloth(template, target.template):
            raise DataError(f"{folder}: cloths of {template.name}, the meshes of {measured} are of "
                            f"{target.template.name} (expected one cloth)")
        sets[name] = vertices
    kwargs = {k: v for k, v in (("n_perm", n_perm), ("n_boot", n_boot)) if v is not None}
    target_name = Path(measured).resolve().name
    result = calibration_comparison(sets, target.vertices_m, target.template, target_name=target_name,
                                    seed=seed, tiers=tiers, **kwargs)
    result["source"] = str(target.meta.get("source") or measured)
    result["measured"] = str(measured)
    result["simulated"] = {name: str(folder) for name, folder in simulated.items()}
    result["target_names"] = target.names
    result["per_tier"] = per_tier
    result["files"] = {k: str(v) for k, v in
                       {kind: Path(out) / name for kind, name in FILES.items()}.items()}
    write_calibration_report(out, result)
    return result
