"""Poses, covariances and the camera-to-base extrinsic <-> geometry_msgs.

Naming: T_a_b maps coordinates in frame b to frame a (= the pose of b in a). The Localizer's
pose is T_map_cam (camera-to-world). The `camera_to_base` parameter is T_base_cam (the camera's
pose in the base frame, as `static_transform_publisher base camera` would give it), so the
base's pose in the map is T_map_base = T_map_cam @ inv(T_base_cam).

Quaternions: acesel_ros.core.geometry uses (w, x, y, z); ROS messages store x, y, z, w.
Covariance: 6x6 over (x, y, z, rotation about X, Y, Z), positions in the map frame and rotations
about the fixed map axes (the geometry_msgs/PoseWithCovariance convention); row-major 36 floats.
"""
from __future__ import annotations

from typing import Optional, Sequence

import numpy as np
from geometry_msgs.msg import Pose, PoseStamped, PoseWithCovarianceStamped

from ..core.errors import InputError
from ..core.geometry import invert, is_rigid, make_pose, quat_to_rotmat, rotmat_to_quat

# used when the localizer gives no covariance: 0.1 m and ~5.7 degrees standard deviation
FALLBACK_COVARIANCE = np.diag([0.01, 0.01, 0.01, 0.01, 0.01, 0.01])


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


def extrinsic_matrix(camera_to_base: Sequence[float]) -> np.ndarray:
    """[x, y, z, qw, qx, qy, qz] (camera pose in the base frame) -> T_base_cam (4x4).

    The quaternion is normalised; a zero or non-finite one raises InputError.
    """
    v = np.asarray(list(camera_to_base), dtype=np.float64).reshape(-1)
    if v.size != 7 or not np.all(np.isfinite(v)):
        raise InputError("parameter camera_to_base must be 7 finite numbers "
                         f"[x, y, z, qw, qx, qy, qz], got {list(camera_to_base)}")
    if np.linalg.norm(v[3:]) < 1e-9:
        raise InputError("parameter camera_to_base has a zero quaternion (qw, qx, qy, qz)")
    return make_pose(quat_to_rotmat(v[3:]), v[:3])


def camera_to_base_pose(T_map_cam: np.ndarray, T_base_cam: np.ndarray) -> np.ndarray:
    """Pose of the base in the map: T_map_base = T_map_cam @ inv(T_base_cam)."""
    return np.asarray(T_map_cam, dtype=np.float64) @ invert(T_base_cam)


def _skew(a: np.ndarray) -> np.ndarray:
    return np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]], dtype=np.float64)


def camera_to_base_covariance(cov: np.ndarray, T_map_cam: np.ndarray,
                              T_base_cam: np.ndarray) -> np.ndarray:
    """Covariance of T_map_base from that of T_map_cam (both in the fixed-axis convention).

    A small rotation dtheta of the camera about the map axes moves the base's origin by
    dtheta x a, where a = R_map_cam @ t_cam_base is the lever arm (camera -> base origin)
    in map axes; rotations carry over unchanged. Jacobian J = [[I, -[a]x], [0, I]].
    """
    T_cam_base = invert(T_base_cam)
    a = np.asarray(T_map_cam, dtype=np.float64)[:3, :3] @ T_cam_base[:3, 3]
    J = np.eye(6)
    J[:3, 3:] = -_skew(a)
    return J @ np.asarray(cov, dtype=np.float64) @ J.T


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
