"""Image width/height from the file header (PNG, JPEG), without decoding the pixels.

Readers call this once per image at read time: it is cheap (a few bytes per file), catches files
that are not images at all, and gives the size that focal-only calibration and depth checks need.
Formats it does not parse fall back to a full decode with OpenCV.
"""
from __future__ import annotations

import struct
from pathlib import Path

import cv2

from ..core.errors import InputError

_PNG_SIG = b"\x89PNG\r\n\x1a\n"
# JPEG start-of-frame markers carry the size; C4 (DHT), C8 (JPG) and CC (DAC) are not frames.
_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}


def _png_size(f) -> tuple[int, int] | None:
    head = f.read(24)
    if len(head) < 24 or head[:8] != _PNG_SIG or head[12:16] != b"IHDR":
        return None
    w, h = struct.unpack(">II", head[16:24])
    return w, h


def _jpeg_size(f) -> tuple[int, int] | None:
    if f.read(2) != b"\xff\xd8":
        return None
    while True:
        b = f.read(1)
        if not b:
            return None
        if b != b"\xff":
            continue  # tolerate stray bytes between segments
        marker = f.read(1)
        while marker == b"\xff":  # fill bytes
            marker = f.read(1)
        if not marker:
            return None
        m = marker[0]
        if m in (0x01, 0xD8) or 0xD0 <= m <= 0xD7:
            continue  # standalone markers, no length field
        if m == 0xD9 or m == 0xDA:
            return None  # end of image / start of scan before any frame header
        seg = f.read(2)
        if len(seg) < 2:
            return None
        length = struct.unpack(">H", seg)[0]
        if length < 2:
            return None
        if m in _SOF:
            body = f.read(5)
            if len(body) < 5:
                return None
            h, w = struct.unpack(">HH", body[1:5])
            return w, h
        f.seek(length - 2, 1)


def image_size(path) -> tuple[int, int]:
    """(width, height) of an image file; InputError naming the file if it is not a readable image."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            size = _png_size(f)
            if size is None:
                f.seek(0)
                size = _jpeg_size(f)
    except OSError as e:
        raise InputError(f"{path}: cannot open image ({e.strerror or e})") from None
    if size is None or size[0] <= 0 or size[1] <= 0:
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if img is None or img.size == 0:
            raise InputError(f"{path}: not a readable image (PNG or JPEG expected)")
        size = (int(img.shape[1]), int(img.shape[0]))
    return int(size[0]), int(size[1])
