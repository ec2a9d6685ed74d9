"""Bag input: rosbag2 sqlite3 / mcap and ROS 1 bags written with the rosbags writers."""
import argparse
import os
import pickle

import cv2
import numpy as np
import pytest

from acesel_ros.cli import bag_args, export
from acesel_ros.core.errors import InputError
from acesel_ros.core.geometry import make_pose, rotmat_to_quat
from acesel_ros.data.ace_layout import read_ace_folder
from acesel_ros.data.bag import loaders
from acesel_ros.data.bag.options import BagSource
from acesel_ros.data.bag.reader import read_bag_frames
from acesel_ros.data.bag.source import is_bag
from bag_fixtures import OPTICAL_IN_LINK, axis_angle, tiny_scene, write_scene_bag

KINDS = ("sqlite3", "mcap", "ros1")
IMG = "/camera/image_raw"


@pytest.fixture(scope="module")
def scene():
    return tiny_scene()


def bag_path(tmp_path, kind, name="b"):
    return tmp_path / (f"{name}_{kind}.bag" if kind == "ros1" else f"{name}_{kind}")


@pytest.fixture(scope="module", params=KINDS)
def full_bag(request, tmp_path_factory, scene):
    kind = request.param
    return kind, write_scene_bag(bag_path(tmp_path_factory.mktemp(kind), kind), kind, scene,
                                 depth="16UC1")


def read(path, **kw):
    """read_bag_frames with the messages naming the command-line flags, as acesel-map's do."""
    kw.setdefault("image_topic", IMG)
    kw.setdefault("labels", bag_args.FLAG_LABELS)
    return read_bag_frames(BagSource(path, **kw), progress=False)


def test_frames_equal_truth_in_every_format(full_bag, scene):
    _kind, path = full_bag
    assert is_bag(path)
    frames, summ = read(path, pose_topic="/robot_pose", camera_extrinsic=scene.extrinsic,
                        depth_topic="/camera/depth")
    assert len(frames) == 6 and summ["used"] == 6 and summ["no_pose"] == 0
    assert summ["intrinsics"] == "camera info /camera/camera_info"  # found as the sibling topic
    for i, (fr, img, T, d) in enumerate(zip(frames, scene.images, scene.cameras, scene.depths)):
        assert fr.name == f"frame{i:06d}"
        assert abs(fr.stamp - scene.stamps[i] / 1e9) < 1e-6
        assert np.abs(fr.pose - T).max() < 1e-6
        assert np.array_equal(fr.K, scene.K)
        got = fr.load_image()
        assert got.dtype == np.uint8 and np.array_equal(got, img)
        assert np.abs(fr.load_depth() - d).max() <= 0.0005 + 1e-6  # millimetre rounding


def test_tf_path_equals_topic_path_with_extrinsic(full_bag, scene):
    _kind, path = full_bag
    via_topic, _ = read(path, pose_topic="/robot_pose", camera_extrinsic=scene.extrinsic)
    via_tf, summ = read(path, tf_parent="map", tf_child="camera_optical")
    # body frame through TF plus the extrinsic on the command line: the same again
    via_tf_body, _ = read(path, tf_parent="map", tf_child="base_link",
                          camera_extrinsic=list(scene.extrinsic[:3, 3]) + _wxyz(scene.extrinsic))
    assert summ["pose_source"] == "tf map -> camera_optical"
    for a, b, c, T in zip(via_topic, via_tf, via_tf_body, scene.cameras):
        assert np.abs(a.pose - b.pose).max() < 1e-6
        assert np.abs(c.pose - b.pose).max() < 1e-6
        assert np.abs(b.pose - T).max() < 1e-6
    # without the extrinsic the topic gives the body pose, which is not the camera pose
    body, _ = read(path, pose_topic="/robot_pose")
    assert np.abs(body[1].pose - scene.body[1]).max() < 1e-6
    assert np.abs(body[1].pose - scene.cameras[1]).max() > 0.1
    _, summ = read(path, tf_parent="map", tf_child="base_link")  # a body frame, no extrinsic
    assert "use --tf-child camera_optical" in summ["warning"]


