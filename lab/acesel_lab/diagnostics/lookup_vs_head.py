"""Poses from a nearest-neighbour lookup in the buffer against poses from the head, on one scene.

    python -m acesel_lab.diagnostics.lookup_vs_head --scene SCENE [--head-seconds 170]
        [--rows 25000,50000,100000] [--dims 128] [--codes 4096] [--cache runs/head_cache]

The buffer is made as `head_recipes` makes it (and shared with it through --cache). A head with
the `budget` preset's recipe (256 wide, whitened to 128 dimensions, batch 2048) trains for
--head-seconds. Then each query cell gets a scene coordinate from:
- `head`: the head (what the localizer does);
- `lookup N`: the coordinate of the most similar (cosine, on the whitened features cut to --dims)
  of N buffer rows drawn at random; the row's coordinate is its depth point where it has one and
  the head's prediction for it otherwise (`labels` = `head` uses the head's prediction always);
- `codes K`: the mean depth point of the most similar of K k-means centres of the buffer;
- `pooled`: the head's and the lookup's coordinates of every cell, in one RANSAC.
Each line gives the share of queries within 5 cm / 5 deg and 10 cm / 5 deg, the median errors,
and the lookup's time per query on this machine.
"""
from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from acesel_ros.cli.common import run_main
from acesel_ros.core.buffer import Buffer
from acesel_lab.presets import preset
from acesel_ros.core.encoder import load_encoder
from acesel_ros.core.prepared import prepare
from acesel_ros.core.solver import SolverConfig
from acesel_ros.core.trainer import train_head
from acesel_ros.core.whitening import Whitening, fit_whitening
from acesel_ros.data.ace_layout import read_ace_folder

from .head_recipes import cached_buffer, encoded_queries, pose_shares


@dataclass
class Lookup:
    """Unit-length whitened features (N x d) and their scene coordinates (N x 3)."""
    feats: torch.Tensor
    coords: torch.Tensor
    white: Whitening
    dims: int

    def __call__(self, feats: torch.Tensor) -> torch.Tensor:
        """Raw M x C features -> M x 3: the coordinate of each one's most similar row."""
        return self.coords[_nearest(_keys(feats, self.white, self.dims), self.feats, chunk=1024)]


def _keys(feats: torch.Tensor, white: Whitening, dims: int) -> torch.Tensor:
    """Raw M x C features -> M x dims unit-length whitened keys (what a lookup compares)."""
    return F.normalize(white.apply(feats)[:, :dims], dim=1)


def row_lookup(buf: Buffer, rows: torch.Tensor, coords: torch.Tensor, white: Whitening, dims: int) -> Lookup:
    """A lookup over the given buffer rows, with the given N x 3 coordinates for them."""
    return Lookup(_keys(buf.feats[rows], white, dims), coords, white, dims)


def code_lookup(buf: Buffer, k: int, white: Whitening, dims: int, iters: int = 12, seed: int = 0) -> Lookup:
    """k spherical k-means centres of the depth-valid rows, each with its members' mean depth point."""
    g = torch.Generator().manual_seed(seed)
    valid = torch.nonzero(buf.gt_valid).reshape(-1)
    sub = valid[torch.randperm(len(valid), generator=g)[:min(len(valid), 50 * k, 400_000)]]
    x = _keys(buf.feats[sub], white, dims)
    centres = x[torch.randperm(len(x), generator=g)[:k]].clone()
    for _ in range(iters):
        a = _nearest(x, centres)
        total = torch.zeros_like(centres).index_add_(0, a, x)
        centres = torch.where(torch.bincount(a, minlength=k)[:, None] > 0, F.normalize(total, dim=1), centres)
    a = _nearest(x, centres)
    coords = torch.zeros(k, 3).index_add_(0, a, buf.gt[sub]) / torch.bincount(a, minlength=k).clamp(min=1)[:, None]
    return Lookup(centres, coords, white, dims)


def _nearest(x: torch.Tensor, centres: torch.Tensor, chunk: int = 65536) -> torch.Tensor:
    """For each row of x, the index of its most similar row of `centres` (dot product)."""
    return torch.cat([(x[s:s + chunk] @ centres.T).argmax(1) for s in range(0, len(x), chunk)])


def _main(argv) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scene", required=True)
    p.add_argument("--head-seconds", type=float, default=170.0)
    p.add_argument("--rows", default="25000,50000,100000", help="lookup sizes (comma list; '' = none)")
    p.add_argument("--dims", type=int, default=128, help="whitened dimensions the lookup compares")
    p.add_argument("--codes", default="", help="k-means codebook sizes (comma list; '' = none)")
    p.add_argument("--labels", default="depth", choices=["depth", "head"])
    p.add_argument("--cache", default="runs/head_cache")
    args = p.parse_args(argv)
    device = torch.device("cpu")
    scene = Path(args.scene)
    base = preset("cpu_wide")
    encoder, _ = load_encoder(None, device)
    buf = cached_buffer(scene, Path(args.cache), base, encoder, device)
    frames = [prepare(f, base.image_height, base.use_depth) for f in read_ace_folder(scene, "train")]
    queries = encoded_queries(scene, encoder, base.image_height, device)
    print(f"buffer {len(buf)} rows, {100 * buf.gt_valid.float().mean():.0f} % with depth; "
          f"{len(queries)} queries", flush=True)
    cfg = preset("budget", epochs=1e9)
    centre = np.mean([f.c2w[:3, 3] for f in frames], 0)
    t = time.perf_counter()
    head, curve = train_head(buf, frames, centre, cfg, device, np.random.default_rng(0),
                             seconds=args.head_seconds, progress=False)
    print(f"head: {curve[-1][0] + 1} iterations in {time.perf_counter() - t:.0f} s, "
          f"batch in-10 px {curve[-1][2]:.3f}", flush=True)
    solver = SolverConfig()
    with torch.no_grad():
        by_head = [head.predict_map(q.feats).reshape(-1, 3) for q in queries]
        print("head:", pose_shares(queries, by_head, solver), flush=True)
        white = fit_whitening(buf.feats, 128, np.random.default_rng(0))
        lookups = []
        perm = torch.randperm(len(buf), generator=torch.Generator().manual_seed(1))
        for n in [int(v) for v in args.rows.split(",") if v]:
            rows = perm[:n]
            predicted = torch.cat([head(buf.feats[rows[s:s + 65536]].float()) for s in range(0, n, 65536)])
            coords = predicted if args.labels == "head" else torch.where(buf.gt_valid[rows, None], buf.gt[rows], predicted)
            lookups.append((f"lookup {n} rows ({args.labels} labels)", row_lookup(buf, rows, coords, white, args.dims)))
        for k in [int(v) for v in args.codes.split(",") if v]:
            t = time.perf_counter()
            lookups.append((f"codes {k}", code_lookup(buf, k, white, args.dims)))
            print(f"codes {k}: fitted in {time.perf_counter() - t:.0f} s", flush=True)
        for name, lookup in lookups:
            t = time.perf_counter()
            looked = [lookup(q.feats.reshape(q.feats.shape[0], -1).T) for q in queries]
            ms = 1e3 * (time.perf_counter() - t) / max(1, len(queries))
            print(f"{name} ({ms:.0f} ms per query):", pose_shares(queries, looked, solver), flush=True)
            pooled = [torch.cat([h, lk]) for h, lk in zip(by_head, looked)]
            print("  pooled with the head:", pose_shares(queries, pooled, solver), flush=True)
    return 0


def main(argv=None) -> int:
    return run_main("lookup_vs_head", _main, argv)


if __name__ == "__main__":
    sys.exit(main())
