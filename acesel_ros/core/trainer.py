"""Mapping: frames with poses -> a map file (attention, heads, metadata).

Steps: prepare frames at the model height; where they carry no depth and the config asks,
recover their depth from the poses (`core/pose_depth.py`); (attention strategies) a short joint warm-up
of the spatial attention network with a throw-away head on whole feature maps (see
docs/method.md); fill the buffer by the sampling strategy; train one head per region
(`heads` > 1 clusters frames by camera position) with AdamW and a one-cycle schedule
under the reprojection loss (+ 3-D loss where depth is known or recovered); build the scene memory where
the config asks for one (`core/memory_build.py`); write the map atomically.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Optional

import numpy as np
import torch

from .attention import SpatialAttention
from .buffer import Buffer, encode, fill_buffer
from .clustering import kmeans
from .config import MappingConfig
from .encoder import CHANNELS, feature_centres, load_encoder, resolve_device
from .errors import InputError
from .frames import Frame
from .head import RegressionHead
from .loss import per_prediction_loss, reprojection_loss
from .mapcheck import MAP_FORMAT
from .maplayout import attention_tensors, head_tensors
from .memory_build import scene_memory
from .pose_depth import recover_depth
from .prepared import PreparedFrame, backproject, prepare, w2c_of
from .schedule_record import fixed_schedule
from .whitening import Whitening, fit_whitening, fold_into_linear


def attention_target(per_cell: torch.Tensor, unknown_hard: torch.Tensor | None = None) -> torch.Tensor:
    """The per-cell cost the attention minimises: the cell's loss, normalised by its mean.

    Where the image has depth, a cell with a known coordinate pays the 3-D loss on top of the
    reprojection loss and a cell without one (sky, holes) does not, so by loss alone such cells
    look easy; the edge intersection of `attention_edge` removes them (docs/method.md).
    Where the depth was recovered from the poses, the cells without one are those the sweep
    could not place (plain walls, occlusions, sky): `unknown_hard` marks them, and they cost
    as much as the image's hardest cell."""
    if unknown_hard is not None and bool(unknown_hard.any()) and bool((~unknown_hard).any()):
        per_cell = torch.where(unknown_hard, per_cell.max(), per_cell)
    return per_cell / per_cell.mean().clamp(min=1e-6)


def warmup_attention(frames: list[PreparedFrame], encoder, cfg: MappingConfig, device,
                     rng: np.random.Generator, progress: bool = True,
                     recovered: bool = False) -> tuple[SpatialAttention, list]:
    """Train the attention network jointly with a small throw-away head on whole maps.

    Per cell the head's loss l_p is computed on the enhanced features; the head minimises
    mean(l); the attention minimises sum_p a_p * l_p / mean(l) - lambda * H(a) (l detached),
    whose optimum is a_p proportional to exp(-l_p / (lambda * mean l)): attention goes to
    cells whose coordinates can be learned (textured, stable) and away from featureless ones.
    """
    from tqdm import tqdm

    att = SpatialAttention().to(device)
    centre = np.mean([f.c2w[:3, 3] for f in frames], 0)
    head = RegressionHead(width=128, blocks=0, centre=centre).to(device)
    opt = torch.optim.AdamW([*att.parameters(), *head.parameters()], lr=1e-3)
    pick = rng.permutation(len(frames))[: min(len(frames), 24)]
    cache = {}
    for i in pick:
        pf = frames[i]
        feats = encode(encoder, pf.grey, device)
        c, hf, wf = feats.shape
        pix = feature_centres(hf, wf).reshape(-1, 2).numpy()
        gt, gtv = (backproject(pix, pf.depth, pf.K, pf.c2w) if pf.depth is not None
                   else (np.zeros((len(pix), 3), np.float32), np.zeros(len(pix), bool)))
        cache[i] = (feats, torch.from_numpy(pix).to(device), torch.from_numpy(gt).to(device),
                    torch.from_numpy(gtv).to(device))
    curve = []
    n = cfg.attention_iterations
    for it in tqdm(range(n), desc="attention", disable=not progress, leave=False):
        total = 0.0
        opt.zero_grad(set_to_none=True)
        for i in rng.choice(pick, min(cfg.attention_images, len(pick)), replace=False):
            feats, pix, gt, gtv = cache[int(i)]
            pf = frames[int(i)]
            scores, enhanced = att(feats[None])
            c, hf, wf = feats.shape
            pred = head(enhanced[0].reshape(c, -1).T)
            m = len(pix)
            K = torch.as_tensor(pf.K, dtype=torch.float32, device=device).expand(m, 3, 3)
            w2c = torch.as_tensor(w2c_of(pf), dtype=torch.float32, device=device).expand(m, 3, 4)
            per_cell = per_prediction_loss(pred, pix, K, w2c, it / max(1, n), cfg.loss, gt, gtv)[0]
            a = (scores[0] / scores[0].sum()).reshape(-1)
            lnorm = attention_target(per_cell.detach(), ~gtv if recovered else None)
            entropy = -(a * torch.log(a + 1e-12)).sum()
            loss = per_cell.mean() + (a * lnorm).sum() - cfg.attention_entropy * entropy
            loss.backward()
            total += per_cell.mean().item()
        opt.step()
        curve.append(total / max(1, cfg.attention_images))
    att.eval().requires_grad_(False)
    return att, curve


