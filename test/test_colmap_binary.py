"""COLMAP binary models (data/colmap_binary.py): the same reconstruction written as a binary and
as a text model gives the same frames, for every supported camera model; binary wins where a
folder holds both; broken binary files are refused in one line naming the file, without
trusting their counts."""
from __future__ import annotations

import struct
import tracemalloc
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pytest

from acesel_ros.core.errors import InputError
from acesel_ros.core.geometry import intrinsics, invert, make_pose, quat_to_rotmat, rotmat_to_quat
from acesel_ros.data.colmap import read_colmap_model
from acesel_ros.data.colmap_binary import read_cameras_binary
from acesel_ros.data.colmap_text import read_cameras_text
from acesel_ros.data.registry import read_frames

# COLMAP's model ids (colmap/sensor/models.h), written here from the documented layout.
MODEL_IDS = {"SIMPLE_PINHOLE": 0, "PINHOLE": 1, "SIMPLE_RADIAL": 2, "RADIAL": 3, "OPENCV": 4,
             "OPENCV_FISHEYE": 5, "FULL_OPENCV": 6}


@dataclass
class Cam:
    cid: int
    model: str
    width: int
    height: int
    params: list[float]
    K: list[list[float]]  # what the reader must give
    dist: list[float]  # OpenCV coefficients the reader must give


@dataclass
class Img:
    iid: int
    cid: int
    name: str
    c2w: np.ndarray
    points: int  # 2-D points written after the image (skipped by the reader)


CAMS = [
    Cam(1, "SIMPLE_PINHOLE", 96, 64, [70.0, 48.0, 32.0], [[70, 0, 48], [0, 70, 32], [0, 0, 1]], []),
    Cam(2, "PINHOLE", 80, 60, [80.5, 81.25, 39.5, 29.75],
        [[80.5, 0, 39.5], [0, 81.25, 29.75], [0, 0, 1]], []),
    Cam(3, "SIMPLE_RADIAL", 96, 64, [70.0, 47.0, 31.0, 0.1],
        [[70, 0, 47], [0, 70, 31], [0, 0, 1]], [0.1, 0, 0, 0]),
    Cam(4, "RADIAL", 96, 64, [72.0, 47.5, 31.5, 0.1, -0.02],
        [[72, 0, 47.5], [0, 72, 31.5], [0, 0, 1]], [0.1, -0.02, 0, 0]),
    Cam(7, "OPENCV", 80, 60, [80.0, 82.0, 40.0, 30.0, -0.25, 0.06, 0.02, -0.015],
        [[80, 0, 40], [0, 82, 30], [0, 0, 1]], [-0.25, 0.06, 0.02, -0.015]),
    Cam(9, "FULL_OPENCV", 96, 64,
        [70.0, 71.0, 47.0, 31.0, 0.1, -0.02, 0.001, 0.002, 0.01, 0.02, 0.003, 0.004],
        [[70, 0, 47], [0, 71, 31], [0, 0, 1]],
        [0.1, -0.02, 0.001, 0.002, 0.01, 0.02, 0.003, 0.004]),
]
FRAME_NAMES = {"café.png": "café", "sub/b.png": "sub_b", "with space.png": "with space"}


def rand_pose(rng) -> np.ndarray:
    q = rng.normal(size=4)
    return make_pose(quat_to_rotmat(q / np.linalg.norm(q)), rng.uniform(-5, 5, 3))


def cameras_bin(cams: list[Cam]) -> bytes:
    out = struct.pack("<Q", len(cams))
    for c in cams:
        out += struct.pack("<iiQQ", c.cid, MODEL_IDS[c.model], c.width, c.height)
        out += struct.pack(f"<{len(c.params)}d", *c.params)
    return out


def _q_t(c2w):
    w2c = invert(c2w)
    return [float(v) for v in rotmat_to_quat(w2c[:3, :3])], [float(v) for v in w2c[:3, 3]]


def image_record(img: Img, name: bytes | None = None) -> bytes:
    q, t = _q_t(img.c2w)
    out = struct.pack("<i7di", img.iid, *q, *t, img.cid)
    out += (img.name.encode() if name is None else name) + b"\0"
    out += struct.pack("<Q", img.points)
    for k in range(img.points):
        out += struct.pack("<ddq", 10.5 + k, 3.25, -1 if k % 2 else k)
    return out


def images_bin(imgs: list[Img]) -> bytes:
    return struct.pack("<Q", len(imgs)) + b"".join(image_record(i) for i in imgs)


