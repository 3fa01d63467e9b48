"""The gap report: `gap.md` (what is wrong, why, what was changed, what it gained), `gap.json`, PNG figures."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from trtm_bench.gap.causes import make_causes
from trtm_bench.gap.fit import GapResult, PairedAnalysis
from trtm_bench.gap.statistics import STATISTICS
from trtm_bench.gap.unpaired import UnpairedResult
from trtm_bench.io import atomic_write_bytes, atomic_write_json, atomic_write_text


def _fig_bytes(fig) -> bytes:
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    return buf.getvalue()


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _fmt(v: float) -> str:
    return f"{v:.4g}" if isinstance(v, float) and math.isfinite(v) else str(v)


def _ranking_figure(names: list[str], gains: list[float], lows: list[float], highs: list[float], title: str,
                    unit: str) -> bytes:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.5, 0.35 * len(names) + 1.2))
    y = np.arange(len(names))[::-1]
    g = np.array(gains); lo = np.array(lows); hi = np.array(highs)
    ax.barh(y, g, color=["tab:green" if l > 0 else "tab:gray" for l in lo])
    ax.errorbar(g, y, xerr=[np.maximum(g - lo, 0), np.maximum(hi - g, 0)], fmt="none", ecolor="k", capsize=3)
    ax.axvline(0, color="k", lw=0.8)
    ax.set_yticks(y, names)
    ax.set_xscale("symlog", linthresh=1.0)
    ax.set_xlabel(f"held-out gain ({unit}); green: significant (Bonferroni)")
    ax.set_title(title)
    out = _fig_bytes(fig); plt.close(fig)
    return out


def _paired_residual_figure(analysis: PairedAnalysis, result: GapResult) -> bytes:
    """Residuals against the covariates that betray each cause, baseline vs extended (held-out)."""
    plt = _plt()
    fig, axes = plt.subplots(2, 3, figsize=(13, 7))
    sc, obs = analysis.score_test, analysis.obs_test
    for spec, label, color in ((result.base, "baseline", "tab:red"), (result.extended, "extended", "tab:blue")):
        pred = analysis.sim_test.run(spec)
        h = sc.rendered(pred)
        resid, _ = sc.depth_terms(h, spec)
        both = np.isfinite(resid)
        meas = obs.heights
        # 1 residual vs measured height (scale, offset, thickness ~ layers)
        _binned(axes[0, 0], meas[both], resid[both], color, label)
        # 2 residual vs image x and y (tilt)
        _binned(axes[0, 1], sc.xy[..., 0][both], resid[both], color, label + " (x)")
        _binned(axes[0, 1], sc.xy[..., 1][both], resid[both], color, label + " (y)", ls="--")
        # 3 |residual| vs distance from camera (depth-dependent noise)
        dist = sc.cam_h[:, None, None] - np.where(np.isfinite(meas), meas, 0.0)
        _binned(axes[0, 2], dist[both], np.abs(resid[both]), color, label)
        # 4 track residual vs frame (air drag, slip, stretch: fall and hang times)
        fr, er = [], []
        for e, m, p in zip([analysis.measured.episodes[i] for i in analysis.test], obs.tracks, pred.tracks):
            if len(m):
                fr.append(np.repeat(e.track_frames, m.shape[1])); er.append(np.linalg.norm(m - p, axis=-1).ravel())
        if fr:
            _binned(axes[1, 0], np.concatenate(fr) * analysis.measured.frame_dt, np.concatenate(er), color, label)
        # 5 keypoint error vs grid distance from the grasp (slip, stretch)
        dg, ek = [], []
        tmpl = analysis.measured.template
        for i, e in zip(range(len(analysis.test)), [analysis.measured.episodes[j] for j in analysis.test]):
            g = int(e.trajectory.vertices[0, 0, 0])
            rest = tmpl.vertices_rest
            dg.append(np.linalg.norm(rest[tmpl.keypoints] - rest[g], axis=-1))
            ek.append(np.linalg.norm(obs.keypoints[i] - pred.vertices[i, tmpl.keypoints], axis=-1))
        _binned(axes[1, 1], np.concatenate(dg), np.concatenate(ek), color, label)
        # 6 per-episode NLL
        axes[1, 2].plot(sc.nll(pred, spec), "o-", color=color, label=label)
    titles = ["depth residual vs measured height", "depth residual vs image position", "|depth residual| vs distance",
              "track error vs time", "keypoint error vs distance from grasp", "NLL per held-out episode"]
    xl = ["height (m)", "x / y from image centre (m)", "distance from camera (m)", "time (s)", "rest distance (m)",
          "held-out episode"]
    yl = ["residual (m)", "residual (m)", "|residual| (m)", "error (m)", "error (m)", "nats"]
    for ax, t, x, y in zip(axes.ravel(), titles, xl, yl):
        ax.set_title(t, fontsize=10); ax.set_xlabel(x); ax.set_ylabel(y); ax.legend(fontsize=7)
    axes[1, 2].set_yscale("symlog")
    fig.tight_layout()
    out = _fig_bytes(fig); plt.close(fig)
    return out


def _binned(ax, x: np.ndarray, y: np.ndarray, color: str, label: str, bins: int = 12, ls: str = "-") -> None:
    if not len(x):
        return
    edges = np.quantile(x, np.linspace(0, 1, bins + 1))
    edges = np.unique(edges)
    if len(edges) < 2:
        return
    idx = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, len(edges) - 2)
    centres = [x[idx == k].mean() for k in range(len(edges) - 1) if np.any(idx == k)]
    means = [y[idx == k].mean() for k in range(len(edges) - 1) if np.any(idx == k)]
    ax.plot(centres, means, ls, marker=".", color=color, label=label)


def write_paired_report(out: str | Path, analysis: PairedAnalysis, result: GapResult, source: str,
                        extension_paths: dict[str, Path]) -> dict[str, Any]:
    """Write gap.md, gap.json and the figures of a paired analysis; returns the JSON content."""
    out = Path(out)
    lib = make_causes(result.base)
    first = sorted(result.rounds[0], key=lambda f: -f.gain)
    atomic_write_bytes(out / "gap_ranking.png", _ranking_figure(
        [f.name for f in first], [f.gain for f in first], [f.gain_low for f in first], [f.gain_high for f in first],
        "single causes, round 1", "nats per held-out episode"))
    atomic_write_bytes(out / "gap_residuals.png", _paired_residual_figure(analysis, result))
    data = {
        "kind": "paired", "measured": source, "episodes": {"train": len(result.train), "test": len(result.test)},
        "alpha": result.alpha, "noise": {"depth_sigma_m": result.depth_sigma_m, "keypoint_sigma_m": result.keypoint_sigma_m},
        "named_causes": result.named,
        "fitted": {n: result.named_fit(n).to_dict()["parameters"] for n in result.named},
        "rounds": [[f.to_dict() for f in sorted(r, key=lambda f: -f.gain)] for r in result.rounds],
        "heldout_errors": result.errors,
        "extension": {k: str(v) for k, v in extension_paths.items()},
        "figures": ["gap_ranking.png", "gap_residuals.png"],
    }
    atomic_write_json(out / "gap.json", data)
    b, e = result.errors["baseline"], result.errors["extended"]
    lines = [f"# Sim-to-real gap: {source}", "",
             f"Paired analysis of {len(result.train) + len(result.test)} episodes ({len(result.train)} train, "
             f"{len(result.test)} held out); depth noise {result.depth_sigma_m * 1000:.2f} mm, keypoint noise "
             f"{result.keypoint_sigma_m * 1000:.2f} mm; significance at alpha = {result.alpha} (Bonferroni over "
             "the causes of each round, one-sided bootstrap over held-out episodes).", "",
             "## What is wrong, and why", ""]
    if result.named:
        for n in result.named:
            f = result.named_fit(n)
            pars = ", ".join(f"{p} = {_fmt(v)} {u} [{_fmt(lo)}, {_fmt(hi)}]"
                             for p, u, v, lo, hi in zip(f.parameters, f.units, f.values, f.low, f.high))
            lines.append(f"- **{n}** ({lib[n].description}; betrayed by {lib[n].betrayed_by}): {pars}; held-out gain "
                         f"{f.gain:.1f} nats/episode [{f.gain_low:.1f}, {f.gain_high:.1f}] in round {f.round}.")
    else:
        lines.append("- No candidate cause explains the gap: no held-out gain is significant.")
    lines += ["", "## What it gained (held-out episodes)", "",
              "| model | NLL / episode | depth rms (mm) | silhouette IoU | keypoint rms (mm) | track rms (mm) |",
              "|---|---|---|---|---|---|"]
    for label, x in (("baseline", b), ("extended", e)):
        lines.append(f"| {label} | {x['nll_per_episode']:.1f} | {x['depth_rms_m'] * 1000:.3f} | {x['silhouette_iou']:.3f} | "
                     f"{x['keypoint_rms_m'] * 1000:.3f} | {x['track_rms_m'] * 1000:.3f} |")
    for r, fits in enumerate(result.rounds, start=1):
        lines += ["", f"## Round {r}: every cause on top of the model so far", "",
                  "| cause | fitted | held-out gain (nats/episode) | interval | from | significant | named |",
                  "|---|---|---|---|---|---|---|"]
        for f in sorted(fits, key=lambda f: -f.gain):
            vals = ", ".join(f"{p}={_fmt(v)}" for p, v in zip(f.parameters, f.values))
            lines.append(f"| {f.name} | {vals} | {f.gain:.2f} | [{f.gain_low:.2f}, {f.gain_high:.2f}] | "
                         f"{'simulation' if f.simulated else 'screen'} | {f.significant} | {f.named} |")
    lines += ["", "## What was changed", "",
              f"- `{extension_paths['cloth_params']}`: the extended simulator parameters (`ClothParams.load`; "
              "params.yaml `generate.cloth_params`).",
              f"- `{extension_paths['extension']}`: all layers (cloth, gripper slip, sensor calibration/tilt/noise).",
              "", "![ranking](gap_ranking.png)", "", "![residuals](gap_residuals.png)", ""]
    atomic_write_text(out / "gap.md", "\n".join(lines))
    return data


def _stat_figure(result: UnpairedResult) -> bytes:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 5))
    scale = np.nanstd(result.measured_stats, axis=0)
    scale = np.where(np.isfinite(scale) & (scale > 0), scale, 1.0)
    c = result.comparisons
    y = np.arange(len(c))[::-1]
    d = np.array([x.difference for x in c]) / scale
    lo = np.array([x.low for x in c]) / scale; hi = np.array([x.high for x in c]) / scale
    ax.errorbar(d, y, xerr=[np.maximum(d - lo, 0), np.maximum(hi - d, 0)], fmt="o", capsize=3,
                color="k", ecolor="gray")
    for yi, x in zip(y, c):
        if x.significant:
            ax.plot([d[len(c) - 1 - yi]], [yi], "o", color="tab:red")
    ax.axvline(0, color="k", lw=0.8)
    ax.set_yticks(y, [x.statistic for x in c])
    ax.set_xlabel("measured - simulated, in measured standard deviations (95 % bootstrap); red: Holm p < 0.05")
    ax.set_title("image statistics, measured vs simulated")
    out = _fig_bytes(fig); plt.close(fig)
    return out


def _examples_figure(measured: np.ndarray, simulated: np.ndarray, n: int = 4) -> bytes:
    plt = _plt()
    fig, axes = plt.subplots(2, n, figsize=(2.6 * n, 5.4))
    vmax = 0.05
    for row, (stack, label) in enumerate(((measured, "measured"), (simulated, "simulated"))):
        for k in range(n):
            ax = axes[row, k]
            if k < len(stack):
                ax.imshow(np.where(np.isfinite(stack[k]), stack[k], np.nan), vmin=0, vmax=vmax, cmap="viridis")
            ax.set_axis_off(); ax.set_title(f"{label} {k}", fontsize=9)
    fig.suptitle("heights above the table, 0-50 mm")
    out = _fig_bytes(fig); plt.close(fig)
    return out


def write_unpaired_report(out: str | Path, result: UnpairedResult, source: str, measured_heights: np.ndarray,
                          simulated_heights: np.ndarray, extension_paths: dict[str, Path],
                          extra_lines: list[str] | None = None) -> dict[str, Any]:
    """Write gap.md, gap.json and the figures of an unpaired analysis; returns the JSON content."""
    out = Path(out)
    lib = make_causes(result.base)
    atomic_write_bytes(out / "gap_statistics.png", _stat_figure(result))
    atomic_write_bytes(out / "gap_examples.png", _examples_figure(measured_heights, simulated_heights))
    atomic_write_bytes(out / "gap_ranking.png", _ranking_figure(
        [f.name for f in result.fits], [f.gain for f in result.fits], [f.gain_low for f in result.fits],
        [f.gain_high for f in result.fits], "causes fitted to the distribution", "discrepancy units"))
    data = {"kind": "unpaired", "measured": source, "images": {"measured": result.n_measured,
                                                               "simulated": result.n_simulated},
            "image_px": result.image_px, "alpha": result.alpha, "named_causes": result.named,
            "statistics": [c.to_dict() for c in result.comparisons], "causes": [f.to_dict() for f in result.fits],
            "extension": {k: str(v) for k, v in extension_paths.items()},
            "figures": ["gap_statistics.png", "gap_examples.png", "gap_ranking.png"], **result.extras}
    atomic_write_json(out / "gap.json", data)
    sig = [c for c in result.comparisons if c.significant]
    lines = [f"# Sim-to-real gap: {source}", "",
             f"Unpaired analysis: {result.n_measured} measured images against {result.n_simulated} simulated and "
             f"rendered with the current model, compared at {result.image_px} px through {len(STATISTICS)} image "
             "statistics (permutation tests, Holm-corrected; bootstrap 95 % intervals of the difference of means).",
             "", "## Where simulation and measurement disagree", ""]
    if sig:
        for c in sig:
            lines.append(f"- **{c.statistic}**: measured {_fmt(c.measured_mean)}, simulated {_fmt(c.simulated_mean)} "
                         f"(difference {_fmt(c.difference)} [{_fmt(c.low)}, {_fmt(c.high)}], Holm p = {c.p_holm:.3g}).")
    else:
        lines.append("- No statistic differs significantly after Holm's correction.")
    lines += ["", "| statistic | measured | simulated | difference [95 %] | p | Holm p |", "|---|---|---|---|---|---|"]
    for c in result.comparisons:
        lines.append(f"| {c.statistic} | {_fmt(c.measured_mean)} | {_fmt(c.simulated_mean)} | {_fmt(c.difference)} "
                     f"[{_fmt(c.low)}, {_fmt(c.high)}] | {c.p_value:.3g} | {c.p_holm:.3g} |")
    lines += ["", "## Which cause explains it", ""]
    if result.named:
        f = result.fits[0]
        lines.append(f"- **{f.name}** ({lib[f.name].description}): " + ", ".join(
            f"{p} = {_fmt(v)} {u}" for p, u, v in zip(f.parameters, f.units, f.values)) +
            f"; held-out gain {f.gain:.2f} [{f.gain_low:.2f}, {f.gain_high:.2f}].")
    else:
        lines.append("- No cause gives a significant held-out gain: with this many images the analysis cannot "
                     "name a cause (which is not evidence that the model is right).")
    lines += ["", "| cause | fitted | train gain | held-out gain | interval (Bonferroni) | significant |",
              "|---|---|---|---|---|---|"]
    for f in result.fits:
        vals = ", ".join(f"{p}={_fmt(v)}" for p, v in zip(f.parameters, f.values))
        lines.append(f"| {f.name} | {vals} | {f.train_gain:.2f} | {f.gain:.2f} | [{f.gain_low:.2f}, {f.gain_high:.2f}] "
                     f"| {f.significant} |")
    lines += extra_lines or []
    lines += ["", "## What was changed", "",
              f"- `{extension_paths['cloth_params']}` and `{extension_paths['extension']}` "
              + ("carry the fitted extension." if result.named else "carry the unchanged model (nothing was named)."),
              "", "![statistics](gap_statistics.png)", "", "![examples](gap_examples.png)", "",
              "![ranking](gap_ranking.png)", ""]
    atomic_write_text(out / "gap.md", "\n".join(lines))
    return data
