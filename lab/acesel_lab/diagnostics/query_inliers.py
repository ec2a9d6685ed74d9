"""Why do a map's queries fail: too few right coordinates, or the solver?

For each query of a family (under every query condition) it runs the map's head once and counts
the cells whose predicted scene coordinate reprojects within 10 px under the *true* pose (the
inliers an ideal solver could find). It then solves the pose with the default solver and with
other inlier thresholds (`--thresholds`), and prints, per condition and threshold, the share
within 10 cm / 5°, and how many poses land 10-50 cm off (near misses). It also prints the median
true-pose inlier count of the failed and the successful queries, and for the near misses the
inliers (at 10 px) of the estimated pose against the true one: equal counts mean the predictions
themselves are off, which no solver setting repairs.

    python -m acesel_lab.diagnostics.query_inliers MAP [--encoder WEIGHTS]
        [--family lighting_occluders] [--queries 150] [--thresholds 5,7,15]
"""
from __future__ import annotations

import argparse
import sys
from dataclasses import replace

import numpy as np

from acesel_ros.cli.common import run_main
from acesel_ros.core.frames import resize_to_height, to_grey
from acesel_ros.core.geometry import invert, pose_error
from acesel_ros.core.localizer import Localizer
from acesel_ros.core.solver import inlier_mask, solve_pose

from ..scenes.families import build_family, query_conditions, render_family


def inlier_count(c2w: np.ndarray, pix: np.ndarray, xyz: np.ndarray, K: np.ndarray,
                 threshold_px: float = 10.0) -> int:
    """Cells in front of the camera c2w whose coordinate reprojects within the threshold."""
    w2c = invert(c2w)
    return int(inlier_mask(w2c[:3, :3], w2c[:3, 3], pix, xyz, K, threshold_px).sum())


def _main(argv) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("map")
    p.add_argument("--encoder", default=None)
    p.add_argument("--family", default="lighting_occluders")
    p.add_argument("--scene-seed", type=int, default=7)
    p.add_argument("--height", type=int, default=480)
    p.add_argument("--queries", type=int, default=150)
    p.add_argument("--thresholds", default="5,7,15", help="inlier thresholds (px) besides the default")
    args = p.parse_args(argv)
    loc = Localizer(args.map, encoder_path=args.encoder, device="cpu")
    base = loc.solver
    solvers = {f"{base.threshold_px:g} px (default)": base}
    solvers.update({f"{float(t):g} px": replace(base, threshold_px=float(t))
                    for t in args.thresholds.split(",") if t and float(t) != base.threshold_px})
    scene = build_family(args.family, seed=args.scene_seed, n_test=args.queries, height=args.height)
    for name, s in query_conditions(scene):
        _, test = render_family(replace(s, train=s.train[:1]))
        true_inl, results = [], {k: [] for k in solvers}
        for f in test:
            grey, K = resize_to_height(to_grey(f.load_image()), f.K, loc.image_height)
            pix, coords, _ = loc.predict(grey)
            xyz = coords[0]
            true_inl.append(inlier_count(f.pose, pix, xyz, K))
            for key, cfg in solvers.items():
                # solve with a gate of 4, then apply the default gate at 10 px (as the split script)
                res = solve_pose(pix, xyz, K, replace(cfg, min_inliers=4))
                n10 = inlier_count(res.pose, pix, xyz, K) if res.ok else 0
                r, t = pose_error(res.pose, f.pose) if res.ok and n10 >= base.min_inliers else (np.inf, np.inf)
                results[key].append((t, r, n10))
        true_inl = np.array(true_inl)
        print(f"{name}: true-pose inliers at 10 px, median {np.median(true_inl):.0f}; "
              f"{int(np.sum(true_inl >= base.min_inliers))}/{len(test)} queries have at least {base.min_inliers}")
        for key, rows in results.items():
            a = np.array(rows)
            ok = (a[:, 0] < 0.1) & (a[:, 1] < 5.0)
            near = (a[:, 0] >= 0.1) & (a[:, 0] < 0.5)
            print(f"  {key:17} within 10 cm / 5°: {100 * ok.mean():.1f} %, 10-50 cm off: {int(near.sum())}")
        a = np.array(results[next(iter(solvers))])
        ok = (a[:, 0] < 0.1) & (a[:, 1] < 5.0)
        near = (a[:, 0] >= 0.1) & (a[:, 0] < 0.5)
        print(f"  true-pose inliers, median: failed queries {np.median(true_inl[~ok]) if (~ok).any() else 0:.0f}, "
              f"successful {np.median(true_inl[ok]) if ok.any() else 0:.0f}"
              + (f"; near misses: estimated pose {np.median(a[near, 2]):.0f} against true pose "
                 f"{np.median(true_inl[near]):.0f}" if near.any() else ""), flush=True)
    return 0


def main(argv=None) -> int:
    return run_main("query_inliers", _main, argv)


if __name__ == "__main__":
    sys.exit(main())
