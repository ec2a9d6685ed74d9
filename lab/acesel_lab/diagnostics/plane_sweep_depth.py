"""Depth from the mapping poses: the product's plane sweep (`core/pose_depth.py`) against
triangulated labels (`core/triangulation.py`), on the same frames and cells.

    python -m acesel_lab.diagnostics.plane_sweep_depth [--families room_plain,lighting_occluders,facade,large]
        [--real fox,fern] [--n-train 50] [--height 240] [--real-height 360] [--seed 0]
        [--set neighbours=8 --set agree=3 ...] [--out runs/plane_sweep/summary.csv]

Frames. A generated family (`build_family(name, seed, n_train, 1, height)`, its mapping poses
rendered at --height; the rendered depth is used only for scoring) or a real RGB-only capture
(`/work/shared/real/NAME` through the product's reader registry, every frame, prepared at
--real-height). Every stride-8 cell of every frame is a candidate for both methods.

Sweep: `recover_depth` with the default `PoseDepthConfig`, fields changed by --set.
Baseline: `triangulate_rows` as `core/memory_build.py` calls it, all cells as rows (keys
`memory_keys` onto 32 dimensions, the `budget` preset's memory_dims), every row asked: a denser
pool than a map's 50 000-row memory drawn from an augmented buffer.

Scores. coverage: share of all cells labelled; on the families also the share of cells with
true depth labelled, the share of labels on cells without a surface (sky), and the 3-D error of
the labelled cells with true depth (median and 90th percentile in cm, share within 5 / 10 cm,
median relative depth error). Everywhere: "indep. consistency", the share of (cell, frame)
pairs, over frames that are neither the cell's neighbours nor have its frame among theirs,
where the cell's point lands on a labelled cell of that frame whose own label agrees in depth
within the sweep's rel_tol, and the 5 / 50 / 95 % quantiles of the labelled depths (scene
units). On the families a "true depth" row scores the rendered depth the same way: the ceiling
of the consistency score (occlusions and the nearest-cell lookup keep it below 100 %).
"""
from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch

from acesel_ros.cli.common import run_main
from acesel_ros.core.buffer import encode
from acesel_ros.core.config import PoseDepthConfig
from acesel_ros.core.encoder import STRIDE, feature_centres, load_encoder
from acesel_ros.core.errors import InputError
from acesel_ros.core.frames import Frame
from acesel_ros.core.pose_depth import agreement, cell_rays, neighbour_sets, recover_depth
from acesel_ros.core.prepared import PreparedFrame, backproject, prepare
from acesel_ros.core.scene_memory import KEY_SCALE, memory_keys
from acesel_ros.core.triangulation import triangulate_rows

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

    return Scene(name, [prepare(f, height, use_depth=False) for f in read_frames(root / name)], False)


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


def independent(depth: np.ndarray, valid: np.ndarray, geo: dict, others: list[np.ndarray], rel: float):
    """(agree, checked) per cell over the independent frames: `agreement` with the labels, and
    with every label set equal to itself (how many of them the point lands on a labelled cell of)."""
    args = (geo["Ks"], geo["c2ws"], geo["rays"], geo["grids"], others)
    agree = np.stack(agreement(list(depth), list(valid), *args, rel))
    # `checked`: agreement with a huge tolerance counts every landing on a labelled cell
    checked = np.stack(agreement(list(depth), list(valid), *args, 1e9))
    return agree, checked


