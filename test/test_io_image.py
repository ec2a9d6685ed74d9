"""Image decoding without cv_bridge: sensor_msgs/Image and CompressedImage payloads (io/image.py)."""
from __future__ import annotations

import array

import cv2
import numpy as np
import pytest

from acesel_ros.io.errors import DecodeError
from acesel_ros.io.image import decode_compressed, decode_image, decode_image_msg

RNG = np.random.default_rng(3)


def padded(rows: np.ndarray, step: int, fill: int = 0xAB) -> bytes:
    """Row bytes (h x row_bytes uint8) padded with `fill` to `step` bytes per row."""
    h, n = rows.shape
    out = np.full((h, step), fill, np.uint8)
    out[:, :n] = rows
    return out.tobytes()


def test_mono8_with_step_padding():
    img = RNG.integers(0, 256, (5, 7), dtype=np.uint8)
    out = decode_image(5, 7, "mono8", 12, False, padded(img, 12))
    assert out.dtype == np.uint8 and out.shape == (5, 7)
    np.testing.assert_array_equal(out, img)
    np.testing.assert_array_equal(decode_image(5, 7, "8UC1", 7, False, img.tobytes()), img)


def test_mono8_accepts_message_buffer_types():
    img = RNG.integers(0, 256, (3, 4), dtype=np.uint8)
    for data in (img.tobytes(), bytearray(img.tobytes()), array.array("B", img.tobytes()),
                 img.reshape(-1).tolist()):
        np.testing.assert_array_equal(decode_image(3, 4, "mono8", 4, 0, data), img)


def test_mono16_little_and_big_endian_scaled_by_1_over_257():
    v = np.array([[0, 257, 65535], [512, 1000, 30000]], np.uint16)
    want = np.array([[0, 1, 255], [1, 3, 116]], np.uint8)  # floor(v / 257)
    le = v.astype("<u2").view(np.uint8).reshape(2, 6)
    be = v.astype(">u2").view(np.uint8).reshape(2, 6)
    np.testing.assert_array_equal(decode_image(2, 3, "mono16", 6, False, le.tobytes()), want)
    np.testing.assert_array_equal(decode_image(2, 3, "mono16", 6, True, be.tobytes()), want)
    # the flag matters: big-endian bytes read as little-endian give other values
    assert not np.array_equal(decode_image(2, 3, "mono16", 6, False, be.tobytes()), want)
    # odd padding (step 7) still lines the rows up
    np.testing.assert_array_equal(decode_image(2, 3, "16UC1", 7, True, padded(be, 7)), want)


@pytest.mark.parametrize("encoding,order", [("rgb8", [0, 1, 2]), ("bgr8", [2, 1, 0]),
                                            ("rgba8", [0, 1, 2, None]),
                                            ("bgra8", [2, 1, 0, None])])
def test_colour_encodings_give_rgb(encoding, order):
    rgb = RNG.integers(0, 256, (4, 5, 3), dtype=np.uint8)
    n = len(order)
    raw = np.zeros((4, 5, n), np.uint8)
    for k, src in enumerate(order):
        raw[..., k] = 77 if src is None else rgb[..., src]  # alpha 77
    step = 5 * n + 3
    out = decode_image(4, 5, encoding, step, False, padded(raw.reshape(4, -1), step))
    assert out.shape == (4, 5, 3) and out.dtype == np.uint8 and out.flags.c_contiguous
    np.testing.assert_array_equal(out, rgb)


def test_known_pixel_order_bgr8():
    out = decode_image(1, 1, "bgr8", 3, False, bytes([10, 20, 30]))
    assert out[0, 0].tolist() == [30, 20, 10]


def test_output_does_not_alias_the_message_buffer():
    data = bytearray(range(12))
    out = decode_image(3, 4, "mono8", 4, False, data)
    data[0] = 99
    assert out[0, 0] == 0


@pytest.mark.parametrize("args,reason", [
    ((2, 2, "yuv422", 4, False, bytes(8)), "unsupported encoding 'yuv422'"),
    ((2, 3, "mono8", 3, False, bytes(5)), "data has 5 bytes, expected step*height = 3*2 = 6"),
    ((2, 3, "mono8", 3, False, bytes(7)), "data has 7 bytes"),
    ((2, 3, "rgb8", 8, False, bytes(16)), "step 8 < width*bytes_per_pixel = 3*3 = 9"),
    ((2, 3, "mono16", 5, False, bytes(10)), "step 5 < width*bytes_per_pixel = 3*2 = 6"),
    ((0, 3, "mono8", 3, False, b""), "zero-size image (3x0)"),
    ((2, 0, "mono8", 0, False, b""), "zero-size image (0x2)"),
])
def test_bad_images_raise_with_reason(args, reason):
    with pytest.raises(DecodeError) as e:
        decode_image(*args)
    assert reason in str(e.value)
    assert isinstance(e.value, ValueError) and "\n" not in str(e.value)


def test_decode_image_msg_reads_fields():
    class Msg:
        height, width, encoding, step, is_bigendian = 1, 2, "rgb8", 6, 0
        data = bytes([1, 2, 3, 4, 5, 6])
    assert decode_image_msg(Msg()).tolist() == [[[1, 2, 3], [4, 5, 6]]]


def test_compressed_png_grey_and_colour_exact():
    g = RNG.integers(0, 256, (6, 9), dtype=np.uint8)
    np.testing.assert_array_equal(decode_compressed("png", cv2.imencode(".png", g)[1]), g)
    rgb = RNG.integers(0, 256, (6, 9, 3), dtype=np.uint8)
    png = cv2.imencode(".png", rgb[:, :, ::-1].copy())[1].tobytes()  # OpenCV writes BGR
    np.testing.assert_array_equal(decode_compressed("rgb8; png compressed bgr8", png), rgb)


def test_compressed_jpeg_and_errors():
    g = np.tile(np.arange(0, 256, 4, dtype=np.uint8), (32, 1))
    out = decode_compressed("jpeg", cv2.imencode(".jpg", g, [cv2.IMWRITE_JPEG_QUALITY, 95])[1])
    assert out.shape == g.shape and np.abs(out.astype(int) - g).mean() < 3
    with pytest.raises(DecodeError, match="cannot decode"):
        decode_compressed("jpeg", b"not a jpeg at all")
    with pytest.raises(DecodeError, match="no data"):
        decode_compressed("jpeg", b"")
    with pytest.raises(DecodeError, match="depth"):
        decode_compressed("16UC1; compressedDepth png", b"\x00" * 20)


def test_last_row_may_come_without_its_padding():
    img = RNG.integers(0, 256, (3, 4), dtype=np.uint8)
    data = padded(img, 6)[:-2]  # 6 * 2 + 4 bytes
    np.testing.assert_array_equal(decode_image(3, 4, "mono8", 6, False, data), img)
    with pytest.raises(DecodeError, match="data has 15 bytes, expected step\\*height = 6\\*3 = "
                                          "18; it does not fit 4x3 mono8 with step 6"):
        decode_image(3, 4, "mono8", 6, False, data[:-1])


def test_encoding_names_any_case():
    img = RNG.integers(0, 256, (2, 3, 3), dtype=np.uint8)
    np.testing.assert_array_equal(decode_image(2, 3, "RGB8", 9, False, img.tobytes()), img)
    np.testing.assert_array_equal(decode_image(2, 3, "8uc1", 3, False, img[:, :, 0].tobytes()),
                                  img[:, :, 0])
