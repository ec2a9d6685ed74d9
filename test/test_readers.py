"""Dataset readers: ACE layout (read/write), COLMAP text models, input detection (COLMAP binary
models: test_colmap_binary.py)."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from acesel_ros.core.errors import InputError
from acesel_ros.core.frames import Frame
from acesel_ros.core.geometry import intrinsics, invert, make_pose, quat_to_rotmat, rotmat_to_quat
from acesel_ros.data.ace_layout import read_ace_folder, resolve_folder, write_ace_folder
from acesel_ros.data.colmap import read_colmap_model
from acesel_ros.data.imagesize import image_size
from acesel_ros.data.reader_protocol import ReadOptions
from acesel_ros.data.registry import read_frames

W, H = 48, 32


def rand_pose(rng) -> np.ndarray:
    q = rng.normal(size=4)
    return make_pose(quat_to_rotmat(q / np.linalg.norm(q)), rng.uniform(-5, 5, 3))


def rand_image(rng, h=H, w=W) -> np.ndarray:
    return rng.integers(0, 256, (h, w, 3), dtype=np.uint8)


def write_txt(path: Path, M) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    M = np.atleast_2d(M)
    path.write_text("".join(" ".join(f"{v:.6f}" for v in row) + "\n" for row in M))


def make_ace(folder: Path, n=2, seed=0, calib="K") -> tuple[Path, list[np.ndarray]]:
    """A minimal valid ACE folder with images a0.., rigid poses and calibration; returns poses."""
    rng = np.random.default_rng(seed)
    poses = []
    for d in ("rgb", "poses", "calibration"):
        (folder / d).mkdir(parents=True, exist_ok=True)
    for i in range(n):
        cv2.imwrite(str(folder / "rgb" / f"a{i}.png"), rand_image(rng))
        T = rand_pose(rng)
        poses.append(T)
        write_txt(folder / "poses" / f"a{i}.txt", T)
        if calib == "K":
            write_txt(folder / "calibration" / f"a{i}.txt", intrinsics(50, 51, 24, 16))
        else:
            (folder / "calibration" / f"a{i}.txt").write_text(f"{calib}\n")
    return folder, poses


# ---------------------------------------------------------------- ACE layout

def test_round_trip_write_read(tmp_path):
    rng = np.random.default_rng(1)
    src = []
    for i in range(3):
        img = rand_image(rng, 30, 41)
        depth = rng.uniform(0.2, 8, (30, 41)).astype(np.float32)
        K = intrinsics(*rng.uniform(30, 90, 2), *rng.uniform(10, 25, 2))
        src.append(Frame(f"f{i}", K, rand_pose(rng), (lambda im=img: im), (lambda d=depth: d)))
    out = write_ace_folder(src, tmp_path / "scene", split="train")
    assert out == tmp_path / "scene" / "train"
    got = read_ace_folder(tmp_path / "scene", split="train")
    assert [f.name for f in got] == ["f0", "f1", "f2"]
    for a, b in zip(src, got):
        np.testing.assert_allclose(b.K, a.K, rtol=0, atol=1e-9)
        np.testing.assert_allclose(b.pose, a.pose, rtol=0, atol=1e-9)
        assert np.array_equal(b.load_image(), a.load_image())
        assert b.load_depth().dtype == np.float32
        assert np.array_equal(b.load_depth(), a.load_depth())
        assert b.source.endswith(f"rgb/{a.name}.png")
    assert not list(out.rglob("*.tmp")), "temporary files left behind"


def test_write_without_pose_or_depth(tmp_path):
    img = np.full((H, W), 7, np.uint8)
    out = write_ace_folder([Frame("g", intrinsics(40, 40, 24, 16), None, lambda: img)], tmp_path)
    assert not (out / "poses" / "g.txt").exists() and not (out / "depth").exists()
    got = read_ace_folder(out, require_poses=False)
    assert got[0].pose is None and got[0].load_depth is None
    assert np.array_equal(got[0].load_image(), img)


def test_write_rejects_bad_names(tmp_path):
    f = Frame("../x", np.eye(3), None, lambda: np.zeros((4, 4), np.uint8))
    with pytest.raises(InputError, match=r"\.\./x"):
        write_ace_folder([f], tmp_path)


def test_focal_only_calibration_centres_principal_point(tmp_path):
    folder = tmp_path / "d"
    (folder / "rgb").mkdir(parents=True)
    cv2.imwrite(str(folder / "rgb" / "x.png"), np.zeros((31, 41, 3), np.uint8))
    cv2.imwrite(str(folder / "rgb" / "y.jpg"), np.zeros((20, 64, 3), np.uint8))
    for n in ("x", "y"):
        write_txt(folder / "poses" / f"{n}.txt", np.eye(4))
    (folder / "calibration").mkdir()
    (folder / "calibration" / "x.txt").write_text("525.5\n")
    (folder / "calibration" / "y.txt").write_text("  300 \n\n")
    x, y = read_ace_folder(folder)
    np.testing.assert_array_equal(x.K, [[525.5, 0, 20.5], [0, 525.5, 15.5], [0, 0, 1]])
    np.testing.assert_array_equal(y.K, [[300, 0, 32], [0, 300, 10], [0, 0, 1]])


def test_image_size_from_headers(tmp_path, monkeypatch):
    paths = []
    for ext, params in ((".png", []), (".jpg", []), (".jpeg", [cv2.IMWRITE_JPEG_PROGRESSIVE, 1])):
        p = tmp_path / f"i{ext}"
        cv2.imwrite(str(p), np.zeros((37, 53, 3), np.uint8), params)
        paths.append(p)
    import acesel_ros.data.imagesize as mod
    monkeypatch.setattr(mod.cv2, "imread", lambda *a: None)  # headers only, no decoding
    for p in paths:
        assert image_size(p) == (53, 37)


def test_duplicate_and_unmatched_files(tmp_path):
    folder, _ = make_ace(tmp_path / "d", n=2)
    cv2.imwrite(str(folder / "rgb" / "a1.jpg"), np.zeros((H, W, 3), np.uint8))
    with pytest.raises(InputError, match="a1.jpg"):
        read_ace_folder(folder)
    (folder / "rgb" / "a1.jpg").unlink()
    (folder / "depth").mkdir()
    np.save(folder / "depth" / "other.npy", np.ones((H, W), np.float32))
    with pytest.raises(InputError, match="depth"):
        read_ace_folder(folder)
    np.save(folder / "depth" / "a1.npy", np.full((H, W), 2.5, np.float32))
    f0, f1 = read_ace_folder(folder)
    assert f0.load_depth is None and float(f1.load_depth()[3, 4]) == 2.5


def test_depth_npy_holds_metres_whatever_its_number_type(tmp_path):
    """A .npy depth is metres (SPEC), float or integer: an integer array is never taken as
    millimetres the way a PNG's is."""
    folder, _ = make_ace(tmp_path / "d", n=2)
    (folder / "depth").mkdir()
    np.save(folder / "depth" / "a0.npy", np.full((H, W), 3, np.int32))
    np.save(folder / "depth" / "a1.npy", np.full((H, W), 3.0, np.float64))
    f0, f1 = read_ace_folder(folder)
    assert float(f0.load_depth()[2, 2]) == 3.0 and float(f1.load_depth()[2, 2]) == 3.0


