"""Read a COLMAP text model (cameras.txt + images.txt) as frames.

Binary models (cameras.bin) are not read: convert them with
`colmap model_converter --input_path sparse/0 --output_path sparse/0 --output_type TXT`.

Camera models: SIMPLE_PINHOLE, PINHOLE, SIMPLE_RADIAL, RADIAL, OPENCV, FULL_OPENCV. For the models
with distortion, `load_image()` returns the image undistorted onto the model's own pinhole part
(fx, fy, cx, cy), which is the frame's `K`; the image size is unchanged. COLMAP's principal point
is used as given (COLMAP puts pixel centres at +0.5, the same convention as ACE's cx = w/2).

images.txt poses are world-to-camera (qw qx qy qz tx ty tz); frames carry camera-to-world.
Image folder, when not given: the first of MODEL/images, MODEL/../images, MODEL/../../images (the
usual PROJECT/sparse/0 layout) that holds the first listed image.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path, PurePosixPath

import numpy as np

from ..core.errors import InputError
from ..core.frames import Frame, read_image
from ..core.geometry import intrinsics, invert, make_pose, quat_to_rotmat
from .imagesize import image_size
from ..io.undistort import Undistorter

# model -> (number of params, function params -> (fx, fy, cx, cy, OpenCV distortion coefficients))
_MODELS = {
    "SIMPLE_PINHOLE": (3, lambda p: (p[0], p[0], p[1], p[2], [])),
    "PINHOLE": (4, lambda p: (p[0], p[1], p[2], p[3], [])),
    "SIMPLE_RADIAL": (4, lambda p: (p[0], p[0], p[1], p[2], [p[3], 0.0, 0.0, 0.0])),
    "RADIAL": (5, lambda p: (p[0], p[0], p[1], p[2], [p[3], p[4], 0.0, 0.0])),
    "OPENCV": (8, lambda p: (p[0], p[1], p[2], p[3], list(p[4:8]))),
    # COLMAP's FULL_OPENCV is OpenCV's rational model: k1 k2 p1 p2 k3 k4 k5 k6.
    "FULL_OPENCV": (12, lambda p: (p[0], p[1], p[2], p[3], list(p[4:12]))),
}


@dataclass
class ColmapCamera:
    width: int
    height: int
    K: np.ndarray
    dist: np.ndarray  # OpenCV coefficients; empty or all zero = no distortion
    _undistorter: Undistorter | None = None

    def undistort(self, img: np.ndarray) -> np.ndarray:
        if self._undistorter is None:
            self._undistorter = Undistorter(self.K, self.dist)
        return self._undistorter(img)


def _data_lines(path: Path):
    """(line number, text) of the non-comment lines; blank lines are kept (images.txt needs them)."""
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError as e:
        raise InputError(f"{path}: cannot read ({e.strerror or e})") from None
    for i, line in enumerate(text.splitlines(), start=1):
        if not line.lstrip().startswith("#"):
            yield i, line.strip()


def _floats(toks, where: str) -> list[float]:
    try:
        vals = [float(t) for t in toks]
    except ValueError:
        raise InputError(f"{where}: bad number in '{' '.join(toks)[:60]}'") from None
    if not all(np.isfinite(vals)):
        raise InputError(f"{where}: non-finite number")
    return vals


def _int(tok: str, where: str, what: str) -> int:
    try:
        return int(tok)
    except ValueError:
        raise InputError(f"{where}: {what} '{tok}' is not an integer") from None


def read_cameras(path: Path) -> dict[int, ColmapCamera]:
    cams: dict[int, ColmapCamera] = {}
    for ln, line in _data_lines(path):
        if not line:
            continue
        where = f"{path}:{ln}"
        toks = line.split()
        if len(toks) < 4:
            raise InputError(f"{where}: expected CAMERA_ID MODEL WIDTH HEIGHT PARAMS...")
        cid = _int(toks[0], where, "camera id")
        model = toks[1].upper()
        if model not in _MODELS:
            raise InputError(f"{where}: unsupported camera model {toks[1]} (supported: "
                             f"{', '.join(_MODELS)})")
        w, h = _int(toks[2], where, "width"), _int(toks[3], where, "height")
        n, unpack = _MODELS[model]
        params = _floats(toks[4:], where)
        if len(params) != n:
            raise InputError(f"{where}: {model} needs {n} parameters, found {len(params)}")
        fx, fy, cx, cy, dist = unpack(params)
        if w <= 0 or h <= 0 or fx <= 0 or fy <= 0:
            raise InputError(f"{where}: width, height and focal lengths must be positive")
        if cid in cams:
            raise InputError(f"{where}: camera id {cid} defined twice")
        cams[cid] = ColmapCamera(w, h, intrinsics(fx, fy, cx, cy), np.array(dist, dtype=np.float64))
    if not cams:
        raise InputError(f"{path}: no cameras defined")
    return cams


@dataclass
class _ImageEntry:
    name: str  # as in images.txt (relative to the image folder)
    camera_id: int
    pose: np.ndarray  # camera-to-world
    where: str


def read_images(path: Path, cams: dict[int, ColmapCamera]) -> list[_ImageEntry]:
    lines = list(_data_lines(path))
    out: list[_ImageEntry] = []
    i = 0
    while i < len(lines):
        ln, line = lines[i]
        if not line:  # stray blank line where an image line would be
            i += 1
            continue
        where = f"{path}:{ln}"
        toks = line.split()
        if len(toks) < 10:
            raise InputError(f"{where}: expected IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME")
        _int(toks[0], where, "image id")
        q_t = _floats(toks[1:8], where)
        cid = _int(toks[8], where, "camera id")
        if cid not in cams:
            raise InputError(f"{where}: image refers to camera {cid}, which cameras.txt does not define")
        q = np.array(q_t[:4])
        if np.linalg.norm(q) < 1e-6:
            raise InputError(f"{where}: zero quaternion")
        T_wc = make_pose(quat_to_rotmat(q), np.array(q_t[4:7]))  # world -> camera
        name = line.split(None, 9)[9]  # the rest of the line (names may hold spaces)
        out.append(_ImageEntry(name, cid, invert(T_wc), where))
        i += 2  # skip the POINTS2D line that follows every image line (it may be empty)
    if not out:
        raise InputError(f"{path}: no images listed")
    return out


def _frame_name(name: str) -> str:
    p = PurePosixPath(name.replace("\\", "/"))
    return str(p.with_suffix("")).replace("/", "_")


def find_image_dir(model_dir: Path, first_image: str) -> Path:
    candidates = [model_dir / "images", model_dir.parent / "images", model_dir.parent.parent / "images"]
    for c in candidates:
        if (c / first_image).is_file():
            return c
    raise InputError(f"{model_dir}: image folder not found (looked for {first_image} in "
                     f"{', '.join(str(c) for c in candidates)}); pass the image folder explicitly")


def _model_places(path: Path) -> tuple[Path, ...]:
    return (path, path / "sparse" / "0", path / "sparse")


def text_model_dir(path) -> Path | None:
    """The folder holding cameras.txt + images.txt: `path`, `path/sparse/0` or `path/sparse`."""
    for d in _model_places(Path(path)):
        if (d / "cameras.txt").is_file() and (d / "images.txt").is_file():
            return d
    return None


def binary_model_dir(path) -> Path | None:
    """The folder holding a binary model (cameras.bin), looked for in the same places."""
    for d in _model_places(Path(path)):
        if (d / "cameras.bin").is_file():
            return d
    return None


def binary_model_error(model_dir: Path) -> InputError:
    return InputError(f"{model_dir}: binary COLMAP model; convert it with colmap model_converter "
                      f"--input_path {model_dir} --output_path {model_dir} --output_type TXT")


def read_colmap_model(model_dir, image_dir=None) -> list[Frame]:
    """Frames (camera-to-world poses, pinhole K, undistorting loaders) of a COLMAP text model."""
    model_dir = Path(model_dir)
    cam_file, img_file = model_dir / "cameras.txt", model_dir / "images.txt"
    for f in (cam_file, img_file):
        if not f.is_file():
            hint = " (binary model: convert with colmap model_converter --output_type TXT)" \
                if (model_dir / (f.stem + ".bin")).is_file() else ""
            raise InputError(f"{f}: not found{hint}")
    cams = read_cameras(cam_file)
    entries = read_images(img_file, cams)
    image_dir = find_image_dir(model_dir, entries[0].name) if image_dir is None else Path(image_dir)
    if not image_dir.is_dir():
        raise InputError(f"{image_dir}: image folder not found")

    frames: list[Frame] = []
    seen: dict[str, str] = {}
    for e in entries:
        path = image_dir / e.name
        if not path.is_file():
            raise InputError(f"{e.where}: image file {path} not found")
        cam = cams[e.camera_id]
        size = image_size(path)
        if size != (cam.width, cam.height):
            raise InputError(f"{path}: image is {size[0]}x{size[1]} but camera {e.camera_id} in "
                             f"cameras.txt is {cam.width}x{cam.height}")
        name = _frame_name(e.name)
        if name in seen:
            raise InputError(f"{e.where}: image name {e.name} clashes with {seen[name]}")
        seen[name] = e.name
        frames.append(Frame(name=name, K=cam.K.copy(), pose=e.pose,
                            load_image=_loader(path, cam), load_depth=None, source=str(path)))
    frames.sort(key=lambda fr: fr.name)
    return frames


def _loader(path: Path, cam: ColmapCamera):
    def load():
        img = read_image(path)
        if img.shape[:2] != (cam.height, cam.width):
            raise InputError(f"{path}: decoded size {img.shape[1]}x{img.shape[0]} differs from the "
                             f"camera's {cam.width}x{cam.height}")
        return cam.undistort(img)
    return load
