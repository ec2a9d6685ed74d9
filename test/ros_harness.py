"""Helpers for tests that run the localizer node in a subprocess and talk to it over DDS.

One ROS domain per test run (random), loopback-only discovery, a unique namespace per test.
The test side has its own rclpy Context spun on a background thread.
"""
from __future__ import annotations

import contextlib
import os
import random
import signal
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DOMAIN_ID = random.SystemRandom().randint(1, 100)

# discovery stays on this machine (the test side reads these at rclpy init)
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ["ROS_STATIC_PEERS"] = ""
os.environ.pop("ROS_LOCALHOST_ONLY", None)


def node_env(log_dir, **extra) -> dict:
    env = dict(os.environ, ROS_DOMAIN_ID=str(DOMAIN_ID), ROS_LOG_DIR=str(log_dir),
               PYTHONUNBUFFERED="1", RCUTILS_COLORIZED_OUTPUT="0")
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")])
    env.update({k: str(v) for k, v in extra.items()})
    return env


def unique_namespace() -> str:
    return "/t" + uuid.uuid4().hex[:10]


def wait_until(pred, timeout: float, poll: float = 0.02) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(poll)
    return bool(pred())


class NodeProcess:
    """A node subprocess whose merged stdout/stderr is collected line by line."""

    def __init__(self, cmd, env):
        self.proc = subprocess.Popen(cmd, env=env, cwd=ROOT, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True)
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self):
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))

    @property
    def log(self) -> str:
        return "\n".join(self.lines)

    def wait_log(self, text: str, timeout: float = 10.0) -> bool:
        """Until `text` is in the output; False on timeout or once the process has ended
        without printing it."""
        def seen_or_dead():
            return text in self.log or (self.proc.poll() is not None
                                        and not self._reader.is_alive())
        wait_until(seen_or_dead, timeout)
        return text in self.log

    def interrupt(self, timeout: float = 5.0):
        """SIGINT; returns (exit code or None if still running after timeout, seconds)."""
        t0 = time.monotonic()
        self.proc.send_signal(signal.SIGINT)
        try:
            rc = self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            rc = None
        return rc, time.monotonic() - t0

    def stop(self):
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(timeout=10)
        self._reader.join(timeout=5)


def launch_fake_node(tmp_path, namespace: str, params: dict, remaps=(), **env) -> NodeProcess:
    """test/fake_localizer_node.py in `namespace` with -p NAME:=VALUE for each param."""
    args = [sys.executable, str(ROOT / "test" / "fake_localizer_node.py"), "--ros-args",
            "-r", f"__ns:={namespace}"]
    for k, v in params.items():
        args += ["-p", f"{k}:={_param_text(v)}"]
    for r in remaps:
        args += ["-r", r]
    return NodeProcess(args, node_env(tmp_path / "ros_log", **env))


@contextlib.contextmanager
def running(tmp_path, params=None, remaps=(), compressed=False, image_topic=None,
            reliable=False, override=None, **env):
    """The fake node (launch_fake_node) in a new namespace with a Client beside it, once the
    node is ready and subscribed to the client's topics: yields (process, client).
    `reliable`: the client publishes reliable; `override`: the node gets the QoS override
    qos_overrides.<ns>/image.subscription.reliability."""
    ns = unique_namespace()
    p = {"map_path": "unused-by-the-fake.acesel", "max_rate_hz": 0.0}
    p.update(params or {})
    if override:  # ROS's QoS override of the image subscription's reliability
        p[f"qos_overrides.{ns}/image.subscription.reliability"] = override
    proc = launch_fake_node(tmp_path, ns, p, remaps=remaps, **env)
    client = None
    try:
        client = Client(ns, image_topic=image_topic and f"{ns}/{image_topic}",
                        compressed=compressed, reliable=reliable)
        assert proc.wait_log("ready:", 60), f"node did not start:\n{proc.log}"
        assert client.wait_subscribers(15), f"node never subscribed:\n{proc.log}"
        yield proc, client
    finally:
        if client is not None:
            client.close()
        proc.stop()


def last_diag_values(client) -> dict:
    with client.lock:
        st = client.diagnostics[-1] if client.diagnostics else None
    return {} if st is None else {kv.key: kv.value for kv in st.values}


def _param_text(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (list, tuple)):
        return "[" + ",".join(repr(float(x)) for x in v) + "]"
    return str(v)


# ----- messages -----
def stamp(sec: int, nanosec: int = 0):
    from builtin_interfaces.msg import Time
    return Time(sec=int(sec), nanosec=int(nanosec))


