"""Every input a command reads, behind one registry: the first reader whose `detect` accepts
the path reads it.

Detection order:
  1. bag: a rosbag2 folder (metadata.yaml) or a ROS 1 .bag / rosbag2 .mcap / .db3 file.
  2. NeRF-style capture: a transforms.json file, or a folder with transforms.json (or
     transforms_SPLIT.json) and no rgb/.
  3. LLFF capture: a folder with poses_bounds.npy and no rgb/.
  4. ACE layout: the folder holds rgb/, or it is a SCENE holding SPLIT/rgb/ (or train/ and
     test/).
  5. COLMAP model: cameras.bin + images.bin or cameras.txt + images.txt (binary wins where
     both are there) in the folder, in sparse/0/ or in sparse/.
Captures come before the ACE layout because a NeRF synthetic scene has train/ and test/
folders too, and before COLMAP because capture folders often keep the (binary) COLMAP model
they were made from. The split applies to ACE SCENEs and transforms_SPLIT.json only.
"""
from __future__ import annotations

from pathlib import Path
from typing import Optional, Sequence

from ..core.errors import InputError
from ..core.frames import Frame
from .reader_protocol import Reader, ReadOptions
from .readers import AceReader, BagReader, ColmapReader, LlffReader, NerfReader

READERS: tuple[Reader, ...] = (BagReader(), NerfReader(), LlffReader(), AceReader(),
                               ColmapReader())


def find_reader(path, options: Optional[ReadOptions] = None,
                readers: Sequence[Reader] = READERS) -> Reader:
    """The reader for `path`; InputError naming the path when it is missing or unrecognised."""
    options = options or ReadOptions()
    p = Path(path)
    if not p.exists():
        raise InputError(f"{p}: no such file or folder")
    for reader in readers:
        if reader.detect(p, options):
            return reader
    looked = ", ".join(r.looks_for(options) for r in readers)
    raise InputError(f"{p}: not a dataset or a bag (looked for {looked})")


def read_frames(path, options: Optional[ReadOptions] = None,
                readers: Sequence[Reader] = READERS) -> list[Frame]:
    """The frames of whatever `path` is (see the module docstring for the order)."""
    options = options or ReadOptions()
    return find_reader(path, options, readers).read(Path(path), options)
