"""The scene-specific regression head (ACE-style MLP over 512-d features).

Layout: an input layer, `blocks` residual blocks of three layers, then three output layers
ending in 4 values read as homogeneous coordinates: xyz / w with w = softplus(.) + w_min,
so that far points are reachable with bounded weights. The scene centre is added last.
Stored in fp16 inside the map (about 4 MB at width 512).
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn


class _Block(nn.Module):
    def __init__(self, w: int):
        super().__init__()
        self.l1, self.l2, self.l3 = nn.Linear(w, w), nn.Linear(w, w), nn.Linear(w, w)

    def forward(self, x):
        return F.relu(x + self.l3(F.relu(self.l2(F.relu(self.l1(x))))))


class RegressionHead(nn.Module):
    W_MIN = 0.25

    def __init__(self, in_channels: int = 512, width: int = 512, blocks: int = 1,
                 centre=(0.0, 0.0, 0.0)):
        super().__init__()
        self.inp = nn.Linear(in_channels, width)
        self.blocks = nn.Sequential(*[_Block(width) for _ in range(blocks)])
        self.fc1, self.fc2 = nn.Linear(width, width), nn.Linear(width, width)
        self.fc3 = nn.Linear(width, 4)
        self.register_buffer("centre", torch.as_tensor(centre, dtype=torch.float32).reshape(3))

    def forward(self, f: torch.Tensor) -> torch.Tensor:
        """f: N x C features -> N x 3 scene coordinates (world frame, metres)."""
        x = self.blocks(F.relu(self.inp(f)))
        x = self.fc3(F.relu(self.fc2(F.relu(self.fc1(x)))))
        w = F.softplus(x[:, 3:4]) + self.W_MIN
        return x[:, :3] / w + self.centre

    def predict_map(self, feats: torch.Tensor) -> torch.Tensor:
        """1 x C x H x W (or C x H x W) feature map -> H x W x 3 coordinates."""
        if feats.dim() == 4:
            feats = feats[0]
        c, h, w = feats.shape
        return self(feats.reshape(c, h * w).T.to(self.fc3.weight.dtype)).float().reshape(h, w, 3)
