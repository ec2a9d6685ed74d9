"""TFBuffer / PoseTrack: interpolation, gaps, tree walks, errors."""
import cv2
import numpy as np
import pytest

from acesel_ros.core.geometry import invert, make_pose, rotmat_to_quat
from acesel_ros.data.bag.tf_buffer import PoseTrack, TFBuffer, TFError

S = 1_000_000_000  # ns per second
T0 = 1_700_000_000 * S


def rot(axis, deg):
    a = np.asarray(axis, float)
    return cv2.Rodrigues(a / np.linalg.norm(a) * np.radians(deg))[0]


def add(track_or_buf, t, T, *edge, **kw):
    q = rotmat_to_quat(T[:3, :3])
    if edge:
        return track_or_buf.add(*edge, t, T[:3, 3], q, **kw)
    return track_or_buf.add(t, T[:3, 3], q)


def test_midpoint_and_quarter_interpolation_match_hand_computed():
    axis = [1.0, 1.0, 0.0]
    tr = PoseTrack()
    add(tr, T0, make_pose(rot(axis, 0.0), [0.0, 0.0, 0.0]))
    add(tr, T0 + S // 10, make_pose(rot(axis, 80.0), [1.0, -2.0, 4.0]))
    mid = tr.at(T0 + S // 20, max_gap_ns=S // 10)
    # same axis: SLERP at u is a rotation of u*80 degrees about it; translation is lerped
    assert np.abs(mid[:3, :3] - rot(axis, 40.0)).max() < 1e-9
    assert np.abs(mid[:3, 3] - [0.5, -1.0, 2.0]).max() < 1e-9
    quarter = tr.at(T0 + S // 40, max_gap_ns=S // 10)
    assert np.abs(quarter[:3, :3] - rot(axis, 20.0)).max() < 1e-9
    assert np.abs(quarter[:3, 3] - [0.25, -0.5, 1.0]).max() < 1e-9


def test_interpolation_takes_short_way_round():
    tr = PoseTrack()
    add(tr, T0, make_pose(rot([0, 0, 1], 170.0), [0, 0, 0]))
    add(tr, T0 + S, make_pose(rot([0, 0, 1], -170.0), [0, 0, 0]))  # 20 degrees apart via 180
    mid = tr.at(T0 + S // 2, max_gap_ns=S)
    assert np.abs(mid[:3, :3] - rot([0, 0, 1], 180.0)).max() < 1e-9


def test_gap_and_range_rules():
    tr = PoseTrack()
    for k in (0, 1, 5):  # samples at 0 s, 0.1 s and 0.5 s
        add(tr, T0 + k * S // 10, make_pose(np.eye(3), [k, 0, 0]))
    gap = S // 10
    assert tr.at(T0 + S // 10, gap)[0, 3] == 1.0  # exact sample
    assert abs(tr.at(T0 + S // 20, gap)[0, 3] - 0.5) < 1e-12
    assert tr.at(T0 + 3 * S // 10, gap) is None  # neighbours 0.2 s away
    assert tr.at(T0 + 3 * S // 10, 2 * gap) is not None
    assert tr.at(T0 - 1, gap) is None and tr.at(T0 + S, gap) is None  # no extrapolation
    assert tr.time_range() == (T0, T0 + S // 2)


def test_unsorted_samples_and_invalid_ones():
    tr = PoseTrack()
    add(tr, T0 + S, make_pose(np.eye(3), [2, 0, 0]))
    add(tr, T0, make_pose(np.eye(3), [0, 0, 0]))
    assert not tr.add(T0 + 2 * S, [np.nan, 0, 0], [1, 0, 0, 0])
    assert not tr.add(T0 + 2 * S, [0, 0, 0], [0, 0, 0, 0])
    assert len(tr) == 2
    assert abs(tr.at(T0 + S // 4, S)[0, 3] - 0.5) < 1e-12


def _tree():
    """map -> odom (moving) -> base_link (moving) -> camera_optical (static), base_link -> lidar."""
    buf = TFBuffer()
    cam = make_pose(rot([0, 1, 0], 10) @ np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0.0]]), [0.2, 0, 0.1])
    lidar = make_pose(rot([0, 0, 1], 30), [0.0, 0.1, 0.4])
    add(buf, T0, cam, "base_link", "camera_optical", static=True)
    add(buf, T0, lidar, "/base_link", "lidar", static=True)  # leading slash (ROS 1) is dropped
    odom = [make_pose(rot([0, 0, 1], 5 * k), [0.1 * k, 0, 0]) for k in range(3)]
    base = [make_pose(rot([1, 0, 0.2], 3 * k), [0.5 * k, 0.2 * k, 0]) for k in range(3)]
    for k in (2, 0, 1):  # out of order on purpose
        add(buf, T0 + k * S // 10, odom[k], "map", "odom")
        add(buf, T0 + k * S // 10, base[k], "odom", "base_link")
    return buf, cam, lidar, odom, base


def test_chain_composition_and_inverse():
    buf, cam, lidar, odom, base = _tree()
    gap = S // 10
    T = buf.lookup("map", "camera_optical", T0 + S // 10, gap)
    assert np.abs(T - odom[1] @ base[1] @ cam).max() < 1e-12
    Tinv = buf.lookup("camera_optical", "map", T0 + S // 10, gap)
    assert np.abs(Tinv - invert(odom[1] @ base[1] @ cam)).max() < 1e-12
    # siblings through their common ancestor base_link; static only, so any time works
    S_ = buf.lookup("camera_optical", "lidar", 0, gap)
    assert np.abs(S_ - invert(cam) @ lidar).max() < 1e-12
    assert np.abs(buf.lookup("map", "map", T0, gap) - np.eye(4)).max() == 0


def test_each_dynamic_edge_is_interpolated_before_composing():
    buf, cam, _lidar, odom, base = _tree()
    tr_o, tr_b = PoseTrack(), PoseTrack()
    for k in range(3):
        add(tr_o, T0 + k * S // 10, odom[k])
        add(tr_b, T0 + k * S // 10, base[k])
    t = T0 + 13 * S // 100
    T = buf.lookup("map", "camera_optical", t, S // 10)
    assert np.abs(T - tr_o.at(t, S) @ tr_b.at(t, S) @ cam).max() < 1e-12
    # composing first and interpolating after would differ measurably here
    assert buf.lookup("map", "camera_optical", T0 + 3 * S, S // 10) is None


def test_time_range_is_intersection_of_moving_edges():
    buf, *_ = _tree()
    add(buf, T0 + 5 * S, make_pose(np.eye(3), [0, 0, 0]), "map", "odom")
    assert buf.time_range("map", "camera_optical") == (T0, T0 + S // 5)
    assert buf.time_range("base_link", "camera_optical") is None  # static only


def test_structural_errors():
    buf, *_ = _tree()
    with pytest.raises(TFError, match=r"frame 'camera' is not in the TF tree \(frames: .*camera_optical"):
        buf.lookup("map", "camera", T0, S)
    add(buf, T0, make_pose(np.eye(3), [0, 0, 0]), "world", "gps")
    with pytest.raises(TFError, match="not connected"):
        buf.lookup("map", "gps", T0, S)
    add(buf, T0, make_pose(np.eye(3), [0, 0, 0]), "world", "odom")  # odom gets a second parent
    with pytest.raises(TFError, match="more than one parent"):
        buf.lookup("map", "camera_optical", T0, S)
