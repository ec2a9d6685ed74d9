"""An image file as a frame's `load_image`: read the file, check its decoded size against the
size the format gave at read time, undistort onto the frame's K.

Every file-based reader (ACE folder, COLMAP model, transforms.json, LLFF) builds its loaders
with `ImageFile`; bag and node images take the same steps from messages (io/camera_image.py).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np

from ..core.errors import InputError
from ..core.frames import read_image
from ..io.undistort import Undistorter

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")


@dataclass(frozen=True)
class ImageFile:
    """`path` decodes to `width` x `height` (what `size_from` says, e.g. "its header" or
    "camera 1 in cameras.txt"); `undistorter` (None: none) maps it onto the frame's K."""

    path: Path
    width: int
    height: int
    size_from: str = "its header"
    undistorter: Optional[Undistorter] = None

    def __call__(self) -> np.ndarray:
        """HxW uint8 grey or HxWx3 uint8 RGB; InputError naming the file when it cannot be read
        or decodes to another size."""
        img = read_image(self.path)
        if (img.shape[1], img.shape[0]) != (self.width, self.height):
            raise InputError(f"{self.path}: decoded size {img.shape[1]}x{img.shape[0]} differs "
                             f"from {self.width}x{self.height} given by {self.size_from}")
        return self.undistorter(img) if self.undistorter is not None else img
