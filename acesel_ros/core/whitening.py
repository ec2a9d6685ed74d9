"""PCA whitening of the buffer's features for head training, folded into the head afterwards.

The encoder's features are non-negative (ReLU) and strongly correlated, which conditions the
head's first layer badly. Training instead sees z = P (f - mu), where mu is the buffer's mean
and P (d x C) projects onto the top d principal directions scaled to unit variance. Since the
head's first layer is linear, W z + b = (W P) f + (b - W P mu): `fold_into_linear` writes that
back into a C-input layer, so a map trained this way has exactly the layout of any other map
and the localizer needs nothing new. With d < C the projection also makes every training
sample cheaper (the first layer is d x width instead of C x width).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from .errors import InputError

FIT_ROWS = 200_000  # rows of the buffer the statistics are computed from


@dataclass
class Whitening:
    mean: torch.Tensor  # C
    proj: torch.Tensor  # d x C

    @property
    def dims(self) -> int:
        return int(self.proj.shape[0])

    def apply(self, feats: torch.Tensor, chunk: int = 262_144) -> torch.Tensor:
        """N x C (any float dtype) -> N x d float32, in chunks to bound the float32 copy."""
        out = torch.empty((feats.shape[0], self.dims), dtype=torch.float32, device=feats.device)
        mean, proj = self.mean.to(feats.device), self.proj.to(feats.device)
        for s in range(0, feats.shape[0], chunk):
            out[s:s + chunk] = (feats[s:s + chunk].float() - mean) @ proj.T
        return out


def fit_whitening(feats: torch.Tensor, dims: int, rng: np.random.Generator,
                  rel_eps: float = 1e-3) -> Whitening:
    """Whitening of N x C features onto their top `dims` principal directions.

    Eigenvalues are floored at rel_eps x their mean, so that near-empty directions (dead
    encoder channels) are not blown up into noise."""
    n, c = feats.shape
    if not 1 <= dims <= c:
        raise InputError(f"whiten_dims: must lie in [1, {c}] (0 = off), got {dims}")
    rows = torch.from_numpy(rng.choice(n, min(n, FIT_ROWS), replace=False)).to(feats.device)
    x = feats[rows].double()
    mean = x.mean(0)
    cov = torch.cov((x - mean).T)
    evals, evecs = torch.linalg.eigh(cov)  # ascending
    evals, evecs = evals.flip(0)[:dims], evecs.flip(1)[:, :dims]
    scale = evals.clamp(min=rel_eps * float(torch.diagonal(cov).mean())).rsqrt()
    return Whitening(mean=mean.float(), proj=(evecs * scale).T.contiguous().float())


@torch.no_grad()
def fold_into_linear(layer: nn.Linear, w: Whitening, in_channels: int) -> nn.Linear:
    """The C-input layer equivalent to `layer` (d inputs) applied after the whitening."""
    weight = layer.weight.double() @ w.proj.double().to(layer.weight.device)
    bias = layer.bias.double() - weight @ w.mean.double().to(layer.weight.device)
    out = nn.Linear(in_channels, layer.out_features).to(layer.weight.device)
    out.weight.copy_(weight.float())
    out.bias.copy_(bias.float())
    return out
