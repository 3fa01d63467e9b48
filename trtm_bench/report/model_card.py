"""`trtm-bench export-model`: a training checkpoint as a model folder with a Hugging Face model card.

The folder holds `model.safetensors`, `config.json` (`model.export.export_files`) and `README.md`,
the card: a YAML header (license, library, tags, datasets), what the network is, its input and
output, how to load it, its training record, and, only when an evaluation result of this checkpoint
(`eval.evaluate`, e.g. `data/eval/<variant>.json`) is given, its Table 1 numbers with their bootstrap
intervals. Every number in the card is read from the checkpoint, its config or that result.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from trtm_bench.eval.metrics import METRICS, UNITS
from trtm_bench.model.checkpoint import CARD_FILE, WEIGHTS_FILE
from trtm_bench.model.export import check_destination, export_files, write_export
from trtm_bench.report.tables import METRIC_LABELS, TABLE1_COLUMNS, ResultError, load_result, position_convention

PAPER_TITLE = "TRTM: Template-based Reconstruction and Target-oriented Manipulation of Crumpled Cloths"
PAPER_VENUE = "ICRA 2024"
DEFAULT_DATASET = "trtm-bench-synthetic"
TAGS = ("pytorch", "safetensors", "graph-neural-network", "3d-reconstruction", "mesh", "cloth",
        "deformable-objects", "robotics", "trtm")


class EvaluationMismatchError(ResultError):
    """An evaluation result that records another checkpoint than the one being exported."""


def _number(value: Any, path: Path, name: str, integer: bool = False) -> float | int | None:
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int if integer else (int, float)) or \
            (not integer and not math.isfinite(value)):
        raise ResultError(f"{path}: field '{name}': expected {'an integer' if integer else 'a finite number'} "
                          f"or null, got {value!r}")
    return value


def check_evaluation(result: dict[str, Any], path: str | Path, config: dict[str, Any]) -> None:
    """Refuse an evaluation result (`report.tables.load_result`) that is not of the exported checkpoint.

    The result's `checkpoint` record, where it has one, must name the checkpoint by sha256 (its own
    `sha256`, or the `exported_from.sha256` of an evaluation run on an export of it) and, where it
    records them, the same `GNNConfig` fields: `EvaluationMismatchError` naming the file, the field
    and the expected value. The cells the card shows must be numbers (`ResultError`).
    """
    path = Path(path)
    record = result.get("checkpoint")
    want = config["checkpoint"]["sha256"]
    if record is not None:
        if not isinstance(record, dict) or not isinstance(record.get("sha256"), str):
            raise ResultError(f"{path}: field 'checkpoint.sha256': expected the sha256 of the evaluated checkpoint")
        origin = record.get("exported_from")
        shas = {record["sha256"]} | ({origin.get("sha256")} if isinstance(origin, dict) else set())
        if want not in shas:
            raise EvaluationMismatchError(
                f"{path}: field 'checkpoint.sha256': expected {want} (the sha256 of the exported checkpoint "
                f"{config['checkpoint']['file']}), got {record['sha256']} ({record.get('path')}): this is the "
                "evaluation of another checkpoint")
        if "model_config" in record and record["model_config"] != config["model_config"]:
            raise EvaluationMismatchError(f"{path}: field 'checkpoint.model_config': expected "
                                          f"{config['model_config']}, got {record['model_config']}")
    for name, src in result["sources"].items():
        _number(src.get("n_samples"), path, f"sources.{name}.n_samples", integer=True)
        for metric, cell in src["metrics"].items():
            for key in ("mean", "ci_low", "ci_high"):
                _number(cell.get(key), path, f"sources.{name}.metrics.{metric}.{key}")
            _number(cell.get("n"), path, f"sources.{name}.metrics.{metric}.n", integer=True)


def _fmt(x: float | int | None) -> str:
    return "-" if x is None else f"{x:.1f}"


def _evaluation_section(result: dict[str, Any] | None, path: Path | None, config: dict[str, Any]) -> list[str]:
    if result is None:
        return ["## Evaluation", "",
                "No evaluation was attached to this export: the card reports no metric. Evaluate the folder "
                "with `trtm-bench evaluate --checkpoint <this folder> ...` and export again with `--eval` to add "
                "the Table 1 numbers.", ""]
    settings = result.get("settings") or {}
    boot = settings.get("bootstrap") or {}
    conf = boot.get("confidence")
    level = f"{conf * 100:g}%" if isinstance(conf, (int, float)) and not isinstance(conf, bool) else "bootstrap"
    record = result.get("checkpoint")
    lines = ["## Evaluation (Table 1 sources)", "",
             f"From `{path.name}`: variant `{result['variant']}`, {result.get('test_rotations')} test rotation(s)"
             + (f", tuned by optimising ({result['tune_by_optimising'].get('steps')} steps)"
                if isinstance(result.get("tune_by_optimising"), dict) else "") + ".", ""]
    if record is None:
        lines += ["The evaluation result records no checkpoint, so it could not be checked to be of this one.", ""]
    elif record.get("sha256") == config["checkpoint"]["sha256"]:
        lines += [f"It records this model's checkpoint (`{record.get('path')}`, sha256 `{record['sha256']}`).", ""]
    else:
        lines += [f"It records an export of this model's checkpoint (`{record.get('path')}`, weights sha256 "
                  f"`{record['sha256']}`, made from sha256 `{config['checkpoint']['sha256']}`).", ""]
    sources = [s for s in TABLE1_COLUMNS if s in result["sources"]] + \
              [s for s in result["sources"] if s not in TABLE1_COLUMNS]
    header = ["Metric"] + [f"{s} (n)" for s in sources]
    notes: dict[str, str] = {}
    body = []
    for metric in METRICS:
        row = [METRIC_LABELS.get(metric, metric)]
        for s in sources:
            src = result["sources"][s]
            cell = src["metrics"].get(metric)
            if not cell or cell.get("mean") is None:
                reason = (cell or {}).get("missing") or src.get("missing") or f"{metric} not evaluated"
                mark = notes.setdefault(str(reason), chr(ord("a") + len(notes)) if len(notes) < 26 else str(len(notes)))
                row.append(f"missing [{mark}]")
            else:
                row.append(f"{_fmt(cell['mean'])} [{_fmt(cell.get('ci_low'))}, {_fmt(cell.get('ci_high'))}] "
                           f"({cell.get('n')})")
        body.append(row)
    lines += [f"Mean [{level} percentile bootstrap interval] (samples with a value), as written by "
              "`trtm-bench evaluate`:", "",
              "| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(c.replace("|", "\\|") for c in row) + " |" for row in body]
    lines.append("")
    if notes:
        lines += ["Missing cells:", ""] + [f"- [{k}] {r}" for r, k in notes.items()] + [""]
    lines += [f"T_loss is in {UNITS['T_loss']}. "
              f"{position_convention({result['variant']: result}, path)}", ""]
    return lines


def model_card(config: dict[str, Any], evaluation: dict[str, Any] | None = None, eval_path: str | Path | None = None,
               dataset: str = DEFAULT_DATASET) -> str:
    """The model card (`README.md`) of an export with config `config` (`model.export.export_files`), with
    the Table 1 numbers of `evaluation` (a checked result read from `eval_path`) or a line saying none was
    attached."""
    cfg = config["model_config"]
    training = config["training"]
    tc = training.get("train_config") or {}
    preset = config.get("model_preset")
    n_vertices = cfg["resolution"] ** 2
    settings = {k: v for k, v in tc.items() if k not in ("data", "init")}
    yaml = ["---", "license: mit", "library_name: trtm-bench", "tags:"] + [f"- {t}" for t in TAGS] + \
           ["datasets:", f"- {dataset}", "---", ""]
    body = [
        f"# TRTM template GNN{f' ({preset} preset)' if preset else ''}", "",
        f"The template-based reconstruction network of *{PAPER_TITLE}* (Wang, Li, Zamora and Coros, "
        f"{PAPER_VENUE}), as trained by trtm-bench: a ResNet-{cfg['backbone_depth']} encodes one top-view depth "
        f"image of a crumpled cloth, the feature is attached to every vertex of the flat "
        f"{cfg['resolution']}x{cfg['resolution']} template mesh, {cfg['steps']} "
        f"{'attention-weighted' if cfg['attention'] else 'mean-aggregating'} message-passing layers refine "
        "vertex and edge features over the template's structural edges, and a decoder gives every vertex's "
        "position (Eq. 1-6 of the paper).", "",
        "## Input and output", "",
        f"- Input `image`: `[B, 1, {cfg['image_size']}, {cfg['image_size']}]` float32, a top view of the cloth "
        "registered as `trtm_bench.render.registration` does it (centred on the cloth, scaled by the template's "
        "longest edge), in the authors' 8-bit depth encoding divided by 255 (background 1.0, the cloth darker the "
        "higher it is); other sizes are resized bilinearly.",
        f"- Output: `[B, {n_vertices}, 3]` float32, the template's vertex positions in template units (half the "
        "cloth's longest side: the flat template spans [-1, 1] in x and y) in the image-centred frame, x right, y up "
        "the image, z above the table. Multiply by half the cloth's longest side in metres for metres.",
        "- `trtm_bench.model.infer.predict` adds the paper's 8-rotation test-time selection.", "",
        "| GNNConfig field | value |", "|---|---|",
    ] + [f"| `{k}` | {v} |" for k, v in cfg.items()] + [
        "",
        "## Use", "",
        "```python",
        "from trtm_bench.model.checkpoint import load_model",
        "",
        "model, cfg, record = load_model(\"path/to/this/folder\")  # safetensors + JSON, no pickle; sha256 checked",
        f"positions = model(image)  # image [B, 1, {cfg['image_size']}, {cfg['image_size']}] -> [B, {n_vertices}, 3]",
        "```", "",
        "or from the command line: `trtm-bench reconstruct IMAGES --checkpoint path/to/this/folder --out MESHES` "
        "(an `.obj` and the authors' `.txt` per depth image).", "",
        f"Files: `{WEIGHTS_FILE}` (sha256 `{config['weights']['sha256']}`), `config.json`.", "",
        "## Training", "",
        f"- Checkpoint: `{config['checkpoint']['file']}` (sha256 `{config['checkpoint']['sha256']}`), "
        f"epoch {training.get('epoch') if training.get('epoch') is not None else 'not recorded'} (counted from 0).",
        "- Training data fingerprint (sha256 over the shards trained on, `load_dataset(...).fingerprint()`): "
        + (f"`{training['data_fingerprint']}`." if training.get("data_fingerprint")
           else "not recorded by the checkpoint."),
        "- Model preset: " + (f"`{preset}` of `trtm_bench/model/configs.py`" if preset else "none of "
                              "`trtm_bench/model/configs.py` (a custom GNNConfig)")
        + "; the checkpoint records no params.yaml profile name.",
    ]
    if training.get("init_sha256"):
        body.append(f"- Fine-tuned from the checkpoint with sha256 `{training['init_sha256']}`.")
    if training.get("best_val_vertex_l1") is not None:
        body.append(f"- Best validation vertex L1 (Eq. 9, template units, summed over x, y, z): "
                    f"{training['best_val_vertex_l1']}.")
    if settings:
        body.append("- Settings: " + ", ".join(f"`{k}` {v}" for k, v in settings.items()) + ".")
    else:
        body.append("- Settings: not recorded by the checkpoint.")
    body.append("")
    body += _evaluation_section(evaluation, None if eval_path is None else Path(eval_path), config)
    body += ["## Citation", "", "```bibtex", "@inproceedings{wang2024trtm,",
             f"  title = {{{PAPER_TITLE}}},",
             "  author = {Wang, Wenbo and Li, Gen and Zamora, Miguel and Coros, Stelian},",
             "  booktitle = {IEEE International Conference on Robotics and Automation (ICRA)},", "  year = {2024}",
             "}", "```", ""]
    return "\n".join(yaml + body)


def export_model(checkpoint: str | Path, out: str | Path, evaluation: str | Path | None = None,
                 dataset: str = DEFAULT_DATASET) -> Path:
    """Write training checkpoint `checkpoint` as the model folder `out` (weights, config, card); returns `out`.

    `evaluation`: an evaluation result of this checkpoint (`trtm-bench evaluate`), whose Table 1 numbers
    go in the card; one of another checkpoint is refused (`EvaluationMismatchError`). Everything is read
    and checked, and `out` is checked (`model.export.check_destination`), before anything is written.
    """
    check_destination(out)
    files, config = export_files(checkpoint)
    result = None
    if evaluation is not None:
        result = load_result(evaluation)
        check_evaluation(result, evaluation, config)
    files[CARD_FILE] = model_card(config, result, evaluation, dataset).encode()
    return write_export(out, files)
