"""The release images through the toolkit's image path before and after it moved to OpenCV.

Before, images were decoded by PIL, the network's input was made by torch's `interpolate` (bilinear,
float: evaluation, `trtm-bench reconstruct`) or PIL's `BILINEAR` resize (8-bit, antialiased: the
measured images of "tune by training"), and the coloured markers were segmented by numpy (float64
HSV) and scipy.ndimage. After, `trtm_bench.data.images` decodes with OpenCV and makes the network's
input as the authors' loader does (`cv2.resize`, INTER_LINEAR, to 720 then to the input side, 8-bit),
and `trtm_bench.data.markers` segments with OpenCV. The "before" paths are rebuilt here from the
earlier code, so this script compares both on the same files:

    PYTHONPATH=. python benchmarks/image_preprocessing.py --release ../shared/trtm_release [--json OUT]

It prints markdown tables: decoded pixels (PIL vs OpenCV), the network input's differences in pixel
values (the input x 255; one value is 0.59 mm of height in the authors' encoding, 255 values per
0.15 m) at the paper's 224 px and the cpu profile's 128 px, and the marker detections of every real
colour photo with a marker scheme.
"""

from __future__ import annotations

import argparse
import itertools
import sys
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from PIL import Image
from scipy import ndimage

from trtm_bench.data import markers
from trtm_bench.data.images import AUTHORS_LOAD_PX, network_input, read_depth_u8, read_rgb

MM_PER_VALUE = 150.0 / 255.0          # the authors' encoding: 255 pixel values per 0.15 m of height
INPUT_SIDES = (224, 128)              # the paper's network input; the cpu profile's


# --- before: PIL decoding, torch / PIL resizing ---------------------------------------------------
def pil_rgb(path: Path) -> np.ndarray:
    with Image.open(path) as im:
        return np.array(im.convert("RGB"))


def before_input_interpolate(depth_u8: np.ndarray, side: int) -> np.ndarray:
    """Evaluation and `reconstruct` before: the decoded image / 255, torch bilinear (float) to `side`."""
    img = torch.from_numpy(depth_u8.astype(np.float32) / 255.0)[None, None]
    if img.shape[-1] != side:
        img = F.interpolate(img, size=(side, side), mode="bilinear", align_corners=False)
    return img[0, 0].numpy()


def before_input_pil(depth_u8: np.ndarray, side: int) -> np.ndarray:
    """The measured images of "tune by training" before: PIL BILINEAR (8-bit) to `side`, / 255."""
    if depth_u8.shape != (side, side):
        depth_u8 = np.array(Image.fromarray(depth_u8).resize((side, side), Image.BILINEAR))
    return depth_u8.astype(np.float32) / 255.0


def after_input(depth_u8: np.ndarray, side: int) -> np.ndarray:
    return network_input(depth_u8[None], side, load_px=AUTHORS_LOAD_PX)[0, 0].numpy()


