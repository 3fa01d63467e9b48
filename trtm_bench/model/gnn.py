"""The template GNN of TRTM (Eq. 1-6): a ResNet image feature is attached to every vertex of the
flat 21x21 template, encoded with the template geometry, refined by `steps` attention-weighted
message-passing layers over the structural edges and decoded to absolute vertex positions.

Positions are in template units (the release's unit: half the cloth side, so the flat template
spans [-1, 1] in x and y with 0.1 between neighbours).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn
import torch.nn.functional as F

from ..cloth.templates import ClothTemplate, square
from .resnet import ResNet


@dataclass
class GNNConfig:
    """Hyper-parameters of `TemplateGNN` (defaults: the paper's / release's network).

    Args:
        backbone_depth: ResNet depth, 18 or 34.
        backbone_width: ResNet base channels (image feature = 8x this, 512 for 64).
        image_size: side of the square input depth image, px.
        width: latent size of vertex and edge features.
        encoder_hidden: hidden size of the vertex and edge encoders (Eq. 1, 2).
        decoder_hidden: hidden size of the decoder (Eq. 6).
        steps: message-passing layers, each with its own weights.
        attention: learned attention weights (Eq. 4); False averages incoming edges (the ablation).
        leaky_slope: negative slope of the LeakyReLU applied to the attention logit.
        resolution: template vertices per side.
    """

    backbone_depth: int = 34
    backbone_width: int = 64
    image_size: int = 224
    width: int = 128
    encoder_hidden: int = 256
    decoder_hidden: int = 128
    steps: int = 15
    attention: bool = True
    leaky_slope: float = 0.2
    resolution: int = 21


def mlp(sizes: list[int], layer_norm: bool = True) -> nn.Sequential:
    """Returns Linear layers with ReLU between them and an optional final LayerNorm.

    Shapes: `[..., sizes[0]]` -> `[..., sizes[-1]]`.
    """
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2:
            layers.append(nn.ReLU(inplace=True))
    if layer_norm:
        layers.append(nn.LayerNorm(sizes[-1]))
    return nn.Sequential(*layers)


def split_first_linear(net: nn.Sequential, parts: list[torch.Tensor], widths: list[int]) -> torch.Tensor:
    """`net` applied to the concatenation of `parts` along the last axis, without building it.

    The first Linear layer of `net` is applied part by part (its weight split by input columns) and
    the products summed, each part at its own shape, so that a part shared by many rows (one image
    feature for all vertices) is multiplied once and broadcast in the sum. Equal to
    `net(torch.cat(parts, -1))` up to rounding. Shapes: parts `[..., widths[k]]`, broadcastable to
    each other -> `[..., out]`.
    """
    first = net[0]
    weights = first.weight.split(widths, dim=1)
    h = F.linear(parts[0], weights[0], first.bias)
    for part, w in zip(parts[1:], weights[1:]):
        h = h + F.linear(part, w)
    return net[1:](h)


def template_graph(template: ClothTemplate) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Returns the flat template in template units and its directed structural edges.

    Template units: metres divided by half the longest side, so a square spans [-1, 1].

    Shapes: -> positions `[V, 3]` float32, senders `[E]` int64, receivers `[E]` int64, with
    E = 2 x the undirected structural edges (1680 for 21x21).
    """
    pos = torch.tensor(template.vertices_rest / (template.longest_edge / 2.0), dtype=torch.float32)
    und = torch.tensor(template.structural_edges, dtype=torch.int64)
    senders = torch.cat([und[:, 0], und[:, 1]])
    receivers = torch.cat([und[:, 1], und[:, 0]])
    return pos, senders, receivers


def scatter_softmax(logits: torch.Tensor, index: torch.Tensor, n: int) -> torch.Tensor:
    """Returns the softmax of `logits` over the entries sharing the same `index` (Eq. 4).

    Shapes: logits `[B, E]`, index `[E]` in [0, n) -> `[B, E]`, summing to 1 per (batch, index).
    """
    B = logits.shape[0]
    idx = index.unsqueeze(0).expand(B, -1)
    peak = logits.new_full((B, n), -torch.inf).scatter_reduce_(1, idx, logits.detach(), "amax", include_self=True)
    ex = torch.exp(logits - peak.gather(1, idx))
    total = logits.new_zeros((B, n)).index_add_(1, index, ex)
    return ex / total.gather(1, idx).clamp_min(1e-30)


