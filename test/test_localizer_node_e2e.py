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
                         stamp, unique_namespace, wait_until)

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


def _frames_640(scene, folder):
    """The shared scene's 12 queries and every 5th mapping frame (24 frames), upscaled from
    320x240 to 640x480 RGB (K scaled), written as an ACE folder for acesel-localize; returns
    [(name, rgb image, K)]."""
    import cv2

    from acesel_ros.core.frames import Frame
    from acesel_ros.core.geometry import scale_intrinsics
    from acesel_ros.data.ace_layout import write_ace_folder

    src = read_ace_folder(scene, "test") + read_ace_folder(scene, "train")[::5]
    out, frames = [], []
    for i, f in enumerate(src[:24]):
        img = f.load_image()
        h, w = img.shape[:2]
        big = cv2.resize(img, (2 * w, 2 * h), interpolation=cv2.INTER_LINEAR)
        if big.ndim == 2:  # the generated rooms are grey; a colour camera sends rgb8
            big = cv2.cvtColor(big, cv2.COLOR_GRAY2RGB)
        K = scale_intrinsics(f.K, 2.0)
        name = f"q{i:03d}"
        out.append((name, big, K))
        frames.append(Frame(name, K, f.pose, lambda big=big: big))
    write_ace_folder(frames, folder)
    return out


@needs_encoder
def test_reliable_640x480_stream_each_frame_sent_once_matches_the_cli(scene_map, mapped_scene,
                                                                       tmp_path):
    """A camera driver's stream as robots run it: 640x480 rgb8 from a reliable publisher
    (ROS's default publisher QoS), each frame sent once at 5 Hz at most. The node (image_qos auto)
    must receive at least 95 % of them and publish, for every frame acesel-localize
    localizes with the same map, the same pose."""
    import csv

    from acesel_ros.core.geometry import quat_to_rotmat

    from mapped_scene import run_cli

    map_path, encoder, _ = scene_map
    frames = _frames_640(mapped_scene.scene, tmp_path / "q640")
    csv_path = tmp_path / "cli.csv"
    r = run_cli("localize", "--map", map_path, "--encoder", encoder, tmp_path / "q640",
                "--output", csv_path)
    assert r.returncode == 0, r.stderr
    with open(csv_path) as f:
        cli = {row["name"]: row for row in csv.DictReader(f) if row["ok"] == "1"}
    assert len(cli) >= len(frames) // 2, (len(cli), r.stdout)

    ns = unique_namespace()
    proc = _node(tmp_path, ns, f"map_path:={map_path}", f"encoder_path:={encoder}",
                 "max_rate_hz:=0.0", "device:=cpu")
    client = None
    try:
        assert proc.wait_log("ready:", 90), proc.log
        client = Client(ns, reliable=True)
        assert client.wait_subscribers(15), proc.log
        # image_qos auto follows us on both inputs (camera_info's publisher may be discovered
        # a check later than the image's); then the new subscriptions match
        def both_reliable():
            with client.lock:
                st = client.diagnostics[-1] if client.diagnostics else None
            values = {kv.key: kv.value for kv in st.values} if st else {}
            return all(values.get(k, "").startswith("reliable")
                       for k in ("image_qos", "camera_info_qos"))
        assert wait_until(both_reliable, 15), proc.log
        time.sleep(1.0)
        # the stream is flowing before the counted frames: an uncounted frame, sent until
        # its pose comes (on a loaded machine the re-made camera_info subscription can match
        # seconds after the image's, and an image with no camera_info yet is dropped)
        name0, img0, K0 = frames[0]
        info0 = camera_info_msg(K0, img0.shape[1], img0.shape[0], d=[0.0] * 5)
        info0.header.stamp = stamp(6999)
        warm = [(client.info_pub, info0), (client.image_pub, image_msg(img0, "rgb8", stamp(6999)))]
        assert client.publish_until(warm, lambda: stamp_to_ns(stamp(6999)) in client.stamps_ns(),
                                    20, period=0.5), proc.log
        sent = {}
        t_next = time.monotonic()
        for i, (name, img, K) in enumerate(frames):
            t = stamp(7000 + i)
            sent[stamp_to_ns(t)] = name
            info = camera_info_msg(K, img.shape[1], img.shape[0], d=[0.0] * 5)
            info.header.stamp = t
            client.info_pub.publish(info)
            client.image_pub.publish(image_msg(img, "rgb8", t))
            t_next += 0.2  # 5 Hz, or slower where the node is still localizing the last frame
            # (one inference thread on a loaded test machine can take longer than 0.2 s, and
            # the node localizes the newest frame, so a faster stream is not each frame's pose)
            if name in cli:
                wait_until(lambda: stamp_to_ns(t) in client.stamps_ns(), 5)
            time.sleep(max(0.0, t_next - time.monotonic()))
        want = {s for s, n in sent.items() if n in cli}
        wait_until(lambda: want <= set(client.stamps_ns()), 20)
        time.sleep(1.5)  # a diagnostics period, for the counters
        with client.lock:
            poses = {stamp_to_ns(m.header.stamp): m for m in client.poses
                     if stamp_to_ns(m.header.stamp) in sent}
            diag = {kv.key: kv.value for kv in client.diagnostics[-1].values}
        assert int(diag["images_received"]) >= 0.95 * len(frames), (diag, proc.log)
        assert diag["image_qos"].startswith("reliable"), diag
        missing = sorted(sent[s] for s in want - set(poses))
        qos_lines = [ln for ln in proc.lines if "subscribed" in ln or "QoS" in ln]
        assert not missing, (missing, diag, qos_lines, proc.log[-3000:])
        extra = sorted(sent[s] for s in set(poses) - want)
        assert not extra, f"the node localized frames the CLI did not: {extra}"
        for s, m in poses.items():
            row = cli[sent[s]]
            q = [float(row[k]) for k in ("qw", "qx", "qy", "qz")]
            t = np.array([float(row[k]) for k in ("tx", "ty", "tz")])
            p, o = m.pose.position, m.pose.orientation
            assert np.abs(np.array([p.x, p.y, p.z]) - t).max() < 1e-6, (sent[s], p, t)
            dR = quat_to_rotmat((o.w, o.x, o.y, o.z)).T @ quat_to_rotmat(q)
            assert np.abs(dR - np.eye(3)).max() < 1e-6, (sent[s], o, q)
    finally:
        if client is not None:
            client.close()
        proc.stop()
