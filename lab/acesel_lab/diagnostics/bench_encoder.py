"""Time the encoders per frame on this machine's CPU: FastEncoder (shipped) and ACE's layout,
at 640x480 and at the `cpu` preset's 360 px height (480x360), batch 1, after warm-up.

Prints per encoder and size: parameters, GFLOP (multiply-adds x 2, counted from the conv
layers), median and p90 wall ms, and frames per second. Other load on the machine inflates
wall time; stop background jobs for a clean figure (the numbers in docs/benchmarks.md say
whether they were).

    python -m acesel_lab.diagnostics.bench_encoder [--threads 2] [--runs 15]
"""
from __future__ import annotations

import argparse
import sys
import time

import numpy as np
import torch
import torch.nn as nn

from acesel_ros.cli.common import run_main
from acesel_ros.core.encoder import AceEncoder, FastEncoder


def gflop(model: nn.Module, h: int, w: int) -> float:
    """2 x multiply-adds of every Conv2d for one h x w grey frame (hooks on a dry run)."""
    total = [0]

    def hook(m, _inp, out):
        k = m.kernel_size[0] * m.kernel_size[1] * (m.in_channels // m.groups)
        total[0] += 2 * k * out.numel()

    hs = [m.register_forward_hook(hook) for m in model.modules() if isinstance(m, nn.Conv2d)]
    with torch.no_grad():
        model(torch.zeros(1, 1, h, w))
    for x in hs:
        x.remove()
    return total[0] / 1e9


def time_model(model: nn.Module, h: int, w: int, runs: int) -> list[float]:
    x = torch.rand(1, 1, h, w)
    out = []
    with torch.inference_mode():
        for _ in range(3):
            model(x)
        for _ in range(runs):
            t0 = time.perf_counter()
            model(x)
            out.append((time.perf_counter() - t0) * 1000)
    return out


def _main(argv) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--runs", type=int, default=15)
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    print(f"torch {torch.__version__}, {args.threads} threads, {args.runs} runs each")
    print(f"{'encoder':12} {'size':>8} {'params':>8} {'GFLOP':>6} {'median ms':>10} {'p90 ms':>7} {'fps':>5}")
    for name, cls in (("FastEncoder", FastEncoder), ("ACE layout", AceEncoder)):
        model = cls().eval()
        n = sum(p.numel() for p in model.parameters())
        for h, w in ((480, 640), (360, 480)):
            ms = time_model(model, h, w, args.runs)
            med = float(np.median(ms))
            print(f"{name:12} {w}x{h:<4} {n / 1e6:7.2f}M {gflop(model, h, w):6.1f} {med:10.1f} "
                  f"{np.percentile(ms, 90):7.1f} {1000 / med:5.1f}", flush=True)
    return 0


def main(argv=None) -> int:
    return run_main("bench_encoder", _main, argv)


if __name__ == "__main__":
    sys.exit(main())
