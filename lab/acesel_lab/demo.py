"""acesel-demo: the main job on an embedded default, end to end, on the CPU.

Generates a textured synthetic room (textures held out from encoder pretraining), maps it
with the product's default preset (`auto`, which is `budget`: a wall-clock budget, here
DEMO_MINUTES instead of the default's 5.5 so that set-up and demo take about five minutes on
2 cores) and its sampling (half of each image's cells by the paper's attention+edge
selection, half at random), localizes its query images with the shipped
encoder, prints the accuracy table and says which plots to look at.
Nothing is downloaded; no GPU is needed.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from acesel_ros.cli.common import run_main
from acesel_ros.core.config import DEFAULT_PRESET
from acesel_ros.core.atomic import atomic_dir


DEMO_MINUTES = 3.5


def build_parser():
    p = argparse.ArgumentParser(prog="acesel-demo", description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default="demo_out", help="working folder (scene, map, plots, CSV)")
    p.add_argument("--seed", type=int, default=7)
    p.add_argument("--train", type=int, default=120, help="mapping images")
    p.add_argument("--test", type=int, default=30, help="query images")
    p.add_argument("--height", type=int, default=480, help="rendered image height (4:3)")
    p.add_argument("--preset", default=DEFAULT_PRESET)
    p.add_argument("--minutes", type=float, default=DEMO_MINUTES,
                   help=f"the mapping budget in minutes (default {DEMO_MINUTES:g})")
    p.add_argument("--sampling", default="attention_edge")
    return p


def _main(argv) -> int:
    from acesel_ros.cli import evaluate, map as map_cli
    from acesel_ros.core.config import preset, resolve_preset

    from .scenes.synthetic import generate_scene

    args = build_parser().parse_args(argv)
    out = Path(args.out)
    scene = out / "scene"
    t0 = time.time()
    if not (scene / "train").is_dir():
        print(f"[1/3] rendering a synthetic room: {args.train} mapping + {args.test} query images "
              f"at {args.height} px ...")
        with atomic_dir(scene, replace=True) as tmp:  # an interrupted render leaves no scene
            generate_scene(tmp, seed=args.seed, n_train=args.train, n_test=args.test, height=args.height)
    else:
        print(f"[1/3] reusing the scene in {scene}")
    map_path = out / "scene.acesel"
    share = preset(resolve_preset(args.preset)).sampling.random_share
    sampling = args.sampling + (f" with {share:.0%} of the cells at random"
                                if share and args.sampling != "random" else "")
    print(f"[2/3] mapping with preset {args.preset}, sampling {sampling}, a budget of "
          f"{args.minutes:g} minutes ...")
    rc = map_cli.main([str(scene), "--output", str(map_path), "--preset", args.preset,
                       "--minutes", str(args.minutes), "--sampling", args.sampling,
                       "--plots", str(out / "plots")])
    if rc:
        return rc
    print("[3/3] localizing the queries ...")
    csv = out / "queries_eval.csv"
    rc = evaluate.main([str(scene), "--map", str(map_path), "--output", str(csv)])
    print(f"demo finished in {time.time() - t0:.0f} s; outputs in {out}/. Look at:\n"
          f"  {csv.with_name(csv.stem + '_errors.png')}  each query's error against the bounds\n"
          f"  {csv.with_suffix('.png')}  the trajectory: ground truth against the estimates\n"
          f"  {out / 'plots' / 'sampling_overlay.png'}  the features the map was trained on "
          f"(sampling {sampling})\n"
          f"  {out / 'plots' / 'training_curve.png'}  the training curves")
    return rc


def main(argv=None) -> int:
    return run_main("acesel-demo", _main, argv)


if __name__ == "__main__":
    sys.exit(main())
