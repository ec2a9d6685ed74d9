"""The localizer as a managed node, driven over DDS from this process with
lifecycle_msgs/srv/ChangeState and GetState (what nav2_lifecycle_manager does). The node runs
in a subprocess (test/fake_localizer_node.py: the product node with a fake engine), with
autostart false, and stays up through failed and refused transitions.

What DDS cannot show (the model being released, a transition that raises and the error
processing after it) is checked on a node in this process, driven by its trigger_* calls."""
from __future__ import annotations

import contextlib
import gc
import subprocess
import sys
import time
import weakref

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.context import Context
from rclpy.lifecycle import TransitionCallbackReturn
from rclpy.parameter import Parameter

from acesel_ros.io.stamp import stamp_to_ns
from acesel_ros.ros.localizer_node import LocalizerNode

from fake_localizer_node import FAKE_MAP_MAGIC, FakeLocalizer
from ros_harness import (DOMAIN_ID, ROOT, Client, NodeProcess, camera_info_msg, grey, image_msg,
                         launch_fake_node, node_env, stamp, unique_namespace, wait_until)

SUCCESS, ERROR = TransitionCallbackReturn.SUCCESS, TransitionCallbackReturn.ERROR

K = np.array([[50.0, 0, 32.0], [0, 50.0, 24.0], [0, 0, 1]])
W, H = 64, 48


@contextlib.contextmanager
def managed(tmp_path, params):
    ns = unique_namespace()
    proc = launch_fake_node(tmp_path, ns, {"autostart": False, "max_rate_hz": 0.0, **params})
    client = None
    try:
        client = Client(ns)
        assert proc.wait_log("waiting for a lifecycle manager", 60), proc.log
        yield proc, client, f"{ns}/localizer"
    finally:
        if client is not None:
            client.close()
        proc.stop()


def send_until_pose(client, t, timeout=15.0):
    img = image_msg(grey(150, 5), "mono8", t)
    want = stamp_to_ns(t)
    return client.publish_until([(client.info_pub, camera_info_msg(K, W, H)),
                                 (client.image_pub, img)],
                                lambda: want in client.stamps_ns(), timeout, period=0.2)


def subscribed(client) -> bool:
    return (client.image_pub.get_subscription_count() > 0
            and client.info_pub.get_subscription_count() > 0)


def test_failed_configure_on_a_bad_map_then_configure_after_fixing_map_path(tmp_path):
    bad = tmp_path / "corrupt.acesel"
    bad.write_bytes(b"\x00\x01 not a map" * 8)
    good = tmp_path / "good.acesel"
    good.write_bytes(FAKE_MAP_MAGIC + b" weights")
    with managed(tmp_path, {"map_path": str(bad)}) as (proc, client, node):
        assert client.lifecycle_state(node) == "unconfigured"
        time.sleep(1.0)
        assert not subscribed(client)  # nothing before activation
        # configure fails with the map check's one line; the node stays up, unconfigured
        assert client.change_state(node, "configure") is False
        assert client.lifecycle_state(node) == "unconfigured"
        assert proc.wait_log("configure failed:", 5), proc.log
        line = next(ln for ln in proc.lines if "configure failed:" in ln)
        assert str(bad) in line and "not a map" in line
        assert sum("configure failed:" in ln for ln in proc.lines) == 1
        assert "Traceback" not in proc.log and proc.proc.poll() is None
        # map_path may be changed while unconfigured; then configure succeeds
        results = client.set_parameters(node, map_path=str(good))
        assert [r.successful for r in results] == [True], results
        assert client.change_state(node, "configure") is True
        assert client.lifecycle_state(node) == "inactive"
        time.sleep(0.5)
        assert not subscribed(client)  # configured is not active
        results = client.set_parameters(node, map_path=str(bad), max_rate_hz=1.0)
        assert results[0].successful is False
        assert "only be changed while the node is unconfigured (it is inactive" in \
            results[0].reason
        assert client.change_state(node, "activate") is True
        assert client.lifecycle_state(node) == "active"
        assert wait_until(lambda: subscribed(client), 10)
        assert send_until_pose(client, stamp(100)), proc.log
        # deactivate: unsubscribed, nothing published
        assert client.change_state(node, "deactivate") is True
        assert client.lifecycle_state(node) == "inactive"
        assert wait_until(lambda: not subscribed(client), 10)
        n = len(client.stamps_ns())
        for i in range(5):
            client.image_pub.publish(image_msg(grey(150, 5), "mono8", stamp(200 + i)))
            time.sleep(0.1)
        time.sleep(0.5)
        assert len(client.stamps_ns()) == n
        # cleanup (that it releases the model: test_cleanup_releases_the_model), then the same
        # node configures and activates again
        assert client.change_state(node, "cleanup") is True
        assert client.lifecycle_state(node) == "unconfigured"
        assert proc.wait_log("cleaned up: map and model released", 5)
        assert client.change_state(node, "configure") is True
        assert client.change_state(node, "activate") is True
        assert send_until_pose(client, stamp(300)), proc.log
        assert proc.proc.poll() is None and "Traceback" not in proc.log