def test_depth_png_millimetres_to_metres(tmp_path):
    folder, _ = make_ace(tmp_path / "d", n=1)
    mm = np.zeros((H, W), np.uint16)
    mm[0, 0], mm[1, 2], mm[5, 5], mm[3, 3] = 1234, 1, 65000, 65535
    (folder / "depth").mkdir()
    cv2.imwrite(str(folder / "depth" / "a0.png"), mm)
    d = read_ace_folder(folder)[0].load_depth()
    assert d.dtype == np.float32 and d.shape == (H, W)
    # float32 arithmetic (mm * 0.001), as the bag's depth: within one float32 step of the metres
    np.testing.assert_allclose([d[0, 0], d[1, 2]], [1.234, 0.001], rtol=2e-7, atol=0)
    assert d[5, 5] == np.float32(65.0)
    assert d[3, 3] == 0.0  # 65535 = unknown (raw 7-Scenes)
    assert np.count_nonzero(d) == 3


def test_seven_scenes_style_tags_pair(tmp_path):
    folder = tmp_path / "s"
    (folder / "rgb").mkdir(parents=True)
    cv2.imwrite(str(folder / "rgb" / "frame-000000.color.png"), np.zeros((H, W, 3), np.uint8))
    T = make_pose(quat_to_rotmat([0.9, 0.1, -0.2, 0.3]), [1, 2, 3])
    write_txt(folder / "poses" / "frame-000000.pose.txt", T)
    (folder / "calibration").mkdir()
    (folder / "calibration" / "frame-000000.calibration.txt").write_text("525")
    (fr,) = read_ace_folder(folder)
    assert fr.name == "frame-000000.color"
    np.testing.assert_allclose(fr.pose, T, atol=1e-6)


