"""Head training recipes compared at equal training time on one cached buffer.

    python -m acesel_lab.diagnostics.head_recipes --scene SCENE --seconds 170 \
        --recipe wide:head_width=512 --recipe narrow:head_width=256,whiten_dims=128 [--out CSV]
        --recipe fixed:head_width=256,its=2700     # a fixed iteration count instead of --seconds
        --real                                     # a real capture: errors in 0.2 % of its spread

The buffer (attention warm-up + fill, with the base preset's settings) is made once per scene
and kept in --cache, so every recipe trains on the very same samples. Each recipe trains for
--seconds of wall time as the product's time budget does (`train_head(seconds=...)`: the one-cycle
schedule advances with the clock, so the iterations are whatever fits in that time).
Each head is scored on SCENE/test with the product's solver: share within 5 cm / 5 deg and
10 cm / 5 deg, median errors, and the head's batch accuracy (within 10 px) at the end.
"""
from __future__ import annotations

import argparse
import csv
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import load_file, save_file

from acesel_ros.cli.common import run_main, settings
from acesel_ros.cli.evaluate import spread
from acesel_ros.core.buffer import Buffer, encode, fill_buffer
from acesel_lab.presets import preset
from acesel_ros.core.encoder import feature_centres, load_encoder
from acesel_ros.core.frames import resize_to_height, to_grey
from acesel_ros.core.geometry import pose_error
from acesel_ros.core.prepared import prepare
from acesel_ros.core.solver import SolverConfig, solve_pose
from acesel_ros.core import trainer
from acesel_ros.core.trainer import warmup_attention
from acesel_ros.data.ace_layout import read_ace_folder

FIELDS = ("feats", "pix", "frame", "gt", "gt_valid")


def cached_buffer(scene: Path, cache: Path, cfg, encoder, device) -> Buffer:
    path = cache / f"{scene.name}_h{cfg.image_height}_b{cfg.buffer_size}_s{cfg.seed}.safetensors"
    if path.is_file():
        t = load_file(str(path))
        return Buffer(*[t[k] for k in FIELDS])
    frames = [prepare(f, cfg.image_height, cfg.use_depth) for f in read_ace_folder(scene, "train")]
    rng = np.random.default_rng(cfg.seed)
    att = None
    if cfg.needs_attention():
        att, _ = warmup_attention(frames, encoder, cfg, device, rng)
    buf = fill_buffer(frames, encoder, att, cfg, device, rng)
    cache.mkdir(parents=True, exist_ok=True)
    save_file({k: getattr(buf, k).contiguous() for k in FIELDS}, str(path))
    return buf


def scene_buffer(scene: Path, cache: Path, cfg, encoder, device) -> tuple[Buffer, list, np.ndarray]:
    """The scene's cached buffer, its prepared mapping frames, and their mean camera position
    (the head's centre)."""
    buf = cached_buffer(scene, cache, cfg, encoder, device)
    frames = [prepare(f, cfg.image_height, cfg.use_depth) for f in read_ace_folder(scene, "train")]
    return buf, frames, np.mean([f.c2w[:3, 3] for f in frames], 0)


def train_timed(buf: Buffer, frames: list, centre: np.ndarray, cfg, device, seed: int,
                seconds: float | None = None, iterations: int | None = None, new_head=None):
    """The product's `train_head` on the buffer, timed: (head, curve, columns of the result row:
    iterations, ms_per_it, train_s, batch_in10). `new_head`, if given, makes the head instead
    of the trainer's constructor (a lab head, a chosen start)."""
    t = time.perf_counter()
    head, curve = trainer.train_head(buf, frames, centre, cfg, device, np.random.default_rng(seed),
                                     seconds=seconds, iterations=iterations,
                                     new_head=new_head or trainer.new_head)
    train_s = time.perf_counter() - t
    iters = curve[-1][0] + 1
    return head, curve, {"iterations": iters, "ms_per_it": round(1e3 * train_s / iters, 1),
                         "train_s": round(train_s, 1),
                         "batch_in10": round(float(np.mean([c[2] for c in curve[-10:]])), 3)}


@dataclass
class Query:
    """A query image encoded at the map's height: features (C x H x W), their pixels, K, true pose."""
    feats: torch.Tensor
    pix: np.ndarray
    K: np.ndarray
    pose: np.ndarray


