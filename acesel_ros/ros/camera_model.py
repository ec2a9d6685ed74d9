"""sensor_msgs/CameraInfo -> pinhole K (+ distortion), and cached undistortion.

Pure numpy/OpenCV (no rclpy import). Undistortion keeps K (new camera matrix = K), so the
K from CameraInfo is the K of the undistorted image as well.
"""
from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass

import cv2
import numpy as np

from .image_codec import DecodeError

# models OpenCV's standard (Brown-Conrady) model covers; equidistant uses cv2.fisheye
_PINHOLE_MODELS = ("plumb_bob", "rational_polynomial")
_FISHEYE_MODELS = ("equidistant",)


@dataclass(frozen=True)
class CameraModel:
    """K (3x3), distortion coefficients D, the model name and the calibrated image size
    (0 = not given)."""

    K: np.ndarray
    D: np.ndarray
    distortion_model: str
    width: int
    height: int

    @property
    def distorted(self) -> bool:
        return bool(self.D.size and np.any(self.D != 0))

    def key(self) -> tuple:
        return (self.K.tobytes(), self.D.tobytes(), self.distortion_model, self.width,
                self.height)

    def check_image_size(self, width: int, height: int) -> None:
        """Raise DecodeError if the image is not the size this calibration is for."""
        if self.width and self.height and (width, height) != (self.width, self.height):
            raise DecodeError(f"image is {width}x{height} but camera_info is for "
                              f"{self.width}x{self.height}")


def camera_model_from_fields(k, d=(), distortion_model: str = "", width: int = 0,
                             height: int = 0, binning_x: int = 0, binning_y: int = 0,
                             roi_width: int = 0, roi_height: int = 0) -> CameraModel:
    """Validate CameraInfo fields. `k` is 9 numbers, row-major 3x3.

    Raises DecodeError with the reason: wrong length, NaN/inf, zero or negative focal length
    (an uncalibrated camera publishes all zeros), bad last row, non-finite or unsupported
    distortion, binning or ROI in use.
    """
    K = np.asarray(k, dtype=np.float64).reshape(-1)
    if K.size != 9:
        raise DecodeError(f"camera_info k has {K.size} values, expected 9")
    K = K.reshape(3, 3)
    if not np.all(np.isfinite(K)):
        raise DecodeError("camera_info k contains NaN or inf")
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise DecodeError(f"camera_info focal length fx={K[0, 0]:g} fy={K[1, 1]:g} is not "
                          "positive (uncalibrated camera?)")
    if not np.allclose(K[2], [0.0, 0.0, 1.0]):
        raise DecodeError(f"camera_info k last row is {K[2].tolist()}, expected [0, 0, 1]")
    D = np.asarray(d, dtype=np.float64).reshape(-1)
    if not np.all(np.isfinite(D)):
        raise DecodeError("camera_info d contains NaN or inf")
    model = str(distortion_model)
    if np.any(D != 0):
        if model in _FISHEYE_MODELS and D.size < 4:
            raise DecodeError(f"camera_info d has {D.size} values, equidistant needs 4")
        if model in _PINHOLE_MODELS and D.size not in (4, 5, 8, 12, 14):
            raise DecodeError(f"camera_info d has {D.size} values, not a valid {model} model")
        if model not in _PINHOLE_MODELS + _FISHEYE_MODELS:
            raise DecodeError(f"unsupported distortion_model '{model}' with non-zero d "
                              f"(supported: {', '.join(_PINHOLE_MODELS + _FISHEYE_MODELS)})")
        if model in _FISHEYE_MODELS:
            D = D[:4]
    if int(binning_x) > 1 or int(binning_y) > 1:
        raise DecodeError(f"camera_info binning {binning_x}x{binning_y} is not supported")
    if int(roi_width) or int(roi_height):
        if (int(roi_width), int(roi_height)) != (int(width), int(height)):
            raise DecodeError("camera_info region of interest (roi) is not supported")
    K.setflags(write=False)
    D.setflags(write=False)
    return CameraModel(K, D, model, int(width), int(height))


def camera_model_from_msg(msg) -> CameraModel:
    """camera_model_from_fields on any object with sensor_msgs/CameraInfo fields."""
    return camera_model_from_fields(
        msg.k, msg.d, msg.distortion_model, msg.width, msg.height, msg.binning_x,
        msg.binning_y, msg.roi.width, msg.roi.height)


class Undistorter:
    """Undistorts images keeping K; remap tables are cached per (calibration, image size)."""

    def __init__(self, max_entries: int = 4):
        self._maps: OrderedDict = OrderedDict()
        self._max = max_entries

    def _tables(self, model: CameraModel, width: int, height: int):
        key = model.key() + (width, height)
        tables = self._maps.get(key)
        if tables is None:
            size = (width, height)
            if model.distortion_model in _FISHEYE_MODELS:
                tables = cv2.fisheye.initUndistortRectifyMap(
                    model.K, model.D, np.eye(3), model.K, size, cv2.CV_16SC2)
            else:
                tables = cv2.initUndistortRectifyMap(
                    model.K, model.D, None, model.K, size, cv2.CV_16SC2)
            self._maps[key] = tables
            while len(self._maps) > self._max:
                self._maps.popitem(last=False)
        else:
            self._maps.move_to_end(key)
        return tables

    def __call__(self, img: np.ndarray, model: CameraModel) -> np.ndarray:
        """The undistorted image (the input itself when there is no distortion)."""
        if not model.distorted:
            return img
        h, w = img.shape[:2]
        m1, m2 = self._tables(model, w, h)
        return cv2.remap(img, m1, m2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)

    @property
    def cached(self) -> int:
        return len(self._maps)
