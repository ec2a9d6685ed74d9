"""Depth from the mapping poses by a plane sweep on the encoder's features, against today's
triangulated labels (`core/triangulation.py`), on the same frames and cells.

    python -m acesel_lab.diagnostics.plane_sweep_depth [--families room_plain,lighting_occluders,facade,large]
        [--real fox,fern] [--n-train 50] [--height 240] [--real-height 360] [--neighbours 5]
        [--depths 64] [--max-disp 0.75] [--agg mean,best2] [--min-sim 0.5,0.7] [--ratio 1.0,0.9]
        [--rel 0.05] [--min-agree 2] [--seed 0] [--out runs/plane_sweep/summary.csv]

Frames. A generated family (`build_family(name, seed, n_train, 1, height)`, its mapping poses
rendered at --height; the rendered depth is used only for scoring) or a real RGB-only capture
(`/work/shared/real/NAME` through the product's reader registry, every frame, prepared at
--real-height, the `cpu` presets' image_height). Frames are prepared as the trainer prepares
them (`core/prepared.py`) and encoded whole, without augmentation (`core/buffer.encode`); every
stride-8 cell of every frame is a candidate, so both methods answer for the same cells.

Plane sweep. Each frame is a reference; its neighbours are the --neighbours nearest other
frames by camera centre whose optical axis is within 60 degrees of its own. Features are
L2-normalised. D = --depths hypotheses uniform in inverse depth, rho_j = rho_max (j + 1) / D:
rho_max = 1 / near with near = f b / (max_disp W), b the scene's median reference-neighbour
baseline, f and W the focal length and width in pixels (so the nearest plane moves max_disp of
the image width across the median baseline, in any scene unit), and far = D near. Each
neighbour's feature map is sampled (grid_sample, bilinear, on the stride-8 grid) where the
reference cell's ray at each depth projects; the per-cell cosine similarity is aggregated over
the neighbours in view (mean, or mean of the best k: "bestK"; at least 2 in view), the arg-max
depth taken and refined by a parabola on the cost in inverse depth. A cell whose arg-max is the
first or last hypothesis (sky, at or beyond the range) is never kept.

Checks (per setting): the best aggregated similarity >= --min-sim; the peak ratio
(1 - best) / (1 - the best outside +-2 hypotheses) <= --ratio (1.0 = off); and multi-view
consistency: the cell's point, projected into its neighbours, lands on a cell whose own estimate
(passing the same checks) agrees in depth within --rel in at least --min-agree of them.

Baseline. `triangulate_rows` as `core/memory_build.py` calls it (the product's 16 matches,
8 px, 2 degrees, 3 views), all cells as rows (keys: `memory_keys` onto 32 dimensions, the
`budget` preset's memory_dims), every row asked. All cells of all frames is a denser pool than
a map's 50 000-row memory drawn from an augmented buffer.

Scores. coverage: share of all cells labelled; on the families also share of cells with true
depth labelled, share of labels on cells without a surface (sky), and the 3-D error of the
labelled cells with true depth (point against the depth point of the cell centre; median and
90th percentile in cm, share within 5 / 10 cm, median relative depth error). Everywhere:
"indep. consistency", the share of (cell, frame) pairs, over frames that are neither the cell's
neighbours nor have its frame among theirs, where the cell's point lands on a labelled cell of
that frame whose own label agrees in depth within --rel (the same rule for both methods; for the
triangulation, other frames' rows may have been matched with the cell's own, so it is less
independent there), and the 5 / 50 / 95 % quantiles of the labelled depths (scene units). On the
families a "true depth" row scores the rendered depth the same way: occlusions and the
nearest-cell lookup keep even exact depth below 100 % consistency, so it is the ceiling to read
the real captures' consistency against.
"""
from __future__ import annotations

import argparse
import csv
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from acesel_ros.cli.common import run_main
from acesel_ros.core.buffer import encode
from acesel_ros.core.encoder import STRIDE, feature_centres, load_encoder
from acesel_ros.core.errors import InputError
from acesel_ros.core.frames import Frame
from acesel_ros.core.prepared import PreparedFrame, backproject, prepare
from acesel_ros.core.scene_memory import KEY_SCALE, memory_keys
from acesel_ros.core.triangulation import triangulate_rows