def encoded_queries(scene: Path, encoder, height: int, device) -> list[Query]:
    out = []
    for f in read_ace_folder(scene, "test"):
        grey, K = resize_to_height(to_grey(f.load_image()), f.K, height)
        feats = encode(encoder, grey, device)
        out.append(Query(feats, feature_centres(*feats.shape[-2:]).reshape(-1, 2).numpy().astype(np.float64),
                         K, f.pose))
    return out


def pose_shares(queries: list[Query], coords: list[torch.Tensor], solver, cm: float = 0.01) -> dict:
    """Solve each query from its cells' coordinates (M x 3, or a multiple of its cells: several
    coordinates per cell, pooled) and score: shares within 5 cm / 5 deg and 10 cm / 5 deg, medians.
    `cm`: what a centimetre is in the scene's units (a real capture's: 0.2 % of its spread)."""
    errs = []
    for q, xyz in zip(queries, coords):
        pix = np.tile(q.pix, (len(xyz) // len(q.pix), 1))
        r = solve_pose(pix, xyz.numpy().astype(np.float64), q.K, solver)
        errs.append(pose_error(r.pose, q.pose) if r.ok else (np.inf, np.inf))
    rot, tr = np.array(errs).T
    tr_cm = tr / cm
    n = len(errs)
    return {"pct_5cm5deg": round(float(100.0 * np.sum((tr_cm < 5) & (rot < 5)) / n), 2),
            "pct_10cm5deg": round(float(100.0 * np.sum((tr_cm < 10) & (rot < 5)) / n), 2),
            "med_cm": round(float(np.median(tr_cm)), 2), "med_deg": round(float(np.median(rot)), 2)}


def score(head, queries: list[Query], solver, cm: float = 0.01) -> dict:
    with torch.no_grad():
        return pose_shares(queries, [head.predict_map(q.feats).reshape(-1, 3) for q in queries], solver, cm)


def _main(argv) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scene", required=True)
    p.add_argument("--base", default="cpu_wide", help="preset of the buffer and of every recipe")
    p.add_argument("--recipe", action="append", required=True, metavar="NAME:FIELD=V,FIELD=V")
    p.add_argument("--seconds", type=float, required=True, help="training time of every recipe")
    p.add_argument("--seeds", default="0", help="head seeds (comma list), same buffer")
    p.add_argument("--cache", default="runs/head_cache")
    p.add_argument("--out", default=None, help="CSV of the rows (appended)")
    p.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    p.add_argument("--real", action="store_true",
                   help="a real capture in its own units: a cm is 0.2 %% of the mapping cameras' spread "
                        "(5 cm reads as 1 %% of it, 10 cm as 2 %%)")
    args = p.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    device = torch.device("cpu")
    scene = Path(args.scene)
    base = preset(args.base)
    encoder, _ = load_encoder(None, device)
    t0 = time.time()
    buf, frames, centre = scene_buffer(scene, Path(args.cache), base, encoder, device)
    print(f"buffer {len(buf)} ({time.time() - t0:.0f} s)", flush=True)
    queries = encoded_queries(scene, encoder, base.image_height, device)
    cm = 0.002 * spread([f.c2w for f in frames]) if args.real else 0.01
    recipes = []
    for spec in args.recipe:
        name, _, fields = spec.partition(":")
        items = [f for f in fields.split(",") if f]
        its = [int(f.split("=", 1)[1]) for f in items if f.startswith("its=")]
        over = settings(argparse.Namespace(set=[f for f in items if not f.startswith("its=")]))
        recipes.append((name, over, its[0] if its else None))
    for seed in [int(s) for s in args.seeds.split(",")]:
        for name, over, its in recipes:
            cfg = preset(args.base, **over, epochs=1e9)
            head, _, fit = train_timed(buf, frames, centre, cfg, device, seed,
                                       seconds=None if its else args.seconds, iterations=its)
            row = {"scene": scene.name, "recipe": name, "settings": ",".join(f"{k}={v}" for k, v in over.items()),
                   "seed": seed, **fit, **score(head, queries, SolverConfig(), cm)}
            report(row, args.out)
    return 0


def report(row: dict, out: str | None) -> None:
    """Print a result row as key=value pairs and append it to the CSV `out` (if given; the
    header is written with the first row)."""
    print(" ".join(f"{k}={v}" for k, v in row.items()), flush=True)
    if not out:
        return
    path = Path(out)
    new = not path.is_file()
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("a", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(row))
        if new:
            w.writeheader()
        w.writerow(row)


def main(argv=None) -> int:
    return run_main("head_recipes", _main, argv)


if __name__ == "__main__":
    sys.exit(main())
