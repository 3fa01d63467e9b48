"""The gap report: `gap.md` (what is wrong, why, what was changed, what it gained), `gap.json`, PNG figures."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from trtm_bench.gap.causes import make_causes
from trtm_bench.gap.fit import CauseFit, FailureTally, GapResult, PairedAnalysis, quantity, unit_suffix
from trtm_bench.gap.forward import STRAIN_BOUND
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


def _by_gain(f) -> tuple[bool, float]:
    """Sort key: the largest held-out gain first, fits without one (not fittable) last."""
    return (not math.isfinite(f.gain), -f.gain if math.isfinite(f.gain) else 0.0)


def _interval(lo: float, hi: float, unit: str) -> str:
    return f"[{_fmt(lo)}, {_fmt(hi)}]{unit_suffix(unit)}"


def _parameters(f: CauseFit, refits: int) -> str:
    """The fitted values with units and their labelled intervals, e.g. "thickness = 0.0082 m
    ([0.0079, 0.0085] m: 16th-84th percentile, ±1 s.d., over 200 bootstrap fits)"."""
    return ", ".join(f"{quantity(p, v, u)} ({_interval(lo, hi, u)}: 16th-84th percentile, ±1 s.d., "
                     f"over {refits} bootstrap fits)"
                     for p, u, v, lo, hi in zip(f.parameters, f.units, f.values, f.low, f.high))


def _gain_confidence(result: GapResult, f: CauseFit) -> str:
    """The confidence of a round's gain intervals, 1 - 2 alpha / m (m the causes tried in the round)."""
    m = len(result.rounds[f.round - 1])
    return f"{100 * (1 - 2 * result.alpha / m):.3g} %"


def failure_summary(result: GapResult) -> dict[str, dict[str, Any]]:
    """Per cause, its failed simulations summed over the rounds it was fitted in, with the rounds
    where it was not fittable (`FailureTally.to_dict` fields)."""
    out: dict[str, dict[str, Any]] = {}
    for fits in result.rounds:
        for f in fits:
            t: FailureTally = f.failures
            row = out.setdefault(f.name, {"candidates_evaluated": 0, "candidates_excluded": 0, "simulations": 0,
                                          "failed_simulations": 0, "failed_episodes": {}, "not_fittable_in_rounds": [],
                                          "limited_by_failure_in_rounds": [], "notes": []})
            row["candidates_evaluated"] += t.candidates
            row["candidates_excluded"] += t.excluded
            row["simulations"] += t.simulations
            row["failed_simulations"] += t.failed_simulations
            for e, why in t.episodes.items():
                row["failed_episodes"].setdefault(e, why)
            if not t.fittable:
                row["not_fittable_in_rounds"].append(f.round)
            if t.limited_by_failure:
                row["limited_by_failure_in_rounds"].append(f.round)
            if t.note:
                row["notes"].append(f"round {f.round}: {t.note}")
    return out


def _failure_lines(result: GapResult, summary: dict[str, dict[str, Any]]) -> list[str]:
    sim = result.extras.get("simulation") or {}
    bound = sim.get("strain_bound", STRAIN_BOUND)
    lines = ["", "## Failed simulations", "",
             f"A simulated episode fails when the simulator reports it non-finite or exploded, or when a structural "
             f"edge is stretched by more than {bound:g} of its rest length at a track frame or at the episode's end. "
             "A candidate value resting on a failed simulation is excluded from its fit (never chosen); a cause "
             "with every candidate excluded is not fittable, and is neither scored nor named.", ""]
    base = sim.get("baseline_failed_episodes") or {}
    if base:
        lines.append(f"- The un-extended model failed on {len(base)} episode(s), so its scores there mean nothing: "
                     + "; ".join(f"{e} ({why})" for e, why in base.items()) + ".")
    any_failed = False
    for name, row in summary.items():
        if not row["failed_simulations"] and not row["candidates_excluded"] and not row["not_fittable_in_rounds"]:
            continue
        any_failed = True
        episodes = "; ".join(f"{e} ({why})" for e, why in row["failed_episodes"].items())
        text = (f"- **{name}**: {row['candidates_excluded']} of {row['candidates_evaluated']} candidate values "
                f"excluded; {row['failed_simulations']} of {row['simulations']} simulations failed"
                + (f", on episodes {episodes}" if episodes else "") + ".")
        if row["not_fittable_in_rounds"]:
            text += (" Not fittable in round(s) " + ", ".join(map(str, row["not_fittable_in_rounds"])) +
                     ": every candidate value rests on a failed simulation.")
        if row["limited_by_failure_in_rounds"]:
            text += (" Its fit in round(s) " + ", ".join(map(str, row["limited_by_failure_in_rounds"])) +
                     " lies next to an excluded value: the fit may want a value the simulation cannot reach, and its "
                     "interval stops there.")
        for note in row["notes"]:
            text += f" {note[0].upper()}{note[1:]}."
        lines.append(text)
    if not any_failed and not base:
        lines.append("- No simulation failed.")
    return lines