MAX_AXIS_DEG = 60.0  # a neighbour's optical axis is within this angle of the reference's
PEAK_WINDOW = 2  # hypotheses either side of the arg-max left out of the runner-up
MIN_IN_VIEW = 2  # neighbours a hypothesis must project into to be scored
TRI_DIMS = 32  # the budget preset's memory_dims


@dataclass
class Scene:
    name: str
    frames: list[PreparedFrame]
    has_gt: bool


def family_scene(name: str, seed: int, n_train: int, height: int) -> Scene:
    from acesel_lab.scenes.families import build_family, render_view

    sd = build_family(name, seed, n_train, 1, height)
    frames = []
    for i, T in enumerate(sd.train):
        img, depth = render_view(sd.quads, T, sd.K, sd.height, sd.width)
        fr = Frame(name=f"map_{i:04d}", K=sd.K.copy(), pose=T, load_image=lambda im=img: im,
                   load_depth=lambda d=depth: d, source=f"{name}:map_{i:04d}")
        frames.append(prepare(fr, height, use_depth=True))
    return Scene(name, frames, True)


def real_scene(name: str, root: Path, height: int) -> Scene:
    from acesel_ros.data.registry import read_frames

    frames = [prepare(f, height, use_depth=False) for f in read_frames(root / name)]
    return Scene(name, frames, False)


def neighbour_sets(c2ws: np.ndarray, k: int) -> list[np.ndarray]:
    C, z = c2ws[:, :3, 3], c2ws[:, :3, 2]
    dist = np.linalg.norm(C[:, None] - C[None], axis=2)
    cos = z @ z.T
    out = []
    for i in range(len(C)):
        ok = (np.arange(len(C)) != i) & (cos[i] > np.cos(np.radians(MAX_AXIS_DEG))) & (dist[i] > 1e-9)
        cand = np.nonzero(ok)[0]
        out.append(cand[np.argsort(dist[i, cand], kind="stable")[:k]])
    return out


def cell_rays(K: np.ndarray, c2w: np.ndarray, pix: torch.Tensor) -> torch.Tensor:
    """World directions (M x 3, float64) of the cells' rays, scaled to unit camera z."""
    hom = torch.cat([pix, torch.ones(len(pix), 1, dtype=torch.float64)], 1)
    cam = hom @ torch.linalg.inv(torch.from_numpy(K)).T
    return cam @ torch.from_numpy(c2w[:3, :3]).T


@torch.no_grad()
def sweep_similarity(feat_r: torch.Tensor, feats_n: list[torch.Tensor], ray_w: torch.Tensor, c_r: np.ndarray,
                     Ks_n: list[np.ndarray], c2ws_n: list[np.ndarray], rhos: torch.Tensor,
                     chunk: int = 16) -> torch.Tensor:
    """N x D x M cosine similarity of the reference cells (C x h x w unit features) with each
    neighbour's features sampled where the cell's ray at inverse depth rho_j projects (nan where
    it leaves the neighbour's grid or lies behind it)."""
    C, h, w = feat_r.shape
    M, D = h * w, len(rhos)
    fr = feat_r.reshape(C, M)
    out = torch.full((len(feats_n), D, M), float("nan"))
    for n, (fn, K, T) in enumerate(zip(feats_n, Ks_n, c2ws_n)):
        R = torch.from_numpy(T[:3, :3])
        A = ray_w @ R  # R^T ray, M x 3
        b = torch.from_numpy(c_r - T[:3, 3]) @ R  # R^T (c_r - c_n)
        Kt = torch.from_numpy(K)
        _, hn, wn = fn.shape
        for s in range(0, D, chunk):
            rho = rhos[s:s + chunk].double()
            cam = A[None] + rho[:, None, None] * b  # (rho X - rho c_n) in the neighbour's axes
            z = cam[..., 2]
            p = cam @ Kt.T
            zc = z.clamp(min=1e-12)
            x = (p[..., 0] / zc - (STRIDE - 1) / 2) / STRIDE
            y = (p[..., 1] / zc - (STRIDE - 1) / 2) / STRIDE
            ok = (z > 1e-12) & (x >= 0) & (x <= wn - 1) & (y >= 0) & (y <= hn - 1)
            grid = torch.stack([2 * x / max(wn - 1, 1) - 1, 2 * y / max(hn - 1, 1) - 1], -1).float()
            grid = torch.where(ok[..., None], grid, torch.full_like(grid, -2.0))
            smp = F.grid_sample(fn[None], grid[None], mode="bilinear", align_corners=True)[0]  # C x d x M
            sim = (smp * fr[:, None, :]).sum(0) / smp.norm(dim=0).clamp(min=1e-6)
            out[n, s:s + len(rho)] = torch.where(ok, sim, torch.full_like(sim, float("nan")))
    return out


