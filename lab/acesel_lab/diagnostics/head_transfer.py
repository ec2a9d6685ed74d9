"""Does a head trained on another scene make a better start than a random one?

    python -m acesel_lab.diagnostics.head_transfer --source SOURCE_SCENE --scene SCENE \
        --source-seconds 340 --seconds 170 [--seeds 0,1] [--reset-output] [--out CSV]

A head of the `budget` recipe (256 wide, whitened to 128 dimensions, batch 2048) is trained
on SOURCE_SCENE's cached buffer for --source-seconds. On SCENE's cached buffer, each head seed
then trains twice for --seconds with the product's `train_head`: from the usual random start
and from the source head's weights (the scene centre is SCENE's own; with --reset-output, the
last layer starts random as well). This asks whether the layers before the read-out learn
something scene-agnostic that a pretrained head could hand to every map (as ACE-G splits a
scene-agnostic regressor from per-scene codes). Both buffers are `head_recipes`' cached ones.

The source head is folded to raw features after its training; its first layer is carried into
SCENE's whitened space as W' = W P^+, b' = b + W mu (P, mu: SCENE's whitening), exact on the
kept principal directions.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

from acesel_ros.cli.common import run_main
from acesel_ros.core import trainer
from acesel_lab.presets import preset
from acesel_ros.core.encoder import load_encoder
from acesel_ros.core.head import RegressionHead
from acesel_ros.core.solver import SolverConfig
from acesel_ros.core.whitening import Whitening

from .head_recipes import encoded_queries, report, scene_buffer, score, train_timed

RECIPE = dict(head_width=256, whiten_dims=128, batch_size=2048)


@torch.no_grad()
def carry_input_layer(layer: torch.nn.Linear, white: Whitening) -> torch.nn.Linear:
    """A layer on raw features C -> W carried into the whitened space d -> W of `white`."""
    pinv = torch.linalg.pinv(white.proj.double())  # C x d
    out = torch.nn.Linear(white.dims, layer.out_features)
    out.weight.copy_((layer.weight.double() @ pinv).float())
    out.bias.copy_((layer.bias.double() + layer.weight.double() @ white.mean.double()).float())
    return out


def started_from(source: RegressionHead, reset_output: bool):
    """A head constructor for `train_head(new_head=...)`: the trainer's own new head, then
    `source`'s weights in it (all but the centre, and with `reset_output` the last layer)."""
    def new_head(data, centre, cfg):
        head = trainer.new_head(data, centre, cfg)
        state = {k: v for k, v in source.state_dict().items()
                 if k != "centre" and not k.startswith("inp.") and not (reset_output and k.startswith("fc3."))}
        head.load_state_dict(state, strict=False)
        inp = carry_input_layer(source.inp, data.white) if data.white else source.inp
        head.inp.load_state_dict(inp.state_dict())
        return head
    return new_head


def _main(argv) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--source", required=True, help="the scene the starting head is trained on")
    p.add_argument("--scene", required=True, help="the scene mapped and scored")
    p.add_argument("--source-seconds", type=float, default=340.0)
    p.add_argument("--seconds", type=float, required=True)
    p.add_argument("--seeds", default="0")
    p.add_argument("--reset-output", action="store_true", help="the last layer starts random")
    p.add_argument("--cache", default="runs/head_cache")
    p.add_argument("--out", default=None, help="CSV of the rows (appended)")
    args = p.parse_args(argv)
    device = torch.device("cpu")
    base = preset("cpu_wide")
    cfg = preset("cpu_wide", **RECIPE, epochs=1e9)
    encoder, _ = load_encoder(None, device)
    cache = Path(args.cache)
    src_buf, src_frames, src_centre = scene_buffer(Path(args.source), cache, base, encoder, device)
    source, curve, fit = train_timed(src_buf, src_frames, src_centre, cfg, device, 0, seconds=args.source_seconds)
    print(f"source head: {fit['iterations']} iterations, batch in-10 px {curve[-1][2]:.3f}", flush=True)
    del src_buf
    buf, frames, centre = scene_buffer(Path(args.scene), cache, base, encoder, device)
    queries = encoded_queries(Path(args.scene), encoder, base.image_height, device)
    start = "transfer_reset_output" if args.reset_output else "transfer"
    for seed in [int(s) for s in args.seeds.split(",")]:
        for name in ("random", start):
            head, curve, fit = train_timed(buf, frames, centre, cfg, device, seed, seconds=args.seconds,
                                           new_head=None if name == "random" else
                                           started_from(source, args.reset_output))
            report({"scene": Path(args.scene).name, "source": Path(args.source).name, "start": name,
                    "seed": seed, **fit, "first_in10": round(float(np.mean([c[2] for c in curve[:10]])), 3),
                    **score(head, queries, SolverConfig())}, args.out)
    return 0


def main(argv=None) -> int:
    return run_main("head_transfer", _main, argv)


if __name__ == "__main__":
    sys.exit(main())
