"""Tables 1 and 2 of the paper regenerated from evaluation results (`eval.evaluate`), with the
paper's values beside ours: markdown, CSV (long form, one row per cell) and LaTeX.

Ours are means over the samples with a value and percentile bootstrap 95% intervals; a cell whose
data we lack (a mesh on real images, keypoints without labels, a variant not evaluated) is marked
missing with its reason, never filled in.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from trtm_bench.errors import InputError
from trtm_bench.eval.bootstrap import bootstrap_paired_difference
from trtm_bench.eval.evaluate import RESULT_SCHEMA, RESULT_VERSION, SOURCES
from trtm_bench.eval.metrics import METRICS, UNITS
from trtm_bench.io import atomic_write_text

# Paper, Table 1 ("Quantitative Evaluation of Template-based Reconstruction"), averaged over
# dragged, folded and dropped cloths. None: the paper has no value (its "None" cells for vertex
# metrics on real cloths; T_blender is a column the paper does not have).
PAPER_TABLE1: dict[str, dict[str, float | None]] = {
    "L_vtx_f": {"T_simu": 10.5, "T_blender": None, "T_real": None, "Sq_s": None, "Sq_l": None, "Rect": None,
                "Shirt": None},
    "L_vtx_p": {"T_simu": 11.8, "T_blender": None, "T_real": None, "Sq_s": None, "Sq_l": None, "Rect": None,
                "Shirt": None},
    "L_key_f": {"T_simu": 11.6, "T_blender": None, "T_real": 14.5, "Sq_s": 15.0, "Sq_l": 16.4, "Rect": 18.9,
                "Shirt": 22.3},
    "L_key_p": {"T_simu": 12.6, "T_blender": None, "T_real": 17.3, "Sq_s": 15.8, "Sq_l": 21.5, "Rect": 20.9,
                "Shirt": 26.7},
    "L_sil": {"T_simu": 5.8, "T_blender": None, "T_real": 8.1, "Sq_s": 7.6, "Sq_l": 8.7, "Rect": 9.2,
              "Shirt": 11.3},
    "L_cham": {"T_simu": 7.3, "T_blender": None, "T_real": 9.6, "Sq_s": 7.8, "Sq_l": 11.5, "Rect": 10.4,
               "Shirt": 14.9},
    "T_loss": {"T_simu": 19.2, "T_blender": None, "T_real": 26.1, "Sq_s": 23.5, "Sq_l": 31.6, "Rect": 30.7,
               "Shirt": 39.8},
}
TABLE1_COLUMNS = tuple(SOURCES)  # T_simu, T_blender, T_real, Sq_s, Sq_l, Rect, Shirt
METRIC_LABELS = {"L_vtx_f": "L_vtx,f (%)", "L_vtx_p": "L_vtx,p (mm)", "L_key_f": "L_key,f (%)",
                 "L_key_p": "L_key,p (mm)", "L_sil": "L_sil (%)", "L_cham": "L_cham (mm)", "T_loss": "T_loss"}

# Paper, Table 2 ("Ablation Study of Template-based Reconstruction"), on T_real.
TABLE2_METRICS = ("L_key_f", "L_key_p", "L_sil", "L_cham")
TABLE2_SOURCE = "T_real"
TABLE2_ROWS: tuple[tuple[str, str], ...] = (
    ("no_attention", "No attention weights"),
    ("no_train_aug", "No train augmentation"),
    ("no_test_aug", "No test augmentation"),
    ("synthetic_trained", "Synthetic-trained GNN"),
    ("tune_training", "Tune by training"),
    ("tune_optimising", "Tune by optimizing"),
)
PAPER_TABLE2: dict[str, dict[str, float]] = {
    "no_attention": {"L_key_f": 16.6, "L_key_p": 19.4, "L_sil": 10.4, "L_cham": 11.6},
    "no_train_aug": {"L_key_f": 22.1, "L_key_p": 21.8, "L_sil": 11.6, "L_cham": 12.5},
    "no_test_aug": {"L_key_f": 17.4, "L_key_p": 19.7, "L_sil": 10.7, "L_cham": 11.3},
    "synthetic_trained": {"L_key_f": 14.5, "L_key_p": 17.3, "L_sil": 8.1, "L_cham": 9.6},
    "tune_training": {"L_key_f": 14.3, "L_key_p": 17.0, "L_sil": 7.8, "L_cham": 9.7},
    "tune_optimising": {"L_key_f": 14.0, "L_key_p": 16.6, "L_sil": 7.7, "L_cham": 9.3},
}
REFERENCE_VARIANT = "synthetic_trained"


class ResultError(InputError):
    """An evaluation result file is unreadable or not an evaluation result."""


def load_result(path: str | Path) -> dict[str, Any]:
    """Returns one evaluation result (JSON of `eval.evaluate`); errors name the file and field."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ResultError(f"{path}: not readable JSON ({exc})") from exc
    if not isinstance(data, dict) or data.get("schema") != RESULT_SCHEMA:
        raise ResultError(f"{path}: field 'schema': expected {RESULT_SCHEMA!r}")
    if data.get("version") != RESULT_VERSION:
        raise ResultError(f"{path}: field 'version': expected {RESULT_VERSION}, got {data.get('version')!r}")
    if not isinstance(data.get("variant"), str) or not data["variant"]:
        raise ResultError(f"{path}: field 'variant': expected a non-empty string")
    sources = data.get("sources")
    if not isinstance(sources, dict):
        raise ResultError(f"{path}: field 'sources': expected an object of sources")
    for name, src in sources.items():
        if not isinstance(src, dict) or not isinstance(src.get("metrics"), dict):
            raise ResultError(f"{path}: field 'sources.{name}.metrics': expected an object of metrics")
        for metric, cell in src["metrics"].items():
            if not isinstance(cell, dict) or "mean" not in cell:
                raise ResultError(f"{path}: field 'sources.{name}.metrics.{metric}': expected mean/ci_low/ci_high/n")
    return data