def aggregate(sims: torch.Tensor, agg: str) -> torch.Tensor:
    """D x M cost from N x D x M similarities: mean over the neighbours in view, or mean of the
    best k ("bestK"); -inf where fewer than MIN_IN_VIEW (or k) are in view."""
    inview = ~torch.isnan(sims)
    cnt = inview.sum(0)
    if agg == "mean":
        cost = torch.nan_to_num(sims, nan=0.0).sum(0) / cnt.clamp(min=1)
        need = MIN_IN_VIEW
    elif agg.startswith("best"):
        k = int(agg[4:])
        top = torch.nan_to_num(sims, nan=-3.0).sort(0, descending=True).values[:k]
        cost = top.mean(0)
        need = max(k, MIN_IN_VIEW)
    else:
        raise InputError(f"--agg: {agg!r} is neither mean nor bestK")
    return torch.where(cnt >= need, cost, torch.full_like(cost, float("-inf")))


def pick_depth(cost: torch.Tensor, rho_max: float):
    """Per cell from a D x M cost: (depth, best, peak ratio, usable)."""
    D, M = cost.shape
    best, j = cost.max(0)
    ar = torch.arange(M)
    usable = torch.isfinite(best) & (j > 0) & (j < D - 1)
    c0 = best
    cm = cost[(j - 1).clamp(min=0), ar]
    cp = cost[(j + 1).clamp(max=D - 1), ar]
    den = cm - 2 * c0 + cp
    delta = torch.where(torch.isfinite(den) & (den < -1e-9), 0.5 * (cm - cp) / den, torch.zeros_like(den))
    delta = torch.nan_to_num(delta.clamp(-0.5, 0.5), nan=0.0)
    rho = rho_max * (j.double() + 1 + delta.double()) / D
    idx = torch.arange(D)[:, None]
    outside = (idx - j[None]).abs() > PEAK_WINDOW
    second = torch.where(outside, cost, torch.full_like(cost, float("-inf"))).max(0).values
    ratio = (1 - best) / (1 - second).clamp(min=1e-6)
    ratio = torch.where(torch.isfinite(second), ratio, torch.zeros_like(ratio))
    return (1.0 / rho).numpy(), best.numpy(), torch.nan_to_num(ratio, nan=9.0).numpy(), usable.numpy()


def cross_check(depth: np.ndarray, valid: np.ndarray, Ks: np.ndarray, c2ws: np.ndarray, rays: list[np.ndarray],
                hw: tuple[int, int], sets: list[np.ndarray], rel: float):
    """For every cell (F x M z-depths, `valid`), over the frames in sets[r]: in how many its
    point lands on a valid cell (`checked`), and in how many of those that cell's own depth
    agrees with the point's depth there within `rel` (`agree`)."""
    h, w = hw
    Fn, M = depth.shape
    agree = np.zeros((Fn, M), np.int32)
    checked = np.zeros((Fn, M), np.int32)
    for r in range(Fn):
        if not valid[r].any() or len(sets[r]) == 0:
            continue
        X = c2ws[r, :3, 3] + rays[r] * depth[r][:, None]
        for m in sets[r]:
            cam = (X - c2ws[m, :3, 3]) @ c2ws[m, :3, :3]
            z = cam[:, 2]
            with np.errstate(divide="ignore", invalid="ignore"):
                p = cam @ Ks[m].T
                u, v = p[:, 0] / z, p[:, 1] / z
                jx = np.round((u - (STRIDE - 1) / 2) / STRIDE)
                iy = np.round((v - (STRIDE - 1) / 2) / STRIDE)
                ok = valid[r] & (z > 0) & (jx >= 0) & (jx < w) & (iy >= 0) & (iy < h)
                idx = np.where(ok, iy * w + jx, 0).astype(np.int64)
            ok &= valid[m][idx]
            dm = depth[m][idx]
            checked[r] += ok
            agree[r] += ok & (np.abs(z - dm) < rel * dm)
    return agree, checked


def _q(x: np.ndarray, q: float) -> float:
    return float(np.quantile(x, q)) if len(x) else float("nan")