def _wxyz(T):
    return list(rotmat_to_quat(T[:3, :3]))


def test_optical_rotation_of_docs():
    R = OPTICAL_IN_LINK  # columns: optical x, y, z in camera_link coordinates
    assert np.array_equal(R @ [0, 0, 1], [1, 0, 0])   # optical z (forward) = link x (forward)
    assert np.array_equal(R @ [1, 0, 0], [0, -1, 0])  # optical x (right) = link -y
    assert np.array_equal(R @ [0, 1, 0], [0, 0, -1])  # optical y (down) = link -z
    q = _wxyz(make_pose(R, [0, 0, 0]))
    assert np.allclose(q, [0.5, -0.5, 0.5, -0.5])  # ROS (x, y, z, w) = (-0.5, 0.5, -0.5, 0.5)


@pytest.mark.parametrize("pose_type", ["geometry_msgs/msg/PoseWithCovarianceStamped",
                                       "geometry_msgs/msg/TransformStamped",
                                       "nav_msgs/msg/Odometry"])
def test_other_pose_message_types(tmp_path, scene, pose_type):
    path = write_scene_bag(tmp_path / "b", "mcap", scene, pose_type=pose_type, tf=False)
    frames, summ = read(path, pose_topic="/robot_pose", camera_extrinsic=scene.extrinsic)
    assert summ["pose_type"] == pose_type
    assert max(np.abs(f.pose - T).max() for f, T in zip(frames, scene.cameras)) < 1e-6


@pytest.mark.parametrize("encoding,pad", [("bgr8", 0), ("rgba8", 0), ("bgra8", 4), ("rgb8", 7),
                                          ("mono8", 3), ("mono16", 2)])
def test_image_encodings_and_step(tmp_path, scene, encoding, pad):
    kind = "ros1" if encoding == "bgra8" else "sqlite3"
    path = write_scene_bag(bag_path(tmp_path, kind), kind, scene, encoding=encoding, pad=pad)
    frames, _ = read(path, pose_topic="/robot_pose")
    for fr, img in zip(frames, scene.images):
        want = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY) if encoding.startswith("mono") else img
        assert np.array_equal(fr.load_image(), want)


def test_compressed_images(tmp_path, scene):
    path = write_scene_bag(tmp_path / "b", "mcap", scene, compressed=True)
    frames, summ = read(path, image_topic=IMG + "/compressed", pose_topic="/robot_pose")
    assert summ["image_type"] == "sensor_msgs/msg/CompressedImage"
    assert summ["intrinsics"] == "camera info /camera/camera_info"
    assert all(np.array_equal(f.load_image(), img) for f, img in zip(frames, scene.images))


def test_depth_32fc1_and_explicit_intrinsics(tmp_path, scene):
    path = write_scene_bag(tmp_path / "b", "sqlite3", scene, depth="32FC1")
    frames, summ = read(path, pose_topic="/robot_pose", depth_topic="/camera/depth",
                        intrinsics=(60.0, 61.0, 30.0, 20.0))
    assert summ["with_depth"] == 6 and summ["intrinsics"] == "--intrinsics"
    assert np.array_equal(frames[0].K, [[60, 0, 30], [0, 61, 20], [0, 0, 1]])
    assert all(np.array_equal(f.load_depth(), d) for f, d in zip(frames, scene.depths))


def test_distorted_camera_info_undistorts(tmp_path):
    scene = tiny_scene()
    scene.images = [cv2.GaussianBlur(im, (0, 0), 2.0) for im in scene.images]  # smooth: exact compare
    D = [-0.2, 0.05, 0.001, -0.002, 0.0]
    path = write_scene_bag(tmp_path / "b", "mcap", scene, D=D)
    frames, summ = read(path, pose_topic="/robot_pose")
    assert summ["undistorted"] == 6
    want = cv2.undistort(scene.images[2], scene.K, np.array(D))
    got = frames[2].load_image()
    diff = np.abs(got.astype(int) - want)  # cv2.undistort interpolates in fixed point
    assert diff.mean() < 0.1 and diff.max() <= 1
    assert np.abs(got.astype(int) - scene.images[2]).mean() > 2  # it really changed


