"""CameraInfo parsing and undistortion (io/camera_info.py, io/undistort.py; no ROS needed)."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from acesel_ros.io.camera_info import camera_model_from_fields, camera_model_from_msg
from acesel_ros.io.errors import DecodeError

RNG = np.random.default_rng(3)


# ----- CameraInfo -----
def test_camera_info_k_is_row_major():
    m = camera_model_from_fields([500, 0, 320.5, 0, 510, 240.25, 0, 0, 1], [0] * 5,
                                 "plumb_bob", 640, 480)
    assert m.K[0, 0] == 500 and m.K[1, 1] == 510
    assert m.K[0, 2] == 320.5 and m.K[1, 2] == 240.25  # column-major would put cx at K[2, 0]
    assert m.K[2].tolist() == [0, 0, 1]
    assert not m.distorted and (m.width, m.height) == (640, 480)


@pytest.mark.parametrize("k,reason", [
    ([float("nan"), 0, 320, 0, 500, 240, 0, 0, 1], "NaN"),
    ([500, 0, 320, 0, float("inf"), 240, 0, 0, 1], "NaN or inf"),
    ([0] * 9, "fx=0 fy=0 is not positive"),
    ([500, 0, 320, 0, -5, 240, 0, 0, 1], "fy=-5 is not positive"),
    ([500, 0, 320, 0, 500, 240], "has 6 values, expected 9"),
    ([500, 0, 320, 0, 500, 240, 0, 0, 0], "last row"),
])
def test_camera_info_bad_k_rejected(k, reason):
    with pytest.raises(DecodeError) as e:
        camera_model_from_fields(k, [], "plumb_bob", 640, 480)
    assert reason in str(e.value)


def test_camera_info_distortion_checks():
    k = [500, 0, 320, 0, 500, 240, 0, 0, 1]
    with pytest.raises(DecodeError, match="unsupported distortion_model 'weird'"):
        camera_model_from_fields(k, [0.1, 0, 0, 0, 0], "weird")
    assert not camera_model_from_fields(k, [0.0] * 5, "weird").distorted  # zeros: nothing to do
    with pytest.raises(DecodeError, match="NaN"):
        camera_model_from_fields(k, [float("nan"), 0, 0, 0, 0], "plumb_bob")
    with pytest.raises(DecodeError, match="binning"):
        camera_model_from_fields(k, [], "plumb_bob", 640, 480, binning_x=2)
    assert camera_model_from_fields(k, [0.1, 0, 0, 0, 0], "plumb_bob").distorted


def test_image_size_must_match_camera_info():
    m = camera_model_from_fields([500, 0, 320, 0, 500, 240, 0, 0, 1], [], "", 640, 480)
    m.check_image_size(640, 480)
    with pytest.raises(DecodeError, match="image is 320x240 but camera_info is for 640x480"):
        m.check_image_size(320, 240)
    camera_model_from_fields([500, 0, 320, 0, 500, 240, 0, 0, 1]).check_image_size(99, 77)


def test_camera_model_from_msg_fields():
    from sensor_msgs.msg import CameraInfo
    msg = CameraInfo(width=64, height=48, distortion_model="plumb_bob")
    msg.k = [50.0, 0.0, 31.5, 0.0, 52.0, 23.5, 0.0, 0.0, 1.0]
    msg.d = [0.0] * 5
    m = camera_model_from_msg(msg)
    assert m.K.tolist() == [[50, 0, 31.5], [0, 52, 23.5], [0, 0, 1]]


# ----- undistortion -----
def test_zero_distortion_is_identity():
    img = RNG.integers(0, 256, (48, 64, 3), dtype=np.uint8)
    m = camera_model_from_fields([50, 0, 32, 0, 50, 24, 0, 0, 1], [0.0] * 5, "plumb_bob")
    und = m.undistorter
    out = und(img)
    np.testing.assert_array_equal(out, img)
    assert und.cached == 0


def _blob_centroid(img):
    ys, xs = np.mgrid[: img.shape[0], : img.shape[1]]
    w = img.astype(np.float64)
    w[w < 0.2 * w.max()] = 0
    return np.array([(w * xs).sum() / w.sum(), (w * ys).sum() / w.sum()])


def _blob(h, w, centre, sigma=2.0):
    ys, xs = np.mgrid[:h, :w]
    g = np.exp(-((xs - centre[0]) ** 2 + (ys - centre[1]) ** 2) / (2 * sigma ** 2))
    return (255 * g).astype(np.uint8)


@pytest.mark.parametrize("model,D", [("plumb_bob", [-0.3, 0.1, 0.001, -0.002, 0.0]),
                                     ("equidistant", [0.05, -0.02, 0.01, 0.0])])
def test_undistortion_moves_a_point_to_its_pinhole_position(model, D):
    K = np.array([[300.0, 0, 160], [0, 300.0, 120], [0, 0, 1]])
    pu = np.array([265.0, 205.0])  # where the point is in the undistorted (pinhole) image
    ray = np.array([[[(pu[0] - 160) / 300, (pu[1] - 120) / 300, 1.0]]])
    if model == "equidistant":
        pd = cv2.fisheye.projectPoints(ray, np.zeros(3), np.zeros(3), K, np.array(D))[0]
    else:
        pd = cv2.projectPoints(ray, np.zeros(3), np.zeros(3), K, np.array(D))[0]
    pd = pd.reshape(2)
    assert np.linalg.norm(pd - pu) > 5  # the distortion really moves it
    m = camera_model_from_fields(K.reshape(-1), D, model, 320, 240)
    und = m.undistorter
    out = und(_blob(240, 320, pd))
    np.testing.assert_allclose(_blob_centroid(out), pu, atol=0.6)
    und(_blob(240, 320, pd))
    assert und.cached == 1  # same calibration: maps reused


# ----- rules both the bag and the node follow -----
K9 = [500, 0, 320, 0, 510, 240, 0, 0, 1]
P12 = [400, 0, 300, 0, 0, 410, 200, 0, 0, 0, 1, 0]


def test_rectified_topic_takes_the_projection_matrix():
    from acesel_ros.io.camera_info import is_rectified_topic
    m = camera_model_from_fields(K9, [0.1, 0, 0, 0, 0], "plumb_bob", 640, 480, p=P12,
                                 rectified=True)
    assert m.K.tolist() == [[400, 0, 300], [0, 410, 200], [0, 0, 1]] and not m.distorted
    raw = camera_model_from_fields(K9, [0.1, 0, 0, 0, 0], "plumb_bob", 640, 480, p=P12)
    assert raw.K[0, 0] == 500 and raw.distorted
    # an unusable P (all zeros, as uncalibrated drivers publish) falls back to k and d
    assert camera_model_from_fields(K9, [0.1, 0, 0, 0, 0], "plumb_bob", p=[0] * 12,
                                    rectified=True).K[0, 0] == 500
    assert is_rectified_topic("/cam/image_rect_color")
    assert is_rectified_topic("/cam/image_rect/compressed")
    assert not is_rectified_topic("/cam/image_raw") and not is_rectified_topic("/rect/image")


def test_model_names_and_coefficient_counts():
    assert camera_model_from_fields(K9, [0.1, 0, 0, 0, 0], "").distorted  # empty: standard
    fish = camera_model_from_fields(K9, [0.1, 0.01, 0, 0, 0], "fisheye")
    assert fish.fisheye and fish.D.tolist() == [0.1, 0.01, 0, 0]
    with pytest.raises(DecodeError, match="d has 3 values, equidistant needs 4"):
        camera_model_from_fields(K9, [0.1, 0, 0], "equidistant")
    with pytest.raises(DecodeError, match="d has 6 values, not a valid plumb_bob model"):
        camera_model_from_fields(K9, [0.1] * 6, "plumb_bob")
    with pytest.raises(DecodeError, match=r"region of interest \(roi\)"):
        camera_model_from_fields(K9, [], "plumb_bob", 640, 480, roi_width=320, roi_height=240)
    assert not camera_model_from_fields(K9, [], "", 640, 480, roi_width=640,
                                        roi_height=480).distorted


def test_ros1_field_spelling():
    from types import SimpleNamespace
    msg = SimpleNamespace(K=K9, D=[0.0] * 5, P=P12, distortion_model="plumb_bob", width=640,
                          height=480, binning_x=0, binning_y=0,
                          roi=SimpleNamespace(width=0, height=0))
    assert camera_model_from_msg(msg).K[1, 1] == 510
    assert camera_model_from_msg(msg, rectified=True).K[1, 1] == 410


def test_camera_info_numerically_zero_skew_is_zeroed_and_a_real_one_refused():
    m = camera_model_from_fields([925.54564, 0.000190, 199.4, 0, 922.1, 148.7, 0, 0, 1],
                                 [0] * 5, "plumb_bob", 400, 300)
    assert m.K[0, 1] == 0.0 and m.K[0, 0] == 925.54564
    with pytest.raises(DecodeError, match=r"camera_info k: skew K\[0\]\[1\] is 2 px; only a "
                       r"numerically zero skew \(\|skew\| <= 0.01 px"):
        camera_model_from_fields([500, 2.0, 320, 0, 500, 240, 0, 0, 1], [], "plumb_bob",
                                 640, 480)
