"""Generate one tier of simulated cloths as checksummed shards (resumable, shardable)."""

from __future__ import annotations

import hashlib
import json
import logging
import re
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

import trtm_bench
from trtm_bench.cloth.params import ClothParams, StepParams
from trtm_bench.cloth.simulator import ClothSimulator
from trtm_bench.cloth.templates import get_template
from trtm_bench.cloth.tiers import TIERS, TierRanges, simulate_tier
from trtm_bench.data import schema
from trtm_bench.data.shards import MANIFEST, shard_files, shard_name, verify_shard, write_manifest, write_shard
from trtm_bench.errors import InputError
from trtm_bench.io import atomic_temp_files, hash_files
from trtm_bench.render.depth import depth_image, render_heights, silhouette
from trtm_bench.render.registration import register
from trtm_bench.render.sensor import Calibration, pixel_xy
from trtm_bench.render.visibility import visibility

log = logging.getLogger(__name__)

# The code a shard's content comes from: the simulator, the renderer and the writer.
GENERATOR_CODE = ("cloth", "render", "data/generate.py", "data/shards.py", "data/schema.py")

# Bounds of generate's arguments: far beyond any real use (the paper's set is 120k samples in
# shards of 500), near enough that a typo fails at once instead of filling the disk or memory.
MAX_COUNT = 10_000_000           # samples of one tier
MAX_SHARD_SIZE = 4096            # samples one shard holds (all in memory while it is made: ~0.2 MB each at 224 px)
MAX_BATCH = 4096                 # cloths simulated together
IMAGE_SIZE_RANGE = (16, 2048)    # side of the registered images, px
MAX_SEED = 2 ** 63 - 1
MAX_JOBS = 100_000
# A manifest temp file this old is left from a killed write (a manifest is written in milliseconds).
STALE_MANIFEST_TEMP_S = 60.0


class GenerateError(InputError):
    """An argument of `generate_tier` is of the wrong type or out of its range."""


def _bounded_int(name: str, value: Any, low: int, high: int) -> int:
    # bool is an int to Python, never a count to a person.
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise GenerateError(f"{name}: expected an integer in [{low}, {high}], got {value!r}")
    if not low <= int(value) <= high:
        raise GenerateError(f"{name}: expected an integer in [{low}, {high}], got {int(value)}")
    return int(value)


def generator_code_sha256() -> str:
    """sha256 over the source of `GENERATOR_CODE` (paths and contents, in order): shards made by
    other code are remade, so a dataset never mixes what two versions of the simulator made."""
    root = Path(trtm_bench.__file__).parent
    return hash_files(hashlib.sha256(), [root / e for e in GENERATOR_CODE], root).hexdigest()


def sample_seed(base_seed: int, tier: str, index: int) -> int:
    """The seed of sample `index` of `tier`: independent of shard size, batch and job layout."""
    ss = np.random.SeedSequence([int(base_seed), TIERS.index(tier), int(index)])
    return int(ss.generate_state(1, dtype=np.uint32)[0])


def observe(vertices: np.ndarray, template, image_size: int,
            calibration: Calibration | None = None) -> dict[str, np.ndarray]:
    """The registered top-view observation of each mesh: heights, 8-bit depth, silhouette, camera
    and vertex visibility (the per-sample image fields of the schema). With a `calibration`, the
    heights and depth are what that sensor reports on the cloth (the silhouette stays the true one).

    Shapes: vertices `[B, V, 3]` metres -> arrays with leading dimension B.
    """
    reg = register(vertices, template, image_size)
    heights = render_heights(vertices, template.faces, reg)
    sil = silhouette(heights)
    if calibration is not None and not calibration.identity:
        pixel = np.broadcast_to(np.asarray(reg.pixel, dtype=np.float64), (len(vertices),))
        heights = np.where(sil, calibration.apply(heights, pixel_xy(pixel, image_size)), heights)
    camera = np.concatenate([np.asarray(reg.centre).reshape(-1, 2),
                             np.full((len(vertices), 1), reg.pixel),
                             np.full((len(vertices), 1), reg.camera_height)], axis=1)
    return {
        schema.HEIGHT: np.where(sil, heights, 0.0).astype(np.float16),
        schema.DEPTH_U8: depth_image(heights),
        schema.SILHOUETTE: sil,
        schema.CAMERA: camera,
        schema.VISIBLE: visibility(vertices, template),
    }