def test_scene_split_resolution(tmp_path):
    make_ace(tmp_path / "S" / "train", n=3, seed=1)
    make_ace(tmp_path / "S" / "test", n=2, seed=2)
    assert resolve_folder(tmp_path / "S", "test") == tmp_path / "S" / "test"
    assert resolve_folder(tmp_path / "S" / "train", "test") == tmp_path / "S" / "train"
    assert len(read_ace_folder(tmp_path / "S")) == 3
    assert len(read_ace_folder(tmp_path / "S", split="test")) == 2
    with pytest.raises(InputError, match="val"):
        resolve_folder(tmp_path / "S", "val")
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="empty"):
        resolve_folder(tmp_path / "empty", "train")


def _corrupt(kind: str, folder: Path) -> str:
    """Break one file of a valid folder; return the file name the error must mention."""
    if kind == "image_without_pose":
        (folder / "poses" / "a1.txt").unlink()
        return "a1.png"
    if kind == "pose_without_image":
        write_txt(folder / "poses" / "zz.txt", np.eye(4))
        return "zz.txt"
    if kind == "non_rigid_pose":
        T = np.eye(4)
        T[:3, :3] *= 1.1
        write_txt(folder / "poses" / "a1.txt", T)
        return "a1.txt"
    if kind == "reflection_pose":
        write_txt(folder / "poses" / "a1.txt", np.diag([1.0, 1.0, -1.0, 1.0]))
        return "a1.txt"
    if kind == "pose_3x4":
        write_txt(folder / "poses" / "a1.txt", np.eye(4)[:3])
        return "a1.txt"
    if kind == "nan_pose":
        T = np.eye(4)
        T[0, 3] = np.nan
        write_txt(folder / "poses" / "a1.txt", T)
        return "a1.txt"
    if kind == "pose_text":
        (folder / "poses" / "a1.txt").write_text("1 0 0 0\n0 1 0 0\n0 0 1 zero\n0 0 0 1\n")
        return "a1.txt"
    if kind == "calibration_text":
        (folder / "calibration" / "a1.txt").write_text("focal=525\n")
        return "a1.txt"
    if kind == "calibration_count":
        (folder / "calibration" / "a1.txt").write_text("525 525 320 240\n")
        return "a1.txt"
    if kind == "zero_focal":
        (folder / "calibration" / "a1.txt").write_text("0\n")
        return "a1.txt"
    if kind == "nan_focal":
        (folder / "calibration" / "a1.txt").write_text("nan\n")
        return "a1.txt"
    if kind == "bad_K":
        write_txt(folder / "calibration" / "a1.txt", [[50, 0, 24], [0, -51, 16], [0, 0, 1]])
        return "a1.txt"
    if kind == "missing_calibration":
        (folder / "calibration" / "a1.txt").unlink()
        return "a1.png"
    if kind == "garbage_image":
        (folder / "rgb" / "a1.png").write_bytes(b"this is not an image at all" * 10)
        return "a1.png"
    raise AssertionError(kind)


