"""Pose and transform message fields -> rigid transforms, and the camera extrinsic.

Reads geometry_msgs Pose, PoseStamped, PoseWithCovariance(Stamped), Transform,
TransformStamped and nav_msgs/Odometry by their fields (`position`/`orientation`, or
`translation`/`rotation`). Quaternions: acesel_ros.core.geometry uses (w, x, y, z); ROS
messages store x, y, z, w.

The extrinsic is a frame's pose in another frame, given as 7 numbers x, y, z, qw, qx, qy, qz
(quaternion w first, normalised) or as 16 numbers of a rigid row-major 4x4 matrix.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Sequence

import numpy as np

from ..core.errors import InputError
from ..core.geometry import is_rigid, make_pose, quat_to_rotmat, rotmat_to_quat


@dataclass(frozen=True)
class RigidTransform:
    """A translation (3,) and a rotation quaternion (w, x, y, z), as a message stores them
    (the quaternion is not normalised here)."""

    translation: np.ndarray
    rotation_wxyz: np.ndarray

    def matrix(self) -> np.ndarray:
        return make_pose(quat_to_rotmat(self.rotation_wxyz), self.translation)


def _xyz(v) -> np.ndarray:
    return np.array([float(v.x), float(v.y), float(v.z)])


def _wxyz(q) -> np.ndarray:
    return np.array([float(q.w), float(q.x), float(q.y), float(q.z)])


def transform_of(msg) -> RigidTransform:
    """The pose carried by a pose- or transform-like message (see the module docstring)."""
    if hasattr(msg, "transform"):  # TransformStamped
        msg = msg.transform
    if hasattr(msg, "translation"):  # Transform
        return RigidTransform(_xyz(msg.translation), _wxyz(msg.rotation))
    while hasattr(msg, "pose"):  # PoseStamped, PoseWithCovariance(Stamped), Odometry
        msg = msg.pose
    return RigidTransform(_xyz(msg.position), _wxyz(msg.orientation))


def pose_to_matrix(msg) -> np.ndarray:
    """A pose- or transform-like message -> 4x4 rigid transform."""
    return transform_of(msg).matrix()


def matrix_to_xyz_quat(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """4x4 rigid transform -> (translation (3,), quaternion (x, y, z, w) with w >= 0), the
    order messages store."""
    T = np.asarray(T, dtype=np.float64)
    w, x, y, z = rotmat_to_quat(T[:3, :3])
    return T[:3, 3].copy(), np.array([x, y, z, w])


def usable_pose(T) -> bool:
    """True if T is a finite rigid 4x4 transform."""
    return T is not None and is_rigid(np.asarray(T, dtype=np.float64))


def extrinsic_matrix(value: Optional[Sequence[float]], name: str = "extrinsic") -> np.ndarray:
    """4x4 from None (identity), 7 numbers x, y, z, qw, qx, qy, qz or 16 numbers of a rigid
    row-major 4x4. InputError names `name` (a parameter or field) and what is wrong."""
    if value is None:
        return np.eye(4)
    try:
        v = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        v = np.zeros(0)
    if v.size not in (7, 16) or not np.all(np.isfinite(v)):
        shown = list(value) if isinstance(value, (list, tuple)) else value
        raise InputError(f"{name} must be 7 finite numbers [x, y, z, qw, qx, qy, qz] or the "
                         f"16 of a rigid 4x4 matrix, got {shown}")
    if v.size == 7:
        if np.linalg.norm(v[3:]) < 1e-9:
            raise InputError(f"{name} has a zero quaternion (qw, qx, qy, qz)")
        return make_pose(quat_to_rotmat(v[3:]), v[:3])
    T = v.reshape(4, 4)
    if not is_rigid(T, tol=1e-6):
        raise InputError(f"{name}: the 4x4 matrix is not rigid (orthonormal rotation, last row "
                         "0 0 0 1)")
    return T.copy()
