"""acesel-bench: mapping time, map size, per-frame latency (encoder / head / RANSAC) and
accuracy, for sampling strategies x presets x seeds.

Two modes:
- single scene (default): one generated demo room (or --scene SCENE); per-frame latency
  split encoder / head / RANSAC; writes bench.csv and bench.md into --out.
- scene families (--families / --ensemble / --sigma-gamma): the sampling ablation on the
  generated families of acesel_ros.data.scenes at equal training budget (one preset for
  every run); aggregates over seeds (mean ± std) and writes bench.md, bench.csv (one row per
  run), bench_summary.csv, bench.png (and ensemble.png / sigma_gamma.png) into --out.
  Finished runs are kept in --out/runs/*.json and reused when rerun (unless --fresh), so an
  interrupted benchmark resumes where it stopped.

Figures go to docs/benchmarks.md together with the command line that produced them.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import time
from pathlib import Path

import numpy as np

from . import bench_report as rep
from ..core.atomic import write_text_atomic
from .common import merge_settings, run_main, settings

SIGMAS = "0.1,0.2,0.3,0.4,0.5"
GAMMAS = "5,7"


def build_parser():
    p = argparse.ArgumentParser(prog="acesel-bench", description=__doc__.split("\n\n")[0])
    p.add_argument("--scene", default=None, help="ACE-layout SCENE (default: generate the demo room)")
    p.add_argument("--out", default="bench_out")
    p.add_argument("--strategies", default=None,
                   help="comma list (default: attention_edge,random; with --families: all four)")
    p.add_argument("--presets", "--preset", dest="presets", default="cpu",
                   help="comma list of presets (families mode: the first one, for every run)")
    p.add_argument("--seeds", default="0")
    p.add_argument("--scene-seed", type=int, default=7)
    p.add_argument("--train", type=int, default=None,
                   help="mapping frames (default 120; families: per family)")
    p.add_argument("--test", type=int, default=None, help="query frames (default 30; families: per family)")
    p.add_argument("--height", type=int, default=480)
    p.add_argument("--encoder", default=None)
    p.add_argument("--device", default="auto", choices=["auto", "cpu", "cuda"])
    p.add_argument("--no-depth", action="store_true", help="map RGB-only even if depth/ exists")
    p.add_argument("--latency-frames", type=int, default=10, help="640x480 frames timed per map")
    fam = p.add_argument_group("scene families (the sampling ablation)")
    fam.add_argument("--families", default=None,
                     help="comma list of scene families (room_plain,facade,large,lighting_occluders)")
    fam.add_argument("--ensemble", action="store_true", help="also K=4 heads vs K=1 on the `large` family")
    fam.add_argument("--ensemble-strategy", default="attention_edge")
    fam.add_argument("--sigma-gamma", default=None, metavar="FAMILY",
                     help="also the sigma x gamma table (attention_edge) on FAMILY")
    fam.add_argument("--sigmas", default=SIGMAS)
    fam.add_argument("--gammas", default=GAMMAS)
    fam.add_argument("--iterations", type=int, default=None,
                     help="override the preset's head iterations (smoke runs only; same for every run)")
    fam.add_argument("--buffer", type=int, default=None,
                     help="override the preset's buffer size (smoke runs only; same for every run)")
    fam.add_argument("--encoders", default=None, metavar="FILES",
                     help="also compare these encoder weight files (comma list) at equal mapping budget "
                          "on --encoder-families with --encoder-strategy")
    fam.add_argument("--encoder-families", default="room_plain,lighting_occluders")
    fam.add_argument("--encoder-strategy", default="attention_edge")
    fam.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                     help="change a MappingConfig field for every run (repeatable), e.g. "
                          "--set attention_iterations=300 or --set sampling.random_share=0.3: for "
                          "variants of the method at equal budget")
    fam.add_argument("--report-only", action="store_true",
                     help="train nothing: report the plan's finished runs (in --out/runs) and list the missing")
    fam.add_argument("--fresh", action="store_true", help="retrain runs already in --out/runs")
    fam.add_argument("--quiet", action="store_true", help="no per-run training progress bars")
    return p


def _list(text: str, what: str, cast=str) -> list:
    from ..core.errors import InputError

    try:
        items = [cast(s.strip()) for s in text.split(",") if s.strip()]
    except ValueError:
        raise InputError(f"--{what}: cannot parse {text!r}") from None
    if not items:
        raise InputError(f"--{what}: empty list")
    return items


# ---------------------------------------------------------------------------------------------
# single-scene mode (demo room; per-stage latency)


def latency(loc, frames, n: int) -> dict:
    """Median ms per stage over n query frames at their native size (the demo's are 640x480)."""
    rows = []
    for f in frames[:n]:
        r = loc.localize(f.load_image(), f.K)
        rows.append({**r.timings, "total_ms": r.time_ms})
    return {k: float(np.median([r[k] for r in rows])) for k in rows[0]}


def single_scene(args) -> int:
    from ..core.config import preset
    from ..core.localizer import Localizer
    from ..core.trainer import train_map
    from ..data.ace_layout import read_ace_folder
    from ..data.synthetic import generate_scene
    from .evaluate import evaluate

    out = Path(args.out)
    scene = Path(args.scene) if args.scene else out / f"scene_{args.scene_seed}"
    if not args.scene and not (scene / "train").is_dir():
        generate_scene(scene, seed=args.scene_seed, n_train=args.train or 120, n_test=args.test or 30,
                       height=args.height)
    train = read_ace_folder(scene, "train")
    test = read_ace_folder(scene, "test")
    results = []
    for pname in _list(args.presets, "presets"):
        for strat in _list(args.strategies or "attention_edge,random", "strategies"):
            for seed in _list(args.seeds, "seeds", int):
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


# ---------------------------------------------------------------------------------------------
# families mode (the sampling ablation)


def plan(args) -> list[dict]:
    """The runs to do: dicts with experiment, family, strategy, heads, sigma, gamma, preset, seed."""
    from ..core.config import STRATEGIES, SamplingConfig
    from ..core.errors import InputError
    from ..data.scenes import FAMILIES

    presets = _list(args.presets, "preset")
    if len(presets) > 1:
        raise InputError("--preset: the families benchmark runs one preset for every run (equal budget); "
                         f"got {', '.join(presets)}")
    pname = presets[0]
    seeds = _list(args.seeds, "seeds", int)
    base = SamplingConfig(**settings(args).get("sampling", {}))  # --set sampling.sigma=... etc.
    runs = []

    def add(experiment, family, strategy, heads=1, sigma=base.sigma, gamma=base.gamma_px, encoder=None):
        if family not in FAMILIES:
            raise InputError(f"unknown scene family {family!r} (choose from {', '.join(FAMILIES)})")
        if strategy not in STRATEGIES:
            raise InputError(f"--strategies: unknown strategy {strategy!r} "
                             f"(choose from {', '.join(STRATEGIES)})")
        for seed in seeds:
            run = {"experiment": experiment, "family": family, "strategy": strategy, "heads": heads,
                   "sigma": float(sigma), "gamma": float(gamma), "preset": pname, "seed": seed}
            if encoder:
                run["encoder"] = encoder
            runs.append(run)

    if args.families:
        for fam in _list(args.families, "families"):
            for strat in _list(args.strategies or ",".join(STRATEGIES), "strategies"):
                add("strategies", fam, strat)
    if args.ensemble:
        for k in (1, 4):
            add("ensemble", "large", args.ensemble_strategy, heads=k)
    if args.sigma_gamma:
        for g in _list(args.gammas, "gammas", float):
            for s in _list(args.sigmas, "sigmas", float):
                if not 0 < s <= 1 or g < 0:
                    raise InputError(f"--sigmas/--gammas: sigma must be in (0, 1], gamma >= 0 (got {s}, {g})")
                add("sigma_gamma", args.sigma_gamma, "attention_edge", sigma=s, gamma=g)
    if args.encoders:
        for enc in _list(args.encoders, "encoders"):
            if not Path(enc).is_file():
                raise InputError(f"--encoders: {enc}: encoder weights file not found")
            for fam in _list(args.encoder_families, "encoder-families"):
                add("encoders", fam, args.encoder_strategy, encoder=enc)
    return runs


def run_key(run: dict) -> str:
    """File-safe identity of a run; the experiment is not part of it, so a configuration
    shared by two experiments (e.g. K=1 on `large`) is trained once. A run with its own
    encoder (the encoders experiment) carries that file's name."""
    enc = f"_{Path(run['encoder']).stem}" if run.get("encoder") else ""
    return (f"{run['family']}_{run['strategy']}_k{run['heads']}_s{run['sigma']:g}_g{run['gamma']:g}"
            f"_{run['preset']}{enc}_seed{run['seed']}")


def scene_dir(root: Path, family: str, seed: int, n_train, n_test, height: int) -> tuple[Path, int, int]:
    """Where the generated scene of a family lives, with its frame counts (defaults filled in)."""
    from ..data.scenes import FAMILIES

    fam = FAMILIES[family]
    n_train = fam.n_train if n_train is None else n_train
    n_test = fam.n_test if n_test is None else n_test
    return root / f"{family}_s{seed}_{n_train}x{n_test}_h{height}", n_train, n_test


def ensure_scene(root: Path, family: str, seed: int, n_train, n_test, height: int) -> Path:
    """The generated scene folder for a family (reused when its scene.json matches)."""
    from ..data.scenes import generate_family

    path, n_train, n_test = scene_dir(root, family, seed, n_train, n_test, height)
    meta = path / "scene.json"
    if meta.is_file():
        m = json.loads(meta.read_text())
        if (m.get("family"), m.get("seed"), m.get("n_train"), m.get("n_test"), m.get("height")) == \
                (family, seed, n_train, n_test, height):
            return path
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    t0 = time.time()
    print(f"generating scene {family} (seed {seed}, {n_train}+{n_test} frames, {height} px) ...", flush=True)
    generate_family(family, tmp, seed=seed, n_train=n_train, n_test=n_test, height=height)
    shutil.rmtree(path, ignore_errors=True)
    os.replace(tmp, path)
    print(f"  {path} ({time.time() - t0:.0f} s)", flush=True)
    return path


def smoke(args) -> dict:
    """Preset fields shrunk for every run (smoke runs): head iterations, buffer size."""
    out = {"max_iterations": args.iterations, "buffer_size": args.buffer}
    return {k: v for k, v in out.items() if v}


def overrides(args) -> dict:
    """Every field changed from the preset for every run: smoke shrinking and --set."""
    return {**smoke(args), **settings(args)}


def run_one(run: dict, scene: Path, args, map_path: Path) -> dict:
    """Train one map and evaluate it on the scene's test split; a flat result row."""
    from ..core.config import preset
    from ..core.localizer import Localizer
    from ..core.trainer import train_map
    from ..data.ace_layout import read_ace_folder
    from .evaluate import evaluate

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
    rows, _, acc = evaluate(loc, test, progress=False)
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
            "query_ms": round(float(np.median([r["time_ms"] for r in rows])), 1),
            **{k: round(v, 1) for k, v in stage.items()}}


