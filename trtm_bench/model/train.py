"""Training of the reconstruction GNN on generated shards: seeded, checkpointed every epoch, resumable."""

from __future__ import annotations

import csv
import hashlib
import io
import json
import logging
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from torch.utils.data import DataLoader
from tqdm import tqdm

from trtm_bench.cloth.templates import square
from trtm_bench.data import schema
from trtm_bench.data.images import network_input
from trtm_bench.data.loaders import collate, load_dataset
from trtm_bench.io import atomic_write_bytes, atomic_write_json, atomic_write_text
from trtm_bench.model.checkpoint import CHECKPOINT_VERSION, load_checkpoint
from trtm_bench.model.gnn import GNNConfig, TemplateGNN
from trtm_bench.model.losses import keypoint_loss, vertex_loss
from trtm_bench.model.symmetry import reindex_to_closest_rotation
from trtm_bench.render.registration import metres_to_template_units
from trtm_bench.render.sensor import make_sensor

if TYPE_CHECKING:
    from trtm_bench.config import Params

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation settings (defaults: the authors' released training, Adam 1e-4, batch 32).

    keypoint_weight: weight of the keypoint L1 next to the vertex L1 (0.1 as released).
    augment: random quarter turns of image and mesh (p = 0.5), as released.
    noise: sensor noise on cloth pixels of the training images, by name of `render.sensor`
        ("two_scale" is the authors' training noise); None for clean images.
    """

    epochs: int = 200
    batch_size: int = 32
    lr: float = 1e-4
    lr_decay_every: int = 100
    keypoint_weight: float = 0.1
    seed: int = 0
    augment: bool = True
    noise: str | None = "two_scale"


def train_config_from_params(params: Params | dict[str, Any]) -> TrainConfig:
    """The `TrainConfig` of params.yaml, typed (`config.load_params`) or as parsed YAML: the active
    profile's epochs/batch (and lr / lr_decay_every where the profile gives them) over the `train` section.

    Raises KeyError, TypeError or ValueError for a missing or malformed field of a parsed dict.
    """
    if not isinstance(params, dict):
        profile, tr = params.profile, params.train
        decay = tr.lr_decay_every if profile.lr_decay_every is None else profile.lr_decay_every
        return TrainConfig(epochs=profile.epochs, batch_size=profile.train_batch,
                           lr=tr.lr if profile.lr is None else profile.lr, lr_decay_every=decay,
                           keypoint_weight=tr.keypoint_weight, seed=params.base.seed, augment=tr.augment,
                           noise=tr.noise)
    base, tr = params["base"], params["train"]
    profile = params["profiles"][base["profile"]]
    return TrainConfig(epochs=int(profile["epochs"]), batch_size=int(profile["train_batch"]),
                       lr=float(profile.get("lr", tr["lr"])),
                       lr_decay_every=int(profile.get("lr_decay_every", tr["lr_decay_every"])),
                       keypoint_weight=float(tr["keypoint_weight"]), seed=int(base["seed"]),
                       augment=bool(tr["augment"]), noise=tr.get("noise"))


def _noisy(batch: dict[str, Any], sensor, seed: int, epoch: int, indices: list[int]) -> dict[str, Any]:
    # Noise is added on the 8-bit image before it is resized, as on a real sensor's output; each
    # sample's noise is seeded by (seed, epoch, sample position), so it does not depend on how the
    # global batch is split between processes.
    images = batch[schema.DEPTH_U8].numpy()
    noisy = np.stack([sensor.apply(img.astype(np.float64), np.random.default_rng([seed, epoch, int(i)]))
                      for img, i in zip(images, indices)])
    out = dict(batch)
    out[schema.DEPTH_U8] = torch.from_numpy(np.clip(np.rint(noisy), 0, 255).astype(np.uint8))
    return out


def batch_to_tensors(batch: dict[str, Any], image_size: int, template) -> tuple[torch.Tensor, torch.Tensor]:
    """Network input and target of a collated batch: depth `[B, 1, S, S]` in [0, 1] (the 8-bit images
    resized by OpenCV's bilinear resize, as the authors' transform does: `data.images.network_input`) and
    vertices in template units in the registered image-centred frame, re-indexed to the closest grid rotation.

    Shapes: -> image `[B, 1, S, S]`, target `[B, V, 3]`.
    """
    img = network_input(batch[schema.DEPTH_U8], image_size)
    verts = batch[schema.VERTICES].double().clone()
    verts[..., :2] -= batch[schema.CAMERA][:, None, :2].double()
    target = torch.from_numpy(metres_to_template_units(verts.numpy(), template)).float()
    rest = torch.from_numpy(metres_to_template_units(template.vertices_rest, template)).float()
    target, _ = reindex_to_closest_rotation(target, rest)
    return img, target


def _augment(img: torch.Tensor, target: torch.Tensor, gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    # With p = 0.5 a quarter turn of image and mesh (as released), then re-index the mesh again.
    k = int(torch.randint(0, 4, (1,), generator=gen)) if torch.rand(1, generator=gen) < 0.5 else 0
    if k == 0:
        return img, target
    img = torch.rot90(img, k, dims=(-2, -1))
    c, s = math.cos(k * math.pi / 2), math.sin(k * math.pi / 2)
    rot = torch.tensor([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]], dtype=target.dtype)
    return img, target @ rot.T


def _resumable(train_cfg: TrainConfig, data_id: str | None = None, init_id: str | None = None) -> dict[str, Any]:
    # Everything but the epoch count, the data and the starting weights: a longer run may continue a
    # shorter one on the same samples from the same start, nothing else may.
    out = {k: v for k, v in asdict(train_cfg).items() if k != "epochs"}
    if data_id is not None:
        out["data"] = data_id
    if init_id is not None:
        out["init"] = init_id
    return out


def save_checkpoint(path: Path, model: TemplateGNN, opt, epoch: int, best: float, cfg: GNNConfig,
                    train_cfg: TrainConfig | None = None, data_id: str | None = None,
                    init_id: str | None = None) -> None:
    """Write a checkpoint atomically (a killed run keeps the previous one)."""
    buf = io.BytesIO()
    torch.save({"version": CHECKPOINT_VERSION, "model_config": asdict(cfg), "epoch": epoch, "best_val": best,
                "train_config": _resumable(train_cfg, data_id, init_id) if train_cfg else {},
                "model": model.state_dict(), "optimizer": opt.state_dict()}, buf)
    atomic_write_bytes(path, buf.getvalue())


# Training keeps every shard of its split in memory when the decoded samples take at most this much;
# a larger set is shuffled a window of shards at a time (a shuffle buffer, as streaming loaders do).
CACHE_BUDGET_BYTES = 6 * 1024 ** 3
WINDOW_SHARDS = 8


def _global_batches(n: int, batch_size: int, world: int, gen: torch.Generator,
                    shards: np.ndarray | None = None, window: int = WINDOW_SHARDS) -> list[list[int]]:
    # One shuffled order for all processes; a last batch smaller than the process count is dropped
    # so that every process takes part in every step. With `shards` (the shard of each sample), the
    # shards are shuffled, taken `window` at a time, and the samples shuffled within each window, so
    # a loader caching `window` shards reads each shard once an epoch.
    if shards is None:
        order = torch.randperm(n, generator=gen).tolist()
    else:
        distinct = torch.randperm(int(shards.max()) + 1 if len(shards) else 0, generator=gen).tolist()
        order = []
        for w in range(0, len(distinct), window):
            members = np.flatnonzero(np.isin(shards, distinct[w:w + window]))
            order += members[torch.randperm(len(members), generator=gen).numpy()].tolist()
    batches = [order[i:i + batch_size] for i in range(0, n, batch_size)]
    return [b for b in batches if len(b) >= world]


def _write_outputs(out: Path, history: list[dict[str, float]], best: float, template) -> None:
    row = history[-1]
    text = io.StringIO()
    writer = csv.DictWriter(text, fieldnames=list(row))
    writer.writeheader()
    writer.writerows(history)
    atomic_write_text(out / "history.csv", text.getvalue())
    atomic_write_json(out / "metrics.json", {"epoch": int(row["epoch"]), "best_val_vertex_l1": best, **row,
                                             "val_vertex_mm": row["val_vertex_l1"] / 3 * 1000 * template.longest_edge / 2})


def train(data: str | Path, out: str | Path, model_cfg: GNNConfig = GNNConfig(),
          train_cfg: TrainConfig = TrainConfig(), progress: bool = True, device: str = "cpu",
          init: str | Path | None = None) -> dict[str, Any]:
    """Train on the `train` split of `data`, validate on `val`; writes `last.pt`, `best.pt`,
    `metrics.json` and `history.csv` under `out`, resuming from `last.pt` when it exists.

    `init`: a checkpoint of the same model config whose weights a fresh run starts from (fine-tuning;
    a fresh optimiser); None starts from the seeded initialisation.

    Under `torchrun` (WORLD_SIZE > 1) the processes split each global batch of
    `train_cfg.batch_size` samples, average gradients (DistributedDataParallel), share batch-norm
    statistics, and process 0 writes the files; the result is that of one process on the same
    batches. Returns the final metrics.
    """
    from trtm_bench.model.distributed import global_batch_norm, rank_device, setup

    ctx = setup(device)
    device = rank_device(device)
    out = Path(out)
    torch.manual_seed(train_cfg.seed)
    template = square()
    train_ds = load_dataset(data, split="train", cache_shards=None)
    # Shuffled access: every shard cached when the split fits in memory, else a window at a time.
    windows = None
    if train_ds.memory_bytes() > CACHE_BUDGET_BYTES:
        train_ds.cache_shards = WINDOW_SHARDS
        windows = train_ds.shard_ids()
    val_ds = load_dataset(data, split="val")
    if len(val_ds) == 0:
        val_ds = train_ds
    if ctx.main:  # after the data are read: a refused run leaves no empty model folder behind
        out.mkdir(parents=True, exist_ok=True)
    model = TemplateGNN(model_cfg)
    if ctx.distributed:
        global_batch_norm(model)   # before the optimiser is given the parameters
    opt = torch.optim.Adam(model.parameters(), lr=train_cfg.lr)
    keypoints = torch.as_tensor(template.keypoints)
    rest = torch.from_numpy(metres_to_template_units(template.vertices_rest, template)).float()
    sensor = make_sensor(train_cfg.noise) if train_cfg.noise else None
    start_epoch, best = 0, math.inf
    history: list[dict[str, float]] = []
    last = out / "last.pt"
    ck = load_checkpoint(last, model_cfg) if last.exists() else None
    # The fingerprint of the shards as they are on disk (each checked against the manifest's sha256,
    # and every later read checked again): a changed or replaced shard raises DataError here, and a
    # rebuilt manifest changes the fingerprint, so a run never resumes on other data than its own.
    data_id = train_ds.fingerprint()
    init_ck, init_id = None, None
    if init is not None:
        init_ck = load_checkpoint(init, model_cfg)
        init_id = hashlib.sha256(Path(init).read_bytes()).hexdigest()
    if ck is not None and ck.get("train_config") != _resumable(train_cfg, data_id, init_id):
        if ctx.main:
            log.warning("%s was trained with other settings, data or start (%s); starting afresh with %s", last,
                        ck.get("train_config"), _resumable(train_cfg, data_id, init_id))
        ck = None
    if ck is None and init_ck is not None:
        model.load_state_dict(init_ck["model"])
    if ck is not None:
        model.load_state_dict(ck["model"])
        opt.load_state_dict(ck["optimizer"])
        start_epoch, best = int(ck["epoch"]) + 1, float(ck["best_val"])
        if (out / "history.csv").exists():
            with open(out / "history.csv") as fh:
                history = [{k: float(v) for k, v in row.items()} for row in csv.DictReader(fh)][:start_epoch]
        if ctx.main:
            log.info("resuming from %s at epoch %d", last, start_epoch)
    model.to(device)
    for state in opt.state.values():
        for k, v in state.items():
            if isinstance(v, torch.Tensor) and k != "step":
                state[k] = v.to(device)
    net: torch.nn.Module = model
    if ctx.distributed:
        net = torch.nn.parallel.DistributedDataParallel(model)
    for group in opt.param_groups:
        group.setdefault("initial_lr", train_cfg.lr)
    # x0.1 every lr_decay_every epochs, continued where a resumed run left off.
    sched = torch.optim.lr_scheduler.StepLR(opt, step_size=train_cfg.lr_decay_every, gamma=0.1,
                                            last_epoch=start_epoch - 1)
    for epoch in range(start_epoch, train_cfg.epochs):
        gen = torch.Generator().manual_seed(train_cfg.seed * 1_000_003 + epoch)
        batches = _global_batches(len(train_ds), train_cfg.batch_size, ctx.world, gen, windows)
        mine = [b[ctx.rank::ctx.world] for b in batches]
        loader = DataLoader(train_ds, batch_sampler=mine, collate_fn=collate)
        net.train()
        total, n = 0.0, 0
        bar = tqdm(zip(loader, mine, batches), total=len(batches), desc=f"train epoch {epoch}", unit="batch",
                   disable=not (progress and ctx.main))
        for batch, idx, global_idx in bar:
            if sensor is not None:
                batch = _noisy(batch, sensor, train_cfg.seed, epoch, idx)
            img, target = batch_to_tensors(batch, model_cfg.image_size, template)
            if train_cfg.augment:
                img, target = _augment(img, target, gen)
                target, _ = reindex_to_closest_rotation(target, rest)
            img, target = img.to(device), target.to(device)
            pred = net(img)
            loss = vertex_loss(pred, target) + train_cfg.keypoint_weight * keypoint_loss(pred, target, keypoints)
            # DistributedDataParallel averages gradients over processes; weighting each process's mean
            # by its share of the global batch makes that average the global batch's mean.
            share = len(idx) * ctx.world / len(global_idx)
            opt.zero_grad()
            (loss * share).backward()
            opt.step()
            step_sum, step_n = ctx.all_sum([float(loss.detach()) * len(idx), float(len(idx))], device)
            total += step_sum
            n += int(step_n)
            bar.set_postfix(loss=total / n)
        sched.step()
        val = evaluate(model, val_ds, model_cfg, template, train_cfg.batch_size, ctx=ctx, device=device)
        row = {"epoch": float(epoch), "train_loss": total / max(n, 1), **val}
        history.append(row)
        if ctx.main:
            if val["val_vertex_l1"] < best:
                save_checkpoint(out / "best.pt", model, opt, epoch, val["val_vertex_l1"], model_cfg, train_cfg,
                                data_id, init_id)
            best = min(best, val["val_vertex_l1"])
            save_checkpoint(last, model, opt, epoch, best, model_cfg, train_cfg, data_id, init_id)
            _write_outputs(out, history, best, template)
        best = min(best, val["val_vertex_l1"])
        ctx.barrier()
    return json.loads((out / "metrics.json").read_text()) if (out / "metrics.json").exists() else {}


@torch.no_grad()
def evaluate(model: TemplateGNN, ds, model_cfg: GNNConfig, template, batch_size: int = 32, ctx=None,
             device: str = "cpu") -> dict[str, float]:
    """Mean vertex L1 (Eq. 9, template units, summed over xyz) on a dataset; under torchrun each
    process evaluates every world-th sample and the sums are shared."""
    model.eval()
    rank, world = (ctx.rank, ctx.world) if ctx is not None else (0, 1)
    mine = list(range(rank, len(ds), world))
    total, n = 0.0, 0
    batches = [mine[i:i + batch_size] for i in range(0, len(mine), batch_size)]
    for batch in DataLoader(ds, batch_sampler=batches, collate_fn=collate):
        img, target = batch_to_tensors(batch, model_cfg.image_size, template)
        total += float(vertex_loss(model(img.to(device)), target.to(device))) * len(img)
        n += len(img)
    if ctx is not None:
        total, n = ctx.all_sum([total, float(n)], device)
    return {"val_vertex_l1": total / max(n, 1)}
