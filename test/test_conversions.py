"""Pose / covariance / extrinsic conversions to geometry_msgs (no DDS needed)."""
from __future__ import annotations

import math

import numpy as np
import pytest
from builtin_interfaces.msg import Time

from acesel_ros.core.errors import InputError
from acesel_ros.core.geometry import invert, make_pose, quat_to_rotmat
from acesel_ros.core.covariance import FALLBACK_COVARIANCE
from acesel_ros.core.extrinsic import camera_to_base_covariance, camera_to_base_pose
from acesel_ros.io.pose import extrinsic_matrix, matrix_to_xyz_quat, pose_to_matrix, usable_pose
from acesel_ros.io.stamp import stamp_to_ns, stamp_to_sec
from acesel_ros.ros.conversions import (covariance_to_list, matrix_to_pose, pose_stamped,
                                        pose_with_covariance_stamped)

S = math.sqrt(0.5)


def rz(deg):
    a = math.radians(deg)
    return np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])


def test_quaternion_is_stored_x_y_z_w():
    msg = matrix_to_pose(make_pose(rz(90), [1.0, 2.0, 3.0]))
    o = msg.orientation
    assert (o.x, o.y, o.z) == pytest.approx((0, 0, S)) and o.w == pytest.approx(S)
    assert (msg.position.x, msg.position.y, msg.position.z) == (1.0, 2.0, 3.0)
    # 180 degrees about x: (x, y, z, w) = (1, 0, 0, 0)
    o = matrix_to_pose(make_pose(np.diag([1.0, -1.0, -1.0]), [0, 0, 0])).orientation
    assert [o.x, o.y, o.z, o.w] == pytest.approx([1, 0, 0, 0])
    _, q = matrix_to_xyz_quat(make_pose(rz(-30), [0, 0, 0]))
    assert q == pytest.approx([0, 0, -math.sin(math.radians(15)), math.cos(math.radians(15))])


def test_pose_round_trip():
    R = quat_to_rotmat([0.3, -0.5, 0.2, 0.78])
    T = make_pose(R, [0.5, -1.5, 2.25])
    np.testing.assert_allclose(pose_to_matrix(matrix_to_pose(T)), T, atol=1e-12)