def test_transitions_in_the_wrong_state_are_refused_and_shutdown_ends_the_process(tmp_path):
    with managed(tmp_path, {"map_path": "unused-by-the-fake.acesel"}) as (proc, client, node):
        assert client.change_state(node, "activate") is False  # not configured yet
        assert client.change_state(node, "cleanup") is False
        assert client.lifecycle_state(node) == "unconfigured"
        assert proc.wait_log("refused lifecycle transition 'activate': not available in "
                             "state 'unconfigured' (available: configure, shutdown)", 5), proc.log
        assert client.change_state(node, "configure") is True
        assert client.change_state(node, "configure") is False  # already configured
        assert client.change_state(node, "activate") is True
        assert client.change_state(node, "activate") is False
        assert client.lifecycle_state(node) == "active"
        assert proc.proc.poll() is None and "Traceback" not in proc.log
        # shutdown from active: finalized, and the process ends cleanly
        assert client.change_state(node, "shutdown") is True
        try:
            rc = proc.proc.wait(15)
        except subprocess.TimeoutExpired:
            rc = None
        assert rc == 0, proc.log
        assert "Traceback" not in proc.log


def test_autostart_still_walks_to_active_and_bad_map_still_exits_2(tmp_path):
    ns = unique_namespace()
    proc = launch_fake_node(tmp_path, ns, {"map_path": "unused-by-the-fake.acesel"})
    client = None
    try:
        client = Client(ns)
        assert proc.wait_log("ready:", 60), proc.log
        assert client.lifecycle_state(f"{ns}/localizer") == "active"
    finally:
        if client is not None:
            client.close()
        proc.stop()
    bad = tmp_path / "corrupt.acesel"
    bad.write_bytes(b"junk" * 10)
    cmd = [sys.executable, str(ROOT / "test" / "fake_localizer_node.py"), "--ros-args",
           "-p", f"map_path:={bad}"]
    r = subprocess.run(cmd, env=node_env(tmp_path / "log2"), cwd=ROOT, capture_output=True,
                       text=True, timeout=60)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2 and len(lines) == 1, r.stderr
    assert lines[0].startswith("acesel-localizer: error: ") and str(bad) in lines[0]


def test_real_engine_corrupt_map_fails_configure_and_the_node_stays_up(tmp_path):
    """The product executable with the real factory (map check of core/mapcheck.py)."""
    from acesel_ros.core.encoder import FastEncoder, save_encoder
    encoder = tmp_path / "encoder.safetensors"
    save_encoder(FastEncoder(), encoder)
    bad = tmp_path / "corrupt.acesel"
    bad.write_bytes(b"\x00\x01 this is not a safetensors map" * 10)
    ns = unique_namespace()
    cmd = [sys.executable, "-m", "acesel_ros.ros.localizer_node", "--ros-args",
           "-r", f"__ns:={ns}", "-p", "autostart:=false", "-p", f"map_path:={bad}",
           "-p", f"encoder_path:={encoder}", "-p", "device:=cpu"]
    proc = NodeProcess(cmd, node_env(tmp_path / "ros_log"))
    client = None
    try:
        client = Client(ns)
        node = f"{ns}/localizer"
        assert proc.wait_log("waiting for a lifecycle manager", 60), proc.log
        assert client.change_state(node, "configure", timeout=90) is False
        assert client.lifecycle_state(node) == "unconfigured"
        assert proc.wait_log("configure failed:", 5)
        line = next(ln for ln in proc.lines if "configure failed:" in ln)
        assert str(bad) in line and "Traceback" not in proc.log
        assert proc.proc.poll() is None
    finally:
        if client is not None:
            client.close()
        proc.stop()


