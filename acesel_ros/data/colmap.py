"""Read a COLMAP model, binary (cameras.bin + images.bin) or text (cameras.txt + images.txt),
as frames.

Where the model is: the folder given, its sparse/0 or its sparse (the first that holds one).
Where one folder holds both a binary and a text model, the binary one is read, as COLMAP itself
does. points3D is not read. Parsing: colmap_binary.py, colmap_text.py; camera models:
colmap_model.py (SIMPLE_PINHOLE, PINHOLE, SIMPLE_RADIAL, RADIAL, OPENCV, FULL_OPENCV).

For the models with distortion, `load_image()` returns the image undistorted onto the model's
own pinhole part (fx, fy, cx, cy), which is the frame's `K`; the image size is unchanged.
COLMAP's principal point is used as given (COLMAP puts pixel centres at +0.5, the same
convention as ACE's cx = w/2). Model poses are world-to-camera; frames carry camera-to-world.

Image folder, when not given: the first of MODEL/images, MODEL/../images, MODEL/../../images (the
usual PROJECT/sparse/0 layout) that holds the first listed image.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import Optional

from ..core.errors import InputError
from ..core.frames import Frame
from .colmap_binary import read_cameras_binary, read_images_binary
from .colmap_text import read_cameras_text, read_images_text
from .image_file import ImageFile
from .imagesize import image_size

_SUFFIXES = (".bin", ".txt")  # in this order: binary wins where a folder holds both


@dataclass(frozen=True)
class ModelFiles:
    """The cameras and images files of one model (either may be missing: reading says which)."""

    cameras: Path
    images: Path

    @property
    def folder(self) -> Path:
        return self.cameras.parent

    @property
    def binary(self) -> bool:
        return self.cameras.suffix == ".bin"


def _places(path: Path) -> tuple[Path, ...]:
    return (path, path / "sparse" / "0", path / "sparse")


def _files(folder: Path, suffix: str) -> ModelFiles:
    return ModelFiles(folder / f"cameras{suffix}", folder / f"images{suffix}")


def find_model(path) -> Optional[ModelFiles]:
    """The model in `path`, `path/sparse/0` or `path/sparse`: the first folder holding a whole
    one (binary before text); else the first holding part of one (cameras.* or images.*), whose
    reading names the missing file; None when there is none."""
    places = _places(Path(path))
    for d in places:
        for suffix in _SUFFIXES:
            m = _files(d, suffix)
            if m.cameras.is_file() and m.images.is_file():
                return m
    for d in places:
        for suffix in _SUFFIXES:
            m = _files(d, suffix)
            if m.cameras.is_file() or m.images.is_file():
                return m
    return None


def find_image_dir(model_dir: Path, first_image: str) -> Path:
    candidates = [model_dir / "images", model_dir.parent / "images", model_dir.parent.parent / "images"]
    for c in candidates:
        if (c / first_image).is_file():
            return c
    raise InputError(f"{model_dir}: image folder not found (looked for {first_image} in "
                     f"{', '.join(str(c) for c in candidates)}); pass the image folder explicitly")


def _frame_name(name: str) -> str:
    p = PurePosixPath(name.replace("\\", "/"))
    return str(p.with_suffix("")).replace("/", "_")


def read_colmap_model(path, image_dir=None) -> list[Frame]:
    """Frames (camera-to-world poses, pinhole K, undistorting loaders) of the COLMAP model in
    `path` (or its sparse/0, sparse), sorted by name."""
    model = find_model(path)
    if model is None:
        raise InputError(f"{path}: no COLMAP model (cameras.bin + images.bin or cameras.txt + "
                         f"images.txt) in it, in sparse/0/ or in sparse/")
    for f in (model.cameras, model.images):
        if not f.is_file():
            raise InputError(f"{f}: not found (a COLMAP model is {model.cameras.name} + "
                             f"{model.images.name})")
    if model.binary:
        cams = read_cameras_binary(model.cameras)
        entries = read_images_binary(model.images, cams)
    else:
        cams = read_cameras_text(model.cameras)
        entries = read_images_text(model.images, cams)
    image_dir = (find_image_dir(model.folder, entries[0].name) if image_dir is None
                 else Path(image_dir))
    if not image_dir.is_dir():
        raise InputError(f"{image_dir}: image folder not found")

    frames: list[Frame] = []
    seen: dict[str, str] = {}
    for e in entries:
        img_path = image_dir / e.name
        if not img_path.is_file():
            raise InputError(f"{e.where}: image file {img_path} not found")
        cam = cams[e.camera_id]
        size_from = f"camera {e.camera_id} in {model.cameras.name}"
        size = image_size(img_path)
        if size != (cam.width, cam.height):
            raise InputError(f"{img_path}: image is {size[0]}x{size[1]} but {size_from} is "
                             f"{cam.width}x{cam.height}")
        name = _frame_name(e.name)
        if name in seen:
            raise InputError(f"{e.where}: image name {e.name} clashes with {seen[name]}")
        seen[name] = e.name
        load = ImageFile(img_path, cam.width, cam.height, size_from, cam.undistorter)
        frames.append(Frame(name=name, K=cam.K.copy(), pose=e.pose, load_image=load,
                            load_depth=None, source=str(img_path)))
    frames.sort(key=lambda fr: fr.name)
    return frames