def report(rows: list[dict], args, missing=()) -> tuple[str, list[dict]]:
    """The Markdown report and the aggregated rows of every experiment in `rows`."""
    from ..data.scenes import FAMILIES

    pname = _list(args.presets, "preset")[0]
    over, changed = smoke(args), settings(args)
    iters = f" with overrides {over} (a smoke run, not a benchmark)" if over else ""
    iters += f", changed for every run: {changed}" if changed else ""
    parts = [f"Preset `{pname}` for every run{iters}; seeds {args.seeds}; scene seed {args.scene_seed}; "
             f"mean ± std over seeds (`(+k ∞)`: k runs localized under half the queries)."]
    encoders = sorted({str(r["encoder_sha256"]) for r in rows if r.get("encoder_sha256")})
    if encoders:
        parts[0] += f" Encoder sha256 {', '.join(encoders)}…"
    aggs = rep.aggregate(rows)
    cols = ["localized_pct", "med_rot_deg", "med_trans_cm", "pct_5cm5deg", "pct_10cm10deg", "pct_50cm5deg",
            "map_s", "map_mb"]
    headline = {f: FAMILIES[f].headline for f in FAMILIES}
    strat = [a for a in aggs if a["experiment"] == "strategies"]
    if strat:
        parts.append("### Sampling strategies at equal training budget\n\nBold: best of the family in its "
                     "headline threshold (" + ", ".join(f"{f}: {headline[f]}" for f in
                                                        dict.fromkeys(a["family"] for a in strat)) + ").\n\n"
                     + rep.group_table(strat, ["family", "strategy"], cols, headline, "family"))
    ens = [a for a in aggs if a["experiment"] == "ensemble"]
    if ens:
        parts.append(f"### Ensemble on `large` ({args.ensemble_strategy}): K heads\n\n"
                     + rep.group_table(ens, ["family", "heads"], cols))
    enc = [a for a in aggs if a["experiment"] == "encoders"]
    if enc:
        parts.append(f"### Encoders at equal mapping budget ({args.encoder_strategy})\n\n"
                     + rep.group_table(enc, ["family", "encoder"], cols, headline, "family"))
    sg = [a for a in aggs if a["experiment"] == "sigma_gamma"]
    if sg:
        fam = sg[0]["family"]
        m = headline[fam]
        parts.append(f"### sigma x gamma on `{fam}` (attention_edge)\n\n{rep.HEADERS[m]}:\n\n"
                     + rep.grid_table(sg, "sigma", "gamma", m) + "\n\nMedian translation error (cm):\n\n"
                     + rep.grid_table(sg, "sigma", "gamma", "med_trans_cm") + "\n\n"
                     + rep.group_table(sg, ["sigma", "gamma"], cols))
    if missing:
        parts.append(f"Not yet run ({len(missing)}; this report covers the finished runs only): "
                     + ", ".join(f"`{m}`" for m in missing))
    return "\n\n".join(parts) + "\n", aggs


