"""One entry point for every dataset input a command accepts: `frames_from_path`.

Detection order for a folder:
  1. ACE layout (SPEC §2): the folder holds rgb/, or it is a SCENE holding SPLIT/rgb/ (train/test).
  2. NeRF-style capture: transforms.json (or transforms_SPLIT.json) in the folder
     (data/nerf_transforms.py). A transforms.json file itself is read too.
  3. LLFF capture: poses_bounds.npy beside images*/ (data/llff.py).
  4. COLMAP text model: cameras.txt + images.txt in the folder, in FOLDER/sparse/0/ or in
     FOLDER/sparse/. The split does not apply to a COLMAP model: all its images are returned.
The split does not apply to captures either (except transforms_SPLIT.json): all frames are returned.
Captures come before COLMAP because capture folders often keep the (binary) COLMAP model they
were made from.
Bags: a rosbag2 folder (metadata.yaml + .db3/.mcap) or a ROS 1 .bag file needs topic arguments, so
the CLI routes it to the bag reader before calling this function; the branch belongs just before the
final InputError below (and, for rosbag2 folders, before the COLMAP check).
"""
from __future__ import annotations

from pathlib import Path

from ..core.errors import InputError
from ..core.frames import Frame
from .ace_layout import read_ace_folder
from .colmap import read_colmap_model
from .llff import POSES_BOUNDS, read_llff
from .nerf_transforms import read_nerf_transforms, transforms_file


def colmap_model_dir(path: Path) -> Path | None:
    """The folder holding cameras.txt + images.txt: `path`, `path/sparse/0` or `path/sparse`."""
    for d in (path, path / "sparse" / "0", path / "sparse"):
        if (d / "cameras.txt").is_file() and (d / "images.txt").is_file():
            return d
    return None


def is_ace_folder(path: Path, split: str) -> bool:
    """An ACE folder itself, or a SCENE with SPLIT/rgb/ (or with both train/ and test/)."""
    return ((path / "rgb").is_dir() or (path / split / "rgb").is_dir()
            or ((path / "train").is_dir() and (path / "test").is_dir()))


def frames_from_path(path, split: str = "train", require_poses: bool = True) -> list[Frame]:
    """Frames of an ACE-layout folder/SCENE, a capture (transforms.json, poses_bounds.npy) or a
    COLMAP text model; InputError otherwise."""
    p = Path(path)
    if not p.exists():
        raise InputError(f"{p}: no such file or folder")
    if p.is_file() and p.suffix.lower() == ".json":
        return read_nerf_transforms(p, split)
    if p.is_dir():
        has_rgb = (p / "rgb").is_dir() or (p / split / "rgb").is_dir()
        if not has_rgb:  # (a NeRF synthetic scene has train/ and test/ image folders, no rgb/)
            if transforms_file(p, split) is not None:
                return read_nerf_transforms(p, split)
            if (p / POSES_BOUNDS).is_file():
                return read_llff(p)
        if is_ace_folder(p, split):
            return read_ace_folder(p, split=split, require_poses=require_poses)
        model = colmap_model_dir(p)
        if model is not None:
            return read_colmap_model(model)
        for d in (p, p / "sparse" / "0", p / "sparse"):
            if (d / "cameras.bin").is_file():
                raise InputError(f"{d}: binary COLMAP model; convert it with colmap model_converter "
                                 f"--input_path {d} --output_path {d} --output_type TXT")
    # (bag branch: see the module docstring)
    raise InputError(f"{p}: not a dataset (looked for rgb/, {split}/rgb/, transforms.json, "
                     f"{POSES_BOUNDS}, cameras.txt + images.txt, sparse/0/ and sparse/ holding them)")
