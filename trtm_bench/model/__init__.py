"""The TRTM reconstruction network: a ResNet image encoder and a template mesh GNN (Eq. 1-6),
its training losses (Eq. 8-13) and the square template's rotational symmetry."""

from __future__ import annotations

from .gnn import GNNConfig, TemplateGNN, template_graph
from .losses import (LossWeights, chamfer_loss, edge_length_loss, keypoint_loss, silhouette_loss,
                     total_loss, vertex_loss)
from .resnet import ResNet
from .symmetry import grid_rotations, reindex_to_closest_rotation

__all__ = [
    "GNNConfig", "TemplateGNN", "template_graph", "ResNet",
    "LossWeights", "vertex_loss", "keypoint_loss", "silhouette_loss", "chamfer_loss", "edge_length_loss",
    "total_loss", "grid_rotations", "reindex_to_closest_rotation",
]
