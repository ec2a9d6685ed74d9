"""A mapping or query frame as every reader yields it, and image helpers."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Optional

import cv2
import numpy as np

from .errors import InputError
from .geometry import scale_intrinsics


@dataclass
class Frame:
    """One image with its calibration and (for mapping/evaluation) its pose.

    `load_image()` returns an HxW uint8 grey or HxWx3 uint8 RGB array at the resolution
    `K` refers to; `load_depth()` (optional) returns HxW float32 camera-z depth in metres
    (0 or non-finite = unknown), aligned pixel for pixel with the image.
    `source` is what error messages name (a file path, or "bag:topic@stamp").
    """

    name: str
    K: np.ndarray
    pose: Optional[np.ndarray]
    load_image: Callable[[], np.ndarray]
    load_depth: Optional[Callable[[], Optional[np.ndarray]]] = None
    source: str = ""
    stamp: float = 0.0


def read_image(path) -> np.ndarray:
    """Read an image file as RGB (or grey) uint8, or raise InputError naming the file."""
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None or img.size == 0:
        raise InputError(f"{path}: cannot read image")
    if img.dtype == np.uint16:
        img = (img / 257).astype(np.uint8)
    if img.ndim == 3 and img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
    elif img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    return img


def to_grey(img: np.ndarray) -> np.ndarray:
    """uint8 HxW grey from grey or RGB."""
    if img.ndim == 2:
        return img
    if img.ndim == 3 and img.shape[2] == 1:
        return img[:, :, 0]
    return cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)


def resize_to_height(img: np.ndarray, K: np.ndarray, height: int):
    """Resize so the image is `height` px tall; returns (image, scaled K)."""
    h, w = img.shape[:2]
    if h == height:
        return img, np.asarray(K, dtype=np.float64)
    s = height / h
    new_w = max(8, int(round(w * s)))
    interp = cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR
    out = cv2.resize(img, (new_w, height), interpolation=interp)
    return out, scale_intrinsics(K, new_w / w, height / h)
