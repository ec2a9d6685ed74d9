"""The node's pure parts: mailbox + worker thread, statistics and the /diagnostics message
made of them, log throttling, parameter validation."""
from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticStatus

from acesel_ros.core.errors import InputError
from acesel_ros.ros.diagnostics import diagnostic_array
from acesel_ros.ros.log_throttle import LogThrottle
from acesel_ros.ros.node_config import (PARAMS, check_initialpose, check_runtime, defaults,
                                        parse_config)
from acesel_ros.ros.stats import ERROR, OK, WARN, NodeStats, WindowReport
from acesel_ros.ros.worker import InferenceWorker, LatestSlot


def test_latest_slot_keeps_newest_and_counts_replaced():
    s = LatestSlot()
    assert s.put(1) is False and s.put(2) is True and s.put(3) is True
    assert s.replaced == 2 and s.take(0) == 3 and s.take(0.05) is None
    t = threading.Thread(target=lambda: (time.sleep(0.1), s.close()))
    t.start()
    t0 = time.monotonic()
    assert s.take(5) is None and time.monotonic() - t0 < 2  # close wakes a waiting take
    t.join()


def test_worker_runs_newest_and_drops_stale():
    done = []

    def slow(x):
        time.sleep(0.15)
        done.append(x)

    w = InferenceWorker(slow)
    w.start()
    for i in range(20):
        w.submit(i)
        time.sleep(0.01)
    deadline = time.monotonic() + 3
    while (not done or done[-1] != 19) and time.monotonic() < deadline:
        time.sleep(0.01)
    assert done[-1] == 19 and done == sorted(done)
    assert len(done) <= 4 and w.dropped == 20 - len(done)
    assert w.stop(2)


def test_worker_rate_limit():
    done = []
    w = InferenceWorker(lambda x: done.append(time.monotonic()), max_rate_hz=10)
    w.start()
    t0 = time.monotonic()
    while time.monotonic() - t0 < 1.0:
        w.submit(0)
        time.sleep(0.005)
    w.stop(2)
    assert 8 <= len(done) <= 12
    gaps = [b - a for a, b in zip(done, done[1:])]
    assert min(gaps) >= 0.095


def test_worker_survives_exceptions():
    errors, done = [], []

    def proc(x):
        if x == "bad":
            raise RuntimeError("boom")
        done.append(x)

    w = InferenceWorker(proc, on_error=errors.append)
    w.start()
    w.submit("bad")
    time.sleep(0.1)
    w.submit("good")
    deadline = time.monotonic() + 2
    while not done and time.monotonic() < deadline:
        time.sleep(0.01)
    assert done == ["good"] and [str(e) for e in errors] == ["boom"]
    assert w.stop(2)


class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def test_stats_window_rates_and_levels():
    c = Clock()
    s = NodeStats(clock=c)
    c.t += 1
    level, msg, _ = s.window(0)
    assert level == WARN and msg == "no images received"
    for _ in range(10):
        s.received()
    s.processed(250, 40.0)
    s.published(55.0)
    s.processed(90, 60.0)
    s.rejected("unsupported encoding 'x'")
    c.t += 2
    level, msg, values = s.window(dropped_total=3)
    v = dict(values)
    assert level == OK
    assert v["input_rate_hz"] == "5.00" and v["localized_rate_hz"] == "1.00"
    assert v["latency_ms_mean"] == "55.0" and v["inference_ms_mean"] == "50.0"
    assert v["last_inliers"] == "90" and v["dropped_stale"] == "3"
    assert v["rejected_input"] == "1" and v["last_error"] == "unsupported encoding 'x'"
    s.received()
    s.error("localizer failed: boom")
    c.t += 1
    level, msg, values = s.window(3)
    assert level == ERROR and "boom" in msg and dict(values)["latency_ms_mean"] == "n/a"
    s.received()
    s.rejected("no camera_info received yet on /x")
    c.t += 1
    assert s.window(3)[0] == WARN


