"""Benchmark of the gap analysis: a rig with hidden effects, and a confusion matrix of hidden vs named causes.

The rig is written independently of `trtm_bench.gap` (it imports no cause, forward model or fit
from it): it simulates a calibration protocol of paired episodes with its own modified
`ClothParams`, perturbs the gripper programmes and the rendered depth itself, adds sensor noise,
and writes the result as a measured folder in the documented format with plain json/csv/numpy.
`write_world` is what the tests use to hide an effect; `run_bench` sweeps seeds and magnitudes.

Hidden effects and their realistic magnitudes (drawn by seed; signs at random where both occur):

=================  ==========================================================================
thickness          3-3.5 mm or 7.5-10 mm (model: 5 mm)
bending            rigidity x or / 5-12 (fabrics span orders of magnitude)
anisotropy         warp/weft ratio 5-12 or its inverse, geometric mean kept
friction           0.15-0.3 or 1.2-1.6 (model: 0.6)
air_drag           C_d 4-8 (model: 1; a fluttering porous sheet)
stretch            stiffness / 15-40 (a knit instead of a woven cloth)
gripper_slip       10-30 % of the gripper's displacement lost
depth_noise        sigma grows by 3-8 mm per m^2 of distance squared (1.7-4.5 mm at 0.75 m)
depth_calibration  scale error 3-8 % and offset 1-3 mm
tilt               camera 0.6-1.5 degrees off the table normal, in a random direction
=================  ==========================================================================

Effects outside the analysis' library (`OUTSIDE`: no cause models them; the analysis should name
nothing and say the gap is unexplained):

=================  ==========================================================================
stripes            a structured-light sensor's fringe artefact: depth error A sin(2 pi x / L + phi),
                   A 2-4 mm, L 4-8 pixels, along a random image direction
shrinkage          a washed cloth 4-7 % smaller than the template the folder states (it lies flat,
                   and is measured and grasped, at its own size)
=================  ==========================================================================
"""

from __future__ import annotations

import csv
import io
import logging
import math
import time
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from trtm_bench.cloth.params import ClothParams, StepParams
from trtm_bench.cloth.simulator import ClothSimulator
from trtm_bench.cloth.templates import square
from trtm_bench.cloth.trajectory import FRAME_DT, GripperTrajectory, smooth_path
from trtm_bench.io import atomic_write_bytes, atomic_write_json, atomic_write_text
from trtm_bench.render.depth import render_heights
from trtm_bench.render.registration import Registration

log = logging.getLogger(__name__)

HIDDEN = ("thickness", "bending", "anisotropy", "friction", "air_drag", "stretch", "gripper_slip",
          "depth_noise", "depth_calibration", "tilt")
OUTSIDE = ("stripes", "shrinkage")
SIDE_M = 0.30
RESOLUTION = 11
IMAGE_PX = 64
PIXEL_M = 0.60 / IMAGE_PX
CAMERA_HEIGHT_M = 0.75
DEPTH_SIGMA_M = 0.001
KEYPOINT_SIGMA_M = 0.001
TRACK_EVERY = 24  # frames between track samples (10 Hz)


def _rig_template():
    return square(SIDE_M, RESOLUTION, name=f"square_{SIDE_M:g}m_{RESOLUTION}")


