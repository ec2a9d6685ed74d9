"""The map's head against a nearest-neighbour lookup in the same features, on the same query cells.

For each query of a family (re-rendered under every query condition) it takes up to `--points`
depth-valid cells whose surface point was mapped (some cell of every `--stride`-th mapping frame
lies within `--radius` of it) and asks two predictors for the cell's scene coordinate:
- the head of MAP, on the query's encoder features (what the localizer does);
- the lookup: the world point of the most similar cell (cosine) among all cells of those mapping
  frames, with the same encoder (`acesel_lab.diagnostics.encoder_probe --scene-wide`; no head, no training).
A prediction is right within `--radius` (10 cm) of the cell's true point. Cells are split into
edge cells (a Canny edge in their 8x8 block, the `edge` strategy's cells) and the rest, because
the default sampler trains the head on edge cells only. If the lookup is right far more often than
the head, the features hold the answer and the head does not recover it.

    python -m acesel_lab.diagnostics.head_vs_lookup MAP [--encoder WEIGHTS]
        [--family lighting_occluders] [--queries 30] [--points 400] [--stride 2] [--radius 0.1]
"""
from __future__ import annotations

import argparse
import sys

import numpy as np
import torch

from acesel_ros.cli.common import run_main
from acesel_ros.core.config import SamplingConfig
from acesel_ros.core.encoder import normalise_grey
from acesel_ros.core.sampling import canny_pixels, edge_cells

from ..scenes.families import build_family, query_conditions
from . import encoder_probe as probe

KINDS = ("all", "edge", "other")


def head_and_lookup(model, head, scene, bank, radius: float = 0.1, n_points: int = 400,
                    seed: int = 0) -> dict:
    """{kind: (cells, right by head, right by lookup)} over the scene's queries, for kind in
    all / edge / other cells; `bank` from `probe.mapping_cells` with the same model."""
    rng = np.random.default_rng(seed)
    feats_bank, xyz_bank = bank
    out = {k: [0, 0, 0] for k in KINDS}
    for i, T in enumerate(scene.test):
        img, depth = probe.render_query(scene, i)
        fmap = model(normalise_grey(torch.from_numpy(img)[None, None]))  # encoded once, for both
        f, xyz, ok = probe.feature_points(fmap[0], depth, scene.K, T)
        pred = head.predict_map(fmap).reshape(-1, 3).double()
        hf, wf = fmap.shape[-2:]
        edge = edge_cells(canny_pixels(img, SamplingConfig()), hf, wf).reshape(-1)
        idx = np.nonzero(ok.numpy())[0]
        if len(idx) > n_points:
            idx = rng.choice(idx, n_points, replace=False)
        idx = idx[(torch.cdist(xyz[idx], xyz_bank).min(1).values < radius).numpy()]
        if len(idx) == 0:
            continue
        truth = xyz[idx].double()
        best = (f[idx] @ feats_bank.T).argmax(1)
        by_lookup = (torch.linalg.norm(xyz_bank[best].double() - truth, dim=1) < radius).numpy()
        by_head = (torch.linalg.norm(pred[idx] - truth, dim=1) < radius).numpy()
        for kind, sel in zip(KINDS, (np.ones(len(idx), bool), edge[idx], ~edge[idx])):
            out[kind][0] += int(sel.sum())
            out[kind][1] += int(by_head[sel].sum())
            out[kind][2] += int(by_lookup[sel].sum())
    return {k: tuple(v) for k, v in out.items()}


def _main(argv) -> int:
    from acesel_ros.core.localizer import Localizer

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("map")
    p.add_argument("--encoder", default=None, help="the encoder the map was made with")
    p.add_argument("--family", default="lighting_occluders", help="the family the map was made on")
    p.add_argument("--scene-seed", type=int, default=7)
    p.add_argument("--queries", type=int, default=30)
    p.add_argument("--points", type=int, default=400, help="cells per query")
    p.add_argument("--stride", type=int, default=2, help="every n-th mapping frame in the lookup bank")
    p.add_argument("--radius", type=float, default=0.1, help="right within this (m)")
    args = p.parse_args(argv)
    torch.set_grad_enabled(False)
    loc = Localizer(args.map, encoder_path=args.encoder, device="cpu")
    if len(loc.heads) != 1:
        raise SystemExit(f"{args.map}: {len(loc.heads)} heads; this compares a single-head map")
    scene = build_family(args.family, seed=args.scene_seed, n_test=args.queries, height=loc.image_height)
    bank = probe.mapping_cells(loc.encoder, scene, {}, args.stride)
    print(f"map {args.map}; lookup bank {bank[0].shape[0]} cells of {len(scene.train[::args.stride])} frames")
    print("| query condition | cells | head right | lookup right | edge cells: head / lookup | "
          "other cells: head / lookup |")
    print("| --- | --- | --- | --- | --- | --- |")
    for name, s in query_conditions(scene):
        r = head_and_lookup(loc.encoder, loc.heads[0], s, bank, args.radius, args.points)
        pct = {k: (100.0 * h / max(n, 1), 100.0 * lk / max(n, 1)) for k, (n, h, lk) in r.items()}
        print(f"| {name} | {r['all'][0]} | {pct['all'][0]:.1f} % | {pct['all'][1]:.1f} % | "
              f"{pct['edge'][0]:.1f} / {pct['edge'][1]:.1f} % of {r['edge'][0]} | "
              f"{pct['other'][0]:.1f} / {pct['other'][1]:.1f} % of {r['other'][0]} |", flush=True)
    return 0


def main(argv=None) -> int:
    return run_main("head_vs_lookup", _main, argv)


if __name__ == "__main__":
    sys.exit(main())
