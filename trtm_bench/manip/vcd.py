"""A VCD-style single-arm planner: random-shooting pick-and-place through a learned particle dynamics
model over the visible point cloud, trained in this simulator.

What it keeps of VCD (Lin et al. 2021): the state is the visible point cloud (back-projected from the
top-view depth image, voxel-downsampled), a graph network over points within a radius predicts how
the points move under a pick-and-place, and the planner samples candidate pick-and-places (picks on
visible points), predicts each outcome and executes the one whose predicted points cover the most
area. What it is not: VCD's multi-step velocity rollout with learned mesh edges, its 500-sample
planner by default (`n_samples` sets it) or its training set; here the model predicts the points'
net displacement over the whole action in one shot and trains on a few hundred simulated drags.
"""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from tqdm import tqdm

from trtm_bench.cloth import actions
from trtm_bench.cloth.simulator import ClothSimulator
from trtm_bench.cloth.templates import ClothTemplate
from trtm_bench.cloth.tiers import TIERS, simulate_tier
from trtm_bench.cloth.trajectory import GripperTrajectory
from trtm_bench.io import load_torch, save_torch
from trtm_bench.manip.observe import GroundTruthSource, Streams, View, per_cloth
from trtm_bench.manip.policies import Choice
from trtm_bench.manip.querying import MANIP_DRAG, action_simulator

log = logging.getLogger(__name__)
TRAIN_SEED_BASE = 9_000_000
VERSION = 1


@dataclass(frozen=True)
class VCDConfig:
    """voxel_m: point-cloud downsampling cell; radius_m: graph radius; pick_radius_m: points within
    this xy distance of the pick (and near the top) move with the gripper; drag_low/high_m: sampled
    drag lengths; width, steps: the graph network; cover_cell_m: grid of the coverage score."""

    voxel_m: float = 0.015
    radius_m: float = 0.025
    pick_radius_m: float = 0.025
    drag_low_m: float = 0.03
    drag_high_m: float = 0.20
    width: int = 32
    steps: int = 3
    cover_cell_m: float = 0.015


def point_cloud(view: View, b: int, voxel_m: float) -> np.ndarray:
    """The visible surface of cloth `b` as points (m, world), one per occupied voxel: `[N, 3]`."""
    h = view.heights_m[b]
    rows, cols = np.nonzero(np.isfinite(h))
    if not len(rows):
        return np.zeros((0, 3))
    reg = view.registration[b] if view.registration.batched else view.registration
    pts = reg.pixel_to_world(np.stack([rows + 0.5, cols + 0.5], 1), h[rows, cols])
    key = np.floor(pts / voxel_m).astype(np.int64)
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    sums = np.zeros((len(first), 3))
    np.add.at(sums, inverse.ravel(), pts)
    return sums / np.bincount(inverse.ravel())[:, None]


def radius_edges(points: np.ndarray, radius: float) -> np.ndarray:
    """Directed edges between points closer than `radius` (m): `[N, 3]` m -> `[E, 2]` (sender, receiver)."""
    d = np.linalg.norm(points[:, None] - points[None], axis=-1)
    s, r = np.nonzero((d < radius) & (d > 0))
    return np.stack([s, r], 1)


def node_features(points: np.ndarray, pick: np.ndarray, place: np.ndarray, cfg: VCDConfig) -> np.ndarray:
    """Per-point input for one or many actions: position relative to the pick, xy distance to it,
    whether the gripper holds it, and the drag vector.

    Shapes: points `[N, 3]` m, pick / place `[A, 2]` xy m -> `[A, N, 7]` (relative position, m; xy
    distance, m; held, 0 or 1; drag vector, m).
    """
    rel = points[None, :, :] - np.concatenate([pick, np.zeros((len(pick), 1))], 1)[:, None, :]
    dist = np.linalg.norm(rel[..., :2], axis=-1, keepdims=True)
    top = points[:, 2].max() if len(points) else 0.0
    held = ((dist[..., 0] < cfg.pick_radius_m) & (points[None, :, 2] > top - 0.02))[..., None]
    drag = np.broadcast_to((place - pick)[:, None, :], rel.shape[:2] + (2,))
    return np.concatenate([rel, dist, held, drag], -1).astype(np.float32)