def load_results(folder: str | Path) -> dict[str, dict[str, Any]]:
    """Returns the evaluation results of a folder (`*.json`) by variant; a variant twice is an error."""
    folder = Path(folder)
    if not folder.is_dir():
        raise ResultError(f"{folder}: not a folder of evaluation results")
    out: dict[str, dict[str, Any]] = {}
    where: dict[str, Path] = {}
    for path in sorted(folder.glob("*.json")):
        data = load_result(path)
        v = data["variant"]
        if v in out:
            raise ResultError(f"{path}: variant {v!r} already read from {where[v]}")
        out[v], where[v] = data, path
    position_convention(out, folder)
    return out


def position_convention(results: dict[str, dict[str, Any]], where: str | Path = "results") -> str:
    """Returns the sentence that says how the results' position errors are measured; results measured
    two ways (`settings.coordinate_mean`) are an error, since their rows and differences would not compare."""
    ways = {v: bool(r.get("settings", {}).get("coordinate_mean", False)) for v, r in results.items()}
    if len(set(ways.values())) > 1:
        raise ResultError(f"{where}: settings.coordinate_mean differs between variants {ways}; expected one "
                          "convention for every result (re-evaluate the odd ones)")
    if not ways or next(iter(ways.values())):
        return ("L_vtx,p and L_key,p: mean |difference| over points and over x, y, z, as the authors' code "
                "computes the paper's numbers (Eq. 9 read literally sums over x, y, z: three times these).")
    return ("L_vtx,p and L_key,p: per-point sum |dx| + |dy| + |dz| (Eq. 9 as printed), three times the "
            "convention of the paper's numbers, which average over x, y, z too: divide by 3 to compare.")


