"""`initialpose` on request through `~/relocalize` (std_srvs/Trigger), over DDS: relative name,
reliable + volatile (what AMCL subscribes with), the base frame's pose, sent for the next pose
that passes the gate. The node under test is test/fake_localizer_node.py (inliers = pixel
(0, 0), pose translation (pixel (0, 1), fx, cx))."""
from __future__ import annotations

import contextlib
import re
import threading
import time
import uuid

import numpy as np
from geometry_msgs.msg import PoseWithCovarianceStamped
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_srvs.srv import Trigger

from acesel_ros.core.geometry import invert, make_pose, quat_to_rotmat
from acesel_ros.io.pose import pose_to_matrix
from acesel_ros.io.stamp import stamp_to_ns

from fake_localizer_node import FAKE_R
from ros_harness import (Client, camera_info_msg, grey, image_msg, launch_fake_node, stamp,
                         unique_namespace, wait_until)

K = np.array([[50.0, 0, 32.0], [0, 50.0, 24.0], [0, 0, 1]])
W, H = 64, 48
C2B = [0.2, 0.0, 1.0, 0.5, -0.5, 0.5, -0.5]  # optical frame looking along base +x
AMCL_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


@contextlib.contextmanager
def running(tmp_path, params, ns=None):
    ns = ns or unique_namespace()
    p = {"map_path": "unused-by-the-fake.acesel", "max_rate_hz": 0.0, "base_frame": "base_link",
         "camera_to_base": C2B, **params}
    proc = launch_fake_node(tmp_path, ns, p)
    client = None
    try:
        client = Client(ns)
        assert proc.wait_log("ready:", 60), proc.log
        assert client.wait_subscribers(15), proc.log
        yield proc, client, f"{ns}/localizer/relocalize"
    finally:
        if client is not None:
            client.close()
        proc.stop()


@contextlib.contextmanager
def streaming(client, inliers, value1=9, period=0.05):
    """Publish camera info + images (stamps counting up) on a thread while inside."""
    stop = threading.Event()

    def loop():
        i = 0
        while not stop.is_set():
            client.info_pub.publish(camera_info_msg(K, W, H))
            client.image_pub.publish(image_msg(grey(inliers, value1), "mono8", stamp(500, i)))
            i += 1
            stop.wait(period)

    t = threading.Thread(target=loop, daemon=True)
    t.start()
    try:
        yield
    finally:
        stop.set()
        t.join(2)


def trigger(client, name, timeout=15.0):
    # sent again after 6 s without an answer: longer than the node's default 5-s wait for a pose
    fut = client.call_async(Trigger, name, Trigger.Request(), resend_s=6.0)
    assert wait_until(fut.done, timeout), "no answer from ~/relocalize"
    return fut.result()


def expected_base_pose(x):
    T_map_cam = make_pose(FAKE_R, [float(x), 50.0, 32.0])
    return T_map_cam @ invert(make_pose(quat_to_rotmat(C2B[3:]), C2B[:3]))


def test_trigger_publishes_the_next_gated_base_pose_to_a_late_volatile_subscriber(tmp_path):
    with running(tmp_path, {"min_inliers": 120}) as (proc, client, srv):
        with streaming(client, inliers=150, value1=9):
            assert wait_until(lambda: len(client.poses) >= 3, 15), proc.log
            time.sleep(0.5)
            assert client.initialposes == []  # only on request (publish_initialpose false)
            # a volatile subscriber created now, long after the node started
            late = []
            sub = client.node.create_subscription(PoseWithCovarianceStamped,
                                                  f"{client.ns}/initialpose", late.append,
                                                  AMCL_QOS)
            assert wait_until(lambda: sub.get_publisher_count() > 0, 10)
            t0 = time.monotonic()
            r = trigger(client, srv)
            took = time.monotonic() - t0
        assert r.success is True, r.message
        assert "150 inliers" in r.message and "base_link" in r.message
        assert took < 5.0
        assert wait_until(lambda: len(late) == 1, 5), proc.log
        msg = late[0]
        assert msg.header.frame_id == "map"
        np.testing.assert_allclose(pose_to_matrix(msg.pose.pose), expected_base_pose(9),
                                   atol=1e-9)
        # the same stamp as a published pose: it is one of the node's poses, not a new one
        assert stamp_to_ns(msg.header.stamp) in client.stamps_ns(client.poses_cov)
        time.sleep(0.5)
        assert len(late) == 1  # one trigger, one initialpose


