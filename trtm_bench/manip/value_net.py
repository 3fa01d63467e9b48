"""A FlingBot-style pixel value network over fling actions, trained in this simulator ("Simu-VA").

What it keeps of FlingBot (Ha & Song 2021): spatial action maps. The top-view image is turned by
`N_ANGLES` angles over a half turn; a fully convolutional network predicts, for every pixel of every
turned image and every grasp width, the value of a fling whose two grasps sit at that pixel +/- half
the width along the turned image's x axis; actions with a grasp off the cloth are masked; the best
value wins. What it is not: FlingBot's network (a deeper U-Net on RGB-D with scale pyramids), its
data (hundreds of thousands of self-supervised flings) or its reward shaping. Here the input is the
registered depth image, the value is the coverage after the fling (the same ranking as FlingBot's
coverage gain for one state), and data and training fit minutes on a CPU at small profiles.
"""

from __future__ import annotations

import logging
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from tqdm import tqdm

from trtm_bench.cloth.simulator import ClothSimulator
from trtm_bench.cloth.templates import ClothTemplate
from trtm_bench.cloth.tiers import TIERS, simulate_tier
from trtm_bench.io import load_torch, save_torch
from trtm_bench.manip.metrics import cloth_coverage
from trtm_bench.manip.observe import GroundTruthSource, Streams, View
from trtm_bench.manip.policies import Choice
from trtm_bench.manip.querying import MANIP_FLING, action_simulator, flip_programmes

log = logging.getLogger(__name__)
# Crumpled training cloths: seeds disjoint from the trials' and the datasets'.
TRAIN_SEED_BASE = 8_000_000
VERSION = 1


@dataclass(frozen=True)
class ValueNetConfig:
    """The action space and network size.

    input_px: side of the network's input image (the observation is resized to it).
    n_angles: fling-axis angles over a half turn; widths_m: grasp separations, m.
    channels: base channels of the fully convolutional network.
    """

    input_px: int = 64
    n_angles: int = 8
    widths_m: tuple[float, ...] = (0.12, 0.18, 0.24)
    channels: int = 16


class FlingValueNet(nn.Module):
    """Depth image -> value of each grasp width at every pixel (a small encoder-decoder FCN).

    Shapes: `[B, 1, S, S]` (pixel values / 255) -> `[B, n_widths, S, S]` (predicted coverage after).
    """

    def __init__(self, config: ValueNetConfig = ValueNetConfig()) -> None:
        super().__init__()
        self.config = config
        c = config.channels
        self.enc1 = nn.Sequential(nn.Conv2d(1, c, 3, padding=1), nn.ReLU(), nn.Conv2d(c, c, 3, padding=1), nn.ReLU())
        self.enc2 = nn.Sequential(nn.Conv2d(c, 2 * c, 3, stride=2, padding=1), nn.ReLU(),
                                  nn.Conv2d(2 * c, 2 * c, 3, padding=2, dilation=2), nn.ReLU())
        self.enc3 = nn.Sequential(nn.Conv2d(2 * c, 2 * c, 3, stride=2, padding=1), nn.ReLU(),
                                  nn.Conv2d(2 * c, 2 * c, 3, padding=2, dilation=2), nn.ReLU())
        self.dec = nn.Sequential(nn.Conv2d(5 * c, 2 * c, 3, padding=1), nn.ReLU(),
                                 nn.Conv2d(2 * c, len(config.widths_m), 1))

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """Predicted coverage after the fling, in (0, 1.2): `[B, 1, S, S]` -> `[B, n_widths, S, S]`."""
        size = images.shape[-2:]
        e1 = self.enc1(images)
        e2 = self.enc2(e1)
        e3 = self.enc3(e2)
        up = torch.cat([e1, F.interpolate(e2, size=size, mode="bilinear", align_corners=False),
                        F.interpolate(e3, size=size, mode="bilinear", align_corners=False)], dim=1)
        return torch.sigmoid(self.dec(up)) * 1.2


def _angles(cfg: ValueNetConfig) -> np.ndarray:
    return np.pi * np.arange(cfg.n_angles) / cfg.n_angles


def network_input(view: View, cfg: ValueNetConfig) -> torch.Tensor:
    """The resized observation: `[B, 1, S, S]` float in [0, 1] (background 1)."""
    img = torch.from_numpy(view.depth_u8.astype(np.float32) / 255.0)[:, None]
    return F.interpolate(img, size=(cfg.input_px, cfg.input_px), mode="bilinear", align_corners=False)


def turned_inputs(images: torch.Tensor, cfg: ValueNetConfig) -> torch.Tensor:
    """Every image at every fling angle: `[B, 1, S, S]` -> `[B, A, 1, S, S]` (content turned by +angle)."""
    from trtm_bench.model.infer import rotate_images

    return torch.stack([rotate_images(images, float(a)) if a else images for a in _angles(cfg)], dim=1)