def epoch_iterations(n: int, cfg: MappingConfig) -> int:
    """Iterations that make `epochs` passes over an n-feature buffer (the batch shrinks to n)."""
    return max(1, int(cfg.epochs * n / max(1, min(cfg.batch_size, n))))


def head_iterations(n: int, cfg: MappingConfig) -> int:
    """Head iterations on an n-feature buffer: `epochs` passes over it, at most `max_iterations`
    (0 = no cap). So `max_iterations` only counts where the buffer holds enough epochs' worth."""
    iters = epoch_iterations(n, cfg)
    return min(iters, cfg.max_iterations) if cfg.max_iterations else iters


@dataclass
class HeadData:
    """A buffer as the head's training loop reads it, on the training device: the features
    (whitened if the config says so), pixels, frame indices, ground truth, each frame's K and
    world-to-camera."""
    feats: torch.Tensor
    white: Whitening | None
    channels: int  # the encoder's feature size (the finished head's input)
    pix: torch.Tensor
    frame: torch.Tensor
    gt: torch.Tensor
    gt_valid: torch.Tensor
    Ks: torch.Tensor
    w2cs: torch.Tensor

    @classmethod
    def build(cls, buf: Buffer, frames: list[PreparedFrame], cfg: MappingConfig, device,
              rng: np.random.Generator) -> "HeadData":
        white = fit_whitening(buf.feats, cfg.whiten_dims, rng) if cfg.whiten_dims else None
        feats = buf.feats.to(device)
        return cls(white.apply(feats).half() if white else feats, white, int(buf.feats.shape[1]),
                   buf.pix.to(device), buf.frame.to(device), buf.gt.to(device), buf.gt_valid.to(device),
                   torch.as_tensor(np.stack([f.K for f in frames]), dtype=torch.float32, device=device),
                   torch.as_tensor(np.stack([w2c_of(f) for f in frames]), dtype=torch.float32, device=device))

    def __len__(self) -> int:
        return int(self.feats.shape[0])


def fit(data: HeadData, head: RegressionHead, cfg: MappingConfig, iters: int, progress: bool,
        desc: str, stamps: list | None = None, seconds: float | None = None,
        clock=time.perf_counter) -> list:
    """The training loop: AdamW, one-cycle schedule over `iters`; the curve of (iter, loss, in10).

    With `seconds`, the schedule also advances with the clock: after each iteration it moves
    to at least the share of `seconds` that has passed, so training ends on time however the
    machine's speed changes (another process starting, a slower phase) and never runs past
    `iters`; on a machine as fast as planned both agree. `stamps`, if given, receives
    the clock's time after each iteration."""
    from tqdm import tqdm

    n, device = len(data), data.feats.device
    bs = min(cfg.batch_size, n)
    opt = torch.optim.AdamW(head.parameters(), lr=cfg.lr_min)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=cfg.lr_max, total_steps=iters,
                                                div_factor=cfg.lr_max / cfg.lr_min, pct_start=0.25)
    use_gt = bool(data.gt_valid.any())  # the input's depth, or depth recovered from the poses
    curve = []
    order = torch.randperm(n, device=device)
    pos = 0
    start = clock()
    bar = tqdm(total=iters, desc=desc, disable=not progress, leave=False, unit="it")
    it = step = 0  # iterations trained; position in the schedule (step >= it)
    while step < iters:
        if pos + bs > n:
            order, pos = torch.randperm(n, device=device), 0
        b = order[pos:pos + bs]
        pos += bs
        fi = data.frame[b]
        pred = head(data.feats[b].float())
        loss, st = reprojection_loss(pred, data.pix[b], data.Ks[fi], data.w2cs[fi], step / iters, cfg.loss,
                                     data.gt[b] if use_gt else None, data.gt_valid[b] if use_gt else None)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if stamps is not None and data.feats.device.type == "cuda":
            torch.cuda.synchronize()
        now = clock()
        target = step + 1
        if seconds is not None:
            target = max(target, math.ceil(iters * (now - start) / max(seconds, 1e-9)))
        target = min(target, iters)
        bar.update(target - step)
        if step < target:  # OneCycleLR's rate is a closed form of its position: jump there at once
            sched.last_epoch = target - 1
            sched.step()
            step = target
        if it % 10 == 0 or step == iters:
            curve.append((it, loss.item(), st["inlier10"]))
            bar.set_postfix(loss=f"{loss.item():.2f}", in10=f"{st['inlier10']:.2f}")
        it += 1
        if stamps is not None:
            stamps.append(now)
    bar.close()
    return curve


