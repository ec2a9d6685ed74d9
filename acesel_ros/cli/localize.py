"""acesel-localize: localize every image of an ACE-layout folder (its poses/ are ignored)."""
from __future__ import annotations

import argparse
import sys

import numpy as np

from ..core.geometry import rotmat_to_quat
from ..core.atomic import write_text_atomic
from .common import add_common, run_main

COLUMNS = ["name", "ok", "qw", "qx", "qy", "qz", "tx", "ty", "tz", "inliers", "time_ms"]


def localize_frames(localizer, frames, progress: bool = True) -> list[dict]:
    """One dict per frame: name, ok, pose (4x4 or None), inliers, time_ms, timings."""
    from tqdm import tqdm

    rows = []
    for f in tqdm(frames, desc="localize", unit="img", disable=not progress):
        res = localizer.localize(f.load_image(), f.K)
        rows.append({"name": f.name, "ok": res.ok, "pose": res.pose, "inliers": res.inliers,
                     "time_ms": res.time_ms, "timings": res.timings})
    return rows


def poses_csv(rows: list[dict]) -> str:
    """POSES.csv text (docs/reference.md, "POSES.csv"): camera-to-world (q, t); empty pose fields
    when not ok."""
    lines = [",".join(COLUMNS)]
    for r in rows:
        if r["ok"]:
            q = rotmat_to_quat(r["pose"][:3, :3])
            t = r["pose"][:3, 3]
            pose = [f"{v:.9f}" for v in (*q, *t)]
        else:
            pose = [""] * 7
        lines.append(",".join([r["name"], "1" if r["ok"] else "0", *pose, str(r["inliers"]),
                               f"{r['time_ms']:.1f}"]))
    return "\n".join(lines) + "\n"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="acesel-localize", description=__doc__)
    p.add_argument("folder", help="ACE-layout folder (or SCENE: its test/ split)")
    p.add_argument("--map", required=True, metavar="MAP")
    p.add_argument("--output", required=True, metavar="POSES.csv")
    p.add_argument("--min-inliers", type=int, default=None)
    add_common(p)
    return p


def _main(argv) -> int:
    from ..core.localizer import Localizer
    from ..data.ace_layout import read_ace_folder

    args = build_parser().parse_args(argv)
    loc = Localizer(args.map, encoder_path=args.encoder, device=args.device, min_inliers=args.min_inliers)
    frames = read_ace_folder(args.folder, split="test", require_poses=False)
    rows = localize_frames(loc, frames, progress=not args.quiet)
    write_text_atomic(args.output, poses_csv(rows))
    ok = sum(r["ok"] for r in rows)
    ms = np.median([r["time_ms"] for r in rows]) if rows else 0.0
    print(f"localized {ok}/{len(rows)} images, median {ms:.0f} ms/image -> {args.output}")
    return 0


def main(argv=None) -> int:
    return run_main("acesel-localize", _main, argv)


if __name__ == "__main__":
    sys.exit(main())