def grasp_offsets(cfg: ValueNetConfig, pixel_m: float) -> np.ndarray:
    """Table-plane xy offsets (m, from the image centre) of both grasps of every action; `pixel_m`: the
    pixel side of the network's input image, m.

    Shapes: -> `[A, W, S, S, 2 grasps, 2 xy]`.
    """
    s = cfg.input_px
    idx = (np.arange(s) + 0.5 - s / 2) * pixel_m
    qx = np.broadcast_to(idx[None, :], (s, s))      # column -> +x
    qy = np.broadcast_to(-idx[:, None], (s, s))     # row -> -y
    out = np.zeros((cfg.n_angles, len(cfg.widths_m), s, s, 2, 2))
    for a, th in enumerate(_angles(cfg)):
        c, sn = math.cos(th), math.sin(th)
        # a point q of the turned image shows the world offset R(-th) q
        dx, dy = c * qx + sn * qy, -sn * qx + c * qy
        for w, width in enumerate(cfg.widths_m):
            hx, hy = 0.5 * width * c, -0.5 * width * sn
            out[a, w, :, :, 0] = np.stack([dx - hx, dy - hy], -1)
            out[a, w, :, :, 1] = np.stack([dx + hx, dy + hy], -1)
    return out


def valid_actions(mask: np.ndarray, offsets: np.ndarray, pixel_m: float) -> np.ndarray:
    """Actions whose two grasps both land on the cloth: mask `[S, S]` bool -> `[A, W, S, S]` bool.

    `offsets`: `grasp_offsets` `[A, W, S, S, 2, 2]` m; `pixel_m`: the mask's pixel side, m.
    """
    s = mask.shape[-1]
    col = np.floor(offsets[..., 0] / pixel_m + s / 2).astype(np.int64)
    row = np.floor(s / 2 - offsets[..., 1] / pixel_m).astype(np.int64)
    inside = (col >= 0) & (col < s) & (row >= 0) & (row < s)
    on = np.zeros(inside.shape, dtype=bool)
    on[inside] = mask[row[inside], col[inside]]
    return on.all(axis=-1)


def _input_mask(images: torch.Tensor) -> np.ndarray:
    return (images[:, 0] < 1.0 - 0.5 / 255).numpy()


class ValueNetPolicy:
    """Simu-VA (dual-arm): the fling of highest predicted value among those grasping the cloth."""

    name = "value-net"

    def __init__(self, model: FlingValueNet) -> None:
        self.model = model.eval()
        self.cfg = model.config

    def values(self, images: torch.Tensor) -> np.ndarray:
        """The predicted value of every action: images `[B, 1, S, S]` (`network_input`) -> `[B, A, W, S, S]`.

        One cloth at a time: torch's CPU kernels round differently at other batch sizes, and a cloth's
        values must not depend on the cloths beside it.
        """
        a, s = self.cfg.n_angles, self.cfg.input_px
        with torch.no_grad():
            return torch.cat([self.model(turned_inputs(images[k:k + 1], self.cfg).flatten(0, 1))
                              for k in range(len(images))]).view(len(images), a, len(self.cfg.widths_m), s, s).numpy()

    def choose(self, view: View, rng: Streams) -> list[Choice]:
        """One fling per cloth of `view`: the action of highest predicted value whose two grasps land on
        the cloth (of all actions when none does); picks `[2, 2]` xy (m). `rng` is not drawn from."""
        images = network_input(view, self.cfg)
        pixel = view.registration.pixel * view.depth_u8.shape[-1] / self.cfg.input_px
        offsets = grasp_offsets(self.cfg, pixel)
        b = images.shape[0]
        values = self.values(images)
        masks = _input_mask(images)
        centres = np.asarray(view.registration.centre).reshape(-1, 2)
        out = []
        for k in range(b):
            ok = valid_actions(masks[k], offsets, pixel)
            v = np.where(ok, values[k], -np.inf) if ok.any() else values[k]
            flat = int(np.argmax(v))
            ai, wi, r, c = np.unravel_index(flat, v.shape)
            picks = centres[k][None] + offsets[ai, wi, r, c]
            out.append(Choice(picks, None, None, None, {"value": float(values[k, ai, wi, r, c]), "angle": int(ai),
                                                        "width_m": float(self.cfg.widths_m[wi]),
                                                        "valid_actions": int(ok.sum())}))
        return out