@dataclass(frozen=True)
class ShardSpec:
    """Everything a job needs to make any shard of a tier (picklable, for remote workers)."""

    tier: str
    count: int
    seed: int
    shard_size: int
    batch: int
    template: str
    params: ClothParams
    step: StepParams
    device: str
    config_sha: str
    image_size: int = 224
    slip: float = 0.0
    calibration: Calibration | None = None
    ranges: TierRanges | None = None


def make_shard(spec: ShardSpec, index: int, out: str | Path, on_batch=None) -> tuple[int, int]:
    """Simulate and write shard `index` of a tier; returns (samples written, draws rejected)."""
    out = Path(out)
    tmpl = get_template(spec.template)
    sim = ClothSimulator(tmpl, spec.params, spec.step, device=spec.device)
    first = index * spec.shard_size
    indices = list(range(first, min(spec.count, first + spec.shard_size)))
    seeds = [sample_seed(spec.seed, spec.tier, i) for i in indices]
    verts, acts, attempts = [], [], []
    rejected = 0
    rejections: list[dict[str, Any]] = []
    renders: dict[str, list[np.ndarray]] = {k: [] for k in (schema.HEIGHT, schema.DEPTH_U8, schema.SILHOUETTE,
                                                              schema.CAMERA, schema.VISIBLE)}
    for b0 in range(0, len(seeds), spec.batch):
        res = simulate_tier(sim, spec.tier, seeds[b0:b0 + spec.batch], slip=spec.slip, ranges=spec.ranges)
        for key, value in observe(res.vertices, tmpl, spec.image_size, spec.calibration).items():
            renders[key].append(value)
        verts.append(res.vertices.astype(np.float32))
        acts += [json.dumps(p) for p in res.params]
        attempts.append(res.attempts)
        rejected += len(res.rejected)
        rejections += [{"seed": sd, "draw": dr, "reason": why} for sd, dr, why in res.rejected]
        if on_batch is not None:
            on_batch(len(res.seeds))
    arrays = {
        schema.VERTICES: np.concatenate(verts), schema.SEED: np.array(seeds, dtype=np.int64),
        schema.ATTEMPTS: np.concatenate(attempts).astype(np.int64), schema.ACTIONS: np.array(acts),
        schema.SAMPLE_INDEX: np.array(indices, dtype=np.int64),
        schema.KEYPOINTS: tmpl.keypoints.astype(np.int64), schema.FACES: tmpl.faces.astype(np.int64),
    }
    arrays.update({k: np.concatenate(v) for k, v in renders.items()})
    write_shard(out / shard_name(index), arrays, {"index": index, "first_sample": first, "tier": spec.tier,
                                                  "config_sha256": spec.config_sha, "rejected_draws": rejected,
                                                  "rejections": rejections})
    return len(indices), rejected


