"""Multi-view training data for encoder pretraining: rendered rooms, many views each,
with exact depth and poses, so that which pixel of one view sees the same surface point as
a pixel of another is known exactly.

Scenes are rendered once into a cache folder (`.npz` per scene), so a resumed run does not
render again.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from acesel_ros.core.atomic import atomic_path

from .render import render
from .synthetic import RoomSpec, build_room, default_K, look_pose, random_lighting


def render_view_set(seed: int, n_views: int, height: int, width: int, pool: str) -> dict:
    """One random room and `n_views` views from random places inside it, random lighting."""
    rng = np.random.default_rng(seed)
    size = tuple(rng.uniform([4, 4, 2.5], [9, 8, 4]))
    spec = RoomSpec(size=size, n_boxes=int(rng.integers(3, 10)), n_posters=int(rng.integers(2, 10)),
                    plain_fraction=float(rng.uniform(0.0, 0.4)), pool=pool)
    quads = build_room(rng, spec)
    K = default_K(height, width) * np.array([[rng.uniform(0.8, 1.25)], [rng.uniform(0.8, 1.25)], [1]])
    K[0, 1] = 0
    images, depths, poses = [], [], []
    base = np.array([size[0] / 2, size[1] / 2, 1.5])
    for _ in range(n_views):
        p = base + rng.uniform(-1, 1, 3) * [size[0] / 4, size[1] / 4, 0.4]
        pose = look_pose(p, rng.uniform(0, 2 * np.pi), rng.normal(0, 0.2), rng.normal(0, 0.08))
        img, depth = render(quads, pose, K, height, width, random_lighting(rng, 1.0))
        images.append(img)
        depths.append(depth.astype(np.float16))
        poses.append(pose)
    return {"images": np.stack(images), "depths": np.stack(depths), "poses": np.stack(poses), "K": K}


def load_or_render(cache: Path, seed: int, n_views: int, height: int, width: int, pool: str) -> dict:
    f = Path(cache) / f"scene_{pool}_{seed:06d}_{n_views}_{height}x{width}.npz"
    if f.is_file():
        with np.load(f) as z:
            return {k: z[k] for k in z.files}
    data = render_view_set(seed, n_views, height, width, pool)
    with atomic_path(f) as tmp:  # the temporary keeps the .npz suffix, so np.savez adds none
        np.savez(tmp, **data)
    return data


def correspondences(scene: dict, a: int, b: int, n: int, rng: np.random.Generator,
                    stride: int = 8, tol: float = 0.02, with_world: bool = False):
    """Feature cells of view a and where their surface point lands in view b.

    Returns (cells_a (m, 2) int (row, col), pix_b (m, 2) float (x, y)) for up to n cells
    whose point is visible (not occluded, in front, inside) in view b; with `with_world`,
    also the points themselves (m, 3) float32, world frame, metres.
    """
    K, Ta, Tb = scene["K"], scene["poses"][a], scene["poses"][b]
    da = scene["depths"][a].astype(np.float32)
    db = scene["depths"][b].astype(np.float32)
    h, w = da.shape
    hf, wf = h // stride, w // stride
    rows, cols = np.mgrid[0:hf, 0:wf]
    rows, cols = rows.ravel(), cols.ravel()
    px = cols * stride + stride // 2
    py = rows * stride + stride // 2
    z = da[py, px]
    ok = z > 0
    rows, cols, px, py, z = rows[ok], cols[ok], px[ok], py[ok], z[ok]
    cam = np.linalg.inv(K) @ np.stack([px, py, np.ones_like(px)]).astype(np.float64) * z
    world = Ta[:3, :3] @ cam + Ta[:3, 3:4]
    Tb_inv = np.linalg.inv(Tb)
    cb = Tb_inv[:3, :3] @ world + Tb_inv[:3, 3:4]
    zb = cb[2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = (K @ cb)[:2] / zb
    inside = (zb > 0.1) & (uv[0] >= 4) & (uv[0] < w - 5) & (uv[1] >= 4) & (uv[1] < h - 5)
    idx = np.nonzero(inside)[0]
    ui = np.round(uv[0, idx]).astype(int)
    vi = np.round(uv[1, idx]).astype(int)
    vis = np.abs(db[vi, ui] - zb[idx]) < tol * zb[idx]
    idx = idx[vis]
    if idx.size > n:
        idx = rng.choice(idx, n, replace=False)
    cells, pix = np.stack([rows[idx], cols[idx]], 1), uv[:, idx].T.astype(np.float32)
    if with_world:
        return cells, pix, world[:, idx].T.astype(np.float32)
    return cells, pix


def photometric_augment(img: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Brightness/contrast/gamma jitter, blur and sensor noise on a uint8 grey image."""
    import cv2

    x = img.astype(np.float32) / 255.0
    x = np.clip(x * rng.uniform(0.7, 1.3) + rng.uniform(-0.1, 0.1), 0, 1) ** rng.uniform(0.75, 1.35)
    if rng.random() < 0.3:
        x = cv2.GaussianBlur(x, (0, 0), rng.uniform(0.5, 1.2))
    x = x + rng.normal(0, rng.uniform(0, 0.03), x.shape)
    return (np.clip(x, 0, 1) * 255).astype(np.uint8)