def test_extrinsic_worked_example():
    """A robot at (3, 4, 0) facing map +y (yaw 90 deg); its camera is 0.2 m ahead of and 1 m
    above base_link, looking forward (optical frame: z forward, x right, y down)."""
    T_base_cam = extrinsic_matrix([0.2, 0.0, 1.0, 0.5, -0.5, 0.5, -0.5])
    # optical axes in base_link: camera z = base +x, camera x = base -y, camera y = base -z
    np.testing.assert_allclose(T_base_cam[:3, :3], [[0, 0, 1], [-1, 0, 0], [0, -1, 0]],
                               atol=1e-12)
    # what the localizer sees: the camera at (3, 4.2, 1) looking along map +y, written down
    # directly (x right = map +x, y down = map -z, z forward = map +y)
    T_map_cam = np.eye(4)
    T_map_cam[:3, 0], T_map_cam[:3, 1], T_map_cam[:3, 2] = [1, 0, 0], [0, 0, -1], [0, 1, 0]
    T_map_cam[:3, 3] = [3.0, 4.2, 1.0]
    T_map_base = camera_to_base_pose(T_map_cam, T_base_cam)
    np.testing.assert_allclose(T_map_base[:3, 3], [3.0, 4.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(T_map_base[:3, :3], rz(90), atol=1e-12)
    o = matrix_to_pose(T_map_base).orientation
    assert [o.x, o.y, o.z, o.w] == pytest.approx([0, 0, S, S])
    # and back: base pose composed with the extrinsic gives the camera again
    np.testing.assert_allclose(T_map_base @ T_base_cam, T_map_cam, atol=1e-12)


def test_identity_extrinsic_and_quaternion_normalisation():
    np.testing.assert_allclose(extrinsic_matrix([0, 0, 0, 1, 0, 0, 0]), np.eye(4))
    T = extrinsic_matrix([1, 2, 3, 2.0, 0, 0, 0])  # not unit: normalised
    np.testing.assert_allclose(T[:3, :3], np.eye(3))
    with pytest.raises(InputError, match="zero quaternion"):
        extrinsic_matrix([0, 0, 0, 0, 0, 0, 0])
    with pytest.raises(InputError, match="7 finite numbers"):
        extrinsic_matrix([0, 0, 0, 1, 0, 0])


def test_covariance_is_row_major_36():
    A = np.arange(36, dtype=float).reshape(6, 6)
    cov = A + A.T  # symmetric, all entries distinct off the diagonal pairs
    flat = covariance_to_list(cov)
    assert len(flat) == 36 and all(isinstance(v, float) for v in flat)
    for i in range(6):
        for j in range(6):
            assert flat[6 * i + j] == cov[i, j]
    assert flat[1] == 7.0 and flat[5] == 35.0 and flat[35] == 70.0  # (0,1), (0,5), (5,5)
    assert covariance_to_list(None) == FALLBACK_COVARIANCE.reshape(-1).tolist()
    bad = np.eye(6)
    bad[2, 2] = np.nan
    assert covariance_to_list(bad) == FALLBACK_COVARIANCE.reshape(-1).tolist()


def test_base_covariance_worked_example():
    """Same rig as above; only yaw is uncertain (variance s2). The base origin sits 0.2 m
    behind the camera along map -y, so yaw moves it along map x: var(x) = 0.2^2 s2."""
    T_base_cam = extrinsic_matrix([0.2, 0.0, 1.0, 0.5, -0.5, 0.5, -0.5])
    T_map_cam = camera_to_base_pose(make_pose(rz(90), [3, 4, 0]), invert(T_base_cam))
    s2 = 0.01
    cov = np.zeros((6, 6))
    cov[5, 5] = s2
    out = camera_to_base_covariance(cov, T_map_cam, T_base_cam)
    want = np.zeros((6, 6))
    want[0, 0] = 0.04 * s2
    want[0, 5] = want[5, 0] = 0.2 * s2
    want[5, 5] = s2
    np.testing.assert_allclose(out, want, atol=1e-15)


def test_base_covariance_matches_monte_carlo():
    rng = np.random.default_rng(0)
    T_base_cam = extrinsic_matrix([0.3, -0.1, 0.8, 0.6, -0.4, 0.5, -0.48])
    T_map_cam = make_pose(quat_to_rotmat([0.9, 0.1, -0.3, 0.2]), [1.0, -2.0, 0.5])
    L = rng.normal(size=(6, 6)) * 0.01
    cov = L @ L.T
    d = rng.multivariate_normal(np.zeros(6), cov, size=20000)
    # camera perturbed: t += dt, R = exp([dtheta]) R (about the fixed map axes), batched
    th = np.linalg.norm(d[:, 3:], axis=1)[:, None, None]
    k = d[:, 3:] / th[:, 0]
    Kx = np.zeros((len(d), 3, 3))
    Kx[:, 0, 1], Kx[:, 0, 2], Kx[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    Kx -= Kx.transpose(0, 2, 1)
    dR = np.eye(3) + np.sin(th) * Kx + (1 - np.cos(th)) * Kx @ Kx
    T0 = camera_to_base_pose(T_map_cam, T_base_cam)
    Tp = np.tile(np.eye(4), (len(d), 1, 1))
    Tp[:, :3, :3] = dR @ T_map_cam[:3, :3]
    Tp[:, :3, 3] = T_map_cam[:3, 3] + d[:, :3]
    Tb = Tp @ invert(T_base_cam)
    E = Tb[:, :3, :3] @ T0[:3, :3].T  # small rotations about the map axes
    deltas = np.concatenate([Tb[:, :3, 3] - T0[:3, 3],
                             np.stack([E[:, 2, 1], E[:, 0, 2], E[:, 1, 0]], 1)], 1)
    emp = np.cov(deltas.T)
    ana = camera_to_base_covariance(cov, T_map_cam, T_base_cam)
    assert np.abs(emp - ana).max() < 0.05 * np.abs(ana).max()


def test_stamped_messages_and_stamps():
    t = Time(sec=1700000000, nanosec=123456789)
    T = make_pose(rz(45), [1, 2, 3])
    ps = pose_stamped(T, t, "map")
    assert ps.header.stamp == t and ps.header.frame_id == "map"
    pc = pose_with_covariance_stamped(T, np.eye(6) * 0.5, t, "map")
    assert pc.header.stamp == t and pc.header.frame_id == "map"
    assert list(pc.pose.covariance)[::7] == [0.5] * 6
    assert stamp_to_ns(t) == 1700000000123456789
    assert stamp_to_sec(t) == pytest.approx(1700000000.123456789)


def test_usable_pose():
    assert usable_pose(np.eye(4))
    assert not usable_pose(None)
    bad = np.eye(4)
    bad[0, 3] = np.nan
    assert not usable_pose(bad)
    assert not usable_pose(np.diag([2.0, 1, 1, 1]))
