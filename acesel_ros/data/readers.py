"""The registered readers: one adapter per input format over its module's reader."""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from ..core.errors import InputError
from ..core.frames import Frame
from .ace_layout import holds_rgb, is_ace_folder, read_ace_folder
from .bag.reader import read_bag_frames
from .bag.source import is_bag
from .colmap import find_model, read_colmap_model
from .llff import POSES_BOUNDS, read_llff
from .nerf_transforms import TRANSFORMS, read_nerf_transforms, transforms_file
from .reader_protocol import ReadOptions


class BagReader:
    """A rosbag2 folder (metadata.yaml) or a .bag / .mcap / .db3 file; needs `options.bag`."""

    name = "bag"

    def looks_for(self, options: ReadOptions) -> str:
        return "metadata.yaml or a .bag/.mcap/.db3 file (bag)"

    def detect(self, path: Path, options: ReadOptions) -> bool:
        return is_bag(path)

    def read(self, path: Path, options: ReadOptions) -> list[Frame]:
        if options.bag is None:
            raise InputError(f"{path}: a bag; reading it needs an image topic and a pose source")
        frames, summary = read_bag_frames(replace(options.bag, path=path), options.progress)
        if options.on_summary is not None:
            options.on_summary(summary)
        return frames


class NerfReader:
    """A transforms.json file, or a folder with transforms.json / transforms_SPLIT.json (and
    no rgb/: an ACE folder exported beside a capture wins)."""

    name = "nerf"

    def looks_for(self, options: ReadOptions) -> str:
        return f"{TRANSFORMS} or transforms_{options.split}.json"

    def detect(self, path: Path, options: ReadOptions) -> bool:
        if path.is_file():
            return path.suffix.lower() == ".json"
        return (path.is_dir() and not holds_rgb(path, options.split)
                and transforms_file(path, options.split) is not None)

    def read(self, path: Path, options: ReadOptions) -> list[Frame]:
        return read_nerf_transforms(path, options.split)


class LlffReader:
    """A folder with poses_bounds.npy (and no rgb/)."""

    name = "llff"

    def looks_for(self, options: ReadOptions) -> str:
        return POSES_BOUNDS

    def detect(self, path: Path, options: ReadOptions) -> bool:
        return (path.is_dir() and not holds_rgb(path, options.split)
                and (path / POSES_BOUNDS).is_file())

    def read(self, path: Path, options: ReadOptions) -> list[Frame]:
        return read_llff(path)


class AceReader:
    """An ACE-layout folder (rgb/), or a SCENE holding SPLIT/rgb/ (or train/ and test/)."""

    name = "ace"

    def looks_for(self, options: ReadOptions) -> str:
        return f"rgb/, {options.split}/rgb/"

    def detect(self, path: Path, options: ReadOptions) -> bool:
        return path.is_dir() and is_ace_folder(path, options.split)

    def read(self, path: Path, options: ReadOptions) -> list[Frame]:
        return read_ace_folder(path, split=options.split, require_poses=options.require_poses)


class ColmapReader:
    """A COLMAP model, binary or text, in the folder, in sparse/0/ or in sparse/ (binary wins
    where one folder holds both; part of a model is detected, so that reading names what is
    missing)."""

    name = "colmap"

    def looks_for(self, options: ReadOptions) -> str:
        return ("cameras.bin + images.bin or cameras.txt + images.txt, sparse/0/ and sparse/ "
                "holding them")

    def detect(self, path: Path, options: ReadOptions) -> bool:
        return path.is_dir() and find_model(path) is not None

    def read(self, path: Path, options: ReadOptions) -> list[Frame]:
        return read_colmap_model(path)
