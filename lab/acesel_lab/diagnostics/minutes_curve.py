"""Map quality per minute: mapping wall time against the share of queries localized within
5 cm / 5 deg and 10 cm / 5 deg, one curve per method, on generated scenes and real captures.

    python -m acesel_lab.diagnostics.minutes_curve --out runs/curve \
        --method ace=cpu --method ace=cpu_long --method ace=cpu_wide \
        --method budget=fast,minutes=3 --method budget=fast,minutes=5 \
        --scene room_plain:0 --scene lighting_occluders:0 --scene facade:0 \
        [--folder fern=runs/real/fern] [--train 80 --test 50] [--encoder WEIGHTS]

A method is CURVE=PRESET[,FIELD=VALUE...] (FIELD a --set field, or seed, or sampling for the
strategy): runs with the same CURVE name are the points of one curve. --scene FAMILY:SEED is a generated scene (ACE layout with depth, made once under
--out/scenes); --no-depth maps every scene RGB-only; --folder NAME=DIR is any ACE-layout SCENE (train/ + test/), e.g. a real capture
written by `acesel-export --holdout-every N`. Real captures are in their own units: their rows
give errors as a share of the mapping cameras' spread: "within 5 cm" reads as "within 1 % of
the spread", "within 10 cm" as 2 % (`med_pct_spread`: the median in per cent of it). Each finished run is kept in --out/runs/*.json and reused when rerun, so
an interrupted benchmark resumes. Writes curve.csv, curve.md and curve.png into --out.
Wall times are this machine's: run nothing else beside it, or say so.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from acesel_ros.cli.common import run_main, settings
from acesel_ros.cli.evaluate import evaluate, spread
from acesel_ros.core.atomic import write_text_atomic
from acesel_ros.core.plots import save_figure
from acesel_lab.presets import preset
from acesel_ros.core.localizer import Localizer
from acesel_ros.core.trainer import train_map
from acesel_ros.data.ace_layout import read_ace_folder

from ..bench.report import csv_text, markdown
from ..scenes.cache import ensure_scene


def parse_method(spec: str) -> tuple[str, str, dict]:
    curve, _, rest = spec.partition("=")
    name, *fields = rest.split(",")
    if not curve or not name:
        raise SystemExit(f"--method {spec!r}: expected CURVE=PRESET[,FIELD=VALUE...]")
    # the mapping seed and the sampling strategy (flags of their own in acesel-map)
    seed = [f for f in fields if f.startswith("seed=")]
    strategy = [f for f in fields if f.startswith("sampling=")]
    over = settings(argparse.Namespace(set=[f for f in fields
                                            if not f.startswith(("seed=", "sampling="))]))
    if seed:
        over["seed"] = int(seed[-1].partition("=")[2])
    if strategy:
        over["sampling"] = {**over.get("sampling", {}), "strategy": strategy[-1].partition("=")[2]}
    return curve, name, over


def run_one(scene: Path, metric: bool, method: tuple, map_path: Path, device: str = "auto",
            encoder: str | None = None, no_depth: bool = False) -> dict:
    curve, pname, over = method
    train = read_ace_folder(scene, "train")
    read_ace_folder(scene, "test", require_poses=True)  # a scene without posed queries fails first
    cfg = preset(pname, **over, device=device, **({"use_depth": False} if no_depth else {}))
    t0 = time.time()
    s = train_map(train, map_path, cfg, progress=True, encoder_path=encoder,
                  plots_dir=map_path.parent / f"{map_path.stem}_plots")
    map_s = time.time() - t0
    return {"scene": scene.name, "curve": curve, "preset": pname,
            "settings": ",".join(f"{k}={v}" for k, v in over.items()), "metric": metric,
            "frames_train": len(train), "map_s": round(map_s, 1),
            "attention_s": s["time_s"]["attention"], "fill_s": s["time_s"]["buffer"],
            "head_s": s["time_s"]["heads"], "buffer": s["buffer"],
            "iterations": max(h["iterations"] for h in s["heads"]),
            "batch_in10": round(float(np.mean([h["final_inlier10"] for h in s["heads"]])), 3),
            "map_mb": round(s["map_bytes"] / 1e6, 2), **({"encoder": encoder} if encoder else {}),
            "rgb_only": not s["with_depth"], "pose_depth": s.get("pose_depth"),
            "memory_labels": s.get("memory_labels"),
            **score(scene, metric, map_path, device, encoder=encoder)}


def score(scene: Path, metric: bool, map_path: Path, device: str = "auto", transform=None,
          encoder=None) -> dict:
    """A map's accuracy on the scene's test split. Real captures are in their own units: there
    a "cm" is 0.2 % of the mapping cameras' spread, so 5 cm reads as 1 % of the spread and
    10 cm as 2 %, and `med_pct_spread` is the median translation error in per cent of it.
    `transform`, if given, is applied to every query image as read (uint8 RGB or grey) before
    localizing;
    `encoder`: the map's encoder weights when not the shipped one."""
    train = read_ace_folder(scene, "train")
    test = read_ace_folder(scene, "test", require_poses=True)
    if transform is not None:
        test = [replace(f, load_image=lambda f=f: transform(f.load_image())) for f in test]
    loc = Localizer(map_path, encoder_path=encoder, device=device)
    rows, errs, _ = evaluate(loc, test, progress=False)
    rot, tr = np.array(errs).T
    size = spread([f.pose for f in train])
    tr_cm = tr * 100.0 if metric else tr / (0.002 * size)
    n = len(errs)
    return {"device": str(loc.device), "frames_test": n,
            "pct_5cm5deg": round(100.0 * np.sum((tr_cm < 5) & (rot < 5)) / n, 1),
            "pct_10cm5deg": round(100.0 * np.sum((tr_cm < 10) & (rot < 5)) / n, 1),
            "med_cm": round(float(np.median(tr_cm)), 2), "med_deg": round(float(np.median(rot)), 3),
            "med_pct_spread": round(float(np.median(tr)) * 100.0 / size, 3),
            "query_ms": round(float(np.median([r["time_ms"] for r in rows])), 1)}