def new_head(data: HeadData, centre: np.ndarray, cfg: MappingConfig) -> RegressionHead:
    """The head `train_head` trains unless given another constructor: the configured width and
    blocks, on the features as `data` holds them (whitened or raw), centred on `centre`."""
    return RegressionHead(in_channels=data.white.dims if data.white else data.channels, width=cfg.head_width,
                          blocks=cfg.head_blocks, centre=centre).to(data.feats.device)


# how train_head makes the head it trains: new_head's signature (a lab head, a chosen start)
HeadFactory = Callable[[HeadData, np.ndarray, MappingConfig], RegressionHead]

PROBE_ITERATIONS = 8  # timed iterations of the head-speed probe (the budgeted fill's epoch rule)
SAVE_RESERVE_S = 3.0  # of a time budget, kept for writing the map
DEPTH_SHARE = 0.5  # of a time budget, the most depth recovery may take (later frames get none)
MEMORY_RESERVE_S = 6.0  # and for building the scene memory, where there is one
TRIANGULATION_RESERVE_S = 4.0  # and more for it where the input has no depth (its rows are triangulated)
PLOTS_RESERVE_S = 8.0  # and for the training-curve and sampling-overlay plots


def iteration_seconds(data: HeadData, centre: np.ndarray, cfg: MappingConfig,
                      new_head: HeadFactory = new_head, clock=time.perf_counter) -> float:
    """Wall time of one training iteration on this machine: the mean over PROBE_ITERATIONS
    iterations of a throw-away head, after its first two (the optimiser's state is allocated
    then, and they run slower than the rest)."""
    stamps: list = []
    fit(data, new_head(data, centre, cfg), cfg, PROBE_ITERATIONS + 2, False, "probe", stamps, clock=clock)
    return (stamps[-1] - stamps[1]) / PROBE_ITERATIONS


def train_head(buf: Buffer, frames: list[PreparedFrame], centre: np.ndarray, cfg: MappingConfig,
               device, rng: np.random.Generator, progress: bool = True, desc: str = "head",
               iterations: int | None = None, seconds: float | None = None, clock=time.perf_counter,
               new_head: HeadFactory = new_head):
    """Train one regression head on a buffer; returns (head, curve list of (iter, loss, inlier10)).

    `iterations` replaces the count the config implies (`head_iterations`). `seconds` instead
    trains for that wall time, preparation included: the one-cycle schedule spans at most
    `epochs` passes over the buffer (`epoch_iterations`) and advances with the clock (`fit`),
    so the head trains as many iterations as fit on this machine, however fast it is or turns
    out to be, and a machine fast enough for the whole schedule stops there rather than overfit.
    A whitened head is folded back to take raw features. `new_head(data, centre, cfg)` makes
    the head that trains (default: the configured one)."""
    from tqdm import tqdm

    t0 = clock()
    seed = int(rng.integers(1 << 31))
    data = HeadData.build(buf, frames, cfg, device, rng)
    if seconds is not None:
        iterations = epoch_iterations(len(data), cfg)
    iters = max(1, int(iterations)) if iterations is not None else head_iterations(len(data), cfg)
    left = None if seconds is None else max(0.0, seconds - (clock() - t0))
    if left is not None and progress:
        tqdm.write(f"{desc}: batches of {min(cfg.batch_size, len(data))} for the {left:.0f} s left, "
                   f"a schedule of at most {iters} iterations ({cfg.epochs:g} passes over the buffer)")
    torch.manual_seed(seed)
    head = new_head(data, centre, cfg)
    curve = fit(data, head, cfg, iters, progress, desc, seconds=left, clock=clock)
    if data.white is not None:
        head.inp = fold_into_linear(head.inp, data.white, data.channels)
    head.eval().requires_grad_(False)
    return head, curve


