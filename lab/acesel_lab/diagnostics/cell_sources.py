"""What each source of a site cell's correspondences gives: every query against every cell, the
scene memory's and each head's pose apart, at one or more RANSAC iteration caps; then the
site's accuracy with the cells' heads off and on (no prior, and in walk order).

    python -m acesel_lab.diagnostics.cell_sources --site SITE --scene SCENE --out OUT \
        [--caps 10000,4000,2000,1000] [--threads 2]

Per source and cap: the confident poses (at least min_inliers), the right ones among them
(within 10 cm / 5 deg), the wrong ones, RANSAC's median ms for a pose and for a failure; for
each lower cap the (query, cell, source) poses right at the largest cap and lost at it; the
heads' right poses where the memory's pose of the same cell was not right. Writes
cell_sources.json and cell_sources.md into OUT.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import torch

from acesel_ros.cli.common import run_main
from acesel_ros.core.atomic import write_text_atomic
from acesel_ros.core.geometry import pose_error
from acesel_ros.core.localizer import query_image
from acesel_ros.core.solver import SolverConfig, solve_pose
from acesel_ros.data.ace_layout import read_ace_folder

from .site_bench import accuracy, run_site_queries

RIGHT_M, RIGHT_DEG = 0.10, 5.0


def probe(loc, frames, caps: list[int]) -> list[dict]:
    """One row per (query, cell, source, cap)."""
    rows = []
    for qi, f in enumerate(frames):
        image = f.load_image()
        for name in loc.cells:
            cell = loc.cell(name)
            grey, Ks = query_image(image, f.K, cell.image_height)
            feats = cell.encode(grey)
            pix = cell.pixels(feats)
            sources = {"memory": cell.memory_coords(feats)} if cell.memory is not None else {}
            sources.update({f"head{j}": xyz for j, xyz in enumerate(cell.head_coords(feats))})
            for source, xyz in sources.items():
                for cap in caps:
                    t0 = time.perf_counter()
                    r = solve_pose(pix, xyz, Ks, SolverConfig(max_iterations=cap))
                    ms = 1e3 * (time.perf_counter() - t0)
                    right = False
                    if r.ok:
                        rot, tr = pose_error(r.pose, f.pose)
                        right = bool(tr < RIGHT_M and rot < RIGHT_DEG)
                    rows.append({"query": qi, "cell": name, "source": source, "cap": cap,
                                 "ok": bool(r.ok), "right": right, "inliers": int(r.inliers),
                                 "ms": round(ms, 2)})
    return rows


def site_accuracy(site: Path, frames, cell_heads: bool, sequence: bool) -> dict:
    """The site's accuracy and median query time with its cells' heads on or off (site_bench's
    queries and scoring: no prior, or each confident pose the next query's prior)."""
    from acesel_ros.site.localizer import SiteLocalizer

    loc = SiteLocalizer(site, device="cpu", max_loaded_cells=64, cell_heads=cell_heads)
    try:
        rows = run_site_queries(loc, frames, sequence)
    finally:
        loc.close()
    return {"cell_heads": cell_heads, "sequence": sequence, **accuracy(rows, frames)}


def summary(rows: list[dict], caps: list[int]) -> list[str]:
    groups = defaultdict(list)
    for r in rows:
        groups[(r["source"], r["cap"])].append(r)
    out = ["| source | cap | runs | confident | right | wrong | RANSAC ms: pose / failure |",
           "| --- | --- | --- | --- | --- | --- | --- |"]
    for (source, cap), rs in sorted(groups.items(), key=lambda kv: (kv[0][0], -kv[0][1])):
        ok = [r["ms"] for r in rs if r["ok"]]
        fail = [r["ms"] for r in rs if not r["ok"]]
        right = sum(r["right"] for r in rs)
        out.append(f"| {source} | {cap} | {len(rs)} | {len(ok)} | {right} | {len(ok) - right} | "
                   f"{np.median(ok) if ok else 0:.1f} / {np.median(fail) if fail else 0:.1f} |")
    top = max(caps)
    at = {(r["query"], r["cell"], r["source"], r["cap"]): r for r in rows}
    for cap in sorted(caps, reverse=True)[1:]:
        lost = [k for k in at if k[3] == top and at[k]["right"]
                and not at[(k[0], k[1], k[2], cap)]["right"]]
        out.append(f"\nright at {top} and not at {cap}: {len(lost)}")
    heads_only = [k for k, r in at.items() if k[3] == top and k[2] != "memory" and r["right"]
                  and (k[0], k[1], "memory", top) in at
                  and not at[(k[0], k[1], "memory", top)]["right"]]
    out.append(f"\nright head poses where the memory's was not: {len(heads_only)}")
    return out


def _main(argv) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--site", required=True, type=Path)
    p.add_argument("--scene", required=True, type=Path, help="an ACE-layout scene (its test/)")
    p.add_argument("--out", required=True, type=Path)
    p.add_argument("--caps", default="10000", help="RANSAC max_iterations, comma-separated")
    p.add_argument("--threads", type=int, default=2)
    args = p.parse_args(argv)
    from acesel_ros.site.localizer import SiteLocalizer

    torch.set_num_threads(args.threads)
    caps = [int(c) for c in args.caps.split(",") if c]
    frames = read_ace_folder(args.scene, "test", require_poses=True)
    loc = SiteLocalizer(args.site, device="cpu", max_loaded_cells=64)
    try:
        rows = probe(loc, frames, caps)
    finally:
        loc.close()
    acc = [site_accuracy(args.site, frames, heads, seq)
           for rnd in range(2) for heads in ((False, True) if rnd == 0 else (True, False))
           for seq in (False, True)]
    lines = ["# A site cell's sources", "", f"site {args.site}, queries {args.scene}", "",
             *summary(rows, caps), "", "| cell_heads | walk order | within 5 cm | within 10 cm "
             "| query ms |", "| --- | --- | --- | --- | --- |"]
    lines += [f"| {a['cell_heads']} | {a['sequence']} | {a['pct_5cm5deg']} | {a['pct_10cm5deg']} "
              f"| {a['query_ms']} |" for a in acc]
    args.out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(args.out / "cell_sources.json",
                      json.dumps({"rows": rows, "accuracy": acc}) + "\n")
    write_text_atomic(args.out / "cell_sources.md", "\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


def main(argv=None) -> int:
    return run_main("cell_sources", _main, argv)


if __name__ == "__main__":
    sys.exit(main())