def test_parse_config_defaults_and_coercion():
    with pytest.raises(InputError, match="map_path is required"):
        parse_config({})
    cfg = parse_config({"map_path": "m.acesel"})
    assert cfg.map_frame == "map" and cfg.min_inliers == 100 and cfg.device == "auto"
    assert cfg.max_rate_hz == 5.0 and cfg.publish_initialpose is False
    # image_height 0 (the default) = run at the height the map was trained at
    assert cfg.image_height is None and cfg.encoder_path is None and cfg.base_frame == ""
    assert cfg.camera_to_base == (0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0)
    assert parse_config({"map_path": "m", "image_height": 360}).image_height == 360
    cfg = parse_config({"map_path": 2024, "max_rate_hz": 10, "image_height": 0,
                        "camera_to_base": [0, 0, 1, 1, 0, 0, 0], "publish_initialpose": "true",
                        "base_frame": "base_link"})
    assert cfg.map_path == "2024" and cfg.max_rate_hz == 10.0 and cfg.image_height is None
    assert cfg.camera_to_base == (0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0)
    assert cfg.publish_initialpose is True


@pytest.mark.parametrize("name,value,reason", [
    ("device", "gpu", "device must be one of auto, cpu, cuda"),
    ("min_inliers", -1, "min_inliers must be an integer >= 0"),
    ("min_inliers", 2.5, "min_inliers must be an integer"),
    ("max_rate_hz", "fast", "max_rate_hz must be a number"),
    ("max_rate_hz", float("nan"), "max_rate_hz must be a number"),
    ("publish_initialpose", 1, "publish_initialpose must be true or false"),
    ("camera_to_base", [0, 0, 0, 1, 0, 0], "camera_to_base must be 7 numbers"),
    ("camera_to_base", [0, 0, 0, 0, 0, 0, 0], "non-zero quaternion"),
    ("image_transport", "theora", "image_transport must be one of raw, compressed"),
    ("map_frame", " ", "map_frame must not be empty"),
])
def test_parse_config_errors_name_the_parameter(name, value, reason):
    with pytest.raises(InputError) as e:
        parse_config({"map_path": "m.acesel", name: value})
    assert reason in str(e.value)


def test_runtime_parameters():
    assert {p.name for p in PARAMS if p.runtime} == {
        "max_rate_hz", "publish_initialpose", "relocalize_timeout_s", "covariance_scale",
        "min_position_std_m", "min_rotation_std_deg"}
    assert check_runtime("max_rate_hz", 2) == 2.0
    with pytest.raises(InputError):
        check_runtime("max_rate_hz", -1)
    with pytest.raises(InputError, match="cannot be changed while the node is configured"):
        check_runtime("map_path", "x")
    assert all(p.description for p in PARAMS)
    assert set(defaults()) == {p.name for p in PARAMS}


def test_initialpose_needs_base_frame():
    with pytest.raises(InputError) as e:
        parse_config({"map_path": "m", "publish_initialpose": True})
    assert "publish_initialpose needs base_frame" in str(e.value)
    assert "\n" not in str(e.value)
    cfg = parse_config({"map_path": "m", "publish_initialpose": True, "base_frame": "base"})
    assert cfg.publish_initialpose and cfg.base_frame == "base"
    # the one check, also what the running node asks when the parameter is set
    with pytest.raises(InputError, match="publish_initialpose needs base_frame"):
        check_initialpose(True, "")
    check_initialpose(True, "base")
    check_initialpose(False, "")


def test_log_throttle_one_line_per_kind_per_period_counting_the_rest():
    c = Clock()
    throttle = LogThrottle(5.0, clock=c)
    first = "dropping image: 12 bytes, want 30"
    assert throttle.admit(first) == first
    c.t += 1
    assert throttle.admit("dropping image: 14 bytes, want 30") is None  # same kind, numbers aside
    assert throttle.admit("no camera_info received yet") == "no camera_info received yet"
    c.t += 3.9
    assert throttle.admit("dropping image: 9 bytes, want -1.5") is None
    c.t += 0.1  # 5 s after the first
    assert throttle.admit("dropping image: 1 bytes, want 30") == \
        "dropping image: 1 bytes, want 30 (2 more since the last report)"
    c.t += 5
    assert throttle.admit("dropping image: 1 bytes, want 30") == "dropping image: 1 bytes, want 30"


