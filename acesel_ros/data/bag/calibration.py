"""The camera of each image of a read: given intrinsics (a pinhole camera without distortion),
or the CameraInfo message nearest in time, decoded by acesel_ros.io.camera_info (rectified
image topics take the projection matrix)."""
from __future__ import annotations

import bisect
from pathlib import Path
from typing import Optional, Sequence

from ...core.errors import InputError
from ...core.geometry import intrinsics as make_K
from ...io.camera_info import (CameraModel, camera_model_from_msg, is_rectified_topic,
                               pinhole_camera)
from ...io.errors import DecodeError
from .options import BagSource
from .scan import ImageRecord, InfoRecord


def nearest_index(times: Sequence[int], t: int) -> int:
    """Index of the time in sorted `times` closest to t (the earlier one on a tie)."""
    i = bisect.bisect_left(times, t)
    if i == 0:
        return 0
    if i >= len(times):
        return len(times) - 1
    return i if times[i] - t < t - times[i - 1] else i - 1


class Calibration:
    """camera_at(t) for the images of one read; CameraInfo messages are decoded once each."""

    def __init__(self, path: Path, src: BagSource, info_topic: Optional[str],
                 infos: list[InfoRecord]):
        self.path, self.src, self.info_topic, self.infos = path, src, info_topic, infos
        self._fixed: Optional[CameraModel] = None
        if src.intrinsics is not None:
            self._fixed = pinhole_camera(make_K(*[float(v) for v in src.intrinsics]))
            self.description = src.label("intrinsics")
        else:
            if not infos:
                raise InputError(f"{path}: camera info topic {info_topic} has no messages")
            self.description = f"camera info {info_topic}"
        self._times = [r.stamp_ns for r in infos]
        self._rectified = is_rectified_topic(src.image_topic)
        self._cache: dict[int, CameraModel] = {}

    def camera_at(self, t_ns: int) -> CameraModel:
        if self._fixed is not None:
            return self._fixed
        j = nearest_index(self._times, t_ns)
        if j not in self._cache:
            try:
                self._cache[j] = camera_model_from_msg(self.infos[j].msg, self._rectified)
            except DecodeError as e:
                raise InputError(f"{self.path}: {self.info_topic}: {e} (or give "
                                 f"{self.src.label('intrinsics')} for undistorted images)") from None
        return self._cache[j]

    def check_size(self, record: ImageRecord) -> None:
        """Raw images must have the size their camera info describes."""
        cam = self.camera_at(record.stamp_ns)
        size = record.size
        if size is not None and cam.width > 0 and cam.height > 0 \
                and (cam.width, cam.height) != (size.width, size.height):
            raise InputError(f"{self.path}: {self.src.image_topic} images are "
                             f"{size.width}x{size.height} but {self.info_topic} describes "
                             f"{cam.width}x{cam.height}")
