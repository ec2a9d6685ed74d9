"""Which feature cells of a mapping image go into the training buffer (the paper's idea).

- `random`: every cell is a candidate (ACE).
- `attention`: the top sigma of cells by attention score.
- `edge`: cells whose 8x8 pixel block holds a Canny edge of the mapping image.
- `attention_edge`: pixels that are both Canny edges and inside a top-sigma attention cell,
  widened by a disc of radius gamma px; a cell is kept when its centre pixel is covered.
All masks are boolean h x w over the stride-8 feature grid. `mixed_sample` adds a share of
cells drawn uniformly from outside a strategy's mask (`SamplingConfig.random_share`).
"""
from __future__ import annotations

import cv2
import numpy as np

from .config import SamplingConfig
from .encoder import STRIDE


def canny_pixels(grey: np.ndarray, cfg: SamplingConfig) -> np.ndarray:
    """Boolean H x W Canny edge mask of a uint8 grey image."""
    return cv2.Canny(grey, cfg.canny_low, cfg.canny_high) > 0


def _crop(mask_px: np.ndarray, hf: int, wf: int) -> np.ndarray:
    """The pixel mask cut or zero-padded to exactly the grid's hf*8 x wf*8 pixels."""
    out = np.zeros((hf * STRIDE, wf * STRIDE), bool)
    h, w = min(out.shape[0], mask_px.shape[0]), min(out.shape[1], mask_px.shape[1])
    out[:h, :w] = mask_px[:h, :w]
    return out


def edge_cells(edges_px: np.ndarray, hf: int, wf: int) -> np.ndarray:
    """Cells whose 8x8 block contains at least one edge pixel."""
    e = _crop(edges_px, hf, wf).reshape(hf, STRIDE, wf, STRIDE)
    return e.any(axis=(1, 3))


def top_fraction(scores: np.ndarray, sigma: float, valid: np.ndarray | None = None) -> np.ndarray:
    """Boolean mask of the top `sigma` share of cells by score (ties broken by order)."""
    flat = scores.ravel().astype(np.float64)
    cand = np.arange(flat.size) if valid is None else np.nonzero(valid.ravel())[0]
    k = int(round(sigma * cand.size))
    mask = np.zeros(flat.size, bool)
    if k > 0:
        order = cand[np.argsort(-flat[cand], kind="stable")[:k]]
        mask[order] = True
    return mask.reshape(scores.shape)


def widen(mask_px: np.ndarray, radius_px: float) -> np.ndarray:
    """Dilate a pixel mask by a disc of the given radius."""
    r = int(np.floor(radius_px))
    if r <= 0:
        return mask_px
    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    return cv2.dilate(mask_px.astype(np.uint8), disc) > 0


def attention_edge_cells(scores: np.ndarray, edges_px: np.ndarray, cfg: SamplingConfig,
                         valid: np.ndarray | None = None) -> np.ndarray:
    hf, wf = scores.shape
    att = top_fraction(scores, cfg.sigma, valid)
    att_px = np.kron(att, np.ones((STRIDE, STRIDE), bool))
    inter = _crop(edges_px, hf, wf) & att_px
    wide = widen(inter, cfg.gamma_px)
    c = STRIDE // 2
    return wide[c::STRIDE, c::STRIDE][:hf, :wf]


def candidate_cells(strategy: str, grey: np.ndarray, scores: np.ndarray | None, hf: int, wf: int,
                    cfg: SamplingConfig, valid: np.ndarray | None = None) -> np.ndarray:
    """The boolean h x w mask of cells a strategy allows for this image.

    `valid` (optional h x w) marks cells inside the image after augmentation.
    """
    valid = np.ones((hf, wf), bool) if valid is None else valid
    if strategy == "random":
        mask = np.ones((hf, wf), bool)
    elif strategy == "edge":
        mask = edge_cells(canny_pixels(grey, cfg), hf, wf)
    elif strategy == "attention":
        mask = top_fraction(scores, cfg.sigma, valid)
    elif strategy == "attention_edge":
        mask = attention_edge_cells(scores, canny_pixels(grey, cfg), cfg, valid)
    else:
        raise ValueError(f"unknown sampling strategy {strategy!r}")
    return mask & valid


def sample_cells(mask: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """Up to n distinct (row, col) cells drawn uniformly from the mask."""
    idx = np.flatnonzero(mask)
    if idx.size > n:
        idx = rng.choice(idx, n, replace=False)
    return np.stack(np.unravel_index(idx, mask.shape), 1)


def mixed_sample(mask: np.ndarray, valid: np.ndarray, n: int, share: float,
                 rng: np.random.Generator) -> np.ndarray:
    """Up to n distinct cells: a (1 - share) part from `mask`, and a `share` part drawn uniformly
    from the valid cells outside it, so that the random part is `share` of what is taken
    (as far as the cells outside allow). share = 0 is `sample_cells(mask, n, rng)`."""
    if share <= 0.0:
        return sample_cells(mask, n, rng)
    inside = sample_cells(mask, min(int(mask.sum()), int(round(n * (1.0 - share)))), rng)
    n_out = min(n - len(inside), int(round(len(inside) * share / (1.0 - share))))
    outside = sample_cells(valid & ~mask, max(n_out, 0), rng)
    return np.concatenate([inside, outside]).astype(np.int64)
