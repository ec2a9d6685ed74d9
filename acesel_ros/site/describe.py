"""Global descriptors: one vector per image of a site, the same for a mapping frame and a query.

The encoder's stride-8 feature map (1 x C x h x w) of the image at the site's height (encoded
as a query is, core/localizer.query_image and encode_query) is GeM pooled (p = GEM_P) after
rectification and L2-normalised; a `Projection` fitted on the site's own mapping frames (the
mean and the top MAX_DIMS principal directions) then maps it to the descriptor, L2-normalised
again. Mapping pools the frames (`pool_frames`, in the cell tasks) and fits the projection
(`fit_projection`, site/retrieval_file.py); a query is `describe`d with the stored one.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Sequence

import numpy as np
import torch

from ..core.encoder import CHANNELS
from ..core.frames import Frame
from ..core.localizer import encode_query, query_image

GEM_P = 3.0
MAX_DIMS = 128  # descriptor length after the PCA
MIN_PCA_FRAMES = 9  # fewer frames: no PCA (the pooled vector itself, C long)
EPS = 1e-6  # the smallest length a vector is divided by


@torch.no_grad()
def gem(feats: torch.Tensor, p: float = GEM_P) -> np.ndarray:
    """1 x C x h x w features -> C float32: GeM pooling of the rectified features, unit length."""
    x = feats.detach().float().reshape(feats.shape[-3], -1).clamp(min=EPS)
    v = x.pow(p).mean(1).pow(1.0 / p).cpu().numpy().astype(np.float32)
    return v / max(float(np.linalg.norm(v)), EPS)


def unit_rows(x: np.ndarray) -> np.ndarray:
    """The rows of `x` (float32) at unit length (a zero row stays zero)."""
    x = np.asarray(x, np.float32)
    return x / np.maximum(np.linalg.norm(x, axis=1, keepdims=True), EPS)


@dataclass(frozen=True)
class Projection:
    """Pooled vector (C) -> descriptor (D): (v - mean) @ matrix.T, unit length."""
    mean: np.ndarray  # C float32
    matrix: np.ndarray  # D x C float32

    @property
    def dims(self) -> int:
        return int(self.matrix.shape[0])

    def apply(self, pooled: np.ndarray) -> np.ndarray:
        """N x C (or C) pooled vectors -> N x D (or D) unit descriptors."""
        x = np.asarray(pooled, np.float32)
        out = unit_rows((x.reshape(-1, x.shape[-1]) - self.mean) @ self.matrix.T)
        return out if x.ndim == 2 else out[0]


def fit_projection(pooled: np.ndarray, dims: int = MAX_DIMS) -> Projection:
    """PCA of the N x C pooled vectors onto min(dims, N - 1) directions; below MIN_PCA_FRAMES
    frames the identity (no centring)."""
    x = np.asarray(pooled, np.float64)
    n, c = x.shape
    if n < MIN_PCA_FRAMES:
        return Projection(np.zeros(c, np.float32), np.eye(c, dtype=np.float32))
    mean = x.mean(0)
    _, _, vt = np.linalg.svd(x - mean, full_matrices=False)
    d = min(dims, n - 1, c)
    return Projection(mean.astype(np.float32), np.ascontiguousarray(vt[:d], np.float32))


def describe(feats: torch.Tensor, projection: Optional[Projection] = None) -> np.ndarray:
    """1 x C x h x w features -> one float32 unit vector (the pooled one, or projected)."""
    v = gem(feats)
    return v if projection is None else projection.apply(v)


def pool_frames(frames: Sequence[Frame], encoder, device: torch.device, image_height: int,
                progress: bool = False) -> np.ndarray:
    """N x C float32: each frame's GeM-pooled encoder features at `image_height` (unit rows),
    the frame encoded as a query image is."""
    from tqdm import tqdm

    out = np.zeros((len(frames), CHANNELS), np.float32)
    for i, f in enumerate(tqdm(frames, desc="retrieval", unit="img", disable=not progress)):
        grey, _ = query_image(f.load_image(), f.K, int(image_height))
        out[i] = gem(encode_query(encoder, grey, device))
    return out
