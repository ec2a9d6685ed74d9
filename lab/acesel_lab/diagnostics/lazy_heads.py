"""Query time of a map with a scene memory, the heads run only where the memory finds no pose
(the localizer) against run on every query.

    python -m acesel_lab.diagnostics.lazy_heads --scene SCENE --map MAP [--rounds 3]

Each round localizes every query of SCENE's test split both ways, one after the other in this
process on 2 threads, and prints the mean milliseconds per query of each. The eager way is the
localizer's former path: `Localizer.predict` (encoder, every head, the memory), the memory's
RANSAC, and the heads' only where it found no pose.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch

from acesel_ros.cli.common import run_main
from acesel_ros.core.frames import resize_to_height, to_grey
from acesel_ros.core.localizer import Localizer
from acesel_ros.core.solver import solve_pose
from acesel_ros.data.ace_layout import read_ace_folder


def eager(loc: Localizer, image, K):
    grey, Ks = resize_to_height(to_grey(image), K, loc.image_height)
    pix, coords, _ = loc.predict(grey)
    res = solve_pose(pix, coords[-1], Ks, loc.solver)
    if not res.ok:
        for xyz in coords[:-1]:
            solve_pose(pix, xyz, Ks, loc.solver)
    return res


def _main(argv) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scene", required=True)
    p.add_argument("--map", required=True)
    p.add_argument("--rounds", type=int, default=3)
    args = p.parse_args(argv)
    torch.set_num_threads(2)
    loc = Localizer(args.map, device="cpu")
    if loc.memory is None:
        raise ValueError(f"{args.map}: has no scene memory")
    queries = [(f.load_image(), f.K) for f in read_ace_folder(Path(args.scene), "test", require_poses=True)]
    for r in range(args.rounds):
        line = {}
        for name, fn in (("lazy_ms", loc.localize), ("eager_ms", lambda i, K: eager(loc, i, K))):
            t = time.perf_counter()
            for image, K in queries:
                fn(image, K)
            line[name] = round(1e3 * (time.perf_counter() - t) / len(queries), 1)
        print({"round": r, "queries": len(queries), **line}, flush=True)
    return 0


def main(argv=None) -> int:
    return run_main("lazy_heads", _main, argv)


if __name__ == "__main__":
    sys.exit(main())
