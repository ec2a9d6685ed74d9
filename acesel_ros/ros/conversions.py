"""Outgoing geometry_msgs: poses and covariances -> Pose, PoseStamped, PoseWithCovarianceStamped.

Reading pose fields, the extrinsic and stamps is acesel_ros.io's (io/pose.py, io/stamp.py).
Covariance: 6x6 over (x, y, z, rotation about X, Y, Z), positions in the map frame and rotations
about the fixed map axes (the geometry_msgs/PoseWithCovariance convention); row-major 36 floats.
"""
from __future__ import annotations

from typing import Optional

import numpy as np
from geometry_msgs.msg import Pose, PoseStamped, PoseWithCovarianceStamped

from ..core.covariance import FALLBACK_COVARIANCE
from ..io.pose import matrix_to_xyz_quat


def matrix_to_pose(T: np.ndarray) -> Pose:
    """4x4 rigid transform -> geometry_msgs/Pose (orientation stored x, y, z, w)."""
    t, q = matrix_to_xyz_quat(T)
    msg = Pose()
    msg.position.x, msg.position.y, msg.position.z = (float(v) for v in t)
    o = msg.orientation
    o.x, o.y, o.z, o.w = (float(v) for v in q)
    return msg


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