def write_outputs(rows: list[dict], args, plots: bool, missing=()) -> tuple[str, list[str]]:
    """Write bench.md, bench.csv, bench_summary.csv (and with `plots` the PNGs): (md, PNG names)."""
    out = Path(args.out)
    md, aggs = report(rows, args, missing)
    write_text_atomic(out / "bench.csv", rep.csv_text(rows))
    write_text_atomic(out / "bench_summary.csv", rep.csv_text(aggs))
    write_text_atomic(out / "bench.md", md)
    pngs = []
    if plots:
        strat = [a for a in aggs if a["experiment"] == "strategies"]
        if strat:
            rep.bar_plot(strat, out / "bench.png", "family", "strategy",
                         title="sampling strategies (mean ± std over seeds)")
            pngs.append("bench.png")
        ens = [a for a in aggs if a["experiment"] == "ensemble"]
        if ens:
            rep.bar_plot(ens, out / "ensemble.png", "family", "heads", title="ensemble on large")
            pngs.append("ensemble.png")
        enc = [a for a in aggs if a["experiment"] == "encoders"]
        if enc:
            rep.bar_plot(enc, out / "encoders.png", "family", "encoder", title="encoders (mean ± std over seeds)")
            pngs.append("encoders.png")
        sg = [a for a in aggs if a["experiment"] == "sigma_gamma"]
        if sg:
            rep.line_plot(sg, out / "sigma_gamma.png", "sigma", "gamma",
                          ["med_trans_cm", "pct_5cm5deg", "pct_10cm10deg", "pct_50cm5deg"],
                          title=f"sigma x gamma on {sg[0]['family']} (attention_edge)")
            pngs.append("sigma_gamma.png")
    return md, pngs


