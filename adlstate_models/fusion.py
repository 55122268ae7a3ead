"""Spatial mid-fusion (POVNet+, "Spatial Mid-Fusion").

Each pose feature grid F (6x6, per joint and timestep) is multiplied, as a
matrix, by the 6x6 matrix of that joint's absolute position at that
timestep; objects become 1 x 38 x 6x6 position matrices; per timestep the
19 pose and 19 video channels stack to 38, and the object timestep is
appended: 17 x 38 x 6x6. A spatial 2D convolution (per timestep), then a
temporal 1D convolution (over the 17 steps) give o_ADL, the 128-d ADL
embedding; a dense head classifies it for training.

The pose-only variant runs the same code on the 16 pose timesteps alone
(16 x 19 x 6x6).
"""

from __future__ import annotations

import torch
from torch import nn

from adlstate_models.config import POVNetConfig

__all__ = ["SpatialMidFusion", "position_matrices"]


def position_matrices(positions: torch.Tensor, grid: int) -> torch.Tensor:
    """Soft one-hot grid x grid maps of points in [0, 1]^2, bilinear.

    ``positions`` (..., 2) as (u, v) image coordinates (u to the right, v
    down); returns (..., grid, grid) maps that sum to 1 (0 for NaN points,
    which is how a missing object is written).
    """
    valid = ~torch.isnan(positions).any(dim=-1, keepdim=True)
    scaled = torch.where(valid, positions, torch.zeros_like(positions)).clamp(0, 1) * (grid - 1)
    low = scaled.floor()
    fraction = scaled - low
    low = low.long()
    high = (low + 1).clamp(max=grid - 1)
    maps = positions.new_zeros((*positions.shape[:-1], grid, grid))
    for row, row_weight in ((low[..., 1], 1 - fraction[..., 1]), (high[..., 1], fraction[..., 1])):
        for col, col_weight in (
            (low[..., 0], 1 - fraction[..., 0]),
            (high[..., 0], fraction[..., 0]),
        ):
            weight = (row_weight * col_weight).unsqueeze(-1).unsqueeze(-1)
            onehot = (
                nn.functional.one_hot(row, grid).unsqueeze(-1)
                * nn.functional.one_hot(col, grid).unsqueeze(-2)
            ).to(positions.dtype)
            maps = maps + weight * onehot
    return maps * valid.unsqueeze(-1).to(positions.dtype)


class SpatialMidFusion(nn.Module):
    """Fuses pose (and video and object) grids into o_ADL (B, embedding_dim)."""

    def __init__(self, config: POVNetConfig) -> None:
        super().__init__()
        self.config = config
        channels = config.joints * (2 if config.video else 1)
        self.width = channels
        self.spatial = nn.Sequential(
            nn.Conv2d(channels, config.fusion_channels, 3, padding=1),
            nn.BatchNorm2d(config.fusion_channels),
            nn.ReLU(inplace=True),
            nn.AdaptiveAvgPool2d(2),
        )
        self.temporal = nn.Sequential(
            nn.Conv1d(4 * config.fusion_channels, config.embedding_dim, 3, padding=1),
            nn.ReLU(inplace=True),
            nn.AdaptiveMaxPool1d(1),
        )

    def forward(
        self,
        pose: torch.Tensor,
        joint_positions: torch.Tensor,
        video: torch.Tensor | None = None,
        objects: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """pose (B, T, 19, g, g), joint_positions (B, T, 19, g, g), video like pose,
        objects (B, 38, g, g) -> o_ADL (B, embedding_dim)."""
        placed = torch.matmul(pose, joint_positions)
        steps = torch.cat([placed, video], dim=2) if video is not None else placed
        if objects is not None:
            steps = torch.cat([steps, objects.unsqueeze(1)], dim=1)  # (B, 17, 38, g, g)
        batch, count = steps.shape[:2]
        spatial = self.spatial(steps.reshape(batch * count, *steps.shape[2:]))
        series = spatial.reshape(batch, count, -1).transpose(1, 2)  # (B, C, steps)
        return self.temporal(series).squeeze(-1)
