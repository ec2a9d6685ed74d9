"""One camera image from a message, ready for mapping or localization: decoded, checked
against the calibration's image size, undistorted onto the calibration's K.

The bag reader (mapping frames) and the localizer node (query images) both call this, so a
camera is read the same way at mapping and at query time.
"""
from __future__ import annotations

import numpy as np

from . import image
from .camera_info import CameraModel


def camera_image(msg, compressed: bool, camera: CameraModel) -> np.ndarray:
    """HxW uint8 grey or HxWx3 uint8 RGB, undistorted, at the size `camera` describes.
    DecodeError (one line naming the field) for a message that cannot be used."""
    img = image.decode_msg(msg, compressed)
    camera.check_image_size(img.shape[1], img.shape[0])
    return camera.undistort(img)
