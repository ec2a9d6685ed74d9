"""Does a camera effect on the query images move a map's accuracy on real photos?

Each effect of `scenes/camera_effects.py`, at fixed strengths, is applied to every query image
(to its grey conversion; white balance to the colour image) of an ACE-layout folder (for a real
capture, one exported with `acesel-export --holdout-every`), and the map localizes the degraded
queries. An effect that costs accuracy here is one the
encoder and head are not robust to, so pretraining or mapping with it may help; one that costs
nothing need not be modelled. Scored as `minutes_curve` scores (real captures in per cent of the
mapping cameras' spread unless --metric).

    python -m acesel_lab.diagnostics.query_effects --map MAP --scene runs/real/fox [--metric] [--encoder E]
"""
from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from acesel_ros.cli.common import run_main
from acesel_ros.core.frames import to_grey

from ..scenes.camera_effects import exposure_ramp, jpeg, motion_blur, vignette, white_balance
from .minutes_curve import score


@dataclass(frozen=True)
class Effect:
    name: str
    apply: Callable[[np.ndarray], np.ndarray]


def _grey(effect: Callable[[np.ndarray], np.ndarray]) -> Callable[[np.ndarray], np.ndarray]:
    """An effect of grey images, applied to the query's grey conversion."""
    return lambda img: effect(to_grey(img))


def _colour(gains: tuple[float, float, float]) -> Callable[[np.ndarray], np.ndarray]:
    """A white-balance shift of an RGB query (a grey query has no colour to shift: refused)."""
    return lambda img: white_balance(img, gains)


EFFECTS = (
    Effect("none", lambda img: img),
    Effect("vignette 0.4", _grey(lambda g: vignette(g, 0.4))),
    Effect("vignette 0.7", _grey(lambda g: vignette(g, 0.7))),
    Effect("exposure ramp 0.75 -> 1.3", _grey(lambda g: exposure_ramp(g, 0.75, 1.3))),
    Effect("exposure ramp 0.5 -> 1.6", _grey(lambda g: exposure_ramp(g, 0.5, 1.6))),
    Effect("motion blur 1 % of the width", _grey(lambda g: motion_blur(g, 0.01 * g.shape[1], 30))),
    Effect("motion blur 3 % of the width", _grey(lambda g: motion_blur(g, 0.03 * g.shape[1], 30))),
    Effect("JPEG quality 30", _grey(lambda g: jpeg(g, 30))),
    Effect("JPEG quality 10", _grey(lambda g: jpeg(g, 10))),
    Effect("white balance warm (R, G, B x 1.25, 1, 0.8)", _colour((1.25, 1.0, 0.8))),
    Effect("white balance cool (R, G, B x 0.8, 1, 1.25)", _colour((0.8, 1.0, 1.25))),
)


def _main(argv) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--map", required=True)
    p.add_argument("--scene", required=True, help="ACE-layout folder with a test split")
    p.add_argument("--metric", action="store_true", help="the scene is in metres (generated scenes)")
    p.add_argument("--encoder", default=None, help="the map's encoder (default: the shipped one)")
    p.add_argument("--device", default="auto")
    args = p.parse_args(argv)
    unit = ("5 cm", "10 cm", "cm") if args.metric else ("1 % of spread", "2 % of spread", "% of spread")
    print(f"| query effect | within {unit[0]} / 5° | within {unit[1]} / 5° | median |")
    print("| --- | --- | --- | --- |")
    for e in EFFECTS:
        s = score(Path(args.scene), args.metric, Path(args.map), args.device, transform=e.apply,
                  encoder=args.encoder)
        med = s["med_cm"] if args.metric else s["med_pct_spread"]
        print(f"| {e.name} | {s['pct_5cm5deg']:.0f} % | {s['pct_10cm5deg']:.0f} % | "
              f"{med:.2f} {unit[2]} / {s['med_deg']:.2f}° |", flush=True)
    return 0


def main(argv=None) -> int:
    return run_main("query_effects", _main, argv)


if __name__ == "__main__":
    sys.exit(main())
