"""What to read from a bag (BagSource) and the checks of its values.

Messages name a setting by its field name (`image_topic`, `max_gap_s`, ...) unless `labels`
maps the field to another name; the command line passes its flag names (`--image-topic`).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping, Optional, Sequence

import numpy as np

from ...core.errors import InputError
from ...core.geometry import intrinsics as make_K
from ...core.geometry import valid_intrinsics
from ...io.pose import extrinsic_matrix


@dataclass
class BagSource:
    """What to read from a bag. Exactly one pose source: `pose_topic`, or `tf_parent` with
    `tf_child`. `intrinsics` (fx, fy, cx, cy) overrides the camera info (images are then taken
    as undistorted). `camera_extrinsic`: 4x4 (16 numbers) or (x, y, z, qw, qx, qy, qz), the
    pose of the camera optical frame in the pose's frame (body). Thresholds: metres, degrees,
    seconds. `labels`: field name -> the name error messages use for it."""

    path: Any
    image_topic: str
    camera_info_topic: Optional[str] = None
    intrinsics: Optional[Sequence[float]] = None
    pose_topic: Optional[str] = None
    tf_parent: Optional[str] = None
    tf_child: Optional[str] = None
    camera_extrinsic: Optional[Any] = None
    depth_topic: Optional[str] = None
    max_gap_s: float = 0.1
    min_translation_m: float = 0.0
    min_rotation_deg: float = 0.0
    max_frames: Optional[int] = None
    labels: Mapping[str, str] = field(default_factory=dict, compare=False, repr=False)

    def label(self, name: str) -> str:
        """How messages name the field `name`."""
        return self.labels.get(name, name)

    def extrinsic(self) -> np.ndarray:
        """The camera extrinsic as a 4x4 (identity when not given)."""
        return extrinsic_matrix(self.camera_extrinsic, self.label("camera_extrinsic"))

    def validate(self) -> None:
        """InputError (one line naming the setting) for missing, conflicting or bad values."""
        L = self.label
        if not self.image_topic:
            raise InputError(f"an image topic is required ({L('image_topic')})")
        has_topic = bool(self.pose_topic)
        has_tf = bool(self.tf_parent) or bool(self.tf_child)
        tf_pair = f"{L('tf_parent')}/{L('tf_child')}"
        if has_topic and has_tf:
            raise InputError(f"give one pose source: {L('pose_topic')} or {tf_pair}, not both")
        if not has_topic and not has_tf:
            raise InputError(f"a pose source is required: {L('pose_topic')}, or "
                             f"{L('tf_parent')} with {L('tf_child')}")
        if has_tf and not (self.tf_parent and self.tf_child):
            raise InputError(f"{L('tf_parent')} and {L('tf_child')} must be given together")
        if not (np.isfinite(self.max_gap_s) and self.max_gap_s > 0):
            raise InputError(f"{L('max_gap_s')} must be > 0 seconds, got {self.max_gap_s}")
        for name in ("min_translation_m", "min_rotation_deg"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise InputError(f"{L(name)} must be >= 0, got {v}")
        if self.max_frames is not None and int(self.max_frames) < 1:
            raise InputError(f"{L('max_frames')} must be >= 1, got {self.max_frames}")
        if self.intrinsics is not None:
            if self.camera_info_topic:
                raise InputError(f"give {L('intrinsics')} or {L('camera_info_topic')}, "
                                 "not both")
            k = np.asarray(self.intrinsics, dtype=np.float64).reshape(-1)
            if k.size != 4 or not valid_intrinsics(make_K(*k)):
                raise InputError(f"{L('intrinsics')} must be fx,fy,cx,cy with fx, fy > 0, got "
                                 f"{list(self.intrinsics)}")
        self.extrinsic()
