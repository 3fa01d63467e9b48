"""The reconstruction network's presets by name (`trtm-bench train --model NAME`, params `profiles.*.model`)."""

from __future__ import annotations

from trtm_bench.errors import InputError
from trtm_bench.model.gnn import GNNConfig

# The paper's network, and a smaller one that trains on 2 CPU cores.
CONFIGS = {
    "paper": GNNConfig(),
    "cpu": GNNConfig(backbone_depth=18, image_size=128, width=64, encoder_hidden=128, steps=8),
    # For smoke runs and tests: trains in seconds, learns little.
    "tiny": GNNConfig(backbone_depth=18, backbone_width=8, image_size=64, width=16, encoder_hidden=32,
                      decoder_hidden=32, steps=2),
}


def model_config(name: str) -> GNNConfig:
    """The preset `name` of `CONFIGS`."""
    try:
        return CONFIGS[name]
    except KeyError:
        raise InputError(f"model preset {name!r}: expected one of {sorted(CONFIGS)}") from None
