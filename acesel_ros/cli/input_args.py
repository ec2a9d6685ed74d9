"""The INPUT of acesel-map, acesel-export and acesel-evaluate: found through the reader
registry; a bag takes its topics from the bag flags, any other input refuses them."""
from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

from ..core.errors import InputError
from ..core.frames import Frame
from ..data.reader_protocol import Reader, ReadOptions
from ..data.registry import find_reader
from .bag_args import bag_flags_given, bag_source_from_args, format_summary


def _print_summary(summary: dict) -> None:
    print(format_summary(summary), file=sys.stderr)


def input_options(path, args, split: str = "train", require_poses: bool = True,
                  progress: bool = True, show_summary: bool = True) -> tuple[Reader, ReadOptions]:
    """The reader of `path` and the options it reads with: the split, and for a bag its topics
    from the bag flags on `args` (any other input refuses them); a bag's summary goes to
    stderr if `show_summary`."""
    options = ReadOptions(split=split, require_poses=require_poses, progress=progress)
    reader = find_reader(path, options)
    if reader.name == "bag":
        options = replace(options, bag=bag_source_from_args(path, args),
                          on_summary=_print_summary if show_summary else None)
    else:
        given = bag_flags_given(args)
        if given:
            raise InputError(f"{path}: bag options given ({', '.join(given)}), but this is not "
                             "a bag")
    return reader, options


def read_input(path, args, split: str = "train", require_poses: bool = True,
               progress: bool = True, show_summary: bool = True) -> list[Frame]:
    """The frames of `path` (an ACE folder or SCENE's `split`, a capture, a COLMAP model or a
    bag read with the bag flags on `args`); a bag's summary goes to stderr if `show_summary`."""
    reader, options = input_options(path, args, split, require_poses, progress, show_summary)
    return reader.read(Path(path), options)
