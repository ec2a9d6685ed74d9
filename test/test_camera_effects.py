"""acesel_lab.scenes.camera_effects: each effect changes the image the way its camera cause would."""
from __future__ import annotations

import numpy as np
import pytest

from acesel_lab.scenes import camera_effects as ce


def _stripes(vertical: bool) -> np.ndarray:
    img = np.zeros((64, 64), np.uint8)
    if vertical:
        img[:, ::8] = 255
    else:
        img[::8, :] = 255
    return img


def test_motion_blur_smears_along_its_direction_only():
    vertical = _stripes(vertical=True)       # edges across x
    horizontal = _stripes(vertical=False)    # edges across y
    along_x_v = ce.motion_blur(vertical, 7, 0.0)
    along_x_h = ce.motion_blur(horizontal, 7, 0.0)
    assert along_x_v[:, 8:56].std() < 0.5 * vertical[:, 8:56].std()   # blurred across its stripes
    assert np.array_equal(along_x_h[8:56, 8:56], horizontal[8:56, 8:56])  # untouched along them
    assert abs(float(along_x_v[8:56, 8:56].mean()) - float(vertical[8:56, 8:56].mean())) < 2
    along_y = ce.motion_blur(horizontal, 7, 90.0)
    assert along_y[8:56].std() < 0.5 * horizontal[8:56].std()
    assert np.array_equal(ce.motion_blur(vertical, 1, 30.0), vertical)


def test_exposure_ramp_goes_from_the_first_gain_to_the_last():
    img = np.full((100, 40), 100, np.uint8)
    out = ce.exposure_ramp(img, 0.8, 1.2)
    rows = out.mean(1)
    assert rows[0] == 80 and rows[-1] == 120 and np.all(np.diff(rows) >= 0)


def test_vignette_darkens_the_corners_not_the_centre():
    img = np.full((61, 81), 200, np.uint8)
    out = ce.vignette(img, 0.5)
    assert out[30, 40] == 200
    assert out[0, 0] == 100 and out[-1, -1] == 100
    assert 100 < out[30, 0] < 200


def test_jpeg_loses_detail_more_at_low_quality():
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (64, 64)).astype(np.uint8)
    low, high = ce.jpeg(img, 10), ce.jpeg(img, 95)
    err = lambda x: np.abs(x.astype(int) - img).mean()
    assert low.shape == img.shape and low.dtype == np.uint8
    assert err(low) > 2 * err(high) > 0


def test_camera_effects_at_zero_and_one_probability():
    rng = np.random.default_rng(1)
    img = np.random.default_rng(2).integers(0, 256, (48, 64)).astype(np.uint8)
    assert np.array_equal(ce.camera_effects(img, rng, p=0.0), img)
    changed = ce.camera_effects(img, rng, p=1.0)
    assert changed.shape == img.shape and np.abs(changed.astype(int) - img).mean() > 5


def test_white_balance_scales_each_channel_and_changes_grey_by_surface_colour():
    from acesel_ros.core.frames import to_grey
    img = np.zeros((2, 2, 3), np.uint8)
    img[0] = (200, 100, 50)   # a warm surface
    img[1] = (50, 100, 200)   # a cool one
    warm = ce.white_balance(img, (1.2, 1.0, 0.8))
    np.testing.assert_array_equal(warm[0, 0], (240, 100, 40))
    np.testing.assert_array_equal(warm[1, 0], (60, 100, 160))
    np.testing.assert_array_equal(ce.white_balance(np.full((1, 1, 3), 250, np.uint8), (1.2, 1, 1))[0, 0],
                                  (255, 250, 250))  # saturates
    dg = to_grey(warm).astype(int) - to_grey(img).astype(int)
    assert dg[0, 0] > 0 > dg[1, 0]  # the warm surface brightens, the cool one darkens
    with pytest.raises(ValueError, match="RGB"):
        ce.white_balance(img[..., 0], (1, 1, 1))
