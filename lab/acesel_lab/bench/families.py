"""acesel-bench on the scene families: every planned run trained and evaluated at equal budget,
finished runs kept in --out/runs/*.json and reused when rerun (unless --fresh), so an
interrupted benchmark resumes; --report-only trains nothing and reports what is finished.
"""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from acesel_ros.cli.common import merge_settings
from acesel_ros.core.atomic import write_text_atomic
from acesel_ros.core.errors import InputError

from ..scenes.cache import ensure_scene, scene_dir
from ..scenes.real import REAL_CAPTURES, ensure_real_scene, missing_reason, real_root, real_scene_dir
from .outputs import summary_lines, write_outputs
from .plan import overrides, plan, run_key


def run_one(run: dict, scene: Path, args, map_path: Path) -> dict:
    """Train one map and evaluate it on the scene's test split; a flat result row."""
    from acesel_ros.cli.evaluate import evaluate, spread
    from acesel_lab.presets import preset
    from acesel_ros.core.localizer import Localizer
    from acesel_ros.core.trainer import train_map
    from acesel_ros.data.ace_layout import read_ace_folder

    train = read_ace_folder(scene, "train")
    test = read_ace_folder(scene, "test", require_poses=True)
    # the run's own strategy, sigma and gamma win over --set (whose sampling fields plan() used)
    cfg = preset(run["preset"], **merge_settings(overrides(args), dict(
        seed=run["seed"], heads=run["heads"], use_depth=not args.no_depth, device=args.device,
        sampling={"strategy": run["strategy"], "sigma": run["sigma"], "gamma_px": run["gamma"]})))
    map_path.parent.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    encoder = run.get("encoder") or args.encoder
    s = train_map(train, map_path, cfg, progress=not args.quiet, encoder_path=encoder)
    map_s = time.time() - t0
    loc = Localizer(map_path, encoder_path=encoder, device=args.device)
    rows, errs, acc = evaluate(loc, test, progress=False)
    size = spread([f.pose for f in test])
    near = sum(1 for rot, tr in errs if tr < 0.01 * size and rot < 1.0)
    stage = {k: float(np.median([r["timings"].get(k, np.nan) for r in rows]))
             for k in ("encoder_ms", "head_ms", "ransac_ms")}
    label = {"encoder": Path(run["encoder"]).name} if run.get("encoder") else {}
    return {**run, **label, "scene": scene.name, "depth": bool(s["with_depth"]), "frames_train": len(train),
            "frames_test": acc["frames"], "iterations": max(h["iterations"] for h in s["heads"]), "buffer": s["buffer"],
            "map_s": round(map_s, 1), "map_mb": round(s["map_bytes"] / 1e6, 3),
            "localized_pct": round(100.0 * acc["localized"] / max(1, acc["frames"]), 1),
            "med_rot_deg": round(acc["median_rot_deg"], 3), "med_trans_cm": round(acc["median_trans_cm"], 2),
            "pct_5cm5deg": round(acc["within_5cm_5deg_pct"], 1),
            "pct_10cm10deg": round(acc["within_10cm_10deg_pct"], 1),
            "pct_50cm5deg": round(acc["within_50cm_5deg_pct"], 1),
            "pct_500cm10deg": round(acc["within_500cm_10deg_pct"], 1),
            "med_trans_spread_pct": round(acc["median_trans_pct_spread"], 3),
            "pct_1spread_1deg": round(100.0 * near / max(1, len(errs)), 1),
            "query_ms": round(float(np.median([r["time_ms"] for r in rows])), 1),
            **{k: round(v, 1) for k, v in stage.items()}}


