"""The camera-to-base extrinsic: from the camera optical frame's pose to the robot base's.

Naming: T_a_b maps coordinates in frame b to frame a (= the pose of b in a). The localizer's
pose is T_map_cam (camera-to-world). The `camera_to_base` parameter is T_base_cam (the camera's
pose in the base frame, as `static_transform_publisher base camera` would give it), so the
base's pose in the map is T_map_base = T_map_cam @ inv(T_base_cam). Parsing the parameter into
T_base_cam is acesel_ros.io.pose.extrinsic_matrix.

Covariance: 6x6 over (x, y, z, rotation about X, Y, Z), positions in the map frame and rotations
about the fixed map axes (the geometry_msgs/PoseWithCovariance convention).
"""
from __future__ import annotations

import numpy as np

from .geometry import invert


def camera_to_base_pose(T_map_cam: np.ndarray, T_base_cam: np.ndarray) -> np.ndarray:
    """Pose of the base in the map: T_map_base = T_map_cam @ inv(T_base_cam)."""
    return np.asarray(T_map_cam, dtype=np.float64) @ invert(T_base_cam)


def skew(a: np.ndarray) -> np.ndarray:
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
    J[:3, 3:] = -skew(a)
    return J @ np.asarray(cov, dtype=np.float64) @ J.T
