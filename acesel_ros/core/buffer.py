"""The training buffer: encoder features of augmented mapping images, chosen by the
sampling strategy, with what the loss needs (pixel in the original image, frame index for
K and pose, and a ground-truth coordinate where depth is known).

Augmentation (scale and in-plane rotation) is an affine warp of the image; each sampled
cell's centre is mapped back through the inverse warp to the original image, so the loss
uses the original K and pose exactly, whatever the warp.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import cv2
import numpy as np
import torch

from .config import ATTENTION_SELECTIONS, MappingConfig
from .encoder import STRIDE, feature_centres, normalise_grey
from .prepared import PreparedFrame, backproject
from .sampling import candidate_cells, mixed_sample


@dataclass
class Buffer:
    feats: torch.Tensor  # N x C float16
    pix: torch.Tensor  # N x 2 float32, pixel in the original (prepared) image
    frame: torch.Tensor  # N int64 index into the frame list
    gt: torch.Tensor  # N x 3 float32 (zeros where unknown)
    gt_valid: torch.Tensor  # N bool
    # recorded only for a memory selection that asks for them (core/memory_rows.py):
    attention: torch.Tensor | None = None  # N float32, the cell's attention rank in its image, 0-1
    informative: torch.Tensor | None = None  # N bool, the cell is in its image's attention ∩ edge set

    def __len__(self) -> int:
        return self.feats.shape[0]

    def subset(self, keep: torch.Tensor) -> "Buffer":
        pick = lambda t: None if t is None else t[keep]  # noqa: E731
        return Buffer(self.feats[keep], self.pix[keep], self.frame[keep], self.gt[keep], self.gt_valid[keep],
                      pick(self.attention), pick(self.informative))


def augment(grey: np.ndarray, cfg: MappingConfig, rng: np.random.Generator):
    """Random scale + rotation: (warped image, 2x3 affine original->warped, valid pixel mask)."""
    h, w = grey.shape
    s = float(np.exp(rng.uniform(np.log(cfg.aug_scale[0]), np.log(cfg.aug_scale[1]))))
    ang = float(rng.uniform(-cfg.aug_rotation_deg, cfg.aug_rotation_deg))
    w2, h2 = max(STRIDE, int(round(w * s))), max(STRIDE, int(round(h * s)))
    S = np.array([[s, 0, 0.5 * s - 0.5], [0, s, 0.5 * s - 0.5], [0, 0, 1]])
    Rm = np.vstack([cv2.getRotationMatrix2D(((w2 - 1) / 2, (h2 - 1) / 2), ang, 1.0), [0, 0, 1]])
    A = (Rm @ S)[:2]
    img = cv2.warpAffine(grey, A, (w2, h2), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    valid = cv2.warpAffine(np.full((h, w), 255, np.uint8), A, (w2, h2), flags=cv2.INTER_NEAREST) > 0
    return img, A, valid


@torch.no_grad()
def encode(encoder, grey: np.ndarray, device) -> torch.Tensor:
    x = normalise_grey(torch.from_numpy(grey)[None, None].to(device))
    return encoder(x)[0]


def fill_buffer(frames: list[PreparedFrame], encoder, attention, cfg: MappingConfig, device,
                rng: np.random.Generator, progress: bool = True,
                stop: Callable[[int], bool] | None = None, desc: str = "buffer") -> Buffer:
    """Fill the buffer by passes over the (shuffled) frames until full or 50 passes, or until
    `stop(features so far)`, asked before each image after the first full pass, says so."""
    from tqdm import tqdm

    record = cfg.memory_selection in ATTENTION_SELECTIONS  # each row's attention rank and set
    scored = cfg.needs_attention()
    per_image = cfg.samples_per_image
    target = cfg.buffer_size
    chunks, have, out_of_time = [], 0, False
    bar = tqdm(total=target, desc=desc, unit="feat", disable=not progress, leave=False)
    for _pass in range(50):
        for fi in rng.permutation(len(frames)):
            out_of_time = stop is not None and _pass > 0 and stop(have)
            if have >= target or out_of_time:
                break
            pf = frames[fi]
            img, A, valid_px = augment(pf.grey, cfg, rng)
            feats = encode(encoder, img, device)
            c, hf, wf = feats.shape
            centres = feature_centres(hf, wf).numpy()
            # a cell is valid when its centre pixel lies inside the warped image, at least 2 px
            # from its edge (the eroded mask is a subset of the mask itself)
            inner = cv2.erode(valid_px.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
            yi = np.minimum(centres[..., 1].astype(int), img.shape[0] - 1)
            xi = np.minimum(centres[..., 0].astype(int), img.shape[1] - 1)
            valid = inner[yi, xi]
            scores = None
            if scored:
                with torch.no_grad():
                    scores = attention(feats[None])[0][0].float().cpu().numpy()
            mask = candidate_cells(cfg.sampling.strategy, img, scores, hf, wf, cfg.sampling, valid)
            cells = mixed_sample(mask, valid, min(per_image, target - have),
                                 cfg.sampling.random_share, rng)
            if len(cells) == 0:
                continue
            aug_pix = centres[cells[:, 0], cells[:, 1]]
            Ainv = cv2.invertAffineTransform(A)
            orig = aug_pix @ Ainv[:, :2].T + Ainv[:, 2]
            if pf.depth is not None:
                gt, gt_valid = backproject(orig, pf.depth, pf.K, pf.c2w)
            else:
                gt, gt_valid = np.zeros((len(cells), 3), np.float32), np.zeros(len(cells), bool)
            f = feats[:, torch.from_numpy(cells[:, 0]), torch.from_numpy(cells[:, 1])].T
            chunk = [f.half().cpu(), torch.from_numpy(orig.astype(np.float32)),
                     torch.full((len(cells),), int(fi)), torch.from_numpy(gt), torch.from_numpy(gt_valid)]
            if record:
                rank = attention_rank(scores, valid)
                inform = mask if cfg.sampling.strategy == "attention_edge" else candidate_cells(
                    "attention_edge", img, scores, hf, wf, cfg.sampling, valid)
                chunk += [torch.from_numpy(rank[cells[:, 0], cells[:, 1]]),
                          torch.from_numpy(inform[cells[:, 0], cells[:, 1]])]
            chunks.append(chunk)
            have += len(cells)
            bar.update(len(cells))
        if have >= target or out_of_time:
            break
    bar.close()
    return Buffer(*[torch.cat([c[k] for c in chunks]) for k in range(len(chunks[0]))])


def attention_rank(scores: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Each cell's rank by attention score among its image's valid cells, as a share: 1 for
    the top cell, 1/n for the lowest of n, 0 for an invalid cell (h x w float32)."""
    rank = np.zeros(scores.shape, np.float32)
    idx = np.flatnonzero(valid)
    if idx.size:
        order = idx[np.argsort(scores.ravel()[idx], kind="stable")]
        rank.ravel()[order] = np.arange(1, idx.size + 1, dtype=np.float32) / idx.size
    return rank
