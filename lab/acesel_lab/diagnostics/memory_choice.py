"""Which rows the scene memory keeps, and how many: one map trained per scene and seed, its
memory then built again from the same buffer and heads in each way, each variant scored.

    python -m acesel_lab.diagnostics.memory_choice --out runs/memory_choice \
        --scene room_plain:0 [--folder fox=runs/real/fox] [--scene-folder demo=demo_out/scene] \
        [--no-depth] [--seeds 0,1,2] [--selections random,coverage,frames,distinct,attention,...] \
        [--rows 25000,50000,100000,200000] [--preset budget] [--sampling STRATEGY] \
        [--set FIELD=VALUE ...] [--scenes-dir runs/scenes]

The map trains once with the preset (its wall-clock budget, its own memory as the preset says);
its heads, buffer and frames are kept, and for every selection at the preset's memory_rows,
and for `random` at every --rows, a memory is built (core/memory_build.py, the selection of
core/memory_rows.py) and written into a copy of the map, which is scored on the test split
(minutes_curve's `score`: within 5 / 10 cm at 5 deg, or 1 / 2 % of the camera spread on a
real capture) with its query time, map size and the memory's label counts. Same seed, same
buffer: the variants differ only in their memory (when an attention selection is asked, the
buffer records its rows' attention, which draws nothing more at random). `--scene-folder` is
a generated scene already on disk (metric, as `--scene`), `--folder` a real capture. Each
finished scene and seed, with its --no-depth, --sampling and --set, is kept in
OUT/runs/*.json and reused when rerun. Writes memory_choice.csv / .md and a PNG of accuracy
against memory rows into OUT.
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
from acesel_ros.core import mapfile
from acesel_ros.core.atomic import write_text_atomic
from acesel_ros.core.plots import save_figure
from acesel_ros.core.config import ATTENTION_SELECTIONS, MEMORY_SELECTIONS, STRATEGIES
from acesel_ros.core.memory_build import scene_memory
from acesel_ros.core.trainer import train_map
from acesel_ros.data.ace_layout import read_ace_folder
from acesel_lab.presets import preset

from ..bench.report import csv_text, markdown
from ..scenes.cache import ensure_scene
from .minutes_curve import score

COLUMNS = ["scene", "seed", "sampling", "selection", "rows", "pct_5cm5deg", "pct_10cm5deg", "med_cm",
           "med_deg", "query_ms", "map_mb", "build_s", "depth", "triangulated", "head",
           "iterations", "buffer"]


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True, type=Path)
    p.add_argument("--scene", action="append", default=[], metavar="FAMILY:SEED")
    p.add_argument("--folder", action="append", default=[], metavar="NAME=DIR")
    p.add_argument("--scene-folder", action="append", default=[], metavar="NAME=DIR")
    p.add_argument("--sampling", default=None, choices=STRATEGIES,
                   help="the buffer's sampling strategy (default: the preset's)")
    p.add_argument("--seeds", default="0")
    p.add_argument("--selections", default=",".join(MEMORY_SELECTIONS))
    p.add_argument("--rows", default="25000,50000,100000,200000")
    p.add_argument("--preset", default="budget")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE")
    p.add_argument("--no-depth", action="store_true")
    p.add_argument("--train", type=int, default=80)
    p.add_argument("--test", type=int, default=50)
    p.add_argument("--height", type=int, default=480)
    p.add_argument("--scenes-dir", default=None)
    p.add_argument("--device", default="auto", choices=["auto", "cpu", "cuda"])
    return p


def variants(cfg, selections: list[str], rows: list[int]) -> list[tuple[str, int]]:
    out = [(s, cfg.memory_rows) for s in selections]
    out += [("random", n) for n in rows if n != cfg.memory_rows]
    return out


def run_scene(scene: Path, metric: bool, seed: int, args, out: Path) -> list[dict]:
    frames = read_ace_folder(scene, "train")
    asked = [s for s in args.selections if s in ATTENTION_SELECTIONS]
    over = {**settings(args), "seed": seed, **({"use_depth": False} if args.no_depth else {}),
            **({"memory_selection": asked[0]} if asked else {})}
    if args.sampling:  # beside any --set sampling.FIELD
        over["sampling"] = {**over.get("sampling", {}), "strategy": args.sampling}
    cfg = preset(args.preset, **over)
    maps = out / "maps"
    maps.mkdir(parents=True, exist_ok=True)
    base = maps / f"{scene.name}__s{seed}__{cfg.sampling.strategy}.acesel"
    parts = {}
    summary = train_map(frames, base, cfg, progress=True, on_trained=lambda p: parts.update(p=p))
    p = parts["p"]
    tensors, meta = mapfile.load_map(base)
    rows = []
    for selection, n in variants(cfg, args.selections, args.rows):
        vcfg = replace(p.config, memory_selection=selection, memory_rows=n)
        t0 = time.time()
        built = scene_memory(p.buffer, p.heads, p.labels, p.frames, vcfg,
                             np.random.default_rng(seed))
        build_s = time.time() - t0
        vt = {k: v for k, v in tensors.items() if not k.startswith("memory.")}
        vt.update(built.memory.tensors())
        vmeta = {**meta, "memory_rows": built.memory.rows, "memory_dims": built.memory.dims,
                 "config": vcfg.to_dict()}
        path = maps / f"{scene.name}__s{seed}__{selection}_{n}.acesel"
        mapfile.save_map(path, vt, vmeta)
        row = {"scene": scene.name, "seed": seed, "metric": metric, "rgb_only": bool(args.no_depth),
               "sampling": cfg.sampling.strategy,
               "selection": selection, "rows": built.memory.rows,
               "build_s": round(build_s, 1), "map_mb": round(path.stat().st_size / 1e6, 2),
               "depth": built.depth_rows, "triangulated": built.triangulated_rows,
               "head": built.head_rows, "buffer": summary["buffer"],
               "iterations": max(h["iterations"] for h in summary["heads"]),
               **score(scene, metric, path, args.device)}
        rows.append(row)
        print(" ".join(f"{c}={row.get(c)}" for c in COLUMNS), flush=True)
        path.unlink()  # the variants are many: keep their scores, not their maps
    return rows


def write_report(rows: list[dict], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    write_text_atomic(out / "memory_choice.csv", csv_text(rows, COLUMNS))
    body = [[r.get(c, "") for c in COLUMNS] for r in rows]
    write_text_atomic(out / "memory_choice.md", markdown(COLUMNS, body) + "\n")
    scenes = list(dict.fromkeys(r["scene"] for r in rows))
    fig, axes = plt.subplots(1, len(scenes), figsize=(4.5 * len(scenes), 3.4), squeeze=False)
    for ax, sc in zip(axes[0], scenes):
        mine = [r for r in rows if r["scene"] == sc and r["selection"] == "random"]
        for seed in sorted({r["seed"] for r in mine}):
            pts = sorted((r["rows"], r["pct_10cm5deg"]) for r in mine if r["seed"] == seed)
            ax.plot(*zip(*pts), "o-", label=f"random, seed {seed}")
        for r in rows:
            if r["scene"] == sc and r["selection"] != "random":
                ax.annotate(r["selection"], (r["rows"], r["pct_10cm5deg"]), fontsize=6)
                ax.plot(r["rows"], r["pct_10cm5deg"], "x")
        ax.set_xscale("log")
        ax.set_title(f"{sc}: within 10 cm / 5 deg", fontsize=9)
        ax.set_xlabel("memory rows")
        ax.set_ylabel("% of queries")
        ax.legend(fontsize=6)
    fig.tight_layout()
    save_figure(fig, out / "memory_choice.png")
    plt.close(fig)


def _main(argv) -> int:
    args = build_parser().parse_args(argv)
    args.selections = [s for s in args.selections.split(",") if s]
    args.rows = [int(n) for n in args.rows.split(",") if n]
    out = args.out
    scenes = []
    for spec in args.scene:
        fam, _, seed = spec.partition(":")
        scenes.append((ensure_scene(Path(args.scenes_dir) if args.scenes_dir else out / "scenes",
                                    fam, int(seed or 0), args.train, args.test, args.height), True))
    for spec in args.folder:
        scenes.append((Path(spec.partition("=")[2]), False))
    for spec in args.scene_folder:
        scenes.append((Path(spec.partition("=")[2]), True))
    rows = []
    for scene, metric in scenes:
        for seed in [int(s) for s in args.seeds.split(",") if s]:
            tag = "".join(f"__{t}" for t in (["rgb"] if args.no_depth else []) + [args.sampling or ""]
                          + [s.replace("=", "-") for s in args.set] if t)
            cache = out / "runs" / f"{scene.name}__s{seed}{tag}.json"
            if cache.is_file():
                rows += json.loads(cache.read_text())
                print(f"{cache.name}: reused", flush=True)
                continue
            got = run_scene(scene, metric, seed, args, out)
            cache.parent.mkdir(parents=True, exist_ok=True)
            write_text_atomic(cache, json.dumps(got, indent=1) + "\n")
            rows += got
            write_report(rows, out)
    if rows:
        write_report(rows, out)
        print(f"report: {out / 'memory_choice.md'}")
    return 0


def main(argv=None) -> int:
    return run_main("memory_choice", _main, argv)


if __name__ == "__main__":
    sys.exit(main())