@pytest.mark.parametrize("kind", [
    "image_without_pose", "pose_without_image", "non_rigid_pose", "reflection_pose", "pose_3x4",
    "nan_pose", "pose_text", "calibration_text", "calibration_count", "zero_focal", "nan_focal",
    "bad_K", "missing_calibration", "garbage_image"])
def test_bad_files_raise_naming_the_file(tmp_path, kind):
    folder, _ = make_ace(tmp_path / "d", n=3, calib="K" if kind != "zero_focal" else "500")
    read_ace_folder(folder)  # valid before the damage
    name = _corrupt(kind, folder)
    with pytest.raises(InputError) as ei:
        read_ace_folder(folder)
    msg = str(ei.value)
    assert name in msg and "\n" not in msg


def test_rigid_tolerance_accepts_six_decimals(tmp_path):
    folder, poses = make_ace(tmp_path / "d", n=4, seed=5)
    got = read_ace_folder(folder)
    for fr, T in zip(got, poses):
        np.testing.assert_allclose(fr.pose, T, atol=1e-6)


def test_truncated_image_fails_on_load_naming_file(tmp_path):
    folder, _ = make_ace(tmp_path / "d", n=2)
    p = folder / "rgb" / "a1.png"
    p.write_bytes(p.read_bytes()[:60])  # header intact, pixel data cut
    frames = read_ace_folder(folder)
    frames[0].load_image()
    with pytest.raises(InputError, match="a1.png"):
        frames[1].load_image()


def test_depth_size_mismatch_fails_on_load(tmp_path):
    folder, _ = make_ace(tmp_path / "d", n=2)
    (folder / "depth").mkdir()
    np.save(folder / "depth" / "a0.npy", np.ones((H, W), np.float32))
    np.save(folder / "depth" / "a1.npy", np.ones((H - 1, W), np.float32))
    f0, f1 = read_ace_folder(folder)
    assert f0.load_depth().shape == (H, W)
    with pytest.raises(InputError, match=r"a1\.npy.*48x31.*48x32"):
        f1.load_depth()


def test_folder_level_errors(tmp_path):
    folder, _ = make_ace(tmp_path / "d", n=1)
    for f in (folder / "calibration").iterdir():
        f.unlink()
    (folder / "calibration").rmdir()
    with pytest.raises(InputError, match="calibration"):
        read_ace_folder(folder)
    empty = tmp_path / "e"
    (empty / "rgb").mkdir(parents=True)
    (empty / "rgb" / "notes.txt").write_text("x")
    with pytest.raises(InputError, match="no images"):
        read_ace_folder(empty)


def test_require_poses_false_ignores_poses(tmp_path):
    folder, _ = make_ace(tmp_path / "d", n=2)
    (folder / "poses" / "a0.txt").write_text("garbage")
    with pytest.raises(InputError):
        read_ace_folder(folder)
    frames = read_ace_folder(folder, require_poses=False)
    assert [f.pose for f in frames] == [None, None]


# ---------------------------------------------------------------- COLMAP

