"""Lens undistortion onto the same pinhole K, for every reader that knows distortion
coefficients (CameraInfo in bags and in the node, COLMAP models, NeRF-style captures).

The undistorted image has the input's size and the intrinsics `K` it was given (new camera
matrix = K), so the K that describes the camera also describes the undistorted image.
"""
from __future__ import annotations

from collections import OrderedDict

import cv2
import numpy as np


class Undistorter:
    """Removes lens distortion, keeping K (OpenCV plumb_bob / rational model, or equidistant).

    `D` holds OpenCV coefficients (k1 k2 p1 p2 [k3 [k4 k5 k6 ...]]; fisheye: k1 k2 k3 k4).
    Remap tables (float32) are cached per image size, the `max_sizes` most recent ones.
    `nearest=True` resamples without blending (depth). Pixels mapped from outside the input
    are 0."""

    def __init__(self, K: np.ndarray, D, fisheye: bool = False, max_sizes: int = 4):
        self.K = np.asarray(K, dtype=np.float64)
        self.D = np.asarray(D, dtype=np.float64).reshape(-1)
        self.fisheye = fisheye
        self._max = max(1, int(max_sizes))
        self._maps: OrderedDict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = OrderedDict()

    @property
    def distorted(self) -> bool:
        return bool(self.D.size and np.any(self.D))

    @property
    def cached(self) -> int:
        """How many image sizes have remap tables."""
        return len(self._maps)

    def _tables(self, h: int, w: int) -> tuple[np.ndarray, np.ndarray]:
        maps = self._maps.get((h, w))
        if maps is not None:
            self._maps.move_to_end((h, w))
            return maps
        if self.fisheye:
            D = np.zeros(4)
            D[:min(4, self.D.size)] = self.D[:4]
            maps = cv2.fisheye.initUndistortRectifyMap(self.K, D, np.eye(3), self.K, (w, h),
                                                       cv2.CV_32FC1)
        else:
            maps = cv2.initUndistortRectifyMap(self.K, self.D, None, self.K, (w, h),
                                               cv2.CV_32FC1)
        self._maps[(h, w)] = maps
        while len(self._maps) > self._max:
            self._maps.popitem(last=False)
        return maps

    def __call__(self, img: np.ndarray, nearest: bool = False) -> np.ndarray:
        """The undistorted image (the input itself when there is no distortion)."""
        if not self.distorted:
            return img
        mx, my = self._tables(*img.shape[:2])
        return cv2.remap(img, mx, my, cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_CONSTANT, borderValue=0)
