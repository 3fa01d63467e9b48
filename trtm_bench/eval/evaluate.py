"""Evaluation of a reconstruction checkpoint on the columns of Table 1: per-sample metrics and means
with bootstrap 95% intervals, written as one JSON per model variant.

Columns (`SOURCES`): T_simu, this toolkit's synthetic test split; T_blender, the authors' Blender
test samples (`template_square/simu`); T_real, Sq_s, Sq_l, Rect, Shirt, the release's real images.
A metric that needs data a source lacks (a mesh on real images; keypoints on real images without
imported labels) is recorded as missing with the reason, never filled in.

Frames and scales: predictions come in template units of the square template (`model.infer.predict`)
and are scaled to metres by the observed cloth's template unit (half its longest edge: the sim-real
registration of Sec. III-A maps every cloth to the template's image scale). Ground truths, observed
depth points and labelled keypoints are metres in the registered image-centred frame (x right,
y up the image, z above the table), the frame `render.registration.Registration.to_frame` gives.

Labels (`--labels DIR`): folders written by `trtm-bench import-labels` (`data.labels`), one per
cloth; their `keypoints_xyz` are in the frame above, so they compare with the prediction directly.
"""

from __future__ import annotations

import hashlib
import logging
import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader, Subset
from tqdm import tqdm

from trtm_bench.cloth.templates import ClothTemplate, get_template, square
from trtm_bench.data import schema
from trtm_bench.data.images import network_input
from trtm_bench.data.loaders import collate, load_dataset
from trtm_bench.data.release import INPUT as RELEASE_INPUT
from trtm_bench.data.release import NATIVE_SIZE, load_trtm_release
from trtm_bench.data.shards import DataError
from trtm_bench.eval import metrics as M
from trtm_bench.eval.bootstrap import CONFIDENCE, N_RESAMPLES, bootstrap_mean
from trtm_bench.render.depth import (
    DEFAULT_ENCODING,
    DepthEncoding,
    back_project,
    render_heights,
)
from trtm_bench.render.registration import (
    Registration,
    registered_view,
    template_unit_m,
)
from trtm_bench.render.visibility import visibility

log = logging.getLogger(__name__)

RESULT_SCHEMA = "trtm-bench/evaluation"
RESULT_VERSION = 1
N_KEYPOINTS = 9


@dataclass(frozen=True)
class Source:
    """One column of Table 1: where its samples come from."""

    name: str
    origin: str          # "synthetic" or "release"
    cloth: str = "template_square"
    kind: str = "simu"   # release only: "simu" or "real"


SOURCES: dict[str, Source] = {s.name: s for s in (
    Source("T_simu", "synthetic"),
    Source("T_blender", "release", "template_square", "simu"),
    Source("T_real", "release", "template_square", "real"),
    Source("Sq_s", "release", "smaller_square", "real"),
    Source("Sq_l", "release", "larger_square", "real"),
    Source("Rect", "release", "rectangle", "real"),
    Source("Shirt", "release", "shirt", "real"),
)}


@dataclass(frozen=True)
class KeypointLabel:
    """The labelled keypoints of one real image (the 9 template keypoints in the authors' order).

    Shapes: xyz `[9, 3]` metres in the image-centred frame, NaN rows for keypoints without a 3D
    position (the hidden ones); visible `[9]` bool.
    """

    xyz: np.ndarray
    visible: np.ndarray