def score_labels(depth: np.ndarray, valid: np.ndarray, gt_depth: np.ndarray | None, gt_pts: np.ndarray | None,
                 pts: np.ndarray, indep_agree: np.ndarray, indep_checked: np.ndarray) -> dict:
    """One row of the table: coverage, error against the truth (where known), consistency."""
    row = {"coverage": float(valid.mean())}
    if gt_depth is not None:
        has = gt_depth > 0
        row["cov_gt"] = float(valid[has].mean())
        row["sky_share"] = float((valid & ~has).sum() / max(1, valid.sum()))
        m = valid & has
        e = np.linalg.norm(pts[m] - gt_pts[m], axis=1)
        relz = np.abs(depth[m] - gt_depth[m]) / gt_depth[m]
        row.update(median_cm=100 * _q(e, 0.5), p90_cm=100 * _q(e, 0.9),
                   in5cm=float((e < 0.05).mean()) if len(e) else float("nan"),
                   in10cm=float((e < 0.10).mean()) if len(e) else float("nan"),
                   rel_median=_q(relz, 0.5))
    ck = indep_checked[valid].sum()
    row["indep_consistency"] = float(indep_agree[valid].sum() / ck) if ck else float("nan")
    row["indep_pairs"] = int(ck)
    d = depth[valid]
    row.update(depth_p5=_q(d, 0.05), depth_p50=_q(d, 0.5), depth_p95=_q(d, 0.95))
    return row


def _parse_list(s: str, typ=float) -> list:
    return [typ(x) for x in s.split(",") if x.strip()]