def test_images_are_read_lazily_and_loaders_pickle(tmp_path, scene, monkeypatch):
    path = write_scene_bag(tmp_path / "b", "sqlite3", scene)
    calls = []
    real = loaders.camera_image
    monkeypatch.setattr(loaders, "camera_image", lambda *a: calls.append(1) or real(*a))
    frames, _ = read(path, pose_topic="/robot_pose")
    assert calls == []  # nothing decoded while reading
    assert np.array_equal(frames[4].load_image(), scene.images[4]) and len(calls) == 1
    loader = pickle.loads(pickle.dumps(frames[3].load_image))  # e.g. for worker processes
    assert np.array_equal(loader(), scene.images[3])


def test_interpolation_at_midpoints(tmp_path, scene):
    # poses 50 ms after each image: image i sits halfway between pose samples i-1 and i
    path = write_scene_bag(tmp_path / "b.bag", "ros1", scene, pose_offset_ns=50_000_000)
    frames, summ = read(path, pose_topic="/robot_pose", camera_extrinsic=scene.extrinsic)
    assert summ["no_pose"] == 1 and [f.name for f in frames][0] == "frame000001"
    axis = [0.1, 0.2, 1.0]
    for fr in frames:
        i = int(fr.name[5:])
        # the fixture's body rotates 7 degrees per frame about one axis and moves linearly
        body = make_pose(axis_angle(axis, 7.0 * (i - 0.5)),
                         (scene.body[i - 1][:3, 3] + scene.body[i][:3, 3]) / 2)
        assert np.abs(fr.pose - body @ scene.extrinsic).max() < 1e-6
    tf_frames, _ = read(path, tf_parent="map", tf_child="camera_optical")
    assert max(np.abs(a.pose - b.pose).max() for a, b in zip(frames, tf_frames)) < 1e-6
    with pytest.raises(InputError, match=r"no image on /camera/image_raw has a pose within --max-gap 0.04"):
        read(path, pose_topic="/robot_pose", max_gap_s=0.04)


def test_frames_outside_gap_are_skipped_and_counted(tmp_path, scene):
    path = write_scene_bag(tmp_path / "b", "mcap", scene, pose_skip=(2, 3))
    for kw in ({"pose_topic": "/robot_pose"}, {"tf_parent": "map", "tf_child": "camera_optical"}):
        frames, summ = read(path, **kw)
        assert [f.name[-1] for f in frames] == ["0", "1", "4", "5"]
        assert summ["no_pose"] == 2 and summ["used"] == 4
        frames, summ = read(path, max_gap_s=0.3, **kw)  # 0.2 s and 0.1 s to the neighbours
        assert summ["no_pose"] == 0 and summ["used"] == 6


def test_keyframes_and_cap(tmp_path, scene):
    path = write_scene_bag(tmp_path / "b", "sqlite3", scene)
    steps = [np.linalg.norm(a[:3, 3] - b[:3, 3]) for a, b in zip(scene.cameras, scene.cameras[1:])]
    assert all(0.3 < s < 0.4 for s in steps)  # the thresholds below rely on this
    kw = {"pose_topic": "/robot_pose", "camera_extrinsic": scene.extrinsic}
    frames, summ = read(path, min_translation_m=0.5, **kw)
    assert [f.name for f in frames] == ["frame000000", "frame000002", "frame000004"]
    assert summ["dropped_keyframe"] == 3
    frames, _ = read(path, min_rotation_deg=13.0, **kw)  # 7 degrees per frame
    assert [f.name[-1] for f in frames] == ["0", "2", "4"]
    frames, _ = read(path, min_rotation_deg=6.0, min_translation_m=5.0, **kw)
    assert len(frames) == 6  # either threshold is enough
    frames, summ = read(path, max_frames=3, **kw)
    assert [f.name[-1] for f in frames] == ["0", "2", "5"] and summ["dropped_cap"] == 3


