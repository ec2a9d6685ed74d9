"""Depth values -> HxW float32, 0 = unknown: the one rule for every depth source, and the
depth image fields (sensor_msgs/Image or CompressedImage) -> metres.

Stored integers (uint16 millimetres, or a capture's integer unit): 0 and 65535 (and negative
values) mean unknown, as in 7-Scenes / ACE; the rest are multiplied by the scale. Stored floats
are taken as they are; non-finite or negative values mean unknown.

Raw messages: 16UC1 (or mono16) millimetres, 32FC1 metres. Compressed:
compressed_depth_image_transport's "compressedDepth" PNG of 16UC1 (its 12-byte header is
skipped; the 32FC1 variant is refused), or a plain 16-bit PNG of millimetres.
"""
from __future__ import annotations

import cv2
import numpy as np

from .errors import DecodeError
from .raw import PixelLayout, as_bytes, pixel_array

_LAYOUTS = {"16uc1": PixelLayout(1, np.uint16), "mono16": PixelLayout(1, np.uint16),
            "32fc1": PixelLayout(1, np.float32)}
SUPPORTED_ENCODINGS = ("16UC1", "mono16", "32FC1")
_DEPTH_HEADER_BYTES = 12  # compressed_depth_image_transport's ConfigHeader
MILLIMETRES = 0.001
UNKNOWN_INTEGER = 65535  # beside 0: 7-Scenes marks missing depth with the uint16 maximum


def depth_from_integers(raw: np.ndarray, scale: float = MILLIMETRES) -> np.ndarray:
    """Integer depth -> float32 `raw * scale` (float32 arithmetic); 0, 65535 and negative
    values become 0 (unknown)."""
    d = raw.astype(np.float32) * np.float32(scale)
    d[(raw <= 0) | (raw == UNKNOWN_INTEGER)] = 0.0
    return d


def depth_from_floats(raw: np.ndarray) -> np.ndarray:
    """Float depth -> float32 as stored; non-finite or negative values become 0 (unknown)."""
    d = raw.astype(np.float32)
    d[~np.isfinite(d) | (d < 0)] = 0.0
    return d


def depth_values(raw: np.ndarray, integer_scale: float = MILLIMETRES) -> np.ndarray:
    """Stored depth (integers or floats) -> float32 by the rule above."""
    if np.issubdtype(raw.dtype, np.integer):
        return depth_from_integers(raw, integer_scale)
    return depth_from_floats(raw)


def check_depth_encoding(encoding: str) -> None:
    """DecodeError for an encoding `decode_depth` refuses."""
    if str(encoding).lower() not in _LAYOUTS:
        raise DecodeError(f"unsupported encoding '{encoding}' for depth "
                          f"(supported: {', '.join(SUPPORTED_ENCODINGS)})")


def decode_depth(height, width, encoding, step, is_bigendian, data) -> np.ndarray:
    """A raw depth payload -> float32 metres."""
    check_depth_encoding(encoding)
    arr = pixel_array(height, width, step, is_bigendian, data,
                      _LAYOUTS[str(encoding).lower()], str(encoding))
    return depth_values(arr)


def decode_compressed_depth(fmt, data) -> np.ndarray:
    """A compressed depth payload -> float32 metres."""
    buf = as_bytes(data)
    low = str(fmt).lower()
    if "compresseddepth" in low:
        if "32fc1" in low:
            raise DecodeError(f"format '{fmt}': compressedDepth 32FC1 is not supported; "
                              "record 16UC1 or raw depth")
        buf = buf[_DEPTH_HEADER_BYTES:]
    img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED) if buf.size else None
    if img is None or img.dtype != np.uint16 or img.ndim != 2:
        raise DecodeError(f"format '{fmt}': compressed depth must decode to 16-bit "
                          "single-channel millimetres")
    return depth_from_integers(img)


def decode_depth_msg(msg, compressed: bool) -> np.ndarray:
    """A depth message (CompressedImage when `compressed`, else Image) -> float32 metres."""
    if compressed:
        return decode_compressed_depth(msg.format, msg.data)
    return decode_depth(msg.height, msg.width, msg.encoding, msg.step,
                        getattr(msg, "is_bigendian", 0), msg.data)
