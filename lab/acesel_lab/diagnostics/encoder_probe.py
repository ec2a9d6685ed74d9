"""How view-consistent are an encoder's features under the benchmark's query conditions?

For every query of a scene family (held-out textures, rendered at the mapping height), take
the mapping frame nearest to it, find the query's feature cells whose surface point is visible
in that frame (exact, from depth), and look each one up among *all* cells of the mapping frame
by cosine similarity. A lookup is right when the best cell lies within one cell (8 px) of the
true position. This is what the regression head relies on, measured without a head, RANSAC or
seeds, so it separates encoders in seconds and with little noise; relocalization
(`acesel-bench --encoders`) stays the verdict.

With `--scene-wide` a query cell is looked up instead among the cells of *all* mapping frames
(every `--stride`-th), and the lookup is right when the best cell's surface point lies within
`--radius` (10 cm) of the query cell's; cells whose point no mapping cell comes that close to
(occluders, surfaces never mapped) are left out. That is the head's real task: one coordinate per
feature for the whole scene, so a pattern repeated elsewhere in the room (the same texture on
two walls) counts against the encoder here, where the per-frame probe cannot see it.

`lighting_occluders` is probed four ways (`families.query_conditions`: as benchmarked, no
occluders, mapping lighting, neither), like `acesel_lab.diagnostics.lighting_occluders_split`.

    python -m acesel_lab.diagnostics.encoder_probe --encoders A.safetensors,B.safetensors \
        [--families room_plain,lighting_occluders] [--scene-seed 7] [--height 360] \
        [--scene-wide [--stride 2] [--radius 0.1]]
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

from acesel_ros.cli.common import run_main
from acesel_ros.core.encoder import feature_centres, load_encoder, normalise_grey
from acesel_ros.core.prepared import backproject

from ..pretrain import nn_match_accuracy
from ..scenes.families import build_family, query_conditions, render_view
from ..scenes.pairs import correspondences


def nearest_mapping(scene, T) -> int:
    """Mapping frame closest in position, penalising viewing-direction difference (1 m per rad)."""
    best, score = 0, np.inf
    for i, M in enumerate(scene.train):
        ang = np.arccos(np.clip(M[:3, 2] @ T[:3, 2], -1, 1))
        s = np.linalg.norm(M[:3, 3] - T[:3, 3]) + ang
        if s < score:
            best, score = i, s
    return best


def render_pairs(scene, mapping: dict):
    """[(query image, query depth, mapping image, mapping depth, query pose, mapping pose)].
    `mapping` caches the rendered mapping frames by index: they are the same under every query
    condition of a scene."""
    out = []
    for i, T in enumerate(scene.test):
        j = nearest_mapping(scene, T)
        if j not in mapping:
            mapping[j] = render_view(scene.quads, scene.train[j], scene.K, scene.height, scene.width, None)
        out.append((*render_query(scene, i), *mapping[j], T, scene.train[j]))
    return out


def render_query(scene, i: int):
    """(image, depth) of query i under the scene's query lighting, with its occluders."""
    quads = scene.quads + (scene.test_occluders[i] if scene.test_occluders else [])
    light = scene.test_lights[i] if scene.test_lights else None
    return render_view(quads, scene.test[i], scene.K, scene.height, scene.width, light)


def probe(model, scene, pairs, n_points: int = 400, seed: int = 0) -> tuple[float, int]:
    """Percentage of right lookups over all pairs, and how many cells were looked up."""
    rng = np.random.default_rng(seed)
    right, total = 0.0, 0
    for qi, qd, mi, md, T, M in pairs:
        view = {"K": scene.K, "poses": np.stack([T, M]), "depths": np.stack([qd, md])}
        cells, pix = correspondences(view, 0, 1, n_points, rng)
        if len(cells) == 0:
            continue
        x = normalise_grey(torch.from_numpy(np.stack([qi, mi]))[:, None])
        with torch.no_grad():
            f = model(x)
        acc = nn_match_accuracy(f[0], f[1], torch.from_numpy(cells).long(), torch.from_numpy(pix))
        right += acc * len(cells)
        total += len(cells)
    return 100.0 * right / max(1, total), total


