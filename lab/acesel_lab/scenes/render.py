"""A small exact ray caster for scenes made of textured rectangles (numpy only).

Every pixel ray is intersected with every rectangle; the nearest hit gives the texture
value (bilinear, tiled), Lambertian shading from one directional light plus ambient, and
exact camera-z depth. This is enough for rooms, boxes, façades and occluders, and it is
exact: depth, poses and intrinsics are ground truth by construction.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class Quad:
    """Rectangle origin + a*u + b*v for a, b in [0, 1]; texture tiled every `tile` metres."""

    origin: np.ndarray
    u: np.ndarray
    v: np.ndarray
    texture: np.ndarray | None  # float32 HxW in [0, 1]; None = plain surface
    albedo: float = 0.7
    contrast: float = 1.0
    tile: float = 2.0
    detail: np.ndarray | None = None  # optional fine texture mixed in, tiled every `detail_tile` m
    detail_tile: float = 0.5

    @property
    def normal(self) -> np.ndarray:
        n = np.cross(self.u, self.v)
        return n / np.linalg.norm(n)


@dataclass
class Lighting:
    direction: np.ndarray = field(default_factory=lambda: np.array([0.3, -1.0, 0.5]))
    ambient: float = 0.55
    diffuse: float = 0.45
    gain: float = 1.0
    gamma: float = 1.0


def _sample(tex: np.ndarray, s: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Bilinear lookup with wrap-around; s, t in texels."""
    h, w = tex.shape
    x0 = np.floor(s).astype(np.int64)
    y0 = np.floor(t).astype(np.int64)
    fx = (s - x0).astype(np.float32)
    fy = (t - y0).astype(np.float32)
    x0 %= w
    y0 %= h
    x1 = (x0 + 1) % w
    y1 = (y0 + 1) % h
    top = tex[y0, x0] * (1 - fx) + tex[y0, x1] * fx
    bot = tex[y1, x0] * (1 - fx) + tex[y1, x1] * fx
    return top * (1 - fy) + bot * fy


def render(quads: list[Quad], pose: np.ndarray, K: np.ndarray, height: int, width: int,
           light: Lighting | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Render (grey uint8 HxW, depth float32 HxW metres; 0 where no surface)."""
    light = light or Lighting()
    ys, xs = np.mgrid[0:height, 0:width].astype(np.float64)
    pix = np.stack([xs.ravel(), ys.ravel(), np.ones(xs.size)], 1)  # pixel centres at integers
    rays_cam = pix @ np.linalg.inv(K).T  # z = 1, so the ray parameter is camera-z depth
    R, c = pose[:3, :3], pose[:3, 3]
    rays = rays_cam @ R.T
    best = np.full(rays.shape[0], np.inf)
    value = np.zeros(rays.shape[0], np.float32)
    ldir = np.asarray(light.direction, float)
    ldir = ldir / np.linalg.norm(ldir)
    for q in quads:
        n = q.normal
        denom = rays @ n
        with np.errstate(divide="ignore", invalid="ignore"):
            t = ((q.origin - c) @ n) / denom
        cand = (t > 1e-3) & (t < best) & (np.abs(denom) > 1e-9)
        if not cand.any():
            continue
        idx = np.nonzero(cand)[0]
        p = c + rays[idx] * t[idx, None] - q.origin
        lu, lv = np.linalg.norm(q.u), np.linalg.norm(q.v)
        a = p @ q.u / lu ** 2
        b = p @ q.v / lv ** 2
        inside = (a >= 0) & (a <= 1) & (b >= 0) & (b <= 1)
        idx, a, b = idx[inside], a[inside], b[inside]
        if idx.size == 0:
            continue
        best[idx] = t[idx]
        if q.texture is None:
            tex = np.full(idx.size, q.albedo, np.float32)
        else:
            th, tw = q.texture.shape
            scale = max(th, tw) / q.tile
            raw = _sample(q.texture, a * lu * scale, b * lv * scale)
            if q.detail is not None:
                dh, dw = q.detail.shape
                ds = max(dh, dw) / q.detail_tile
                raw = 0.65 * raw + 0.35 * _sample(q.detail, a * lu * ds, b * lv * ds)
            tex = q.albedo + q.contrast * (raw - 0.5) * 0.9
        # two-sided Lambertian shading
        shade = light.ambient + light.diffuse * abs(float(n @ -ldir))
        value[idx] = tex * shade
    img = np.clip(light.gain * np.clip(value, 0, 1) ** light.gamma, 0, 1)
    depth = np.where(np.isfinite(best), best, 0.0).astype(np.float32)
    return (img.reshape(height, width) * 255 + 0.5).astype(np.uint8), depth.reshape(height, width)
