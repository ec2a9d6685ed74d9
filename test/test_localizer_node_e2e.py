"""End to end: the real node executable (`python -m acesel_ros.ros.localizer_node`) with a
map trained on a synthetic scene; this process publishes the scene's test images + camera info
over DDS and scores the poses that come back. The map is the suite's shared one (conftest.py)."""
from __future__ import annotations

import shutil
import subprocess
import sys
import time

import numpy as np
import pytest

from acesel_ros.core.encoder import DEFAULT_WEIGHTS
from acesel_ros.core.geometry import pose_error
from acesel_ros.data.ace_layout import read_ace_folder
from acesel_ros.io.pose import pose_to_matrix
from acesel_ros.io.stamp import stamp_to_ns

from ros_harness import (ROOT, Client, NodeProcess, camera_info_msg, image_msg, node_env,
                         stamp, unique_namespace)

# a random encoder does not localize (metres off), so this needs the shipped one
needs_encoder = pytest.mark.skipif(not DEFAULT_WEIGHTS.is_file(), reason=(
    f"default encoder weights {DEFAULT_WEIGHTS.name} not built yet"))

pytestmark = pytest.mark.xdist_group("mapped_scene")  # one worker runs the users of the shared map

MEDIAN_TRANSLATION_BOUND_M = 0.5
MIN_LOCALIZED_FRACTION = 0.5


QUERIES = 8  # of the shared scene's test frames


@pytest.fixture(scope="module")
def scene_map(mapped_scene, tmp_path_factory):
    """(map, encoder, test frames): the suite's shared map (fixture `mapped_scene`), with a
    private copy of the shipped encoder it was trained with (so a rebuild of the shipped file
    cannot split them)."""
    encoder = tmp_path_factory.mktemp("e2e") / "encoder.safetensors"
    shutil.copyfile(DEFAULT_WEIGHTS, encoder)
    return (mapped_scene.map_path, encoder,
            read_ace_folder(mapped_scene.scene, "test")[:QUERIES])


def _node(tmp_path, ns, *params):
    cmd = [sys.executable, "-m", "acesel_ros.ros.localizer_node", "--ros-args",
           "-r", f"__ns:={ns}"]
    for p in params:
        cmd += ["-p", p]
    return NodeProcess(cmd, node_env(tmp_path / "ros_log"))


@needs_encoder
def test_real_node_localizes_the_synthetic_scene(scene_map, tmp_path):
    map_path, encoder, frames = scene_map
    ns = unique_namespace()
    proc = _node(tmp_path, ns, f"map_path:={map_path}", f"encoder_path:={encoder}",
                 "map_frame:=scene_map", "image_height:=0", "max_rate_hz:=0.0", "device:=cpu")
    client = None
    try:
        assert proc.wait_log("ready:", 90), proc.log
        client = Client(ns)
        assert client.wait_subscribers(15), proc.log
        errors, sent = [], {}
        for i, f in enumerate(frames):
            img = f.load_image()
            enc = "mono8" if img.ndim == 2 else "rgb8"
            h, w = img.shape[:2]
            t = stamp(5000 + i, 250_000_000)
            sent[stamp_to_ns(t)] = f
            msgs = [(client.info_pub, camera_info_msg(f.K, w, h, d=[0.0] * 5)),
                    (client.image_pub, image_msg(img, enc, t))]
            client.publish_until(msgs, lambda: stamp_to_ns(t) in client.stamps_ns(), 6.0,
                                 period=0.5)
        time.sleep(0.5)
        with client.lock:
            poses = list(client.poses)
        assert poses, f"no pose published:\n{proc.log}"
        seen = set()
        for m in poses:
            key = stamp_to_ns(m.header.stamp)
            assert key in sent, f"pose with a stamp that was never sent: {m.header.stamp}"
            assert m.header.frame_id == "scene_map"
            if key not in seen:
                seen.add(key)
                errors.append(pose_error(pose_to_matrix(m.pose), sent[key].pose)[1])
        assert len(seen) >= MIN_LOCALIZED_FRACTION * len(frames), (len(seen), errors, proc.log)
        assert float(np.median(errors)) < MEDIAN_TRANSLATION_BOUND_M, errors
        rc, seconds = proc.interrupt(timeout=5.0)
        assert rc == 0 and seconds < 5.0, proc.log
    finally:
        if client is not None:
            client.close()
        proc.stop()


def test_corrupt_map_is_one_line_and_exit_2(tmp_path):
    from acesel_ros.core.encoder import FastEncoder, save_encoder
    encoder = tmp_path / "encoder.safetensors"  # any valid encoder: the map is what is bad
    save_encoder(FastEncoder(), encoder)
    bad = tmp_path / "corrupt.acesel"
    bad.write_bytes(b"\x00\x01 this is not a safetensors map" * 10)
    r = subprocess.run([sys.executable, "-m", "acesel_ros.ros.localizer_node", "--ros-args",
                        "-p", f"map_path:={bad}", "-p", f"encoder_path:={encoder}"],
                       env=node_env(tmp_path), cwd=ROOT, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 2, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and str(bad) in lines[0] and "Traceback" not in r.stderr, r.stderr
