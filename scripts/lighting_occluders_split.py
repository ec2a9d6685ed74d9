#!/usr/bin/env python3
"""Which hurts on the `lighting_occluders` family, the lighting change or the occluders?

Evaluates one map of that family (as `acesel-bench` made it) on its queries re-rendered four
ways: as benchmarked, without the pedestrian boxes, under the mapping lighting, and with
neither. Same poses, same map; prints localized count, % within 5 cm / 5°, 10 cm / 5°
and 10 cm / 10°, and the median.

`--queries N` evaluates N queries instead of the family's 30: the room and the mapping frames
do not depend on the query count (they are drawn first), so the map still fits, and more
queries shrink the binomial noise (about 9 points at 30 queries, 4 at 150). `--family` evaluates a
map of another family the same way (families without query conditions give one row).

    python scripts/lighting_occluders_split.py MAP [--encoder WEIGHTS] [--scene-seed 7] [--height 480]
                                               [--queries N] [--family lighting_occluders]
"""
from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from acesel_ros.cli.evaluate import evaluate  # noqa: E402
from acesel_ros.core.localizer import Localizer  # noqa: E402
from acesel_ros.data.scenes import build_family, query_conditions, render_family  # noqa: E402


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("map")
    p.add_argument("--encoder", default=None)
    p.add_argument("--scene-seed", type=int, default=7)
    p.add_argument("--height", type=int, default=480)
    p.add_argument("--queries", type=int, default=None, help="query count (default: the family's)")
    p.add_argument("--family", default="lighting_occluders", help="the family the map was made on")
    args = p.parse_args()
    scene = build_family(args.family, seed=args.scene_seed, n_test=args.queries, height=args.height)
    loc = Localizer(args.map, encoder_path=args.encoder, device="cpu")
    for name, s in query_conditions(scene):
        _, test = render_family(replace(s, train=s.train[:1]))  # render the queries only
        _, errs, acc = evaluate(loc, test, progress=False)
        rot, tr = np.array(errs).T
        in_10cm_5deg = 100.0 * float(np.mean((tr < 0.10) & (rot < 5.0)))  # the target
        print(f"{name:17} localized {acc['localized']}/{acc['frames']}, within 5 cm / 5°: "
              f"{acc['within_5cm_5deg_pct']:.1f} %, 10 cm / 5°: {in_10cm_5deg:.1f} %, "
              f"10 cm / 10°: {acc['within_10cm_10deg_pct']:.1f} %, median "
              f"{acc['median_trans_cm']:.1f} cm / {acc['median_rot_deg']:.2f}°", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
