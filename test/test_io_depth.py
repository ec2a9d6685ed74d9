"""Depth images -> float32 metres (io/depth.py) and the raw buffer rules they share with camera
images (io/raw.py): byte order, padded rows, a last row without its padding."""
import cv2
import numpy as np
import pytest

from acesel_ros.core.errors import InputError
from acesel_ros.io.depth import decode_depth_msg, depth_values
from acesel_ros.io.image import decode_image_msg


def _msg(**kw):
    from types import SimpleNamespace
    return SimpleNamespace(**kw)


def test_decode_big_endian_padded_and_compressed_depth():
    rng = np.random.default_rng(1)
    mm = rng.integers(1, 60000, (5, 7), dtype=np.uint16)
    rows = mm.astype(">u2").view(np.uint8).reshape(5, 14)
    data = np.concatenate([rows, np.full((5, 3), 9, np.uint8)], 1).reshape(-1)[:-3]  # last row unpadded
    msg = _msg(encoding="16UC1", height=5, width=7, step=17, is_bigendian=1, data=data)
    assert np.array_equal(decode_depth_msg(msg, compressed=False),
                          mm.astype(np.float32) * 0.001)
    grey = _msg(encoding="mono16", height=5, width=7, step=17, is_bigendian=1, data=data)
    assert np.array_equal(decode_image_msg(grey),
                          (mm / 257).astype(np.uint8))
    png = cv2.imencode(".png", mm)[1].reshape(-1)
    cd = _msg(format="16UC1; compressedDepth png", data=np.concatenate([np.zeros(12, np.uint8), png]))
    assert np.array_equal(decode_depth_msg(cd, compressed=True),
                          mm.astype(np.float32) * 0.001)
    with pytest.raises(InputError, match="does not fit 7x5 16UC1 with step 17"):
        decode_depth_msg(_msg(encoding="16UC1", height=5, width=7, step=17, is_bigendian=0,
                              data=data[:50]), compressed=False)


def test_one_unknown_rule_for_integer_and_float_depth():
    mm = np.array([[0, 1, 1234], [65534, 65535, 7]], np.uint16)
    want = np.array([[0, 0.001, 1.234], [65.534, 0, 0.007]], np.float32)
    d = depth_values(mm)
    assert d.dtype == np.float32
    np.testing.assert_allclose(d, want, rtol=1e-6, atol=0)
    assert d[0, 0] == 0 and d[1, 1] == 0
    np.testing.assert_allclose(depth_values(mm.astype(np.int32), 0.5)[1], [32767, 0, 3.5])
    assert depth_values(np.array([[-3, 4]], np.int64), 1.0).tolist() == [[0.0, 4.0]]
    f = depth_values(np.array([[np.nan, -1.0, np.inf, 2.5]], np.float64))
    assert f.dtype == np.float32 and f.tolist() == [[0.0, 0.0, 0.0, 2.5]]


def test_bag_depth_follows_the_same_rule():
    """65535 (and 0) are unknown in raw and compressed 16-bit depth messages too."""
    mm = np.array([[0, 65535, 1500], [65534, 2, 65535]], np.uint16)
    raw = _msg(encoding="16UC1", height=2, width=3, step=6, is_bigendian=0,
               data=mm.tobytes())
    png = cv2.imencode(".png", mm)[1].reshape(-1)
    for d in (decode_depth_msg(raw, compressed=False),
              decode_depth_msg(_msg(format="16UC1; png", data=png), compressed=True)):
        np.testing.assert_array_equal(d, depth_values(mm))
        assert d[0, 0] == d[0, 1] == d[1, 2] == 0 and d[0, 2] > 1.49
