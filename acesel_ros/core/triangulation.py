"""Scene points for buffer rows without depth, triangulated from the mapping poses.

Where the input has no depth, a row's scene coordinate is known only through what the head
learns from reprojection. But the mapping poses are known, so a row whose feature also appears
in other mapping frames can be triangulated directly: its most similar rows in other frames
(`Matches`) give rays, and a point on which enough of these rays agree, within `max_px` pixels
of every one, is the row's coordinate. Hypotheses are the two-ray midpoints of the row with each
match; the one most other matches agree with wins, and is refined as the least-squares point of
all the rays that agree with it. Rows where fewer than `min_views` matches agree, or whose rays
meet at less than `min_angle_deg`, stay unlabelled.

`triangulate_rows` runs it all with the settings below: a ray agrees within one feature cell
(the encoder's stride, in pixels of the prepared image) and a point needs three views.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from .encoder import STRIDE
from .scene_memory import BLOCK

MATCHES = 16  # most similar rows from other frames asked about each row
MAX_PX = float(STRIDE)  # a ray agrees with a point seen within this many pixels of it
MIN_ANGLE_DEG = 2.0  # the two rays of a hypothesis meet at least at this angle
MIN_VIEWS = 3  # rays that agree on a point, the row's own included
ROWS_PER_PART = 4096  # rows triangulated at once (memory: rows x MATCHES^2 hypotheses' checks)


@dataclass
class Matches:
    index: torch.Tensor  # N x k int64: the most similar rows of the pool from other frames
    score: torch.Tensor  # N x k float32: their cosine similarity


@dataclass
class Triangulated:
    points: torch.Tensor  # N x 3 float32 (zeros where not valid)
    valid: torch.Tensor  # N bool
    views: torch.Tensor  # N int64: the rays that agree on the point, the row's own included


@dataclass
class Rays:
    origin: torch.Tensor  # N x 3 float64, camera centres
    direction: torch.Tensor  # N x 3 float64, unit
    w2c: torch.Tensor  # N x 3 x 4 float64
    K: torch.Tensor  # N x 3 x 3 float64
    pix: torch.Tensor  # N x 2 float64


@torch.no_grad()
def match_rows(keys: torch.Tensor, frame: torch.Tensor, pool_keys: torch.Tensor, pool_frame: torch.Tensor,
               k: int, chunk: int = 512) -> Matches:
    """For each of N unit keys, the k most similar of the pool's unit keys that come from
    another frame (exact search).

    The pool is sorted by frame and the rows are searched one frame at a time, so a frame's own
    pool rows are one slice of the similarities to blank out. The top k is taken in two
    stages, as `SceneMemory.nearest` takes the arg-max: the k blocks of BLOCK pool rows with
    the largest maxima hold the k largest values, so only those k x BLOCK candidates are ranked."""
    n_pool = len(pool_keys)
    k = min(k, n_pool - 1)
    order_p = torch.argsort(pool_frame, stable=True)
    pf = pool_frame[order_p]
    pad = (-n_pool) % BLOCK
    pt = torch.cat([pool_keys.float()[order_p], torch.zeros(pad, pool_keys.shape[1])]).T.contiguous()
    nb = pt.shape[1] // BLOCK
    kb = min(k, nb)
    index = torch.empty(len(keys), k, dtype=torch.int64)
    score = torch.empty(len(keys), k)
    sims = torch.empty(min(chunk, len(keys)), pt.shape[1])
    order_q = torch.argsort(frame, stable=True)
    fq = frame[order_q]
    starts = torch.searchsorted(fq, torch.unique_consecutive(fq)).tolist() + [len(fq)]
    for a, b in zip(starts[:-1], starts[1:]):
        f = fq[a]
        lo, hi = torch.searchsorted(pf, f).item(), torch.searchsorted(pf, f, right=True).item()
        for s in range(a, b, chunk):
            rows = order_q[s:min(b, s + chunk)]
            o = sims[:len(rows)]
            torch.mm(keys[rows].float(), pt, out=o)
            o[:, lo:hi] = -2.0
            o[:, n_pool:] = -2.0
            blocks = o.view(len(rows), nb, BLOCK)
            top_b = blocks.amax(2).topk(kb, dim=1).indices  # m x kb
            cand = blocks[torch.arange(len(rows))[:, None], top_b].reshape(len(rows), -1)
            v, i = cand.topk(k, dim=1)
            # a slot left without a row of another frame (score -2) may point at padding
            at = (top_b.gather(1, i // BLOCK) * BLOCK + i % BLOCK).clamp(max=n_pool - 1)
            index[rows] = order_p[at]
            score[rows] = v
    return Matches(index, score)


def frame_rays(pix: np.ndarray, frame: np.ndarray, Ks: np.ndarray, c2ws: np.ndarray) -> Rays:
    """Rays of pixels (N x 2) in frames (N) with intrinsics Ks (F x 3 x 3) and poses c2ws (F x 4 x 4)."""
    K = torch.from_numpy(Ks[frame]).double()
    c2w = torch.from_numpy(c2ws[frame]).double()
    p = torch.from_numpy(np.asarray(pix, np.float64))
    hom = torch.cat([p, torch.ones(len(p), 1, dtype=torch.float64)], 1)
    cam = torch.linalg.solve(K, hom[:, :, None])[:, :, 0]
    direction = F.normalize(torch.einsum("nij,nj->ni", c2w[:, :3, :3], cam), dim=1)
    R_t = c2w[:, :3, :3].transpose(1, 2)
    w2c = torch.cat([R_t, -(R_t @ c2w[:, :3, 3:4])], 2)
    return Rays(c2w[:, :3, 3], direction, w2c, K, p)


def _reprojection(points: torch.Tensor, rays: Rays) -> tuple[torch.Tensor, torch.Tensor]:
    """points (... x 3) seen by rays of matching leading shape: (pixel error, depth)."""
    cam = torch.einsum("...ij,...j->...i", rays.w2c[..., :3], points) + rays.w2c[..., 3]
    z = cam[..., 2]
    uv = torch.einsum("...ij,...j->...i", rays.K, cam)[..., :2] / z.clamp(min=1e-9)[..., None]
    return (uv - rays.pix).norm(dim=-1), z


def _take(rays: Rays, idx: torch.Tensor) -> Rays:
    return Rays(rays.origin[idx], rays.direction[idx], rays.w2c[idx], rays.K[idx], rays.pix[idx])


def _midpoints(o1, d1, o2, d2):
    """Closest points between ray pairs: (midpoint, distance along ray 1, along ray 2)."""
    w = o1 - o2
    b = (d1 * d2).sum(-1)
    d, e = (d1 * w).sum(-1), (d2 * w).sum(-1)
    den = (1 - b * b).clamp(min=1e-12)
    s, t = (b * e - d) / den, (e - b * d) / den
    return 0.5 * (o1 + s[..., None] * d1 + o2 + t[..., None] * d2), s, t


@torch.no_grad()
def triangulate(rows: Rays, pool: Rays, matches: Matches, max_px: float, min_angle_deg: float,
                min_views: int) -> Triangulated:
    """Each row's point from its matches' rays (module doc); `min_views` counts the row's own
    ray. Every match of non-negative similarity is used, however far below the row's best
    (docs/experiments.md, "Triangulated memory labels"); empty slots (score -2) are not."""
    n, k = matches.index.shape
    cand = _take(pool, matches.index)  # N x k
    usable = matches.score >= 0.0
    mid, s, t = _midpoints(rows.origin[:, None], rows.direction[:, None], cand.origin, cand.direction)
    cos_par = (rows.direction[:, None] * cand.direction).sum(-1)
    ok = usable & (s > 0) & (t > 0) & (cos_par < np.cos(np.radians(min_angle_deg)))
    # support of hypothesis h (the midpoint with match h) among all k matches: N x k(h) x k(m)
    err_m, z_m = _reprojection(mid[:, :, None].expand(n, k, k, 3),
                               Rays(*(x[:, None].expand(n, k, *x.shape[1:]) for x in
                                      (cand.origin, cand.direction, cand.w2c, cand.K, cand.pix))))
    agree = (err_m < max_px) & (z_m > 0) & usable[:, None, :]
    own_rays = Rays(*(x[:, None].expand(n, k, *x.shape[1:]) for x in
                      (rows.origin, rows.direction, rows.w2c, rows.K, rows.pix)))
    err_own, z_own = _reprojection(mid, own_rays)
    hyp_ok = ok & (err_own < max_px) & (z_own > 0)
    support = torch.where(hyp_ok, agree.sum(2), torch.zeros_like(s, dtype=torch.int64))
    best = support.argmax(1)
    ar = torch.arange(n)
    inl = agree[ar, best] & hyp_ok[ar, best][:, None]  # N x k rays agreeing with the best hypothesis
    # least-squares point of the row's ray and the agreeing rays: sum (I - d d^T)(X - o) = 0
    eye = torch.eye(3, dtype=torch.float64)
    P_own = eye - rows.direction[:, :, None] * rows.direction[:, None, :]
    P_c = (eye - cand.direction[..., :, None] * cand.direction[..., None, :]) * inl[..., None, None]
    A = P_own + P_c.sum(1)
    b = (P_own @ rows.origin[:, :, None])[:, :, 0] + torch.einsum("nkij,nkj->ni", P_c, cand.origin)
    views = 1 + inl.sum(1)
    valid = hyp_ok[ar, best] & (views >= min_views)
    pts = torch.zeros(n, 3, dtype=torch.float64)
    if valid.any():
        pts[valid] = torch.linalg.solve(A[valid], b[valid][:, :, None])[:, :, 0]
        # the refined point must still agree with the row's own ray
        e, z = _reprojection(pts[valid], _take(rows, torch.nonzero(valid)[:, 0]))
        still = (e < max_px) & (z > 0)
        idx = torch.nonzero(valid)[:, 0]
        valid[idx[~still]] = False
        pts[~valid] = 0
    return Triangulated(pts.float(), valid, torch.where(valid, views, torch.zeros_like(views)))


@torch.no_grad()
def triangulate_rows(keys: torch.Tensor, frame: torch.Tensor, pix: torch.Tensor, ask: torch.Tensor,
                     Ks: np.ndarray, c2ws: np.ndarray) -> Triangulated:
    """Points for the rows selected by `ask` (N bool) of N rows with unit keys (N x d), frame
    indices (N) and pixels (N x 2), matched among all N rows; frames have intrinsics Ks
    (F x 3 x 3) and camera-to-world poses c2ws (F x 4 x 4). Rows not asked are not valid."""
    n = len(keys)
    out = Triangulated(torch.zeros(n, 3), torch.zeros(n, dtype=torch.bool), torch.zeros(n, dtype=torch.int64))
    asked = torch.nonzero(ask).reshape(-1)
    if len(asked) == 0 or n < MIN_VIEWS:
        return out
    matches = match_rows(keys[asked], frame[asked], keys, frame, MATCHES)
    pool = frame_rays(pix.numpy(), frame.numpy(), Ks, c2ws)
    for s in range(0, len(asked), ROWS_PER_PART):
        part = asked[s:s + ROWS_PER_PART]
        m = Matches(matches.index[s:s + ROWS_PER_PART], matches.score[s:s + ROWS_PER_PART])
        t = triangulate(_take(pool, part), pool, m, MAX_PX, MIN_ANGLE_DEG, MIN_VIEWS)
        out.points[part], out.valid[part], out.views[part] = t.points, t.valid, t.views
    return out