def draw_effect(name: str, rng: np.random.Generator) -> dict[str, float]:
    """A realistic magnitude of one hidden effect (module docstring), as the rig's own parameters."""
    sign = 1.0 if rng.uniform() < 0.5 else -1.0
    if name == "thickness":
        return {"thickness": float(rng.uniform(0.0075, 0.010) if sign > 0 else rng.uniform(0.003, 0.0035))}
    if name == "bending":
        return {"bend_factor": float(rng.uniform(5, 12) ** sign)}
    if name == "anisotropy":
        return {"warp_weft_ratio": float(rng.uniform(5, 12) ** sign)}
    if name == "friction":
        return {"friction": float(rng.uniform(1.2, 1.6) if sign > 0 else rng.uniform(0.15, 0.3))}
    if name == "air_drag":
        return {"air_drag": float(rng.uniform(4.0, 8.0))}
    if name == "stretch":
        return {"stretch_factor": float(1.0 / rng.uniform(15, 40))}
    if name == "gripper_slip":
        return {"slip": float(rng.uniform(0.1, 0.3))}
    if name == "depth_noise":
        return {"noise_b": float(rng.uniform(0.003, 0.008))}
    if name == "depth_calibration":
        return {"depth_scale": float(sign * rng.uniform(0.03, 0.08)),
                "depth_offset_m": float((1 if rng.uniform() < 0.5 else -1) * rng.uniform(0.001, 0.003))}
    if name == "tilt":
        angle = math.radians(rng.uniform(0.6, 1.5)); heading = rng.uniform(0, 2 * math.pi)
        return {"tilt_x": math.tan(angle) * math.cos(heading), "tilt_y": math.tan(angle) * math.sin(heading)}
    if name == "stripes":
        return {"stripe_amplitude_m": float(rng.uniform(0.002, 0.004)),
                "stripe_period_px": float(rng.uniform(4.0, 8.0)), "stripe_phase": float(rng.uniform(0, 2 * math.pi)),
                "stripe_heading": float(rng.uniform(0, math.pi))}
    if name == "shrinkage":
        return {"rest_scale": float(1.0 - rng.uniform(0.04, 0.07))}
    raise ValueError(f"unknown hidden effect {name!r}; expected one of {HIDDEN + OUTSIDE}")


def protocol(template=None, rest_scale: float = 1.0) -> list[dict[str, Any]]:
    """The rig's calibration protocol: 16 episodes of a flat cloth (hang, fold along x and y, drag, toss).

    `rest_scale`: the cloth's true size against the template (a shrunk cloth lies flat at that size,
    and that is where its vertices are measured and grasped).
    Each item: initial vertices `[V, 3]`, grippers (vertices, positions `[T, 3]`, active `[T]`), settle frames.
    """
    t = template or _rig_template()
    x0 = t.vertices_rest.copy(); x0[:, 2] += 0.0025
    centre = x0[:, :2].mean(axis=0)
    x0[:, :2] = centre + rest_scale * (x0[:, :2] - centre)
    c = t.corners  # bl, br, tl, tr
    mid = {"bottom": t.keypoints[1], "left": t.keypoints[3], "right": t.keypoints[5], "top": t.keypoints[7]}
    eps = []

    def add(kind, vertex, waypoints, durations, hold_end, settle):
        start = x0[vertex]
        path = smooth_path(np.vstack([start, waypoints]), np.asarray(durations), FRAME_DT)
        active = np.ones(len(path), bool)
        if not hold_end:
            active[-1] = False
        eps.append({"kind": kind, "x0": x0, "vertex": int(vertex), "path": path, "active": active, "settle": settle})

    for k, v in enumerate(c):  # hang a corner, hold it in the air
        s = x0[v]
        add("hang", v, [s + [0, 0, 0.18], s + [0, 0, 0.18]], [0.4, 0.2], True, 0)
    for v, target in ((c[0], c[2]), (c[1], c[3]), (c[0], c[1]), (c[2], c[3])):  # folds across y and across x
        s, g = x0[v], x0[target] + [0, 0, 0.012]
        add("fold", v, [(s + g) / 2 + [0, 0, 0.10], g], [0.35, 0.35], False, 72)
    for side, d in (("bottom", (0, -1)), ("left", (-1, 0)), ("right", (1, 0)), ("top", (0, 1))):  # drag
        s = x0[mid[side]]; step = np.array([d[0], d[1], 0.0]) * 0.12
        add("drag", mid[side], [s + [0, 0, 0.02], s + step + [0, 0, 0.02]], [0.1, 0.4], False, 72)
    # toss: lift a corner quickly and let go; only the fall is tracked (its landing is chaotic, so
    # the rig measures neither an image nor keypoints after it)
    for k, v in enumerate(c):
        s = x0[v]
        add("toss", v, [s + [0.05 * (-1) ** k, 0, 0.22]], [0.4], False, 48)
    return eps


