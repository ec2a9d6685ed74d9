"""rclpy works in this environment: a PoseStamped published by one process arrives in another
over DDS with its values intact. Own ROS domain, unique topic, loopback-only discovery."""
from __future__ import annotations

import json
import os
import random
import subprocess
import sys
import uuid

PUBLISHER = r"""
import sys, time
import rclpy
from rclpy.context import Context
from geometry_msgs.msg import PoseStamped

topic, frame, seconds = sys.argv[1], sys.argv[2], float(sys.argv[3])
ctx = Context()
rclpy.init(context=ctx)
node = rclpy.create_node("acesel_smoke_pub", context=ctx)
pub = node.create_publisher(PoseStamped, topic, 10)
deadline = time.monotonic() + seconds
i = 0
while time.monotonic() < deadline:
    msg = PoseStamped()
    msg.header.frame_id = frame
    msg.header.stamp.sec = 1700000000
    msg.header.stamp.nanosec = 1000 + i
    msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = 1.25, -2.5, 3.75
    o = msg.pose.orientation
    o.w, o.x, o.y, o.z = 0.5, 0.5, -0.5, 0.5
    pub.publish(msg)
    i += 1
    time.sleep(0.05)
node.destroy_node()
rclpy.shutdown(context=ctx)
"""

SUBSCRIBER = r"""
import json, sys, time
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from geometry_msgs.msg import PoseStamped

topic, frame, seconds = sys.argv[1], sys.argv[2], float(sys.argv[3])
ctx = Context()
rclpy.init(context=ctx)
node = rclpy.create_node("acesel_smoke_sub", context=ctx)
got = []
def on_msg(msg):
    if msg.header.frame_id == frame and not got:
        p, o = msg.pose.position, msg.pose.orientation
        got.append({"frame": msg.header.frame_id, "sec": msg.header.stamp.sec,
                    "nanosec": msg.header.stamp.nanosec,
                    "position": [p.x, p.y, p.z], "orientation": [o.w, o.x, o.y, o.z]})
node.create_subscription(PoseStamped, topic, on_msg, 10)
executor = SingleThreadedExecutor(context=ctx)
executor.add_node(node)
deadline = time.monotonic() + seconds
while not got and time.monotonic() < deadline:
    executor.spin_once(timeout_sec=0.1)
print(json.dumps(got[0]) if got else "timeout", flush=True)
executor.shutdown()
node.destroy_node()
rclpy.shutdown(context=ctx)
sys.exit(0 if got else 3)
"""


def test_pose_stamped_crosses_processes(tmp_path):
    nonce = uuid.uuid4().hex[:10]
    topic, frame = f"/acesel_smoke_{nonce}", f"cam_{nonce}"
    env = dict(os.environ,
               ROS_DOMAIN_ID=str(random.SystemRandom().randint(1, 100)),
               ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               ROS_STATIC_PEERS="",
               ROS_LOG_DIR=str(tmp_path / "ros_log"))
    env.pop("ROS_LOCALHOST_ONLY", None)
    sub = subprocess.Popen([sys.executable, "-c", SUBSCRIBER, topic, frame, "45"], env=env,
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    pub = None
    try:  # late joining is fine: the publisher repeats until the subscriber has one
        pub = subprocess.Popen([sys.executable, "-c", PUBLISHER, topic, frame, "60"], env=env,
                               stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        out, err = sub.communicate(timeout=90)
        assert sub.returncode == 0, f"no message received: {out} {err}"
    finally:
        for proc in (sub, pub):
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.wait(timeout=10)
    msg = json.loads(out.strip().splitlines()[-1])
    assert msg["frame"] == frame
    assert msg["sec"] == 1700000000 and msg["nanosec"] >= 1000
    assert msg["position"] == [1.25, -2.5, 3.75]
    assert msg["orientation"] == [0.5, 0.5, -0.5, 0.5]
