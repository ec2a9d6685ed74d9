"""sensor_msgs/Image and CompressedImage payloads -> numpy images, without cv_bridge.

Pure numpy/OpenCV (no rclpy import), so it is testable anywhere. Functions take the message
fields, not the message, plus thin `*_msg` wrappers that read those fields from any object.
Output is what the Localizer takes: HxW uint8 grey or HxWx3 uint8 RGB, owning its memory.
"""
from __future__ import annotations

import cv2
import numpy as np

# encoding -> (bytes per pixel, channels, numpy dtype of one channel)
_LAYOUTS = {
    "mono8": (1, 1, np.uint8),
    "mono16": (2, 1, np.uint16),
    "rgb8": (3, 3, np.uint8),
    "bgr8": (3, 3, np.uint8),
    "rgba8": (4, 4, np.uint8),
    "bgra8": (4, 4, np.uint8),
}
# generic OpenCV-style names that are unambiguous for a single channel
_ALIASES = {"8UC1": "mono8", "16UC1": "mono16"}

SUPPORTED_ENCODINGS = tuple(_LAYOUTS) + tuple(_ALIASES)


class DecodeError(ValueError):
    """An image or camera-info message cannot be used; str(e) is the reason (one line)."""


def _as_bytes(data) -> np.ndarray:
    """uint8 view of a message's data field (bytes, bytearray, array.array('B'), list...)."""
    try:
        return np.frombuffer(data, dtype=np.uint8)
    except TypeError:
        return np.asarray(data, dtype=np.uint8).reshape(-1)


def sixteen_to_eight(img: np.ndarray) -> np.ndarray:
    """uint16 -> uint8 over the full 16-bit range (same scaling as image files, 1/257)."""
    return (img / 257.0).astype(np.uint8)


def decode_image(height: int, width: int, encoding: str, step: int, is_bigendian: bool,
                 data) -> np.ndarray:
    """Decode a raw sensor_msgs/Image payload.

    Rows may be padded (`step` > width * bytes per pixel); `is_bigendian` is honoured for mono16.
    Raises DecodeError naming the problem: zero size, unknown encoding, step too small, or a
    data buffer whose length is not step * height.
    """
    height, width, step = int(height), int(width), int(step)
    if height <= 0 or width <= 0:
        raise DecodeError(f"zero-size image ({width}x{height})")
    name = _ALIASES.get(encoding, encoding)
    if name not in _LAYOUTS:
        raise DecodeError(f"unsupported encoding '{encoding}' "
                          f"(supported: {', '.join(SUPPORTED_ENCODINGS)})")
    bpp, channels, dtype = _LAYOUTS[name]
    row_bytes = width * bpp
    if step < row_bytes:
        raise DecodeError(f"step {step} < width*bytes_per_pixel = {width}*{bpp} = {row_bytes} "
                          f"for encoding '{encoding}'")
    buf = _as_bytes(data)
    if buf.size != step * height:
        raise DecodeError(f"data has {buf.size} bytes, expected step*height = "
                          f"{step}*{height} = {step * height}")
    rows = buf.reshape(height, step)[:, :row_bytes]
    if dtype is np.uint16:
        order = ">" if is_bigendian else "<"
        img16 = np.ascontiguousarray(rows).view(np.dtype(order + "u2")).reshape(height, width)
        return sixteen_to_eight(img16)
    img = rows.reshape(height, width, channels) if channels > 1 else rows
    if name == "mono8":
        return np.array(img, copy=True)
    if name == "rgb8":
        return np.ascontiguousarray(img)
    if name == "bgr8":
        return np.ascontiguousarray(img[:, :, ::-1])
    if name == "rgba8":
        return np.ascontiguousarray(img[:, :, :3])
    return np.ascontiguousarray(img[:, :, 2::-1])  # bgra8


def decode_compressed(fmt: str, data) -> np.ndarray:
    """Decode a sensor_msgs/CompressedImage payload (JPEG, PNG, ...) with cv2.imdecode."""
    if "compresseddepth" in str(fmt).lower():
        raise DecodeError(f"compressed depth images are not supported (format '{fmt}')")
    buf = _as_bytes(data)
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
    return decode_image(msg.height, msg.width, msg.encoding, msg.step, msg.is_bigendian,
                        msg.data)


def decode_compressed_msg(msg) -> np.ndarray:
    """decode_compressed on any object with sensor_msgs/CompressedImage fields."""
    return decode_compressed(msg.format, msg.data)