COLUMNS = ["scene", "curve", "preset", "settings", "device", "map_s", "attention_s", "fill_s", "head_s", "buffer", "iterations",
           "batch_in10", "pct_5cm5deg", "pct_10cm5deg", "med_cm", "med_deg", "med_pct_spread", "query_ms", "map_mb"]


def write_report(rows: list[dict], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    write_text_atomic(out / "curve.csv", csv_text(rows))
    body = [[r.get(c, "") for c in COLUMNS] for r in rows]
    write_text_atomic(out / "curve.md", markdown(COLUMNS, body) + "\n")
    scenes = list(dict.fromkeys(r["scene"] for r in rows))
    curves = list(dict.fromkeys(r["curve"] for r in rows))
    fig, axes = plt.subplots(len(scenes), 2, figsize=(10, 3.2 * len(scenes)), squeeze=False)
    for i, sc in enumerate(scenes):
        real = not next(r["metric"] for r in rows if r["scene"] == sc)
        for j, (col, label) in enumerate((("pct_5cm5deg", "5 cm / 5°"), ("pct_10cm5deg", "10 cm / 5°"))):
            ax = axes[i, j]
            for cv in curves:
                pts = sorted((r["map_s"] / 60.0, r[col]) for r in rows if r["scene"] == sc and r["curve"] == cv)
                if pts:
                    ax.plot(*zip(*pts), "o-", label=cv)
            unit = " (1 % / 2 % of spread)" if real else ""
            ax.set_title(f"{sc}: within {label}{unit}", fontsize=9)
            ax.set_xlabel("mapping wall time (min)")
            ax.set_ylabel("% of queries")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, out / "curve.png")
    plt.close(fig)


def _main(argv) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True)
    p.add_argument("--method", action="append", required=True, metavar="CURVE=PRESET[,F=V...]",
                   help="F: a --set field of acesel-map, or seed (the mapping seed)")
    p.add_argument("--scene", action="append", default=[], metavar="FAMILY:SEED")
    p.add_argument("--folder", action="append", default=[], metavar="NAME=DIR")
    p.add_argument("--train", type=int, default=80)
    p.add_argument("--test", type=int, default=50)
    p.add_argument("--height", type=int, default=480)
    p.add_argument("--scenes-dir", default=None, help="where generated scenes live (default: OUT/scenes)")
    p.add_argument("--device", default="auto", choices=["auto", "cpu", "cuda"])
    p.add_argument("--encoder", default=None, metavar="WEIGHTS",
                   help="encoder weights for every method (default: the shipped encoder); its "
                        "file name joins each run's key")
    p.add_argument("--no-depth", action="store_true",
                   help="map every scene RGB-only (its depth ignored, as acesel-map --no-depth); "
                        "joins each run's key")
    p.add_argument("--report-only", action="store_true")
    p.add_argument("--rescore", action="store_true",
                   help="score finished runs again from their saved maps (timings kept)")
    args = p.parse_args(argv)
    out = Path(args.out)
    methods = [parse_method(m) for m in args.method]
    scenes = []
    for spec in args.scene:
        fam, _, seed = spec.partition(":")
        scenes.append((ensure_scene(Path(args.scenes_dir) if args.scenes_dir else out / "scenes", fam, int(seed or 0), args.train, args.test, args.height), True))
    for spec in args.folder:
        name, _, d = spec.partition("=")
        scenes.append((Path(d), False))
    rows = []
    plan = [(sc, metric, m) for sc, metric in scenes for m in methods]
    for i, (sc, metric, m) in enumerate(plan, 1):
        flat = {f"{k}.{f}" if isinstance(v, dict) else k: (w if isinstance(v, dict) else v)
                for k, v in m[2].items() for f, w in (v.items() if isinstance(v, dict) else [(k, v)])}
        key = f"{sc.name}__{m[0]}__{m[1]}__{'_'.join(f'{k}-{v}' for k, v in flat.items())}"
        if args.encoder:
            key += f"__enc-{Path(args.encoder).stem}"
        if args.no_depth:
            key += "__rgb"
        cache = out / "runs" / f"{key}.json"
        if cache.is_file():
            row = json.loads(cache.read_text())
            if args.rescore:
                row.update(score(sc, metric, out / "maps" / f"{key}.acesel", args.device, encoder=args.encoder))
                write_text_atomic(cache, json.dumps(row, indent=1) + "\n")
            rows.append(row)
            print(f"[{i}/{len(plan)}] {key}: {'rescored' if args.rescore else 'reused'}", flush=True)
            continue
        if args.report_only:
            continue
        row = run_one(sc, metric, m, out / "maps" / f"{key}.acesel", args.device, args.encoder, args.no_depth)
        write_text_atomic(cache, json.dumps(row, indent=1) + "\n")
        rows.append(row)
        print(f"[{i}/{len(plan)}] " + " ".join(f"{k}={row[k]}" for k in COLUMNS), flush=True)
        write_report(rows, out)
    if rows:
        write_report(rows, out)
        print((out / "curve.md").read_text())
    return 0


def main(argv=None) -> int:
    return run_main("minutes_curve", _main, argv)


if __name__ == "__main__":
    sys.exit(main())