def write_text(model: Path, cams: list[Cam], imgs: list[Img]) -> None:
    model.mkdir(parents=True, exist_ok=True)
    (model / "cameras.txt").write_text("# CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n" + "".join(
        f"{c.cid} {c.model} {c.width} {c.height} {' '.join(map(repr, c.params))}\n" for c in cams))
    lines = ["# IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME"]
    for i in imgs:
        q, t = _q_t(i.c2w)
        lines.append(f"{i.iid} {' '.join(map(repr, q + t))} {i.cid} {i.name}")
        lines.append(" ".join(f"{10.5 + k} 3.25 -1" for k in range(i.points)))
    (model / "images.txt").write_text("\n".join(lines) + "\n", encoding="utf-8")


def write_binary(model: Path, cams: list[Cam], imgs: list[Img]) -> None:
    model.mkdir(parents=True, exist_ok=True)
    (model / "cameras.bin").write_bytes(cameras_bin(cams))
    (model / "images.bin").write_bytes(images_bin(imgs))
    (model / "points3D.bin").write_bytes(struct.pack("<Q", 0))


def reconstruction(project: Path, seed=4) -> tuple[list[Cam], list[Img]]:
    """One image per camera (sizes per camera) under project/images/, plus three images whose
    names need care (a subfolder, a space, UTF-8), with random poses."""
    rng = np.random.default_rng(seed)
    names = [f"img{c.cid}.png" for c in CAMS] + list(FRAME_NAMES)
    cids = [c.cid for c in CAMS] + [7, 1, 2]
    imgs = []
    for k, (name, cid) in enumerate(zip(names, cids)):
        cam = next(c for c in CAMS if c.cid == cid)
        path = project / "images" / name
        path.parent.mkdir(parents=True, exist_ok=True)
        raw = rng.integers(0, 256, (cam.height, cam.width, 3), dtype=np.uint8)
        path.write_bytes(cv2.imencode(".png", raw)[1].tobytes())
        imgs.append(Img(10 + 3 * k, cid, name, rand_pose(rng), points=k % 3))
    return CAMS, imgs


def test_binary_and_text_give_the_same_frames_for_every_model(tmp_path):
    cams, imgs = reconstruction(tmp_path)
    write_text(tmp_path / "text", cams, imgs)
    write_binary(tmp_path / "bin", cams, imgs)
    from_text = read_colmap_model(tmp_path / "text", image_dir=tmp_path / "images")
    from_bin = read_colmap_model(tmp_path / "bin", image_dir=tmp_path / "images")
    want = {n: n[:-4] for n in (i.name for i in imgs)} | FRAME_NAMES
    assert [f.name for f in from_bin] == [f.name for f in from_text] == sorted(want.values())
    by_name = {want[i.name]: i for i in imgs}
    for t, b in zip(from_text, from_bin):
        img, cam = by_name[b.name], next(c for c in cams if c.cid == by_name[b.name].cid)
        np.testing.assert_array_equal(b.K, t.K)
        np.testing.assert_array_equal(b.K, cam.K)
        np.testing.assert_array_equal(b.pose, t.pose)
        np.testing.assert_allclose(b.pose, img.c2w, rtol=0, atol=1e-9)
        assert b.source == t.source == str(tmp_path / "images" / img.name)
        pixels = b.load_image()
        np.testing.assert_array_equal(pixels, t.load_image())
        raw = cv2.cvtColor(cv2.imdecode(np.fromfile(b.source, np.uint8), cv2.IMREAD_COLOR),
                           cv2.COLOR_BGR2RGB)
        assert pixels.shape == raw.shape == (cam.height, cam.width, 3)
        assert np.array_equal(pixels, raw) == (not any(cam.dist))  # distorted ones undistorted

    text_cams = read_cameras_text(tmp_path / "text" / "cameras.txt")
    bin_cams = read_cameras_binary(tmp_path / "bin" / "cameras.bin")
    assert sorted(bin_cams) == sorted(text_cams) == [c.cid for c in cams]
    for c in cams:
        for got in (bin_cams[c.cid], text_cams[c.cid]):
            assert (got.width, got.height) == (c.width, c.height)
            np.testing.assert_array_equal(got.dist, c.dist)
            assert (got.undistorter is None) == (not any(c.dist))


def test_binary_wins_where_a_folder_holds_both(tmp_path):
    cams, imgs = reconstruction(tmp_path)
    model = tmp_path / "sparse" / "0"
    write_binary(model, cams, imgs)
    other = [Cam(c.cid, c.model, c.width, c.height, [c.params[0] + 5.0] + c.params[1:], c.K, c.dist)
             for c in cams]
    write_text(model, other, imgs[:2])  # another (stale) text model beside it
    for frames in (read_colmap_model(model), read_frames(tmp_path)):  # project folder: sparse/0
        assert len(frames) == len(imgs)
        f = next(fr for fr in frames if fr.name == "img1")
        np.testing.assert_array_equal(f.K, intrinsics(70, 70, 48, 32))
    (model / "images.bin").unlink()  # no whole binary model left: the text one is read
    frames = read_colmap_model(model)
    assert len(frames) == 2 and frames[0].K[0, 0] == 75.0


