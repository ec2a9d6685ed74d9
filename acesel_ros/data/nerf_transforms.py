"""Read a NeRF-style capture (instant-ngp / nerfstudio `transforms.json`) as frames.

    FOLDER/transforms.json     (or transforms_SPLIT.json, as the NeRF synthetic scenes)
    {"fl_x": ..., "fl_y": ..., "cx": ..., "cy": ..., "w": ..., "h": ..., "k1": ..., ...,
     "frames": [{"file_path": "images/0001.jpg", "transform_matrix": [[...4x4...]], ...}, ...]}

Poses: `transform_matrix` is camera-to-world with OpenGL camera axes (x right, y up, z back);
frames carry camera-to-world with OpenCV axes, c2w_cv = c2w_gl @ diag(1, -1, -1, 1). Units are the
capture's own (instant-ngp's `scale` / `offset`, which fit the scene into its unit cube, are not
applied).

Intrinsics: any of `fl_x fl_y cx cy w h k1 k2 k3 k4 p1 p2 camera_angle_x camera_angle_y
camera_model` may be given at the top level (shared) or in a frame (that frame's, winning).
A focal given for one axis only is used for both; without `fl_x`/`fl_y`, `camera_angle_x` gives
fx = 0.5 w / tan(camera_angle_x / 2) (and `camera_angle_y` fy likewise). The principal point
defaults to the image centre. `w`/`h` default to the image file's size; when given and the file
is a uniform rescale of them (a downscaled copy), K is scaled to the file.
Distortion: `camera_model` OPENCV (the default; also PINHOLE, SIMPLE_PINHOLE) takes OpenCV's
k1 k2 p1 p2 k3; OPENCV_FISHEYE takes k1 k2 k3 k4. `load_image()` returns the image undistorted
onto the pinhole K, which is the frame's `K`.

Images: `file_path` is relative to the json's folder (or absolute), with or without its
extension (.png, .jpg, .jpeg are tried). Frames whose image is not there are skipped and counted
in one warning (logger `acesel_ros.data.nerf_transforms`); `Frame.name` is the image's stem.

Depth (optional): `depth_file_path` (nerfstudio) or `depth_path` (instant-ngp), relative like
`file_path`; a PNG (uint16) or .npy. Integer values are multiplied by `integer_depth_scale`
(instant-ngp's convention: the scale that turns a stored integer into the capture's units, e.g.
0.001 for millimetre PNGs when the poses are in metres); it defaults to 0.001, nerfstudio's
default millimetre factor. Float .npy depth is taken as the capture's units as is. 0 and 65535
mean unknown (io/depth.py's rule for every depth source).
A depth map of another size with the image's aspect ratio is resized (nearest); distorted depth
is undistorted like the image (nearest).
"""
from __future__ import annotations

import json
import logging
import math
from pathlib import Path

import cv2
import numpy as np

from ..core.errors import InputError
from ..core.frames import Frame
from ..core.geometry import intrinsics, scale_intrinsics
from ..io.undistort import Undistorter
from .depth_file import read_depth_file
from .image_file import IMAGE_SUFFIXES, ImageFile
from .imagesize import image_size
from .rigid_pose import check_rigid

log = logging.getLogger(__name__)

TRANSFORMS = "transforms.json"
# OpenGL camera axes (x right, y up, z back) -> OpenCV (x right, y down, z forward), on the right.
GL_TO_CV = np.diag([1.0, -1.0, -1.0, 1.0])
DEFAULT_DEPTH_SCALE = 1e-3
_CAMERA_KEYS = ("fl_x", "fl_y", "cx", "cy", "w", "h", "k1", "k2", "k3", "k4", "p1", "p2",
                "camera_angle_x", "camera_angle_y", "camera_model", "integer_depth_scale")
_PINHOLE_MODELS = ("OPENCV", "PINHOLE", "SIMPLE_PINHOLE")
_FISHEYE_MODELS = ("OPENCV_FISHEYE",)


def transforms_file(folder, split: str = "train") -> Path | None:
    """FOLDER/transforms.json, else FOLDER/transforms_SPLIT.json, else None."""
    folder = Path(folder)
    for name in (TRANSFORMS, f"transforms_{split}.json"):
        if (folder / name).is_file():
            return folder / name
    return None