def _cell(result: dict[str, Any] | None, source: str, metric: str, missing_variant: str) -> dict[str, Any]:
    """Our value of one cell: mean, interval, n and the reason it is missing (None when present)."""
    if result is None:
        return {"mean": None, "ci_low": None, "ci_high": None, "n": 0, "missing": missing_variant}
    src = result["sources"].get(source)
    if src is None:
        return {"mean": None, "ci_low": None, "ci_high": None, "n": 0, "missing": f"{source} not evaluated"}
    cell = src["metrics"].get(metric)
    if cell is None:
        return {"mean": None, "ci_low": None, "ci_high": None, "n": 0, "missing": f"{metric} not evaluated"}
    if cell.get("mean") is None:
        return {"mean": None, "ci_low": None, "ci_high": None, "n": 0,
                "missing": cell.get("missing") or src.get("missing") or "no value"}
    return {"mean": float(cell["mean"]), "ci_low": cell.get("ci_low"), "ci_high": cell.get("ci_high"),
            "n": int(cell.get("n", 0)), "missing": None}


def _fmt(x: float | None) -> str:
    return "-" if x is None or not math.isfinite(x) else f"{x:.1f}"


class _Notes:
    """Footnote letters for the reasons of missing cells."""

    def __init__(self) -> None:
        self.reasons: dict[str, str] = {}

    def mark(self, reason: str) -> str:
        if reason not in self.reasons:
            i = len(self.reasons)
            self.reasons[reason] = chr(ord("a") + i) if i < 26 else str(i)
        return self.reasons[reason]

    def lines(self) -> list[str]:
        return [f"[{k}] {r}" for r, k in self.reasons.items()]


def _ours_text(cell: dict[str, Any], notes: _Notes) -> str:
    if cell["mean"] is None:
        return f"missing [{notes.mark(cell['missing'])}]"
    return f"{_fmt(cell['mean'])} [{_fmt(cell['ci_low'])}, {_fmt(cell['ci_high'])}]"


def table1_frame(results: dict[str, dict[str, Any]], variant: str = REFERENCE_VARIANT) -> pd.DataFrame:
    """Returns Table 1 in long form: one row per (metric, source) with ours and the paper's value."""
    result = results.get(variant)
    rows = []
    for metric in METRICS:
        for source in TABLE1_COLUMNS:
            cell = _cell(result, source, metric, f"no evaluation of variant {variant!r}")
            rows.append({"metric": metric, "unit": UNITS[metric], "source": source, "variant": variant,
                         "ours_mean": cell["mean"], "ours_ci_low": cell["ci_low"], "ours_ci_high": cell["ci_high"],
                         "ours_n": cell["n"], "ours_missing": cell["missing"],
                         "paper": PAPER_TABLE1[metric][source]})
    return pd.DataFrame(rows)


def table2_frame(results: dict[str, dict[str, Any]], n_resamples: int = 2000, seed: int = 0) -> pd.DataFrame:
    """Returns Table 2 in long form: one row per (variant, metric) on T_real with ours, the paper's
    value, and the paired bootstrap difference to the synthetic-trained GNN on the same images."""
    ref = results.get(REFERENCE_VARIANT)
    rows = []
    for key, label in TABLE2_ROWS:
        result = results.get(key)
        for metric in TABLE2_METRICS:
            cell = _cell(result, TABLE2_SOURCE, metric, f"no evaluation of variant {key!r}")
            diff = _paired(result, ref, metric, n_resamples, seed) if key != REFERENCE_VARIANT else None
            rows.append({"variant": key, "method": label, "source": TABLE2_SOURCE, "metric": metric,
                         "unit": UNITS[metric], "ours_mean": cell["mean"], "ours_ci_low": cell["ci_low"],
                         "ours_ci_high": cell["ci_high"], "ours_n": cell["n"], "ours_missing": cell["missing"],
                         "diff_to_reference": None if diff is None else diff[0],
                         "diff_ci_low": None if diff is None else diff[1],
                         "diff_ci_high": None if diff is None else diff[2],
                         "diff_n": 0 if diff is None else diff[3],
                         "paper": PAPER_TABLE2[key][metric]})
    return pd.DataFrame(rows)