def test_binary_model_found_in_sparse_and_images_beside_it(tmp_path):
    cams, imgs = reconstruction(tmp_path)
    write_binary(tmp_path / "sparse", cams, imgs)
    frames = read_frames(tmp_path)
    assert sorted(f.name for f in frames) == sorted(f.name for f in read_colmap_model(
        tmp_path / "sparse", image_dir=tmp_path / "images"))
    assert all(f.source.startswith(f"{tmp_path / 'images'}/") for f in frames)


# ---------------------------------------------------------------- refusals

ONE_CAM = [CAMS[1]]


def _one_image(points=2) -> Img:
    return Img(5, 2, "img2.png", make_pose(np.eye(3), np.array([0.0, 0.0, 1.0])), points)


def _patch_count(data: bytes, count: int) -> bytes:
    return struct.pack("<Q", count) + data[8:]


def _cam_record(cid=2, model_id=1, w=80, h=60, params=(80.5, 81.25, 39.5, 29.75)) -> bytes:
    return struct.pack("<iiQQ", cid, model_id, w, h) + struct.pack(f"<{len(params)}d", *params)


CAMERA_DAMAGE = {
    "truncated": (lambda d: d[:-5], r"cameras\.bin: file ends inside camera 1 of 1 \(truncated\)"),
    "count_too_large": (lambda d: _patch_count(d, 3),
                        r"cameras\.bin: says 3 cameras but its 64 bytes cannot hold that many"),
    "count_absurd": (lambda d: _patch_count(d, 2 ** 64 - 1), r"cameras\.bin: says 18446744073709551615"),
    "count_zero": (lambda d: _patch_count(b"", 0), r"cameras\.bin: no cameras in it"),
    "empty_file": (lambda d: b"", r"cameras\.bin: file ends inside the cameras count"),
    "unknown_model_id": (lambda d: struct.pack("<Q", 1) + _cam_record(model_id=99),
                         r"cameras\.bin: camera id 2: unknown camera model id 99"),
    "unsupported_model": (lambda d: struct.pack("<Q", 1) + _cam_record(model_id=5, params=(1,) * 8),
                          r"cameras\.bin: camera id 2: unsupported camera model OPENCV_FISHEYE"),
    "duplicate_id": (lambda d: struct.pack("<Q", 2) + _cam_record() + _cam_record(),
                     r"cameras\.bin: camera id 2: camera id 2 defined twice"),
    "nan_param": (lambda d: struct.pack("<Q", 1) + _cam_record(params=(80.5, np.nan, 39.5, 29.75)),
                  r"cameras\.bin: camera id 2: non-finite"),
    "zero_width": (lambda d: struct.pack("<Q", 1) + _cam_record(w=0),
                   r"cameras\.bin: camera id 2: width, height and focal lengths must be positive"),
    "trailing_garbage": (lambda d: d + b"junk", r"cameras\.bin: 4 bytes after the last camera"),
}


def _name_without_nul(d: bytes) -> bytes:
    head = struct.pack("<Q", 1) + image_record(_one_image(0))
    return head[:head.index(b"img2.png")] + b"x" * 5000  # a name that never ends


IMAGE_DAMAGE = {
    "truncated_in_points": (lambda d: d[:-7],
                            r"images\.bin: image id 5: says 2 2-D points but only 41 bytes"),
    "count_not_in_file": (lambda d: d[:30], r"images\.bin: says 1 images but its 30 bytes"),
    "truncated_in_header": (lambda d: _patch_count(d, 2) + image_record(_one_image())[:40],
                            r"images\.bin: file ends inside image 2 of 2 \(truncated\)"),
    "count_too_large": (lambda d: _patch_count(d, 40), r"images\.bin: says 40 images but its"),
    "count_absurd": (lambda d: _patch_count(d, 2 ** 63), r"images\.bin: says 9223372036854775808 images"),
    "points_absurd": (lambda d: d[:d.index(b"img2.png\0") + 9] + struct.pack("<Q", 2 ** 62),
                      r"images\.bin: image id 5: says 4611686018427387904 2-D points"),
    "missing_camera": (lambda d: struct.pack("<Q", 1) + image_record(Img(5, 7, "img2.png", np.eye(4), 0)),
                       r"images\.bin: image id 5: image refers to camera 7, which cameras\.bin does "
                       r"not define"),
    "non_utf8_name": (lambda d: struct.pack("<Q", 1) + image_record(_one_image(), name=b"caf\xe9.png"),
                      r"images\.bin: image id 5: name is not UTF-8"),
    "empty_name": (lambda d: struct.pack("<Q", 1) + image_record(_one_image(), name=b""),
                   r"images\.bin: image id 5: empty image name"),
    "name_without_nul": (_name_without_nul, r"images\.bin: the name of image 1 of 1 has no "
                                            r"terminating NUL within 4096 bytes"),
    "zero_quaternion": (lambda d: d[:12] + struct.pack("<4d", 0, 0, 0, 0) + d[44:],
                        r"images\.bin: image id 5: zero quaternion"),
    "trailing_garbage": (lambda d: d + b"\0" * 3, r"images\.bin: 3 bytes after the last image"),
}