def load_label_sets(root: str | Path) -> dict[str, dict[int, KeypointLabel]]:
    """Returns imported keypoint labels (`data.labels.load_labels`) by cloth and sample index.

    `root` is one imported folder (holding `labels.json`) or a folder of them (`*/labels.json`);
    two folders for one cloth are an error naming both.
    """
    from trtm_bench.data.labels import LABELS_FILE, load_labels

    root = Path(root)
    folders = [root] if (root / LABELS_FILE).is_file() else sorted(p.parent for p in root.glob(f"*/{LABELS_FILE}"))
    if not folders:
        raise DataError(f"{root}: no {LABELS_FILE} here or in a sub-folder (import labels first: "
                        "trtm-bench import-labels)")
    out: dict[str, dict[int, KeypointLabel]] = {}
    seen: dict[str, Path] = {}
    for folder in folders:
        labels = load_labels(folder)
        if labels.cloth in out:
            raise DataError(f"{folder / LABELS_FILE}: field 'cloth': {labels.cloth!r} is also labelled in "
                            f"{seen[labels.cloth] / LABELS_FILE}")
        seen[labels.cloth] = folder
        out[labels.cloth] = {int(i): KeypointLabel(labels.keypoints_xyz[k], labels.visible[k])
                             for k, i in enumerate(labels.indices)}
    return out


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def load_model(checkpoint: str | Path):
    """Returns the network of a checkpoint (loaded with `weights_only=True`) or of an exported model
    folder (safetensors, `trtm-bench export-model`), in eval mode, and its record: path, sha256 of the
    file the weights came from, epoch, model config and, for an export, `exported_from` (the file name
    and sha256 of the checkpoint it was made from)."""
    from trtm_bench.model.checkpoint import load_model as load_network

    model, cfg, ck = load_network(checkpoint)
    export = ck.get("export")
    if export is not None:  # the sha256 of model.safetensors, checked against config.json by the loader
        record = {"path": str(checkpoint), "sha256": export["weights"]["sha256"], "epoch": ck.get("epoch"),
                  "model_config": ck["model_config"], "exported_from": export.get("checkpoint")}
    else:
        record = {"path": str(checkpoint), "sha256": _sha256(Path(checkpoint)), "epoch": ck.get("epoch"),
                  "model_config": ck["model_config"]}
    return model, cfg, record


def observed_points(depth_u8: np.ndarray, pixel: float, camera_height: float,
                    encoding: DepthEncoding | str = DEFAULT_ENCODING) -> np.ndarray:
    """Returns the back-projected cloth pixels of an 8-bit depth image, metres in the image-centred
    frame: `[N, 3]` (`render.depth.back_project`; the simulated images' quantised encoding by
    default, `data.labels.REAL_DEPTH_ENCODING` for real images)."""
    return back_project(depth_u8, Registration(np.zeros(2), pixel, depth_u8.shape[-1], camera_height), encoding)


def predicted_silhouette(pred_m: np.ndarray, faces: np.ndarray, pixel: float, image_px: int,
                         camera_height: float) -> np.ndarray:
    """Returns the top-view silhouette of predicted meshes (metres, image-centred frame): `[B, S, S]` bool."""
    reg = Registration(np.zeros(2), pixel, image_px, camera_height)
    return np.isfinite(render_heights(pred_m, faces, reg))


@dataclass
class _Batch:
    ids: list[str]
    depth_u8: np.ndarray                 # [B, S, S]
    silhouette: np.ndarray               # [B, S, S] bool
    pixel: np.ndarray                    # [B]
    camera_height: np.ndarray            # [B]
    vertices_m: np.ndarray | None        # [B, V, 3] frame metres
    visible: np.ndarray | None           # [B, V] bool
    keypoints_m: np.ndarray | None       # [B, 9, 3] (NaN rows: no position)
    keypoints_visible: np.ndarray | None  # [B, 9] bool
    keypoints_flagged: np.ndarray | None  # [B, 9] bool: a flag is known
    depth_encoding: DepthEncoding | str = DEFAULT_ENCODING
    images: torch.Tensor | None = None   # [B, 1, I, I] network input made from the files (release), else None


