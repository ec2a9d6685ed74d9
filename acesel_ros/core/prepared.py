"""Mapping frames prepared for training: grey image at the model height, scaled K,
world-to-camera, and depth (if any) at the same resolution."""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .errors import InputError
from .frames import Frame, resize_to_height, to_grey
from .geometry import invert, is_rigid, valid_intrinsics


@dataclass
class PreparedFrame:
    name: str
    grey: np.ndarray  # uint8 H x W
    K: np.ndarray  # 3 x 3 at this resolution
    c2w: np.ndarray  # 4 x 4
    depth: np.ndarray | None  # float32 H x W metres, 0 = unknown


def prepare(frame: Frame, height: int, use_depth: bool = True) -> PreparedFrame:
    if frame.pose is None or not is_rigid(frame.pose):
        raise InputError(f"{frame.source or frame.name}: mapping frame needs a rigid camera-to-world pose")
    if not valid_intrinsics(frame.K):
        raise InputError(f"{frame.source or frame.name}: invalid intrinsics {np.asarray(frame.K).ravel().tolist()}")
    img = frame.load_image()
    h0, w0 = img.shape[:2]
    grey, K = resize_to_height(to_grey(img), frame.K, height)
    depth = None
    if use_depth and frame.load_depth is not None:
        d = frame.load_depth()
        if d is not None:
            if d.shape[:2] != (h0, w0):
                raise InputError(f"{frame.source or frame.name}: depth is {d.shape[1]}x{d.shape[0]}, "
                                 f"image is {w0}x{h0}")
            d = np.nan_to_num(d.astype(np.float32), nan=0.0, posinf=0.0, neginf=0.0)
            depth = cv2.resize(d, (grey.shape[1], grey.shape[0]), interpolation=cv2.INTER_NEAREST)
    return PreparedFrame(frame.name, grey, K, np.asarray(frame.pose, np.float64), depth)


def w2c_of(pf: PreparedFrame) -> np.ndarray:
    return invert(pf.c2w)[:3]


def backproject(pix: np.ndarray, depth: np.ndarray, K: np.ndarray, c2w: np.ndarray):
    """World points for pixels (N x 2, x y) using the nearest depth pixel; returns (xyz, valid)."""
    h, w = depth.shape
    xi = np.clip(np.round(pix[:, 0]).astype(int), 0, w - 1)
    yi = np.clip(np.round(pix[:, 1]).astype(int), 0, h - 1)
    z = depth[yi, xi]
    valid = (z > 0) & np.isfinite(z)
    rays = np.linalg.inv(K) @ np.stack([pix[:, 0], pix[:, 1], np.ones(len(pix))])
    cam = rays * z
    world = (c2w[:3, :3] @ cam + c2w[:3, 3:4]).T
    return world.astype(np.float32), valid