def run_scene(scene: Scene, encoder, cfg: PoseDepthConfig, rng: np.random.Generator) -> list[dict]:
    frames = scene.frames
    if len({f.grey.shape for f in frames}) != 1:
        raise InputError(f"{scene.name}: frames of several sizes")
    H, W = frames[0].grey.shape
    Ks = np.stack([f.K for f in frames]).astype(np.float64)
    c2ws = np.stack([f.c2w for f in frames]).astype(np.float64)
    raw = [encode(encoder, f.grey, "cpu").float() for f in frames]
    C, h, w = raw[0].shape
    M = h * w
    pix = feature_centres(h, w).reshape(-1, 2).double().numpy()
    rays = [cell_rays(K, T, pix) for K, T in zip(Ks, c2ws)]
    geo = {"Ks": Ks, "c2ws": c2ws, "rays": rays, "grids": [(h, w)] * len(frames)}
    nb = [set(n.tolist()) for n in neighbour_sets(c2ws, cfg.neighbours)]
    others = [np.array([m for m in range(len(frames)) if m != r and m not in nb[r] and r not in nb[m]], np.int64)
              for r in range(len(frames))]
    gt_depth = gt_pts = None
    if scene.has_gt:
        gt_depth, gt_pts = np.zeros((len(frames), M)), np.zeros((len(frames), M, 3))
        for i, fr in enumerate(frames):
            p, ok = backproject(pix, fr.depth, fr.K, fr.c2w)
            xi = np.clip(np.round(pix[:, 0]).astype(int), 0, W - 1)
            yi = np.clip(np.round(pix[:, 1]).astype(int), 0, H - 1)
            gt_depth[i], gt_pts[i] = np.where(ok, fr.depth[yi, xi], 0.0), p
    info = {"scene": scene.name, "frames": len(frames), "cells": M * len(frames), "image": f"{W}x{H}"}
    rows = []

    def add(method, setting, seconds, depth, valid, pts):
        ag, ck = independent(depth, valid, geo, others, cfg.rel_tol)
        row = {**info, "method": method, "setting": setting, "seconds": round(seconds, 1),
               **score_labels(depth, valid, gt_depth, gt_pts, pts, ag, ck)}
        rows.append(row)
        print(json.dumps({k: (round(v, 4) if isinstance(v, float) else v) for k, v in row.items()}), flush=True)

    if scene.has_gt:
        add("true depth", "rendered (the ceiling)", 0.0, gt_depth, gt_depth > 0, gt_pts)
    t0 = time.perf_counter()
    feats_rows = torch.cat([x.reshape(C, M).T for x in raw]).half()
    _, keys = memory_keys(feats_rows, TRI_DIMS, rng)
    tri = triangulate_rows(keys.float() / KEY_SCALE, torch.arange(len(frames)).repeat_interleave(M),
                           torch.from_numpy(pix).float().repeat(len(frames), 1),
                           torch.ones(len(keys), dtype=torch.bool), Ks, c2ws)
    t_tri = time.perf_counter() - t0
    tri_pts = tri.points.double().numpy().reshape(len(frames), M, 3)
    tri_depth = np.stack([((tri_pts[i] - c2ws[i, :3, 3]) @ c2ws[i, :3, :3])[:, 2] for i in range(len(frames))])
    tri_valid = tri.valid.numpy().reshape(len(frames), M) & (tri_depth > 0)
    add("triangulation", "product (16 matches, 8 px, 2 deg, 3 views)", t_tri, tri_depth, tri_valid, tri_pts)
    bare = [PreparedFrame(f.name, f.grey, f.K, f.c2w, None) for f in frames]
    rec = recover_depth(bare, encoder, "cpu", cfg, rng, progress=False)
    ys, xs = np.arange(h) * STRIDE + (STRIDE - 1) // 2, np.arange(w) * STRIDE + (STRIDE - 1) // 2
    depth = np.stack([(d[np.ix_(ys, xs)].reshape(-1) if d is not None else np.zeros(M)) for d in rec.depths])
    valid = depth > 0
    pts = np.stack([c2ws[i, :3, 3] + rays[i] * depth[i][:, None] for i in range(len(frames))])
    setting = ", ".join(f"{k}={v}" for k, v in vars(cfg).items() if k != "enabled")
    add("plane sweep", setting, rec.seconds, depth, valid, pts)
    both = valid & tri_valid
    if both.any():
        relz = np.abs(depth[both] - tri_depth[both]) / tri_depth[both]
        print(f"  sweep vs triangulation: {both.mean():.3f} of cells labelled by both, "
              f"{(relz < cfg.rel_tol).mean():.3f} of them agree within {cfg.rel_tol:g}", flush=True)
    return rows


def _main(argv) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--families", default="room_plain,lighting_occluders,facade,large")
    p.add_argument("--real", default="", help="real captures under --real-root, e.g. fox,fern")
    p.add_argument("--real-root", default="/work/shared/real")
    p.add_argument("--n-train", type=int, default=50)
    p.add_argument("--height", type=int, default=240)
    p.add_argument("--real-height", type=int, default=360)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE", help="a PoseDepthConfig field")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--out", help="CSV of every row")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    over = {}
    for item in args.set:
        key, _, text = item.partition("=")
        if key not in PoseDepthConfig.__dataclass_fields__:
            raise InputError(f"--set {item!r}: not a PoseDepthConfig field")
        over[key] = json.loads(text)
    cfg = replace(PoseDepthConfig(enabled=True), **over)
    encoder, _ = load_encoder(None, torch.device("cpu"))
    rng = np.random.default_rng(args.seed)
    rows = []
    for name in [x for x in args.families.split(",") if x]:
        rows += run_scene(family_scene(name, args.seed, args.n_train, args.height), encoder, cfg, rng)
    for name in [x for x in args.real.split(",") if x]:
        rows += run_scene(real_scene(name, Path(args.real_root), args.real_height), encoder, cfg, rng)
    if args.out:
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        with out.open("w", newline="") as fh:
            wr = csv.DictWriter(fh, list(dict.fromkeys(k for r in rows for k in r)))
            wr.writeheader()
            wr.writerows(rows)
    return 0


def main(argv=None) -> int:
    return run_main("plane_sweep_depth", _main, argv)


if __name__ == "__main__":
    sys.exit(main())