def write_colmap(model: Path, cameras: list[str], images: list[tuple], points=True) -> None:
    """images: (image_id, camera-to-world pose, camera_id, name)."""
    model.mkdir(parents=True, exist_ok=True)
    (model / "cameras.txt").write_text("# Camera list\n# CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n"
                                       + "".join(c + "\n" for c in cameras))
    lines = ["# Image list with two lines of data per image:", "# IMAGE_ID, QW, ...", "# POINTS2D"]
    for k, (iid, c2w, cid, name) in enumerate(images):
        w2c = invert(c2w)
        q, t = rotmat_to_quat(w2c[:3, :3]), w2c[:3, 3]
        qt = " ".join(repr(float(v)) for v in (*q, *t))
        lines.append(f"{iid} {qt} {cid} {name}")
        lines.append("10.5 3.25 -1 7.0 8.0 12" if points and k % 2 == 0 else "")
    (model / "images.txt").write_text("\n".join(lines) + "\n")


def colmap_project(tmp_path, model_line: str, n=3, seed=3):
    rng = np.random.default_rng(seed)
    (tmp_path / "images").mkdir(parents=True)
    poses, raws = {}, {}
    entries = []
    for i in range(n):
        name = f"img{i}.jpg" if i == 0 else f"img{i}.png"
        raw = rand_image(rng, 64, 96)
        cv2.imwrite(str(tmp_path / "images" / name), cv2.cvtColor(raw, cv2.COLOR_RGB2BGR))
        poses[name[:-4]] = rand_pose(rng)
        raws[name[:-4]] = raw
        entries.append((i + 1, poses[name[:-4]], 1, name))
    write_colmap(tmp_path / "sparse" / "0", [f"1 {model_line}"], entries)
    return poses, raws


def test_colmap_pinhole_poses_and_K(tmp_path):
    poses, raws = colmap_project(tmp_path, "PINHOLE 96 64 80.5 81.25 47.5 31.75")
    frames = read_colmap_model(tmp_path / "sparse" / "0")  # images found at ../../images
    assert [f.name for f in frames] == ["img0", "img1", "img2"]
    for f in frames:
        np.testing.assert_allclose(f.pose, poses[f.name], rtol=0, atol=1e-9)
        np.testing.assert_array_equal(f.K, [[80.5, 0, 47.5], [0, 81.25, 31.75], [0, 0, 1]])
    assert np.array_equal(frames[1].load_image(), raws["img1"])  # PNG, no distortion: raw pixels


def test_colmap_opencv_undistorts(tmp_path):
    fx, fy, cx, cy = 80.0, 82.0, 48.0, 32.0
    dist = np.array([-0.25, 0.06, 0.02, -0.015])
    poses, raws = colmap_project(tmp_path, f"OPENCV 96 64 {fx} {fy} {cx} {cy} "
                                 + " ".join(map(str, dist)))
    frames = read_colmap_model(tmp_path / "sparse" / "0", image_dir=tmp_path / "images")
    for f in frames:
        np.testing.assert_allclose(f.pose, poses[f.name], rtol=0, atol=1e-9)
        np.testing.assert_array_equal(f.K, intrinsics(fx, fy, cx, cy))
    und = frames[1].load_image()
    assert und.shape == raws["img1"].shape and und.dtype == np.uint8
    assert np.abs(und.astype(int) - raws["img1"]).mean() > 20

    # Geometry: a blob drawn where the distortion sends ideal pixel (12, 8) must come back to it.
    ideal = np.array([12.0, 8.0])
    ray = np.array([[(ideal[0] - cx) / fx, (ideal[1] - cy) / fy, 1.0]])
    K = intrinsics(fx, fy, cx, cy)
    dpx = cv2.projectPoints(ray, np.zeros(3), np.zeros(3), K, dist)[0].reshape(2)
    assert np.linalg.norm(dpx - ideal) > 2  # distortion moves it noticeably
    yy, xx = np.mgrid[0:64, 0:96]
    blob = 255 * np.exp(-((xx - dpx[0]) ** 2 + (yy - dpx[1]) ** 2) / (2 * 1.5 ** 2))
    img = np.repeat(blob.astype(np.uint8)[:, :, None], 3, axis=2)
    cv2.imwrite(str(tmp_path / "images" / "img1.png"), img)
    und = read_colmap_model(tmp_path / "sparse" / "0")[1].load_image()[:, :, 0].astype(float)
    wts = np.where(und > 40, und, 0)
    centroid = np.array([(wts * xx).sum(), (wts * yy).sum()]) / wts.sum()
    assert np.linalg.norm(centroid - ideal) < 0.3, (centroid, ideal, dpx)