def _backward_lines(result: GapResult) -> list[str]:
    checks = result.extras.get("backward_pass") or []
    if not checks:
        return []
    lines = ["", "## Backward pass", "",
             "Each named cause, last named first, is removed from the final model and the held-out episodes' NLL "
             "without it minus with it (nats/episode) is compared with 0: the two-sided bootstrap interval of its "
             "mean at level alpha / (named causes); a cause whose lower bound is not above 0 is dropped.", ""]
    for c in checks:
        lines.append(f"- **{c['cause']}**: {c['reason']}.")
    return lines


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


def _adequacy_figure(adequacy: dict[str, Any], image: np.ndarray, has: np.ndarray) -> bytes:
    """Where the extended model's unexplained residual sits: the mean held-out depth residual image,
    its profile from the cloth's edge, and every episode's residual against noise and sensitivity."""
    plt = _plt()
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.3))
    shown = np.where(has, image * 1000, np.nan)
    lim = float(np.nanmax(np.abs(shown))) if has.any() else 1.0
    im = axes[0].imshow(shown, cmap="RdBu_r", vmin=-lim, vmax=lim)
    fig.colorbar(im, ax=axes[0], label="mm")
    w = adequacy.get("where") or {}
    axes[0].set_title(f"mean held-out depth residual ({w.get('pattern', 'no depth')})", fontsize=10)
    prof = w.get("edge_profile") or []
    if prof:
        axes[1].plot([p["pixels_from_edge"] for p in prof], [p["mean_abs_residual_m"] * 1000 for p in prof], "o-")
    noise = (adequacy.get("noise") or {}).get("depth_sigma_m")
    if noise:
        axes[1].axhline(noise * 1000 * math.sqrt(2 / math.pi), color="grey", ls="--", label="noise (mean |N(0, σ)|)")
        axes[1].legend(fontsize=8)
    axes[1].set_xlabel("pixels from the cloth's edge"); axes[1].set_ylabel("mean |depth residual| (mm)")
    axes[1].set_title("depth residual from the edge inwards", fontsize=10)
    eps = [e for e in adequacy.get("episodes", []) if not e.get("failed")]
    x = np.arange(len(eps))
    for k, (o, color) in enumerate((("depth", "tab:blue"), ("keypoints", "tab:orange"), ("tracks", "tab:green"))):
        vals = [e[o]["ratio"] if e[o].get("values") else np.nan for e in eps]
        axes[2].bar(x + (k - 1) * 0.27, vals, 0.27, color=color, label=o,
                    hatch=None, edgecolor=["black" if e.get("chaotic") else color for e in eps])
    axes[2].axhline(adequacy.get("material_ratio", 1.1), color="red", ls="--", lw=1, label="material ratio")
    axes[2].set_yscale("log")
    axes[2].set_xticks(x, [e["episode"] for e in eps], rotation=90, fontsize=7)
    axes[2].set_ylabel("rms residual / sqrt(noise² + spread²)")
    axes[2].set_title("held-out episodes (black edge: chaotic)", fontsize=10)
    axes[2].legend(fontsize=7)
    fig.tight_layout()
    out = _fig_bytes(fig); plt.close(fig)
    return out


