"""acesel_lab.diagnostics.lookup_vs_head: the lookup answers each row's own coordinate, a codebook
answers its cluster's mean point, and pooled coordinates are solved with the pixels repeated."""
from __future__ import annotations

import numpy as np
import torch

from acesel_lab.diagnostics import head_recipes as hr
from acesel_lab.diagnostics import lookup_vs_head as lv
from acesel_ros.core.buffer import Buffer
from acesel_ros.core.solver import SolverConfig
from acesel_ros.core.whitening import fit_whitening


def _buffer(feats: torch.Tensor, gt: torch.Tensor) -> Buffer:
    n = len(feats)
    return Buffer(feats.half(), torch.zeros(n, 2), torch.zeros(n, dtype=torch.int64), gt.float(),
                  torch.ones(n, dtype=torch.bool))


def test_row_lookup_returns_the_most_similar_rows_coordinate():
    g = torch.Generator().manual_seed(0)
    feats = torch.rand(3000, 64, generator=g)
    gt = torch.randn(3000, 3, generator=g)
    buf = _buffer(feats, gt)
    white = fit_whitening(buf.feats, 32, np.random.default_rng(0))
    rows = torch.arange(0, 3000, 3)
    lookup = lv.row_lookup(buf, rows, gt[rows], white, 32)
    noisy = buf.feats[rows].float() + 0.002 * torch.randn(len(rows), 64, generator=g)
    assert torch.equal(lookup(noisy), gt[rows])          # each row finds itself
    other = torch.arange(1, 3000, 3)                      # rows not in the lookup: never exact
    assert not torch.equal(lookup(buf.feats[other].float()), gt[other])


def test_code_lookup_gives_each_cluster_its_mean_point():
    g = torch.Generator().manual_seed(1)
    centres = torch.rand(4, 64, generator=g) * 4
    label = torch.arange(4000) % 4
    feats = centres[label] + 0.05 * torch.rand(4000, 64, generator=g)
    points = torch.tensor([[0., 0, 5], [1, 0, 5], [0, 1, 5], [1, 1, 5]])
    gt = points[label] + 0.01 * torch.randn(4000, 3, generator=g)
    buf = _buffer(feats, gt)
    white = fit_whitening(buf.feats, 16, np.random.default_rng(0))
    lookup = lv.code_lookup(buf, 4, white, 16)
    answer = lookup(centres + 0.025)
    assert torch.allclose(answer, points, atol=0.01)


def test_pose_shares_scores_pooled_coordinates():
    K = np.array([[200.0, 0, 80], [0, 200, 60], [0, 0, 1]])
    rng = np.random.default_rng(0)
    pix = np.stack(np.meshgrid(np.arange(4, 160, 8.0), np.arange(4, 120, 8.0)), -1).reshape(-1, 2)
    depth = rng.uniform(2, 4, len(pix))
    cam = np.c_[(pix - K[:2, 2]) / 200.0, np.ones(len(pix))] * depth[:, None]
    pose = np.eye(4)
    pose[:3, 3] = [0.3, -0.2, 0.1]
    world = torch.from_numpy(cam @ pose[:3, :3].T + pose[:3, 3])
    q = hr.Query(torch.zeros(1), pix, K, pose)
    wrong = world + torch.from_numpy(rng.normal(0, 2.0, world.shape))
    solver = SolverConfig(min_inliers=50)
    assert hr.pose_shares([q], [world], solver)["pct_5cm5deg"] == 100.0
    assert hr.pose_shares([q], [wrong], solver)["pct_10cm5deg"] == 0.0
    pooled = hr.pose_shares([q], [torch.cat([wrong, world])], solver)  # half the rows right
    assert pooled["pct_5cm5deg"] == 100.0 and pooled["med_cm"] < 1.0
    # a real capture's units: the pose 0.03 off is 3 "cm" at cm = 0.01, 6 at cm = 0.005
    off = hr.Query(q.feats, pix, K, pose.copy())
    off.pose[:3, 3] += [0.03, 0.0, 0.0]
    metric, real = hr.pose_shares([off], [world], solver), hr.pose_shares([off], [world], solver, cm=0.005)
    assert metric["pct_5cm5deg"] == 100.0 and abs(metric["med_cm"] - 3.0) < 0.05
    assert real["pct_5cm5deg"] == 0.0 and real["pct_10cm5deg"] == 100.0 and abs(real["med_cm"] - 6.0) < 0.1