def collect(template: ClothTemplate, n_samples: int, seed: int = 0, cfg: ValueNetConfig = ValueNetConfig(),
            batch: int = 16, sim: ClothSimulator | None = None, progress: bool = True) -> dict[str, np.ndarray]:
    """Random valid flings of crumpled cloths (tiers in turn) and the coverage after each.

    Returns images `[N, 1, S, S]` float32 (each turned by its fling angle, the network's input for
    that action), angle `[N]` (index into the config's angles), width `[N]` (index into `widths_m`),
    row, col `[N]` (the action's pixel in its turned input image), value `[N]` (coverage after the
    fling, footprint / flat area).
    """
    sim = sim or ClothSimulator(template)
    source = GroundTruthSource(template)
    rng = np.random.default_rng([seed, 1])
    keys = ("images", "angle", "width", "row", "col", "value")
    data: dict[str, list] = {k: [] for k in keys}
    done = 0
    bar = tqdm(total=n_samples, desc="value-net data", unit="fling", disable=not progress)
    while done < n_samples:
        m = min(batch, n_samples - done)
        tier = TIERS[(done // batch) % len(TIERS)]
        x = simulate_tier(sim, tier, [TRAIN_SEED_BASE + seed * 100_000 + done + i for i in range(m)]).vertices
        view = source(x, rng)
        images = network_input(view, cfg)
        turned = turned_inputs(images, cfg)
        pixel = view.registration.pixel * view.depth_u8.shape[-1] / cfg.input_px
        offsets = grasp_offsets(cfg, pixel)
        masks = _input_mask(images)
        centres = np.asarray(view.registration.centre).reshape(-1, 2)
        picks, actions_ = [], []
        for k in range(m):
            ok = valid_actions(masks[k], offsets, pixel)
            a, w = int(rng.integers(cfg.n_angles)), int(rng.integers(len(cfg.widths_m)))
            cand = np.argwhere(ok[a, w])
            if not len(cand):
                cand = np.argwhere(ok.any(axis=(0, 1)))
                a, w = 0, 0
            if not len(cand):
                cand = np.argwhere(masks[k]) if masks[k].any() else np.array([[cfg.input_px // 2] * 2])
            r, c = cand[rng.integers(len(cand))]
            picks.append(centres[k][None] + offsets[a, w, r, c])
            actions_.append((a, w, r, c))
        result = action_simulator(sim).run(x, flip_programmes(x, template, np.stack(picks), MANIP_FLING))
        cov = cloth_coverage(result.vertices, template)
        for k in range(m):
            if not result.ok[k]:
                continue
            data["images"].append(turned[k, actions_[k][0]].numpy())
            for key, val in zip(keys[1:5], actions_[k]):
                data[key].append(int(val))
            data["value"].append(float(cov[k]))
        done += m
        bar.update(m)
    bar.close()
    return {k: np.asarray(v, dtype=np.float32 if k in ("images", "value") else np.int64) for k, v in data.items()}


def fit(data: dict[str, np.ndarray], cfg: ValueNetConfig = ValueNetConfig(), epochs: int = 60, lr: float = 1e-3,
        batch_size: int = 32, seed: int = 0, progress: bool = True) -> tuple[FlingValueNet, dict[str, float]]:
    """Regress the value of the taken action (MSE on coverage after); returns the model and its last losses.

    `data`: `collect`'s arrays; losses in coverage^2 (`train_mse`, `val_mse`, and `baseline_val_mse`,
    what predicting the held-out mean scores), with `samples`.

    A random 20 % of the samples (at least 1 when there are 5 or more) is held out for validation.
    """
    torch.manual_seed(seed)
    model = FlingValueNet(cfg)
    n = len(data["value"])
    if n == 0:
        raise ValueError("value-net fit: no training samples")
    order = np.random.default_rng(seed).permutation(n)
    n_val = n // 5
    val, train = order[:n_val], order[n_val:]
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    t = {k: torch.from_numpy(v) for k, v in data.items()}

    def loss_of(idx: np.ndarray) -> torch.Tensor:
        """MSE of the predicted value of the samples `idx` `[K]` against their coverage after: a scalar."""
        i = torch.from_numpy(idx)
        pred = model(t["images"][i])[torch.arange(len(i)), t["width"][i], t["row"][i], t["col"][i]]
        return F.mse_loss(pred, t["value"][i])

    history = {"train_mse": float("nan"), "val_mse": float("nan")}
    for _ in tqdm(range(epochs), desc="value-net fit", unit="epoch", disable=not progress):
        model.train()
        perm = np.random.default_rng([seed, _]).permutation(train)
        total = 0.0
        for s in range(0, len(perm), batch_size):
            opt.zero_grad()
            loss = loss_of(perm[s:s + batch_size])
            loss.backward()
            opt.step()
            total += float(loss.detach()) * len(perm[s:s + batch_size])
        history["train_mse"] = total / max(len(perm), 1)
        if len(val):
            model.eval()
            with torch.no_grad():
                history["val_mse"] = float(loss_of(val))
    history["baseline_val_mse"] = float(np.var(data["value"][val])) if len(val) else float("nan")
    history["samples"] = float(n)
    return model.eval(), history


def save(path: str | Path, model: FlingValueNet, history: dict[str, Any]) -> None:
    """Write the weights, config and training record atomically."""
    save_torch(path, {"version": VERSION, "kind": "fling-value-net", "config": asdict(model.config),
                      "history": history, "model": model.state_dict()})


def load(path: str | Path) -> FlingValueNet:
    """Load a saved value network safely (`weights_only=True`); errors name the file."""
    ck = load_torch(path, "fling-value-net", VERSION)
    cfg = dict(ck["config"])
    cfg["widths_m"] = tuple(cfg["widths_m"])
    model = FlingValueNet(ValueNetConfig(**cfg))
    model.load_state_dict(ck["model"])
    return model.eval()
