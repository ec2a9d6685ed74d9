"""`acesel-export BAG --output DIR [bag flags]`: the frames a bag gives mapping, as an ACE folder.

DIR gets rgb/ poses/ calibration/ (and depth/ with --depth-topic): exactly the selection
acesel-map would train on with the same flags. Written into DIR.tmp-XXXX, then renamed.
"""
from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
from pathlib import Path

from ..core.errors import InputError
from ..data.ace_layout import write_ace_folder
from ..data.rosbag import format_summary, read_bag_frames
from .bag_args import add_bag_arguments, bag_source_from_args

PROG = "acesel-export"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=PROG, description="Write the frames a bag gives mapping (same flags as acesel-map) "
                               "as an ACE-layout folder: rgb/, poses/, calibration/, depth/.")
    p.add_argument("bag", metavar="BAG", help="rosbag2 folder, .mcap/.db3 file or ROS 1 .bag")
    p.add_argument("--output", "-o", required=True, metavar="DIR", help="ACE-layout folder to write")
    p.add_argument("--force", action="store_true", help="replace DIR if it exists")
    p.add_argument("--quiet", "-q", action="store_true", help="no progress bar or summary")
    add_bag_arguments(p)
    return p


def export(args) -> Path:
    out = Path(args.output).expanduser()
    if out.exists() and not args.force:
        raise InputError(f"{out}: already exists (use --force to replace it)")
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: exists and is not a folder")
    src = bag_source_from_args(args.bag, args)
    frames, summary = read_bag_frames(src, progress=not args.quiet)
    if not args.quiet:
        print(format_summary(summary), file=sys.stderr)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f"{out.name}.tmp-", dir=out.parent))
    old = None
    try:
        write_ace_folder(frames, tmp)
        if out.exists():
            old = Path(tempfile.mkdtemp(prefix=f"{out.name}.old-", dir=out.parent))
            os.replace(out, old / out.name)
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        if old is not None and not out.exists() and (old / out.name).exists():
            os.replace(old / out.name, out)  # put the previous folder back
        raise
    finally:
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    if not args.quiet:
        print(f"wrote {len(frames)} frames to {out}", file=sys.stderr)
    return out


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        export(args)
    except InputError as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return 1
    except Exception as e:  # noqa: BLE001  (exit 1, one line, no traceback)
        print(f"{PROG}: error: {type(e).__name__}: {' '.join(str(e).split())}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