def _tidy(out: Path, tier: str, count: int, shard_size: int, n_shards: int, job_i: int, job_k: int) -> None:
    # Before generating into `out`: remove the temp files that killed writes of this job's own files
    # left, and the shards (with their sidecars) beyond `count` that an earlier, larger run made;
    # both said in the log. Any other file, even one named like a shard, is left as it is.
    own = atomic_temp_files(out, r"shard-\d{5,}\.(?:npz|json)")
    # Shard k is written only by job k % K; the manifest by every job, so only an old temp of it is stale.
    stale = [f for f in own if int(f.name.split(".")[1].split("-")[1]) % job_k == job_i]
    stale += atomic_temp_files(out, re.escape(MANIFEST), older_than_s=0.0 if job_k == 1 else STALE_MANIFEST_TEMP_S)
    if stale:
        log.warning("%s: removing %d temp files of killed writes: %s", out, len(stale),
                    ", ".join(f.name for f in stale))
        for f in stale:
            f.unlink(missing_ok=True)
    shards, strays = shard_files(out, ".npz")
    sidecars, side_strays = shard_files(out, ".json")
    if strays or side_strays:
        log.warning("%s: %s: not shard names this generator writes (shard-NNNNN.npz/.json); ignored and left "
                    "as they are", out, ", ".join(p.name for p in strays + side_strays))
    beyond = sorted(i for i in set(shards) | set(sidecars) if i >= n_shards)
    if beyond:
        names = [p.name for i in beyond for p in (shards.get(i), sidecars.get(i)) if p is not None]
        log.warning("%s: removing %s: tier %s now has %d samples in %d shards of %d, these are beyond it "
                    "(made by an earlier run with a larger count)", out, ", ".join(names), tier, count, n_shards,
                    shard_size)
        for i in beyond:
            for p in (shards.get(i), sidecars.get(i)):
                if p is not None:
                    p.unlink(missing_ok=True)