@pytest.mark.parametrize("line,K", [
    ("SIMPLE_PINHOLE 96 64 70 48 32", [[70, 0, 48], [0, 70, 32], [0, 0, 1]]),
    ("SIMPLE_RADIAL 96 64 70 47 31 0.1", [[70, 0, 47], [0, 70, 31], [0, 0, 1]]),
    ("RADIAL 96 64 70 47 31 0.1 -0.02", [[70, 0, 47], [0, 70, 31], [0, 0, 1]]),
    ("FULL_OPENCV 96 64 70 71 47 31 0.1 -0.02 0.001 0.002 0.01 0.02 0.003 0.004",
     [[70, 0, 47], [0, 71, 31], [0, 0, 1]]),
])
def test_colmap_other_models(tmp_path, line, K):
    colmap_project(tmp_path, line, n=1)
    (f,) = read_colmap_model(tmp_path / "sparse" / "0")
    np.testing.assert_array_equal(f.K, K)
    assert f.load_image().shape == (64, 96, 3)


def test_colmap_unknown_model_names_file_and_line(tmp_path):
    colmap_project(tmp_path, "THIN_PRISM_FISHEYE 96 64 1 1 1 1 0 0 0 0 0 0 0 0", n=1)
    with pytest.raises(InputError, match=r"cameras\.txt:3: .*THIN_PRISM_FISHEYE"):
        read_colmap_model(tmp_path / "sparse" / "0")


def test_colmap_missing_image_names_file_and_line(tmp_path):
    colmap_project(tmp_path, "PINHOLE 96 64 80 80 48 32", n=3)
    (tmp_path / "images" / "img2.png").unlink()
    # image lines are file lines 4, 6, 8 (three comment lines first)
    with pytest.raises(InputError, match=r"images\.txt:8: .*img2\.png"):
        read_colmap_model(tmp_path / "sparse" / "0")


@pytest.mark.parametrize("damage,pattern", [
    (lambda m: (m / "cameras.txt").write_text("1 PINHOLE 96 64 80 x 48 32\n"), r"cameras\.txt:1"),
    (lambda m: (m / "cameras.txt").write_text("1 PINHOLE 96 64 80 48 32\n"), r"cameras\.txt:1.*4"),
    (lambda m: (m / "cameras.txt").write_text("2 PINHOLE 96 64 80 80 48 32\n"),
     r"images\.txt:4.*camera 1"),
    (lambda m: (m / "images.txt").write_text("1 1 0 0 0 0 0 zero 1 img0.jpg\n\n"), r"images\.txt:1"),
    (lambda m: (m / "cameras.txt").write_text("1 PINHOLE 90 64 80 80 48 32\n"), r"img0\.jpg.*96x64"),
])
def test_colmap_bad_numbers(tmp_path, damage, pattern):
    colmap_project(tmp_path, "PINHOLE 96 64 80 80 48 32", n=1)
    damage(tmp_path / "sparse" / "0")
    with pytest.raises(InputError, match=pattern):
        read_colmap_model(tmp_path / "sparse" / "0")


# ---------------------------------------------------------------- detection

