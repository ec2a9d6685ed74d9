"""COLMAP's binary model: cameras.bin and images.bin -> cameras and images (colmap_model.py).

Layout (little-endian, as COLMAP writes it):
    cameras.bin  uint64 count, then per camera: int32 camera_id, int32 model_id, uint64 width,
                 uint64 height, float64 params[as many as the model takes]
    images.bin   uint64 count, then per image: int32 image_id, float64 qw qx qy qz,
                 float64 tx ty tz (world-to-camera), int32 camera_id, NAME (UTF-8, NUL-ended),
                 uint64 num_points2D, then num_points2D x (float64 x, float64 y, int64 point3D_id)
The 2-D points are skipped, not read. A file that does not hold exactly this (truncated, counts
the file cannot hold, unknown model ids, data after the last record) is refused naming the file;
no count is trusted before it is checked against the bytes left.
"""
from __future__ import annotations

import struct
from pathlib import Path
from typing import BinaryIO

from ..core.errors import InputError
from .colmap_model import (MODEL_NAMES, SUPPORTED, ColmapCamera, ColmapImage, camera_to_world,
                           make_camera, supported_model)

_COUNT = struct.Struct("<Q")
_CAMERA = struct.Struct("<iiQQ")
_IMAGE = struct.Struct("<i7di")
_POINT2D_BYTES = struct.calcsize("<ddq")
_MODELS_BY_ID = {m.model_id: m for m in SUPPORTED.values()}
_MAX_NAME_BYTES = 4096
# The fewest bytes one record can take (an image: header, a one-byte name + NUL, no points).
_MIN_IMAGE_BYTES = _IMAGE.size + 2 + _COUNT.size


class _Cursor:
    """Reads fixed-size records from a file of known size; InputError naming it when short."""

    def __init__(self, f: BinaryIO, path: Path, size: int):
        self.f, self.path, self.size = f, path, size

    @property
    def left(self) -> int:
        return self.size - self.f.tell()

    def take(self, record: struct.Struct, what: str) -> tuple:
        data = self.f.read(record.size)
        if len(data) < record.size:
            raise InputError(f"{self.path}: file ends inside {what} (truncated)")
        return record.unpack(data)

    def skip(self, n: int, what: str) -> None:
        if n > self.left:
            raise InputError(f"{self.path}: file ends inside {what} (truncated)")
        self.f.seek(n, 1)

    def cstring(self, what: str) -> bytes:
        start = self.f.tell()
        data = self.f.read(min(_MAX_NAME_BYTES + 1, self.left))
        end = data.find(b"\0")
        if end < 0:
            raise InputError(f"{self.path}: {what} has no terminating NUL within "
                             f"{_MAX_NAME_BYTES} bytes (truncated or not a COLMAP model)")
        self.f.seek(start + end + 1)
        return data[:end]

    def count(self, min_record_bytes: int, what: str) -> int:
        (n,) = self.take(_COUNT, f"the {what} count")
        if n == 0:
            raise InputError(f"{self.path}: no {what} in it (count 0)")
        if n > self.left // min_record_bytes:
            raise InputError(f"{self.path}: says {n} {what} but its {self.size} bytes cannot hold "
                             f"that many (truncated or not a COLMAP model)")
        return n

    def end(self, what: str) -> None:
        if self.left:
            raise InputError(f"{self.path}: {self.left} bytes after the last {what} (trailing "
                             f"data, or not a COLMAP model)")


def _open(path: Path):
    try:
        return open(path, "rb"), path.stat().st_size
    except OSError as e:
        raise InputError(f"{path}: cannot read ({e.strerror or e})") from None


def read_cameras_binary(path: Path) -> dict[int, ColmapCamera]:
    f, size = _open(path)
    with f:
        cur = _Cursor(f, path, size)
        n = cur.count(_CAMERA.size, "cameras")
        cams: dict[int, ColmapCamera] = {}
        for k in range(n):
            what = f"camera {k + 1} of {n}"
            cid, model_id, width, height = cur.take(_CAMERA, what)
            where = f"{path}: camera id {cid}"
            if model_id not in _MODELS_BY_ID:
                if model_id in MODEL_NAMES:
                    supported_model(MODEL_NAMES[model_id], where)  # raises, naming the model
                raise InputError(f"{where}: unknown camera model id {model_id} (not a COLMAP "
                                 f"model, or a newer COLMAP's)")
            model = _MODELS_BY_ID[model_id]
            params = cur.take(struct.Struct(f"<{model.num_params}d"), what)
            if cid in cams:
                raise InputError(f"{where}: camera id {cid} defined twice")
            cams[cid] = make_camera(model, width, height, list(params), where)
        cur.end("camera")
    return cams


def read_images_binary(path: Path, cams: dict[int, ColmapCamera]) -> list[ColmapImage]:
    f, size = _open(path)
    out: list[ColmapImage] = []
    with f:
        cur = _Cursor(f, path, size)
        n = cur.count(_MIN_IMAGE_BYTES, "images")
        for k in range(n):
            what = f"image {k + 1} of {n}"
            iid, *q_t, cid = cur.take(_IMAGE, what)
            where = f"{path}: image id {iid}"
            raw_name = cur.cstring(f"the name of {what}")
            try:
                name = raw_name.decode("utf-8")
            except UnicodeDecodeError:
                raise InputError(f"{where}: name is not UTF-8 ({raw_name[:40]!r})") from None
            if not name:
                raise InputError(f"{where}: empty image name")
            (num_points,) = cur.take(_COUNT, f"the 2-D point count of {what}")
            if num_points > cur.left // _POINT2D_BYTES:
                raise InputError(f"{where}: says {num_points} 2-D points but only {cur.left} bytes "
                                 f"are left (truncated or not a COLMAP model)")
            cur.skip(num_points * _POINT2D_BYTES, f"the 2-D points of {what}")
            if cid not in cams:
                raise InputError(f"{where}: image refers to camera {cid}, which cameras.bin does "
                                 f"not define")
            out.append(ColmapImage(name, cid, camera_to_world(q_t[:4], q_t[4:7], where), where))
        cur.end("image")
    return out