def _synthetic_batches(ds, batch_size: int) -> Iterator[_Batch]:
    tpl = square()
    for batch in DataLoader(ds, batch_size=batch_size, collate_fn=collate):
        cam = batch[schema.CAMERA].double().numpy()
        verts = batch[schema.VERTICES].double().numpy().copy()
        verts[..., :2] -= cam[:, None, :2]
        kp = tpl.keypoints
        yield _Batch(ids=[f"{t}/{int(i)}" for t, i in zip(batch["tier"], batch[schema.SAMPLE_INDEX])],
                     depth_u8=batch[schema.DEPTH_U8].numpy(), silhouette=batch[schema.SILHOUETTE].numpy(),
                     pixel=cam[:, 2], camera_height=cam[:, 3], vertices_m=verts,
                     visible=batch[schema.VISIBLE].numpy(), keypoints_m=verts[:, kp],
                     keypoints_visible=batch[schema.VISIBLE].numpy()[:, kp],
                     keypoints_flagged=np.ones((len(verts), len(kp)), dtype=bool))


def _release_batches(ds, source: Source, split: str, batch_size: int,
                     labels: dict[int, KeypointLabel] | None) -> Iterator[_Batch]:
    from trtm_bench.data.labels import REAL_DEPTH_ENCODING

    cloth = get_template(source.cloth)
    tpl = square()
    for batch in DataLoader(ds, batch_size=batch_size, collate_fn=collate):
        depth = batch[schema.DEPTH_U8].numpy()
        n, size = depth.shape[0], depth.shape[-1]
        view = registered_view(cloth, size)
        pixel, height = view.pixel, view.camera_height
        idx = [int(i) for i in batch[schema.SAMPLE_INDEX]]
        b = _Batch(ids=[f"{source.cloth}/{source.kind}/{split}/{i:06d}" for i in idx], depth_u8=depth,
                   silhouette=batch[schema.SILHOUETTE].numpy(), pixel=np.full(n, pixel),
                   camera_height=np.full(n, height), vertices_m=None, visible=None, keypoints_m=None,
                   keypoints_visible=None, keypoints_flagged=None,
                   depth_encoding=REAL_DEPTH_ENCODING if source.kind == "real" else DEFAULT_ENCODING,
                   images=batch.get(RELEASE_INPUT))
        if source.kind == "simu":
            verts = batch[schema.VERTICES].double().numpy()
            vis = visibility(verts, tpl)  # Eq. 7 on the ground truth, as for our own samples
            b.vertices_m, b.visible = verts, vis
            b.keypoints_m, b.keypoints_visible = verts[:, tpl.keypoints], vis[:, tpl.keypoints]
            b.keypoints_flagged = np.ones((n, N_KEYPOINTS), dtype=bool)
        elif labels is not None:
            b.keypoints_m = np.full((n, N_KEYPOINTS, 3), np.nan)
            b.keypoints_visible = np.zeros((n, N_KEYPOINTS), dtype=bool)
            b.keypoints_flagged = np.zeros((n, N_KEYPOINTS), dtype=bool)
            for j, i in enumerate(idx):
                if i in labels:
                    b.keypoints_m[j] = labels[i].xyz
                    b.keypoints_visible[j] = labels[i].visible
                    b.keypoints_flagged[j] = True
        yield b


def _model_input(b: _Batch, image_size: int) -> torch.Tensor:
    """The network's input of a batch: the release's own (made from its files as the authors make it),
    else the batch's 8-bit images resized by OpenCV's bilinear resize (`data.images.network_input`)."""
    if b.images is not None:
        if b.images.shape[-1] != image_size:
            raise ValueError(f"batch images are {b.images.shape[-1]} px, the model takes {image_size} px")
        return b.images
    return network_input(b.depth_u8, image_size)


