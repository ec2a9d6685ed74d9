"""acesel-pretrain: train the scene-agnostic encoder on rendered multi-view rooms.

Objective: dense InfoNCE on exact correspondences. For a pair of views of one room, the
feature of a cell in view A must be closer to the feature at the pixel of view B that sees
the same surface point than to the features of B at every other sampled point. Views
differ in position, orientation, intrinsics and lighting, so what is rewarded is a
descriptor that is distinctive per surface point and stable across viewpoint and light,
which is what a scene coordinate head needs (docs/encoder.md gives the reasoning).
`--soft-sigma S` spreads each point's target over the sampled points within a few S of
it in 3-D, so that neighbouring surface points are not pushed apart (docs/encoder.md).

Resumable: `OUT/ckpt.pt` (tensors only, loaded with weights_only=True) is written every
`--ckpt-every` steps; rerunning the same command continues. `--export` writes the
weights as safetensors for shipping.
"""
from __future__ import annotations

import argparse
import csv
import math
import sys
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from acesel_ros.cli.common import run_main
from acesel_ros.core.atomic import atomic_path
from acesel_ros.core.encoder import FastEncoder, feature_centres, normalise_grey, resolve_device, save_encoder
from acesel_ros.core.errors import InputError
from acesel_ros.core.plots import save_figure

from .scenes.camera_effects import camera_effects
from .scenes.pairs import correspondences, load_or_render, photometric_augment

VAL_SEED0 = 100_000


def parse_args(argv):
    p = argparse.ArgumentParser(prog="acesel-pretrain", description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default="runs/pretrain", help="run folder (checkpoints, logs, cache)")
    p.add_argument("--steps", type=int, default=20000, help="total optimisation steps")
    p.add_argument("--minutes", type=float, default=0.0, help="stop after this wall time (0 = no limit)")
    p.add_argument("--scenes", type=int, default=400, help="number of training rooms")
    p.add_argument("--views", type=int, default=12, help="views rendered per room")
    p.add_argument("--height", type=int, default=192)
    p.add_argument("--width", type=int, default=256)
    p.add_argument("--pairs", type=int, default=6, help="view pairs per step")
    p.add_argument("--points", type=int, default=384, help="correspondences per pair")
    p.add_argument("--temperature", type=float, default=0.07)
    p.add_argument("--soft-sigma", type=float, default=0.0,
                   help="metres; > 0 makes InfoNCE's targets soft: each point's target is spread "
                        "over the sampled points by a Gaussian of their 3-D distance, so that "
                        "neighbouring surface points are not pushed apart (0 = one-hot targets)")
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--ckpt-every", type=int, default=100)
    p.add_argument("--device", default="auto")
    p.add_argument("--threads", type=int, default=0, help="torch CPU threads (0 = default)")
    p.add_argument("--export", default="", help="write the final weights here (safetensors)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--textures", default="skimage", choices=["skimage", "packages"],
                   help="photographs of the training rooms: scikit-image's pretraining pool, or that "
                        "plus the Debian packages' images (scripts/install_textures.sh)")
    p.add_argument("--init", default="",
                   help="start from these encoder weights (safetensors) with a fresh schedule, "
                        "instead of a random init (ignored when OUT/ckpt.pt exists)")
    p.add_argument("--camera-effects", type=float, default=0.0, metavar="P",
                   help="after the photometric jitter, apply each camera effect (vignetting, "
                        "exposure ramp, motion blur, JPEG; scenes/camera_effects.py) with this "
                        "probability (0 = off)")
    return p.parse_args(argv)


def sample_pair(scene: dict, rng: np.random.Generator, n: int):
    nv = scene["images"].shape[0]
    for _ in range(20):
        a, b = rng.choice(nv, 2, replace=False)
        cells, pix, world = correspondences(scene, a, b, n, rng, with_world=True)
        if len(cells) >= min(48, n):
            return a, b, cells, pix, world
    return None


def soft_targets(world: torch.Tensor, sigma: float) -> torch.Tensor:
    """Row-stochastic targets over the sampled points: w_ij ~ exp(-|X_i - X_j|^2 / (2 sigma^2))."""
    d2 = torch.cdist(world, world).square()
    return torch.softmax(-d2 / (2 * sigma ** 2), dim=1)


