"""COLMAP model records shared by the text and the binary parsers: camera models (name, binary
id, parameters), one camera, one registered image.

Camera models: SIMPLE_PINHOLE, PINHOLE, SIMPLE_RADIAL, RADIAL, OPENCV, FULL_OPENCV. A camera's
`K` is the model's pinhole part (fx, fy, cx, cy); `dist` its OpenCV distortion coefficients.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np

from ..core.errors import InputError
from ..core.geometry import intrinsics, invert, make_pose, quat_to_rotmat
from ..io.undistort import Undistorter


@dataclass(frozen=True)
class PinholeAndDistortion:
    fx: float
    fy: float
    cx: float
    cy: float
    dist: tuple[float, ...]  # OpenCV coefficients (k1 k2 p1 p2 [k3 k4 k5 k6]); empty: none


@dataclass(frozen=True)
class CameraModel:
    name: str
    model_id: int  # in cameras.bin
    num_params: int
    unpack: Callable[[list[float]], PinholeAndDistortion]


def _model(name, model_id, num_params, unpack) -> CameraModel:
    return CameraModel(name, model_id, num_params, lambda p: PinholeAndDistortion(*unpack(p)))


SUPPORTED = {m.name: m for m in (
    _model("SIMPLE_PINHOLE", 0, 3, lambda p: (p[0], p[0], p[1], p[2], ())),
    _model("PINHOLE", 1, 4, lambda p: (p[0], p[1], p[2], p[3], ())),
    _model("SIMPLE_RADIAL", 2, 4, lambda p: (p[0], p[0], p[1], p[2], (p[3], 0.0, 0.0, 0.0))),
    _model("RADIAL", 3, 5, lambda p: (p[0], p[0], p[1], p[2], (p[3], p[4], 0.0, 0.0))),
    _model("OPENCV", 4, 8, lambda p: (p[0], p[1], p[2], p[3], tuple(p[4:8]))),
    # COLMAP's FULL_OPENCV is OpenCV's rational model: k1 k2 p1 p2 k3 k4 k5 k6.
    _model("FULL_OPENCV", 6, 12, lambda p: (p[0], p[1], p[2], p[3], tuple(p[4:12]))),
)}
# COLMAP's model ids in cameras.bin, so that an unsupported model is named, not just numbered.
MODEL_NAMES = {0: "SIMPLE_PINHOLE", 1: "PINHOLE", 2: "SIMPLE_RADIAL", 3: "RADIAL", 4: "OPENCV",
               5: "OPENCV_FISHEYE", 6: "FULL_OPENCV", 7: "FOV", 8: "SIMPLE_RADIAL_FISHEYE",
               9: "RADIAL_FISHEYE", 10: "THIN_PRISM_FISHEYE", 11: "RAD_TAN_THIN_PRISM_FISHEYE"}


def supported_model(name: str, where: str) -> CameraModel:
    """The model named `name` (any letter case); InputError naming `where` otherwise."""
    model = SUPPORTED.get(name.upper())
    if model is None:
        raise InputError(f"{where}: unsupported camera model {name} (supported: "
                         f"{', '.join(SUPPORTED)})")
    return model


@dataclass
class ColmapCamera:
    width: int
    height: int
    K: np.ndarray
    dist: np.ndarray  # OpenCV coefficients; empty or all zero = no distortion
    undistorter: Optional[Undistorter]  # None when there is no distortion


def make_camera(model: CameraModel, width: int, height: int, params: list[float],
                where: str) -> ColmapCamera:
    """A checked camera: as many parameters as the model takes, finite, positive sizes and
    focal lengths."""
    if len(params) != model.num_params:
        raise InputError(f"{where}: {model.name} needs {model.num_params} parameters, found "
                         f"{len(params)}")
    if not all(np.isfinite(params)):
        raise InputError(f"{where}: non-finite number")
    p = model.unpack(list(params))
    if width <= 0 or height <= 0 or p.fx <= 0 or p.fy <= 0:
        raise InputError(f"{where}: width, height and focal lengths must be positive")
    K = intrinsics(p.fx, p.fy, p.cx, p.cy)
    dist = np.array(p.dist, dtype=np.float64)
    und = Undistorter(K, dist) if np.any(dist) else None
    return ColmapCamera(int(width), int(height), K, dist, und)


@dataclass
class ColmapImage:
    name: str  # as in the model (relative to the image folder)
    camera_id: int
    pose: np.ndarray  # camera-to-world
    where: str  # what errors about this image name: FILE:LINE, or FILE: image ID


def camera_to_world(q, t, where: str) -> np.ndarray:
    """The camera-to-world pose of a model's world-to-camera `q` (qw qx qy qz) and `t`."""
    q, t = np.asarray(q, dtype=np.float64), np.asarray(t, dtype=np.float64)
    if not (np.all(np.isfinite(q)) and np.all(np.isfinite(t))):
        raise InputError(f"{where}: non-finite number")
    if np.linalg.norm(q) < 1e-6:
        raise InputError(f"{where}: zero quaternion")
    return invert(make_pose(quat_to_rotmat(q), t))
