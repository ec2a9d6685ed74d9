"""Look at a generated building (the `building` scene family): its plan from above with the
mapping walk and the queries, and a contact sheet of a few frames per room.

    python -m acesel_lab.diagnostics.building_views --out DIR [--seed 0] [--train 300] \
        [--test 60] [--height 120] [--per-room 4]

Writes DIR/building_plan.png (walls and boxes as drawn from the scene's own surfaces below
1 m, so open doors show as gaps; the walk coloured by room, a heading tick every few frames,
queries as crosses) and DIR/building_sheet.png (one row per room and the corridor: mapping
frames spread over the room's share of the walk, then one query).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from acesel_ros.cli.common import run_main
from acesel_ros.core.plots import save_figure

from ..scenes.families import build_family, render_view


def plan_figure(scene, path) -> None:
    """Top view: vertical surfaces reaching below 1 m (walls, jambs, boxes; not lintels), the
    mapping walk (a colour per room) with heading ticks, and the queries."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(12, 8))
    for q in scene.quads:
        n = np.cross(q.u, q.v)
        if abs(n[2]) > 1e-6 * np.linalg.norm(n) or min(q.origin[2], (q.origin + q.u + q.v)[2]) > 1.0:
            continue
        h = q.u if abs(q.u[2]) < 1e-9 else q.v
        a, b = q.origin, q.origin + h
        ax.plot([a[0], b[0]], [a[1], b[1]], "k-", lw=1.2 if q.origin[2] < 0 else 0.8)
    rooms = scene.info["frame_rooms"]
    names = sorted(set(rooms.values()))
    colour = {r: plt.cm.tab10(k % 10) for k, r in enumerate(names)}
    p = np.stack([T[:3, 3] for T in scene.train])
    ax.plot(p[:, 0], p[:, 1], "-", color="0.7", lw=0.6, zorder=1)
    for i, T in enumerate(scene.train):
        c = colour[rooms[f"map_{i:04d}"]]
        ax.plot(*T[:2, 3], ".", color=c, ms=3)
        if i % 3 == 0:
            f = T[:3, 2] * 0.35
            ax.plot([T[0, 3], T[0, 3] + f[0]], [T[1, 3], T[1, 3] + f[1]], "-", color=c, lw=0.6)
    for i, T in enumerate(scene.test):
        ax.plot(*T[:2, 3], "x", color=colour[rooms[f"query_{i:04d}"]], ms=6, mew=1.5)
    for s in scene.info["building"]["spaces"]:
        ax.text(*(np.add(s["lo"], s["hi"]) / 2), s["name"], ha="center", va="center", fontsize=9,
                color="0.3")
    ax.set_aspect("equal")
    ax.set(title=f"building seed {scene.seed}: {len(scene.train)} mapping frames (dots, heading ticks), "
                 f"{len(scene.test)} queries (crosses)", xlabel="x (m)", ylabel="y (m)")
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)


def contact_sheet(scene, per_room: int, path) -> float:
    """per_room mapping frames and one query of every room in a grid; returns seconds per frame."""
    import cv2

    from acesel_ros.core.atomic import write_bytes_atomic

    rooms = scene.info["frame_rooms"]
    names = sorted(set(rooms.values()))
    h, w = scene.height, scene.width
    rows, t0, count = [], time.time(), 0
    for name in names:
        mi = [i for i in range(len(scene.train)) if rooms[f"map_{i:04d}"] == name]
        qi = [i for i in range(len(scene.test)) if rooms[f"query_{i:04d}"] == name]
        picks = [scene.train[mi[int((j + 0.5) * len(mi) / per_room)]] for j in range(per_room)] if mi else []
        picks += [scene.test[qi[0]]] if qi else []
        tiles = []
        for k, T in enumerate(picks):
            img, _ = render_view(scene.quads, T, scene.K, h, w)
            count += 1
            img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
            label = f"{name} {'query' if k == len(picks) - 1 and qi else 'map'}"
            cv2.putText(img, label, (3, 12), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (0, 0, 255), 1)
            tiles.append(img)
        tiles += [np.zeros((h, w, 3), np.uint8)] * (per_room + 1 - len(tiles))
        rows.append(np.concatenate(tiles, 1))
    ok, buf = cv2.imencode(".png", np.concatenate(rows, 0))
    write_bytes_atomic(path, buf.tobytes())
    return (time.time() - t0) / max(1, count)


def _main(argv) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--train", type=int, default=None)
    p.add_argument("--test", type=int, default=None)
    p.add_argument("--height", type=int, default=120)
    p.add_argument("--per-room", type=int, default=4)
    args = p.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    scene = build_family("building", args.seed, args.train, args.test, args.height)
    plan_figure(scene, out / "building_plan.png")
    spf = contact_sheet(scene, args.per_room, out / "building_sheet.png")
    print(f"{out / 'building_plan.png'}, {out / 'building_sheet.png'} ({spf:.2f} s per {scene.width} x "
          f"{scene.height} frame)")
    return 0


def main(argv=None) -> int:
    return run_main("building_views", _main, argv)


if __name__ == "__main__":
    sys.exit(main())
