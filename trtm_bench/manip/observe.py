"""What a manipulation policy sees: the registered (noised) top-view depth image and a mesh.

Mesh sources follow Fig. 5's naming: "gt" takes the simulator's vertices (Simu-GT), "re" the
reconstruction GNN's prediction from the rendered, noised depth image (Simu-RE), with visibility
from the mesh in hand by the authors' rule (`render.visibility`).
"""

from __future__ import annotations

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
                       sensor: SensorNoise | None, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, Registration]:
    """The registered top-view depth image of each cloth, with sensor noise on cloth pixels.

    Shapes: vertices `[B, V, 3]` -> depth `[B, S, S]` uint8, heights `[B, S, S]` m, batched registration.
    """
    reg = register(vertices, template, image_px)
    heights = render_heights(vertices, template.faces, reg)
    depth = depth_image(heights)
    if sensor is not None:
        depth = np.clip(np.rint(sensor.apply(depth.astype(np.float64), rng)), 0, 255).astype(np.uint8)
    return depth, heights, reg


class GroundTruthSource:
    """Simu-GT: the simulator's own mesh and its visibility."""

    name = "gt"

    def __init__(self, template: ClothTemplate, image_px: int = 224, noise: str | None = "two_scale") -> None:
        self.template = template
        self.image_px = int(image_px)
        self.sensor = make_sensor(noise) if noise else None

    def __call__(self, vertices: np.ndarray, rng: np.random.Generator) -> View:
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
        """A source whose model is loaded from a training checkpoint (`model.train.load_checkpoint`)."""
        from trtm_bench.model.gnn import GNNConfig, TemplateGNN
        from trtm_bench.model.train import load_checkpoint

        ck = load_checkpoint(path)
        model = TemplateGNN(GNNConfig(**ck["model_config"]), template)
        model.load_state_dict(ck["model"])
        return cls(model, template, **kwargs)

    def __call__(self, vertices: np.ndarray, rng: np.random.Generator) -> View:
        from trtm_bench.model.infer import predict

        depth, heights, reg = render_observation(vertices, self.template, self.image_px, self.sensor, rng)
        images = torch.from_numpy(depth.astype(np.float32) / 255.0)[:, None]
        pred_tu = predict(self.model, images, test_rotations=self.test_rotations, template=self.template).double().numpy()
        # the model predicts in the registered image-centred frame, template units
        mesh = reg.from_frame(template_units_to_metres(pred_tu, self.template))
        return View(depth, heights, reg, mesh, visibility(mesh, self.template), self.name)