def _params_for(effect: dict[str, float]) -> ClothParams:
    p = ClothParams()
    ch: dict[str, float] = {}
    if "thickness" in effect:
        ch["thickness"] = effect["thickness"]
    if "bend_factor" in effect:
        ch["bend_rigidity_warp"] = p.bend_rigidity_warp * effect["bend_factor"]
        ch["bend_rigidity_weft"] = p.bend_rigidity_weft * effect["bend_factor"]
    if "warp_weft_ratio" in effect:
        r = math.sqrt(effect["warp_weft_ratio"])
        ch["bend_rigidity_warp"] = ch.get("bend_rigidity_warp", p.bend_rigidity_warp) * r
        ch["bend_rigidity_weft"] = ch.get("bend_rigidity_weft", p.bend_rigidity_weft) / r
    if "friction" in effect:
        ch["friction"] = effect["friction"]
    if "air_drag" in effect:
        ch["air_drag"] = effect["air_drag"]
    if "stretch_factor" in effect:
        ch["stretch_stiffness"] = p.stretch_stiffness * effect["stretch_factor"]
    if "rest_scale" in effect:
        ch["rest_scale"] = effect["rest_scale"]
    return p.replace(**ch)


def _simulate(template, eps: list[dict], params: ClothParams, slip: float) -> tuple[np.ndarray, list[np.ndarray]]:
    """End states `[N, V, 3]` and keypoint tracks (every TRACK_EVERY frames) of the protocol."""
    sim = ClothSimulator(template, params, StepParams(), settle_dist=0.0)
    kp = template.keypoints
    # one batch for all episodes, stepping in track-sized chunks; each episode stops at its own end
    for e in eps:
        path = e["path"]
        if slip:
            path = path[:1] + (1.0 - slip) * (path - path[:1])
        total = len(path) + e["settle"]
        pos = np.vstack([path, np.repeat(path[-1:], e["settle"], axis=0)])
        act = np.concatenate([e["active"], np.zeros(e["settle"], bool)])
        e["_pos"], e["_act"], e["_total"] = pos, act, total
    n = len(eps)
    x = np.stack([e["x0"] for e in eps]).copy(); v = np.zeros_like(x)
    ends = np.array([e["_total"] for e in eps])
    stops = sorted(set(range(TRACK_EVERY, int(ends.max()) + 1, TRACK_EVERY)) | set(int(t) for t in ends))
    out = np.zeros_like(x); tr = [[] for _ in range(n)]
    frame = 0
    for stop in stops:
        alive = np.flatnonzero(ends >= stop)
        if not len(alive):
            break
        pos = np.stack([eps[i]["_pos"][frame:stop] for i in alive])[:, None]
        act = np.stack([eps[i]["_act"][frame:stop] for i in alive])[:, None]
        verts = np.array([[[eps[i]["vertex"]]] for i in alive])
        res = sim.run(x[alive], GripperTrajectory(pos, act, verts, FRAME_DT, 0), v[alive])
        x[alive], v[alive] = res.vertices, res.velocities
        for i in alive:
            if stop % TRACK_EVERY == 0:
                tr[i].append((stop, x[i, kp].copy()))
            if ends[i] == stop:
                out[i] = x[i]
        frame = stop
    return out, [t for t in tr]


