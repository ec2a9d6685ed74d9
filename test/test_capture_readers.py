"""Capture readers (docs/reference.md, "Captures"): NeRF-style transforms.json and LLFF
poses_bounds.npy, their detection, and `acesel-export` of any input with --holdout-every.

Conventions are checked with hand-written files (a camera at a known place projects a known point
where it must), round trips from known OpenCV camera-to-world poses, and, when the real captures
in ../shared/real are present, epipolar geometry of real image pairs: with the poses read right,
matched features lie within a pixel of their epipolar lines; with OpenGL axes left in, several
pixels off.
"""
from __future__ import annotations

import csv
import json
import logging
import math
import os
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from acesel_ros.cli import export
from acesel_ros.core.errors import InputError
from acesel_ros.core.frames import to_grey
from acesel_ros.core.geometry import intrinsics, invert, make_pose, quat_to_rotmat
from acesel_ros.data.ace_layout import read_ace_folder
from acesel_ros.data.reader_protocol import ReadOptions
from acesel_ros.data.registry import read_frames
from acesel_ros.data.llff import read_llff
from acesel_ros.data.nerf_transforms import read_nerf_transforms
from tiny_config import TINY_FLAGS

GL = np.diag([1.0, -1.0, -1.0, 1.0])  # OpenGL <-> OpenCV camera axes (its own inverse)
NERF_LOG = "acesel_ros.data.nerf_transforms"


def real_data() -> Path | None:
    """../shared/real (beside the repository), or $ACESEL_REAL_DATA; None when absent."""
    env = os.environ.get("ACESEL_REAL_DATA")
    here = Path(__file__).resolve()
    for p in ([Path(env)] if env else []) + [here.parents[1] / "shared" / "real",
                                             here.parents[2] / "shared" / "real"]:
        if (p / "fox" / "transforms.json").is_file() and (p / "fern" / "poses_bounds.npy").is_file():
            return p
    return None


REAL = real_data()
needs_real = pytest.mark.skipif(REAL is None, reason="real captures not found (../shared/real beside "
                                                     "the repository, or set ACESEL_REAL_DATA)")


# ---------------------------------------------------------------- helpers

def rand_pose(rng) -> np.ndarray:
    q = rng.normal(size=4)
    return make_pose(quat_to_rotmat(q / np.linalg.norm(q)), rng.uniform(-5, 5, 3))


