"""Benchmark the PnP solver backends on synthetic dense correspondence sets.

A camera (640x480, f=525, like 7-Scenes) sees an 80x60 grid of pixels (4800 rows, one per 8x8
cell as ACE predicts them at 1/8 resolution) at depths 0.5-4 m; the 2-D points get Gaussian
noise; a fraction of rows get a wrong 3-D point drawn uniformly from the scene's bounding box
(scene-coordinate outliers). Prints per setting: success rate (ok, rot < 5 deg and trans < 5 cm),
median rotation / translation error of the ok solves, inliers found / true (true = rows with a
correct 3-D point), median CPU ms (process time: robust to other load on the machine) and median
wall ms per solve. All backends run on the same problems, interleaved.

    python -m acesel_lab.diagnostics.bench_solver [--trials 40] [--set max_points=1024 --set ...]
"""
from __future__ import annotations

import argparse
import dataclasses
import sys
import time

import numpy as np

from acesel_ros.cli.common import run_main
from acesel_ros.core.geometry import pose_error
from acesel_ros.core.solver import SolverConfig, solve_pose

K = np.array([[525.0, 0, 319.5], [0, 525.0, 239.5], [0, 0, 1]])


def random_rotation(rng) -> np.ndarray:
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def make_problem(rng, outlier_ratio: float, noise_px: float, w: int = 80, h: int = 60):
    """(pts2d, pts3d, true camera-to-world pose, true inlier mask)."""
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = random_rotation(rng), rng.uniform(-3, 3, 3)
    u, v = np.meshgrid(np.arange(w) * 8 + 3.5, np.arange(h) * 8 + 3.5)
    uv = np.stack([u.ravel(), v.ravel()], 1)
    z = rng.uniform(0.5, 4.0, len(uv))
    cam = np.concatenate([(uv - K[:2, 2]) / K[[0, 1], [0, 1]] * z[:, None], z[:, None]], 1)
    world = cam @ T[:3, :3].T + T[:3, 3]
    bad = rng.random(len(uv)) < outlier_ratio
    lo, hi = world.min(0), world.max(0)
    world[bad] = rng.uniform(lo, hi, (int(bad.sum()), 3))
    return uv + rng.normal(0, noise_px, uv.shape), world, T, ~bad


def run(cfgs: dict, outlier_ratio: float, noise_px: float, trials: int, seed: int = 1) -> dict:
    """Every backend on the same problems, interleaved, so machine load hits all alike."""
    rng = np.random.default_rng(seed)
    stats = {b: dict(rot=[], tra=[], cpu=[], wall=[], found=0, true=0, good=0) for b in cfgs}
    for _ in range(trials):
        p2, p3, T, inl = make_problem(rng, outlier_ratio, noise_px)
        for b, cfg in cfgs.items():
            st = stats[b]
            c0, w0 = time.process_time(), time.perf_counter()
            res = solve_pose(p2, p3, K, cfg)
            st["cpu"].append((time.process_time() - c0) * 1e3)
            st["wall"].append((time.perf_counter() - w0) * 1e3)
            r, t = pose_error(res.pose, T) if res.ok else (180.0, 1e3)
            st["rot"].append(r)
            st["tra"].append(t)
            st["found"] += res.inliers
            st["true"] += int(inl.sum())
            st["good"] += r < 5 and t < 0.05
    out = {}
    for b, st in stats.items():
        ok_rot = [r for r in st["rot"] if r < 180]
        ok_tra = [t for t in st["tra"] if t < 1e3]
        out[b] = dict(success=st["good"] / trials,
                      rot_deg=float(np.median(ok_rot)) if ok_rot else float("nan"),
                      trans_cm=float(np.median(ok_tra)) * 100 if ok_tra else float("nan"),
                      inl_ratio=st["found"] / st["true"] if st["true"] else float("nan"),
                      cpu=float(np.median(st["cpu"])), wall=float(np.median(st["wall"])))
    return out


def _main(argv) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=40)
    ap.add_argument("--backends", default="poselib,opencv,opencv-ransac")
    ap.add_argument("--outliers", type=float, nargs="+", default=[0.5, 0.8, 0.9])
    ap.add_argument("--noise", type=float, nargs="+", default=[1.0, 2.0])
    ap.add_argument("--set", action="append", default=[],
                    help="SolverConfig field=value (repeatable)")
    args = ap.parse_args(argv)
    over = {}
    fields = {f.name: f.type for f in dataclasses.fields(SolverConfig)}
    for kv in args.set:
        k, v = kv.split("=", 1)
        if k not in fields:
            ap.error(f"--set {k}: not a SolverConfig field ({', '.join(fields)})")
        kind = type(getattr(SolverConfig(), k))
        over[k] = v.lower() in ("1", "true", "yes") if kind is bool else kind(v)
    print("| backend | outliers | noise px | success | rot err deg | trans err cm "
          "| inliers found/true | CPU ms | wall ms |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    cfgs = {b: dataclasses.replace(SolverConfig(backend=b), **over)
            for b in args.backends.split(",")}
    for cfg in cfgs.values():  # warm-up (imports, first-call allocations)
        solve_pose(*make_problem(np.random.default_rng(0), 0.5, 1.0)[:2], K, cfg)
    for ratio in args.outliers:
        for noise in args.noise:
            for b, r in run(cfgs, ratio, noise, args.trials).items():
                print(f"| {b} | {ratio:.0%} | {noise:g} | {r['success']:.0%} | {r['rot_deg']:.3f} "
                      f"| {r['trans_cm']:.2f} | {r['inl_ratio']:.3f} | {r['cpu']:.1f} "
                      f"| {r['wall']:.1f} |",
                      flush=True)
    return 0


def main(argv=None) -> int:
    return run_main("bench_solver", _main, argv)


if __name__ == "__main__":
    sys.exit(main())