def pair_loss(fa: torch.Tensor, fb: torch.Tensor, cells: torch.Tensor, pix: torch.Tensor, temp: float,
              world: torch.Tensor | None = None, sigma: float = 0.0):
    """Symmetric InfoNCE between A's cells and B's bilinearly sampled features; returns (loss, acc).

    With `world` (m x 3, the points' 3-D positions) and `sigma` > 0 the targets are soft
    (`soft_targets`); top-1 accuracy still counts the exact point only."""
    c, hf, wf = fb.shape
    da = fa[:, cells[:, 0], cells[:, 1]].T  # m x C
    gx = (pix[:, 0] - 3.5) / 8.0  # pixel -> feature index (cell centre 8j + 3.5)
    gy = (pix[:, 1] - 3.5) / 8.0
    grid = torch.stack([(gx + 0.5) / wf * 2 - 1, (gy + 0.5) / hf * 2 - 1], -1)[None, None]
    db = F.grid_sample(fb[None], grid, align_corners=False, mode="bilinear")[0, :, 0].T
    da, db = F.normalize(da, dim=1), F.normalize(db, dim=1)
    logits = da @ db.T / temp
    index = torch.arange(len(da), device=da.device)
    # soft targets come from symmetric distances, so the same targets serve both directions
    target = soft_targets(world, sigma) if sigma > 0 and world is not None else index
    loss = 0.5 * (F.cross_entropy(logits, target) + F.cross_entropy(logits.T, target))
    acc = (logits.argmax(1) == index).float().mean()
    return loss, acc


def nn_match_accuracy(fa: torch.Tensor, fb: torch.Tensor, cells: torch.Tensor, pix: torch.Tensor,
                      radius: float = 8.0) -> float:
    """Fraction of A's cells whose most similar cell among *all* of B's lies within `radius` px
    of where the same surface point truly is in B (`pix`, x y). A harder test than InfoNCE's
    top-1 among the sampled points: every cell of B competes."""
    c, hf, wf = fb.shape
    da = F.normalize(fa[:, cells[:, 0], cells[:, 1]].T, dim=1)  # m x C
    db = F.normalize(fb.reshape(c, -1), dim=0)  # C x (hf wf)
    best = (da @ db).argmax(1)
    centres = feature_centres(hf, wf).reshape(-1, 2).to(best.device)[best]
    return float(((centres - pix.float()).norm(dim=1) <= radius).float().mean())


def batch_loss(model, scenes, rng, args, device, augment=True):
    imgs, metas = [], []
    for scene in scenes:
        got = sample_pair(scene, rng, args.points)
        if got is None:
            continue
        a, b, cells, pix, world = got
        ia, ib = scene["images"][a], scene["images"][b]
        if augment:
            ia, ib = photometric_augment(ia, rng), photometric_augment(ib, rng)
            if args.camera_effects > 0:
                ia, ib = (camera_effects(ia, rng, args.camera_effects),
                          camera_effects(ib, rng, args.camera_effects))
        imgs += [ia, ib]
        metas.append((torch.from_numpy(cells).long().to(device), torch.from_numpy(pix).to(device),
                      torch.from_numpy(world).to(device)))
    if not metas:
        return None
    x = normalise_grey(torch.from_numpy(np.stack(imgs))[:, None].to(device))
    feats = model(x)
    losses, accs = [], []
    for k, (cells, pix, world) in enumerate(metas):
        loss, acc = pair_loss(feats[2 * k], feats[2 * k + 1], cells, pix, args.temperature, world,
                              args.soft_sigma)
        losses.append(loss)
        accs.append(acc)
    return torch.stack(losses).mean(), torch.stack(accs).mean()


def plot_curve(log_path: Path, png: Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = list(csv.DictReader(open(log_path)))
    if not rows:
        return
    step = [int(r["step"]) for r in rows]
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.5))
    ax[0].plot(step, [float(r["loss"]) for r in rows], label="train")
    ax[0].plot(step, [float(r["val_loss"]) for r in rows], label="held-out rooms")
    ax[0].set_title("InfoNCE loss")
    ax[0].legend()
    ax[1].plot(step, [float(r["acc"]) for r in rows], label="train")
    ax[1].plot(step, [float(r["val_acc"]) for r in rows], label="held-out rooms")
    ax[1].set_title("top-1 match accuracy (1 of ~N points)")
    ax[1].legend()
    for a in ax:
        a.set_xlabel("step")
    fig.tight_layout()
    save_figure(fig, png)
    plt.close(fig)


def card(args, step: int, t0: float) -> dict:
    """Metadata stored with exported weights (what made them)."""
    return {"steps": step, "wall_min": round((time.time() - t0) / 60, 1),
            "objective": "dense InfoNCE on rendered correspondences"
                         + (f", soft targets sigma {args.soft_sigma} m" if args.soft_sigma > 0 else ""),
            "textures": args.textures, "camera_effects": args.camera_effects,
            "init": Path(args.init).name if args.init else "random", "rooms": args.scenes}


def _main(argv) -> int:
    return run(parse_args(argv))


def main(argv=None) -> int:
    return run_main("acesel-pretrain", _main, argv)


