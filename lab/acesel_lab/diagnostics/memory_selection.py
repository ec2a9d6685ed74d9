"""How the localizer should choose between a map's head and its scene memory, per query.

    python -m acesel_lab.diagnostics.memory_selection --scene SCENE --map MAP [--metric]

Solves every query's pose from the head's coordinates and from the memory's on their own, and
scores ways of choosing or combining them: the pose with more inliers in its own source (the
rule the localizer had), the pose with more inliers among both sources' correspondences (each
pose counted against the head's and the memory's coordinates), one solve on both sources'
correspondences together, and each source alone. Prints each rule's share within 5 cm / 5°
and 10 cm / 5° (real captures: 1 % and 2 % of the camera spread) and its median.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

from acesel_ros.cli.common import run_main
from acesel_ros.cli.evaluate import spread
from acesel_ros.core.frames import resize_to_height, to_grey
from acesel_ros.core.geometry import invert, pose_error
from acesel_ros.core.localizer import Localizer
from acesel_ros.core.solver import solve_pose
from acesel_ros.data.ace_layout import read_ace_folder


def inliers(pose: np.ndarray, pix: np.ndarray, xyz: np.ndarray, K: np.ndarray, px: float) -> int:
    """Correspondences within `px` of their projection under camera-to-world `pose`."""
    w2c = invert(pose)
    cam = xyz @ w2c[:3, :3].T + w2c[:3, 3]
    z = cam[:, 2]
    uv = cam @ K.T
    err = np.linalg.norm(uv[:, :2] / np.maximum(z, 1e-9)[:, None] - pix, axis=1)
    return int(((z > 0) & (err < px)).sum())


def _main(argv) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scene", required=True)
    p.add_argument("--map", required=True)
    p.add_argument("--metric", action="store_true", help="the scene is in metres (generated scenes)")
    args = p.parse_args(argv)
    torch.set_num_threads(2)
    scene = Path(args.scene)
    train, test = read_ace_folder(scene, "train"), read_ace_folder(scene, "test", require_poses=True)
    unit = 0.01 if args.metric else 0.002 * spread([f.pose for f in train])  # "1 cm"
    loc = Localizer(args.map, device="cpu")
    if loc.memory is None or len(loc.heads) != 1:
        raise ValueError(f"{args.map}: needs one head and a scene memory")
    rules = ("own inliers", "inliers in both", "joint solve", "head", "memory")
    errs = {r: [] for r in rules}
    for f in test:
        grey, K = resize_to_height(to_grey(f.load_image()), f.K, loc.image_height)
        pix, (head, mem), _ = loc.predict(grey)
        th = loc.solver.threshold_px
        res = {"head": solve_pose(pix, head, K, loc.solver), "memory": solve_pose(pix, mem, K, loc.solver)}
        res["joint solve"] = solve_pose(np.concatenate([pix, pix]), np.concatenate([head, mem]), K, loc.solver)
        h, m = res["head"], res["memory"]
        res["own inliers"] = h if h.inliers >= m.inliers else m
        both = {k: (inliers(r.pose, pix, head, K, th) + inliers(r.pose, pix, mem, K, th)) if r.ok else -1
                for k, r in (("head", h), ("memory", m))}
        res["inliers in both"] = h if both["head"] >= both["memory"] else m
        for r in rules:
            e = pose_error(res[r].pose, f.pose) if res[r].ok else (180.0, 1e9)
            errs[r].append((e[0], e[1] / unit))
        print(f"{f.name}: head {h.inliers} memory {m.inliers}; in both: head pose {both['head']} "
              f"memory pose {both['memory']}; errors (cm-units, deg) "
              + ", ".join(f"{r} {errs[r][-1][1]:.1f} {errs[r][-1][0]:.2f}" for r in ("head", "memory")), flush=True)
    for r in rules:
        rot, tr = np.array(errs[r]).T
        print(f"{r:16s} within 5: {100 * np.mean((tr < 5) & (rot < 5)):5.1f} %  within 10: "
              f"{100 * np.mean((tr < 10) & (rot < 5)):5.1f} %  median {np.median(tr):.1f} / {np.median(rot):.2f} deg")
    return 0


def main(argv=None) -> int:
    return run_main("memory_selection", _main, argv)


if __name__ == "__main__":
    sys.exit(main())
