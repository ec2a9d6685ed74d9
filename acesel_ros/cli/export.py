"""`acesel-export INPUT --output DIR [--holdout-every N] [bag flags]`: the frames acesel-map would
train on, as an ACE-layout folder.

INPUT is anything acesel-map reads: an ACE folder or SCENE (its train/ split), a COLMAP model
(binary or text), a capture (transforms.json, poses_bounds.npy) or a bag (with the same bag flags
as acesel-map).
DIR gets rgb/ poses/ calibration/ (and depth/ when the input has depth): images undistorted as
PNG, their pinhole K, camera-to-world poses in OpenCV axes; each frame keeps its image's stem.
With --holdout-every N, frame i of the frames sorted by name goes to DIR/test when
i % N == N // 2 and to DIR/train otherwise, so `acesel-map DIR` maps the train split and
`acesel-evaluate --map MAP DIR` scores the held-out one.
Everything is written into a temporary folder beside DIR, then renamed: a failure leaves no DIR
(and a replaced DIR is removed only once the new one is in place).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..core.atomic import atomic_dir
from ..core.errors import InputError
from ..data.ace_layout import write_ace_folder
from ..data.holdout import holdout_split
from .bag_args import add_bag_arguments
from .common import run_main
from .input_args import read_input

PROG = "acesel-export"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=PROG, description="Write the frames acesel-map would train on (any input it reads; "
                               "bags with the same flags) as an ACE-layout folder: rgb/, poses/, "
                               "calibration/, depth/; optionally split into train/ and test/.")
    p.add_argument("input", metavar="INPUT",
                   help="ACE-layout folder or SCENE, COLMAP model folder, capture folder "
                        "(transforms.json or poses_bounds.npy), or bag (rosbag2 folder, .mcap/.db3 "
                        "file, ROS 1 .bag)")
    p.add_argument("--output", "-o", required=True, metavar="DIR", help="ACE-layout folder to write")
    p.add_argument("--holdout-every", type=int, default=None, metavar="N",
                   help="write DIR/train and DIR/test: frame i (sorted by name) is a test frame when "
                        "i %% N == N // 2 (N >= 2)")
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
    if args.holdout_every is not None and args.holdout_every < 2:
        raise InputError(f"--holdout-every: must be at least 2, got {args.holdout_every}")
    frames = read_input(args.input, args, "train", progress=not args.quiet,
                        show_summary=not args.quiet)
    if not frames:
        raise InputError(f"{args.input}: no frames to export")
    splits = None
    if args.holdout_every:
        try:
            splits = holdout_split(frames, args.holdout_every)
        except InputError as exc:
            raise InputError(f"--holdout-every {args.holdout_every}: {exc}") from None
    with atomic_dir(out, replace=True) as tmp:
        if splits is None:
            write_ace_folder(frames, tmp)
        else:
            write_ace_folder(splits[0], tmp, split="train")
            write_ace_folder(splits[1], tmp, split="test")
    if not args.quiet:
        detail = "" if splits is None else f" (train {len(splits[0])}, test {len(splits[1])})"
        print(f"wrote {len(frames)} frames to {out}{detail}", file=sys.stderr)
    return out


def _main(argv) -> int:
    export(build_parser().parse_args(argv))
    return 0


def main(argv=None) -> int:
    return run_main(PROG, _main, argv)


if __name__ == "__main__":
    sys.exit(main())