def test_relative_name_follows_the_namespace(tmp_path):
    import rclpy
    ns = "/robot_" + uuid.uuid4().hex[:8]
    with running(tmp_path, {}, ns=ns) as (proc, client, srv):
        # a node living in the same namespace subscribes the relative name, as AMCL does
        amcl_like = rclpy.create_node("amcl_like", namespace=ns, context=client.ctx)
        got = []
        amcl_like.create_subscription(PoseWithCovarianceStamped, "initialpose", got.append,
                                      AMCL_QOS)
        client.executor.add_node(amcl_like)
        try:
            with streaming(client, inliers=200, value1=4):
                r = trigger(client, srv)
            assert r.success, r.message
            assert wait_until(lambda: len(got) == 1, 5), proc.log
            np.testing.assert_allclose(pose_to_matrix(got[0].pose.pose), expected_base_pose(4),
                                       atol=1e-9)
            assert srv == f"{ns}/localizer/relocalize"
        finally:
            client.executor.remove_node(amcl_like)
            amcl_like.destroy_node()


def test_trigger_without_images_answers_not_found_within_the_timeout(tmp_path):
    with running(tmp_path, {"relocalize_timeout_s": 1.0}) as (proc, client, srv):
        t0 = time.monotonic()
        r = trigger(client, srv)
        took = time.monotonic() - t0
        assert r.success is False
        assert r.message.startswith("no pose passed the gate within 1 s"), r.message
        assert "0 image(s) localized meanwhile" in r.message
        assert 0.9 <= took < 4.0, took
        # frames below the bar do not count as found either; the reason says why
        with streaming(client, inliers=50):
            r = trigger(client, srv)
        assert r.success is False and "inliers < min_inliers 100" in r.message, r.message
        # images kept being taken in while the request waited: the executor was not blocked
        n = int(re.search(r"\((\d+) image\(s\) localized meanwhile", r.message).group(1))
        assert n >= 3, r.message
        assert client.initialposes == []


def test_trigger_while_inactive_or_without_base_frame_fails_with_a_reason(tmp_path):
    ns = unique_namespace()
    proc = launch_fake_node(tmp_path, ns, {"map_path": "unused-by-the-fake.acesel",
                                           "autostart": False})
    client = None
    try:
        client = Client(ns)
        assert proc.wait_log("waiting for a lifecycle manager", 60), proc.log
        srv = f"{ns}/localizer/relocalize"
        r = trigger(client, srv)
        assert r.success is False
        assert r.message == ("not relocalizing: the node is unconfigured, not active "
                             "(configure and activate it first)")
        node = f"{ns}/localizer"
        assert client.change_state(node, "configure") is True
        r = trigger(client, srv)
        assert r.success is False and "the node is inactive, not active" in r.message
        assert client.change_state(node, "activate") is True
        r = trigger(client, srv)  # active, but no base_frame: initialpose cannot be made
        assert r.success is False and "set base_frame and camera_to_base" in r.message
        # publish_initialpose without base_frame is refused, not warned about
        results = client.set_parameters(node, publish_initialpose=True)
        assert results[0].successful is False
        assert "publish_initialpose needs base_frame" in results[0].reason
        assert proc.proc.poll() is None and "Traceback" not in proc.log
    finally:
        if client is not None:
            client.close()
        proc.stop()


def test_publish_initialpose_without_base_frame_fails_configure(tmp_path):
    ns = unique_namespace()
    proc = launch_fake_node(tmp_path, ns, {"map_path": "unused-by-the-fake.acesel",
                                           "autostart": False, "publish_initialpose": True})
    client = None
    try:
        client = Client(ns)
        assert proc.wait_log("waiting for a lifecycle manager", 60), proc.log
        assert client.change_state(f"{ns}/localizer", "configure") is False
        assert proc.wait_log("configure failed: parameter publish_initialpose needs "
                             "base_frame", 5), proc.log
        assert client.lifecycle_state(f"{ns}/localizer") == "unconfigured"
    finally:
        if client is not None:
            client.close()
        proc.stop()
