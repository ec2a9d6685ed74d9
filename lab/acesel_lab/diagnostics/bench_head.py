"""What a wider regression head costs on this machine: training time per iteration, and the
query time of finished maps.

    python -m acesel_lab.diagnostics.bench_head --widths 256,512 [--threads 1] [--iterations 60]
    python -m acesel_lab.diagnostics.bench_head --maps A.acesel,B.acesel --scene SCENE \
        [--queries 12] [--threads 2]

Training: the mapping trainer's `train_head` on random features shaped like a `cpu_long`
buffer (900 000 x 512, batch 5120), after an untimed 10-iteration run. Queries: median
`Localizer.localize` time over the first `--queries` test frames of an ACE-layout scene, with
the stage timings. Stop other jobs first: the figures are wall-clock.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

from acesel_ros.cli.common import run_main
from acesel_ros.core.buffer import Buffer
from acesel_lab.presets import preset
from acesel_ros.core.prepared import PreparedFrame
from acesel_ros.core.trainer import train_head


def train_ms(width: int, iterations: int, n: int = 900_000, frames: int = 120) -> float:
    """Milliseconds per iteration of `train_head` (the mapping trainer's own loop) on random
    features: a 10-iteration run first, then the timed run of `iterations`."""
    g = torch.Generator().manual_seed(0)
    buf = Buffer(feats=torch.randn(n, 512, generator=g).half(), pix=torch.rand(n, 2, generator=g) * 400,
                 frame=torch.randint(0, frames, (n,), generator=g), gt=torch.randn(n, 3, generator=g),
                 gt_valid=torch.rand(n, generator=g) > 0.1)
    c2w = np.eye(4)
    c2w[2, 3] = -3.0  # the points are about 3 m in front of every camera
    K = np.array([[300.0, 0, 240], [0, 300.0, 180], [0, 0, 1]])
    posed = [PreparedFrame(f"f{i}", np.zeros((1, 1), np.uint8), K, c2w, None) for i in range(frames)]
    rng = np.random.default_rng(0)
    for its in (10, iterations):
        cfg = preset("cpu_long", head_width=width, max_iterations=its)
        t0 = time.perf_counter()
        train_head(buf, posed, np.zeros(3), cfg, torch.device("cpu"), rng, progress=False)
    return 1000.0 * (time.perf_counter() - t0) / iterations


def query_ms(map_path: str, scene: str, queries: int):
    from acesel_ros.core.localizer import Localizer
    from acesel_ros.data.ace_layout import read_ace_folder

    frames = [(f.load_image(), f.K) for f in read_ace_folder(scene, "test")[:queries]]
    loc = Localizer(map_path)
    loc.localize(*frames[0])  # warm-up
    times, stages = [], []
    for img, K in frames:
        t0 = time.perf_counter()
        r = loc.localize(img, K)
        times.append(1000.0 * (time.perf_counter() - t0))
        stages.append(r.timings)
    return float(np.median(times)), {k: float(np.median([s[k] for s in stages])) for k in stages[0]}


def _main(argv) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--widths", default=None, help="comma list of head widths to time in training")
    p.add_argument("--iterations", type=int, default=60)
    p.add_argument("--maps", default=None, help="comma list of maps to time on --scene's queries")
    p.add_argument("--scene", default=None)
    p.add_argument("--queries", type=int, default=12)
    p.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    args = p.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    print(f"torch threads: {torch.get_num_threads()}")
    for w in (args.widths.split(",") if args.widths else []):
        print(f"train  width {int(w):4d}: {train_ms(int(w), args.iterations):7.1f} ms per iteration of 5120")
    if args.maps and not args.scene:
        p.error("--maps needs --scene")
    for m in (args.maps.split(",") if args.maps else []):
        med, st = query_ms(m, args.scene, args.queries)
        print(f"query  {Path(m).name}: median {med:.1f} ms (" +
              ", ".join(f"{k} {v:.1f}" for k, v in st.items()) + ")")
    return 0


def main(argv=None) -> int:
    return run_main("bench_head", _main, argv)


if __name__ == "__main__":
    sys.exit(main())