def _adequacy_lines(adequacy: dict[str, Any]) -> list[str]:
    """The goodness-of-fit section of gap.md: verdict, per observable, where, which episodes, chaotic ones."""
    if not adequacy:
        return []
    src = adequacy["noise"]["source"]
    d_sigma, k_sigma = adequacy["noise"]["depth_sigma_m"], adequacy["noise"]["keypoint_sigma_m"]
    lines = ["", "## What the model cannot explain", "",
             f"Goodness of fit of the extended model on the held-out episodes: residuals standardised by the "
             f"measurement noise (depth {_mm(d_sigma)} mm, {src['depth']}; keypoints {_mm(k_sigma)} mm, "
             f"{src['keypoints']}) and by each value's sensitivity (the spread of {adequacy['ensemble']['size']} "
             f"copies of the model with every physical parameter perturbed by "
             f"{100 * adequacy['ensemble']['relative_spread']:g} %), chi-square test at alpha = {adequacy['alpha']}; "
             f"an observable is unexplained when the test rejects and its rms ratio exceeds "
             f"{adequacy['material_ratio']}.", ""]
    if adequacy["unexplained"]:
        lines.append(f"**Unexplained: yes.** The model does not fit "
                     f"{', '.join(adequacy['unexplained_observables'])} down to the noise.")
    else:
        lines.append("**Unexplained: no.** Every tested observable fits down to its noise and sensitivity.")
    lines += ["", "| observable | values | rms residual (mm) | noise (mm) | spread (mm) | ratio | chi² p-value | unexplained |",
              "|---|---|---|---|---|---|---|---|"]
    for o, r in adequacy["observables"].items():
        if not r.get("values"):
            lines.append(f"| {o} | 0 | - | - | - | - | - | not tested |")
            continue
        lines.append(f"| {o} | {r['values']} | {_mm(r['residual_rms_m'])} | {_mm(r['noise_rms_m'])} | "
                     f"{_mm(r['spread_rms_m'])} | {r['ratio']:.2f} | {r['p_value']:.2g} | {r['rejects']} |")
    w = adequacy.get("where")
    if adequacy["unexplained"] and w and "depth" in adequacy["unexplained_observables"]:
        shares = ", ".join(f"{k} {100 * v:.0f} %" for k, v in w["shares"].items())
        per = w.get("periodic") or {}
        fringe = (f"; strongest spatial frequency: period {per['period_px']:.1f} px at {per['direction_deg']:.0f} "
                  f"degrees, {100 * per['power_share']:.0f} % of its power" if w["pattern"] == "periodic" else "")
        lines += ["", f"Where the depth residual sits: {w['pattern_words']} (share of the mean residual image "
                      f"{shares}; mean {_mm(w['mean_residual_m'])} mm, rms {_mm(w['mean_residual_rms_m'])} mm{fringe})."]
    held = [e for e in adequacy["episodes"] if e.get("holds_unexplained")]
    if held:
        lines += ["", "Episodes holding the unexplained part (their own test rejects, Bonferroni over episodes "
                      "and observables): " + ", ".join(f"{e['episode']} ({', '.join(e['holds_unexplained'])})"
                                                       for e in held) + "."]
    chaotic = adequacy.get("chaotic_episodes") or []
    lines += ["", "Chaotic episodes (their sensitivity exceeds the measurement noise, so their residuals say little "
                  "about the model): " + (", ".join(chaotic) if chaotic else "none") + "."]
    if adequacy.get("failed_episodes"):
        lines.append(f"Not tested (a simulation of the model or an ensemble member failed): "
                     f"{', '.join(adequacy['failed_episodes'])}.")
    lines += ["", "| held-out episode | depth rms / noise / spread (mm) | depth ratio | keypoint rms / spread (mm) | "
                  "keypoint ratio | track ratio | chaotic | unexplained |", "|---|---|---|---|---|---|---|---|"]
    for e in adequacy["episodes"]:
        if e.get("failed"):
            lines.append(f"| {e['episode']} | failed | - | - | - | - | - | - |")
            continue
        d, k, t = e["depth"], e["keypoints"], e["tracks"]
        dd = (f"{_mm(d['residual_rms_m'])} / {_mm(d['noise_rms_m'])} / {_mm(d['spread_rms_m'])}" if d.get("values")
              else "-")
        kk = f"{_mm(k['residual_rms_m'])} / {_mm(k['spread_rms_m'])}" if k.get("values") else "-"
        lines.append(f"| {e['episode']} | {dd} | {_ratio(d)} | {kk} | {_ratio(k)} | {_ratio(t)} | {e['chaotic']} | "
                     f"{', '.join(e['holds_unexplained']) or '-'} |")
    lines += ["", "![unexplained](gap_unexplained.png)"]
    return lines


def _mm(v: float | None) -> str:
    return "-" if v is None or not math.isfinite(v) else f"{v * 1000:.3g}"


def _ratio(r: dict[str, Any]) -> str:
    return f"{r['ratio']:.2f}" if r.get("values") else "-"


