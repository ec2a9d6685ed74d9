"""What a real camera does to an image that the renderer does not, on uint8 grey images
(white balance: on RGB images).

- `motion_blur`: the camera moving during the exposure, a line kernel of a length and angle;
- `exposure_ramp`: a rolling shutter under flickering light or auto-exposure settling, a gain
  that changes linearly from the first row to the last;
- `vignette`: lens fall-off, a gain of 1 at the centre falling as the squared radius to
  1 - strength at the corners;
- `jpeg`: compression artefacts (8x8 blocks, ringing), an encode and decode at a quality;
- `camera_effects`: each of them with a probability and a random strength, the augmentation
  `acesel-pretrain --camera-effects` adds after its photometric jitter.
- `white_balance`: the camera's colour gains off from the scene's light, per-channel gains on
  an RGB image. The renderer's images are grey, so it applies to real (colour) query images only:
  after the grey conversion it is a per-surface brightness change that depends on the surface's
  colour, which no grey-image effect reproduces.
"""
from __future__ import annotations

import cv2
import numpy as np


def motion_blur(img: np.ndarray, length_px: float, angle_deg: float) -> np.ndarray:
    """Average along a line of `length_px` pixels at `angle_deg` (0 = horizontal)."""
    n = max(1, int(round(length_px)))
    if n == 1:
        return img.copy()
    size = n if n % 2 else n + 1
    kernel = np.zeros((size, size), np.float32)
    kernel[size // 2, (size - n) // 2:(size - n) // 2 + n] = 1.0
    rot = cv2.getRotationMatrix2D(((size - 1) / 2, (size - 1) / 2), angle_deg, 1.0)
    kernel = cv2.warpAffine(kernel, rot, (size, size), flags=cv2.INTER_LINEAR)
    kernel /= kernel.sum()
    out = cv2.filter2D(img.astype(np.float32), -1, kernel, borderType=cv2.BORDER_REFLECT)
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


def exposure_ramp(img: np.ndarray, gain_first: float, gain_last: float) -> np.ndarray:
    """Multiply row r by a gain going linearly from `gain_first` (row 0) to `gain_last`."""
    gains = np.linspace(gain_first, gain_last, img.shape[0], dtype=np.float32)[:, None]
    return np.clip(np.rint(img.astype(np.float32) * gains), 0, 255).astype(np.uint8)


def vignette(img: np.ndarray, strength: float) -> np.ndarray:
    """Gain 1 - strength * (r / r_corner)^2, r the distance from the image centre."""
    h, w = img.shape
    y, x = np.mgrid[0:h, 0:w].astype(np.float32)
    r2 = ((x - (w - 1) / 2) ** 2 + (y - (h - 1) / 2) ** 2) / (((w - 1) / 2) ** 2 + ((h - 1) / 2) ** 2)
    return np.clip(np.rint(img.astype(np.float32) * (1.0 - strength * r2)), 0, 255).astype(np.uint8)


def jpeg(img: np.ndarray, quality: int) -> np.ndarray:
    """The image after a JPEG encode and decode at `quality` (1-100)."""
    ok, data = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise RuntimeError("OpenCV could not encode a JPEG")
    return cv2.imdecode(data, cv2.IMREAD_GRAYSCALE)


def white_balance(rgb: np.ndarray, gains: tuple[float, float, float]) -> np.ndarray:
    """Multiply the R, G, B channels of a uint8 H x W x 3 image by `gains`."""
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"white_balance needs an H x W x 3 RGB image, got shape {rgb.shape}")
    g = np.asarray(gains, np.float32).reshape(1, 1, 3)
    return np.clip(np.rint(rgb.astype(np.float32) * g), 0, 255).astype(np.uint8)


def camera_effects(img: np.ndarray, rng: np.random.Generator, p: float = 0.3) -> np.ndarray:
    """Each effect with probability `p`, in the order a camera applies them (optics, exposure,
    motion, compression): vignetting 0.2-0.6, an exposure ramp of 0.75-1.3 at either end, a
    motion blur of 2-9 px at any angle, JPEG at quality 20-70."""
    out = img
    if rng.random() < p:
        out = vignette(out, rng.uniform(0.2, 0.6))
    if rng.random() < p:
        out = exposure_ramp(out, rng.uniform(0.75, 1.3), rng.uniform(0.75, 1.3))
    if rng.random() < p:
        out = motion_blur(out, rng.uniform(2, 9), rng.uniform(0, 180))
    if rng.random() < p:
        out = jpeg(out, int(rng.integers(20, 71)))
    return out