def _broken_model(tmp_path, which: str, damage) -> Path:
    cams, imgs = reconstruction(tmp_path)
    model = tmp_path / "sparse" / "0"
    write_binary(model, ONE_CAM, [_one_image()])
    f = model / which
    f.write_bytes(damage(f.read_bytes()))
    return model


@pytest.mark.parametrize("kind", list(CAMERA_DAMAGE))
def test_broken_cameras_bin_refused_in_one_line(tmp_path, kind):
    damage, pattern = CAMERA_DAMAGE[kind]
    model = _broken_model(tmp_path, "cameras.bin", damage)
    with pytest.raises(InputError, match=pattern) as e:
        read_frames(tmp_path)
    assert str(e.value).startswith(str(model / "cameras.bin")) and "\n" not in str(e.value)


@pytest.mark.parametrize("kind", list(IMAGE_DAMAGE))
def test_broken_images_bin_refused_in_one_line(tmp_path, kind):
    damage, pattern = IMAGE_DAMAGE[kind]
    model = _broken_model(tmp_path, "images.bin", damage)
    read_cameras_binary(model / "cameras.bin")  # the cameras are fine
    with pytest.raises(InputError, match=pattern) as e:
        read_colmap_model(model)
    assert str(e.value).startswith(str(model / "images.bin")) and "\n" not in str(e.value)


def test_valid_small_model_reads_before_damage(tmp_path):
    """The model the refusal cases damage is itself read (so each refusal is the damage's)."""
    model = _broken_model(tmp_path, "images.bin", lambda d: d)
    (f,) = read_colmap_model(model)
    assert f.name == "img2" and f.K[0, 0] == 80.5
    np.testing.assert_allclose(f.pose[:3, 3], [0, 0, 1], atol=1e-12)
    # written by hand: world-to-camera q = 90 degrees about z, t = (1, 2, 3)
    c, h = np.cos(np.pi / 4), np.sin(np.pi / 4)
    (model / "images.bin").write_bytes(struct.pack("<Qi7di", 1, 5, c, 0, 0, h, 1, 2, 3, 2)
                                       + b"img2.png\0" + struct.pack("<Q", 0))
    (f,) = read_colmap_model(model)
    R_wc = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1]])
    np.testing.assert_allclose(f.pose[:3, :3], R_wc.T, atol=1e-12)
    np.testing.assert_allclose(f.pose[:3, 3], -R_wc.T @ [1, 2, 3], atol=1e-12)


@pytest.mark.parametrize("which,count_at", [("cameras.bin", 0), ("images.bin", 0),
                                            ("images.bin", "points")])
def test_absurd_counts_allocate_nothing(tmp_path, which, count_at):
    model = tmp_path / "sparse" / "0"
    write_binary(model, ONE_CAM, [_one_image(points=1)])
    f = model / which
    d = f.read_bytes()
    if count_at == "points":
        at = d.index(b"img2.png\0") + 9
        d = d[:at] + struct.pack("<Q", 2 ** 64 - 1) + d[at + 8:]
    else:
        d = _patch_count(d, 2 ** 64 - 1)
    f.write_bytes(d)
    tracemalloc.start()
    try:
        with pytest.raises(InputError, match=r"says 18446744073709551615"):
            read_colmap_model(model, image_dir=tmp_path)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 1_000_000, peak


def test_partial_binary_model_names_the_missing_file(tmp_path):
    model = tmp_path / "sparse" / "0"
    write_binary(model, ONE_CAM, [_one_image()])
    (model / "images.bin").unlink()
    with pytest.raises(InputError, match=r"sparse/0/images\.bin: not found"):
        read_frames(tmp_path)
