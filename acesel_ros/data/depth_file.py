"""A depth file (.npy or 16-bit PNG) -> HxW float32, 0 = unknown, for every file-based reader.

The values follow io/depth.py's one rule: stored integers are multiplied by the reader's
integer scale (0.001 for millimetres) with 0 and 65535 unknown; stored floats are taken as
they are, non-finite or negative ones unknown. Fitting the map to its image (size checks,
resizing, undistortion) is the reader's part.
"""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from ..core.errors import InputError
from ..io.depth import MILLIMETRES, depth_values

DEPTH_SUFFIXES = (".npy", ".png")


def _stored(path: Path) -> np.ndarray:
    if path.suffix.lower() == ".npy":
        try:
            return np.load(path, allow_pickle=False)
        except (OSError, ValueError) as e:
            raise InputError(f"{path}: cannot read depth array ({e})") from None
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if raw is None or raw.size == 0:
        raise InputError(f"{path}: cannot read depth image")
    if raw.dtype != np.uint16 or raw.ndim != 2:
        raise InputError(f"{path}: depth PNG must be single-channel 16-bit, got {raw.dtype} "
                         f"{raw.shape}")
    return raw


def read_depth_file(path, integer_scale: float = MILLIMETRES) -> np.ndarray:
    """HxW float32 depth of a .npy (integers or floats) or a single-channel uint16 PNG;
    InputError naming the file when it is not one."""
    path = Path(path)
    raw = _stored(path)
    if raw.ndim == 3 and raw.shape[2] == 1:
        raw = raw[:, :, 0]
    if raw.ndim != 2 or raw.dtype == np.bool_ or not (np.issubdtype(raw.dtype, np.integer)
                                                       or np.issubdtype(raw.dtype, np.floating)):
        raise InputError(f"{path}: depth must be a single-channel HxW array of numbers, got "
                         f"{raw.dtype} {raw.shape}")
    return depth_values(raw, integer_scale)
