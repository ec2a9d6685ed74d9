"""Depth images -> float32 metres (io/depth.py) and the raw buffer rules they share with camera
images (io/raw.py): byte order, padded rows, a last row without its padding."""
import cv2
import numpy as np
import pytest

from acesel_ros.core.errors import InputError
from acesel_ros.io.depth import decode_depth_msg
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
