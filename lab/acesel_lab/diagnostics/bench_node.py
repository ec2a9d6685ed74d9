"""Benchmark the `localizer` node over DDS (not a test).

Starts the real node (`python -m acesel_ros.ros.localizer_node`) in its own process and ROS
domain (loopback discovery only), publishes W x H mono8 images at --rate Hz (the images of an
ACE-layout folder, resized, K scaled) with camera info, and measures:
  * end-to-end latency: image header stamp (= wall time at publish) -> pose received here;
  * sustained pose rate (poses received per second after the first one);
  * the node's resident memory (VmRSS), sampled every --sample-every s and printed, so
    growth over a long run (--duration, default 10 min) is visible.
Ends with one JSON line of the summary.

    python -m acesel_lab.diagnostics.bench_node --synthetic --duration 30  # trains a tiny map first
    python -m acesel_lab.diagnostics.bench_node --map scene.acesel --scene SCENE/test --duration 600
"""
from __future__ import annotations

import argparse
import json
import os
import random
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import cv2
import numpy as np

import acesel_ros
from acesel_ros.cli.common import run_main

from .bench_stream import stop_node

# the node runs on the acesel_ros this process imports (a checkout or an install)
PRODUCT_PATH = str(Path(acesel_ros.__file__).resolve().parents[1])


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--map", help="map file (.acesel)")
    p.add_argument("--scene", help="ACE-layout folder whose images are published "
                   "(SCENE uses SCENE/test)")
    p.add_argument("--synthetic", action="store_true",
                   help="generate a synthetic scene and train a small map (the tiny test schedule) first")
    p.add_argument("--duration", type=float, default=600.0, help="seconds (default 600)")
    p.add_argument("--rate", type=float, default=30.0, help="input rate in Hz (default 30)")
    p.add_argument("--width", type=int, default=640)
    p.add_argument("--height", type=int, default=480)
    p.add_argument("--max-rate-hz", type=float, default=0.0,
                   help="node max_rate_hz (default 0 = as fast as it can)")
    p.add_argument("--min-inliers", type=int, default=None, help="node min_inliers")
    p.add_argument("--encoder", help="node encoder_path (default: the shipped encoder)")
    p.add_argument("--device", default="auto")
    p.add_argument("--image-height", type=int, default=None,
                   help="node image_height (default: the node's default)")
    p.add_argument("--sample-every", type=float, default=10.0, help="RSS sample period, s")
    p.add_argument("--startup-timeout", type=float, default=180.0)
    a = p.parse_args(argv)
    if not a.synthetic and not (a.map and a.scene):
        p.error("give --map and --scene, or --synthetic")
    return a


def synthetic_map(tmp: Path):
    from ..tiny_schedule import tiny_preset
    from acesel_ros.core.trainer import train_map
    from acesel_ros.data.ace_layout import read_ace_folder

    from ..scenes.synthetic import generate_scene

    scene = generate_scene(tmp / "scene", seed=3, n_train=40, n_test=8, height=240)
    out = tmp / "scene.acesel"
    print("training a small synthetic map ...", flush=True)
    train_map(read_ace_folder(scene, "train"), out, tiny_preset(), progress=False)
    return out, scene


def load_images(scene, width, height):
    """[(mono8 image, K)] resized to width x height (K scaled accordingly)."""
    from acesel_ros.core.frames import to_grey
    from acesel_ros.core.geometry import scale_intrinsics
    from acesel_ros.data.ace_layout import read_ace_folder
    out = []
    for f in read_ace_folder(scene, "test", require_poses=False):
        img = to_grey(f.load_image())
        h, w = img.shape
        img = cv2.resize(img, (width, height), interpolation=cv2.INTER_LINEAR)
        out.append((np.ascontiguousarray(img), scale_intrinsics(f.K, width / w, height / h)))
    if not out:
        raise SystemExit(f"no images in {scene}")
    return out


def rss_mib(pid: int) -> float:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return float("nan")


def pct(xs, q):
    return float(np.percentile(xs, q)) if xs else float("nan")