def summary_lines(rows: list[dict]) -> list[str]:
    """Per family: the best strategy by its headline metric and attention_edge vs random;
    K=4 vs K=1 on `large`; the best (sigma, gamma)."""
    from ..data.scenes import FAMILIES

    lines = []
    every = rep.aggregate(rows)
    aggs = [a for a in every if a["experiment"] == "strategies"]
    for fam in dict.fromkeys(a["family"] for a in aggs):
        m = FAMILIES[fam].headline
        block = [a for a in aggs if a["family"] == fam]
        best = rep.best_by(block, m)
        text = (f"{fam}: best {best['strategy']} ({m} {rep.cell(best, m)})" if best
                else f"{fam}: no single best in {m}")
        by = {a["strategy"]: a for a in block}
        if "attention_edge" in by and "random" in by:
            text += (f"; attention_edge {rep.cell(by['attention_edge'], m)} vs random "
                     f"{rep.cell(by['random'], m)}")
        lines.append(text)
    ens = {a["heads"]: a for a in every if a["experiment"] == "ensemble"}
    if ens:
        m = FAMILIES["large"].headline
        lines.append("ensemble on large: " + " vs ".join(f"K={k} {m} {rep.cell(a, m)}, median "
                                                          f"{rep.cell(a, 'med_trans_cm')} cm"
                                                          for k, a in sorted(ens.items(), reverse=True)))
    enc = [a for a in every if a["experiment"] == "encoders"]
    for fam in dict.fromkeys(a["family"] for a in enc):
        m = FAMILIES[fam].headline
        lines.append(f"encoders on {fam} ({m}): " + ", ".join(f"{a['encoder']} {rep.cell(a, m)}"
                                                            for a in enc if a["family"] == fam))
    sg = [a for a in every if a["experiment"] == "sigma_gamma"]
    if sg:
        m = FAMILIES[sg[0]["family"]].headline
        best = rep.best_by(sg, m)
        lines.append(f"sigma x gamma on {sg[0]['family']}: " +
                     (f"best sigma {best['sigma']:g}, gamma {best['gamma']:g} ({m} {rep.cell(best, m)})"
                      if best else f"no single best in {m}"))
    return lines


def families_mode(args) -> int:
    from ..core.config import preset
    from ..core.errors import InputError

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
    from ..core.encoder import load_encoder

    shas: dict = {}

    def sha_of(path) -> str:  # cached runs are only reused for the same encoder weights
        if path not in shas:
            shas[path] = load_encoder(path, "cpu")[1]
        return shas[path]

    scenes: dict[str, Path] = {}
    done: dict[str, dict] = {}
    rows, spent, trained, missing = [], 0.0, 0, []
    for i, run in enumerate(runs, 1):
        key = run_key(run)
        fam = run["family"]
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


def _main(argv) -> int:
    args = build_parser().parse_args(argv)
    if args.families or args.ensemble or args.sigma_gamma or args.encoders:
        return families_mode(args)
    return single_scene(args)


def main(argv=None) -> int:
    return run_main("acesel-bench", _main, argv)


if __name__ == "__main__":
    sys.exit(main())
