"""Poses, covariances and the camera-to-base extrinsic <-> geometry_msgs.

The extrinsic maths (T_map_base = T_map_cam @ inv(T_base_cam) and its covariance) lives in
acesel_ros.core.extrinsic and is re-exported here.

Quaternions: acesel_ros.core.geometry uses (w, x, y, z); ROS messages store x, y, z, w.
Covariance: 6x6 over (x, y, z, rotation about X, Y, Z), positions in the map frame and rotations
about the fixed map axes (the geometry_msgs/PoseWithCovariance convention); row-major 36 floats.
"""
from __future__ import annotations

from typing import Optional

import numpy as np
from geometry_msgs.msg import Pose, PoseStamped, PoseWithCovarianceStamped

from ..core.covariance import FALLBACK_COVARIANCE
from ..core.extrinsic import (camera_to_base_covariance, camera_to_base_pose,  # noqa: F401
                              extrinsic_matrix)
from ..core.geometry import is_rigid, make_pose, quat_to_rotmat, rotmat_to_quat


def matrix_to_xyz_quat(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """4x4 rigid transform -> (translation (3,), quaternion (x, y, z, w) with w >= 0)."""
    T = np.asarray(T, dtype=np.float64)
    w, x, y, z = rotmat_to_quat(T[:3, :3])
    return T[:3, 3].copy(), np.array([x, y, z, w])


def matrix_to_pose(T: np.ndarray) -> Pose:
    """4x4 rigid transform -> geometry_msgs/Pose (orientation stored x, y, z, w)."""
    t, q = matrix_to_xyz_quat(T)
    msg = Pose()
    msg.position.x, msg.position.y, msg.position.z = (float(v) for v in t)
    o = msg.orientation
    o.x, o.y, o.z, o.w = (float(v) for v in q)
    return msg


def pose_to_matrix(pose: Pose) -> np.ndarray:
    """geometry_msgs/Pose -> 4x4 rigid transform."""
    o, p = pose.orientation, pose.position
    return make_pose(quat_to_rotmat([o.w, o.x, o.y, o.z]), [p.x, p.y, p.z])


def covariance_to_list(cov: Optional[np.ndarray]) -> list[float]:
    """6x6 covariance -> 36 floats, row-major (FALLBACK_COVARIANCE when None or unusable)."""
    c = None if cov is None else np.asarray(cov, dtype=np.float64)
    if c is None or c.shape != (6, 6) or not np.all(np.isfinite(c)):
        c = FALLBACK_COVARIANCE
    c = 0.5 * (c + c.T)  # exact symmetry, as consumers expect
    return [float(v) for v in c.reshape(-1)]


def pose_stamped(T: np.ndarray, stamp, frame_id: str) -> PoseStamped:
    msg = PoseStamped()
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.pose = matrix_to_pose(T)
    return msg


def pose_with_covariance_stamped(T: np.ndarray, cov: Optional[np.ndarray], stamp,
                                 frame_id: str) -> PoseWithCovarianceStamped:
    msg = PoseWithCovarianceStamped()
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.pose.pose = matrix_to_pose(T)
    msg.pose.covariance = covariance_to_list(cov)
    return msg


def usable_pose(T) -> bool:
    """True if T is a finite rigid 4x4 transform."""
    return T is not None and is_rigid(np.asarray(T, dtype=np.float64))


def stamp_to_sec(stamp) -> float:
    """builtin_interfaces/Time -> seconds (float)."""
    return float(stamp.sec) + 1e-9 * float(stamp.nanosec)


def stamp_to_ns(stamp) -> int:
    """builtin_interfaces/Time -> integer nanoseconds (exact, for matching stamps)."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)
