"""Pose backbone: two GCN stages over the 19-joint graph of adlstate.skeleton.

Stage one runs three branches in parallel on the embedded joints: a
spatio-temporal graph convolution (localised motion), multi-head
self-attention across joints (global motion) and a skip connection (graph
constrained motion). Their concatenation feeds the second GCN stage. Each
joint then gets a 6x6 feature grid per timestep: output (B, T, 19, 6, 6).
"""

from __future__ import annotations

import torch
from torch import nn

from adlstate import skeleton
from adlstate_models.config import POVNetConfig

__all__ = ["GraphConv", "PoseBackbone"]


class GraphConv(nn.Module):
    """A_hat X W over joints, then a temporal convolution (kernel 3) over frames.

    Input and output (B, T, J, C).
    """

    def __init__(self, in_channels: int, out_channels: int) -> None:
        super().__init__()
        self.register_buffer(
            "adjacency", torch.tensor(skeleton.adjacency(), dtype=torch.float32), persistent=False
        )
        self.spatial = nn.Linear(in_channels, out_channels)
        self.temporal = nn.Conv1d(out_channels, out_channels, kernel_size=3, padding=1)
        self.norm = nn.LayerNorm(out_channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        batch, frames, joints, _ = x.shape
        mixed = torch.einsum("ij,btjc->btic", self.adjacency, self.spatial(x))
        # temporal convolution per joint: (B*J, C, T)
        series = mixed.permute(0, 2, 3, 1).reshape(batch * joints, -1, frames)
        series = self.temporal(series).reshape(batch, joints, -1, frames).permute(0, 3, 1, 2)
        return torch.relu(self.norm(series))


class PoseBackbone(nn.Module):
    """(B, T, 19, 3) normalised joints -> (B, T, 19, grid, grid) feature grids."""

    def __init__(self, config: POVNetConfig) -> None:
        super().__init__()
        hidden = config.gcn_hidden
        self.config = config
        self.embed = nn.Linear(3, hidden)
        self.gcn1 = GraphConv(hidden, hidden)
        self.attention = nn.MultiheadAttention(hidden, config.attention_heads, batch_first=True)
        self.skip = nn.Linear(hidden, hidden)
        self.gcn2 = GraphConv(3 * hidden, hidden)
        self.grids = nn.Linear(hidden, config.grid * config.grid)

    def forward(self, joints: torch.Tensor) -> torch.Tensor:
        batch, frames, count, _ = joints.shape
        embedded = torch.relu(self.embed(joints))
        local = self.gcn1(embedded)
        tokens = embedded.reshape(batch * frames, count, -1)
        attended, _ = self.attention(tokens, tokens, tokens, need_weights=False)
        global_ = attended.reshape(batch, frames, count, -1)
        joined = torch.cat([local, global_, self.skip(embedded)], dim=-1)
        features = self.gcn2(joined)
        grid = self.config.grid
        return self.grids(features).reshape(batch, frames, count, grid, grid)
