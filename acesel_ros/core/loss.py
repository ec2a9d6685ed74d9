"""ACE's reprojection loss with the dynamic soft clamp, plus an optional 3-D loss.

For a predicted scene coordinate y of pixel x in a mapping image with world-to-camera
(R, t) and intrinsics K: e = R y + t, r = ||pi(K e) - x||. The prediction is valid when
depth_min < e_z < depth_max and r < hard_clamp; then its loss is tau tanh(r / tau) with
tau(t) = sqrt(1 - t^2) tau_max + tau_min (t = training progress in [0, 1]). An invalid
prediction is pulled (Euclidean distance) to the point invalid_depth metres along the pixel
ray, expressed in the world. The batch loss is the mean over all predictions. Where a
ground-truth coordinate is known (depth), depth_weight * ||y - y_gt|| is added.
"""
from __future__ import annotations

import math

import torch

from .config import LossConfig


def tau(progress: float, cfg: LossConfig) -> float:
    p = min(max(progress, 0.0), 1.0)
    return math.sqrt(1.0 - p * p) * cfg.tau_max + cfg.tau_min


def per_prediction_loss(pred: torch.Tensor, pix: torch.Tensor, K: torch.Tensor, w2c: torch.Tensor,
                        progress: float, cfg: LossConfig, gt: torch.Tensor | None = None,
                        gt_valid: torch.Tensor | None = None):
    """pred N x 3 (world), pix N x 2, K N x 3 x 3, w2c N x 3 x 4 -> (loss N, valid N, err_px N)."""
    R, t = w2c[:, :3, :3], w2c[:, :3, 3]
    cam = torch.einsum("nij,nj->ni", R, pred) + t
    z = cam[:, 2]
    proj = torch.einsum("nij,nj->ni", K, cam)
    px = proj[:, :2] / z.clamp(min=cfg.depth_min).unsqueeze(1)
    err = torch.linalg.norm(px - pix, dim=1)
    valid = (z > cfg.depth_min) & (z < cfg.depth_max) & (err < cfg.hard_clamp_px)
    tu = tau(progress, cfg)
    # invalid: target = invalid_depth along the pixel ray K^-1 [x, 1], in the world: R^T (e - t)
    ray = torch.linalg.solve(K, torch.cat([pix, torch.ones_like(pix[:, :1])], 1).unsqueeze(-1)).squeeze(-1)
    target = torch.einsum("nji,nj->ni", R, ray / ray[:, 2:3] * cfg.invalid_depth - t)
    out = torch.where(valid, tu * torch.tanh(err / tu), torch.linalg.norm(pred - target, dim=1))
    if gt is not None and gt_valid is not None:
        d3 = cfg.depth_weight * torch.linalg.norm(pred - gt, dim=1)
        out = out + torch.where(gt_valid, d3, torch.zeros_like(out))
    return out, valid, err


def reprojection_loss(pred: torch.Tensor, pix: torch.Tensor, K: torch.Tensor, w2c: torch.Tensor,
                      progress: float, cfg: LossConfig, gt: torch.Tensor | None = None,
                      gt_valid: torch.Tensor | None = None) -> tuple[torch.Tensor, dict]:
    """Mean of per_prediction_loss over the batch, and stats (share valid, share within 10 px)."""
    out, valid, err = per_prediction_loss(pred, pix, K, w2c, progress, cfg, gt, gt_valid)
    stats = {"valid": valid.float().mean().item(),
             "inlier10": ((err < 10) & valid).float().mean().item()}
    return out.mean(), stats