def mapping_cells(model, scene, mapping: dict, stride: int):
    """Features (N x C, unit norm) and world points (N x 3) of the depth-valid cells of every
    `stride`-th mapping frame; renders the frames missing from `mapping`."""
    feats, points = [], []
    for j in range(0, len(scene.train), stride):
        if j not in mapping:
            mapping[j] = render_view(scene.quads, scene.train[j], scene.K, scene.height, scene.width, None)
        img, depth = mapping[j]
        f, xyz, ok = cell_points(model, img, depth, scene.K, scene.train[j])
        feats.append(f[ok])
        points.append(xyz[ok])
    return torch.cat(feats), torch.cat(points)


def cell_points(model, img, depth, K, c2w):
    """Unit-norm features (N x C), world points (N x 3) and depth validity (N) of an image's cells."""
    return feature_points(model(normalise_grey(torch.from_numpy(img)[None, None]))[0], depth, K, c2w)


def feature_points(f, depth, K, c2w):
    """`cell_points` of an image already encoded: f is its C x h x w feature map."""
    c, hf, wf = f.shape
    centres = feature_centres(hf, wf).reshape(-1, 2).numpy()
    xyz, ok = backproject(centres, depth, K, c2w)
    return (torch.nn.functional.normalize(f.reshape(c, -1).T, dim=1), torch.from_numpy(xyz),
            torch.from_numpy(ok))


def scene_probe(model, scene, bank, radius: float = 0.1, n_points: int = 400,
                seed: int = 0) -> tuple[float, int]:
    """Percentage of query cells whose best match among the mapping cells `bank` (from
    `mapping_cells`, same model) lies within `radius` metres of their own surface point, and
    how many cells were looked up."""
    rng = np.random.default_rng(seed)
    bank, bank_xyz = bank
    right, total = 0, 0
    for i, T in enumerate(scene.test):
        f, xyz, ok = cell_points(model, *render_query(scene, i), scene.K, T)
        idx = np.nonzero(ok.numpy())[0]
        if len(idx) > n_points:
            idx = rng.choice(idx, n_points, replace=False)
        # only cells whose surface point was mapped (an occluder or a surface no mapping frame
        # saw has no right answer)
        mapped = (torch.cdist(xyz[idx], bank_xyz).min(1).values < radius).numpy()
        idx = idx[mapped]
        if len(idx) == 0:
            continue
        best = (f[idx] @ bank.T).argmax(1)
        right += int((torch.linalg.norm(bank_xyz[best] - xyz[idx], dim=1) < radius).sum())
        total += len(idx)
    return 100.0 * right / max(1, total), total


def _main(argv) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--encoders", required=True, help="comma-separated weight files")
    p.add_argument("--families", default="room_plain,lighting_occluders")
    p.add_argument("--scene-seed", type=int, default=7)
    p.add_argument("--height", type=int, default=360)
    p.add_argument("--queries", type=int, default=30)
    p.add_argument("--scene-wide", action="store_true",
                   help="look each query cell up among all mapping frames' cells (see above)")
    p.add_argument("--stride", type=int, default=2, help="--scene-wide: every n-th mapping frame")
    p.add_argument("--radius", type=float, default=0.1, help="--scene-wide: right within this (m)")
    args = p.parse_args(argv)
    torch.set_grad_enabled(False)
    encoders = [(Path(e).name, load_encoder(e)[0]) for e in args.encoders.split(",")]
    print("| scene | query condition | " + " | ".join(n for n, _ in encoders) + " |")
    print("| --- | --- | " + " | ".join("---" for _ in encoders) + " |")
    for fam in args.families.split(","):
        scene = build_family(fam, seed=args.scene_seed, n_test=args.queries, height=args.height)
        mapping: dict = {}
        # the mapping frames are the same under every query condition: one bank per encoder
        banks = [mapping_cells(m, scene, mapping, args.stride) for _, m in encoders] if args.scene_wide else []
        for name, s in query_conditions(scene):
            if args.scene_wide:
                cells = [scene_probe(m, s, b, args.radius) for (_, m), b in zip(encoders, banks)]
            else:
                pairs = render_pairs(s, mapping)
                cells = [probe(m, s, pairs) for _, m in encoders]
            print(f"| {fam} | {name} | " + " | ".join(f"{a:.1f} % of {n}" for a, n in cells) + " |",
                  flush=True)
    return 0


def main(argv=None) -> int:
    return run_main("encoder_probe", _main, argv)


if __name__ == "__main__":
    sys.exit(main())