# ---- bad input ---------------------------------------------------------------------------

def test_missing_topic_lists_topics(full_bag):
    _kind, path = full_bag
    with pytest.raises(InputError) as e:
        read(path, image_topic="/camera/nope", pose_topic="/robot_pose")
    msg = str(e.value)
    assert "--image-topic /camera/nope is not in the bag" in msg and "\n" not in msg
    assert "/camera/image_raw (sensor_msgs/msg/Image)" in msg
    assert "/robot_pose (geometry_msgs/msg/PoseStamped)" in msg
    with pytest.raises(InputError, match="--pose-topic /camera/camera_info is sensor_msgs/msg/CameraInfo"):
        read(path, pose_topic="/camera/camera_info")
    with pytest.raises(InputError, match=r"frame 'camera' is not in the TF tree \(frames: base_link, "
                                         r"camera_optical, map\)"):
        read(path, tf_parent="map", tf_child="camera")


def test_library_messages_name_fields_not_flags(full_bag):
    _kind, path = full_bag
    with pytest.raises(InputError, match=r"image_topic /camera/nope is not in the bag") as e:
        read_bag_frames(BagSource(path, image_topic="/camera/nope", pose_topic="/robot_pose"),
                        progress=False)
    assert "--" not in str(e.value)
    with pytest.raises(InputError, match=r"^max_gap_s must be > 0 seconds"):
        read_bag_frames(BagSource(path, image_topic=IMG, pose_topic="/p", max_gap_s=0))
    frames, summ = read_bag_frames(BagSource(path, image_topic=IMG, tf_parent="map",
                                             tf_child="base_link"), progress=False)
    assert "use tf_child camera_optical" in summ["warning"]


def test_unsupported_encoding(tmp_path, scene):
    path = write_scene_bag(tmp_path / "b", "mcap", scene, encoding="yuv422")
    with pytest.raises(InputError, match=r"unsupported encoding 'yuv422' \(supported: mono8"):
        read(path, pose_topic="/robot_pose")


def test_no_overlap(tmp_path, scene):
    path = write_scene_bag(tmp_path / "b", "sqlite3", scene, pose_offset_ns=100 * 10**9)
    for kw in ({"pose_topic": "/robot_pose"}, {"tf_parent": "map", "tf_child": "camera_optical"}):
        with pytest.raises(InputError, match=r"no overlap between image stamps \[1700000000.123, "
                                             r"1700000000.623\] s .* and pose stamps \[1700000100.123"):
            read(path, **kw)


