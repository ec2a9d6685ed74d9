"""The lab's plane sweep (acesel_lab.diagnostics.plane_sweep_depth) recovers a planted plane.

Two neighbours, shifted left and right of a reference camera, see a fronto-parallel plane at a
known depth whose features are a smooth random field of the plane's coordinates; the sweep on
the stride-8 grid must put the plane within 2 % at the median and within 5 % for 80 % of the
cells. A warp that gets the baseline's sign or the cell centres (8 j + 3.5) wrong fails it (both
checked by hand).
"""
import numpy as np
import torch
import torch.nn.functional as F

from acesel_lab.diagnostics.plane_sweep_depth import aggregate, cell_rays, cross_check, pick_depth, sweep_similarity
from acesel_ros.core.encoder import feature_centres

H, W, FOCAL, Z0 = 96, 128, 100.0, 4.0
K = np.array([[FOCAL, 0, (W - 1) / 2], [0, FOCAL, (H - 1) / 2], [0, 0, 1.0]])


def _pose(x: float) -> np.ndarray:
    T = np.eye(4)
    T[0, 3] = x
    return T


def _features(field: torch.Tensor, c2w: np.ndarray) -> torch.Tensor:
    """C x h x w unit features of the plane z = Z0 seen from c2w (axis-aligned camera)."""
    pix = feature_centres(H // 8, W // 8).reshape(-1, 2).double()
    ray = cell_rays(K, c2w, pix)
    X = c2w[0, 3] + ray[:, 0] * Z0
    Y = c2w[1, 3] + ray[:, 1] * Z0
    grid = torch.stack([X / 6.0, Y / 6.0], -1).float()[None, None]  # the field spans [-6, 6]^2
    f = F.grid_sample(field[None], grid, mode="bilinear", align_corners=True)[0, :, 0]
    return F.normalize(f, dim=0).reshape(-1, H // 8, W // 8)


def test_sweep_recovers_a_fronto_parallel_plane():
    torch.manual_seed(0)
    field = torch.randn(16, 16, 16)
    poses = [_pose(0.0), _pose(-0.6), _pose(0.6)]
    feats = [_features(field, T) for T in poses]
    pix = feature_centres(H // 8, W // 8).reshape(-1, 2).double()
    rays = [cell_rays(K, T, pix) for T in poses]
    D, rho_max = 64, 1.0
    rhos = torch.tensor(rho_max * (np.arange(D) + 1) / D)
    sims = sweep_similarity(feats[0], feats[1:], rays[0], poses[0][:3, 3], [K, K], poses[1:], rhos)
    depth, best, ratio, usable = pick_depth(aggregate(sims, "mean"), rho_max)
    assert usable.mean() > 0.6
    err = np.abs(depth[usable] - Z0) / Z0
    assert np.median(err) < 0.02
    assert (err < 0.05).mean() > 0.8
    # the points land on the neighbours' own estimates of the same plane
    est = [pick_depth(aggregate(sweep_similarity(feats[i], [feats[j] for j in range(3) if j != i], rays[i],
                                                 poses[i][:3, 3], [K, K], [poses[j] for j in range(3) if j != i],
                                                 rhos), "mean"), rho_max) for i in range(3)]
    depths = np.stack([e[0] for e in est])
    valid = np.stack([e[3] for e in est]) & (np.abs(depths - Z0) < 0.02 * Z0)
    agree, checked = cross_check(depths, valid, np.stack([K] * 3), np.stack(poses), [r.numpy() for r in rays],
                                 (H // 8, W // 8), [np.array([1, 2]), np.array([0, 2]), np.array([0, 1])], 0.05)
    assert (agree[valid] == checked[valid]).all() and checked[valid].sum() > 0
