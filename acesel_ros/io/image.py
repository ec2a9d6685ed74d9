"""sensor_msgs/Image and CompressedImage fields -> a camera image, without cv_bridge.

Output: HxW uint8 grey or HxWx3 uint8 RGB, owning its memory (what the Localizer and the
mapping frames take). Raw encodings: mono8, mono16, rgb8, bgr8, rgba8, bgra8, and 8UC1 /
16UC1 as single-channel aliases (any letter case); 16-bit values are scaled by 1/257, alpha is
dropped. Compressed: whatever OpenCV decodes (JPEG, PNG, ...), colour taken as BGR(A) as
OpenCV decodes it; compressedDepth payloads are refused (see io/depth.py).
"""
from __future__ import annotations

import cv2
import numpy as np

from .errors import DecodeError
from .raw import PixelLayout, as_bytes, pixel_array

_LAYOUTS = {
    "mono8": PixelLayout(1, np.uint8),
    "mono16": PixelLayout(1, np.uint16),
    "rgb8": PixelLayout(3, np.uint8),
    "bgr8": PixelLayout(3, np.uint8),
    "rgba8": PixelLayout(4, np.uint8),
    "bgra8": PixelLayout(4, np.uint8),
}
_ALIASES = {"8uc1": "mono8", "16uc1": "mono16"}  # unambiguous for a single channel
SUPPORTED_ENCODINGS = tuple(_LAYOUTS) + ("8UC1", "16UC1")


def sixteen_to_eight(img: np.ndarray) -> np.ndarray:
    """uint16 -> uint8 over the full 16-bit range (as image files are read: floor(v / 257))."""
    return (img / 257.0).astype(np.uint8)


def encoding_name(encoding: str) -> str:
    """The canonical name of a supported camera-image encoding; DecodeError otherwise."""
    key = str(encoding).lower()
    name = _ALIASES.get(key, key)
    if name not in _LAYOUTS:
        raise DecodeError(f"unsupported encoding '{encoding}' "
                          f"(supported: {', '.join(SUPPORTED_ENCODINGS)})")
    return name


def decode_image(height, width, encoding, step, is_bigendian, data) -> np.ndarray:
    """A raw sensor_msgs/Image payload -> grey or RGB uint8 (see the module docstring)."""
    name = encoding_name(encoding)
    img = pixel_array(height, width, step, is_bigendian, data, _LAYOUTS[name], str(encoding))
    if img.dtype == np.uint16:
        return sixteen_to_eight(img)
    if name in ("mono8", "rgb8"):
        return img
    if name == "bgr8":
        return np.ascontiguousarray(img[:, :, ::-1])
    if name == "rgba8":
        return np.ascontiguousarray(img[:, :, :3])
    return np.ascontiguousarray(img[:, :, 2::-1])  # bgra8


def decode_compressed(fmt, data) -> np.ndarray:
    """A sensor_msgs/CompressedImage payload -> grey or RGB uint8."""
    if "compresseddepth" in str(fmt).lower():
        raise DecodeError(f"format '{fmt}' is a compressed depth image, not a camera image")
    buf = as_bytes(data)
    if buf.size == 0:
        raise DecodeError("compressed image has no data")
    img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
    if img is None or img.size == 0:
        raise DecodeError(f"cannot decode compressed image (format '{fmt}', {buf.size} bytes)")
    if img.dtype == np.uint16:
        img = sixteen_to_eight(img)
    elif img.dtype != np.uint8:
        raise DecodeError(f"compressed image decodes to unsupported pixel type {img.dtype}")
    if img.ndim == 2:
        return img
    if img.shape[2] == 1:
        return np.ascontiguousarray(img[:, :, 0])
    if img.shape[2] == 4:
        return cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def decode_image_msg(msg) -> np.ndarray:
    """decode_image on any object with sensor_msgs/Image fields."""
    return decode_image(msg.height, msg.width, msg.encoding, msg.step,
                        getattr(msg, "is_bigendian", 0), msg.data)


def decode_compressed_msg(msg) -> np.ndarray:
    """decode_compressed on any object with sensor_msgs/CompressedImage fields."""
    return decode_compressed(msg.format, msg.data)


def decode_msg(msg, compressed: bool) -> np.ndarray:
    """A sensor_msgs/CompressedImage (`compressed`) or Image message -> grey or RGB uint8."""
    return decode_compressed_msg(msg) if compressed else decode_image_msg(msg)