def write_world(out: str | Path, hidden: dict[str, dict[str, float]], seed: int = 0,
                depth_png: bool = False) -> dict[str, Any]:
    """Simulate the protocol with hidden effects and write it as a paired measured folder; returns the truth.

    Args:
        out: the folder to write.
        hidden: effect name -> its parameters (as `draw_effect` returns); {} for the null case.
        seed: seeds the sensor and keypoint noise.
        depth_png: write 8-bit PNGs in the authors' encoding (else float .npy metres).
    """
    out = Path(out)
    rng = np.random.default_rng([seed, 7])
    t = _rig_template()
    effect: dict[str, float] = {}
    for v in hidden.values():
        effect.update(v)
    eps = protocol(t, effect.get("rest_scale", 1.0))
    final, tracks = _simulate(t, eps, _params_for(effect), effect.get("slip", 0.0))
    cam = Registration(np.zeros(2), PIXEL_M, IMAGE_PX, CAMERA_HEIGHT_M)
    heights = render_heights(final, t.faces, cam)
    rows, cols = np.meshgrid(np.arange(IMAGE_PX) + 0.5, np.arange(IMAGE_PX) + 0.5, indexing="ij")
    x_m, y_m = (cols - IMAGE_PX / 2) * PIXEL_M, (IMAGE_PX / 2 - rows) * PIXEL_M
    cloth = np.isfinite(heights)
    h = np.where(cloth, heights, 0.0)
    h = (1 + effect.get("depth_scale", 0.0)) * h + effect.get("depth_offset_m", 0.0)
    h = h + effect.get("tilt_x", 0.0) * x_m + effect.get("tilt_y", 0.0) * y_m
    if "stripe_amplitude_m" in effect:
        u = (math.cos(effect["stripe_heading"]) * cols + math.sin(effect["stripe_heading"]) * rows)
        h = h + effect["stripe_amplitude_m"] * np.sin(2 * math.pi * u / effect["stripe_period_px"]
                                                      + effect["stripe_phase"])
    sigma = DEPTH_SIGMA_M + effect.get("noise_b", 0.0) * (CAMERA_HEIGHT_M - h) ** 2
    h = h + rng.standard_normal(h.shape) * sigma
    lines = io.StringIO()
    writer = csv.writer(lines, lineterminator="\n")
    writer.writerow(["episode_id", "depth", "labels", "split", "tier"])
    for i, e in enumerate(eps):
        eid = f"{e['kind']}{i:02d}"
        img = np.where(cloth[i], h[i], np.nan).astype(np.float32)
        if e["kind"] == "toss":
            depth = ""
        elif depth_png:
            from PIL import Image
            values = np.where(cloth[i], np.clip(np.round(204.0 - 1700.0 * img), 0, 254), 255).astype(np.uint8)
            buf = io.BytesIO(); Image.fromarray(values).save(buf, format="PNG")
            atomic_write_bytes(out / "depth" / f"{eid}.png", buf.getvalue()); depth = f"depth/{eid}.png"
        else:
            buf = io.BytesIO(); np.save(buf, img)
            atomic_write_bytes(out / "depth" / f"{eid}.npy", buf.getvalue()); depth = f"depth/{eid}.npy"
        kp = final[i, t.keypoints] + rng.normal(0, KEYPOINT_SIGMA_M, (len(t.keypoints), 3))
        frames = [f for f, _ in tracks[i]]
        tr = np.stack([x for _, x in tracks[i]]) + rng.normal(0, KEYPOINT_SIGMA_M, (len(frames), len(t.keypoints), 3))
        labels = {
            "camera": {"centre_m": [0.0, 0.0], "pixel_m": PIXEL_M, "camera_height_m": CAMERA_HEIGHT_M},
            "initial_vertices_m": e["x0"].tolist(),
            "action": {"frame_dt": FRAME_DT, "settle_frames": int(e["settle"]),
                       "grippers": [{"vertices": [e["vertex"]], "positions_m": e["path"].tolist(),
                                     "active": [bool(a) for a in e["active"]]}]},
            "tracks": {"frames": frames, "xyz_m": tr.tolist()},
        }
        if e["kind"] != "toss":
            labels["keypoints"] = {"xyz_m": kp.tolist(), "visible": [True] * len(t.keypoints)}
        atomic_write_json(out / "labels" / f"{eid}.json", labels)
        writer.writerow([eid, depth, f"labels/{eid}.json", "train" if i % 2 == 0 else "test", ""])
    atomic_write_text(out / "episodes.csv", lines.getvalue())
    meta = {"format": "trtm-bench-measured", "version": 1, "kind": "paired",
            "cloth": {"shape": "square", "side_m": SIDE_M, "resolution": RESOLUTION},
            "depth": {"quantity": "encoded", "encoding": {"values_per_m": 1700.0, "table_value": 204.0, "step_m": None}}
            if depth_png else {"quantity": "height_m"},
            "noise": {"depth_sigma_m": DEPTH_SIGMA_M, "keypoint_sigma_m": KEYPOINT_SIGMA_M},
            "frame_dt": FRAME_DT}
    if depth_png:
        meta["depth"]["camera_height_m"] = CAMERA_HEIGHT_M
    atomic_write_json(out / "measured.json", meta)
    return {"hidden": hidden, "seed": seed}