def test_diagnostics_message_from_window_state_and_failure():
    window = WindowReport(OK, "localized 3 image(s), last 150 inliers", [("last_inliers", "150")])
    stamp = Time(sec=12, nanosec=34)
    arr = diagnostic_array(node_name="/ns/localizer", map_path="/maps/scene.acesel",
                           state="active", failure="", window=window,
                           gate_counts={"accepted": 3, "held": 1}, stamp=stamp)
    assert arr.header.stamp == stamp and len(arr.status) == 1
    st = arr.status[0]
    assert (st.level, st.name, st.message, st.hardware_id) == (
        DiagnosticStatus.OK, "ns/localizer: localization",
        "localized 3 image(s), last 150 inliers", "scene.acesel")
    assert [(kv.key, kv.value) for kv in st.values] == [
        ("lifecycle_state", "active"), ("last_inliers", "150"), ("gate_accepted", "3"),
        ("gate_held", "1")]
    # not active: the state, at WARN; with a failure, the failure at ERROR
    st = diagnostic_array(node_name="/localizer", map_path="", state="inactive", failure="",
                          window=window, gate_counts=None, stamp=stamp).status[0]
    assert (st.level, st.message) == (DiagnosticStatus.WARN, "inactive")
    assert [kv.key for kv in st.values] == ["lifecycle_state", "last_inliers"]
    st = diagnostic_array(node_name="/localizer", map_path="m", state="unconfigured",
                          failure="configure failed: parameter map_path is required",
                          window=window, gate_counts=None, stamp=stamp).status[0]
    assert (st.level, st.message) == (
        DiagnosticStatus.ERROR, "unconfigured: configure failed: parameter map_path is required")
    # active with a failure behind it: the window speaks
    st = diagnostic_array(node_name="/localizer", map_path="m", state="active",
                          failure="configure failed: x",
                          window=WindowReport(ERROR, "localizer failed on 1 image(s): boom", []),
                          gate_counts=None, stamp=stamp).status[0]
    assert (st.level, st.message) == (DiagnosticStatus.ERROR,
                                      "localizer failed on 1 image(s): boom")


def test_new_parameters_parse_into_typed_records():
    cfg = parse_config({"map_path": "m"})
    assert cfg.autostart is True and cfg.relocalize_timeout_s == 5.0
    assert cfg.alignment.is_identity and cfg.alignment.scale == 1.0
    assert (cfg.covariance.scale, cfg.covariance.min_position_std_m,
            cfg.covariance.min_rotation_std_deg) == (1.0, 0.0, 0.0)
    assert not cfg.gate.uses_track and cfg.gate.min_inliers == 100
    cfg = parse_config({"map_path": "m", "map_alignment": [1, 2, 3, 0, 0, 0, 2],
                        "map_alignment_scale": 2, "covariance_scale": 4,
                        "min_position_std_m": 0.05, "min_rotation_std_deg": 2,
                        "gate_min_inliers": 40, "gate_confirm_frames": 3, "min_inliers": 80})
    np.testing.assert_allclose(cfg.alignment.rotation, np.diag([-1.0, -1.0, 1.0]), atol=1e-15)
    assert list(cfg.alignment.translation) == [1.0, 2.0, 3.0] and cfg.alignment.scale == 2.0
    assert cfg.covariance.scale == 4.0 and cfg.covariance.min_rotation_std_deg == 2.0
    assert cfg.gate.low_inliers == 40 and cfg.gate.min_inliers == 80
    assert cfg.gate.confirm_frames == 3 and cfg.gate.uses_low_inliers


@pytest.mark.parametrize("name,value,reason", [
    ("map_alignment", [0, 0, 0, 1, 0, 0], "map_alignment must be 7 numbers"),
    ("map_alignment", "identity", "map_alignment must be 7 numbers"),
    ("map_alignment", [0, 0, 0, 0, 0, 0, 0], "map_alignment needs finite values and a non-zero"),
    ("map_alignment", [float("nan"), 0, 0, 1, 0, 0, 0], "map_alignment needs finite values"),
    ("map_alignment_scale", 0.0, "map_alignment_scale must be a number > 0"),
    ("covariance_scale", -2.0, "covariance_scale must be a number > 0"),
    ("min_position_std_m", -0.1, "min_position_std_m must be a number >= 0"),
    ("relocalize_timeout_s", 0, "relocalize_timeout_s must be a number > 0"),
    ("autostart", "yes", "autostart must be true or false"),
    ("gate_min_inliers", 150, "gate_min_inliers (150) must not exceed min_inliers (100)"),
    ("gate_confirm_frames", -1, "gate_confirm_frames must be an integer >= 0"),
])
def test_new_parameters_refuse_malformed_values_in_one_line(name, value, reason):
    with pytest.raises(InputError) as e:
        parse_config({"map_path": "m.acesel", name: value})
    assert reason in str(e.value) and "\n" not in str(e.value)