def generate_tier(tier: str, count: int, out: str | Path, *, seed: int = 0, shard_size: int = 64,
                  batch: int = 32, template: str = "template_square", params: ClothParams | None = None,
                  step: StepParams | None = None, job: tuple[int, int] = (0, 1), device: str = "cpu",
                  progress: bool = True, executor: str = "local", ray_address: str | None = None,
                  ray_workers: int | None = None, image_size: int = 224, slip: float = 0.0,
                  calibration: Calibration | None = None, ranges: TierRanges | None = None) -> dict[str, Any]:
    """Simulate `count` samples of `tier` into `out/shard-*.npz`; skips shards that already verify.

    `ranges`: the tiers' action ranges (`cloth.tiers.TIER_RANGES`); recorded in the manifest (and part
    of the shards' config) only when they differ from the `paper` defaults.

    `slip` and `calibration` extend the model beyond the cloth `params` (a gap analysis's fitted
    gripper and sensor layers, `gap.extend`): the grippers' pinch loses that fraction of their
    displacement, and the stored heights/depth are what that sensor reports. Both are recorded in
    the manifest (and change the shards' config) only when they differ from a perfect gripper/sensor.

    `job=(i, k)` makes this call produce only shards with index % k == i, so k independent jobs
    share the work; each writes the manifest of the shards that exist when it finishes.
    `executor="ray"` runs this job's shards as Ray tasks: on a local Ray of `ray_workers` CPUs, or on
    the cluster at `ray_address` (workers must see `out`, e.g. a shared file system).

    Before it starts, the call removes (and logs) what its own earlier runs left in `out`: temp files
    of killed writes of its shards (and of the manifest), and shards beyond `count`. Files that only
    look like shards (`shard-final.npz`) are ignored with a warning and never removed.
    Returns the manifest; raises GenerateError for an argument of the wrong type or out of range
    (`MAX_COUNT`, `MAX_SHARD_SIZE`, `MAX_BATCH`, `IMAGE_SIZE_RANGE`, ...), before anything is written.
    """
    # Every argument is checked before anything is written.
    if tier not in TIERS:
        raise GenerateError(f"tier: expected one of {TIERS}, got {tier!r}")
    count = _bounded_int("count", count, 0, MAX_COUNT)
    shard_size = _bounded_int("shard_size", shard_size, 1, MAX_SHARD_SIZE)
    batch = _bounded_int("batch", batch, 1, MAX_BATCH)
    image_size = _bounded_int("image_size", image_size, *IMAGE_SIZE_RANGE)
    seed = _bounded_int("seed", seed, 0, MAX_SEED)
    if not isinstance(job, (tuple, list)) or len(job) != 2:
        raise GenerateError(f"job: expected (I, K) with 0 <= I < K, got {job!r}")
    job_k = _bounded_int("job K", job[1], 1, MAX_JOBS)
    job_i = _bounded_int("job I", job[0], 0, job_k - 1)
    try:
        slip = float(slip)
    except (TypeError, ValueError):
        raise GenerateError(f"slip: expected a number 0 <= slip < 1, got {slip!r}") from None
    if not 0.0 <= slip < 1.0:  # NaN too
        raise GenerateError(f"slip: expected 0 <= slip < 1, got {slip!r}")
    if ranges is not None and not isinstance(ranges, TierRanges):
        raise GenerateError(f"ranges: expected a cloth.tiers.TierRanges, got {type(ranges).__name__}")
    if executor not in ("local", "ray"):
        raise GenerateError(f"executor: expected 'local' or 'ray', got {executor!r}")
    try:
        get_template(template)  # an unknown template fails here, before any work
    except ValueError as exc:
        raise GenerateError(f"template: {exc}") from None
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    params = params or ClothParams()
    step = step or StepParams()
    meta = {"generator": "trtm-bench", "version": trtm_bench.__version__, "tier": tier, "template": template,
            "count": int(count), "seed": int(seed), "shard_size": int(shard_size), "image_size": int(image_size),
            "cloth_params": params.to_dict(), "step_params": asdict(step), "code_sha256": generator_code_sha256(),
            "units": {"vertices": "m", "frame": "world, z up, table at cloth_params.table_height"}}
    extended = []
    if slip != 0.0:
        meta["gripper_slip"] = float(slip)
        extended.append("gripper_slip")
    if calibration is not None and not calibration.identity:
        meta["sensor_calibration"] = asdict(calibration)
        extended.append("sensor_calibration")
    if ranges is not None and not ranges.is_default:
        meta["tier_ranges"] = ranges.to_dict()
        extended.append("tier_ranges")
    # Shards made under other settings or by other code are stale; the sample count only moves the last shard.
    config = {k: meta[k] for k in ("version", "code_sha256", "tier", "template", "seed", "shard_size", "image_size",
                                   "cloth_params", "step_params", *extended)}
    config_sha = hashlib.sha256(json.dumps(config, sort_keys=True).encode()).hexdigest()
    n_shards = (count + shard_size - 1) // shard_size
    _tidy(out, tier, count, shard_size, n_shards, job_i, job_k)

    def fresh(s: int) -> bool:
        side = verify_shard(out / shard_name(s))
        expected = min(shard_size, count - s * shard_size)
        return (side is not None and side.get("config_sha256") == config_sha and side.get("count") == expected
                and side.get("index") == s and side.get("first_sample") == s * shard_size)

    mine = [s for s in range(n_shards) if s % job_k == job_i]
    todo = [s for s in mine if not fresh(s)]
    log.info("tier %s: %d shards, %d mine, %d to make", tier, n_shards, len(mine), len(todo))
    total = sum(min(shard_size, count - s * shard_size) for s in todo)
    bar = tqdm(total=total, desc=f"generate {tier}", unit="sample", disable=not progress)
    start = time.perf_counter()
    rejected = 0
    spec = ShardSpec(tier, count, seed, shard_size, batch, template, params, step, device, config_sha, image_size,
                     float(slip), calibration, ranges)
    if executor == "local":
        for s in todo:
            n, r = make_shard(spec, s, out, on_batch=lambda k: bar.update(k))
            rejected += r
            bar.set_postfix(rejected=rejected)
    else:
        import ray

        if not ray.is_initialized():
            ray.init(address=ray_address, num_cpus=None if ray_address else ray_workers,
                     include_dashboard=False, log_to_driver=False)
        remote = ray.remote(num_cpus=1)(make_shard)
        pending = [remote.remote(spec, s, str(out)) for s in todo]
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            n, r = ray.get(done[0])
            rejected += r
            bar.update(n)
            bar.set_postfix(rejected=rejected)
    bar.close()
    meta["config_sha256"] = config_sha
    manifest = write_manifest(out, meta)
    elapsed = time.perf_counter() - start
    if total:
        log.info("tier %s: %d samples in %.1f s (%.2f samples/s), %d draws rejected", tier, total, elapsed,
                 total / elapsed, rejected)
    return manifest
