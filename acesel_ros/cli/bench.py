"""acesel-bench: mapping time, map size, per-frame latency (encoder / head / RANSAC) and
accuracy, for sampling strategies x presets x seeds on a generated (or given) scene.

Prints a Markdown table and writes it with a CSV into --out. Figures go to
docs/benchmarks.md together with the command line that produced them.
"""
from __future__ import annotations

import argparse
import csv
import io
import sys
import time
from pathlib import Path

import numpy as np

from .common import run_main, write_text_atomic


def build_parser():
    p = argparse.ArgumentParser(prog="acesel-bench", description=__doc__.split("\n\n")[0])
    p.add_argument("--scene", default=None, help="ACE-layout SCENE (default: generate the demo room)")
    p.add_argument("--out", default="bench_out")
    p.add_argument("--strategies", default="attention_edge,random")
    p.add_argument("--presets", default="cpu")
    p.add_argument("--seeds", default="0")
    p.add_argument("--scene-seed", type=int, default=7)
    p.add_argument("--train", type=int, default=120)
    p.add_argument("--test", type=int, default=30)
    p.add_argument("--height", type=int, default=480)
    p.add_argument("--encoder", default=None)
    p.add_argument("--no-depth", action="store_true", help="map RGB-only even if depth/ exists")
    p.add_argument("--latency-frames", type=int, default=10, help="640x480 frames timed per map")
    return p


def latency(loc, frames, n: int) -> dict:
    """Median ms per stage over n query frames at their native size (the demo's are 640x480)."""
    rows = []
    for f in frames[:n]:
        r = loc.localize(f.load_image(), f.K)
        rows.append({**r.timings, "total_ms": r.time_ms})
    return {k: float(np.median([r[k] for r in rows])) for k in rows[0]}


def _main(argv) -> int:
    from ..core.config import preset
    from ..core.localizer import Localizer
    from ..core.trainer import train_map
    from ..data.ace_layout import read_ace_folder
    from ..data.synthetic import generate_scene
    from .evaluate import evaluate

    args = build_parser().parse_args(argv)
    out = Path(args.out)
    scene = Path(args.scene) if args.scene else out / f"scene_{args.scene_seed}"
    if not args.scene and not (scene / "train").is_dir():
        generate_scene(scene, seed=args.scene_seed, n_train=args.train, n_test=args.test, height=args.height)
    train = read_ace_folder(scene, "train")
    test = read_ace_folder(scene, "test")
    results = []
    for pname in args.presets.split(","):
        for strat in args.strategies.split(","):
            for seed in [int(s) for s in args.seeds.split(",")]:
                cfg = preset(pname, seed=seed, use_depth=not args.no_depth, sampling={"strategy": strat})
                mp = out / f"{pname}_{strat}_{seed}.acesel"
                t0 = time.time()
                s = train_map(train, mp, cfg, progress=True, encoder_path=args.encoder)
                map_s = time.time() - t0
                loc = Localizer(mp, encoder_path=args.encoder)
                _, _, acc = evaluate(loc, test, progress=False)
                lat = latency(loc, test, args.latency_frames)
                row = {"preset": pname, "sampling": strat, "seed": seed, "depth": s["with_depth"],
                       "map_s": round(map_s, 1), "map_mb": round(s["map_bytes"] / 1e6, 2),
                       "localized": f"{acc['localized']}/{acc['frames']}",
                       "med_rot_deg": round(acc["median_rot_deg"], 2),
                       "med_trans_cm": round(acc["median_trans_cm"], 1),
                       "pct_5cm5deg": round(acc["within_5cm_5deg_pct"], 1),
                       "pct_10cm10deg": round(acc["within_10cm_10deg_pct"], 1),
                       "pct_50cm5deg": round(acc["within_50cm_5deg_pct"], 1),
                       "encoder_ms": round(lat["encoder_ms"], 1), "head_ms": round(lat["head_ms"], 1),
                       "ransac_ms": round(lat["ransac_ms"], 1), "total_ms": round(lat["total_ms"], 1)}
                results.append(row)
                print(" ".join(f"{k}={v}" for k, v in row.items()), flush=True)
    keys = list(results[0])
    md = ["| " + " | ".join(keys) + " |", "|" + " --- |" * len(keys)]
    md += ["| " + " | ".join(str(r[k]) for k in keys) + " |" for r in results]
    buf = io.StringIO()
    w = csv.DictWriter(buf, keys)
    w.writeheader()
    w.writerows(results)
    write_text_atomic(out / "bench.csv", buf.getvalue())
    write_text_atomic(out / "bench.md", "\n".join(md) + "\n")
    print("\n".join(md))
    return 0


def main(argv=None) -> int:
    return run_main("acesel-bench", _main, argv)


if __name__ == "__main__":
    sys.exit(main())