def run_bench(seeds: int = 3, causes: tuple[str, ...] = HIDDEN, pairs: int = 3, nulls: int = 3,
              out: str | Path | None = None, outside: tuple[str, ...] = OUTSIDE) -> dict[str, Any]:
    """Sweep hidden effects: `seeds` cases per cause, `pairs` two-effect cases, `nulls` null cases.

    Returns the confusion counts (hidden cause -> named cause -> count, "none" for nothing named),
    the false-positive rate over all (case, cause not hidden) trials, magnitude errors and timings.
    """
    import tempfile

    from trtm_bench.gap.fit import analyse_paired  # the analysis under test, only here
    from trtm_bench.gap.measured import load_measured

    cache: dict = {}
    plan: list[tuple[str, list[str], int]] = []
    for k, c in enumerate(causes):
        plan += [(c, [c], 1000 + 100 * k + s) for s in range(seeds)]
    rng = np.random.default_rng(99)
    for s in range(pairs):
        a, b = rng.choice(list(causes), 2, replace=False)
        plan.append((f"{a}+{b}", [str(a), str(b)], 5000 + s))
    plan += [("none", [], 6000 + s) for s in range(nulls)]
    plan += [(f"outside:{c}", [c], 7000 + 100 * k + s) for k, c in enumerate(outside) for s in range(seeds)]
    confusion: dict[str, dict[str, int]] = {}
    cases, trials, false = [], 0, 0
    with tempfile.TemporaryDirectory() as tmp:
        for label, names, seed in tqdm(plan, desc="gap bench"):
            r = np.random.default_rng(seed)
            hidden = {n: draw_effect(n, r) for n in names}
            folder = Path(out or tmp) / f"case_{seed}"
            write_world(folder, hidden, seed)
            t0 = time.perf_counter()
            result = analyse_paired(load_measured(folder), cache=cache, progress=False, seed=seed)
            dt = time.perf_counter() - t0
            row = confusion.setdefault(label, {})
            for n in result.named or ["none"]:
                row[n] = row.get(n, 0) + 1
            for n in HIDDEN:
                if n not in hidden:
                    trials += 1; false += n in result.named
            cases.append({"hidden": hidden, "named": result.named, "first": result.named[:1],
                          "fitted": {n: result.named_fit(n).values for n in result.named}, "seconds": dt,
                          "unexplained": result.unexplained,
                          "unexplained_observables": result.adequacy.get("unexplained_observables", [])})
    inside = [c for c in cases if not set(c["hidden"]) & set(OUTSIDE)]
    singles = [c for c in inside if len(c["hidden"]) == 1]
    return {"confusion": confusion, "false_positive_rate": false / max(trials, 1), "trials": trials,
            "cases": cases, "first_correct": sum(bool(c["named"]) and c["named"][0] in c["hidden"]
                                                  for c in singles) / max(1, len(singles)),
            # the verdict of the goodness-of-fit test: outside-library worlds should be unexplained, the rest not
            "unexplained": {"outside_library": [c["unexplained"] for c in cases if set(c["hidden"]) & set(OUTSIDE)],
                            "in_library": [c["unexplained"] for c in inside]}}


def format_table(report: dict[str, Any]) -> str:
    """The confusion matrix (rows: hidden, columns: named) and the false-positive rate."""
    cols = list(HIDDEN) + ["none"]
    short = {c: c[:8] for c in cols}
    head = "hidden \\ named".ljust(30) + " ".join(short[c].rjust(8) for c in cols)
    lines = [head]
    for label, row in report["confusion"].items():
        lines.append(label[:29].ljust(30) + " ".join(str(row.get(c, 0)).rjust(8) for c in cols))
    lines.append(f"false-positive rate {report['false_positive_rate']:.3f} over {report['trials']} trials; "
                 f"hidden cause named first in {report['first_correct']:.0%} of single-cause cases")
    u = report.get("unexplained") or {}
    for key, label in (("outside_library", "worlds with an effect outside the library"),
                       ("in_library", "worlds with effects of the library or none")):
        v = u.get(key) or []
        if v:
            lines.append(f"unexplained (goodness of fit rejects) in {sum(bool(x) for x in v)} of {len(v)} {label}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """`python -m trtm_bench.bench.gap [--seeds N] [--json PATH]`: run the sweep and print its matrix."""
    import argparse

    parser = argparse.ArgumentParser(description="gap analysis sweep: hidden vs named causes")
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--pairs", type=int, default=3)
    parser.add_argument("--nulls", type=int, default=3)
    parser.add_argument("--no-outside", action="store_true", help="skip the worlds with effects outside the library")
    parser.add_argument("--json", default=None)
    args = parser.parse_args(argv)
    report = run_bench(args.seeds, pairs=args.pairs, nulls=args.nulls, outside=() if args.no_outside else OUTSIDE)
    if args.json:
        atomic_write_json(args.json, report)
    print(format_table(report))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