@pytest.mark.parametrize("kind", KINDS)
def test_truncated_bag(tmp_path, scene, kind):
    path = write_scene_bag(bag_path(tmp_path, kind), kind, scene)
    f = path if kind == "ros1" else next(p for p in path.iterdir() if p.suffix in (".db3", ".mcap"))
    os.truncate(f, f.stat().st_size // 2)
    with pytest.raises(InputError, match=r"cannot read bag .*truncated or corrupt"):
        read(path, pose_topic="/robot_pose")


def test_pose_source_rules(tmp_path):
    with pytest.raises(InputError, match="not both"):
        read(tmp_path, pose_topic="/p", tf_parent="map", tf_child="cam")
    with pytest.raises(InputError, match="a pose source is required"):
        read(tmp_path)
    with pytest.raises(InputError, match="together"):
        read(tmp_path, tf_parent="map")
    with pytest.raises(InputError, match="no such bag"):
        read(tmp_path / "missing", pose_topic="/p")
    with pytest.raises(InputError, match="not a bag"):
        read(tmp_path, pose_topic="/p")  # a folder without metadata.yaml


# ---- CLI ---------------------------------------------------------------------------------

def _args(argv):
    return bag_args.add_bag_arguments(argparse.ArgumentParser()).parse_args(argv)


def test_bag_source_from_args(full_bag, scene):
    _kind, path = full_bag
    ext = ",".join(str(v) for v in list(scene.extrinsic[:3, 3]) + _wxyz(scene.extrinsic))
    src = bag_args.bag_source_from_args(path, _args(
        ["--image-topic", IMG, "--pose-topic", "/robot_pose", "--camera-extrinsic", ext,
         "--max-gap", "0.05", "--min-translation", "0.1", "--max-frames", "4"]))
    assert (src.max_gap_s, src.min_translation_m, src.max_frames) == (0.05, 0.1, 4)
    frames, _ = read_bag_frames(src, progress=False)
    assert len(frames) == 4 and np.abs(frames[0].pose - scene.cameras[0]).max() < 1e-6
    bad = [(["--pose-topic", "/p"], "needs --image-topic"),
           (["--image-topic", IMG], "pose source is required"),
           (["--image-topic", IMG, "--pose-topic", "/p", "--tf-parent", "a", "--tf-child", "b"], "not both"),
           (["--image-topic", IMG, "--pose-topic", "/p", "--intrinsics", "1,2,3"], "expected 4 numbers"),
           (["--image-topic", IMG, "--pose-topic", "/p", "--camera-extrinsic", "1,2,x"], "comma-separated"),
           (["--image-topic", IMG, "--pose-topic", "/p", "--max-gap", "0"], "--max-gap must be > 0")]
    for argv, match in bad:
        with pytest.raises(InputError, match=match):
            bag_args.bag_source_from_args(path, _args(argv))
    assert bag_args.bag_flags_given(_args(["--depth-topic", "/d"])) == ["--depth-topic"]


def test_is_bag(tmp_path, full_bag):
    assert is_bag(full_bag[1]) and not is_bag(tmp_path) and not is_bag(tmp_path / "x.bag")
    (tmp_path / "x.mcap").write_bytes(b"")
    assert bag_args.is_bag(tmp_path / "x.mcap")


def test_export_writes_ace_folder(tmp_path, full_bag, scene, capsys):
    _kind, path = full_bag
    out = tmp_path / "exported"
    rc = export.main([str(path), "--output", str(out), "--image-topic", IMG, "--tf-parent", "map",
                      "--tf-child", "camera_optical", "--depth-topic", "/camera/depth", "--quiet"])
    assert rc == 0
    frames = read_ace_folder(out)
    assert [f.name for f in frames] == [f"frame{i:06d}" for i in range(6)]
    for f, img, T, d in zip(frames, scene.images, scene.cameras, scene.depths):
        assert np.abs(f.pose - T).max() < 1e-6 and np.allclose(f.K, scene.K)
        assert np.array_equal(f.load_image(), img)
        assert np.abs(f.load_depth() - d).max() <= 0.0005 + 1e-6
    assert sorted(p.name for p in tmp_path.iterdir()) == ["exported"]  # no temp folder left
    # an existing output is refused without --force, replaced with it
    rc = export.main([str(path), "-o", str(out), "--image-topic", IMG, "--pose-topic", "/robot_pose",
                      "--max-frames", "2", "-q"])
    assert rc == 2 and "already exists" in capsys.readouterr().err
    rc = export.main([str(path), "-o", str(out), "--image-topic", IMG, "--pose-topic", "/robot_pose",
                      "--max-frames", "2", "-q", "--force"])
    assert rc == 0 and len(list((out / "rgb").iterdir())) == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["exported"]


def test_export_bad_input_is_one_line_exit_2(tmp_path, full_bag, capsys):
    _kind, path = full_bag
    out = tmp_path / "out"
    rc = export.main([str(path), "-o", str(out), "--image-topic", "/nope", "--pose-topic", "/robot_pose"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err.startswith("acesel-export: error: ") and "\n" not in err
    assert "/nope" in err and "/camera/image_raw (sensor_msgs/msg/Image)" in err
    assert not out.exists() and list(tmp_path.iterdir()) == []
