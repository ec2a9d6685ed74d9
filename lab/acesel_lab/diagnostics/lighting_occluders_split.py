"""Which hurts on the `lighting_occluders` family, the lighting change or the occluders?

Evaluates one map of that family (as `acesel-bench` made it) on its queries re-rendered four
ways: as benchmarked, without the pedestrian boxes, under the mapping lighting, and with
neither. Same poses, same map; prints localized count, % within 5 cm / 5°, 10 cm / 5°
and 10 cm / 10°, and the median.

`--queries N` evaluates N queries instead of the family's 30: the room and the mapping frames
do not depend on the query count (they are drawn first), so the map still fits, and more
queries shrink the binomial noise (about 9 points at 30 queries, 4 at 150). `--family` evaluates a
map of another family the same way (families without query conditions give one row).
`--gates 30,50` adds rows for other inlier gates than the solver's (a pose is reported only with
at least that many inliers), with the count of reported poses that are more than 50 cm / 10° off.
`--model-height H` encodes the queries at H px instead of the map's own height (the localizer's
`image_height`), to measure what a finer query grid buys.

    python -m acesel_lab.diagnostics.lighting_occluders_split MAP [--encoder WEIGHTS]
        [--scene-seed 7] [--height 480] [--queries N] [--family lighting_occluders]
        [--gates 30,50] [--model-height 480]
"""
from __future__ import annotations

import argparse
import sys
from dataclasses import replace

import numpy as np

from acesel_ros.cli.common import run_main
from acesel_ros.cli.evaluate import evaluate
from acesel_ros.core.localizer import Localizer
from acesel_ros.core.solver import SolverConfig

from ..scenes.families import build_family, query_conditions, render_family


def _main(argv) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("map")
    p.add_argument("--encoder", default=None)
    p.add_argument("--scene-seed", type=int, default=7)
    p.add_argument("--height", type=int, default=480)
    p.add_argument("--queries", type=int, default=None, help="query count (default: the family's)")
    p.add_argument("--family", default="lighting_occluders", help="the family the map was made on")
    p.add_argument("--gates", default="", help="also report these inlier gates, e.g. 30,50")
    p.add_argument("--model-height", type=int, default=None,
                   help="encode queries at this height (default: the map's)")
    args = p.parse_args(argv)
    args.gates = [int(g) for g in args.gates.split(",") if g]
    scene = build_family(args.family, seed=args.scene_seed, n_test=args.queries, height=args.height)
    # solve with a gate of 4 inliers and apply the real gate afterwards: the gate only decides
    # whether a pose is reported (core/solver.py), so the default-gate rows are exact
    loc = Localizer(args.map, encoder_path=args.encoder, device="cpu", min_inliers=4,
                    image_height=args.model_height)
    default_gate = SolverConfig().min_inliers
    for name, s in query_conditions(scene):
        _, test = render_family(replace(s, train=s.train[:1]))  # render the queries only
        rows, errs, _ = evaluate(loc, test, progress=False)
        inliers = np.array([r["inliers"] for r in rows])
        rot, tr = np.array(errs).T
        for gate in [default_gate, *sorted(set(args.gates) - {default_gate})]:
            ok = np.isfinite(tr) & (inliers >= gate)
            r, t = np.where(ok, rot, np.inf), np.where(ok, tr, np.inf)
            pct = lambda m, d: 100.0 * float(np.mean((t < m) & (r < d)))  # noqa: E731
            wrong = int(np.sum(ok & ~((t < 0.5) & (r < 10.0))))
            label = name if gate == default_gate else f"  gate {gate}"
            print(f"{label:17} localized {int(ok.sum())}/{len(rows)}, within 5 cm / 5°: "
                  f"{pct(0.05, 5):.1f} %, 10 cm / 5°: {pct(0.10, 5):.1f} %, 10 cm / 10°: "
                  f"{pct(0.10, 10):.1f} %, median {100 * np.median(t):.1f} cm / {np.median(r):.2f}°, "
                  f"reported but > 50 cm or 10° off: {wrong}", flush=True)
    return 0


def main(argv=None) -> int:
    return run_main("lighting_occluders_split", _main, argv)


if __name__ == "__main__":
    sys.exit(main())