class ParticleDynamics(nn.Module):
    """Points + action -> each point's displacement over the pick-and-place (a message-passing GNN).

    Shapes: features `[A, N, 7]` (`node_features`), edges `[E, 2]` (sender, receiver), rel `[E, 4]`
    (receiver minus sender and its length, in units of `radius_m`) -> `[A, N, 3]` m.
    """

    def __init__(self, cfg: VCDConfig = VCDConfig()) -> None:
        super().__init__()
        self.config = cfg
        w = cfg.width
        self.node_in = nn.Sequential(nn.Linear(7, w), nn.ReLU(), nn.Linear(w, w))
        self.edge_in = nn.Sequential(nn.Linear(4, w), nn.ReLU(), nn.Linear(w, w))
        self.edge_mlps = nn.ModuleList(nn.Sequential(nn.Linear(3 * w, w), nn.ReLU(), nn.Linear(w, w))
                                       for _ in range(cfg.steps))
        self.node_mlps = nn.ModuleList(nn.Sequential(nn.Linear(2 * w, w), nn.ReLU(), nn.Linear(w, w))
                                       for _ in range(cfg.steps))
        self.out = nn.Sequential(nn.Linear(w, w), nn.ReLU(), nn.Linear(w, 3))

    def forward(self, features: torch.Tensor, edges: torch.Tensor, rel: torch.Tensor) -> torch.Tensor:
        """Each point's displacement over the action: `[A, N, 3]` m (shapes as the class docstring)."""
        a = features.shape[0]
        h = self.node_in(features)
        e = self.edge_in(rel).unsqueeze(0).expand(a, -1, -1)
        s, r = edges[:, 0], edges[:, 1]
        for edge_mlp, node_mlp in zip(self.edge_mlps, self.node_mlps):
            e = e + edge_mlp(torch.cat([h[:, s], h[:, r], e], -1))
            agg = h.new_zeros(h.shape).index_add_(1, r, e)
            h = h + node_mlp(torch.cat([h, agg], -1))
        # the held points' drag is known: the network learns what the rest does, scaled to metres
        return self.out(h) * 0.1


def _graph(points: np.ndarray, cfg: VCDConfig) -> tuple[torch.Tensor, torch.Tensor]:
    edges = radius_edges(points, cfg.radius_m)
    d = points[edges[:, 1]] - points[edges[:, 0]] if len(edges) else np.zeros((0, 3))
    rel = np.concatenate([d, np.linalg.norm(d, axis=1, keepdims=True)], 1) / cfg.radius_m
    return torch.from_numpy(edges.astype(np.int64)), torch.from_numpy(rel.astype(np.float32))


def covered_cells(points_xy: np.ndarray, cell: float) -> np.ndarray:
    """Occupied cells of a grid of `cell` m per candidate: points_xy `[A, N, 2]` m -> `[A]` counts."""
    key = np.floor(points_xy / cell).astype(np.int64)
    key = key - key.reshape(-1, 2).min(0)
    span = key.reshape(-1, 2).max(0) + 1
    flat = key[..., 0] * span[1] + key[..., 1]
    return np.array([len(np.unique(f)) for f in flat])


class VCDPlanner:
    """Random shooting: `n_samples` pick-and-places, the one whose predicted points cover the most cells."""

    name = "vcd"

    def __init__(self, model: ParticleDynamics, n_samples: int = 200, chunk: int = 50) -> None:
        self.model = model.eval()
        self.cfg = model.config
        self.n_samples = int(n_samples)
        self.chunk = int(chunk)

    def choose(self, view: View, rng: Streams) -> list[Choice]:
        """One pick-and-place per cloth; `rng`: one generator per cloth (cloth b's samples drawn from
        `rng[b]` alone) or one shared."""
        rngs = per_cloth(rng, len(view.depth_u8))
        out = []
        for b, cloth_rng in enumerate(rngs):
            pts = point_cloud(view, b, self.cfg.voxel_m)
            if len(pts) < 2:
                c = np.asarray(view.registration.centre).reshape(-1, 2)[b]
                out.append(Choice(np.stack([c, c]), None, info={"points": len(pts)}))
                continue
            picks = pts[cloth_rng.integers(len(pts), size=self.n_samples), :2]
            ang = cloth_rng.uniform(0, 2 * np.pi, self.n_samples)
            length = cloth_rng.uniform(self.cfg.drag_low_m, self.cfg.drag_high_m, self.n_samples)
            places = picks + length[:, None] * np.stack([np.cos(ang), np.sin(ang)], 1)
            edges, rel = _graph(pts, self.cfg)
            scores = []
            with torch.no_grad():
                for s in range(0, self.n_samples, self.chunk):
                    feats = node_features(pts, picks[s:s + self.chunk], places[s:s + self.chunk], self.cfg)
                    disp = self.model(torch.from_numpy(feats), edges, rel).numpy()
                    scores.append(covered_cells(pts[None, :, :2] + disp[..., :2], self.cfg.cover_cell_m))
            scores = np.concatenate(scores)
            k = int(np.argmax(scores))
            out.append(Choice(np.stack([picks[k], places[k]]), None,
                              info={"points": len(pts), "predicted_cells": int(scores[k]),
                                    "current_cells": int(covered_cells(pts[None, :, :2], self.cfg.cover_cell_m)[0])}))
        return out