def run_scene(scene: Scene, encoder, args, rng: np.random.Generator) -> list[dict]:
    from tqdm import tqdm

    frames = scene.frames
    sizes = {f.grey.shape for f in frames}
    if len(sizes) != 1:
        raise InputError(f"{scene.name}: frames of several sizes {sorted(sizes)}")
    H, W = frames[0].grey.shape
    Ks = np.stack([f.K for f in frames]).astype(np.float64)
    c2ws = np.stack([f.c2w for f in frames]).astype(np.float64)
    t0 = time.perf_counter()
    raw = [encode(encoder, f.grey, "cpu").float() for f in tqdm(frames, desc=f"{scene.name} encode", leave=False)]
    t_enc = time.perf_counter() - t0
    C, h, w = raw[0].shape
    M = h * w
    unit = [F.normalize(x, dim=0) for x in raw]
    pix = feature_centres(h, w).reshape(-1, 2).double()
    rays = [cell_rays(K, T, pix) for K, T in zip(Ks, c2ws)]
    rays_np = [r.numpy() for r in rays]
    nbrs = neighbour_sets(c2ws, args.neighbours)
    base = np.median(np.concatenate([np.linalg.norm(c2ws[n, :3, 3] - c2ws[i, :3, 3], axis=1)
                                     for i, n in enumerate(nbrs) if len(n)]))
    f_px = float(np.median(Ks[:, 0, 0]))
    near = f_px * base / (args.max_disp * W)
    D = args.depths
    rho_max = 1.0 / near
    rhos = torch.tensor(rho_max * (np.arange(D) + 1) / D)
    # independent frames: neither a neighbour of the reference nor having it as a neighbour
    nb_sets = [set(n.tolist()) for n in nbrs]
    others = [np.array([m for m in range(len(frames)) if m != r and m not in nb_sets[r] and r not in nb_sets[m]],
                       np.int64) for r in range(len(frames))]

    gt_depth = gt_pts = None
    if scene.has_gt:
        gt_depth = np.zeros((len(frames), M))
        gt_pts = np.zeros((len(frames), M, 3))
        pnp = pix.numpy()
        for i, fr in enumerate(frames):
            p, ok = backproject(pnp, fr.depth, fr.K, fr.c2w)
            xi = np.clip(np.round(pnp[:, 0]).astype(int), 0, W - 1)
            yi = np.clip(np.round(pnp[:, 1]).astype(int), 0, H - 1)
            gt_depth[i] = np.where(ok, fr.depth[yi, xi], 0.0)
            gt_pts[i] = p
    info = {"scene": scene.name, "frames": len(frames), "cells": M * len(frames), "image": f"{W}x{H}",
            "near": round(near, 3), "far": round(near * D, 2), "baseline": round(float(base), 3)}
    print(f"{scene.name}: {len(frames)} frames {W}x{H}, {h}x{w} cells, median baseline {base:.3f}, "
          f"sweep {near:.3f} .. {near * D:.2f} in {D} inverse-depth steps; encode {t_enc:.1f} s", flush=True)

    rows = []
    if scene.has_gt:  # the ceiling of the consistency score: the true depth, occlusions and all
        has = gt_depth > 0
        ag, ck = cross_check(gt_depth, has, Ks, c2ws, rays_np, (h, w), others, args.rel)
        row = {**info, "method": "true depth", "setting": "rendered (the ceiling)", "seconds": 0.0,
               **score_labels(gt_depth, has, gt_depth, gt_pts, gt_pts, ag, ck)}
        rows.append(row)
        print(_line(row), flush=True)
    # --- baseline: today's triangulation, every cell a row
    t0 = time.perf_counter()
    feats_rows = torch.cat([x.reshape(C, M).T for x in raw]).half()
    frame_idx = torch.arange(len(frames)).repeat_interleave(M)
    pix_rows = pix.float().repeat(len(frames), 1)
    _, keys = memory_keys(feats_rows, TRI_DIMS, rng)
    tri = triangulate_rows(keys.float() / KEY_SCALE, frame_idx, pix_rows, torch.ones(len(keys), dtype=torch.bool),
                           Ks, c2ws)
    t_tri = time.perf_counter() - t0
    tri_valid = tri.valid.numpy().reshape(len(frames), M)
    tri_pts = tri.points.double().numpy().reshape(len(frames), M, 3)
    tri_depth = np.zeros((len(frames), M))
    for i in range(len(frames)):
        tri_depth[i] = ((tri_pts[i] - c2ws[i, :3, 3]) @ c2ws[i, :3, :3])[:, 2]
    tri_valid &= tri_depth > 0
    ag, ck = cross_check(tri_depth, tri_valid, Ks, c2ws, rays_np, (h, w), others, args.rel)
    row = {**info, "method": "triangulation", "setting": "product (16 matches, 8 px, 2 deg, 3 views)",
           "seconds": round(t_tri, 1), **score_labels(tri_depth, tri_valid, gt_depth, gt_pts, tri_pts, ag, ck)}
    rows.append(row)
    print(_line(row), flush=True)

    # --- plane sweep: one cost volume per aggregation, every setting filters it
    aggs = [a.strip() for a in args.agg.split(",") if a.strip()]
    t0 = time.perf_counter()
    sims_all = []
    for r in tqdm(range(len(frames)), desc=f"{scene.name} sweep", leave=False):
        n = nbrs[r]
        sims_all.append(sweep_similarity(unit[r], [unit[m] for m in n], rays[r], c2ws[r, :3, 3],
                                         [Ks[m] for m in n], [c2ws[m] for m in n], rhos)
                        if len(n) else torch.full((0, D, M), float("nan")))
    t_sweep = time.perf_counter() - t0
    for agg in aggs:
        est = [pick_depth(aggregate(s, agg) if len(s) else torch.full((D, M), float("-inf")), rho_max)
               for s in sims_all]
        depth = np.stack([e[0] for e in est])
        best = np.stack([e[1] for e in est])
        ratio = np.stack([e[2] for e in est])
        usable = np.stack([e[3] for e in est])
        pts = np.stack([c2ws[i, :3, 3] + rays_np[i] * depth[i][:, None] for i in range(len(frames))])
        fin = best[usable]
        print(f"  {agg}: best similarity of usable cells p10/50/90 {_q(fin, .1):.2f}/{_q(fin, .5):.2f}/"
              f"{_q(fin, .9):.2f}; peak ratio p10/50/90 {_q(ratio[usable], .1):.2f}/{_q(ratio[usable], .5):.2f}/"
              f"{_q(ratio[usable], .9):.2f}", flush=True)
        settings = [("arg-max, no checks", None, None)]
        settings += [(f"sim>={s:g}, ratio<={q:g}, agree>={args.min_agree}", s, q)
                     for s in _parse_list(args.min_sim) for q in _parse_list(args.ratio)]
        for name, s, q in settings:
            t1 = time.perf_counter()
            if s is None:
                keep = usable.copy()
            else:
                passed = usable & (best >= s) & (ratio <= q)
                agree, _ = cross_check(depth, passed, Ks, c2ws, rays_np, (h, w), nbrs, args.rel)
                keep = passed & (agree >= args.min_agree)
            ag, ck = cross_check(depth, keep, Ks, c2ws, rays_np, (h, w), others, args.rel)
            row = {**info, "method": f"plane sweep ({agg})", "setting": name,
                   "seconds": round(t_sweep + (time.perf_counter() - t1), 1),
                   **score_labels(depth, keep, gt_depth, gt_pts, pts, ag, ck)}
            rows.append(row)
            print(_line(row), flush=True)
        # agreement between the two methods where both label
        both = keep & tri_valid
        if both.any():
            relz = np.abs(depth[both] - tri_depth[both]) / tri_depth[both]
            print(f"  {agg} last setting vs triangulation: {both.mean():.3f} of cells labelled by both, "
                  f"{(relz < args.rel).mean():.3f} of them agree within {args.rel:g}", flush=True)
    return rows