def run(args) -> int:
    from tqdm import tqdm

    if args.threads:
        torch.set_num_threads(args.threads)
    device = resolve_device(args.device)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cache = out / "cache"
    torch.manual_seed(args.seed)
    pool = "pretrain" if args.textures == "skimage" else "packages"
    if pool == "packages":
        from .scenes.texture_packages import PACKAGES, available

        if not available():
            raise InputError("--textures packages: no images found under /usr/share/backgrounds, "
                             "/usr/share/wallpapers or /usr/share/games/openarena; install "
                             f"{', '.join(PACKAGES)} (scripts/install_textures.sh)")
        print(f"textures: {len(available())} package images + scikit-image's pretraining pool")
    model = FastEncoder().to(device)
    ckpt = out / "ckpt.pt"
    if args.init and not ckpt.is_file():
        from acesel_ros.core.encoder import load_encoder

        init = load_encoder(args.init, "cpu")[0]
        if not isinstance(init, FastEncoder):
            raise InputError(f"--init {args.init}: not a FastEncoder ({type(init).__name__})")
        model.load_state_dict(init.state_dict())
        print(f"initialised from {args.init}")
    opt = torch.optim.AdamW(model.parameters(), lr=args.lr, weight_decay=1e-4)
    step, wall = 0, 0.0
    if ckpt.is_file():
        state = torch.load(ckpt, map_location=device, weights_only=True)
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["opt"])
        step, wall = int(state["step"]), float(state["wall"])
        print(f"resumed from {ckpt} at step {step} ({wall / 60:.1f} min so far)")
    rng = np.random.default_rng(args.seed + step)
    val_scenes = [load_or_render(cache, VAL_SEED0 + i, 6, args.height, args.width, "held_out")
                  for i in range(4)]
    scenes: dict[int, dict] = {}
    log_path = out / "log.csv"
    new_log = not log_path.is_file()
    logf = open(log_path, "a", newline="")
    writer = csv.writer(logf)
    if new_log:
        writer.writerow(["step", "loss", "acc", "val_loss", "val_acc", "wall_min"])
    t0 = time.time() - wall
    run_start = time.time()
    bar = tqdm(total=args.steps, initial=step, desc="pretrain", unit="step")
    run_loss, run_acc = [], []
    misses = 0
    while step < args.steps:
        if args.minutes and time.time() - run_start > args.minutes * 60:
            break
        # grow the scene pool by one room per step until full, then reuse the cache
        if len(scenes) < args.scenes:
            sid = len(scenes)
            scenes[sid] = load_or_render(cache, sid, args.views, args.height, args.width, pool)
        chosen = [scenes[int(i)] for i in rng.choice(len(scenes), args.pairs, replace=True)]
        lr = args.lr * 0.5 * (1 + math.cos(math.pi * min(1.0, step / args.steps)))
        lr *= min(1.0, (step + 1) / 200)  # warm-up
        for g in opt.param_groups:
            g["lr"] = lr
        model.train()
        got = batch_loss(model, chosen, rng, args, device)
        if got is None:  # no pair of these rooms overlapped enough: draw other rooms
            misses += 1
            if misses > 50:
                raise InputError("no view pair with min(48, --points) correspondences in 50 draws; "
                                 "raise --height/--width or --views")
            continue
        misses = 0
        loss, acc = got
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        step += 1
        run_loss.append(loss.item())
        run_acc.append(acc.item())
        bar.update(1)
        bar.set_postfix(loss=f"{np.mean(run_loss[-20:]):.3f}", acc=f"{np.mean(run_acc[-20:]):.2f}",
                        rooms=len(scenes))
        if step % args.ckpt_every == 0 or step == args.steps:
            model.eval()
            with torch.no_grad():
                vrng = np.random.default_rng(12345)
                vals = [batch_loss(model, val_scenes, vrng, args, device, augment=False) for _ in range(2)]
                vals = [v for v in vals if v is not None] or [(torch.tensor(float("nan")),) * 2]
                vl, va = zip(*vals)
            writer.writerow([step, f"{np.mean(run_loss):.4f}", f"{np.mean(run_acc):.4f}",
                             f"{torch.stack(vl).mean():.4f}", f"{torch.stack(va).mean():.4f}",
                             f"{(time.time() - t0) / 60:.2f}"])
            logf.flush()
            run_loss, run_acc = [], []
            with atomic_path(ckpt) as tmp:
                torch.save({"model": model.state_dict(), "opt": opt.state_dict(), "step": step,
                            "wall": time.time() - t0}, tmp)
            save_encoder(model.cpu(), out / "encoder_latest.safetensors", card(args, step, t0))
            model.to(device)
            plot_curve(log_path, out / "curve.png")
    bar.close()
    logf.close()
    model.eval()
    if args.export:
        save_encoder(model.cpu(), args.export, card(args, step, t0))
    print(f"pretrain: {step} steps, {(time.time() - t0) / 60:.1f} min in all; log {log_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
