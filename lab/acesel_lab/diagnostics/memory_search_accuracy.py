"""Localization with the scene memory searched exactly and through its index, side by side.

    python -m acesel_lab.diagnostics.memory_search_accuracy --out runs/memory_search \
        [--frames 60 --queries 12 --height 240 --rows 50000 --dims 32 --iterations 300]

Generates a room (`acesel_lab.scenes.synthetic`, seed 11, with depth), maps it once with the
tests' tiny schedule plus a memory of `--rows` rows, then localizes its queries twice with the
same map: every memory search exact, then through the faiss index (`core/scene_memory.py`). It
prints, per search, the queries within 5 cm / 5 deg and 10 cm / 5 deg, the median errors and the
median query time.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from acesel_ros.core import scene_memory
from acesel_ros.core.geometry import pose_error
from acesel_ros.core.localizer import Localizer
from acesel_ros.core.trainer import train_map
from acesel_ros.data.ace_layout import read_ace_folder

from ..scenes.synthetic import generate_scene
from ..tiny_schedule import tiny_preset

SEARCHES = {"exact": sys.maxsize, "index": scene_memory.INDEX_MIN_ROWS}  # INDEX_MIN_ROWS per search


def score(map_path: Path, scene: Path) -> dict:
    loc = Localizer(map_path, device="cpu")
    errs, ms = [], []
    for fr in read_ace_folder(scene, "test"):
        img = fr.load_image()
        t = time.perf_counter()
        res = loc.localize(img, fr.K)
        ms.append(1e3 * (time.perf_counter() - t))
        errs.append(pose_error(res.pose, fr.pose) if res.ok else (180.0, 10.0))
    e = np.array(errs)
    return {"n": len(e), "in5": int(((e[:, 1] < 0.05) & (e[:, 0] < 5)).sum()),
            "in10": int(((e[:, 1] < 0.10) & (e[:, 0] < 5)).sum()),
            "cm": float(np.median(e[:, 1]) * 100), "deg": float(np.median(e[:, 0])),
            "ms": float(np.median(ms))}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, default=Path("runs/memory_search"))
    p.add_argument("--frames", type=int, default=60)
    p.add_argument("--queries", type=int, default=12)
    p.add_argument("--height", type=int, default=240)
    p.add_argument("--rows", type=int, default=50_000)
    p.add_argument("--dims", type=int, default=32)
    p.add_argument("--iterations", type=int, default=300)
    a = p.parse_args(argv)
    scene = generate_scene(a.out / "scene", seed=11, n_train=a.frames, n_test=a.queries, height=a.height)
    map_path = a.out / "memory.acesel"
    summary = train_map(read_ace_folder(scene, "train"), map_path,
                        tiny_preset(memory_rows=a.rows, memory_dims=a.dims, max_iterations=a.iterations))
    print(f"map: {summary['memory_rows']} memory rows of {a.dims} dimensions, "
          f"{summary['time_s']['total']:.0f} s")
    print("| search | within 5 cm / 5 deg | within 10 cm / 5 deg | median | query (median) |")
    print("| --- | --- | --- | --- | --- |")
    for name, threshold in SEARCHES.items():
        scene_memory.INDEX_MIN_ROWS = threshold
        r = score(map_path, scene)
        print(f"| {name} | {r['in5']}/{r['n']} | {r['in10']}/{r['n']} | {r['cm']:.2f} cm / "
              f"{r['deg']:.2f} deg | {r['ms']:.0f} ms |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
