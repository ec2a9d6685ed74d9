"""Walking across a site's cells: query latency while the cells change, as the node sees it.

The test frames of a scene, in their walk order, are localized one after another against a
site, each confident pose the next query's prior (as the node does, without its gate), with at
most --max-loaded cells in memory, so that walking from cell to cell makes the site load and
evict cells. Two ways of loading, side by side and interleaved in rounds:

  background  the node's: cells load on the loader's thread (the first ones before the walk,
              as a configured node loads them before its first image); a query never waits on a load
              once one cell is loaded (it runs the loaded cells meanwhile), and the cells
              around the pose and retrieval's next candidates are loaded ahead
  in-query    the command line's: a query waits for the cells it chooses to load

Per mode: the median, p95, p99 and largest query time, the accuracy (within 5 cm / 10 cm at
5 deg), cell loads and their times, the queries answered while their chosen cell loaded.
Writes walk_bench.json, walk_bench.md and walk_bench.png (query time along the walk).

    python -m acesel_lab.diagnostics.walk_bench --site SITE --scene SCENE --out OUT \
        [--max-loaded 2] [--rounds 2] [--pause-ms 200] [--cells-per-query 2] [--preload]
        [--cells-per-frame N] [--cell-heads off,on]
        [--modes background,in-query]

--pause-ms is the time between queries (a camera at 5 Hz gives the loader that long).
--cell-heads lists the site's cell_heads settings to walk with (each mode with each, in turn).
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from acesel_ros.cli.common import run_main
from acesel_ros.core.atomic import write_text_atomic
from acesel_ros.core.errors import InputError
from acesel_ros.data.ace_layout import read_ace_folder

from .site_bench import accuracy

MODES = ("background", "in-query")


def walk(site: Path, frames, mode: str, max_loaded: int, pause_s: float, device: str,
         cells_per_query: int = 2, preload: bool = False, cells_per_frame: int = 0,
         cell_heads: bool = False) -> dict:
    """One walk over `frames` with a fresh site localizer (`preload`: every cell loaded, up to
    the cap, before the first query)."""
    from acesel_ros.site.localizer import SiteLocalizer

    loc = SiteLocalizer(site, device=device, max_loaded_cells=max_loaded,
                        cells_per_query=cells_per_query, cells_per_frame=cells_per_frame,
                        background=(mode == "background"), cell_heads=cell_heads,
                        warm_start=(mode == "background"))
    if preload:
        for name in list(loc.cells)[:max_loaded]:
            loc.cell(name)
    deadline = time.monotonic() + 120.0
    while loc.counters().loads_pending and time.monotonic() < deadline:
        time.sleep(0.01)  # background: the warm start's loads end first, as in a configured node
    rows = []
    try:
        for f in frames:
            img = f.load_image()
            t0 = time.perf_counter()
            r = loc.localize(img, f.K)
            wall_ms = 1e3 * (time.perf_counter() - t0)
            if r.ok:
                loc.set_prior(r.pose)
            rows.append({"name": f.name, "ok": r.ok, "pose": r.pose, "time_ms": wall_ms,
                         "cell": r.cell, "loading": list(r.cells_loading),
                         "cells_run": len(r.cells_tried)})
            time.sleep(pause_s)
        c = loc.counters()
    finally:
        loc.close()
    acc = accuracy(rows, frames)
    ms = np.array([r["time_ms"] for r in rows])
    return {"mode": mode, "queries": len(rows), "max_loaded": max_loaded,
            "pct_5cm5deg": acc["pct_5cm5deg"], "pct_10cm5deg": acc["pct_10cm5deg"],
            "p50_ms": round(float(np.percentile(ms, 50)), 1),
            "p95_ms": round(float(np.percentile(ms, 95)), 1),
            "p99_ms": round(float(np.percentile(ms, 99)), 1),
            "max_ms": round(float(ms.max()), 1),
            "p99_over_p50": round(float(np.percentile(ms, 99) / max(np.percentile(ms, 50), 1e-9)), 2),
            "loads": c.loads, "evictions": c.evictions, "load_ms_max": c.load_ms_max,
            "answered_while_loading": c.answered_while_loading,
            "cells_per_query": cells_per_query, "cells_per_frame": cells_per_frame,
            "preload": preload, "cell_heads": "on" if cell_heads else "off",
            "cells_run_max": max(r["cells_run"] for r in rows),
            "cells": [r["cell"] for r in rows], "times_ms": [round(float(x), 1) for x in ms]}


def markdown(rows: list[dict], args) -> str:
    cols = ["mode", "cell_heads", "round", "queries", "max_loaded", "cells_per_query",
            "cells_per_frame", "preload", "cells_run_max", "pct_5cm5deg", "pct_10cm5deg", "p50_ms",
            "p95_ms", "p99_ms", "max_ms", "p99_over_p50", "loads", "evictions", "load_ms_max",
            "answered_while_loading"]
    out = ["# Walking across the cells", "",
           f"site {args.site}, queries {args.scene} in walk order, at most {args.max_loaded} "
           f"cells loaded{' (all loaded first)' if args.preload else ''}, {args.pause_ms} ms "
           "between queries.", "",
           "| " + " | ".join(cols) + " |", "|" + " --- |" * len(cols)]
    out += ["| " + " | ".join(str(r.get(c, "")) for c in cols) + " |" for r in rows]
    return "\n".join(out) + "\n"


def plot(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 4))
    for r in rows:
        ax.plot(r["times_ms"], label=f"{r['mode']}, heads {r['cell_heads']} (round {r['round']}): p50 {r['p50_ms']} / "
                                     f"p99 {r['p99_ms']} ms, {r['loads']} loads", lw=1)
    ax.set_xlabel("query along the walk")
    ax.set_ylabel("query time (ms)")
    ax.set_yscale("log")
    ax.legend(fontsize=7)
    ax.set_title("Query time while walking across cells")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _main(argv) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--site", required=True, type=Path)
    p.add_argument("--scene", required=True, type=Path, help="an ACE-layout scene (its test/)")
    p.add_argument("--out", required=True, type=Path)
    p.add_argument("--max-loaded", type=int, default=2)
    p.add_argument("--rounds", type=int, default=2)
    p.add_argument("--pause-ms", type=float, default=200.0)
    p.add_argument("--cells-per-query", type=int, default=2, help="the site's cells_per_query")
    p.add_argument("--cells-per-frame", type=int, default=0,
                   help="the site's cells_per_frame (the node's site_cells_per_frame; 0: none)")
    p.add_argument("--preload", action="store_true", help="load the cells (up to --max-loaded) "
                   "before the walk: no loads during it")
    p.add_argument("--modes", default=",".join(MODES), help=f"of {', '.join(MODES)}")
    p.add_argument("--cell-heads", default="off", help="the site's cell_heads: off, on or both "
                   "(off,on)")
    p.add_argument("--device", default="auto", choices=["auto", "cpu", "cuda"])
    args = p.parse_args(argv)
    frames = read_ace_folder(args.scene, "test", require_poses=True)
    rows = []
    modes = tuple(m for m in args.modes.split(",") if m)
    if any(m not in MODES for m in modes):
        raise InputError(f"--modes: choose from {', '.join(MODES)}, got {args.modes!r}")
    heads = [h for h in args.cell_heads.split(",") if h]
    if not heads or any(h not in ("off", "on") for h in heads):
        raise InputError(f"--cell-heads: off, on or off,on, got {args.cell_heads!r}")
    setups = [(m, h == "on") for m in modes for h in heads]
    for k in range(args.rounds):
        for mode, cell_heads in (setups if k % 2 == 0 else setups[::-1]):
            r = walk(args.site, frames, mode, args.max_loaded, args.pause_ms / 1e3, args.device,
                     args.cells_per_query, args.preload, args.cells_per_frame, cell_heads)
            r["round"] = k + 1
            rows.append(r)
            print(f"{mode}, heads {r['cell_heads']}, round {k + 1}: p50 {r['p50_ms']} / p95 {r['p95_ms']} / p99 "
                  f"{r['p99_ms']} / max {r['max_ms']} ms (p99/p50 {r['p99_over_p50']}), "
                  f"{r['pct_5cm5deg']} / {r['pct_10cm5deg']} %, {r['loads']} loads "
                  f"(longest {r['load_ms_max']} ms), {r['answered_while_loading']} queries "
                  f"while loading", flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(args.out / "walk_bench.json", json.dumps(rows, indent=1) + "\n")
    write_text_atomic(args.out / "walk_bench.md", markdown(rows, args))
    plot(rows, args.out / "walk_bench.png")
    print(f"report: {args.out / 'walk_bench.md'}, {args.out / 'walk_bench.png'}")
    return 0


def main(argv=None) -> int:
    return run_main("walk_bench", _main, argv)


if __name__ == "__main__":
    raise SystemExit(main())
