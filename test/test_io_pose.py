"""Pose and transform message fields -> 4x4, and the extrinsic (io/pose.py), for rclpy
messages and for objects with the same fields (as rosbags deserialises them)."""
from __future__ import annotations

from types import SimpleNamespace as NS

import numpy as np
import pytest

from acesel_ros.core.errors import InputError
from acesel_ros.core.geometry import make_pose, quat_to_rotmat
from acesel_ros.io.pose import extrinsic_matrix, pose_to_matrix, transform_of

Q = (0.8, 0.2, -0.4, 0.4)  # w, x, y, z
T = make_pose(quat_to_rotmat(Q), [1.0, -2.0, 0.5])


def _pose():
    return NS(position=NS(x=1.0, y=-2.0, z=0.5), orientation=NS(w=Q[0], x=Q[1], y=Q[2], z=Q[3]))


@pytest.mark.parametrize("msg", [
    _pose(),
    NS(header=None, pose=_pose()),                                   # PoseStamped
    NS(header=None, pose=NS(pose=_pose(), covariance=[0.0] * 36)),    # ...WithCovarianceStamped
    NS(header=None, child_frame_id="b", pose=NS(pose=_pose()), twist=None),  # Odometry
    NS(header=None, child_frame_id="b", transform=NS(                # TransformStamped
        translation=NS(x=1.0, y=-2.0, z=0.5), rotation=NS(w=Q[0], x=Q[1], y=Q[2], z=Q[3]))),
], ids=["Pose", "PoseStamped", "PoseWithCovarianceStamped", "Odometry", "TransformStamped"])
def test_every_pose_message_kind(msg):
    np.testing.assert_allclose(pose_to_matrix(msg), T, atol=1e-12)
    assert transform_of(msg).rotation_wxyz.tolist() == list(Q)  # not normalised here


def test_rclpy_messages():
    from geometry_msgs.msg import PoseStamped, TransformStamped
    ps = PoseStamped()
    ps.pose.position.x, ps.pose.position.y, ps.pose.position.z = 1.0, -2.0, 0.5
    o = ps.pose.orientation
    o.w, o.x, o.y, o.z = Q
    ts = TransformStamped()
    ts.transform.translation.x, ts.transform.translation.y = 1.0, -2.0
    ts.transform.translation.z = 0.5
    r = ts.transform.rotation
    r.w, r.x, r.y, r.z = Q
    np.testing.assert_allclose(pose_to_matrix(ps), T, atol=1e-12)
    np.testing.assert_allclose(pose_to_matrix(ts), T, atol=1e-12)


def test_extrinsic_forms_and_errors():
    np.testing.assert_array_equal(extrinsic_matrix(None), np.eye(4))
    np.testing.assert_allclose(extrinsic_matrix([1.0, -2.0, 0.5, *Q]), T, atol=1e-12)
    np.testing.assert_allclose(extrinsic_matrix(T.reshape(-1).tolist()), T)
    with pytest.raises(InputError, match=r"^--camera-extrinsic: the 4x4 matrix is not rigid"):
        extrinsic_matrix(np.diag([2.0, 1, 1, 1]).reshape(-1), "--camera-extrinsic")
    with pytest.raises(InputError, match="parameter camera_to_base must be 7 finite numbers"):
        extrinsic_matrix([0, 0, 0, 1, 0, float("nan"), 0], "parameter camera_to_base")
    with pytest.raises(InputError, match="zero quaternion"):
        extrinsic_matrix([1, 2, 3, 0, 0, 0, 0])
