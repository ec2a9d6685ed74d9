"""Expert heads: E heads behind one shared input layer, each feature routed to the head of its
k-means cluster (in the whitened feature space), so a sample costs what one head costs while
the model holds E times the parameters. Compared with one head at equal training time.

    python -m acesel_lab.diagnostics.expert_heads --scene SCENE --experts 1,4,8 --seconds 170 [--out CSV]

The buffer is `head_recipes`' cached one (base preset `cpu_wide`); every head is the `budget`
recipe (256 wide, whitened to 128 dimensions, batch 2048) trained by the product's
`train_head` for --seconds, with `--experts 1` the product's own head.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from acesel_ros.cli.common import run_main
from acesel_ros.core.clustering import kmeans
from acesel_lab.presets import preset
from acesel_ros.core.encoder import load_encoder
from acesel_ros.core.head import RegressionHead
from acesel_ros.core.solver import SolverConfig

from .head_recipes import encoded_queries, report, scene_buffer, score, train_timed

KMEANS_ROWS = 60_000


def _expert(width: int, blocks: int, centre) -> RegressionHead:
    """A RegressionHead that takes the shared input layer's output (its own input layer is the
    identity: the ReLU it applies again changes nothing on a ReLU's output)."""
    head = RegressionHead(in_channels=width, width=width, blocks=blocks, centre=centre)
    head.inp = nn.Identity()
    return head


class ExpertHead(nn.Module):
    """Shared input layer, then the expert of each row's nearest centre: a RegressionHead whose
    own input layer is the identity. Routing reads whitened rows (d columns) as they are and
    whitens raw ones (C columns), so the trainer may fold the whitening into `inp` afterwards,
    as it does for one head."""

    def __init__(self, width: int, blocks: int, centre, centres: torch.Tensor, mean: torch.Tensor,
                 proj: torch.Tensor):
        super().__init__()
        self.inp = nn.Linear(proj.shape[0], width)
        self.experts = nn.ModuleList(_expert(width, blocks, centre) for _ in range(len(centres)))
        self.register_buffer("centres", centres.float())
        self.register_buffer("mean", mean.float())
        self.register_buffer("proj", proj.float())
        self.fc3 = self.experts[0].fc3  # predict_map reads the head's dtype here

    def route(self, f: torch.Tensor) -> torch.Tensor:
        z = f.float() if f.shape[1] == self.proj.shape[0] else (f.float() - self.mean) @ self.proj.T
        return torch.cdist(z, self.centres).argmin(1)

    def forward(self, f: torch.Tensor) -> torch.Tensor:
        h, expert = F.relu(self.inp(f)), self.route(f)
        rows, outs = [], []
        for e, ex in enumerate(self.experts):
            idx = (expert == e).nonzero().squeeze(1)
            if len(idx):
                rows.append(idx)
                outs.append(ex(h[idx]))
        return torch.cat(outs)[torch.argsort(torch.cat(rows))]

    predict_map = RegressionHead.predict_map


def expert_head_factory(experts: int):
    """A head constructor for `train_head(new_head=...)` that builds an ExpertHead of `experts`
    experts (whitened configs only: the routing space is the whitening's)."""
    def new_head(data, centre, cfg):
        g = torch.Generator().manual_seed(0)
        rows = data.feats[torch.randperm(len(data), generator=g)[:KMEANS_ROWS]].float()
        centres, _ = kmeans(rows.numpy(), experts, np.random.default_rng(0), iters=25)
        return ExpertHead(cfg.head_width, cfg.head_blocks, centre, torch.from_numpy(centres).float(),
                          data.white.mean, data.white.proj)
    return new_head


def _main(argv) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scene", required=True)
    p.add_argument("--experts", default="1,8", help="comma list of expert counts (1 = one head)")
    p.add_argument("--seconds", type=float, required=True)
    p.add_argument("--cache", default="runs/head_cache")
    p.add_argument("--out", default=None, help="CSV of the rows (appended)")
    args = p.parse_args(argv)
    device, scene = torch.device("cpu"), Path(args.scene)
    base = preset("cpu_wide")
    encoder, _ = load_encoder(None, device)
    buf, frames, centre = scene_buffer(scene, Path(args.cache), base, encoder, device)
    queries = encoded_queries(scene, encoder, base.image_height, device)
    cfg = preset("cpu_wide", head_width=256, whiten_dims=128, batch_size=2048, epochs=1e9)
    for experts in [int(e) for e in args.experts.split(",")]:
        head, _, fit = train_timed(buf, frames, centre, cfg, device, 0, seconds=args.seconds,
                                   new_head=None if experts <= 1 else expert_head_factory(experts))
        row = {"scene": scene.name, "experts": experts, **fit, **score(head, queries, SolverConfig())}
        report(row, args.out)
    return 0


def main(argv=None) -> int:
    return run_main("expert_heads", _main, argv)


if __name__ == "__main__":
    sys.exit(main())