COLS = [("coverage", "cov", 3), ("cov_gt", "cov_gt", 3), ("sky_share", "sky", 3), ("median_cm", "med cm", 1),
        ("p90_cm", "p90 cm", 1), ("in5cm", "<5cm", 3), ("in10cm", "<10cm", 3), ("rel_median", "rel med", 3),
        ("indep_consistency", "indep cons", 3), ("indep_pairs", "pairs", 0), ("depth_p5", "d p5", 2),
        ("depth_p50", "d p50", 2), ("depth_p95", "d p95", 2), ("seconds", "s", 1)]


def _fmt(v, nd) -> str:
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "-"
    return f"{v:.{nd}f}" if nd else str(int(v))


def _line(row: dict) -> str:
    return (f"  {row['method']:<22} {row['setting']:<44} "
            + " ".join(f"{lab}={_fmt(row.get(k), nd)}" for k, lab, nd in COLS if k in row))


def summary_table(rows: list[dict]) -> str:
    out = []
    for scene in dict.fromkeys(r["scene"] for r in rows):
        rs = [r for r in rows if r["scene"] == scene]
        cols = [c for c in COLS if any(c[0] in r for r in rs)]
        r0 = rs[0]
        out.append(f"\n{scene}: {r0['frames']} frames {r0['image']}, {r0['cells']} cells, sweep {r0['near']} .. "
                   f"{r0['far']} (median baseline {r0['baseline']})\n")
        out.append("| method | setting | " + " | ".join(c[1] for c in cols) + " |")
        out.append("| --- | --- | " + " | ".join("---" for _ in cols) + " |")
        for r in rs:
            out.append(f"| {r['method']} | {r['setting']} | " + " | ".join(_fmt(r.get(k), nd) for k, _, nd in cols)
                       + " |")
    return "\n".join(out)


def _main(argv) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--families", default="room_plain,lighting_occluders,facade,large")
    p.add_argument("--real", default="", help="real captures under --real-root, e.g. fox,fern")
    p.add_argument("--real-root", default="/work/shared/real")
    p.add_argument("--n-train", type=int, default=50)
    p.add_argument("--height", type=int, default=240)
    p.add_argument("--real-height", type=int, default=360)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--neighbours", type=int, default=5)
    p.add_argument("--depths", type=int, default=64)
    p.add_argument("--max-disp", type=float, default=0.75,
                   help="the nearest plane's disparity across the median baseline, share of the width")
    p.add_argument("--agg", default="mean,best2")
    p.add_argument("--min-sim", default="0.5,0.7")
    p.add_argument("--ratio", default="1.0,0.9")
    p.add_argument("--rel", type=float, default=0.05)
    p.add_argument("--min-agree", type=int, default=2)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--out", help="CSV of every row")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    encoder, _ = load_encoder(None, torch.device("cpu"))
    rng = np.random.default_rng(args.seed)
    rows = []
    for name in [x for x in args.families.split(",") if x]:
        t = time.perf_counter()
        scene = family_scene(name, args.seed, args.n_train, args.height)
        print(f"{name}: rendered {len(scene.frames)} frames in {time.perf_counter() - t:.1f} s", flush=True)
        rows += run_scene(scene, encoder, args, rng)
    for name in [x for x in args.real.split(",") if x]:
        rows += run_scene(real_scene(name, Path(args.real_root), args.real_height), encoder, args, rng)
    print(summary_table(rows))
    if args.out:
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        keys = list(dict.fromkeys(k for r in rows for k in r))
        with out.open("w", newline="") as fh:
            wr = csv.DictWriter(fh, keys)
            wr.writeheader()
            wr.writerows(rows)
    return 0


def main(argv=None) -> int:
    return run_main("plane_sweep_depth", _main, argv)


if __name__ == "__main__":
    sys.exit(main())
