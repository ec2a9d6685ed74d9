"""The pixel buffer of a sensor_msgs/Image: `height` rows of `step` bytes each in `data`.

Rows may be padded (`step` > width * bytes per pixel). The last row may also come without its
padding (data = step * (height - 1) + width * bytes per pixel), as some drivers write it; any
other length is refused. `is_bigendian` is honoured for multi-byte channels.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import DecodeError


@dataclass(frozen=True)
class PixelLayout:
    """How one encoding stores a pixel: `channels` values of `dtype` each."""

    channels: int
    dtype: type

    @property
    def bytes_per_pixel(self) -> int:
        return self.channels * np.dtype(self.dtype).itemsize


def as_bytes(data) -> np.ndarray:
    """uint8 view of a `data` field (bytes, bytearray, array.array('B'), numpy array, list)."""
    try:
        return np.frombuffer(data, dtype=np.uint8)
    except (TypeError, ValueError):
        return np.asarray(data, dtype=np.uint8).reshape(-1)


def pixel_array(height, width, step, is_bigendian, data, layout: PixelLayout,
                encoding: str) -> np.ndarray:
    """HxW (one channel) or HxWxC array of `layout.dtype` in native byte order, owning its
    memory. Raises DecodeError for a zero size, a `step` below one row, or a `data` length
    that does not fit."""
    h, w, step = int(height), int(width), int(step)
    if h <= 0 or w <= 0:
        raise DecodeError(f"zero-size image ({w}x{h})")
    bpp = layout.bytes_per_pixel
    row = w * bpp
    if step < row:
        raise DecodeError(f"step {step} < width*bytes_per_pixel = {w}*{bpp} = {row} for "
                          f"encoding '{encoding}'")
    buf = as_bytes(data)
    if buf.size == step * h:
        rows = np.array(buf.reshape(h, step)[:, :row])
    elif step > row and buf.size == step * (h - 1) + row:  # last row without its padding
        rows = np.empty((h, row), np.uint8)
        rows[:-1] = buf[:step * (h - 1)].reshape(h - 1, step)[:, :row]
        rows[-1] = buf[step * (h - 1):]
    else:
        raise DecodeError(f"data has {buf.size} bytes, expected step*height = {step}*{h} = "
                          f"{step * h}; it does not fit {w}x{h} {encoding} with step {step}")
    dt = np.dtype(layout.dtype)
    if dt.itemsize > 1:
        stored = dt.newbyteorder(">" if int(is_bigendian) else "<")
        out = rows.view(stored).astype(dt)
    else:
        out = rows.view(dt)
    shape = (h, w, layout.channels) if layout.channels > 1 else (h, w)
    return np.ascontiguousarray(out.reshape(shape))