def _paired(result, ref, metric: str, n_resamples: int, seed: int):
    """(mean, low, high, n) of this variant minus the reference on the images both scored, or None."""
    if result is None or ref is None:
        return None
    a = {s["id"]: s.get(metric) for s in result["sources"].get(TABLE2_SOURCE, {}).get("samples", [])}
    b = {s["id"]: s.get(metric) for s in ref["sources"].get(TABLE2_SOURCE, {}).get("samples", [])}
    ids = [i for i in a if i in b and a[i] is not None and b[i] is not None]
    if not ids:
        return None
    iv = bootstrap_paired_difference(np.array([a[i] for i in ids]), np.array([b[i] for i in ids]),
                                     n_resamples=n_resamples, seed=seed)
    return iv.mean, iv.ci_low, iv.ci_high, iv.n


def _markdown(header: list[str], body: list[list[str]]) -> str:
    esc = [[c.replace("|", "\\|") for c in row] for row in [header] + body]
    lines = ["| " + " | ".join(esc[0]) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in esc[1:]]
    return "\n".join(lines)


def _latex_escape(text: str) -> str:
    out = text
    for a, b in (("\\", r"\textbackslash{}"), ("%", r"\%"), ("_", r"\_"), ("&", r"\&"), ("#", r"\#"),
                 ("[", "{[}"), ("]", "{]}")):
        out = out.replace(a, b)
    return out


def _latex(header: list[str], body: list[list[str]], caption: str, notes: list[str]) -> str:
    cols = "|l||" + "|".join("c" for _ in header[1:]) + "|"
    lines = [r"\begin{table}[t]", r"\centering", rf"\caption{{{_latex_escape(caption)}}}",
             r"\resizebox{\linewidth}{!}{%", rf"\begin{{tabular}}{{{cols}}}", r"\hline",
             " & ".join(_latex_escape(h) for h in header) + r" \\ \hline\hline"]
    lines += [" & ".join(_latex_escape(c) for c in row) + r" \\ \hline" for row in body]
    lines += [r"\end{tabular}}"]
    if notes:
        lines.append(r"\par\footnotesize " + "; ".join(_latex_escape(n) for n in notes))
    lines.append(r"\end{table}")
    return "\n".join(lines) + "\n"


def _result_line(results: dict[str, dict[str, Any]], variant: str) -> str:
    r = results.get(variant)
    if r is None:
        return f"Variant `{variant}`: no evaluation result."
    ck = r.get("checkpoint", {})
    return (f"Variant `{variant}`: checkpoint `{ck.get('path')}` (sha256 {str(ck.get('sha256'))[:12]}, "
            f"epoch {ck.get('epoch')}), {r.get('test_rotations')} test rotation(s).")


def write_table1(results: dict[str, dict[str, Any]], out: str | Path, variant: str = REFERENCE_VARIANT) -> pd.DataFrame:
    """Writes `table1.md`, `table1.csv` and `table1.tex` under `out`; returns the long-form frame."""
    out = Path(out)
    df = table1_frame(results, variant)
    notes = _Notes()
    header = ["Metric"]
    for s in TABLE1_COLUMNS:
        header += [f"{s} (ours)", f"{s} (paper)"]
    body = []
    for metric in METRICS:
        row = [METRIC_LABELS[metric]]
        for s in TABLE1_COLUMNS:
            rec = df[(df.metric == metric) & (df.source == s)].iloc[0]
            cell = {"mean": _none(rec.ours_mean), "ci_low": _none(rec.ours_ci_low), "ci_high": _none(rec.ours_ci_high),
                    "missing": rec.ours_missing if isinstance(rec.ours_missing, str) else None}
            paper = _none(rec.paper)
            row += [_ours_text(cell, notes), _fmt(paper) if paper is not None else "none"]
        body.append(row)
    caption = ("Table 1: template-based reconstruction, averaged over dragged, folded and dropped cloths. "
               "Ours: mean [bootstrap 95% interval]; paper: the paper's Table 1 ('none': no value there).")
    md = ["# Table 1 (regenerated)", "", caption, "", _result_line(results, variant), "",
          _markdown(header, body), ""]
    if notes.reasons:
        md += ["Missing cells:", ""] + [f"- {line}" for line in notes.lines()] + [""]
    md += [("T_loss = L_key,p + 0.5 L_sil + 0.5 L_cham (Eq. 8 without L_vtx,p and L_regu); "
            "L_cham is the root of Eq. 12 in mm."), "", position_convention(results), ""]
    atomic_write_text(out / "table1.md", "\n".join(md))
    atomic_write_text(out / "table1.csv", df.to_csv(index=False))
    atomic_write_text(out / "table1.tex", _latex(header, body, caption,
                                                    notes.lines() + [position_convention(results)]))
    return df


