"""X3D-M (Feichtenhofer, CVPR 2020), written here: no hub downloads.

Stem: a 1x3x3 convolution (stride 2 in space) and a depthwise 5x1x1
temporal convolution; four stages of bottleneck blocks (expansion 2.25,
depthwise 3x3x3 convolution, squeeze-excitation every other block, swish)
with widths 24, 48, 96, 192 and depths 3, 5, 11, 7, each stage halving
space. Then the ADL feature 3D convolution of POVNet+ maps the features to
19 channels, pooled to the 6x6 grid: output (B, T, 19, 6, 6). (X3D-M's own
conv5, pooling and classifier are not used: POVNet+ takes the stage
features.)
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional

from adlstate_models.config import POVNetConfig

__all__ = ["X3D", "X3DBlock"]


class _SqueezeExcite(nn.Module):
    def __init__(self, channels: int, ratio: float = 1 / 16) -> None:
        super().__init__()
        inner = max(8, round(channels * ratio))
        self.reduce = nn.Conv3d(channels, inner, 1)
        self.expand = nn.Conv3d(inner, channels, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        scale = functional.adaptive_avg_pool3d(x, 1)
        return x * torch.sigmoid(self.expand(torch.relu(self.reduce(scale))))


class X3DBlock(nn.Module):
    """X3D's bottleneck: 1x1x1, depthwise 3x3x3 (+SE), swish, 1x1x1, residual."""

    def __init__(self, in_channels: int, out_channels: int, stride: int, squeeze: bool) -> None:
        super().__init__()
        inner = round(out_channels * 2.25)
        self.a = nn.Sequential(
            nn.Conv3d(in_channels, inner, 1, bias=False),
            nn.BatchNorm3d(inner),
            nn.ReLU(inplace=True),
        )
        self.b = nn.Sequential(
            nn.Conv3d(
                inner, inner, 3, stride=(1, stride, stride), padding=1, groups=inner, bias=False
            ),
            nn.BatchNorm3d(inner),
        )
        self.se = _SqueezeExcite(inner) if squeeze else nn.Identity()
        self.c = nn.Sequential(
            nn.Conv3d(inner, out_channels, 1, bias=False), nn.BatchNorm3d(out_channels)
        )
        self.shortcut: nn.Module = nn.Identity()
        if stride != 1 or in_channels != out_channels:
            self.shortcut = nn.Sequential(
                nn.Conv3d(in_channels, out_channels, 1, stride=(1, stride, stride), bias=False),
                nn.BatchNorm3d(out_channels),
            )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = functional.silu(self.se(self.b(self.a(x))))
        return torch.relu(self.c(out) + self.shortcut(x))


class X3D(nn.Module):
    """(B, 3, T, H, W) video -> (B, T, 19, grid, grid) ADL feature grids."""

    def __init__(self, config: POVNetConfig) -> None:
        super().__init__()
        widths, depths = config.x3d_widths, config.x3d_depths
        self.config = config
        self.stem = nn.Sequential(
            nn.Conv3d(3, widths[0], (1, 3, 3), stride=(1, 2, 2), padding=(0, 1, 1), bias=False),
            nn.Conv3d(
                widths[0], widths[0], (5, 1, 1), padding=(2, 0, 0), groups=widths[0], bias=False
            ),
            nn.BatchNorm3d(widths[0]),
            nn.ReLU(inplace=True),
        )
        blocks: list[nn.Module] = []
        channels = widths[0]
        for width, depth in zip(widths, depths, strict=True):
            for index in range(depth):
                blocks.append(X3DBlock(channels, width, 2 if index == 0 else 1, index % 2 == 0))
                channels = width
        self.stages = nn.Sequential(*blocks)
        self.adl_features = nn.Conv3d(channels, config.joints, (1, 3, 3), padding=(0, 1, 1))

    def forward_features(self, video: torch.Tensor) -> torch.Tensor:
        """X3D-M's stage outputs, (B, C, T, H/32, W/32)."""
        return self.stages(self.stem(video))

    def forward(self, video: torch.Tensor) -> torch.Tensor:
        features = self.adl_features(self.forward_features(video))
        grid = self.config.grid
        if features.shape[-2:] != (grid, grid):
            features = functional.adaptive_avg_pool3d(features, (features.shape[2], grid, grid))
        return features.permute(0, 2, 1, 3, 4)  # (B, T, 19, grid, grid)
