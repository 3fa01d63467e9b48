"""What a manipulation policy sees: the registered (noised) top-view depth image and a mesh.

Mesh sources follow Fig. 5's naming: "gt" takes the simulator's vertices (Simu-GT), "re" the
reconstruction GNN's prediction from the rendered, noised depth image (Simu-RE), with visibility
from the mesh in hand by the authors' rule (`render.visibility`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from trtm_bench.cloth.templates import ClothTemplate
from trtm_bench.render.depth import depth_image, render_heights
from trtm_bench.render.registration import (
    Registration,
    register,
    template_units_to_metres,
)
from trtm_bench.render.sensor import SensorNoise, make_sensor
from trtm_bench.render.visibility import visibility

MESH_SOURCES = ("gt", "re")
# The randomness of one batch: one generator per cloth (each cloth draws from its own stream only, so
# what it draws does not depend on the cloths beside it), or one generator the whole batch draws from.
Streams = np.random.Generator | Sequence[np.random.Generator]


def per_cloth(rng: Streams, n: int) -> list[np.random.Generator]:
    """One generator per cloth of a batch of `n`: the `n` given, or the one given `n` times (then cloth
    b draws after cloths 0..b-1 of the same call)."""
    if isinstance(rng, np.random.Generator):
        return [rng] * n
    rngs = list(rng)
    if len(rngs) != n or not all(isinstance(r, np.random.Generator) for r in rngs):
        raise ValueError(f"expected one numpy Generator per cloth ({n}), got {len(rngs)} items")
    return rngs


@dataclass
class View:
    """One batch of observations and the meshes a policy acts on.

    Shapes: depth_u8 `[B, S, S]` uint8 (noised, background 255), heights_m `[B, S, S]` (m above the
    table, -inf on background, clean), vertices `[B, V, 3]` (m, world), visible `[B, V]` bool.
    """

    depth_u8: np.ndarray
    heights_m: np.ndarray
    registration: Registration
    vertices: np.ndarray
    visible: np.ndarray
    source: str

    def camera_depth_m(self, b: int) -> np.ndarray:
        """Distance from the camera of every pixel of cloth `b` (NaN = no return): `[S, S]` float32."""
        h = self.heights_m[b]
        return np.where(np.isfinite(h), self.registration.camera_height - h, np.nan).astype(np.float32)


def render_observation(vertices: np.ndarray, template: ClothTemplate, image_px: int,
                       sensor: SensorNoise | None, rng: Streams) -> tuple[np.ndarray, np.ndarray, Registration]:
    """The registered top-view depth image of each cloth, with sensor noise on cloth pixels.

    `rng`: one generator per cloth (cloth b's noise drawn from `rng[b]` alone) or one for the batch
    (the noise of all cloths drawn at once).

    Shapes: vertices `[B, V, 3]` m -> depth `[B, S, S]` uint8 (S = `image_px`), heights `[B, S, S]` m,
    batched registration.
    """
    reg = register(vertices, template, image_px)
    heights = render_heights(vertices, template.faces, reg)
    depth = depth_image(heights)
    if sensor is not None:
        if isinstance(rng, np.random.Generator):
            noisy = sensor.apply(depth.astype(np.float64), rng)
        else:
            rngs = per_cloth(rng, len(depth))
            noisy = np.concatenate([sensor.apply(depth[b:b + 1].astype(np.float64), rngs[b])
                                    for b in range(len(depth))]) if len(depth) else depth.astype(np.float64)
        depth = np.clip(np.rint(noisy), 0, 255).astype(np.uint8)
    return depth, heights, reg


class GroundTruthSource:
    """Simu-GT: the simulator's own mesh and its visibility."""

    name = "gt"

    def __init__(self, template: ClothTemplate, image_px: int = 224, noise: str | None = "two_scale") -> None:
        self.template = template
        self.image_px = int(image_px)
        self.sensor = make_sensor(noise) if noise else None

    def __call__(self, vertices: np.ndarray, rng: Streams) -> View:
        """The view of cloths `vertices [B, V, 3]` (m); `rng`: the sensor noise's (see `render_observation`)."""
        depth, heights, reg = render_observation(vertices, self.template, self.image_px, self.sensor, rng)
        return View(depth, heights, reg, np.array(vertices, dtype=np.float64), visibility(vertices, self.template),
                    self.name)


class ReconstructionSource:
    """Simu-RE: the GNN's mesh from the rendered, noised depth image (`model.infer.predict`).

    Args:
        model: a `TemplateGNN` in eval mode.
        template: the cloth template (the model's).
        test_rotations: 8 for the authors' test-time selection, 1 for plain prediction.
        noise: sensor noise on the observation, by name of `render.sensor` (the authors' training
            noise "two_scale" by default).
    """

    name = "re"

    def __init__(self, model: torch.nn.Module, template: ClothTemplate, test_rotations: int = 8,
                 noise: str | None = "two_scale") -> None:
        self.model = model.eval()
        self.template = template
        self.image_px = int(model.config.image_size)
        self.test_rotations = int(test_rotations)
        self.sensor = make_sensor(noise) if noise else None

    @classmethod
    def from_checkpoint(cls, path: str, template: ClothTemplate, **kwargs) -> ReconstructionSource:
        """A source whose model is loaded from a training checkpoint or an exported model folder
        (`model.checkpoint.load_model`)."""
        from trtm_bench.model.checkpoint import load_model

        return cls(load_model(path, template)[0], template, **kwargs)

    def __call__(self, vertices: np.ndarray, rng: Streams) -> View:
        """The view of cloths `vertices [B, V, 3]` (m); `rng`: the sensor noise's (see `render_observation`)."""
        from trtm_bench.model.infer import predict

        depth, heights, reg = render_observation(vertices, self.template, self.image_px, self.sensor, rng)
        images = torch.from_numpy(depth.astype(np.float32) / 255.0)[:, None]
        # one cloth at a time: torch's CPU kernels round differently at other batch sizes, and a
        # cloth's mesh must not depend on the cloths beside it
        pred_tu = torch.cat([predict(self.model, images[b:b + 1], test_rotations=self.test_rotations,
                                     template=self.template) for b in range(len(images))]).double().numpy()
        # the model predicts in the registered image-centred frame, template units
        mesh = reg.from_frame(template_units_to_metres(pred_tu, self.template))
        return View(depth, heights, reg, mesh, visibility(mesh, self.template), self.name)