def head_samples_per_s(frames: list[PreparedFrame], cfg: MappingConfig, device,
                       new_head: HeadFactory = new_head, clock=time.perf_counter) -> float:
    """Training samples per second of the configured head on this machine, measured before the
    buffer exists on random features (the cost of an iteration does not depend on them)."""
    n = 4 * cfg.batch_size
    g = torch.Generator().manual_seed(0)
    dummy = Buffer(feats=torch.rand(n, CHANNELS, generator=g).half(), pix=torch.rand(n, 2, generator=g),
                   frame=torch.zeros(n, dtype=torch.int64), gt=torch.zeros(n, 3),
                   gt_valid=torch.zeros(n, dtype=torch.bool))
    data = HeadData.build(dummy, frames[:1], cfg, device, np.random.default_rng(0))
    return cfg.batch_size / max(iteration_seconds(data, np.zeros(3), cfg, new_head, clock), 1e-9)


def fill_stop(deadline: float, head_rate: float, cfg: MappingConfig, clock=time.time):
    """When a time-budgeted fill stops: once `fill_share` of the time left at its start has
    passed, or once the head could no longer pass over the buffer `min_epochs` times in the
    time then left (at `head_rate` samples per second), whichever comes first. A scene whose
    frames give many cells fills fast and would otherwise leave the head too little time."""
    start = clock()
    until = start + cfg.fill_share * max(0.0, deadline - start)

    def stop(have: int) -> bool:
        now = clock()
        return now > until or have * cfg.min_epochs > (deadline - now) * head_rate
    return stop


@dataclass
class TrainedParts:
    """What the scene memory is built from, after the heads trained (for studies of the memory
    that build it again in other ways: `train_map`'s `on_trained`)."""
    buffer: Buffer
    heads: list[RegressionHead]
    labels: np.ndarray  # frame -> head
    frames: list[PreparedFrame]
    config: MappingConfig