def collect(template: ClothTemplate, n_samples: int, seed: int = 0, cfg: VCDConfig = VCDConfig(), batch: int = 16,
            sim: ClothSimulator | None = None, progress: bool = True) -> list[dict[str, np.ndarray]]:
    """Random pick-and-places on visible points of crumpled cloths, with every point's displacement:
    that of the nearest cloth vertex before the action. Returns one dict per sample
    (points `[N, 3]`, pick `[2]` xy, place `[2]` xy, displacement `[N, 3]`, all m)."""
    sim = sim or ClothSimulator(template)
    source = GroundTruthSource(template, noise=None)
    rng = np.random.default_rng([seed, 2])
    samples: list[dict[str, np.ndarray]] = []
    done = 0
    drag = MANIP_DRAG
    bar = tqdm(total=n_samples, desc="vcd data", unit="drag", disable=not progress)
    while done < n_samples:
        m = min(batch, n_samples - done)
        tier = TIERS[(done // batch) % len(TIERS)]
        x = simulate_tier(sim, tier, [TRAIN_SEED_BASE + seed * 100_000 + done + i for i in range(m)]).vertices
        view = source(x, rng)
        clouds, picks, places, trajs = [], [], [], []
        for k in range(m):
            pts = point_cloud(view, k, cfg.voxel_m)
            pick = pts[rng.integers(len(pts)), :2]
            ang, length = rng.uniform(0, 2 * np.pi), rng.uniform(cfg.drag_low_m, cfg.drag_high_m)
            place = pick + length * np.array([np.cos(ang), np.sin(ang)])
            clouds.append(pts); picks.append(pick); places.append(place)
            trajs.append(actions.pick_place(x[k], template, pick, place, drag)[0])
        result = action_simulator(sim).run(x, GripperTrajectory.stack(trajs))
        for k in range(m):
            if not result.ok[k]:
                continue
            near = np.argmin(np.linalg.norm(clouds[k][:, None] - x[k][None], axis=-1), axis=1)
            samples.append({"points": clouds[k], "pick": picks[k], "place": places[k],
                            "displacement": result.vertices[k, near] - x[k, near]})
        done += m
        bar.update(m)
    bar.close()
    return samples


def fit(samples: list[dict[str, np.ndarray]], cfg: VCDConfig = VCDConfig(), epochs: int = 40, lr: float = 1e-3,
        seed: int = 0, progress: bool = True) -> tuple[ParticleDynamics, dict[str, float]]:
    """Train the dynamics on per-point displacements (MSE, m^2); 20 % of the samples held out.

    `samples`: `collect`'s; returns the model and its last losses (`train_mse`, `val_mse`, and
    `zero_val_mse`, what predicting no motion scores, m^2), with `samples`.
    """
    if not samples:
        raise ValueError("vcd fit: no training samples")
    torch.manual_seed(seed)
    model = ParticleDynamics(cfg)
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    prepared = []
    for s in samples:
        edges, rel = _graph(s["points"], cfg)
        feats = node_features(s["points"], s["pick"][None], s["place"][None], cfg)
        prepared.append((torch.from_numpy(feats), edges, rel, torch.from_numpy(s["displacement"][None].astype(np.float32))))
    order = np.random.default_rng(seed).permutation(len(prepared))
    n_val = len(prepared) // 5
    val, train = order[:n_val], order[n_val:]
    history = {"train_mse": float("nan"), "val_mse": float("nan")}
    for epoch in tqdm(range(epochs), desc="vcd fit", unit="epoch", disable=not progress):
        model.train()
        total = 0.0
        for i in np.random.default_rng([seed, epoch]).permutation(train):
            f, e, r, y = prepared[i]
            opt.zero_grad()
            loss = F.mse_loss(model(f, e, r), y)
            loss.backward()
            opt.step()
            total += float(loss.detach())
        history["train_mse"] = total / max(len(train), 1)
        if len(val):
            model.eval()
            with torch.no_grad():
                history["val_mse"] = float(np.mean([float(F.mse_loss(model(*prepared[i][:3]), prepared[i][3]))
                                                    for i in val]))
    # what predicting no motion would score on the held-out samples (the bar the model must clear)
    history["zero_val_mse"] = float(np.mean([float((prepared[i][3] ** 2).mean()) for i in val])) if len(val) else float("nan")
    history["samples"] = float(len(samples))
    return model.eval(), history


def save(path: str | Path, model: ParticleDynamics, history: dict[str, Any]) -> None:
    """Write the weights, config and training record atomically."""
    save_torch(path, {"version": VERSION, "kind": "vcd-dynamics", "config": asdict(model.config),
                      "history": history, "model": model.state_dict()})


def load(path: str | Path) -> ParticleDynamics:
    """Load a saved dynamics model safely (`weights_only=True`); errors name the file."""
    ck = load_torch(path, "vcd-dynamics", VERSION)
    model = ParticleDynamics(VCDConfig(**ck["config"]))
    model.load_state_dict(ck["model"])
    return model.eval()