# --- before: the marker segmentation in numpy float64 + scipy.ndimage ----------------------------
def before_hsv(rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    c = rgb.astype(np.float64) / 255.0
    top, bottom = c.max(axis=-1), c.min(axis=-1)
    chroma = top - bottom
    safe = np.where(chroma > 0, chroma, 1.0)
    r, g, b = c[..., 0], c[..., 1], c[..., 2]
    sector = np.where(top == r, ((g - b) / safe) % 6.0, np.where(top == g, (b - r) / safe + 2.0, (r - g) / safe + 4.0))
    hue = np.where(chroma > 0, sector * 60.0, 0.0)
    sat = np.where(top > 0, chroma / np.where(top > 0, top, 1.0), 0.0)
    return hue, sat, chroma


def _band(hue: np.ndarray, band: tuple[float, float]) -> np.ndarray:
    start, end = band
    return (hue >= start) & (hue < end) if start < end else (hue >= start) | (hue < end)


def before_detect(color: np.ndarray, cloth_mask: np.ndarray, scheme: markers.MarkerScheme) -> list[markers.Marker]:
    """The marker blobs as the numpy + scipy segmentation found them (same filters and merging)."""
    side = color.shape[0] / 720.0
    rows, cols = np.nonzero(cloth_mask)
    r0, c0 = max(rows.min() - 4, 0), max(cols.min() - 4, 0)
    color, cloth_mask = color[r0:rows.max() + 5, c0:cols.max() + 5], cloth_mask[r0:rows.max() + 5, c0:cols.max() + 5]
    hue, sat, chroma = before_hsv(color)
    base = float(np.median(sat[cloth_mask]))
    candidate = cloth_mask & (sat >= base + scheme.saturation_margin) & (chroma >= scheme.min_chroma)
    min_area = max(4.0, scheme.min_area_px * side ** 2)
    square = np.ones((3, 3), dtype=bool)
    blobs = []
    for colour in scheme.colours:
        mask = candidate & _band(hue, markers.BANDS[colour])
        mask = ndimage.binary_opening(ndimage.binary_closing(mask, square, iterations=2), square)
        labelled, _ = ndimage.label(mask)
        for i, box in enumerate(ndimage.find_objects(labelled), start=1):
            rr, cc = np.nonzero(labelled[box] == i)
            rr, cc = rr + box[0].start, cc + box[1].start
            area = len(rr)
            if area < min_area or sat[rr, cc].mean() < base + scheme.blob_saturation_margin:
                continue
            cov = np.cov(np.stack([rr, cc]).astype(np.float64), bias=True) + np.eye(2) / 12.0
            minor, major = np.linalg.eigvalsh(cov)
            if np.sqrt(major / minor) <= scheme.max_elongation and np.sqrt(12.0 * minor) >= scheme.min_width_px * side:
                blobs.append(markers.Marker(colour, cc.mean() + c0 + 0.5, rr.mean() + r0 + 0.5, area))
    blobs.sort(key=lambda m: -m.area)
    found: list[markers.Marker] = []
    for blob in blobs:
        near = any(np.hypot(blob.x - m.x, blob.y - m.y) < scheme.merge_px * side for m in found)
        if not near and sum(m.colour == blob.colour for m in found) < len(scheme.colours[blob.colour]):
            found.append(blob)
    return found


def exact_hue(rgb: np.ndarray) -> Fraction:
    """The hue (degrees) of one 8-bit colour, in exact arithmetic."""
    r, g, b = (int(v) for v in rgb)
    top, chroma = max(r, g, b), max(r, g, b) - min(r, g, b)
    if chroma == 0:
        return Fraction(0)
    if top == r:
        return (Fraction(g - b, chroma) % 6) * 60
    return (Fraction(b - r, chroma) + 2) * 60 if top == g else (Fraction(r - g, chroma) + 4) * 60


# --- measurements ---------------------------------------------------------------------------------
def _release_files(release: Path) -> tuple[list[Path], list[Path]]:
    depth = sorted(release.glob("*/real/*/*.real_depth.png")) + sorted(release.glob("*/simu/*/*.simu_depth.png"))
    colour = sorted(release.glob("*/real/*/*.real_color.png"))
    if not depth:
        raise SystemExit(f"{release}: no <cloth>/real|simu/<split>/*_depth.png files (expected the TRTM release)")
    return depth, colour


def decoding(depth_files: list[Path], colour_files: list[Path]) -> dict[str, Any]:
    same = sum(np.array_equal(pil_rgb(p)[..., 0], read_depth_u8(p)) for p in depth_files)
    same += sum(np.array_equal(pil_rgb(p), read_rgb(p)) for p in colour_files)
    return {"files": len(depth_files) + len(colour_files), "identical": int(same)}


def _diff_stats(diffs: list[np.ndarray], cloth: list[np.ndarray]) -> dict[str, float]:
    d = np.concatenate([x.ravel() for x in diffs]) * 255.0
    c = np.concatenate([x.ravel() for x in cloth])
    return {"max": float(d.max()), "mean": float(d.mean()), "mean_cloth": float(d[c].mean()),
            "share_changed": float((d > 1e-3).mean())}


def network_inputs(depth_files: list[Path]) -> list[dict[str, Any]]:
    """Per kind (real, simu), input side and "before" path: |before - after| in pixel values."""
    rows = []
    for kind, side in itertools.product(("real", "simu"), INPUT_SIDES):
        files = [p for p in depth_files if f".{kind}_depth" in p.name]
        acc: dict[str, tuple[list, list, list]] = {"interpolate": ([], [], []), "pil": ([], [], [])}
        for p in files:
            depth = read_depth_u8(p)
            after = after_input(depth, side)
            # cloth pixels, and the interior: cloth pixels whose 5 x 5 neighbourhood is cloth too (no edge)
            cloth = after < 1.0
            interior = ndimage.binary_erosion(cloth, np.ones((5, 5), bool))
            for name, before in (("interpolate", before_input_interpolate), ("pil", before_input_pil)):
                d = np.abs(before(depth, side) - after)
                acc[name][0].append(d)
                acc[name][1].append(cloth)
                acc[name][2].append(interior)
        for name, (diffs, cloth, interior) in acc.items():
            stats = _diff_stats(diffs, cloth)
            inner = np.concatenate([d[m] for d, m in zip(diffs, interior)]) * 255.0
            stats["max_cloth_interior"] = float(inner.max()) if inner.size else float("nan")
            stats["mean_cloth_interior"] = float(inner.mean()) if inner.size else float("nan")
            rows.append({"kind": kind, "images": len(files), "side": side, "before": name, **stats})
    return rows


def marker_detections(colour_files: list[Path]) -> dict[str, Any]:
    """Marker blobs and keypoint proposals before and after on every photo of a cloth with a scheme."""
    out: dict[str, Any] = {"images": 0, "markers_before": 0, "markers_after": 0, "images_differing": 0,
                           "blobs_unmatched": 0, "blobs_changed": 0, "max_centroid_shift_px": 0.0,
                           "max_area_change_px": 0, "visibility_flips": 0, "max_keypoint_shift_px": 0.0,
                           "candidate_pixels_differing": 0, "band_pixels_differing": 0,
                           "band_pixels_exact_before": 0, "band_pixels_exact_after": 0, "per_cloth": {},
                           "differing": []}
    for path in colour_files:
        cloth = path.parents[2].name
        if cloth not in markers.SCHEMES:
            continue
        scheme = markers.SCHEMES[cloth]
        color = read_rgb(path)
        mask = read_depth_u8(path.with_name(path.name.replace("color", "depth"))) != 255
        before = before_detect(pil_rgb(path), mask, scheme)
        after = markers.detect_markers(color, mask, scheme)
        out["images"] += 1
        out["markers_before"] += len(before)
        out["markers_after"] += len(after)
        per = out["per_cloth"].setdefault(cloth, {"before": 0, "after": 0})
        per["before"] += len(before)
        per["after"] += len(after)
        # pair each blob with the nearest unpaired one of its colour within 3 px
        unpaired, changed = list(before), 0
        for a in after:
            twins = [b for b in unpaired if b.colour == a.colour and np.hypot(a.x - b.x, a.y - b.y) < 3.0]
            if not twins:
                continue
            b = min(twins, key=lambda m: np.hypot(a.x - m.x, a.y - m.y))
            unpaired.remove(b)
            shift = float(np.hypot(a.x - b.x, a.y - b.y))
            out["max_centroid_shift_px"] = max(out["max_centroid_shift_px"], shift)
            out["max_area_change_px"] = max(out["max_area_change_px"], abs(a.area - b.area))
            changed += int(a.area != b.area or shift > 1e-9)
        unmatched = len(unpaired) + len(after) - (len(before) - len(unpaired))
        out["blobs_unmatched"] += unmatched
        out["blobs_changed"] += changed
        xy0, vis0 = markers.name_markers(before, cloth, scheme, color.shape[0])
        xy1, vis1 = markers.name_markers(after, cloth, scheme, color.shape[0])
        out["visibility_flips"] += int((vis0 != vis1).sum())
        both = vis0 & vis1
        if both.any():
            out["max_keypoint_shift_px"] = max(out["max_keypoint_shift_px"],
                                               float(np.hypot(*(xy0[both] - xy1[both]).T).max()))
        if unmatched or changed or (vis0 != vis1).any():
            out["images_differing"] += 1
            out["differing"].append(f"{cloth}/{path.name}")
        # the pixels whose hue band the two segmentations disagree on, against the exact hue
        hue0, sat0, chroma0 = before_hsv(color)
        hue1, sat1, _, chroma1 = markers.rgb_to_hsv(color)
        cand0, cand1 = ((mask & (s >= float(np.median(s[mask])) + scheme.saturation_margin) & (c >= scheme.min_chroma))
                        for s, c in ((sat0, chroma0), (sat1, chroma1)))
        out["candidate_pixels_differing"] += int((cand0 != cand1).sum())
        for colour in scheme.colours:
            start, end = markers.BANDS[colour]
            in0, in1 = _band(hue0, (start, end)), markers._in_band(hue1, (start, end))
            for r, c in np.argwhere(cand0 & cand1 & (in0 != in1)):
                exact = start <= exact_hue(color[r, c]) < end
                out["band_pixels_differing"] += 1
                out["band_pixels_exact_before"] += int(exact == in0[r, c])
                out["band_pixels_exact_after"] += int(exact == in1[r, c])
    return out


def markdown(report: dict[str, Any]) -> str:
    dec = report["decoding"]
    lines = [f"Decoded pixels, PIL vs OpenCV: {dec['identical']} of {dec['files']} release PNGs identical.", "",
             "| images | n | input px | before | max | mean | mean on cloth | max / mean in cloth interior "
             "| pixels changed |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in report["network_input"]:
        before = {"interpolate": "torch bilinear (float)", "pil": "PIL BILINEAR (8-bit)"}[r["before"]]
        lines.append(f"| {r['kind']} | {r['images']} | {r['side']} | {before} | {r['max']:.2f} | {r['mean']:.3f} | "
                     f"{r['mean_cloth']:.3f} | {r['max_cloth_interior']:.2f} / {r['mean_cloth_interior']:.3f} | "
                     f"{100 * r['share_changed']:.1f} % |")
    lines += ["", f"(pixel values; x {MM_PER_VALUE:.3f} = mm of height inside the cloth)", ""]
    m = report["markers"]
    per_cloth = ", ".join(f"{c} {v['before']} -> {v['after']}" for c, v in m["per_cloth"].items())
    lines += [f"Markers: {m['images']} photos, {m['markers_before']} blobs before, {m['markers_after']} after "
              f"({per_cloth}); "
              f"{m['images_differing']} photos differ: {m['blobs_unmatched']} blobs without a twin within 3 px, "
              f"{m['blobs_changed']} twins changed, largest centroid shift {m['max_centroid_shift_px']:.3f} px, "
              f"largest area change {m['max_area_change_px']} px; keypoint proposals: {m['visibility_flips']} "
              f"visibility flips, largest shift {m['max_keypoint_shift_px']:.3f} px. Marker candidates (saturation "
              f"and chroma) differ in {m['candidate_pixels_differing']} pixels; candidates whose hue band differs: "
              f"{m['band_pixels_differing']}, in the band of their exact hue before {m['band_pixels_exact_before']}, "
              f"after {m['band_pixels_exact_after']}."]
    return "\n".join(lines)


def checkpoint_effect(checkpoint: Path, release: Path, sources: tuple[str, ...] = (
        "T_blender", "T_real", "Sq_s", "Sq_l", "Rect", "Shirt"), test_rotations: int = 8,
        batch_size: int = 8) -> list[dict[str, Any]]:
    """One model's Table 1 errors on the release images through both input paths: evaluation's before
    (the native image / 255, torch bilinear to the input side) and now (OpenCV to 720 px, then to the
    input side, as the authors' loader). Per source and metric: both means over the same images and the
    paired difference (now - before) with its bootstrap 95 % interval. Keypoint metrics need labels and
    are left out; L_vtx needs meshes (the Blender samples only)."""
    from trtm_bench.cloth.templates import get_template, square
    from trtm_bench.data.release import NATIVE_SIZE, load_trtm_release
    from trtm_bench.eval import evaluate as ev
    from trtm_bench.eval.bootstrap import bootstrap_paired_difference
    from trtm_bench.render.registration import template_unit_m

    model, cfg, _ = ev.load_model(checkpoint)
    side = cfg.image_size
    rows = []
    for name in sources:
        src = ev.SOURCES[name]
        ds = load_trtm_release(release, src.cloth, kind=src.kind, split="test", image_size=NATIVE_SIZE[src.kind],
                               input_size=side)
        unit = template_unit_m(get_template(src.cloth) if src.kind == "real" else square())

        def batches(path: str):
            for b in ev._release_batches(ds, src, "test", batch_size, None):
                if path == "before":
                    b.images = torch.from_numpy(np.stack([before_input_interpolate(d, side) for d in b.depth_u8]))[:, None]
                yield b

        records = {path: ev.evaluate_source(model, cfg, batches(path), unit, test_rotations, progress=False,
                                            coordinate_mean=True, desc=f"{name} {path}")
                   for path in ("before", "now")}
        for metric in ("L_vtx_f", "L_vtx_p", "L_sil", "L_cham"):
            a = np.array([r[metric] for r in records["before"]], dtype=float)
            b = np.array([r[metric] for r in records["now"]], dtype=float)
            ok = np.isfinite(a) & np.isfinite(b)
            if not ok.any():
                continue
            iv = bootstrap_paired_difference(b[ok], a[ok])
            rows.append({"source": name, "metric": metric, "n": int(ok.sum()), "before": float(a[ok].mean()),
                         "now": float(b[ok].mean()), "difference": iv.mean, "ci_low": iv.ci_low,
                         "ci_high": iv.ci_high})
    return rows


def checkpoint_markdown(rows: list[dict[str, Any]], checkpoint: Path) -> str:
    lines = ["", f"Model `{checkpoint}` on both input paths (8 test rotations; difference = now - before, paired "
             "bootstrap 95 % interval over the same images):", "",
             "| source | metric | n | before | now | difference | interval |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['source']} | {r['metric']} | {r['n']} | {r['before']:.3f} | {r['now']:.3f} | "
                     f"{r['difference']:+.3f} | [{r['ci_low']:+.3f}, {r['ci_high']:+.3f}] |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--release", required=True, type=Path, help="the TRTM release root")
    parser.add_argument("--json", type=Path, help="also write the measurements here")
    parser.add_argument("--checkpoint", type=Path, help="also score this model's Table 1 errors on the release "
                        "images through both input paths")
    args = parser.parse_args(argv)
    depth_files, colour_files = _release_files(args.release)
    report = {"decoding": decoding(depth_files, colour_files), "network_input": network_inputs(depth_files),
              "markers": marker_detections(colour_files)}
    print(markdown(report))
    if args.checkpoint:
        report["checkpoint"] = {"path": str(args.checkpoint), "rows": checkpoint_effect(args.checkpoint, args.release)}
        print(checkpoint_markdown(report["checkpoint"]["rows"], args.checkpoint))
    if args.json:
        from trtm_bench.io import atomic_write_json

        atomic_write_json(args.json, report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