def test_malformed_map_alignment_fails_configure_and_the_node_keeps_running(tmp_path):
    params = {"map_path": "unused-by-the-fake.acesel", "map_alignment": [0.0] * 7}
    with managed(tmp_path, params) as (proc, client, node):
        assert client.change_state(node, "configure") is False
        assert proc.wait_log("configure failed: parameter map_alignment needs finite values "
                             "and a non-zero quaternion, got [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, "
                             "0.0]", 5), proc.log
        # a value of the wrong shape is refused when set; a good one makes configure work
        results = client.set_parameters(node, map_alignment=[1.0, 2.0])
        assert results[0].successful is False
        assert "map_alignment must be 7 numbers" in results[0].reason
        results = client.set_parameters(node, map_alignment=[1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
        assert results[0].successful is True
        assert client.change_state(node, "configure") is True
        assert client.change_state(node, "activate") is True
        assert send_until_pose(client, stamp(7)), proc.log
        with client.lock:
            assert client.poses[-1].pose.position.x == 1.0 + 5.0  # shifted by 1 m in x
        assert proc.proc.poll() is None and "Traceback" not in proc.log


# ----- in this process -----
class RecordingLogger:
    def __init__(self):
        self.lines: list[tuple[str, str]] = []

    def __getattr__(self, level):
        return lambda text: self.lines.append((level, text))

    def at(self, level: str) -> list[str]:
        return [text for lvl, text in self.lines if lvl == level]


@pytest.fixture
def local_node(monkeypatch):
    """(node, log): a LocalizerNode with the fake engine in its own Context, not spun; what
    it logs is recorded."""
    ctx = Context()
    rclpy.init(context=ctx, domain_id=DOMAIN_ID)
    node = LocalizerNode(FakeLocalizer, context=ctx, namespace=unique_namespace(),
                         parameter_overrides=[Parameter("map_path", value="unused.acesel"),
                                              Parameter("max_rate_hz", value=0.0)])
    log = RecordingLogger()
    monkeypatch.setattr(node, "get_logger", lambda: log)
    try:
        yield node, log
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)


def topics(entities) -> set[str]:
    return {e.topic_name.rsplit("/", 1)[-1] for e in entities}


def test_cleanup_releases_the_model(local_node):
    node, log = local_node
    assert node.trigger_configure() == SUCCESS, node.last_failure
    model = weakref.ref(node.localizer)
    assert isinstance(model(), FakeLocalizer)
    assert node.trigger_activate() == SUCCESS
    assert node.trigger_deactivate() == SUCCESS
    assert model() is not None  # deactivate keeps it
    assert node.trigger_cleanup() == SUCCESS
    gc.collect()
    assert model() is None, gc.get_referrers(model())
    assert node.state == "unconfigured" and node.config is None
    assert not topics(node.publishers) & {"pose", "pose_with_covariance", "initialpose"}
    # a new configure loads a new model
    assert node.trigger_configure() == SUCCESS
    assert isinstance(node.localizer, FakeLocalizer)


def test_a_transition_that_raises_goes_through_on_error_to_unconfigured(local_node,
                                                                         monkeypatch):
    node, log = local_node
    assert node.trigger_configure() == SUCCESS, node.last_failure
    model = weakref.ref(node.localizer)
    subscribe = node.create_subscription
    made, workers = [], []

    def second_fails(*args, **kwargs):  # the image subscription works, camera_info raises
        workers.append(node._worker)
        if made:
            raise RuntimeError("no more\n subscriptions")
        made.append(subscribe(*args, **kwargs))
        return made[-1]

    monkeypatch.setattr(node, "create_subscription", second_fails)
    assert node.trigger_activate() == ERROR
    # on_error returned SUCCESS: unconfigured, with everything configure and activate made gone
    assert node.state == "unconfigured" and not node.finalized
    assert len(made) == 1 and list(node.subscriptions) == []
    assert workers and not workers[0]._thread.is_alive()
    assert node.localizer is None and node.config is None
    gc.collect()
    assert model() is None
    assert not topics(node.publishers) & {"pose", "pose_with_covariance", "initialpose"}
    assert log.at("error") == ["activate failed: RuntimeError: no more subscriptions"]
    status = node.diagnostics().status[0]
    assert status.level == DiagnosticStatus.ERROR
    assert status.message == "unconfigured: activate failed: RuntimeError: no more subscriptions"
    # the node recovers: configure and activate again
    monkeypatch.setattr(node, "create_subscription", subscribe)
    assert node.trigger_configure() == SUCCESS and node.trigger_activate() == SUCCESS
    assert node.state == "active" and topics(node.subscriptions) == {"image", "camera_info"}
    assert node.diagnostics().status[0].level != DiagnosticStatus.ERROR


def test_error_processing_that_fails_finalizes_the_node(local_node, monkeypatch):
    node, log = local_node
    assert node.trigger_configure() == SUCCESS, node.last_failure
    workers = []

    def fails(*args, **kwargs):
        workers.append(node._worker)
        raise RuntimeError("activation broke")

    def cannot_destroy(pub):
        raise RuntimeError("publisher stuck")

    monkeypatch.setattr(node, "create_subscription", fails)
    monkeypatch.setattr(node, "destroy_lifecycle_publisher", cannot_destroy)
    assert node.trigger_activate() == ERROR
    # on_error raised (ERROR): finalized, which ends the process (ros/process.py)
    assert node.state == "finalized" and node.finalized
    assert workers and not workers[0]._thread.is_alive()  # stopped before the failing part
    assert log.at("error") == ["activate failed: RuntimeError: activation broke",
                               "error processing failed: RuntimeError: publisher stuck"]
    status = node.diagnostics().status[0]
    assert status.level == DiagnosticStatus.ERROR and status.message == (
        "finalized: error processing failed: RuntimeError: publisher stuck")