def _none(x) -> float | None:
    if x is None:
        return None
    try:
        f = float(x)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


def write_table2(results: dict[str, dict[str, Any]], out: str | Path, n_resamples: int = 2000,
                 seed: int = 0) -> pd.DataFrame:
    """Writes `table2.md`, `table2.csv` and `table2.tex` under `out`; returns the long-form frame."""
    out = Path(out)
    df = table2_frame(results, n_resamples, seed)
    notes = _Notes()
    header = ["Method"]
    for m in TABLE2_METRICS:
        header += [f"{METRIC_LABELS[m]} (ours)", f"{METRIC_LABELS[m]} (paper)"]
    body, diff_body = [], []
    for key, label in TABLE2_ROWS:
        row, drow = [label], [label]
        for m in TABLE2_METRICS:
            rec = df[(df.variant == key) & (df.metric == m)].iloc[0]
            cell = {"mean": _none(rec.ours_mean), "ci_low": _none(rec.ours_ci_low), "ci_high": _none(rec.ours_ci_high),
                    "missing": rec.ours_missing if isinstance(rec.ours_missing, str) else None}
            row += [_ours_text(cell, notes), _fmt(_none(rec.paper))]
            if key == REFERENCE_VARIANT:
                drow.append("reference")
            elif _none(rec.diff_to_reference) is None:
                drow.append("-")
            else:
                drow.append(f"{_fmt(_none(rec.diff_to_reference))} [{_fmt(_none(rec.diff_ci_low))}, "
                            f"{_fmt(_none(rec.diff_ci_high))}] (n={int(rec.diff_n)})")
        body.append(row)
        diff_body.append(drow)
    caption = ("Table 2: ablation of the template-based reconstruction on T_real. Ours: mean "
               "[bootstrap 95% interval]; paper: the paper's Table 2.")
    md = ["# Table 2 (regenerated)", "", caption, ""]
    md += [f"- {_result_line(results, key)}" for key, _ in TABLE2_ROWS] + ["", _markdown(header, body), ""]
    if notes.reasons:
        md += ["Missing cells:", ""] + [f"- {line}" for line in notes.lines()] + [""]
    md += ["## Difference to the synthetic-trained GNN", "",
           ("Variant minus synthetic-trained on the same images, paired bootstrap 95% interval; an interval "
            "that contains 0 is no evidence of a difference."), "",
           _markdown(["Method"] + [METRIC_LABELS[m] for m in TABLE2_METRICS], diff_body), "",
           position_convention(results), ""]
    atomic_write_text(out / "table2.md", "\n".join(md))
    atomic_write_text(out / "table2.csv", df.to_csv(index=False))
    atomic_write_text(out / "table2.tex", _latex(header, body, caption,
                                                    notes.lines() + [position_convention(results)]))
    return df


def write_tables(results_dir: str | Path, out: str | Path, table1_variant: str = REFERENCE_VARIANT,
                 n_resamples: int = 2000, seed: int = 0) -> list[Path]:
    """Writes Tables 1 and 2 (md, csv, tex) under `out` from the results in `results_dir`; returns the paths."""
    results = load_results(results_dir)
    if not results:
        raise ResultError(f"{results_dir}: no evaluation results (*.json)")
    out = Path(out)
    write_table1(results, out, table1_variant)
    write_table2(results, out, n_resamples, seed)
    return [out / f"table{i}.{ext}" for i in (1, 2) for ext in ("md", "csv", "tex")]
