"""ResNet-18/34 image encoder in plain PyTorch (no torchvision), one input channel, no
pretrained weights; global average pooling replaces the classifier (the image feature I_f of Eq. 1)."""

from __future__ import annotations

import torch
from torch import nn

_LAYERS = {18: (2, 2, 2, 2), 34: (3, 4, 6, 3)}


class BasicBlock(nn.Module):
    """Two 3x3 convolutions with batch norm and an identity (or 1x1 projection) shortcut."""

    def __init__(self, c_in: int, c_out: int, stride: int = 1) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(c_in, c_out, 3, stride=stride, padding=1, bias=False)
        self.bn1 = nn.BatchNorm2d(c_out)
        self.conv2 = nn.Conv2d(c_out, c_out, 3, stride=1, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(c_out)
        self.relu = nn.ReLU(inplace=True)
        self.shortcut: nn.Module = nn.Identity()
        if stride != 1 or c_in != c_out:
            self.shortcut = nn.Sequential(nn.Conv2d(c_in, c_out, 1, stride=stride, bias=False), nn.BatchNorm2d(c_out))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Returns the block output.

        Shapes: x `[B, C_in, H, W]` -> `[B, C_out, H / stride, W / stride]`.
        """
        y = self.relu(self.bn1(self.conv1(x)))
        y = self.bn2(self.conv2(y))
        return self.relu(y + self.shortcut(x))


class ResNet(nn.Module):
    """ResNet-18 or -34 up to layer4 followed by global average pooling.

    Args:
        depth: 18 or 34.
        width: base channels (64 in the standard network); the feature has `8 * width` channels.
        in_channels: image channels (1 for a depth image).
    """

    def __init__(self, depth: int = 34, width: int = 64, in_channels: int = 1) -> None:
        super().__init__()
        if depth not in _LAYERS:
            raise ValueError(f"ResNet depth must be one of {sorted(_LAYERS)}, got {depth}")
        if width < 1:
            raise ValueError(f"ResNet width must be >= 1, got {width}")
        self.depth, self.width = depth, width
        self.out_dim = 8 * width
        self.stem = nn.Sequential(
            nn.Conv2d(in_channels, width, 7, stride=2, padding=3, bias=False),
            nn.BatchNorm2d(width), nn.ReLU(inplace=True), nn.MaxPool2d(3, stride=2, padding=1))
        stages = []
        c_in = width
        for i, n in enumerate(_LAYERS[depth]):
            c_out = width * 2 ** i
            blocks = [BasicBlock(c_in, c_out, stride=1 if i == 0 else 2)]
            blocks += [BasicBlock(c_out, c_out) for _ in range(n - 1)]
            stages.append(nn.Sequential(*blocks))
            c_in = c_out
        self.stages = nn.Sequential(*stages)
        self._init_weights()

    def _init_weights(self) -> None:
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        """Returns the globally pooled image feature I_f (Eq. 1).

        Shapes: image `[B, C, H, W]` -> `[B, 8 * width]`.
        """
        return self.stages(self.stem(image)).mean(dim=(2, 3))
