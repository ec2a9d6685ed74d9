"""acesel-localize: localize every image of an ACE-layout folder (its poses/ are ignored), with
a map file or a site folder."""
from __future__ import annotations

import argparse
import sys
from collections import Counter
from typing import Optional

import numpy as np

from ..core.geometry import rotmat_to_quat
from ..core.atomic import write_text_atomic
from .common import add_common, run_main

COLUMNS = ["name", "ok", "qw", "qx", "qy", "qz", "tx", "ty", "tz", "inliers", "time_ms"]


def open_localizer(map_path, encoder_path=None, device: str = "auto",
                   min_inliers: Optional[int] = None):
    """The localizer of MAP: a site folder's (site/localizer.py, each query choosing its cells
    by retrieval) or a map file's."""
    from ..site.manifest import is_site

    if is_site(map_path):
        from ..site.localizer import SiteLocalizer
        return SiteLocalizer(map_path, encoder_path=encoder_path, device=device,
                             min_inliers=min_inliers)
    from ..core.localizer import Localizer
    return Localizer(map_path, encoder_path=encoder_path, device=device, min_inliers=min_inliers)


def localize_frames(localizer, frames, progress: bool = True) -> list[dict]:
    """One dict per frame: name, ok, pose (4x4 or None), inliers, time_ms, timings, and the
    cell of a site ("" for a map file)."""
    from tqdm import tqdm

    rows = []
    for f in tqdm(frames, desc="localize", unit="img", disable=not progress):
        res = localizer.localize(f.load_image(), f.K)
        rows.append({"name": f.name, "ok": res.ok, "pose": res.pose, "inliers": res.inliers,
                     "time_ms": res.time_ms, "timings": res.timings,
                     "cell": getattr(res, "cell", "")})
    return rows


def site_line(localizer, rows: list[dict]) -> str:
    """For a site: how many poses each cell gave and how many cell maps were loaded; "" for a
    map file."""
    counters = getattr(localizer, "counters", None)
    if counters is None:
        return ""
    c = counters()
    per_cell = Counter(r["cell"] for r in rows if r["ok"])
    cells = ", ".join(f"{name} {n}" for name, n in sorted(per_cell.items())) or "none"
    return (f"site: poses per cell: {cells}; {c.loads} cell loads, {c.evictions} evictions"
            + (f"; {len(c.broken)} cell map(s) refused, first: {c.broken[0][1]}"
               if c.broken else ""))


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
    p.add_argument("--map", required=True, metavar="MAP", help="map file or site folder")
    p.add_argument("--output", required=True, metavar="POSES.csv")
    p.add_argument("--min-inliers", type=int, default=None)
    add_common(p)
    return p


def _main(argv) -> int:
    from ..data.ace_layout import read_ace_folder

    args = build_parser().parse_args(argv)
    loc = open_localizer(args.map, args.encoder, args.device, args.min_inliers)
    frames = read_ace_folder(args.folder, split="test", require_poses=False)
    rows = localize_frames(loc, frames, progress=not args.quiet)
    write_text_atomic(args.output, poses_csv(rows))
    ok = sum(r["ok"] for r in rows)
    ms = np.median([r["time_ms"] for r in rows]) if rows else 0.0
    print(f"localized {ok}/{len(rows)} images, median {ms:.0f} ms/image -> {args.output}")
    if site_line(loc, rows):
        print(site_line(loc, rows))
    return 0


def main(argv=None) -> int:
    return run_main("acesel-localize", _main, argv)


if __name__ == "__main__":
    sys.exit(main())
