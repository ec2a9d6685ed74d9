"""How much does each camera effect change an encoder's features on real photos?

Each effect of `scenes/camera_effects.py` is applied at a fixed strength to real frames; every
feature cell of the degraded image is looked up (cosine) among all cells of the clean image,
and counts as kept when the best cell lies within one cell (8 px) of its own position. No
depth or poses are needed (the two images are pixel-aligned), so this runs on RGB-only
captures. A share well below `none` says the encoder is not invariant to that effect, which is
the precondition for pretraining with it to help; the edge column counts only cells with a
Canny edge, the cells the paper's sampler maps.

    python -m acesel_lab.diagnostics.effect_invariance [--encoder E] \
        [--capture ../shared/real/fox --capture ../shared/real/fern] [--frames 10] [--height 360]
"""
from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from typing import Callable

import numpy as np
import torch

from acesel_ros.cli.common import run_main
from acesel_ros.core.buffer import encode
from acesel_ros.core.config import SamplingConfig
from acesel_ros.core.encoder import STRIDE, load_encoder
from acesel_ros.core.frames import resize_to_height, to_grey
from acesel_ros.core.sampling import canny_pixels
from acesel_ros.data.registry import read_frames

from ..scenes.camera_effects import exposure_ramp, jpeg, motion_blur, vignette


@dataclass(frozen=True)
class Effect:
    name: str
    apply: Callable[[np.ndarray], np.ndarray]


EFFECTS = (
    Effect("none", lambda g: g),
    Effect("shift 4 px (reference)", lambda g: np.roll(g, 4, axis=1)),
    Effect("vignette 0.4", lambda g: vignette(g, 0.4)),
    Effect("exposure ramp 0.75 -> 1.3", lambda g: exposure_ramp(g, 0.75, 1.3)),
    Effect("motion blur 5 px", lambda g: motion_blur(g, 5, 30)),
    Effect("motion blur 11 px", lambda g: motion_blur(g, 11, 30)),
    Effect("JPEG quality 30", lambda g: jpeg(g, 30)),
    Effect("JPEG quality 10", lambda g: jpeg(g, 10)),
)


def kept_cells(clean: torch.Tensor, degraded: torch.Tensor) -> torch.Tensor:
    """C x H x W features of an image and of its degraded copy -> H x W bool: the degraded
    cell's nearest clean cell (cosine) lies within one cell of it."""
    c, h, w = clean.shape
    a = torch.nn.functional.normalize(clean.reshape(c, -1).T.float(), dim=1)
    b = torch.nn.functional.normalize(degraded.reshape(c, -1).T.float(), dim=1)
    best = (b @ a.T).argmax(1)
    own = torch.arange(h * w)
    return ((best // w - own // w).abs() <= 1) & ((best % w - own % w).abs() <= 1)


def edge_cells(grey: np.ndarray, h: int, w: int) -> np.ndarray:
    """H x W bool: the cell's 8 x 8 block holds a Canny edge pixel."""
    edges = canny_pixels(grey, SamplingConfig())[: h * STRIDE, : w * STRIDE]
    pad = np.zeros((h * STRIDE, w * STRIDE), bool)
    pad[: edges.shape[0], : edges.shape[1]] = edges
    return pad.reshape(h, STRIDE, w, STRIDE).any(axis=(1, 3))


def _main(argv) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--encoder", default=None, help="encoder weights (default: the shipped one)")
    p.add_argument("--capture", action="append", default=None,
                   help="a capture any reader reads (repeatable; default ../shared/real/fox and fern)")
    p.add_argument("--frames", type=int, default=10, help="frames per capture, spread over it")
    p.add_argument("--height", type=int, default=360)
    args = p.parse_args(argv)
    captures = args.capture or ["../shared/real/fox", "../shared/real/fern"]
    device = torch.device("cpu")
    encoder, _ = load_encoder(args.encoder, device)
    print("| capture | " + " | ".join(e.name for e in EFFECTS) + " |")
    print("| --- |" + " --- |" * len(EFFECTS))
    for cap in captures:
        frames = read_frames(cap)
        picks = frames[:: max(1, len(frames) // args.frames)][: args.frames]
        kept = {e.name: [0, 0, 0, 0] for e in EFFECTS}  # all kept, all, edge kept, edge
        with torch.no_grad():
            for f in picks:
                grey, _ = resize_to_height(to_grey(f.load_image()), f.K, args.height)
                clean = encode(encoder, grey, device)
                edge = torch.from_numpy(edge_cells(grey, *clean.shape[1:]).reshape(-1))
                for e in EFFECTS:
                    k = kept_cells(clean, encode(encoder, e.apply(grey), device))
                    n = kept[e.name]
                    n[0] += int(k.sum()); n[1] += k.numel()
                    n[2] += int(k[edge].sum()); n[3] += int(edge.sum())
        cells = " | ".join(f"{100 * n[0] / n[1]:.1f} / {100 * n[2] / max(n[3], 1):.1f} %"
                           for n in kept.values())
        print(f"| {cap} ({len(picks)} frames; all / edge cells) | {cells} |", flush=True)
    return 0


def main(argv=None) -> int:
    return run_main("effect_invariance", _main, argv)


if __name__ == "__main__":
    sys.exit(main())
