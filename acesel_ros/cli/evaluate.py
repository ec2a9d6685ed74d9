"""acesel-evaluate: localize posed frames (an ACE-layout folder or SCENE's test split, a
capture, a COLMAP model or a bag) with a map file or a site folder and score the poses against
theirs."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from ..core.geometry import pose_error
from ..core.atomic import write_text_atomic
from .bag_args import add_bag_arguments
from .common import add_common, run_main
from .input_args import read_input
from .localize import localize_frames, open_localizer, poses_csv, site_line

THRESHOLDS = [(0.05, 5.0), (0.10, 10.0), (0.50, 5.0), (5.0, 10.0)]  # (metres, degrees)


def spread(poses: list[np.ndarray]) -> float:
    """Largest distance of a camera from the cameras' mean position (the poses' own units);
    translation errors divided by it mean the same in metres and in a capture's arbitrary units."""
    c = np.stack([np.asarray(T)[:3, 3] for T in poses])
    return max(float(np.linalg.norm(c - c.mean(0), axis=1).max()), 1e-12)


def score(rows: list[dict], gts: list[np.ndarray]) -> tuple[list[tuple[float, float]], dict]:
    """Per-frame (rot deg, trans m) errors (inf when not localized) and the summary table."""
    errs = [pose_error(r["pose"], g) if r["ok"] else (np.inf, np.inf) for r, g in zip(rows, gts)]
    rot = np.array([e[0] for e in errs])
    tr = np.array([e[1] for e in errs])
    n = max(1, len(errs))
    summary = {"frames": len(errs), "localized": int(sum(r["ok"] for r in rows)),
               "median_rot_deg": float(np.median(rot)) if errs else float("nan"),
               "median_trans_cm": float(np.median(tr) * 100) if errs else float("nan"),
               "median_trans_pct_spread": 100.0 * float(np.median(tr)) / spread(gts) if errs else float("nan")}
    for m, d in THRESHOLDS:
        summary[f"within_{int(m * 100)}cm_{int(d)}deg_pct"] = 100.0 * float(np.sum((tr < m) & (rot < d))) / n
    return errs, summary


def table(summary: dict) -> str:
    lines = ["| metric | value |", "| --- | --- |",
             f"| frames localized | {summary['localized']}/{summary['frames']} |",
             f"| median rotation error | {summary['median_rot_deg']:.2f} deg |",
             f"| median translation error | {summary['median_trans_cm']:.1f} cm |",
             f"| median translation error / camera spread | {summary['median_trans_pct_spread']:.2f} % |"]
    for m, d in THRESHOLDS:
        lines.append(f"| within {m * 100:g} cm / {d:g} deg | "
                     f"{summary[f'within_{int(m * 100)}cm_{int(d)}deg_pct']:.1f} % |")
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="acesel-evaluate", description=__doc__)
    p.add_argument("folder", help="ACE-layout folder with poses/ (or SCENE: its test/ split), "
                                  "capture folder, COLMAP model folder or bag (with the bag flags)")
    p.add_argument("--map", required=True, metavar="MAP", help="map file or site folder")
    p.add_argument("--output", default=None, metavar="CSV",
                   help="per-frame CSV (default: MAP stem + _eval.csv beside the map or site); "
                        "a trajectory PNG is written beside it")
    p.add_argument("--min-inliers", type=int, default=None)
    add_common(p)
    add_bag_arguments(p)
    return p


def evaluate(loc, frames, progress=True):
    rows = localize_frames(loc, frames, progress)
    errs, summary = score(rows, [f.pose for f in frames])
    return rows, errs, summary


def _main(argv) -> int:
    from ..core import plots

    args = build_parser().parse_args(argv)
    frames = read_input(args.folder, args, "test", require_poses=True, progress=not args.quiet,
                        show_summary=not args.quiet)  # bad input fails before the model loads
    loc = open_localizer(args.map, args.encoder, args.device, args.min_inliers)
    rows, errs, summary = evaluate(loc, frames, not args.quiet)
    out = Path(args.output) if args.output else Path(args.map).with_name(Path(args.map).stem + "_eval.csv")
    lines = poses_csv(rows).splitlines()
    lines[0] += ",rot_err_deg,trans_err_cm"
    for i, (r, t) in enumerate(errs, start=1):
        lines[i] += "," + ("" if not np.isfinite(r) else f"{r:.3f},{t * 100:.2f}")
        if not np.isfinite(r):
            lines[i] += ","
    write_text_atomic(out, "\n".join(lines) + "\n")
    gt = np.stack([f.pose[:3, 3] for f in frames])
    est = np.stack([r["pose"][:3, 3] if r["ok"] else np.full(3, np.nan) for r in rows])
    ok = np.array([r["ok"] for r in rows])
    png = out.with_suffix(".png")
    plots.trajectory(gt, est, ok, png, title=f"{Path(args.folder).name}: ground truth vs estimate")
    errors_png = out.with_name(out.stem + "_errors.png")
    plots.per_frame_errors([f.name for f in frames], np.array([e[0] for e in errs]),
                           np.array([e[1] for e in errs]), errors_png,
                           title=f"{Path(args.folder).name}: per-frame errors")
    print(table(summary))
    if site_line(loc, rows):
        print(site_line(loc, rows))
    print(f"per-frame CSV: {out}; per-frame errors: {errors_png}; trajectory: {png}")
    return 0


def main(argv=None) -> int:
    return run_main("acesel-evaluate", _main, argv)


if __name__ == "__main__":
    sys.exit(main())