def write_image(path: Path, h: int, w: int, seed: int = 0, img=None) -> np.ndarray:
    """A small RGB PNG/JPEG written with cv2; returns the RGB array."""
    path.parent.mkdir(parents=True, exist_ok=True)
    if img is None:
        img = np.random.default_rng(seed).integers(0, 256, (h, w, 3), dtype=np.uint8)
    assert cv2.imwrite(str(path), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    return img


def project(frame, X) -> np.ndarray:
    """Pixel of world point X in `frame` (its OpenCV camera-to-world pose and K)."""
    Xc = invert(frame.pose) @ np.append(X, 1.0)
    assert Xc[2] > 0, "point behind the camera"
    p = frame.K @ Xc[:3]
    return p[:2] / p[2]


def write_transforms(folder: Path, poses_cv, K, size, *, per_frame=False, ext=".png",
                     extra=None, frame_extra=None) -> Path:
    """A transforms.json (+ PNG images) for OpenCV camera-to-world poses and one K."""
    w, h = size
    cam = {"fl_x": K[0, 0], "fl_y": K[1, 1], "cx": K[0, 2], "cy": K[1, 2], "w": w, "h": h}
    frames = []
    for i, T in enumerate(poses_cv):
        write_image(folder / "images" / f"f{i:03d}{ext}", h, w, seed=i)
        fr = {"file_path": f"images/f{i:03d}{ext}", "transform_matrix": (T @ GL).tolist()}
        if per_frame:
            fr.update(cam)
        if frame_extra:
            fr.update(frame_extra(i))
        frames.append(fr)
    data = {} if per_frame else dict(cam)
    data.update(extra or {})
    data["frames"] = frames
    path = folder / "transforms.json"
    path.write_text(json.dumps(data))
    return path


def llff_row(T_cv, hwf, bounds=(1.0, 10.0)) -> np.ndarray:
    """One poses_bounds.npy row for an OpenCV camera-to-world pose: rotation columns
    [down, right, back], then t, then (h, w, f), then the bounds."""
    R = T_cv[:3, :3]
    M = np.column_stack([R[:, 1], R[:, 0], -R[:, 2], T_cv[:3, 3], hwf])
    return np.concatenate([M.reshape(-1), bounds])


def write_llff(folder: Path, poses_cv, hwf, factor: int = 4, image_dir: str | None = None) -> Path:
    h, w, _f = hwf
    d = folder / (image_dir or f"images_{factor}")
    for i, _ in enumerate(poses_cv):
        write_image(d / f"IMG_{i:04d}.png", int(h // factor), int(w // factor), seed=i)
    np.save(folder / "poses_bounds.npy", np.stack([llff_row(T, hwf) for T in poses_cv]))
    return folder


# ---------------------------------------------------------------- transforms.json: conventions

def test_nerf_known_camera_projects_known_points(tmp_path):
    """An OpenGL camera 5 units up +z looking down -z (identity rotation): the origin is at the
    principal point, world +x to its right, world +y (the camera's up) above it."""
    write_image(tmp_path / "images" / "cam.png", 60, 80)
    (tmp_path / "transforms.json").write_text(json.dumps({
        "fl_x": 100.0, "fl_y": 110.0, "cx": 41.0, "cy": 29.0, "w": 80, "h": 60,
        "frames": [{"file_path": "images/cam.png",
                    "transform_matrix": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 5], [0, 0, 0, 1]]}]}))
    (f,) = read_frames(tmp_path)
    assert f.name == "cam" and np.allclose(f.K, intrinsics(100, 110, 41, 29))
    assert np.allclose(f.pose[:3, 3], [0, 0, 5])
    assert np.allclose(f.pose[:3, 2], [0, 0, -1])  # OpenCV z: the viewing direction
    assert np.allclose(project(f, [0, 0, 0]), [41, 29])
    assert np.allclose(project(f, [1, 0, 0]), [41 + 100 / 5, 29])
    assert np.allclose(project(f, [0, 1, 0]), [41, 29 - 110 / 5])


def test_nerf_round_trip_shared_and_per_frame_intrinsics(tmp_path):
    rng = np.random.default_rng(3)
    poses = [rand_pose(rng) for _ in range(5)]
    K = intrinsics(61.5, 63.25, 23.75, 15.5)
    for per_frame in (False, True):
        folder = tmp_path / f"pf{per_frame}"
        write_transforms(folder, poses, K, (48, 32), per_frame=per_frame)
        frames = read_frames(folder)
        assert [f.name for f in frames] == [f"f{i:03d}" for i in range(5)]
        for f, T in zip(frames, poses):
            assert np.abs(f.pose - T).max() < 1e-9
            assert np.abs(f.K - K).max() < 1e-12
            assert f.load_image().shape == (32, 48, 3) and f.load_depth is None


def test_nerf_frame_intrinsics_override_shared_ones(tmp_path):
    rng = np.random.default_rng(4)
    K = intrinsics(60, 60, 24, 16)
    write_transforms(tmp_path, [rand_pose(rng) for _ in range(2)], K, (48, 32),
                     frame_extra=lambda i: {"fl_x": 70.0, "fl_y": 71.0} if i == 1 else {})
    a, b = read_nerf_transforms(tmp_path)
    assert np.allclose(a.K, K) and np.allclose(b.K, intrinsics(70, 71, 24, 16))


def test_nerf_camera_angle_and_defaults(tmp_path):
    """No focal: fx = 0.5 w / tan(camera_angle_x / 2), fy = fx, principal point at the centre,
    w/h from the image file (as the NeRF synthetic scenes)."""
    angle = 0.6911112070083618
    write_image(tmp_path / "train" / "r_0.png", 40, 40)
    (tmp_path / "transforms_train.json").write_text(json.dumps({
        "camera_angle_x": angle,
        "frames": [{"file_path": "./train/r_0", "transform_matrix": np.eye(4).tolist()}]}))
    (tmp_path / "test").mkdir()  # train/ and test/ image folders: still not an ACE folder
    (f,) = read_frames(tmp_path, ReadOptions(split="train"))
    fx = 0.5 * 40 / math.tan(0.5 * angle)
    assert np.allclose(f.K, intrinsics(fx, fx, 20, 20)) and f.name == "r_0"
    # camera_angle_y gives fy
    (tmp_path / "transforms_train.json").write_text(json.dumps({
        "camera_angle_x": angle, "camera_angle_y": 0.5,
        "frames": [{"file_path": "train/r_0.png", "transform_matrix": np.eye(4).tolist()}]}))
    (f,) = read_nerf_transforms(tmp_path / "transforms_train.json")
    assert np.isclose(f.K[1, 1], 0.5 * 40 / math.tan(0.25)) and np.isclose(f.K[0, 0], fx)


def test_nerf_file_paths_with_and_without_extension_relative_to_the_json(tmp_path, monkeypatch):
    scene = tmp_path / "scene"
    write_image(scene / "imgs" / "a.jpg", 32, 48)
    write_image(scene / "imgs" / "b.png", 32, 48)
    write_image(tmp_path / "elsewhere" / "c.png", 32, 48)
    (scene / "transforms.json").write_text(json.dumps({
        "fl_x": 50, "w": 48, "h": 32,
        "frames": [{"file_path": "imgs/a", "transform_matrix": np.eye(4).tolist()},
                   {"file_path": "./imgs/b.png", "transform_matrix": np.eye(4).tolist()},
                   {"file_path": str(tmp_path / "elsewhere" / "c.png"),
                    "transform_matrix": np.eye(4).tolist()}]}))
    monkeypatch.chdir(tmp_path)  # not the json's folder
    frames = read_frames(scene / "transforms.json")
    assert [f.name for f in frames] == ["a", "b", "c"]
    assert frames[0].source.endswith("a.jpg")


def test_nerf_downscaled_images_scale_the_intrinsics(tmp_path):
    """Images at half the recorded w x h: K is that of the files."""
    write_image(tmp_path / "images" / "a.png", 32, 48)
    (tmp_path / "transforms.json").write_text(json.dumps({
        "fl_x": 100, "fl_y": 100, "cx": 47.5, "cy": 31.5, "w": 96, "h": 64,
        "frames": [{"file_path": "images/a.png", "transform_matrix": np.eye(4).tolist()}]}))
    (f,) = read_frames(tmp_path)
    assert np.allclose(f.K, intrinsics(50, 50, 23.5, 15.5))


def test_nerf_distortion_is_undistorted_onto_the_pinhole_K(tmp_path):
    """A dot drawn where the distorted camera sees a ray appears, after loading, where the pinhole
    K projects that ray."""
    w, h = 96, 64
    K = intrinsics(80.0, 80.0, 47.0, 31.0)
    D = np.array([-0.25, 0.08, 0.002, -0.003, 0.01])  # k1 k2 p1 p2 k3
    target = np.array([12.0, 9.0])  # pinhole pixel of the ray
    ray = np.array([(target[0] - K[0, 2]) / K[0, 0], (target[1] - K[1, 2]) / K[1, 1], 1.0])
    dist_px = cv2.projectPoints(ray.reshape(1, 1, 3), np.zeros(3), np.zeros(3), K, D)[0].reshape(2)
    assert np.linalg.norm(dist_px - target) > 2  # the distortion moves it noticeably
    yy, xx = np.mgrid[0:h, 0:w]
    blob = 255 * np.exp(-((xx - dist_px[0]) ** 2 + (yy - dist_px[1]) ** 2) / (2 * 1.5 ** 2))
    img = np.repeat(blob[:, :, None], 3, axis=2).astype(np.uint8)
    write_image(tmp_path / "images" / "d.png", h, w, img=img)
    (tmp_path / "transforms.json").write_text(json.dumps({
        "fl_x": 80.0, "fl_y": 80.0, "cx": 47.0, "cy": 31.0, "w": w, "h": h,
        "k1": D[0], "k2": D[1], "p1": D[2], "p2": D[3], "k3": D[4],
        "frames": [{"file_path": "images/d.png", "transform_matrix": np.eye(4).tolist()}]}))
    (f,) = read_frames(tmp_path)
    assert np.allclose(f.K, K)
    out = f.load_image()[:, :, 0].astype(np.float64)
    win = (np.abs(xx - target[0]) < 6) & (np.abs(yy - target[1]) < 6)
    wgt = out * win
    centre = np.array([(wgt * xx).sum(), (wgt * yy).sum()]) / wgt.sum()
    assert np.linalg.norm(centre - target) < 0.3, centre


def test_nerf_depth_with_integer_scale(tmp_path):
    rng = np.random.default_rng(5)
    raw = rng.integers(1, 5000, (32, 48), dtype=np.uint16)
    raw[0, 0] = 0
    (tmp_path / "depth").mkdir()
    cv2.imwrite(str(tmp_path / "depth" / "a.png"), raw)
    np.save(tmp_path / "depth" / "b.npy", raw.astype(np.float32) * 0.01)
    cv2.imwrite(str(tmp_path / "depth" / "c.png"), raw[::2, ::2])  # half size: resized
    frames = []
    for n, key, dep in (("a", "depth_file_path", "depth/a.png"), ("b", "depth_path", "depth/b.npy"),
                        ("c", "depth_file_path", "depth/c.png")):
        write_image(tmp_path / "images" / f"{n}.png", 32, 48)
        frames.append({"file_path": f"images/{n}.png", key: dep, "transform_matrix": np.eye(4).tolist()})
    data = {"fl_x": 50, "integer_depth_scale": 0.0005, "frames": frames}
    (tmp_path / "transforms.json").write_text(json.dumps(data))
    a, b, c = read_frames(tmp_path)
    assert np.allclose(a.load_depth(), raw * 0.0005, atol=1e-7) and a.load_depth()[0, 0] == 0
    assert np.allclose(b.load_depth(), raw * 0.01, atol=1e-5)  # float depth: the capture's units
    dc = c.load_depth()
    assert dc.shape == (32, 48) and np.allclose(dc[::2, ::2], raw[::2, ::2] * 0.0005, atol=1e-7)
    del data["integer_depth_scale"]  # default: millimetres
    (tmp_path / "transforms.json").write_text(json.dumps(data))
    assert np.allclose(read_frames(tmp_path)[0].load_depth(), raw * 0.001, atol=1e-7)


def test_ace_and_nerf_read_the_same_depth_png_alike(tmp_path):
    """One depth rule for every reader: the same millimetre PNG (with 0 and 65535 pixels) gives
    the same metres from an ACE folder and from a transforms.json."""
    mm = np.random.default_rng(6).integers(1, 65535, (32, 48), dtype=np.uint16)
    mm[0, 0], mm[5, 7], mm[31, 47] = 0, 65535, 65534
    ace = tmp_path / "ace"
    for sub in ("rgb", "poses", "calibration", "depth"):
        (ace / sub).mkdir(parents=True)
    write_image(ace / "rgb" / "a.png", 32, 48)
    (ace / "poses" / "a.txt").write_text("1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n")
    (ace / "calibration" / "a.txt").write_text("50\n")
    assert cv2.imwrite(str(ace / "depth" / "a.png"), mm)
    data = {"fl_x": 50, "frames": [{"file_path": "rgb/a.png", "depth_file_path": "depth/a.png",
                                    "transform_matrix": np.eye(4).tolist()}]}
    (ace / "transforms.json").write_text(json.dumps(data))  # beside rgb/: read explicitly
    (from_ace,) = read_ace_folder(ace)
    (from_nerf,) = read_nerf_transforms(ace / "transforms.json")
    d_ace, d_nerf = from_ace.load_depth(), from_nerf.load_depth()
    assert d_ace.dtype == d_nerf.dtype == np.float32
    np.testing.assert_array_equal(d_ace, d_nerf)
    assert d_ace[0, 0] == 0 and d_ace[5, 7] == 0  # 0 and 65535: unknown in both
    np.testing.assert_allclose(d_ace[31, 47], 65.534, rtol=1e-6)
    known = (mm != 0) & (mm != 65535)
    assert np.count_nonzero(d_ace) == np.count_nonzero(known) == mm.size - 2
    np.testing.assert_allclose(d_ace[known], mm[known] * 0.001, rtol=1e-6)


def test_nerf_missing_images_are_counted_in_one_warning(tmp_path, caplog):
    rng = np.random.default_rng(6)
    path = write_transforms(tmp_path, [rand_pose(rng) for _ in range(5)], intrinsics(50, 50, 24, 16),
                            (48, 32))
    for i in (0, 2, 3):
        (tmp_path / "images" / f"f{i:03d}.png").unlink()
    with caplog.at_level(logging.WARNING, logger=NERF_LOG):
        frames = read_frames(tmp_path)
    assert [f.name for f in frames] == ["f001", "f004"]
    records = [r for r in caplog.records if r.name == NERF_LOG]
    assert len(records) == 1
    msg = records[0].getMessage()
    assert "3 of 5 frames" in msg and str(path) in msg and "\n" not in msg
    for i in (1, 4):
        (tmp_path / "images" / f"f{i:03d}.png").unlink()
    with pytest.raises(InputError, match="none of its 5 frames"):
        read_frames(tmp_path)


def _nerf_with(tmp_path, frame: dict, top=None):
    write_image(tmp_path / "images" / "a.png", 32, 48)
    data = {"fl_x": 50, **(top or {}), "frames": [{"file_path": "images/a.png", **frame}]}
    (tmp_path / "transforms.json").write_text(json.dumps(data))
    return tmp_path


@pytest.mark.parametrize("frame,top,match", [
    ({}, None, r"frames\[0\] \(images/a.png\): no 'transform_matrix'"),
    ({"transform_matrix": np.eye(4)[:3].tolist()}, None, "'transform_matrix' must be 4x4, got shape 3x4"),
    ({"transform_matrix": [[1, 0], [0, 1, 0]]}, None, "'transform_matrix' must be a 4x4 array"),
    ({"transform_matrix": (2 * np.eye(4)).tolist()}, None, "'transform_matrix' is not a rigid"),
    ({"transform_matrix": np.eye(4).tolist()}, {"fl_x": None}, "'fl_x' must be a finite number"),
    ({"transform_matrix": np.eye(4).tolist()}, {"fl_x": -3}, "'fl_x' must be positive"),
    ({"transform_matrix": np.eye(4).tolist()}, {"camera_model": "EQUIRECTANGULAR"}, "'camera_model'"),
    ({"transform_matrix": np.eye(4).tolist(), "depth_file_path": "nope.png"}, None, "depth file"),
])
def test_nerf_malformed_input_names_file_and_field(tmp_path, frame, top, match):
    _nerf_with(tmp_path, frame, top)
    with pytest.raises(InputError, match=match) as e:
        read_frames(tmp_path)
    assert str(tmp_path / "transforms.json") in str(e.value) and "\n" not in str(e.value)


def test_nerf_no_intrinsics_and_bad_files(tmp_path):
    write_image(tmp_path / "images" / "a.png", 32, 48)
    path = tmp_path / "transforms.json"
    path.write_text(json.dumps({"frames": [{"file_path": "images/a.png",
                                            "transform_matrix": np.eye(4).tolist()}]}))
    with pytest.raises(InputError, match=r"transforms.json: frames\[0\] .*no intrinsics .*fl_x"):
        read_frames(tmp_path)
    path.write_text("{not json")
    with pytest.raises(InputError, match="transforms.json: not valid JSON"):
        read_frames(tmp_path)
    path.write_text(json.dumps({"fl_x": 50}))
    with pytest.raises(InputError, match="transforms.json: no 'frames' list"):
        read_frames(tmp_path)
    path.write_text(json.dumps({"fl_x": 50, "frames": [{"transform_matrix": np.eye(4).tolist()}]}))
    with pytest.raises(InputError, match=r"frames\[0\]: no 'file_path'"):
        read_frames(tmp_path)


# ---------------------------------------------------------------- LLFF: conventions

def test_llff_known_camera_projects_known_points(tmp_path):
    """A camera at z = 5 looking down -z with image right = world +x: columns [down, right, back]
    = [-y, +x, +z]. Recorded 600x400 at f = 500; the files are a 4x downscale."""
    row = np.concatenate([np.array([[0, 1, 0, 0, 400], [-1, 0, 0, 0, 600], [0, 0, 1, 5, 500]],
                                   dtype=np.float64).reshape(-1), [1.0, 10.0]])
    np.save(tmp_path / "poses_bounds.npy", row[None])
    write_image(tmp_path / "images_4" / "a.png", 100, 150)
    (f,) = read_frames(tmp_path)
    assert f.name == "a" and np.allclose(f.K, intrinsics(125, 125, 75, 50))
    assert np.allclose(project(f, [0, 0, 0]), [75, 50])
    assert np.allclose(project(f, [1, 0, 0]), [75 + 125 / 5, 50])  # world +x: image right
    assert np.allclose(project(f, [0, 1, 0]), [75, 50 - 125 / 5])  # world +y: image up


def test_llff_round_trip_and_image_folder_choice(tmp_path):
    rng = np.random.default_rng(7)
    poses = [rand_pose(rng) for _ in range(6)]
    hwf = (3024.0, 4032.0, 3260.5)
    write_llff(tmp_path, poses, hwf, factor=8)
    frames = read_llff(tmp_path)
    assert [f.name for f in frames] == [f"IMG_{i:04d}" for i in range(6)]
    for f, T in zip(frames, poses):
        assert np.abs(f.pose - T).max() < 1e-9
        assert np.allclose(f.K, intrinsics(3260.5 / 8, 3260.5 / 8, 252, 189))
        assert f.load_image().shape == (378, 504, 3)
    # images_4 beside images_8: the smaller factor is used, with its focal
    for i in range(6):
        write_image(tmp_path / "images_4" / f"IMG_{i:04d}.png", 756, 1008, seed=i)
    assert read_frames(tmp_path)[0].source.endswith(f"images_4{os.sep}IMG_0000.png")
    assert np.isclose(read_frames(tmp_path)[0].K[0, 0], 3260.5 / 4)


def test_llff_malformed_input(tmp_path):
    rng = np.random.default_rng(8)
    write_llff(tmp_path, [rand_pose(rng) for _ in range(3)], (400.0, 600.0, 500.0), factor=4)
    (tmp_path / "images_4" / "IMG_0002.png").unlink()
    with pytest.raises(InputError) as e:
        read_frames(tmp_path)
    msg = str(e.value)
    assert str(tmp_path / "images_4") in msg and "2 images" in msg and "3 poses" in msg
    np.save(tmp_path / "poses_bounds.npy", np.zeros((2, 15)))
    with pytest.raises(InputError, match=r"poses_bounds.npy: expected an N x 17 array .*\(2, 15\)"):
        read_frames(tmp_path)
    bad = np.stack([llff_row(np.eye(4), (400, 600, 500))] * 2)
    bad[1, :3] *= 2  # scaled rotation
    np.save(tmp_path / "poses_bounds.npy", bad)
    with pytest.raises(InputError, match=r"row 1 \(IMG_0001.png\): rotation is not orthonormal"):
        read_frames(tmp_path)
    bad = np.stack([llff_row(np.eye(4), (400, 300, 500))] * 2)  # 150x100 files are not 300 wide / 4
    np.save(tmp_path / "poses_bounds.npy", bad)
    with pytest.raises(InputError, match="not a rescale of the recorded 300x400"):
        read_frames(tmp_path)
    other = tmp_path / "noimages"
    other.mkdir()
    np.save(other / "poses_bounds.npy", bad)
    with pytest.raises(InputError, match="no images/ or images_K/ folder"):
        read_frames(other)


# ---------------------------------------------------------------- acesel-export

def _ace_input(folder: Path, names: list[str]) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(9)
    poses = {}
    for d in ("rgb", "poses", "calibration"):
        (folder / d).mkdir(parents=True, exist_ok=True)
    for n in names:
        write_image(folder / "rgb" / f"{n}.png", 32, 48, seed=len(poses))
        poses[n] = rand_pose(rng)
        (folder / "poses" / f"{n}.txt").write_text(
            "".join(" ".join(f"{v:.12f}" for v in r) + "\n" for r in poses[n]))
        (folder / "calibration" / f"{n}.txt").write_text("50\n")
    return poses


def test_export_holdout_split_rule(tmp_path):
    """Frame i of the name-sorted frames is a test frame exactly when i % N == N // 2."""
    names = [f"f{i:02d}" for i in range(11)]
    _ace_input(tmp_path / "in", names[::-1][:6] + names[:5])  # creation order does not matter
    out = tmp_path / "out"
    assert export.main([str(tmp_path / "in"), "-o", str(out), "--holdout-every", "4", "-q"]) == 0
    assert [f.name for f in read_ace_folder(out, "test")] == ["f02", "f06", "f10"]
    assert [f.name for f in read_ace_folder(out, "train")] == [n for n in names
                                                               if n not in ("f02", "f06", "f10")]
    out3 = tmp_path / "out3"
    assert export.main([str(tmp_path / "in"), "-o", str(out3), "--holdout-every", "3", "-q"]) == 0
    assert [f.name for f in read_ace_folder(out3, "test")] == ["f01", "f04", "f07", "f10"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in", "out", "out3"]


def test_holdout_offsets_are_folds_that_hold_out_each_frame_once(tmp_path):
    from acesel_ros.data.holdout import held_out_index, holdout_split
    names = [f"f{i:02d}" for i in range(11)]
    _ace_input(tmp_path / "in", names)
    frames = read_frames(tmp_path / "in")
    tests = [[f.name for f in holdout_split(frames, 5, k)[1]] for k in range(5)]
    assert tests[0] == ["f00", "f05", "f10"] and tests[4] == ["f04", "f09"]
    assert sorted(n for t in tests for n in t) == names  # each frame in exactly one fold's test
    assert [f.name for f in holdout_split(frames, 5)[1]] == tests[2]  # default: every // 2
    train1 = [f.name for f in holdout_split(frames, 5, 1)[0]]
    assert train1 == [n for n in names if n not in tests[1]]
    for bad in (-1, 5):
        with pytest.raises(InputError, match=f"offset: .* in 0..4, got {bad}"):
            holdout_split(frames, 5, bad)
    assert [held_out_index(n) for n in (2, 3, 4, 5)] == [1, 1, 2, 2] and held_out_index(5, 0) == 0


def test_export_capture_writes_undistorted_images_and_opencv_poses(tmp_path):
    rng = np.random.default_rng(10)
    poses = [rand_pose(rng) for _ in range(4)]
    K = intrinsics(60, 60, 24, 16)
    write_transforms(tmp_path / "cap", poses, K, (48, 32), ext=".jpg", extra={"k1": -0.1, "p2": 0.001})
    src = read_frames(tmp_path / "cap")
    out = tmp_path / "ace"
    assert export.main([str(tmp_path / "cap"), "--output", str(out), "-q"]) == 0
    got = read_ace_folder(out)
    assert [f.name for f in got] == [f"f{i:03d}" for i in range(4)]
    for g, s, T in zip(got, src, poses):
        assert np.abs(g.pose - T).max() < 1e-8 and np.allclose(g.K, K)
        assert np.array_equal(g.load_image(), s.load_image())  # the undistorted image, lossless
    # an LLFF capture with a holdout
    write_llff(tmp_path / "llff", poses + [rand_pose(rng) for _ in range(4)], (128, 192, 150), factor=4)
    assert export.main([str(tmp_path / "llff"), "-o", str(tmp_path / "split"), "--holdout-every", "8",
                        "-q"]) == 0
    assert [f.name for f in read_ace_folder(tmp_path / "split", "test")] == ["IMG_0004"]
    assert len(read_ace_folder(tmp_path / "split", "train")) == 7


def test_export_failures_leave_nothing(tmp_path, capsys):
    rng = np.random.default_rng(11)
    write_transforms(tmp_path / "cap", [rand_pose(rng) for _ in range(3)], intrinsics(50, 50, 24, 16),
                     (48, 32))
    # a truncated image: its header reads, its pixels do not (fails mid-write)
    p = tmp_path / "cap" / "images" / "f002.png"
    p.write_bytes(p.read_bytes()[:60])
    before = sorted(p.name for p in tmp_path.iterdir())
    out = tmp_path / "out"
    rc = export.main([str(tmp_path / "cap"), "-o", str(out), "-q"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err.startswith("acesel-export: error: ") and "f002.png" in err and "\n" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == before
    _ace_input(tmp_path / "two", ["a", "b"])
    for src, argv, match in (("cap", ["--holdout-every", "1"], "--holdout-every: must be at least 2"),
                             ("two", ["--holdout-every", "5"], "2 frame(s) leave no test frame"),
                             ("two", ["--image-topic", "/img"], "bag options given (--image-topic)")):
        rc = export.main([str(tmp_path / src), "-o", str(out), "-q", *argv])
        err = capsys.readouterr().err.strip()
        assert rc == 2 and match in err, err
        assert not out.exists() and not any(".tmp-" in q.name for q in tmp_path.iterdir())


# ---------------------------------------------------------------- real captures

def _median_epipolar_px(fa, fb, rot=None) -> tuple[int, float]:
    """Matched SIFT features of two frames against the epipolar geometry of their poses (optionally
    with `rot` applied to both poses on the right, to model a convention error)."""
    Ta, Tb = (fa.pose, fb.pose) if rot is None else (fa.pose @ rot, fb.pose @ rot)
    sift = cv2.SIFT_create(1500)
    ka, da = sift.detectAndCompute(to_grey(fa.load_image()), None)
    kb, db = sift.detectAndCompute(to_grey(fb.load_image()), None)
    good = [m for m, n in cv2.BFMatcher().knnMatch(da, db, k=2) if m.distance < 0.7 * n.distance]
    pa = np.array([ka[m.queryIdx].pt for m in good], dtype=np.float64)
    pb = np.array([kb[m.trainIdx].pt for m in good], dtype=np.float64)
    T = invert(Tb) @ Ta  # camera a -> camera b
    t = T[:3, 3]
    tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    F = np.linalg.inv(fb.K).T @ tx @ T[:3, :3] @ np.linalg.inv(fa.K)
    lines = np.c_[pa, np.ones(len(pa))] @ F.T
    d = np.abs(np.sum(lines * np.c_[pb, np.ones(len(pb))], axis=1)) / np.linalg.norm(lines[:, :2], axis=1)
    return len(good), float(np.median(d))


def _centres_spread(frames) -> float:
    C = np.stack([f.pose[:3, 3] for f in frames])
    return float(np.linalg.norm(C - C.mean(0), axis=1).max())


@needs_real
def test_real_fox_transforms(caplog):
    with caplog.at_level(logging.WARNING, logger=NERF_LOG):
        frames = read_frames(REAL / "fox")
    assert len(frames) == 50 and len({f.name for f in frames}) == 50
    warns = [r.getMessage() for r in caplog.records if r.name == NERF_LOG]
    assert len(warns) == 1 and "17 of 67 frames" in warns[0]
    f = frames[0]
    assert f.K[0, 0] == pytest.approx(1375.52) and f.K[1, 1] == pytest.approx(1374.49)
    assert 0 < f.K[0, 2] < 1080 and 0 < f.K[1, 2] < 1920
    assert f.load_image().shape == (1920, 1080, 3)
    assert _centres_spread(frames) > 1.0
    n, err = _median_epipolar_px(frames[0], frames[3])
    assert n > 100 and err < 1.5, (n, err)
    assert _median_epipolar_px(frames[0], frames[3], rot=GL)[1] > 4 * err  # OpenGL axes: off


@needs_real
def test_real_fern_llff():
    frames = read_frames(REAL / "fern")
    assert len(frames) == 20 and frames[0].name == "image000"
    f = frames[0]
    assert f.K[0, 0] == pytest.approx(3260.526 / 8, rel=1e-5) and np.allclose(f.K[:2, 2], [252, 189])
    assert f.load_image().shape == (378, 504, 3)
    assert _centres_spread(frames) > 0.1
    for a, b in ((0, 1), (3, 15)):
        n, err = _median_epipolar_px(frames[a], frames[b])
        assert n > 50 and err < 1.0, (a, b, n, err)
    swap = np.eye(4)[[1, 0, 2, 3]] @ np.diag([1, 1, -1, 1])  # x <-> y mixed up (det +1)
    assert _median_epipolar_px(frames[3], frames[15], rot=swap)[1] > 3.0


# A tiny mapping budget: ACE's random sampler (no attention warm-up), a 128-wide head, 200 iterations.
TINY_MAP = [*TINY_FLAGS, "--sampling", "random", "--set", "buffer_size=16000",
            "--set", "max_iterations=200", "--set", "batch_size=1024", "--set", "head_width=128"]


@needs_real
def test_real_fern_maps_and_localizes_held_out_frames(tmp_path):
    """fern exported with --holdout-every 5 (4 held-out frames), mapped on a tiny budget, localizes
    its held-out frames. Measured on 2 busy cores (about 35-60 s to map): median rotation error
    1.4 deg, translation 0.8 units (camera centres spread 5.2 units from their mean). With the
    LLFF rotation columns taken as [right, down, forward] the same run gives 4.3 deg / 29 units,
    with OpenGL axes left in 6.5 deg / 59 units: the bounds below fail both."""
    from acesel_ros.cli import evaluate as evaluate_cli
    from acesel_ros.cli import map as map_cli

    t0 = time.monotonic()
    ace = tmp_path / "fern"
    assert export.main([str(REAL / "fern"), "-o", str(ace), "--holdout-every", "5", "-q"]) == 0
    test = read_ace_folder(ace, "test")
    assert [f.name for f in test] == ["image002", "image007", "image012", "image017"]
    m = tmp_path / "fern.acesel"
    assert map_cli.main([str(ace), "--output", str(m), "--quiet", "--device", "cpu", *TINY_MAP]) == 0
    csv_path = tmp_path / "eval.csv"
    assert evaluate_cli.main(["--map", str(m), str(ace), "--output", str(csv_path), "--quiet",
                              "--device", "cpu"]) == 0
    rows = list(csv.DictReader(open(csv_path)))
    assert [r["name"] for r in rows] == [f.name for f in test]
    rot = [float(r["rot_err_deg"]) if r["ok"] == "1" else math.inf for r in rows]
    trans = [float(r["trans_err_cm"]) / 100 if r["ok"] == "1" else math.inf for r in rows]
    spread = _centres_spread(read_frames(REAL / "fern"))
    print(f"fern held-out: rotation {rot} deg, translation {trans} units (spread {spread:.2f}); "
          f"{time.monotonic() - t0:.0f} s")
    assert float(np.median(rot)) < 3.0, rot
    assert float(np.median(trans)) < 0.4 * spread, (trans, spread)