def evaluate_source(model, model_cfg, batches: Iterator[_Batch], unit_m: float, test_rotations: int,
                    n_batches: int | None = None, desc: str = "evaluate",
                    coordinate_mean: bool = False, progress: bool = True,
                    refine: Callable[[torch.Tensor, torch.Tensor], torch.Tensor] | None = None) -> list[dict[str, Any]]:
    """Returns one record per sample: its id and each metric of `metrics.METRICS` (NaN if missing).

    `unit_m` scales the prediction's template units to the observed cloth's metres; `refine(pred,
    images)` (template units, model-input images) post-processes each prediction, e.g. the test-time
    optimisation of Table 2's "tune by optimising".
    """
    tpl = square()
    faces = tpl.faces
    symmetries = M.square_symmetries(tpl.n_vertices)
    records: list[dict[str, Any]] = []
    for b in tqdm(batches, total=n_batches, desc=desc, unit="batch", disable=not progress):
        n, size = b.depth_u8.shape[0], b.depth_u8.shape[-1]
        images = _model_input(b, model_cfg.image_size)
        pred_tu = model_predict(model, images, test_rotations, tpl)
        if refine is not None:
            pred_tu = refine(pred_tu, images)
        pred_m = pred_tu.double().numpy() * unit_m
        # Eq. 7 on the prediction; scale-free, so evaluated on the template square
        pred_vis = visibility(pred_tu.double().numpy() * template_unit_m(tpl), tpl)
        nan = np.full(n, np.nan)
        out = {k: nan.copy() for k in M.METRICS}
        if b.vertices_m is not None:
            vm = M.vertex_metrics(pred_m, pred_vis, b.vertices_m, b.visible, symmetries, coordinate_mean)
            out["L_vtx_p"], out["L_vtx_f"] = vm.position_mm.numpy(), vm.flag_pct.numpy()
        if b.keypoints_m is not None:
            km = M.keypoint_metrics(pred_m, pred_vis, b.keypoints_m, b.keypoints_visible, tpl.keypoints,
                                    symmetries, flag_mask=b.keypoints_flagged, coordinate_mean=coordinate_mean)
            # an image without a label gets NaN for both (no positioned and no flagged keypoint)
            out["L_key_p"], out["L_key_f"] = km.position_mm.numpy(), km.flag_pct.numpy()
        sil = np.zeros((n, size, size), dtype=bool)
        pts = []
        for j in range(n):
            sil[j] = predicted_silhouette(pred_m[j], faces, float(b.pixel[j]), size, float(b.camera_height[j]))
            pts.append(observed_points(b.depth_u8[j], float(b.pixel[j]), float(b.camera_height[j]), b.depth_encoding))
        n_max = max(1, max(len(p) for p in pts))
        cloud = np.zeros((n, n_max, 3))
        mask = np.zeros((n, n_max), dtype=bool)
        for j, p in enumerate(pts):
            cloud[j, :len(p)], mask[j, :len(p)] = p, True
        out["L_sil"] = M.silhouette_error(sil, b.silhouette).numpy()
        out["L_cham"] = M.chamfer_mm(cloud, pred_m, mask).numpy()
        out["T_loss"] = M.t_loss(out["L_key_p"], out["L_sil"], out["L_cham"]).numpy()
        for j in range(n):
            records.append({"id": b.ids[j], **{k: float(out[k][j]) for k in M.METRICS}})
    return records


def model_predict(model, images: torch.Tensor, test_rotations: int, template: ClothTemplate) -> torch.Tensor:
    """Returns the reconstruction of each image in template units (`model.infer.predict`): `[B, V, 3]`."""
    from trtm_bench.model.infer import predict

    return predict(model, images, test_rotations=test_rotations, template=template)


def summarise(records: list[dict[str, Any]], missing: dict[str, str], n_resamples: int = N_RESAMPLES,
              confidence: float = CONFIDENCE, seed: int = 0) -> dict[str, dict[str, Any]]:
    """Returns per metric the mean with its bootstrap interval and n, or `missing` with its reason."""
    out: dict[str, dict[str, Any]] = {}
    for k in M.METRICS:
        values = [r[k] for r in records if r.get(k) is not None]
        iv = bootstrap_mean(values, confidence=confidence, n_resamples=n_resamples, seed=seed)
        if iv.n == 0:
            out[k] = {"mean": None, "ci_low": None, "ci_high": None, "n": 0,
                      "missing": missing.get(k, "no sample has a value")}
        else:
            out[k] = {**iv.to_dict(), "missing": None}
    return out


