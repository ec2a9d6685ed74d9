"""How good are scene-memory labels triangulated from the mapping poses, against the head's?

    python -m acesel_lab.diagnostics.triangulated_labels --scene SCENE [--map MAP] \
        [--rows 50000 --dims 32 --k 16 --max-px 4,8 --min-angle 2 --min-views 3 --draw 0]

Draws the memory's rows from the scene's cached buffer (`head_recipes`, --base's buffer
settings; the draw's seed --draw), matches them among themselves across frames on their memory keys and
triangulates them (`core/triangulation.py`). Where the scene has depth, prints each setting's
share of labelled rows and their error against the depth point; with --map (a single-head
map), also the map's head's error on the same rows. With --map and --score, writes the map with
a memory labelled by triangulation where it holds and by the head elsewhere, beside MAP as
MAP_STEM_tri.acesel, and scores it against a memory of the triangulated rows alone and one
labelled by the head alone (all three with the same keys).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

from acesel_ros.cli.common import run_main
from acesel_ros.core import mapfile
from acesel_lab.presets import preset
from acesel_ros.core.encoder import load_encoder
from acesel_ros.core.mapcheck import check_map
from acesel_ros.core.maplayout import build_head
from acesel_ros.core.scene_memory import SceneMemory, build_memory
from acesel_ros.core.triangulation import MATCHES, MIN_ANGLE_DEG, MIN_VIEWS, frame_rays, match_rows, triangulate

from .head_recipes import scene_buffer
from .minutes_curve import score


def _errors(pred: torch.Tensor, gt: torch.Tensor) -> dict:
    e = (pred - gt).norm(dim=1).numpy()
    if len(e) == 0:
        return {"rows": 0}
    return {"rows": len(e), "median_cm": round(100 * float(np.median(e)), 1),
            "in5cm": round(float((e < 0.05).mean()), 3), "in20cm": round(float((e < 0.2).mean()), 3),
            "p90_cm": round(100 * float(np.quantile(e, 0.9)), 1)}


def _main(argv) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scene", required=True)
    p.add_argument("--map")
    p.add_argument("--score", action="store_true")
    p.add_argument("--metric", action="store_true")
    p.add_argument("--rows", type=int, default=50_000)
    p.add_argument("--dims", type=int, default=32)
    p.add_argument("--k", type=int, default=MATCHES)
    p.add_argument("--max-px", default="4,8")
    p.add_argument("--min-angle", type=float, default=MIN_ANGLE_DEG)
    p.add_argument("--min-views", type=int, default=MIN_VIEWS)
    p.add_argument("--draw", type=int, default=0, help="seed of the memory's draw of rows")
    p.add_argument("--cache", default="runs/head_cache")
    p.add_argument("--base", default="cpu_wide")
    args = p.parse_args(argv)
    torch.set_num_threads(2)
    scene = Path(args.scene)
    cfg = preset(args.base, memory_rows=args.rows, memory_dims=args.dims)
    encoder, _ = load_encoder(None, torch.device("cpu"))
    buf, frames, _ = scene_buffer(scene, Path(args.cache), cfg, encoder, torch.device("cpu"))
    rng = np.random.default_rng(args.draw)
    rows = torch.from_numpy(np.sort(rng.choice(len(buf), min(args.rows, len(buf)), replace=False)))
    feats, frame, pix = buf.feats[rows], buf.frame[rows], buf.pix[rows]
    gt, has_gt = buf.gt[rows].float(), buf.gt_valid[rows]
    mem = build_memory(feats, torch.zeros(len(rows), 3), args.dims, rng)
    keys = mem.keys.float() / 127.0
    t = time.perf_counter()
    matches = match_rows(keys, frame, keys, frame, args.k)
    print(f"matched {len(rows)} rows x {args.k} in {time.perf_counter() - t:.1f} s", flush=True)
    Ks = np.stack([f.K for f in frames])
    c2ws = np.stack([f.c2w for f in frames])
    rays = frame_rays(pix.numpy(), frame.numpy(), Ks, c2ws)
    head_pred = None
    if args.map:
        checked = check_map(Path(args.map))
        head = build_head(checked.tensors, checked.info.head, 0)
        with torch.no_grad():
            head_pred = torch.cat([head(feats[s:s + 65536].float()) for s in range(0, len(feats), 65536)])
        if has_gt.any():
            print(f"head labels: {_errors(head_pred[has_gt], gt[has_gt])}", flush=True)
    best = None
    for max_px in [float(x) for x in args.max_px.split(",")]:
        t = time.perf_counter()
        tri = triangulate(rays, rays, matches, max_px, args.min_angle, args.min_views)
        dt = time.perf_counter() - t
        line = {"max_px": max_px, "labelled": round(float(tri.valid.float().mean()), 3), "s": round(dt, 1)}
        m = tri.valid & has_gt
        if has_gt.any():
            line["triangulated"] = _errors(tri.points[m], gt[m])
            if head_pred is not None:
                line["head_on_same"] = _errors(head_pred[m], gt[m])
        print(line, flush=True)
        best = tri if best is None else best
    if args.map and args.score:
        coords = torch.where(best.valid[:, None], best.points, head_pred)
        keyed = mem
        mem = SceneMemory(keyed.mean, keyed.proj, keyed.keys, coords.float().contiguous())
        out = Path(args.map).with_name(Path(args.map).stem + "_tri.acesel")
        meta = {**checked.metadata, "memory_rows": mem.rows, "memory_dims": mem.dims}
        tensors = {k: v for k, v in checked.tensors.items() if not k.startswith("memory.")}
        mapfile.save_map(out, {**tensors, **mem.tensors()}, meta)
        ref = SceneMemory(keyed.mean, keyed.proj, keyed.keys, head_pred.float().contiguous())
        out_h = Path(args.map).with_name(Path(args.map).stem + "_headmem.acesel")
        mapfile.save_map(out_h, {**tensors, **ref.tensors()}, meta)
        keep = best.valid
        only = SceneMemory(keyed.mean, keyed.proj, keyed.keys[keep], best.points[keep].float().contiguous())
        out_t = Path(args.map).with_name(Path(args.map).stem + "_trionly.acesel")
        mapfile.save_map(out_t, {**tensors, **only.tensors()},
                         {**meta, "memory_rows": only.rows, "memory_dims": only.dims})
        for name, path in (("triangulated + head", out), ("triangulated rows only", out_t), ("head only", out_h)):
            print(f"{name}: {score(scene, args.metric, path, 'cpu')}", flush=True)
    return 0


def main(argv=None) -> int:
    return run_main("triangulated_labels", _main, argv)


if __name__ == "__main__":
    sys.exit(main())