def _main(argv) -> int:
    a = parse_args(argv)
    tmpdir = tempfile.TemporaryDirectory(prefix="acesel_bench_")
    tmp = Path(tmpdir.name)
    map_path, scene = (synthetic_map(tmp) if a.synthetic else (Path(a.map), Path(a.scene)))
    images = load_images(scene, a.width, a.height)

    domain = random.SystemRandom().randint(1, 100)
    os.environ.update(ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_STATIC_PEERS="")
    os.environ.pop("ROS_LOCALHOST_ONLY", None)
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_LOG_DIR=str(tmp / "ros_log"),
               PYTHONPATH=os.pathsep.join([PRODUCT_PATH, os.environ.get("PYTHONPATH", "")]))
    ns = f"/bench{os.getpid()}"
    cmd = [sys.executable, "-m", "acesel_ros.ros.localizer_node", "--ros-args",
           "-r", f"__ns:={ns}", "-p", f"map_path:={map_path}", "-p", f"device:={a.device}",
           "-p", f"max_rate_hz:={float(a.max_rate_hz)}"]
    if a.min_inliers is not None:
        cmd += ["-p", f"min_inliers:={a.min_inliers}"]
    if a.encoder:
        cmd += ["-p", f"encoder_path:={a.encoder}"]
    if a.image_height is not None:
        cmd += ["-p", f"image_height:={a.image_height}"]
    node = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    log = []
    threading.Thread(target=lambda: [log.append(ln.rstrip()) for ln in node.stdout],
                     daemon=True).start()

    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseStamped
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import CameraInfo, Image

    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain)
    client = rclpy.create_node("acesel_bench_client", context=ctx)
    img_pub = client.create_publisher(Image, f"{ns}/image", qos_profile_sensor_data)
    info_pub = client.create_publisher(CameraInfo, f"{ns}/camera_info", qos_profile_sensor_data)
    lock = threading.Lock()
    latencies, arrivals, diag = [], [], {}

    def on_pose(msg):
        now = time.time()
        sent = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
        with lock:
            latencies.append(1e3 * (now - sent))
            arrivals.append(now)

    def on_diag(msg):
        for st in msg.status:
            if st.name.startswith(ns.strip("/") + "/"):
                with lock:
                    diag.update({kv.key: kv.value for kv in st.values})

    client.create_subscription(PoseStamped, f"{ns}/pose", on_pose, 100)
    client.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 10)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(client)

    def spin():
        while ctx.ok():
            try:
                ex.spin_once(timeout_sec=0.05)
            except Exception:  # noqa: BLE001 - shutting down
                return

    threading.Thread(target=spin, daemon=True).start()

    msgs = []
    for img, K in images:
        im = Image(height=a.height, width=a.width, encoding="mono8", step=a.width)
        im.data = img.tobytes()
        ci = CameraInfo(width=a.width, height=a.height, distortion_model="plumb_bob")
        ci.k = [float(x) for x in K.reshape(-1)]
        ci.d = [0.0] * 5
        msgs.append((im, ci))

    stop = threading.Event()
    sent_count = [0]

    def publish_loop():
        period, nxt, i = 1.0 / a.rate, time.monotonic(), 0
        while not stop.is_set():
            im, ci = msgs[i % len(msgs)]
            t = time.time()
            im.header.stamp.sec, im.header.stamp.nanosec = int(t), int((t % 1) * 1e9)
            ci.header.stamp = im.header.stamp
            info_pub.publish(ci)
            img_pub.publish(im)
            sent_count[0] += 1
            i += 1
            nxt += period
            time.sleep(max(0.0, nxt - time.monotonic()))

    rc = 0
    try:
        t_start = time.monotonic()
        while not any("ready:" in ln for ln in log):
            if node.poll() is not None or time.monotonic() - t_start > a.startup_timeout:
                print("node did not start:\n" + "\n".join(log), file=sys.stderr)
                return 1
            time.sleep(0.1)
        print(f"node up after {time.monotonic() - t_start:.1f} s (pid {node.pid}, "
              f"RSS {rss_mib(node.pid):.0f} MiB); publishing {a.width}x{a.height} mono8 at "
              f"{a.rate:g} Hz for {a.duration:g} s", flush=True)
        pub = threading.Thread(target=publish_loop, daemon=True)
        pub.start()
        while not arrivals and time.monotonic() - t_start < a.startup_timeout:
            time.sleep(0.05)
        if not arrivals:
            print("no pose received (below min_inliers?):\n" + "\n".join(log[-20:]),
                  file=sys.stderr)
            return 1
        with lock:  # measure from the first pose on (model warm-up excluded)
            latencies.clear()
            arrivals.clear()
        t0, sent0 = time.monotonic(), sent_count[0]
        rss = [(0.0, rss_mib(node.pid))]
        print(f"{'t_s':>7} {'rss_mib':>8} {'poses':>6} {'rate_hz':>8} {'lat_p50':>8} "
              f"{'lat_p95':>8} {'dropped':>8}", flush=True)
        last_t, last_n = t0, 0
        while time.monotonic() - t0 < a.duration and node.poll() is None:
            time.sleep(min(a.sample_every, max(0.0, a.duration - (time.monotonic() - t0))))
            now = time.monotonic()
            with lock:
                n, lat = len(arrivals), list(latencies)
                dropped = diag.get("dropped_stale", "?")
            rss.append((now - t0, rss_mib(node.pid)))
            print(f"{now - t0:7.1f} {rss[-1][1]:8.1f} {n:6d} {(n - last_n) / (now - last_t):8.2f}"
                  f" {pct(lat, 50):8.1f} {pct(lat, 95):8.1f} {dropped:>8}", flush=True)
            last_t, last_n = now, n
        elapsed = time.monotonic() - t0
        stop.set()
        pub.join(timeout=2)
        with lock:
            lat, n = list(latencies), len(arrivals)
        summary = {
            "duration_s": round(elapsed, 1), "input_hz": a.rate,
            "images_sent": sent_count[0] - sent0, "poses": n,
            "pose_rate_hz": round(n / elapsed, 2) if elapsed > 0 else None,
            "latency_ms_p50": round(pct(lat, 50), 1), "latency_ms_p95": round(pct(lat, 95), 1),
            "latency_ms_max": round(max(lat), 1) if lat else None,
            "rss_mib_start": round(rss[0][1], 1), "rss_mib_end": round(rss[-1][1], 1),
            "rss_mib_growth": round(rss[-1][1] - rss[0][1], 1),
            "node_diagnostics": diag, "size": f"{a.width}x{a.height}", "map": str(map_path),
        }
        print(json.dumps(summary), flush=True)
        if node.poll() is not None:
            print("node exited early:\n" + "\n".join(log[-20:]), file=sys.stderr)
            rc = 1
    finally:
        stop.set()
        stop_node(node)
        ex.shutdown(timeout_sec=1.0)
        client.destroy_node()
        rclpy.try_shutdown(context=ctx)
        tmpdir.cleanup()
    return rc


def main(argv=None) -> int:
    return run_main("bench_node", _main, argv)


if __name__ == "__main__":
    sys.exit(main())