def image_msg(arr: np.ndarray, encoding: str, t, step: int | None = None,
              bigendian: bool = False, data: bytes | None = None, frame_id="camera_optical"):
    from sensor_msgs.msg import Image
    arr = np.ascontiguousarray(arr)
    h, w = arr.shape[:2]
    row = arr.strides[0] if arr.size else 0
    msg = Image(height=h, width=w, encoding=encoding, is_bigendian=int(bigendian))
    msg.header.stamp, msg.header.frame_id = t, frame_id
    msg.step = row if step is None else step
    if data is None:
        rows = arr.reshape(h, -1).view(np.uint8) if arr.size else arr.reshape(h, 0)
        if step is not None and step > row:
            rows = np.pad(rows, ((0, 0), (0, step - row)))
        data = rows.tobytes()
    msg.data = data
    return msg


def camera_info_msg(K, width: int, height: int, d=(), model: str = "plumb_bob",
                    frame_id="camera_optical"):
    from sensor_msgs.msg import CameraInfo
    msg = CameraInfo(width=width, height=height, distortion_model=model)
    msg.header.frame_id = frame_id
    msg.k = [float(x) for x in np.asarray(K, dtype=np.float64).reshape(-1)]
    msg.d = [float(x) for x in d]
    return msg


def grey(value0: int, value1: int, h: int = 48, w: int = 64) -> np.ndarray:
    """Grey test image: pixel (0,0) = value0 (the fake's inlier count), (0,1) = value1."""
    img = np.full((h, w), 100, np.uint8)
    img[0, 0], img[0, 1] = value0, value1
    return img


_TRANSITION_GOAL = {"configure": "inactive", "activate": "active", "deactivate": "inactive",
                    "cleanup": "unconfigured", "shutdown": "finalized"}


class _Resending:
    """A service call sent again every `resend_s` seconds until one send is answered."""

    def __init__(self, cli, request, resend_s: float | None):
        self._cli, self._request, self._resend_s = cli, request, resend_s
        self._futures = [cli.call_async(request)]
        self._sent = time.monotonic()

    def done(self) -> bool:
        if any(f.done() for f in self._futures):
            return True
        if self._resend_s is not None and time.monotonic() - self._sent >= self._resend_s:
            self._futures.append(self._cli.call_async(self._request))
            self._sent = time.monotonic()
        return False

    def result(self):
        return next(f.result() for f in self._futures if f.done())