def write_paired_report(out: str | Path, analysis: PairedAnalysis, result: GapResult, source: str,
                        extension_paths: dict[str, Path]) -> dict[str, Any]:
    """Write gap.md, gap.json and the figures of a paired analysis; returns the JSON content."""
    out = Path(out)
    lib = make_causes(result.base)
    first = [f for f in sorted(result.rounds[0], key=_by_gain) if math.isfinite(f.gain)]
    atomic_write_bytes(out / "gap_ranking.png", _ranking_figure(
        [f.name for f in first], [f.gain for f in first], [f.gain_low for f in first], [f.gain_high for f in first],
        "single causes, round 1", "nats per held-out episode"))
    atomic_write_bytes(out / "gap_residuals.png", _paired_residual_figure(analysis, result))
    summary = failure_summary(result)
    refits = (result.extras.get("parameter_interval") or {}).get("bootstrap_refits", "?")
    adequacy = {k: v for k, v in result.adequacy.items() if not k.startswith("_")}
    figures = ["gap_ranking.png", "gap_residuals.png"]
    if "_mean_residual_image" in result.adequacy:
        atomic_write_bytes(out / "gap_unexplained.png", _adequacy_figure(adequacy, *result.adequacy["_mean_residual_image"]))
        figures.append("gap_unexplained.png")
    data = {
        "kind": "paired", "measured": source, "episodes": {"train": len(result.train), "test": len(result.test)},
        "unexplained": result.unexplained, "goodness_of_fit": adequacy,
        "alpha": result.alpha, "noise": {"depth_sigma_m": result.depth_sigma_m, "keypoint_sigma_m": result.keypoint_sigma_m},
        "named_causes": result.named,
        "fitted": {n: result.named_fit(n).to_dict()["parameters"] for n in result.named},
        "rounds": [[f.to_dict() for f in sorted(r, key=_by_gain)] for r in result.rounds],
        "heldout_errors": result.errors,
        "parameter_interval": result.extras.get("parameter_interval"),
        "gain_interval": result.extras.get("gain_interval"),
        "simulation": result.extras.get("simulation"),
        "simulation_failures": summary,
        "dropped_in_backward_pass": result.extras.get("dropped_in_backward_pass", []),
        "backward_pass": result.extras.get("backward_pass", []),
        "extension": {k: str(v) for k, v in extension_paths.items()},
        "figures": figures,
    }
    atomic_write_json(out / "gap.json", data)
    b, e = result.errors["baseline"], result.errors["extended"]
    lines = [f"# Sim-to-real gap: {source}", "",
             f"Paired analysis of {len(result.train) + len(result.test)} episodes ({len(result.train)} train, "
             f"{len(result.test)} held out); depth noise {result.depth_sigma_m * 1000:.2f} mm, keypoint noise "
             f"{result.keypoint_sigma_m * 1000:.2f} mm; significance at alpha = {result.alpha} (Bonferroni over "
             "the causes of each round, one-sided bootstrap over held-out episodes).", "",
             f"Parameter intervals: ±1 s.d., the 16th to 84th percentile of the fitted value over {refits} bootstrap "
             "fits on resampled training episodes. Gain intervals: the two-sided percentile bootstrap interval of the "
             f"mean held-out gain ({result.extras.get('gain_interval', {}).get('bootstrap_resamples', '?')} resamples "
             "of the held-out episodes) at confidence 1 - 2 alpha / m, m the causes tried in the round; its lower "
             "bound is the significance test.", "",
             "## What is wrong, and why", ""]
    if result.named:
        for n in result.named:
            f = result.named_fit(n)
            lines.append(f"- **{n}** ({lib[n].description}; betrayed by {lib[n].betrayed_by}): "
                         f"{_parameters(f, refits)}; held-out gain {f.gain:.1f} nats/episode "
                         f"[{f.gain_low:.1f}, {f.gain_high:.1f}] ({_gain_confidence(result, f)} interval) "
                         f"in round {f.round}.")
    elif result.unexplained:
        lines.append("- No candidate cause of the library explains the gap (no held-out gain is significant), yet "
                     "the model does not fit the measurements down to their noise: an effect outside the library "
                     "(see What the model cannot explain).")
    elif result.unexplained is False:
        lines.append("- No gap: no candidate cause has a significant held-out gain, and the un-extended model fits "
                     "the held-out measurements down to their noise.")
    else:
        lines.append("- No candidate cause explains the gap: no held-out gain is significant.")
    partial = [f for fits in result.rounds for f in fits if "partial stand-in" in f.refused]
    for f in partial:
        lines.append(f"- **{f.name}** buys a significant held-out gain in round {f.round} ({f.gain:.1f} nats/episode "
                     f"[{f.gain_low:.1f}, {f.gain_high:.1f}]) but only {100 * f.share:.1f} % of what the model lacks: "
                     "not named, a partial stand-in for an effect the library does not hold.")
    if result.named and result.unexplained:
        lines.append("- The extended model still does not fit the measurements down to their noise: part of the gap "
                     "is unexplained (see What the model cannot explain).")
    checks = {c["cause"]: c for c in result.extras.get("backward_pass") or []}
    for n in result.extras.get("dropped_in_backward_pass") or []:
        f = next((f for fits in result.rounds for f in fits if f.name == n and f.significant), None)
        why = checks[n]["reason"] if n in checks else "dropped by the backward pass"
        where = (f"significant in round {f.round} (held-out gain {f.gain:.1f} nats/episode "
                 f"[{f.gain_low:.1f}, {f.gain_high:.1f}])" if f is not None else "named")
        lines.append(f"- **{n}** was {where}, then {why}.")
    lines += ["", "## What it gained (held-out episodes)", "",
              "| model | NLL / episode | depth rms (mm) | silhouette IoU | keypoint rms (mm) | track rms (mm) |",
              "|---|---|---|---|---|---|"]
    for label, x in (("baseline", b), ("extended", e)):
        lines.append(f"| {label} | {x['nll_per_episode']:.1f} | {x['depth_rms_m'] * 1000:.3f} | {x['silhouette_iou']:.3f} | "
                     f"{x['keypoint_rms_m'] * 1000:.3f} | {x['track_rms_m'] * 1000:.3f} |")
    for label, x in (("baseline", b), ("extended", e)):
        if x.get("failed_episodes"):
            lines.append(f"\nThe {label} model's simulation failed on {x['failed_episodes']} held-out episode(s): "
                         "its errors there mean nothing (see Failed simulations).")
    excess = result.extras.get("heldout_excess_over_noise_floor") or {}
    for r, fits in enumerate(result.rounds, start=1):
        per_round = excess.get("nats_per_round") or []
        floor = (f" The model so far lies {per_round[r - 1] / max(excess.get('episodes', 1), 1):.1f} nats/episode "
                 "above the held-out noise floor (what a model right but for the sensor's noise would score); a "
                 "cause's share is its held-out gain over that excess, and a cause under "
                 f"{100 * excess.get('min_share_to_name', 0):.0f} % is not named." if r <= len(per_round) else "")
        lines += ["", f"## Round {r}: every cause on top of the model so far", "",
                  f"Gain intervals at confidence {100 * (1 - 2 * result.alpha / len(fits)):.3g} % "
                  f"({len(fits)} cause{'s' if len(fits) != 1 else ''} tried); parameter intervals in gap.json.{floor}",
                  "",
                  "| cause | fitted | held-out gain (nats/episode) | interval | share of excess | from | significant "
                  "| named | excluded candidates | failed simulations |",
                  "|---|---|---|---|---|---|---|---|---|---|"]
        for f in sorted(fits, key=_by_gain):
            t = f.failures
            tally = f"{t.excluded} of {t.candidates}", f"{t.failed_simulations} of {t.simulations}"
            if not f.fittable:
                lines.append(f"| {f.name} | not fittable | - | - | - | - | {f.significant} | {f.named} | {tally[0]} "
                             f"| {tally[1]} |")
                continue
            vals = ", ".join(quantity(p, v, u) for p, v, u in zip(f.parameters, f.values, f.units))
            share = f"{100 * f.share:.1f} %" if math.isfinite(f.share) else "-"
            lines.append(f"| {f.name} | {vals} | {f.gain:.2f} | [{f.gain_low:.2f}, {f.gain_high:.2f}] | {share} | "
                         f"{'simulation' if f.simulated else 'screen'} | {f.significant} | {f.named} | {tally[0]} "
                         f"| {tally[1]} |")
        for f in fits:
            if f.refused:
                lines.append(f"\n**{f.name}** was not significant although its gain interval is above 0: {f.refused}.")
    lines += _adequacy_lines(adequacy)
    lines += _backward_lines(result)
    lines += _failure_lines(result, summary)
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
    """Write gap.md, gap.json and the figures of an unpaired analysis; returns the JSON content.

    Shapes: measured_heights `[N_m, H, W]`, simulated_heights `[N_s, H, W]`, m above the table (-inf
    off cloth); the first few of each are drawn as examples.
    """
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
        f = result.named_fit(result.named[0])
        lines.append(f"- **{f.name}** ({lib[f.name].description}): " + ", ".join(
            quantity(p, v, u) for p, u, v in zip(f.parameters, f.units, f.values)) +
            f"; held-out gain {f.gain:.2f} [{f.gain_low:.2f}, {f.gain_high:.2f}].")
    else:
        lines.append("- No cause gives a significant held-out gain: with this many images the analysis cannot "
                     "name a cause (which is not evidence that the model is right).")
    lines += ["", "| cause | fitted | train gain | held-out gain | interval (Bonferroni) | significant |",
              "|---|---|---|---|---|---|"]
    for f in result.fits:
        vals = ", ".join(quantity(p, v, u) for p, v, u in zip(f.parameters, f.values, f.units))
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