def _json_safe(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [{k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in r.items()}
            for r in records]


def _unavailable(reason: str) -> dict[str, Any]:
    return {"available": False, "missing": reason, "origin": None, "n_samples": 0,
            "metrics": {k: {"mean": None, "ci_low": None, "ci_high": None, "n": 0, "missing": reason}
                        for k in M.METRICS},
            "samples": []}


def evaluate(checkpoint: str | Path, variant: str, *, synthetic: str | Path | None = None,
             release: str | Path | None = None, labels: str | Path | None = None,
             test_rotations: int = 8, image_size: int | None = None, synthetic_split: str = "test",
             release_split: str = "test", batch_size: int = 8,
             sources: tuple[str, ...] | None = None, n_resamples: int = N_RESAMPLES,
             confidence: float = CONFIDENCE, seed: int = 0, coordinate_mean: bool = True,
             tune_steps: int | None = None, limit: int | None = None, progress: bool = True) -> dict[str, Any]:
    """Returns the evaluation result of one checkpoint on the Table 1 sources (schema: `RESULT_SCHEMA`).

    Args:
        checkpoint: a `best.pt` of `model.train` (loaded with weights_only), or a model folder of
            `trtm-bench export-model` (or its `model.safetensors`).
        variant: the name of the model variant (a Table 2 row key, e.g. "synthetic_trained").
        synthetic: a generated data folder; its `synthetic_split` split is T_simu.
        release: the TRTM release root (`<cloth>/{simu,real}/<release_split>`).
        labels: imported keypoint labels of real images (`load_label_sets`).
        test_rotations: 8 for the paper's test-time selection, 1 for none.
        image_size: side at which release images are evaluated (px); None: their native size (552 for
            the Blender samples, 720 for the real images). Our samples keep their own size. The network's
            input of a release image is made from its file as the authors' loader makes it (OpenCV
            bilinear to 720, then to the model's input side), whatever this size.
        sources: which of `SOURCES` to evaluate (default all).
        coordinate_mean: position errors (L_vtx,p, L_key,p) averaged over x, y, z as well as over points,
            as the authors' code computes the paper's Table 1 (default); False: Eq. 9 read literally, the
            per-point sum |dx| + |dy| + |dz|, three times as large.
        tune_steps: refine each prediction by this many steps of `model.tune.tune_by_optimising`
            (pixel-wise losses against its own image; Table 2's "tune by optimising"); None: no refinement.
        limit: evaluate only the first `limit` samples of each source (quick runs); None: all.
    """
    if variant.strip() == "":
        raise ValueError("variant: expected a non-empty name")
    if test_rotations < 1:
        raise ValueError(f"test_rotations must be >= 1, got {test_rotations}")
    if limit is not None and limit < 1:
        raise ValueError(f"limit must be >= 1 or None, got {limit}")
    names = tuple(SOURCES) if sources is None else tuple(sources)
    unknown = [s for s in names if s not in SOURCES]
    if unknown:
        raise ValueError(f"sources: unknown {unknown}; expected some of {list(SOURCES)}")
    refine = None
    if tune_steps is not None:
        if tune_steps < 1:
            raise ValueError(f"tune_steps must be >= 1 or None, got {tune_steps}")
        from trtm_bench.model.tune import TuneConfig, tune_by_optimising

        tune_cfg = TuneConfig(steps=int(tune_steps), seed=seed)

        def refine(pred: torch.Tensor, images: torch.Tensor) -> torch.Tensor:
            return tune_by_optimising(pred, images, square(), tune_cfg)[0]
    torch.manual_seed(seed)
    label_sets = load_label_sets(labels) if labels is not None else {}
    model, model_cfg, record = load_model(checkpoint)
    result: dict[str, Any] = {
        "schema": RESULT_SCHEMA, "version": RESULT_VERSION, "variant": variant, "checkpoint": record,
        "test_rotations": int(test_rotations),
        "tune_by_optimising": None if tune_steps is None else {"steps": int(tune_steps)},
        "settings": {"synthetic_split": synthetic_split, "release_split": release_split,
                     "image_size": None if image_size is None else int(image_size),
                     "coordinate_mean": bool(coordinate_mean), "limit": None if limit is None else int(limit),
                     "chamfer": "sqrt of Eq. 12", "t_loss_weights": dict(M.T_LOSS_WEIGHTS),
                     "symmetry": "best of the square template's 4 quarter-turn re-indexings",
                     "bootstrap": {"n_resamples": int(n_resamples), "confidence": float(confidence),
                                   "seed": int(seed), "method": "percentile"}},
        "units": dict(M.UNITS), "sources": {},
    }
    for name in names:
        src = SOURCES[name]
        result["sources"][name] = _evaluate_one(
            src, model, model_cfg, synthetic, release, labels, label_sets, test_rotations, image_size,
            synthetic_split if src.origin == "synthetic" else release_split, batch_size,
            n_resamples, confidence, seed, coordinate_mean, progress, refine, limit)
    return result


def _evaluate_one(src: Source, model, model_cfg, synthetic, release, labels, label_sets, test_rotations, image_size,
                  split, batch_size, n_resamples, confidence, seed, coordinate_mean, progress,
                  refine, limit) -> dict[str, Any]:
    missing: dict[str, str] = {}
    label_map: dict[int, KeypointLabel] | None = None
    if src.origin == "synthetic":
        if synthetic is None:
            return _unavailable("no synthetic data given (--synthetic)")
        ds = load_dataset(synthetic, split=split)
        origin = f"{synthetic} (split {split})"
        unit = template_unit_m(square())
        make: Callable[[Any], Iterator[_Batch]] = partial(_synthetic_batches, batch_size=batch_size)
    else:
        if release is None:
            return _unavailable("no TRTM release given (--release)")
        folder = Path(release) / src.cloth / src.kind / split
        if not folder.is_dir():
            return _unavailable(f"{folder}: not found in the release")
        size = NATIVE_SIZE[src.kind] if image_size is None else int(image_size)
        ds = load_trtm_release(release, src.cloth, kind=src.kind, split=split, image_size=size,
                               input_size=model_cfg.image_size)
        origin = str(folder)
        unit = template_unit_m(get_template(src.cloth) if src.kind == "real" else square())
        if src.kind == "real":
            missing["L_vtx_f"] = missing["L_vtx_p"] = "no ground-truth mesh for real images"
            if labels is None:
                reason = "no keypoint labels (--labels)"
            else:
                label_map = label_sets.get(src.cloth) or None
                reason = f"no keypoint labels for {src.cloth} under {labels}"
                if label_map:
                    unknown = sorted(set(label_map) - set(ds.indices))
                    if unknown:
                        raise DataError(f"{labels}: labels for {src.cloth} images {unknown} that {folder} lacks")
            if label_map is None:
                missing["L_key_f"] = missing["L_key_p"] = reason
                missing["T_loss"] = f"needs L_key_p: {reason}"
        make = partial(_release_batches, source=src, split=split, batch_size=batch_size, labels=label_map)
    if len(ds) == 0:
        return _unavailable(f"{origin}: no samples")
    if limit is not None and len(ds) > limit:
        ds = Subset(ds, range(limit))
    n_batches = math.ceil(len(ds) / batch_size)
    records = evaluate_source(model, model_cfg, make(ds), unit, test_rotations, n_batches,
                              desc=f"evaluate {src.name}", coordinate_mean=coordinate_mean, progress=progress,
                              refine=refine)
    if src.kind == "real" and label_map is not None:
        missing["L_key_f"] = missing["L_key_p"] = "no labelled image has a value"
        missing["T_loss"] = "needs L_key_p"
    records = _json_safe(records)
    return {"available": True, "missing": None, "origin": origin, "cloth": src.cloth, "kind": src.kind,
            "n_samples": len(records), "labelled": None if label_map is None else len(label_map),
            "metrics": summarise(records, missing, n_resamples, confidence, seed), "samples": records}