def test_read_frames_picks_reader(tmp_path):
    make_ace(tmp_path / "S" / "train", n=3, seed=1)
    make_ace(tmp_path / "S" / "test", n=2, seed=2)
    assert len(read_frames(tmp_path / "S")) == 3
    assert len(read_frames(tmp_path / "S", ReadOptions(split="test"))) == 2
    assert [f.name for f in read_frames(tmp_path / "S" / "test")] == ["a0", "a1"]

    poses, _ = colmap_project(tmp_path / "P", "PINHOLE 96 64 80 80 48 32", n=2)
    for p in (tmp_path / "P", tmp_path / "P" / "sparse" / "0"):
        frames = read_frames(p)
        assert [f.name for f in frames] == ["img0", "img1"]
        np.testing.assert_allclose(frames[1].pose, poses["img1"], atol=1e-9)

    flat = tmp_path / "Q" / "sparse"  # sparse/ holding the model, images at ../images
    flat.mkdir(parents=True)
    for f in (tmp_path / "P" / "sparse" / "0").iterdir():
        (flat / f.name).write_bytes(f.read_bytes())
    (tmp_path / "Q" / "images").symlink_to(tmp_path / "P" / "images")
    assert len(read_frames(tmp_path / "Q")) == 2

    (tmp_path / "nothing").mkdir()
    with pytest.raises(InputError, match="cameras.txt"):
        read_frames(tmp_path / "nothing")
    with pytest.raises(InputError, match="no such"):
        read_frames(tmp_path / "missing")
    (tmp_path / "B" / "sparse" / "0").mkdir(parents=True)
    (tmp_path / "B" / "sparse" / "0" / "cameras.bin").write_bytes(b"\0")
    with pytest.raises(InputError, match=r"sparse/0/images\.bin: not found"):
        read_frames(tmp_path / "B")  # part of a binary model: detected, the missing file named
    (tmp_path / "B" / "sparse" / "0" / "images.bin").write_bytes(b"\0")
    with pytest.raises(InputError, match=r"sparse/0/cameras\.bin: file ends inside the cameras count"):
        read_frames(tmp_path / "B")


def _decomposed_K() -> np.ndarray:
    """K from decomposing a projection matrix, with the sub-pixel skew such K keep (the first
    row of a real multi-view dataset's K: 925.545640 0.000190 199.425402)."""
    import cv2
    K = np.array([[925.54564, 0.0, 199.425402], [0.0, 922.1, 148.7], [0.0, 0.0, 1.0]])
    R = cv2.Rodrigues(np.array([0.1, -0.2, 0.05]))[0]
    P = K @ np.hstack([R, np.array([[0.3], [-0.1], [2.0]])])
    K_dec = cv2.decomposeProjectionMatrix(P)[0]
    K_dec = K_dec / K_dec[2, 2]
    K_dec[0, 1] = 0.000190  # as the dataset's file has it, six decimals
    return K_dec


def test_a_decomposed_K_with_a_numerically_zero_skew_is_read_as_skew_free(tmp_path):
    folder, _ = make_ace(tmp_path / "d", n=3, calib="K")
    K = _decomposed_K()
    lines = [" ".join(f"{v:.6f}" for v in row) for row in K]
    assert lines[0] == "925.545640 0.000190 199.425402"
    (folder / "calibration" / "a1.txt").write_text("\n".join(lines) + "\n")
    got = {fr.name: fr.K for fr in read_ace_folder(folder)}["a1"]
    assert got[0, 1] == 0.0 and got[1, 0] == 0.0
    np.testing.assert_allclose(got[[0, 0, 1, 1], [0, 2, 1, 2]], [925.54564, 199.425402,
                                                                   922.1, 148.7], atol=1e-5)


def test_a_real_skew_is_refused_with_its_value_and_the_tolerance(tmp_path):
    folder, _ = make_ace(tmp_path / "d", n=3, calib="K")
    write_txt(folder / "calibration" / "a1.txt", [[500, 0.5, 24], [0, 500, 16], [0, 0, 1]])
    with pytest.raises(InputError) as ei:
        read_ace_folder(folder)
    msg = str(ei.value)
    assert "a1.txt" in msg and "0.5 px" in msg and "0.01 px" in msg and "\n" not in msg