class ProcessorLayer(nn.Module):
    """One message-passing step (Eq. 3-5) with residual updates of nodes and edges."""

    def __init__(self, width: int, attention: bool = True, leaky_slope: float = 0.2) -> None:
        super().__init__()
        self.attention = attention
        self.leaky_slope = leaky_slope
        self.edge_mlp = mlp([3 * width, width, width, width])
        self.node_mlp = mlp([2 * width, width, width, width])
        self.att = nn.Linear(width, 1) if attention else None

    def forward(self, nodes: torch.Tensor, edges: torch.Tensor, senders: torch.Tensor,
                receivers: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Returns updated nodes, updated edges and the attention weight of every edge.

        Shapes: nodes `[B, V, W]`, edges `[B, E, W]`, senders / receivers `[E]` ->
        nodes `[B, V, W]`, edges `[B, E, W]`, weights `[B, E]` (sum to 1 over each receiver's edges).
        """
        B, V, W = nodes.shape
        # Eq. 3 on [sender, receiver, edge]: the first layer's sender and receiver parts are taken at
        # the V vertices and gathered to the E edges, not computed per edge
        first = self.edge_mlp[0]
        w_s, w_r, w_e = first.weight.split(W, dim=1)
        h = F.linear(nodes, w_s)[:, senders] + F.linear(nodes, w_r)[:, receivers] + F.linear(edges, w_e, first.bias)
        e_new = self.edge_mlp[1:](h)
        if self.att is not None:
            logits = F.leaky_relu(self.att(e_new).squeeze(-1), self.leaky_slope)
            weights = scatter_softmax(logits, receivers, V)  # Eq. 4
        else:
            deg = torch.zeros(V, dtype=e_new.dtype, device=e_new.device).index_add_(
                0, receivers, torch.ones_like(receivers, dtype=e_new.dtype))
            weights = (1.0 / deg[receivers]).unsqueeze(0).expand(B, -1)
        message = nodes.new_zeros((B, V, W)).index_add_(1, receivers, weights.unsqueeze(-1) * e_new)
        n_new = self.node_mlp(torch.cat([nodes, message], dim=-1))  # Eq. 5
        return nodes + n_new, edges + e_new, weights


class TemplateGNN(nn.Module):
    """Depth image -> template mesh vertex positions (Eq. 1-6).

    Args:
        config: the hyper-parameters.
        template: the template mesh (default: the paper's 21x21 square).
    """

    def __init__(self, config: GNNConfig | None = None, template: ClothTemplate | None = None) -> None:
        super().__init__()
        self.config = cfg = config or GNNConfig()
        self.template = template or square(resolution=cfg.resolution)
        pos, senders, receivers = template_graph(self.template)
        self.register_buffer("template_pos", pos, persistent=False)
        self.register_buffer("senders", senders, persistent=False)
        self.register_buffer("receivers", receivers, persistent=False)
        self.backbone = ResNet(cfg.backbone_depth, cfg.backbone_width, in_channels=1)
        feat = self.backbone.out_dim
        self.vertex_encoder = mlp([3 + feat, cfg.encoder_hidden, cfg.width])  # Eq. 1
        self.edge_encoder = mlp([4, cfg.encoder_hidden, cfg.width])  # Eq. 2
        self.layers = nn.ModuleList(ProcessorLayer(cfg.width, cfg.attention, cfg.leaky_slope)
                                    for _ in range(cfg.steps))
        self.decoder = mlp([cfg.width, cfg.decoder_hidden, cfg.decoder_hidden, 3], layer_norm=False)  # Eq. 6

    @property
    def n_vertices(self) -> int:
        return int(self.template_pos.shape[0])

    def edge_inputs(self) -> torch.Tensor:
        """Returns the edge encoder's input [p_j - p_i, |p_j - p_i|] (Eq. 2), j the sender, i the receiver.

        Shapes: -> `[E, 4]`.
        """
        rel = self.template_pos[self.senders] - self.template_pos[self.receivers]
        return torch.cat([rel, rel.norm(dim=-1, keepdim=True)], dim=-1)

    def forward(self, image: torch.Tensor, return_attention: bool = False):
        """Returns predicted vertex positions in template units (and, if asked, the attention weights).

        Shapes: image `[B, 1, S, S]` (depth pixel values / 255) -> positions `[B, V, 3]`;
        with `return_attention`, also weights `[steps, B, E]`, E the directed edges (index by
        `self.receivers` to group them per receiving vertex).
        """
        if image.dim() != 4 or image.shape[1] != 1:
            raise ValueError(f"expected a depth image [B, 1, S, S], got {tuple(image.shape)}")
        B = image.shape[0]
        feature = self.backbone(image)  # [B, F]
        V = self.n_vertices
        # Eq. 1 on [template position, image feature] of every vertex: the feature's part of the first
        # layer once per image, broadcast over the vertices
        nodes = split_first_linear(self.vertex_encoder, [self.template_pos.unsqueeze(0), feature.unsqueeze(1)],
                                   [3, feature.shape[-1]])
        edges = self.edge_encoder(self.edge_inputs()).unsqueeze(0)  # [1, E, W], the same for every image
        attention = []
        for layer in self.layers:
            nodes, edges, w = layer(nodes, edges, self.senders, self.receivers)
            attention.append(w)
        out = self.decoder(nodes)
        if return_attention:
            return out, torch.stack(attention) if attention else out.new_zeros((0, B, self.senders.numel()))
        return out