def families_mode(args) -> int:
    from acesel_lab.presets import preset

    if args.scene:
        raise InputError("--scene cannot be combined with --families/--ensemble/--sigma-gamma/--encoders "
                         "(the families are generated)")
    runs = plan(args)
    if not runs:
        raise InputError("nothing to run")
    out = Path(args.out)
    cfg = preset(runs[0]["preset"], **overrides(args))
    print(f"acesel-bench: {len(runs)} runs ({len({run_key(r) for r in runs})} distinct); budget per run: "
          f"preset {runs[0]['preset']}: {cfg.image_height} px, buffer {cfg.buffer_size}, "
          f"{f'up to {cfg.max_iterations}' if cfg.max_iterations else 'all'} iterations x batch "
          f"{cfg.batch_size} per head ({cfg.epochs:g} epochs of the buffer at most), attention warm-up {cfg.attention_iterations} "
          f"iterations (attention strategies)", flush=True)
    from acesel_ros.core.encoder import load_encoder

    shas: dict = {}

    def sha_of(path) -> str:  # cached runs are only reused for the same encoder weights
        if path not in shas:
            shas[path] = load_encoder(path, "cpu")[1]
        return shas[path]

    scenes: dict[str, Path] = {}
    done: dict[str, dict] = {}
    rows, spent, trained, missing = [], 0.0, 0, []
    root = real_root(getattr(args, "real_root", None))
    skipped = {}
    for fam in dict.fromkeys(r["family"] for r in runs):
        reason = missing_reason(fam, root) if fam in REAL_CAPTURES else None
        if reason:
            skipped[fam] = reason
            print(reason, flush=True)
    runs = [r for r in runs if r["family"] not in skipped]
    if not runs:
        raise InputError("nothing to run: " + "; ".join(skipped.values()))
    for i, run in enumerate(runs, 1):
        key = run_key(run)
        fam = run["family"]
        if fam not in scenes and fam in REAL_CAPTURES:
            scenes[fam] = (real_scene_dir(out / "scenes", fam) if args.report_only
                           else ensure_real_scene(out / "scenes", fam, root))
        if fam not in scenes:  # --report-only needs the scene's name only, not the scene
            where = (out / "scenes", fam, args.scene_seed, args.train, args.test, args.height)
            scenes[fam] = scene_dir(*where)[0] if args.report_only else ensure_scene(*where)
        encoder_sha = sha_of(run.get("encoder") or args.encoder)
        params = {**{k: v for k, v in run.items() if k not in ("experiment", "encoder")},
                  "scene": scenes[fam].name, "overrides": overrides(args), "encoder": encoder_sha,
                  "no_depth": args.no_depth}
        cache = out / "runs" / f"{key}.json"
        if key not in done and cache.is_file() and not args.fresh:
            saved = json.loads(cache.read_text())
            if saved.get("params") == params:
                done[key] = saved["row"]
                print(f"[{i}/{len(runs)}] {key}: reused {cache}", flush=True)
        if key not in done and args.report_only:
            missing.append(key)
            continue
        if key not in done:
            t0 = time.time()
            row = {**run_one(run, scenes[fam], args, out / "maps" / f"{key}.acesel"),
                   "encoder_sha256": encoder_sha[:16]}
            spent += time.time() - t0
            trained += 1
            write_text_atomic(cache, json.dumps({"params": params, "row": row}, indent=1) + "\n")
            done[key] = row
            left = len({run_key(r) for r in runs[i:]} - done.keys())
            r = done[key]
            print(f"[{i}/{len(runs)}] {key}: {r['localized_pct']} % localized, median "
                  f"{r['med_rot_deg']} deg / {r['med_trans_cm']} cm, mapping {r['map_s']} s"
                  f" | {spent / 60:.1f} min so far, ~{left * spent / trained / 60:.0f} min left", flush=True)
        rows.append({**done[key], "experiment": run["experiment"]})
        write_outputs(rows, args, plots=False)
    if not rows:
        raise InputError(f"--report-only: none of the {len(runs)} planned runs is finished in {out / 'runs'}")
    md, pngs = write_outputs(rows, args, plots=True, missing=sorted(set(missing)))
    print("\n" + md)
    print("summary:")
    for line in summary_lines(rows):
        print("  " + line)
    print(f"wrote into {out}: bench.md, bench.csv, bench_summary.csv, " + ", ".join(pngs))
    return 0
