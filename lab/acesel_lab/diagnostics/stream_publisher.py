"""A camera driver stand-in for bench_stream: publishes a camera stream (image + camera_info,
one pair per frame under one stamp, the stamp = wall time at publish) for a while, from its
own process, and writes what it achieved as JSON.

    python -m acesel_lab.diagnostics.stream_publisher --scene SCENE --namespace /cam \
        --format rgb8 --size 640x480 --rate 15 --qos reliable --duration 60 --out pub.json

--qos reliable is ROS's default publisher QoS (reliable, keep last 10), which many camera
drivers keep; best_effort is sensor data (keep last 5). --format jpeg publishes
sensor_msgs/CompressedImage on <namespace>/image/compressed (quality 90). Frames published in
the first --warmup seconds are not counted.
"""
from __future__ import annotations

import argparse
import json
import sys
import time

import cv2
import numpy as np

FORMATS = ("rgb8", "bgr8", "mono8", "jpeg")


def parse_size(text: str) -> tuple[int, int]:
    w, _, h = text.partition("x")
    return int(w), int(h)


def frames(scene: str, fmt: str, width: int, height: int):
    """[(payload bytes, K)] of the scene's test images at width x height in `fmt`."""
    from acesel_ros.core.geometry import scale_intrinsics
    from acesel_ros.data.ace_layout import read_ace_folder
    out = []
    for f in read_ace_folder(scene, "test", require_poses=False):
        rgb = f.load_image()
        if rgb.ndim == 2:
            rgb = cv2.cvtColor(rgb, cv2.COLOR_GRAY2RGB)
        h, w = rgb.shape[:2]
        img = cv2.resize(rgb, (width, height), interpolation=cv2.INTER_LINEAR)
        K = scale_intrinsics(f.K, width / w, height / h)
        if fmt == "bgr8":
            data = cv2.cvtColor(img, cv2.COLOR_RGB2BGR).tobytes()
        elif fmt == "mono8":
            data = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY).tobytes()
        elif fmt == "jpeg":
            ok, buf = cv2.imencode(".jpg", cv2.cvtColor(img, cv2.COLOR_RGB2BGR),
                                   [cv2.IMWRITE_JPEG_QUALITY, 90])
            data = buf.tobytes()
        else:
            data = np.ascontiguousarray(img).tobytes()
        out.append((data, K))
    if not out:
        raise SystemExit(f"stream_publisher: no test images in {scene}")
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scene", required=True)
    p.add_argument("--namespace", required=True)
    p.add_argument("--format", choices=FORMATS, default="rgb8")
    p.add_argument("--size", default="640x480")
    p.add_argument("--rate", type=float, default=15.0)
    p.add_argument("--qos", choices=("reliable", "best_effort"), default="reliable")
    p.add_argument("--duration", type=float, default=60.0)
    p.add_argument("--warmup", type=float, default=3.0)
    p.add_argument("--wait-subscriber", type=float, default=20.0,
                   help="seconds to wait for a subscriber (0: start at once)")
    p.add_argument("--out", required=True)
    a = p.parse_args(argv)
    width, height = parse_size(a.size)
    payloads = frames(a.scene, a.format, width, height)

    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
    from sensor_msgs.msg import CameraInfo, CompressedImage, Image

    rclpy.init()
    node = rclpy.create_node("acesel_stream_publisher")
    qos = (QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE) if a.qos == "reliable"
           else qos_profile_sensor_data)
    ns = a.namespace.rstrip("/")
    if a.format == "jpeg":
        img_pub = node.create_publisher(CompressedImage, f"{ns}/image/compressed", qos)
    else:
        img_pub = node.create_publisher(Image, f"{ns}/image", qos)
    info_pub = node.create_publisher(CameraInfo, f"{ns}/camera_info", qos)
    msgs = []
    for data, K in payloads:
        if a.format == "jpeg":
            m = CompressedImage(format="jpeg")
        else:
            ch = 1 if a.format == "mono8" else 3
            m = Image(height=height, width=width, encoding=a.format, step=width * ch)
        m.data = data
        m.header.frame_id = "camera_optical"
        ci = CameraInfo(width=width, height=height, distortion_model="plumb_bob")
        ci.header.frame_id = "camera_optical"
        ci.k = [float(x) for x in K.reshape(-1)]
        ci.d = [0.0] * 5
        msgs.append((m, ci))

    deadline = time.monotonic() + a.wait_subscriber
    while a.wait_subscriber and img_pub.get_subscription_count() == 0 \
            and time.monotonic() < deadline:
        time.sleep(0.05)
    matched = img_pub.get_subscription_count()

    period = 1.0 / a.rate
    t_begin = time.monotonic()
    counting_from = t_begin + a.warmup
    end = counting_from + a.duration
    nxt, i, sent, call_ms, first_stamp, last_stamp = t_begin, 0, 0, [], None, None
    while True:
        now = time.monotonic()
        if now >= end:
            break
        m, ci = msgs[i % len(msgs)]
        t = time.time()
        m.header.stamp.sec, m.header.stamp.nanosec = int(t), int((t % 1) * 1e9)
        ci.header.stamp = m.header.stamp
        c0 = time.perf_counter()
        info_pub.publish(ci)
        img_pub.publish(m)
        c1 = time.perf_counter()
        if now >= counting_from:
            sent += 1
            call_ms.append(1e3 * (c1 - c0))
            first_stamp = t if first_stamp is None else first_stamp
            last_stamp = t
        i += 1
        nxt += period
        time.sleep(max(0.0, nxt - time.monotonic()))
    elapsed = max(time.monotonic() - counting_from, 1e-9)
    calls = np.asarray(call_ms) if call_ms else np.zeros(1)
    result = {
        "sent": sent, "seconds": round(elapsed, 2), "achieved_hz": round(sent / elapsed, 2),
        "target_hz": a.rate, "publish_ms_p50": round(float(np.percentile(calls, 50)), 3),
        "publish_ms_p95": round(float(np.percentile(calls, 95)), 3),
        "publish_ms_max": round(float(calls.max()), 3), "bytes": len(msgs[0][0].data),
        "first_stamp": first_stamp, "last_stamp": last_stamp,
        "subscribers_at_start": matched,
    }
    with open(a.out, "w") as f:
        json.dump(result, f)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
