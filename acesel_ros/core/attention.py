"""The paper's spatial attention network ("Spatial Attention Network" section).

512 channels are split into 8 partitions of 64. Per partition: a 1x1 conv to one channel,
a 7x7 conv (padding 3) and a softmax over spatial positions. The 8 maps are concatenated
and refined by a 3x3 grouped conv (8 groups, so each partition is refined on its own),
again normalised over space, applied back to their 64 channels to restore 512 x H x W,
and the result is normalised per position. Outputs: attention scores (H x W) and the
enhanced features.
"""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn


def spatial_softmax(x: torch.Tensor) -> torch.Tensor:
    """Softmax over H*W, separately per (batch, channel)."""
    n, c, h, w = x.shape
    return F.softmax(x.reshape(n, c, h * w), dim=-1).reshape(n, c, h, w)


class SpatialAttention(nn.Module):
    def __init__(self, channels: int = 512, partitions: int = 8):
        super().__init__()
        assert channels % partitions == 0
        self.partitions = partitions
        self.squeeze = nn.Conv2d(channels, partitions, 1, groups=partitions)
        self.spatial = nn.Conv2d(partitions, partitions, 7, padding=3, groups=partitions)
        self.refine = nn.Conv2d(partitions, partitions, 3, padding=1, groups=partitions)

    def maps(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(first maps, refined maps), each N x 8 x H x W summing to 1 over space."""
        first = spatial_softmax(self.spatial(self.squeeze(x)))
        hw = x.shape[-2] * x.shape[-1]
        refined = spatial_softmax(self.refine(first * hw))  # rescaled to mean 1 before refining
        return first, refined

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """x: N x C x H x W -> (scores N x H x W, mean 1 per image; enhanced N x C x H x W)."""
        n, c, h, w = x.shape
        _, refined = self.maps(x)
        weight = refined * (h * w)  # mean 1 per map
        g = self.partitions
        enhanced = (x.reshape(n, g, c // g, h, w) * weight[:, :, None]).reshape(n, c, h, w)
        enhanced = F.normalize(enhanced, dim=1) * math.sqrt(c)
        return weight.mean(1), enhanced
