"""The node's input transport over real DDS (the product node with the fake engine,
test/fake_localizer_node.py): image_qos auto follows the publishers' QoS, QoS overrides win,
lost frames are counted and warned about, and ~/debug_image shows the verdict."""
from __future__ import annotations

import threading

import numpy as np

from acesel_ros.io.stamp import stamp_to_ns

from ros_harness import (camera_info_msg, grey, image_msg, last_diag_values, running, stamp,
                         wait_until)

K = np.array([[50.0, 0, 32.0], [0, 50.0, 24.0], [0, 0, 1]])
W, H = 64, 48


def _qos(client, key="image_qos", timeout=8.0, want=""):
    """The node's reported QoS of an input once it starts with `want`."""
    wait_until(lambda: last_diag_values(client).get(key, "").startswith(want), timeout)
    return last_diag_values(client).get(key, "")


def test_auto_subscribes_reliable_to_a_reliable_publisher(tmp_path):
    with running(tmp_path, reliable=True) as (proc, client):
        got = _qos(client, want="reliable")
        assert got.startswith("reliable, keep_last 10 (auto: 1 publisher, all reliable)"), got
        assert _qos(client, "camera_info_qos", want="reliable").startswith("reliable"), \
            last_diag_values(client)
        # reliable from the start where the publisher was known at activation, else a switch
        assert proc.wait_log("ready:", 1)
        ready = next(ln for ln in proc.lines if "ready:" in ln)
        assert "QoS image reliable" in ready or proc.wait_log("now subscribed reliable", 5), \
            proc.log
        # and frames still flow after the switch (sent again until the new subscription has
        # matched: a reliable, volatile sample sent before that is not for it)
        t = stamp(300)
        msgs = [(client.info_pub, camera_info_msg(K, W, H)),
                (client.image_pub, image_msg(grey(150, 3), "mono8", t))]
        assert client.publish_until(msgs, lambda: stamp_to_ns(t) in client.stamps_ns(), 10,
                                    period=0.5), proc.log


def test_auto_stays_best_effort_for_a_best_effort_publisher(tmp_path):
    with running(tmp_path) as (proc, client):
        assert wait_until(lambda: "image_qos" in last_diag_values(client), 5)
        assert proc.wait_log("ready:", 1)
        ready = next(ln for ln in proc.lines if "ready:" in ln)
        # best effort from the start, whether the publisher was known at activation or not
        assert ("QoS image best_effort, keep_last 10 (auto: no publisher yet)" in ready
                or "QoS image best_effort, keep_last 10 (auto: 1 publisher, 1 best effort)"
                in ready), ready
        # the same QoS once the publisher is there, and the reason says so
        assert wait_until(lambda: last_diag_values(client)["image_qos"] == (
            "best_effort, keep_last 10 (auto: 1 publisher, 1 best effort)"), 5), \
            last_diag_values(client)
        assert "now subscribed" not in proc.log, proc.log


def test_fixed_reliable_and_a_qos_override_that_wins(tmp_path):
    with running(tmp_path, {"image_qos": "reliable"}, reliable=True) as (proc, client):
        assert _qos(client, want="reliable").startswith("reliable, keep_last 10 (image_qos "
                                                        "reliable)")
    # the override: best effort although image_qos says reliable (the node's topic is
    # namespaced, so the parameter names the resolved topic)
    with running(tmp_path, {"image_qos": "reliable"}, reliable=True,
                 override="best_effort") as (proc, client):
        got = _qos(client, want="best_effort")
        assert got == "best_effort, keep_last 10 (qos_overrides)", got
        assert _qos(client, "camera_info_qos", want="reliable").startswith("reliable")


def test_frames_lost_in_transport_are_counted_and_warned(tmp_path):
    """camera_info for every frame, the image for one in three: the node counts the other
    two as lost in transport and names the remedies."""
    with running(tmp_path) as (proc, client):
        stop = threading.Event()

        def stream():
            for i in range(60):
                if stop.is_set():
                    return
                t = stamp(1000 + i)
                info = camera_info_msg(K, W, H)
                info.header.stamp = t
                client.info_pub.publish(info)
                if i % 3 == 0:
                    client.image_pub.publish(image_msg(grey(150, 1), "mono8", t))
                stop.wait(0.1)

        th = threading.Thread(target=stream)
        th.start()
        try:
            assert proc.wait_log("lost in transport", 12), proc.log
            th.join(10)
        finally:
            stop.set()
            th.join()
        line = next(ln for ln in proc.lines if "lost in transport" in ln)
        assert "image_qos" in line and "image_transport:=compressed" in line, line
        assert "fastdds_shm.xml" in line and "LARGE_DATA" in line, line
        assert wait_until(lambda: int(last_diag_values(client).get(
            "images_lost_in_transport", 0)) >= 30, 5), last_diag_values(client)
        values = last_diag_values(client)
        lost, received = int(values["images_lost_in_transport"]), int(values["images_received"])
        assert lost <= 40 and 15 <= received <= 21, values  # 40 withheld, 20 sent
        assert float(values["camera_info_rate_hz"]) > 2 * float(values["input_rate_hz"]) \
            or int(values["images_received"]) <= 21, values


def test_debug_image_shows_the_verdict(tmp_path):
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Image
    with running(tmp_path, {"min_inliers": 100}) as (proc, client):
        got = []
        client.node.create_subscription(
            Image, f"{client.ns}/localizer/debug_image", lambda m: got.append(m),
            QoSProfile(depth=5, reliability=ReliabilityPolicy.RELIABLE))
        msgs = [(client.info_pub, camera_info_msg(K, W, H)),
                (client.image_pub, image_msg(grey(150, 2), "mono8", stamp(40)))]
        assert client.publish_until(msgs, lambda: any(m.header.stamp.sec == 40 for m in got),
                                    10), proc.log
        published = next(m for m in got if m.header.stamp.sec == 40)
        assert (published.width, published.height, published.encoding) == (W, H, "rgb8")
        assert published.header.frame_id == "camera_optical"
        low = [(client.info_pub, camera_info_msg(K, W, H)),
               (client.image_pub, image_msg(grey(60, 2), "mono8", stamp(41)))]
        assert client.publish_until(low, lambda: any(m.header.stamp.sec == 41 for m in got),
                                    10), proc.log
        refused = next(m for m in got if m.header.stamp.sec == 41)

        def band_colour(m):
            img = np.frombuffer(bytes(m.data), np.uint8).reshape(m.height, m.width, 3)
            text = img[:20].reshape(-1, 3).astype(int)
            return text[:, 1].max() - text[:, 0].max()  # green minus red of the text

        assert band_colour(published) > 100 and band_colour(refused) < -100


def test_the_spin_loop_survives_a_subscription_destroyed_while_it_builds_the_wait_set():
    """rclpy raises InvalidHandle from spin_once when a callback destroyed a subscription
    (the inputs following the publishers' QoS) while the spinning thread added it to the next
    wait set; the node's process must go on spinning, not exit."""
    from rclpy.exceptions import InvalidHandle

    from acesel_ros.ros.process import spin_until_finalized

    class Node:
        finalized = False

    class Executor:
        def __init__(self):
            self.calls = 0

        def spin_once(self, timeout_sec):
            self.calls += 1
            if self.calls in (2, 3):
                raise InvalidHandle("cannot use Destroyable because destruction was requested")
            if self.calls == 6:
                node.finalized = True

    node, ex = Node(), Executor()
    spin_until_finalized(ex, node, lambda: True)
    assert ex.calls == 6 and node.finalized