def _number(value, where: str, field: str, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise InputError(f"{where}: '{field}' must be a finite number, got {json.dumps(value)[:40]}")
    if positive and value <= 0:
        raise InputError(f"{where}: '{field}' must be positive, got {value}")
    return float(value)


def _camera(shared: dict, frame: dict, where: str, size: tuple[int, int], cache: dict):
    """(K of the image file, Undistorter or None, depth scale) from the shared and frame keys;
    frames with the same calibration share one Undistorter (and its remap tables) via `cache`."""
    cam = {k: shared[k] for k in _CAMERA_KEYS if k in shared}
    cam.update({k: frame[k] for k in _CAMERA_KEYS if k in frame})
    W, H = size
    w = _number(cam["w"], where, "w", positive=True) if "w" in cam else float(W)
    h = _number(cam["h"], where, "h", positive=True) if "h" in cam else float(H)
    fx = _number(cam["fl_x"], where, "fl_x", positive=True) if "fl_x" in cam else None
    fy = _number(cam["fl_y"], where, "fl_y", positive=True) if "fl_y" in cam else None
    for key, extent in (("camera_angle_x", w), ("camera_angle_y", h)):
        if key in cam:
            a = _number(cam[key], where, key, positive=True)
            if a >= math.pi:
                raise InputError(f"{where}: '{key}' must be below pi radians, got {a}")
            f = 0.5 * extent / math.tan(0.5 * a)
            if key == "camera_angle_x" and fx is None:
                fx = f
            elif key == "camera_angle_y" and fy is None:
                fy = f
    if fx is None and fy is None:
        raise InputError(f"{where}: no intrinsics (need 'fl_x'/'fl_y' or 'camera_angle_x', in the "
                         f"frame or at the top level)")
    fx = fy if fx is None else fx
    fy = fx if fy is None else fy
    cx = _number(cam["cx"], where, "cx") if "cx" in cam else w / 2.0
    cy = _number(cam["cy"], where, "cy") if "cy" in cam else h / 2.0
    K = intrinsics(fx, fy, cx, cy)
    if (w, h) != (W, H):
        sx, sy = W / w, H / h
        if abs(sx - sy) > 0.01 * max(sx, sy):
            raise InputError(f"{where}: image is {W}x{H} but 'w' x 'h' is {w:g}x{h:g} (not a "
                             f"uniform rescale)")
        K = scale_intrinsics(K, sx, sy)

    model = str(cam.get("camera_model", "OPENCV")).upper()
    coeffs = {k: _number(cam[k], where, k) for k in ("k1", "k2", "k3", "k4", "p1", "p2") if k in cam}
    g = lambda k: coeffs.get(k, 0.0)  # noqa: E731
    if model in _PINHOLE_MODELS:
        if g("k4"):
            raise InputError(f"{where}: 'k4' is set but 'camera_model' is {model} (k4 is a "
                             f"{_FISHEYE_MODELS[0]} coefficient)")
        D, fisheye = [g("k1"), g("k2"), g("p1"), g("p2"), g("k3")], False
    elif model in _FISHEYE_MODELS:
        D, fisheye = [g("k1"), g("k2"), g("k3"), g("k4")], True
    else:
        raise InputError(f"{where}: 'camera_model' {cam.get('camera_model')!r} is not supported "
                         f"(supported: {', '.join(_PINHOLE_MODELS + _FISHEYE_MODELS)})")
    und = None
    if any(D):
        key = (tuple(K.ravel()), tuple(D), fisheye)
        und = cache.get(key)
        if und is None:
            und = cache[key] = Undistorter(K, D, fisheye=fisheye)
    scale = (_number(cam["integer_depth_scale"], where, "integer_depth_scale", positive=True)
             if "integer_depth_scale" in cam else DEFAULT_DEPTH_SCALE)
    return K, und, scale


def _pose(frame: dict, where: str) -> np.ndarray:
    if "transform_matrix" not in frame:
        raise InputError(f"{where}: no 'transform_matrix'")
    try:
        T = np.array(frame["transform_matrix"], dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{where}: 'transform_matrix' must be a 4x4 array of numbers") from None
    if T.shape != (4, 4):
        raise InputError(f"{where}: 'transform_matrix' must be 4x4, got shape "
                         f"{'x'.join(map(str, T.shape)) or 'scalar'}")
    if not np.all(np.isfinite(T)):
        raise InputError(f"{where}: 'transform_matrix' holds non-finite values")
    check_rigid(T, where, "'transform_matrix'")
    return T @ GL_TO_CV


def resolve_file(base: Path, rel: str) -> Path | None:
    """The file `rel` names relative to `base` (or absolute), trying image suffixes when it has none
    of them; None when no such file exists."""
    p = Path(rel)
    p = p if p.is_absolute() else base / p
    if p.is_file():
        return p
    if p.suffix.lower() not in IMAGE_SUFFIXES + (".npy",):
        for suf in IMAGE_SUFFIXES:
            for s in (suf, suf.upper()):
                q = p.with_name(p.name + s)
                if q.is_file():
                    return q
    return None


def _load_json(path: Path) -> dict:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except OSError as e:
        raise InputError(f"{path}: cannot read ({e.strerror or e})") from None
    except (UnicodeDecodeError, ValueError) as e:
        raise InputError(f"{path}: not valid JSON ({e})") from None
    if not isinstance(data, dict):
        raise InputError(f"{path}: expected a JSON object with 'frames'")
    if not isinstance(data.get("frames"), list):
        raise InputError(f"{path}: no 'frames' list")
    return data


def read_nerf_transforms(path, split: str = "train") -> list[Frame]:
    """Frames (OpenCV camera-to-world poses, pinhole K, undistorting loaders) of a transforms.json,
    given the file itself or its folder; sorted by name."""
    path = Path(path)
    if path.is_dir():
        found = transforms_file(path, split)
        if found is None:
            raise InputError(f"{path}: no {TRANSFORMS} (or transforms_{split}.json) in it")
        path = found
    data = _load_json(path)
    base = path.parent
    if not data["frames"]:
        raise InputError(f"{path}: 'frames' is empty")
    frames: list[Frame] = []
    missing: list[str] = []
    seen: dict[str, Path] = {}
    undistorters: dict = {}
    for i, fr in enumerate(data["frames"]):
        where = f"{path}: frames[{i}]"
        if not isinstance(fr, dict):
            raise InputError(f"{where}: expected an object")
        rel = fr.get("file_path")
        if not isinstance(rel, str) or not rel:
            raise InputError(f"{where}: no 'file_path'")
        where = f"{where} ({rel})"
        pose = _pose(fr, where)
        img_path = resolve_file(base, rel)
        if img_path is None:
            missing.append(rel)
            continue
        size = image_size(img_path)
        K, und, depth_scale = _camera(data, fr, where, size, undistorters)
        name = img_path.stem
        if name in seen:
            raise InputError(f"{where}: image name {name} clashes with {seen[name]}")
        seen[name] = img_path
        load_depth = None
        depth_rel = fr.get("depth_file_path", fr.get("depth_path"))
        if depth_rel is not None:
            if not isinstance(depth_rel, str) or not depth_rel:
                raise InputError(f"{where}: 'depth_file_path' must be a file name")
            depth_path = resolve_file(base, depth_rel)
            if depth_path is None:
                raise InputError(f"{where}: depth file {base / depth_rel} not found")
            load_depth = _DepthLoader(depth_path, size, und, depth_scale)
        frames.append(Frame(name=name, K=K, pose=pose, load_image=ImageFile(img_path, *size, undistorter=und),
                            load_depth=load_depth, source=str(img_path)))
    if not frames:
        raise InputError(f"{path}: none of its {len(data['frames'])} frames has its image (first "
                         f"looked for: {base / missing[0]})")
    if missing:
        log.warning("%s: %d of %d frames have no image file and are skipped (first: %s)",
                    path, len(missing), len(data["frames"]), missing[0])
    frames.sort(key=lambda f: f.name)
    return frames


class _DepthLoader:
    def __init__(self, path: Path, size: tuple[int, int], und: Undistorter | None, scale: float):
        self.path, self.size, self.und, self.scale = path, size, und, scale

    def __call__(self) -> np.ndarray:
        p = self.path
        d = read_depth_file(p, self.scale)
        W, H = self.size
        if d.shape != (H, W):
            h, w = d.shape
            if abs(W / w - H / h) > 0.01 * max(W / w, H / h):
                raise InputError(f"{p}: depth is {w}x{h}, not the image's {W}x{H} or its aspect ratio")
            d = cv2.resize(d, (W, H), interpolation=cv2.INTER_NEAREST)
        return self.und(d, nearest=True) if self.und is not None else d
