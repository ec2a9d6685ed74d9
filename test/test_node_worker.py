"""The node's pure parts: mailbox + worker thread, statistics, parameter validation."""
from __future__ import annotations

import threading
import time

import pytest

from acesel_ros.core.errors import InputError
from acesel_ros.ros.node_config import PARAMS, check_runtime, defaults, parse_config
from acesel_ros.ros.stats import ERROR, OK, WARN, NodeStats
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
                        "camera_to_base": [0, 0, 1, 1, 0, 0, 0], "publish_initialpose": "true"})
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
    assert {p.name for p in PARAMS if p.runtime} == {"max_rate_hz", "publish_initialpose"}
    assert check_runtime("max_rate_hz", 2) == 2.0
    with pytest.raises(InputError):
        check_runtime("max_rate_hz", -1)
    with pytest.raises(InputError, match="cannot be changed"):
        check_runtime("map_path", "x")
    assert all(p.description for p in PARAMS)
    assert set(defaults()) == {p.name for p in PARAMS}
