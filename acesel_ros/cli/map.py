"""acesel-map: train a map from an image folder (ACE layout), a COLMAP model, a capture
(transforms.json, poses_bounds.npy) or a bag; with --site, a site of many cells (cli/site_map.py)."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..core.config import AUTO_CHOICE, DEFAULT_PRESET, PRESET_NAMES, STRATEGIES, resolve_preset
from ..core.errors import InputError
from .bag_args import add_bag_arguments
from .common import add_common, mapping_config, merge_settings, run_main, settings
from .input_args import read_input
from .site_map import add_site_arguments, run_site, site_flags_without_site

# config fields that have a flag of their own (named in errors instead of --set FIELD)
FLAGS = {"preset": "--preset", "sampling.strategy": "--sampling", "heads": "--heads",
         "seed": "--seed", "minutes": "--minutes", "device": "--device"}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="acesel-map", description=__doc__)
    p.add_argument("input", help="ACE-layout SCENE or folder, COLMAP model folder, capture folder "
                                  "(transforms.json or poses_bounds.npy), or bag")
    p.add_argument("--output", required=True, metavar="MAP",
                   help="map file to write (.acesel); with --site, the site folder")
    p.add_argument("--sampling", choices=STRATEGIES, default="attention_edge")
    p.add_argument("--preset", choices=list(PRESET_NAMES), default=DEFAULT_PRESET,
                   help=f"mapping schedule (default {DEFAULT_PRESET}, a name for {AUTO_CHOICE}, on inputs "
                        "with and without depth; budget: within --minutes, sized to this machine, with a "
                        "scene memory, and depth recovered from the poses where the input has none; "
                        "cpu_wide: a slower fixed schedule; cpu: a quicker, less accurate one; paper: "
                        "ACE's, for a GPU; compared in docs/benchmarks.md)")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                   help="change a field of the preset (repeatable), e.g. more head training: "
                        "--set max_iterations=8100 --set epochs=60; nested fields as "
                        "sampling.FIELD or loss.FIELD, e.g. --set sampling.sigma=0.2; every field, its "
                        "default and range: docs/reference.md, \"acesel-map --set fields\"")
    p.add_argument("--minutes", type=float, default=None, metavar="N",
                   help="wall-clock budget of the whole run: the buffer fills for a share of it and "
                        "the head trains as many iterations as fit in the rest (default: the preset's)")
    p.add_argument("--heads", type=int, default=1, help="ensemble: K heads over K regions")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-depth", action="store_true", help="ignore depth/ even when present")
    p.add_argument("--plots", default=None, metavar="DIR",
                   help="write training-curve and sampling-overlay PNGs here (default: beside MAP)")
    add_common(p)
    add_bag_arguments(p)
    add_site_arguments(p)
    return p


def _main(argv) -> int:
    from ..core.schedule_record import fixed_schedule_flags
    from ..core.trainer import train_map

    args = build_parser().parse_args(argv)
    base = dict(heads=args.heads, seed=args.seed, device=args.device, use_depth=not args.no_depth,
                sampling={"strategy": args.sampling})
    if args.minutes is not None:
        base["minutes"] = args.minutes
    overrides = merge_settings(base, settings(args))
    name = resolve_preset(args.preset)
    cfg = mapping_config(name, overrides, FLAGS)  # a bad value fails before the input is read
    given = site_flags_without_site(args)
    if given:
        raise InputError(f"{', '.join(given)}: site options given without --site")
    if args.site:
        return run_site(args, overrides)
    frames = read_input(args.input, args, "train", progress=not args.quiet)
    out = Path(args.output)
    plots = Path(args.plots) if args.plots else out.parent / (out.stem + "_plots")
    s = train_map(frames, out, cfg, progress=not args.quiet, encoder_path=args.encoder, plots_dir=plots)
    t = s["time_s"]
    print(f"map: {out} ({s['map_bytes'] / 1e6:.1f} MB) from {s['frames']} frames"
          f"{' with depth' if s['with_depth'] else ''}, sampling {args.sampling}, preset {name}, "
          f"{len(s['heads'])} head(s), buffer {s['buffer']}, "
          f"{'/'.join(str(h['iterations']) for h in s['heads'])} head iterations"
          f"{memory_line(s)}; "
          f"time {t['total']:.0f} s "
          f"{'' if not s['budget_s'] else '(budget ' + format(s['budget_s'], '.0f') + ' s) '}"
          f"(attention {t['attention']:.0f}, buffer {t['buffer']:.0f}, heads {t['heads']:.0f}"
          f"{', memory ' + format(t['memory'], '.0f') if s['memory_rows'] else ''}); "
          f"plots in {plots}")
    if s.get("fixed_schedule"):
        print(f"the budget reached: to make a map of this size again, reproducibly (seed "
              f"{s['seed']}, {s['threads']} torch threads): --preset {name} "
              f"{fixed_schedule_flags(s['fixed_schedule'])}")
    return 0


def memory_line(s: dict) -> str:
    """', depth recovered from the poses for P % of cells' where it was, then ', scene memory of
    N rows (labels: a from depth, b triangulated, c by the head)', or ''."""
    pd = s.get("pose_depth")
    out = f", depth recovered from the poses for {100 * pd['coverage']:.0f} % of cells" if pd else ""
    if not s["memory_rows"]:
        return out
    lab = s["memory_labels"]
    return out + (f", scene memory of {s['memory_rows']} rows (labels: {lab['depth']} from depth, "
                  f"{lab['triangulated']} triangulated, {lab['head']} by the head)")


def main(argv=None) -> int:
    return run_main("acesel-map", _main, argv)


if __name__ == "__main__":
    sys.exit(main())
