"""Texture sources for synthetic scenes: photographs shipped by scikit-image and
procedural patterns (noise, stripes, blobs, tiles), all as float32 grey in [0, 1].

Photographs are split into two disjoint pools so that the encoder can be pretrained on
one and judged on scenes textured from the other (`HELD_OUT`).
"""
from __future__ import annotations

from functools import lru_cache

import cv2
import numpy as np

PRETRAIN_PHOTOS = ("brick", "camera", "chelsea", "coins", "grass", "hubble_deep_field",
                   "immunohistochemistry", "moon", "page", "retina", "cell")
HELD_OUT_PHOTOS = ("astronaut", "coffee", "rocket", "gravel", "clock", "text")


@lru_cache(maxsize=None)
def photo(name: str) -> np.ndarray:
    """A scikit-image sample photograph as float32 grey [0, 1], at most 512 px wide."""
    import skimage.data

    img = np.asarray(getattr(skimage.data, name)())
    if img.ndim == 3:
        img = cv2.cvtColor(img[:, :, :3].astype(np.uint8), cv2.COLOR_RGB2GRAY)
    img = img.astype(np.float32)
    img = (img - img.min()) / max(1e-6, float(img.max() - img.min()))
    s = 512 / max(img.shape)
    if s < 1:
        img = cv2.resize(img, None, fx=s, fy=s, interpolation=cv2.INTER_AREA)
    return img


def _fractal_noise(rng: np.random.Generator, size: int, octaves: int = 5) -> np.ndarray:
    out = np.zeros((size, size), np.float32)
    amp, total = 1.0, 0.0
    for o in range(octaves):
        n = 2 ** (o + 2)
        grid = rng.random((n, n)).astype(np.float32)
        out += amp * cv2.resize(grid, (size, size), interpolation=cv2.INTER_CUBIC)
        total += amp
        amp *= 0.55
    return out / total


def procedural(rng: np.random.Generator, size: int = 256) -> np.ndarray:
    """One random procedural texture, float32 grey [0, 1]."""
    kind = rng.integers(0, 5)
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float32) / size
    if kind == 0:
        t = _fractal_noise(rng, size)
    elif kind == 1:  # stripes modulated by noise
        f = rng.uniform(3, 12)
        a = rng.uniform(0, np.pi)
        t = 0.5 + 0.5 * np.sin(2 * np.pi * f * (np.cos(a) * xx + np.sin(a) * yy)
                               + 4 * _fractal_noise(rng, size))
    elif kind == 2:  # random blobs / discs
        t = np.full((size, size), rng.uniform(0.2, 0.8), np.float32)
        for _ in range(int(rng.integers(15, 50))):
            c = tuple(int(v) for v in rng.integers(0, size, 2))
            cv2.circle(t, c, int(rng.integers(3, size // 6)), float(rng.random()), -1)
    elif kind == 3:  # tiles with random grey levels
        n = int(rng.integers(3, 9))
        t = cv2.resize(rng.random((n, n)).astype(np.float32), (size, size),
                       interpolation=cv2.INTER_NEAREST)
        t[(np.arange(size) % (size // n)) < 2, :] = 0.1
        t[:, (np.arange(size) % (size // n)) < 2] = 0.1
    else:  # random rectangles and lines ("posters")
        t = np.full((size, size), rng.uniform(0.3, 0.9), np.float32)
        for _ in range(int(rng.integers(10, 30))):
            p = rng.integers(0, size, 2)
            q = p + rng.integers(4, size // 3, 2)
            cv2.rectangle(t, tuple(int(v) for v in p), tuple(int(v) for v in q), float(rng.random()),
                          -1 if rng.random() < 0.6 else 2)
    t = t.astype(np.float32)
    return (t - t.min()) / max(1e-6, float(t.max() - t.min()))


POOLS = ("pretrain", "held_out", "packages")


def texture(rng: np.random.Generator, pool: str = "pretrain") -> np.ndarray:
    """A random texture: a photograph from `pool` or procedural.

    Pools: "pretrain" (PRETRAIN_PHOTOS), "held_out" (HELD_OUT_PHOTOS, for every evaluation
    scene) and "packages" (the Debian packages' images of texture_packages.py, else
    PRETRAIN_PHOTOS; pretraining only)."""
    if pool not in POOLS:
        raise ValueError(f"unknown texture pool {pool!r} (choose from {', '.join(POOLS)})")
    photos = HELD_OUT_PHOTOS if pool == "held_out" else PRETRAIN_PHOTOS
    if rng.random() < 0.6:
        img = None
        if pool == "packages" and rng.random() < 0.85:
            from .texture_packages import package_photo

            img = package_photo(rng)
        if img is None:
            img = photo(photos[int(rng.integers(0, len(photos)))])
        if rng.random() < 0.5:
            img = img[:, ::-1]
        return np.ascontiguousarray(img)
    return procedural(rng)