class Client:
    """Test-side ROS node: publishes to the node under test, records what it publishes."""

    def __init__(self, namespace: str, image_topic: str | None = None,
                 compressed: bool = False, reliable: bool = False):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import (DurabilityPolicy, QoSProfile, ReliabilityPolicy,
                               qos_profile_sensor_data)
        from sensor_msgs.msg import CameraInfo, CompressedImage, Image

        self._rclpy = rclpy
        self.ctx = Context()
        rclpy.init(context=self.ctx, domain_id=DOMAIN_ID)
        self.node = rclpy.create_node("acesel_test_client_" + uuid.uuid4().hex[:6],
                                      context=self.ctx)
        self.ns = namespace
        self.lock = threading.Lock()
        self._services = {}
        self.poses, self.poses_cov, self.diagnostics, self.initialposes = [], [], [], []
        img_topic = image_topic or f"{namespace}/image"
        # reliable: ROS's default publisher QoS (reliable, keep last 10), as many camera
        # drivers keep; else sensor data (best effort)
        pub_qos = (QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE) if reliable
                   else qos_profile_sensor_data)
        if compressed:
            self.image_pub = self.node.create_publisher(
                CompressedImage, img_topic + "/compressed", pub_qos)
        else:
            self.image_pub = self.node.create_publisher(Image, img_topic, pub_qos)
        self.info_pub = self.node.create_publisher(CameraInfo, f"{namespace}/camera_info",
                                                   pub_qos)
        self.node.create_subscription(PoseStamped, f"{namespace}/pose",
                                      self._rec(self.poses), 50)
        self.node.create_subscription(PoseWithCovarianceStamped,
                                      f"{namespace}/pose_with_covariance",
                                      self._rec(self.poses_cov), 50)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 50)
        # what AMCL subscribes with: relative name, reliable, volatile
        self.node.create_subscription(
            PoseWithCovarianceStamped, f"{namespace}/initialpose", self._rec(self.initialposes),
            QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE))
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        self._spin = threading.Thread(target=self._spin_loop, daemon=True)
        self._spin.start()

    def _spin_loop(self):
        while self.ctx.ok():
            try:
                self.executor.spin_once(timeout_sec=0.05)
            except Exception:  # context shut down under us
                return

    def _rec(self, sink):
        def cb(msg):
            with self.lock:
                sink.append(msg)
        return cb

    def _on_diag(self, msg):
        for st in msg.status:
            if st.name.startswith(self.ns.strip("/") + "/"):
                with self.lock:
                    self.diagnostics.append(st)

    def stamps_ns(self, which=None) -> list[int]:
        from acesel_ros.io.stamp import stamp_to_ns
        with self.lock:
            return [stamp_to_ns(m.header.stamp) for m in (self.poses if which is None else which)]

    def publish_until(self, msgs, pred, timeout: float, period: float = 0.1) -> bool:
        """Publish msgs (camera info / image) every period until pred() or timeout."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for pub, m in msgs:
                pub.publish(m)
            if wait_until(pred, period):
                return True
        return bool(pred())

    def wait_subscribers(self, timeout: float = 15.0) -> bool:
        """Until the node under test subscribes to our image and camera_info topics."""
        return wait_until(lambda: self.image_pub.get_subscription_count() > 0
                          and self.info_pub.get_subscription_count() > 0, timeout)

    # Services. A DDS server answers only once it has matched this client's reply reader; Fast
    # DDS waits 100 ms for that and then drops the answer ("client will not receive response").
    # On two busy cores the first call on a new client can lose its answer so. Clients are kept
    # per service, and a request with no answer after `resend_s` is sent again; the lifecycle
    # transitions, which are not idempotent, are checked against the node's state instead.
    def _service(self, srv_type, name: str, timeout: float):
        key = (srv_type, name)
        cli = self._services.get(key)
        if cli is None:
            cli = self._services[key] = self.node.create_client(srv_type, name)
        return cli if cli.wait_for_service(timeout_sec=timeout) else None

    def call(self, srv_type, name: str, request, timeout: float = 10.0,
             resend_s: float | None = 2.0):
        """Call a service of the node under test; None if it is not there or no answer.
        `resend_s`: send the request again after so many seconds without an answer (None:
        once only)."""
        future = self.call_async(srv_type, name, request, timeout, resend_s, must=False)
        if future is None:
            return None
        wait_until(future.done, timeout)
        return future.result() if future.done() else None

    def call_async(self, srv_type, name: str, request, timeout: float = 10.0,
                   resend_s: float | None = 3.0, must: bool = True):
        """Start a service call; a future-like object with done() and result(), answered by
        the first of the sends to be answered."""
        cli = self._service(srv_type, name, timeout)
        if cli is None:
            assert not must, f"no service {name}"
            return None
        return _Resending(cli, request, resend_s)

    def lifecycle_state(self, node: str, timeout: float = 10.0) -> str | None:
        """Label of `node`'s lifecycle state (lifecycle_msgs/srv/GetState), None if no answer."""
        from lifecycle_msgs.srv import GetState
        r = self.call(GetState, f"{node}/get_state", GetState.Request(), timeout)
        return None if r is None else r.current_state.label

    def change_state(self, node: str, transition: str, timeout: float = 30.0) -> bool | None:
        """lifecycle_msgs/srv/ChangeState by transition label ('configure', 'activate', ...):
        the response's success, None if no answer. An answer lost in discovery is told from a
        slow transition by the node's state: reached (True), still in transition (wait), or
        unchanged (the request is sent again: a refused transition is refused again)."""
        from lifecycle_msgs.msg import Transition
        from lifecycle_msgs.srv import ChangeState
        req = ChangeState.Request(transition=Transition(label=transition))
        name = f"{node}/change_state"
        deadline = time.monotonic() + timeout
        sends = [self.call_async(ChangeState, name, req, timeout, resend_s=None, must=False)]
        if sends[0] is None:
            return None

        def answered():
            return next((f.result().success for f in sends if f.done()), None)

        while time.monotonic() < deadline:
            if wait_until(lambda: answered() is not None, min(2.0, deadline - time.monotonic())):
                return answered()
            state = self.lifecycle_state(node, max(deadline - time.monotonic(), 0.1))
            if answered() is not None:  # it came while the state was read
                return answered()
            if state == _TRANSITION_GOAL.get(transition):
                return True
            if state is not None and not state.endswith("ing"):  # never arrived: again
                again = self.call_async(ChangeState, name, req, timeout, resend_s=None, must=False)
                if again is not None:
                    sends.append(again)
        return answered()

    def set_parameters(self, node: str, timeout: float = 10.0, **values):
        """rcl_interfaces SetParameters; the list of SetParametersResult."""
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter
        req = SetParameters.Request(parameters=[Parameter(k, value=v).to_parameter_msg()
                                                for k, v in values.items()])
        r = self.call(SetParameters, f"{node}/set_parameters", req, timeout)
        return None if r is None else list(r.results)

    def close(self):
        try:
            self.executor.shutdown(timeout_sec=1.0)
            self.node.destroy_node()
        finally:
            self._rclpy.try_shutdown(context=self.ctx)
            self._spin.join(timeout=2)
