"""sensor_msgs/CameraInfo fields -> the camera of the images: pinhole K, distortion, undistortion.

- `k`: 9 finite numbers, row-major, fx and fy > 0, last row 0 0 1 (an uncalibrated camera
  publishes zeros, which is refused).
- `d` / `distortion_model`: all-zero (or empty) `d` is no distortion, whatever the model.
  plumb_bob and rational_polynomial (and an empty model name) use OpenCV's standard model
  with 4, 5, 8, 12 or 14 coefficients; equidistant (or "fisheye") uses cv2.fisheye with the
  first 4. Other models with a non-zero `d` are refused.
- binning above 1 and a region of interest smaller than the image are refused.
- A rectified image (its topic's last name part holds "rect", e.g. image_rect_color) is
  described by the left 3x3 of the projection matrix `p`, without distortion, when that is a
  pinhole matrix (else by `k` and `d` as above).
Field names are read in ROS 2 (k, d, p) and ROS 1 (K, D, P) spelling. Undistortion keeps K, so
`CameraModel.K` is the K of the undistorted image.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from ..core.errors import InputError
from ..core.geometry import skew_free
from .errors import DecodeError
from .undistort import Undistorter

_STANDARD_MODELS = ("plumb_bob", "rational_polynomial", "")
_FISHEYE_MODELS = ("equidistant", "fisheye")
_STANDARD_SIZES = (4, 5, 8, 12, 14)


@dataclass(frozen=True)
class CameraModel:
    """K (3x3), distortion coefficients D, the model name and the calibrated image size
    (0 = not given, any size is accepted)."""

    K: np.ndarray
    D: np.ndarray
    distortion_model: str = ""
    width: int = 0
    height: int = 0
    undistorter: Undistorter = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        object.__setattr__(self, "undistorter", Undistorter(self.K, self.D, self.fisheye))

    @property
    def fisheye(self) -> bool:
        return self.distortion_model.lower() in _FISHEYE_MODELS

    @property
    def distorted(self) -> bool:
        return bool(self.D.size and np.any(self.D != 0))

    def check_image_size(self, width: int, height: int) -> None:
        """DecodeError if the image is not the size this calibration is for."""
        if self.width and self.height and (width, height) != (self.width, self.height):
            raise DecodeError(f"image is {width}x{height} but camera_info is for "
                              f"{self.width}x{self.height}")

    def undistort(self, img: np.ndarray, nearest: bool = False) -> np.ndarray:
        """The image undistorted onto K (the input itself when there is no distortion)."""
        return self.undistorter(img, nearest=nearest)


def pinhole_camera(K) -> CameraModel:
    """A camera without distortion or calibrated size (intrinsics given by hand)."""
    K = np.asarray(K, dtype=np.float64).reshape(3, 3).copy()
    return CameraModel(K, np.zeros(0))


def is_rectified_topic(topic: str) -> bool:
    """True for an image topic of rectified images (last name part, before a transport
    suffix, holds "rect")."""
    parts = [p for p in str(topic).split("/") if p and p not in ("compressed", "compressedDepth")]
    return bool(parts) and "rect" in parts[-1]


def _projection_camera(p) -> Optional[np.ndarray]:
    P = np.asarray(p, dtype=np.float64).reshape(-1)
    if P.size != 12 or not np.all(np.isfinite(P)):
        return None
    K = P.reshape(3, 4)[:, :3].copy()
    if K[0, 0] <= 0 or K[1, 1] <= 0 or not np.allclose(K[2], [0.0, 0.0, 1.0]):
        return None
    try:
        K = skew_free(K, "camera_info p")
    except InputError as exc:
        raise DecodeError(str(exc)) from None
    return K


def _pinhole(k) -> np.ndarray:
    K = np.asarray(k, dtype=np.float64).reshape(-1)
    if K.size != 9:
        raise DecodeError(f"camera_info k has {K.size} values, expected 9")
    K = K.reshape(3, 3).copy()
    if not np.all(np.isfinite(K)):
        raise DecodeError("camera_info k contains NaN or inf")
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise DecodeError(f"camera_info focal length fx={K[0, 0]:g} fy={K[1, 1]:g} is not "
                          "positive (uncalibrated camera?)")
    if not np.allclose(K[2], [0.0, 0.0, 1.0]):
        raise DecodeError(f"camera_info k last row is {K[2].tolist()}, expected [0, 0, 1]")
    try:
        return skew_free(K, "camera_info k")
    except InputError as exc:
        raise DecodeError(str(exc)) from None


def _distortion(d, model: str) -> np.ndarray:
    D = np.asarray(d, dtype=np.float64).reshape(-1).copy()
    if not np.all(np.isfinite(D)):
        raise DecodeError("camera_info d contains NaN or inf")
    if not np.any(D != 0):
        return D
    low = model.lower()
    if low in _FISHEYE_MODELS:
        if D.size < 4:
            raise DecodeError(f"camera_info d has {D.size} values, {model} needs 4")
        return D[:4]
    if low in _STANDARD_MODELS:
        if D.size not in _STANDARD_SIZES:
            raise DecodeError(f"camera_info d has {D.size} values, not a valid "
                              f"{model or 'plumb_bob'} model")
        return D
    supported = ", ".join(m for m in _STANDARD_MODELS + _FISHEYE_MODELS if m)
    raise DecodeError(f"unsupported distortion_model '{model}' with non-zero d "
                      f"(supported: {supported})")


def camera_model_from_fields(k, d=(), distortion_model: str = "", width: int = 0,
                             height: int = 0, binning_x: int = 0, binning_y: int = 0,
                             roi_width: int = 0, roi_height: int = 0, p=None,
                             rectified: bool = False) -> CameraModel:
    """Validate CameraInfo fields (see the module docstring); DecodeError names the field."""
    if int(binning_x) > 1 or int(binning_y) > 1:
        raise DecodeError(f"camera_info binning {binning_x}x{binning_y} is not supported")
    if (int(roi_width) or int(roi_height)) and \
            (int(roi_width), int(roi_height)) != (int(width), int(height)):
        raise DecodeError("camera_info region of interest (roi) is not supported")
    model = str(distortion_model)
    if rectified and p is not None:
        K = _projection_camera(p)
        if K is not None:
            return _frozen(K, np.zeros(0), model, width, height)
    K = _pinhole(k)
    return _frozen(K, _distortion(d, model), model, width, height)


def _frozen(K, D, model, width, height) -> CameraModel:
    K.setflags(write=False)
    D.setflags(write=False)
    return CameraModel(K, D, model, int(width), int(height))


def _field(msg, *names):
    for n in names:
        if hasattr(msg, n):
            return getattr(msg, n)
    raise AttributeError(names[0])


def camera_model_from_msg(msg, rectified: bool = False) -> CameraModel:
    """camera_model_from_fields on any object with sensor_msgs/CameraInfo fields."""
    roi = getattr(msg, "roi", None)
    return camera_model_from_fields(
        _field(msg, "k", "K"), _field(msg, "d", "D"), msg.distortion_model, msg.width,
        msg.height, getattr(msg, "binning_x", 0), getattr(msg, "binning_y", 0),
        getattr(roi, "width", 0), getattr(roi, "height", 0), _field(msg, "p", "P"), rectified)
