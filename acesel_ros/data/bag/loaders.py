"""Lazy, picklable loaders of one frame's image and depth: re-read the message from the bag,
decode it with acesel_ros.io, undistort it onto the frame's K. Errors name the bag, the topic
and the stamp."""
from __future__ import annotations

from typing import Optional

import cv2
import numpy as np

from ...core.errors import InputError
from ...io.camera_image import camera_image
from ...io.camera_info import CameraModel
from ...io.depth import decode_depth_msg
from ...io.errors import DecodeError
from .scan import ImageSize
from .store import BagMessageStore, MsgRef


class ImageLoader:
    """Frame.load_image for a bag image: the same decoding and undistortion as the node's."""

    def __init__(self, store: BagMessageStore, ref: MsgRef, where: str, camera: CameraModel):
        self.store, self.ref, self.where, self.camera = store, ref, where, camera

    def __call__(self) -> np.ndarray:
        msg = self.store.message(self.ref)
        try:
            return camera_image(msg, self.ref.compressed, self.camera)
        except DecodeError as e:
            raise DecodeError(f"{self.where}: {e}") from None


class DepthLoader:
    """Frame.load_depth for a bag depth image aligned to the frame's image (resized nearest
    when only the resolution differs), undistorted like the image (nearest)."""

    def __init__(self, store: BagMessageStore, ref: MsgRef, where: str, camera: CameraModel,
                 image_size: Optional[ImageSize]):
        self.store, self.ref, self.where = store, ref, where
        self.camera, self.image_size = camera, image_size

    def __call__(self) -> np.ndarray:
        msg = self.store.message(self.ref)
        try:
            d = decode_depth_msg(msg, self.ref.compressed)
        except DecodeError as e:
            raise DecodeError(f"{self.where}: {e}") from None
        size = self.image_size
        if size is not None and d.shape != (size.height, size.width):
            (dh, dw), (h, w) = d.shape, (size.height, size.width)
            if abs(w / h - dw / dh) > 0.01:
                raise InputError(f"{self.where}: depth is {dw}x{dh} but the image is {w}x{h}; "
                                 "depth must be aligned to the image")
            d = cv2.resize(d, (w, h), interpolation=cv2.INTER_NEAREST)
        return self.camera.undistort(d, nearest=True)
