"""Triangulated scene points for rows without depth: the cross-frame match search against a
brute force, and the geometry on a posed multi-view scene with true, wrong and degenerate matches."""
from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from acesel_ros.core.triangulation import (MATCHES, MIN_VIEWS, Matches, frame_rays, match_rows, triangulate,
                                           triangulate_rows)

K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])


def orbit(frames: int, step_deg: float = 8.0, step_m: float = 0.3) -> np.ndarray:
    """Camera-to-world poses side by side, each turned a little more about the vertical axis."""
    out = []
    for f in range(frames):
        a = np.radians(-20 + step_deg * f)
        T = np.eye(4)
        T[:3, :3] = [[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]]
        T[:3, 3] = [step_m * f, 0, 0]
        out.append(T)
    return np.stack(out)


def views(points: np.ndarray, c2ws: np.ndarray):
    """Every point seen in every frame: (pixels, frame of each row, point of each row)."""
    pix, frame, pid = [], [], []
    for f, T in enumerate(c2ws):
        w2c = np.linalg.inv(T)
        cam = points @ w2c[:3, :3].T + w2c[:3, 3]
        uv = cam @ K.T
        pix.append(uv[:, :2] / uv[:, 2:])
        frame += [f] * len(points)
        pid += list(range(len(points)))
    return np.concatenate(pix), np.array(frame), np.array(pid)


def true_matches(frame, pid, frames, points, wrong=0.0, seed=0) -> Matches:
    rng = np.random.default_rng(seed)
    idx = np.stack([[g * points + pid[i] for g in range(frames) if g != frame[i]] for i in range(len(frame))])
    bad = rng.random(idx.shape) < wrong
    idx[bad] = rng.integers(0, len(frame), int(bad.sum()))
    return Matches(torch.from_numpy(idx), torch.ones(idx.shape))


def test_match_rows_is_the_exact_top_k_from_other_frames():
    g = torch.Generator().manual_seed(0)
    keys = F.normalize(torch.randn(700, 16, generator=g), dim=1)
    frame = torch.randint(0, 9, (700,), generator=g)
    pool = F.normalize(torch.randn(1301, 16, generator=g), dim=1)  # not a multiple of the block
    pool_frame = torch.randint(0, 9, (1301,), generator=g)
    m = match_rows(keys, frame, pool, pool_frame, 6)
    sims = keys @ pool.T
    sims[frame[:, None] == pool_frame[None, :]] = -2
    v, i = sims.topk(6, dim=1)
    assert torch.equal(m.index, i)
    assert torch.allclose(m.score, v)
    assert not (pool_frame[m.index] == frame[:, None]).any()


def test_true_matches_give_the_points_and_wrong_ones_are_outvoted():
    rng = np.random.default_rng(1)
    points = rng.uniform([-1, -1, 4], [1, 1, 6], (150, 3))
    c2ws = orbit(6)
    Ks = np.stack([K] * 6)
    pix, frame, pid = views(points, c2ws)
    rays = frame_rays(pix, frame, Ks, c2ws)
    exact = triangulate(rays, rays, true_matches(frame, pid, 6, len(points)), 4.0, 1.0, 3)
    assert bool(exact.valid.all()) and bool((exact.views == 6).all())
    assert float((exact.points.double() - torch.from_numpy(points[pid])).norm(dim=1).max()) < 1e-4
    # 1 px of noise and 30 % of the matches pointing at random rows
    noisy = frame_rays(pix + rng.normal(0, 1.0, pix.shape), frame, Ks, c2ws)
    t = triangulate(noisy, noisy, true_matches(frame, pid, 6, len(points), wrong=0.3), 4.0, 1.0, 3)
    err = (t.points.double() - torch.from_numpy(points[pid])).norm(dim=1)[t.valid]
    assert float(t.valid.float().mean()) > 0.9
    assert float(err.median()) < 0.05 and float((err < 0.2).float().mean()) > 0.97
    # with a 2-view minimum on the wrong matches alone, almost nothing agrees
    only_wrong = true_matches(frame, pid, 6, len(points), wrong=1.0, seed=3)
    assert float(triangulate(rays, rays, only_wrong, 4.0, 1.0, 3).valid.float().mean()) < 0.05


def test_rays_from_one_centre_are_never_triangulated():
    points = np.random.default_rng(2).uniform([-1, -1, 4], [1, 1, 6], (80, 3))
    c2ws = orbit(5, step_deg=5.0, step_m=0.0)  # rotation only: every pair of rays meets at 0 parallax
    pix, frame, pid = views(points, c2ws)
    rays = frame_rays(pix, frame, np.stack([K] * 5), c2ws)
    assert not triangulate(rays, rays, true_matches(frame, pid, 5, len(points)), 4.0, 1.0, 3).valid.any()


def test_triangulate_rows_labels_only_the_rows_asked_and_finds_matches_by_key():
    rng = np.random.default_rng(4)
    points = rng.uniform([-1, -1, 4], [1, 1, 6], (120, 3))
    n_frames = MATCHES + 1  # each point in every frame: all of a row's matches are true
    c2ws = orbit(n_frames, step_deg=3.0, step_m=0.15)
    pix, frame, pid = views(points, c2ws)
    keys = F.normalize(torch.randn(len(points), 32, generator=torch.Generator().manual_seed(0)), dim=1)[pid]
    ask = torch.from_numpy(np.arange(len(pid)) % 3 != 0)
    t = triangulate_rows(keys, torch.from_numpy(frame), torch.from_numpy(pix).float(), ask,
                         np.stack([K] * n_frames), c2ws)
    assert not t.valid[~ask].any()
    assert float(t.valid[ask].float().mean()) > 0.95
    assert int(t.views[t.valid].min()) >= MIN_VIEWS
    err = (t.points.double() - torch.from_numpy(points[pid])).norm(dim=1)[t.valid]
    assert float(err.max()) < 1e-3


def test_rows_of_one_frame_have_no_match_and_no_point():
    """With every row in one frame there is nothing to match: the empty slots (padding of the
    search) are never used and nothing is triangulated."""
    keys = F.normalize(torch.randn(50, 8, generator=torch.Generator().manual_seed(1)), dim=1)
    frame = torch.zeros(50, dtype=torch.int64)
    m = match_rows(keys, frame, keys, frame, 8)
    assert bool((m.score == -2).all()) and int(m.index.max()) < 50
    pix = torch.rand(50, 2) * 400
    t = triangulate_rows(keys, frame, pix, torch.ones(50, dtype=torch.bool), K[None], orbit(1))
    assert not t.valid.any()
