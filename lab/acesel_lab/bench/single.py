"""acesel-bench on one scene: the generated demo room (or --scene SCENE), one map per preset x
strategy x seed, its accuracy on the test split and the median per-stage latency of a query
(encoder / head / RANSAC); writes bench.csv and bench.md into --out.
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from acesel_ros.core.atomic import write_text_atomic

from . import report as rep
from .plan import split_list


def latency(loc, frames, n: int) -> dict:
    """Median ms per stage over n query frames at their native size (the demo's are 640x480)."""
    rows = []
    for f in frames[:n]:
        r = loc.localize(f.load_image(), f.K)
        rows.append({**r.timings, "total_ms": r.time_ms})
    return {k: float(np.median([r[k] for r in rows])) for k in rows[0]}


def single_scene(args) -> int:
    from acesel_ros.cli.evaluate import evaluate
    from acesel_lab.presets import preset
    from acesel_ros.core.localizer import Localizer
    from acesel_ros.core.trainer import train_map
    from acesel_ros.data.ace_layout import read_ace_folder

    from ..scenes.synthetic import generate_scene

    out = Path(args.out)
    scene = Path(args.scene) if args.scene else out / f"scene_{args.scene_seed}"
    if not args.scene and not (scene / "train").is_dir():
        generate_scene(scene, seed=args.scene_seed, n_train=args.train or 120, n_test=args.test or 30,
                       height=args.height)
    train = read_ace_folder(scene, "train")
    test = read_ace_folder(scene, "test")
    results = []
    for pname in split_list(args.presets, "presets"):
        for strat in split_list(args.strategies or "attention_edge,random", "strategies"):
            for seed in split_list(args.seeds, "seeds", int):
                cfg = preset(pname, seed=seed, use_depth=not args.no_depth, device=args.device,
                             sampling={"strategy": strat})
                mp = out / f"{pname}_{strat}_{seed}.acesel"
                t0 = time.time()
                s = train_map(train, mp, cfg, progress=True, encoder_path=args.encoder)
                map_s = time.time() - t0
                loc = Localizer(mp, encoder_path=args.encoder, device=args.device)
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
    md = rep.markdown(keys, [[r[k] for k in keys] for r in results])
    write_text_atomic(out / "bench.csv", rep.csv_text(results, keys))
    write_text_atomic(out / "bench.md", md + "\n")
    print(md)
    return 0
