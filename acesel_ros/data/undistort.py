"""Lens undistortion onto the same pinhole K, shared by the readers that know distortion
coefficients (COLMAP models, NeRF-style captures, bags).

The undistorted image has the input's size and the intrinsics `K` it was given (new camera
matrix = K), so a reader's Frame.K describes the undistorted image.
"""
from __future__ import annotations

import cv2
import numpy as np


class Undistorter:
    """Removes lens distortion, keeping K (OpenCV plumb_bob / rational model, or equidistant).

    `D` holds OpenCV coefficients (k1 k2 p1 p2 [k3 [k4 k5 k6]]; fisheye: k1 k2 k3 k4). Remap
    tables are cached per image size. `nearest=True` resamples without blending (depth)."""

    def __init__(self, K: np.ndarray, D, fisheye: bool = False):
        self.K = np.asarray(K, dtype=np.float64)
        self.D = np.asarray(D, dtype=np.float64).reshape(-1)
        self.fisheye = fisheye
        self._maps: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}

    @property
    def distorted(self) -> bool:
        return bool(self.D.size and np.any(self.D))

    def __call__(self, img: np.ndarray, nearest: bool = False) -> np.ndarray:
        if not self.distorted:
            return img
        h, w = img.shape[:2]
        if (h, w) not in self._maps:
            if self.fisheye:
                D = np.zeros(4)
                D[:min(4, self.D.size)] = self.D[:4]
                m = cv2.fisheye.initUndistortRectifyMap(self.K, D, np.eye(3), self.K, (w, h),
                                                        cv2.CV_32FC1)
            else:
                m = cv2.initUndistortRectifyMap(self.K, self.D, None, self.K, (w, h), cv2.CV_32FC1)
            self._maps[(h, w)] = m
        mx, my = self._maps[(h, w)]
        return cv2.remap(img, mx, my, cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_CONSTANT, borderValue=0)
