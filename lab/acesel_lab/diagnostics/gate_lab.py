"""Sequence gating on a real map (not a test): the query frames of a scene, played in order
through core/gating.py with the real localizer, gate off and on.

Each frame is localized once (the solver's own bar lowered to the gate's lowest one, so that
low-inlier poses are there to judge); the results are then replayed through each gate setting.
A published pose is wrong when it is more than --wrong-m metres or --wrong-deg degrees from the
frame's true pose; recall = correct published poses / frames. Frames get stamps --dt apart.

    python -m acesel_lab.diagnostics.gate_lab --map scene.acesel --scene SCENE
    python -m acesel_lab.diagnostics.gate_lab --build /tmp/gatelab  # small generated room + map first

Ends with one JSON line of the results.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from acesel_ros.cli.common import run_main
from acesel_ros.core.gating import GateConfig, SequenceGate
from acesel_ros.core.geometry import pose_error


def build(out: Path, n_test: int) -> tuple[Path, Path]:
    from acesel_ros.core import trainer
    from ..tiny_schedule import tiny_preset
    from acesel_ros.data.ace_layout import read_ace_folder

    from ..scenes.synthetic import generate_scene

    scene = out / "scene"
    map_path = out / "scene.acesel"
    if not map_path.is_file():
        generate_scene(scene, seed=3, n_train=40, n_test=n_test, height=120)
        trainer.train_map(read_ace_folder(scene, "train"), map_path, tiny_preset(),
                          progress=False)
    return map_path, scene


def localize_all(map_path, scene, split, floor, device):
    from acesel_ros.core.localizer import Localizer
    from acesel_ros.data.ace_layout import read_ace_folder

    loc = Localizer(map_path, device=device, min_inliers=floor)
    frames = sorted(read_ace_folder(scene, split), key=lambda f: f.name)
    rows = []
    for f in frames:
        r = loc.localize(f.load_image(), f.K)
        rows.append({"name": f.name, "pose": r.pose if r.ok else None, "inliers": r.inliers,
                     "true": f.pose})
    return rows


def replay(rows, cfg: GateConfig, dt: float, wrong_m: float, wrong_deg: float) -> dict:
    gate = SequenceGate(cfg)
    published = wrong = 0
    for i, r in enumerate(rows):
        if r["pose"] is None:
            continue
        if gate.feed(i * dt, r["pose"], r["inliers"]).accepted:
            published += 1
            deg, m = pose_error(r["pose"], r["true"])
            wrong += int(m > wrong_m or deg > wrong_deg)
    n = len(rows)
    return {"published": published, "wrong": wrong,
            "wrong_share": round(wrong / published, 4) if published else None,
            "recall": round((published - wrong) / n, 4) if n else None,
            "counts": dict(gate.counts)}


def _main(argv) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--map")
    p.add_argument("--scene")
    p.add_argument("--build", metavar="DIR", help="generate a small room and map it first")
    p.add_argument("--n-test", type=int, default=60, help="query frames when building")
    p.add_argument("--split", default="test")
    p.add_argument("--device", default="cpu")
    p.add_argument("--dt", type=float, default=0.2, help="seconds between frame stamps")
    p.add_argument("--min-inliers", type=int, default=100)
    p.add_argument("--gate-min-inliers", type=int, default=40)
    p.add_argument("--confirm", type=int, default=2)
    p.add_argument("--jump-m", type=float, default=0.5)
    p.add_argument("--jump-deg", type=float, default=10.0)
    p.add_argument("--wrong-m", type=float, default=0.5)
    p.add_argument("--wrong-deg", type=float, default=10.0)
    args = p.parse_args(argv)
    if args.build:
        map_path, scene = build(Path(args.build), args.n_test)
    elif args.map and args.scene:
        map_path, scene = Path(args.map), Path(args.scene)
    else:
        p.error("give --map and --scene, or --build DIR")
    floor = min(args.gate_min_inliers, args.min_inliers)
    t0 = time.time()
    rows = localize_all(map_path, scene, args.split, floor, args.device)
    print(f"{len(rows)} frames localized in {time.time() - t0:.0f} s; inliers median "
          f"{np.median([r['inliers'] for r in rows]):.0f}")
    base = dict(min_inliers=args.min_inliers, max_jump_m=args.jump_m, max_jump_deg=args.jump_deg)
    settings = {
        "off": GateConfig(**base),
        "low_inliers": GateConfig(**base, low_inliers=args.gate_min_inliers),
        "confirm": GateConfig(**base, confirm_frames=args.confirm),
        "both": GateConfig(**base, low_inliers=args.gate_min_inliers,
                           confirm_frames=args.confirm),
    }
    results = {}
    print(f"{'gate':>12} {'published':>9} {'wrong':>5} {'wrong_share':>11} {'recall':>6}")
    for name, cfg in settings.items():
        r = replay(rows, cfg, args.dt, args.wrong_m, args.wrong_deg)
        results[name] = r
        share = "n/a" if r["wrong_share"] is None else f"{100 * r['wrong_share']:.1f}%"
        print(f"{name:>12} {r['published']:>9} {r['wrong']:>5} {share:>11} "
              f"{100 * r['recall']:>5.1f}%")
    print(json.dumps({"frames": len(rows), "map": str(map_path), "settings": {
        "min_inliers": args.min_inliers, "gate_min_inliers": args.gate_min_inliers,
        "confirm": args.confirm, "jump_m": args.jump_m, "jump_deg": args.jump_deg,
        "dt": args.dt, "wrong_m": args.wrong_m, "wrong_deg": args.wrong_deg},
        "results": results}))
    return 0


def main(argv=None) -> int:
    return run_main("gate_lab", _main, argv)


if __name__ == "__main__":
    sys.exit(main())