def train_map(frames: list[Frame], output, config: MappingConfig, progress: bool = True,
              encoder_path=None, plots_dir=None, new_head: HeadFactory = new_head,
              clock=time.perf_counter,
              on_trained: Optional[Callable[[TrainedParts], None]] = None) -> dict:
    """Train a map from posed frames and write it to `output` (atomically). Returns a summary.

    `new_head` makes each head (`train_head`); `clock` (seconds) times the run and, with a
    budget (`minutes`), is the clock the budget is kept on; `on_trained` is handed the buffer,
    heads and frames before the memory is built."""
    from . import mapfile, plots

    t0 = clock()
    if len(frames) < 2:
        raise InputError(f"mapping needs at least 2 posed frames, got {len(frames)}")
    device = resolve_device(config.device)
    rng = np.random.default_rng(config.seed)
    torch.manual_seed(config.seed)
    encoder, enc_sha = load_encoder(encoder_path, device)
    prepared = [prepare(f, config.image_height, config.use_depth) for f in frames]
    has_depth = any(p.depth is not None for p in prepared)
    recovered = None
    if config.pose_depth.enabled and not has_depth:
        stop = t0 + DEPTH_SHARE * 60.0 * config.minutes if config.minutes > 0 else None
        recovered = recover_depth(prepared, encoder, device, config.pose_depth, rng, progress,
                                  clock, stop_at=stop)
        for p, d in zip(prepared, recovered.depths):
            p.depth = d
    att, att_curve = None, []
    t_att = clock()
    if config.needs_attention():
        att, att_curve = warmup_attention(prepared, encoder, config, device, rng, progress, recovered is not None)
    t_buf = clock()
    reserve = (SAVE_RESERVE_S + (PLOTS_RESERVE_S if plots_dir is not None else 0.0)
               + (MEMORY_RESERVE_S if config.memory_rows > 0 else 0.0)
               + (TRIANGULATION_RESERVE_S if config.memory_rows > 0 and not has_depth else 0.0))
    deadline = t0 + 60.0 * config.minutes - reserve if config.minutes > 0 else None
    stop, desc = None, "buffer"
    if deadline is not None:
        rate = head_samples_per_s(prepared, config, device, new_head, clock)
        stop = fill_stop(deadline, rate, config, clock)
        desc = f"buffer (at most {config.fill_share * max(0.0, deadline - clock()):.0f} s)"
    buf = fill_buffer(prepared, encoder, att, config, device, rng, progress, stop=stop, desc=desc)
    t_head = clock()
    positions = np.stack([p.c2w[:3, 3] for p in prepared])
    k = min(config.heads, len(prepared))
    if k > 1:
        cluster_centres, labels = kmeans(positions, k, rng)
    else:
        cluster_centres, labels = positions.mean(0, keepdims=True), np.zeros(len(prepared), int)
    tensors, heads_meta, curves, heads = {}, [], [], []
    for j in range(k):
        frame_ids = np.nonzero(labels == j)[0]
        keep = torch.from_numpy(np.isin(buf.frame.numpy(), frame_ids))
        sub = buf.subset(keep)
        if len(sub) == 0:
            raise InputError(f"head {j}: no training features (all images featureless for "
                             f"sampling strategy {config.sampling.strategy}?)")
        centre = positions[frame_ids].mean(0)
        seconds = None if deadline is None else (deadline - clock()) / (k - j)  # this head's share
        head, curve = train_head(sub, prepared, centre, config, device, rng, progress,
                                 desc=f"head {j + 1}/{k}", seconds=seconds, clock=clock, new_head=new_head)
        curves.append(curve)
        heads.append(head)
        tensors.update(head_tensors(head, j))
        heads_meta.append({"centre": centre.tolist(), "frames": int(len(frame_ids)), "buffer": int(len(sub)),
                           "iterations": curve[-1][0] + 1,  # the curve always logs the last one
                           "final_loss": curve[-1][1], "final_inlier10": curve[-1][2]})
    if att is not None:
        tensors.update(attention_tensors(att))
    if on_trained is not None:
        on_trained(TrainedParts(buf, heads, labels, prepared, config))
    t_mem = clock()
    memory, memory_labels = None, None
    if config.memory_rows > 0:
        built = scene_memory(buf, heads, labels, prepared, config, rng)
        memory = built.memory
        tensors.update(memory.tensors())
        memory_labels = {"depth": built.depth_rows, "triangulated": built.triangulated_rows,
                         "head": built.head_rows}
    summary = {
        "frames": len(prepared), "with_depth": bool(has_depth), "buffer": int(len(buf)),
        "threads": torch.get_num_threads(), "seed": config.seed,
        "pose_depth": recovered.summary() if recovered else None,
        "budget_s": round(60.0 * config.minutes, 1) if config.minutes > 0 else None,
        "memory_rows": memory.rows if memory else 0,
        "memory_labels": memory_labels,
        "heads": heads_meta, "time_s": {"attention": round(t_buf - t_att, 1),
                                        "buffer": round(t_head - t_buf, 1),
                                        "pose_depth": round(recovered.seconds, 1) if recovered else 0.0,
                                        "heads": round(t_mem - t_head, 1),
                                        "memory": round(clock() - t_mem, 1),
                                        "total": round(clock() - t0, 1)}}
    if config.minutes > 0:  # what the budget reached, as a schedule that makes it again
        summary["fixed_schedule"] = fixed_schedule(summary, config)
    meta = {"format": MAP_FORMAT, "encoder_sha256": enc_sha, "encoder_arch": encoder.arch,
            "image_height": config.image_height, "head_width": config.head_width,
            "head_blocks": config.head_blocks, "num_heads": k,
            "memory_rows": memory.rows if memory else 0, "memory_dims": memory.dims if memory else 0,
            "cluster_centres": cluster_centres.tolist(), "config": config.to_dict(),
            "summary": summary}
    mapfile.save_map(output, tensors, meta)
    summary["map_bytes"] = Path(output).stat().st_size
    if plots_dir is not None:
        plots.training_curves(curves, att_curve, Path(plots_dir) / "training_curve.png")
        plots.sampling_overlays(plots.overlay_frames(prepared, config), encoder, att, config, device,
                                Path(plots_dir) / "sampling_overlay.png")
    return summary
