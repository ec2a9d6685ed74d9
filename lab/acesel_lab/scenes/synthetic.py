"""Synthetic scenes: textured rooms with boxes and posters, rendered with exact depth,
poses and intrinsics, and written in ACE layout (train/ and test/ with rgb/, poses/,
calibration/ and depth/) for mapping and evaluation.

World frame: z up, metres. Cameras: OpenCV axes (x right, y down, z forward).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from acesel_ros.core.frames import Frame
from acesel_ros.core.geometry import intrinsics, make_pose

from .render import Lighting, Quad, render
from .textures import texture


@dataclass
class RoomSpec:
    size: tuple[float, float, float] = (6.0, 5.0, 3.0)  # x, y, z extent (metres)
    n_boxes: int = 6
    n_posters: int = 6
    plain_fraction: float = 0.25  # share of walls/floor/ceiling left textureless
    pool: str = "held_out"  # texture pool, see textures.py


def _box(lo: np.ndarray, hi: np.ndarray, tex_fn, albedo: float) -> list[Quad]:
    x0, y0, z0 = lo
    x1, y1, z1 = hi
    dx, dy, dz = hi - lo
    ex, ey, ez = np.eye(3)
    faces = [
        (np.array([x0, y0, z0]), ex * dx, ez * dz),  # y0 side
        (np.array([x0, y1, z0]), ex * dx, ez * dz),  # y1 side
        (np.array([x0, y0, z0]), ey * dy, ez * dz),  # x0 side
        (np.array([x1, y0, z0]), ey * dy, ez * dz),  # x1 side
        (np.array([x0, y0, z1]), ex * dx, ey * dy),  # top
    ]
    return [Quad(o, u, v, tex_fn(), albedo=albedo, tile=float(min(1.0, max(dx, dy, dz)))) for o, u, v in faces]


def build_room(rng: np.random.Generator, spec: RoomSpec = RoomSpec()) -> list[Quad]:
    """A closed room (floor, ceiling, 4 walls) with boxes on the floor and posters on walls."""
    X, Y, Z = spec.size
    ex, ey, ez = np.eye(3)

    def surface_tex():
        return None if rng.random() < spec.plain_fraction else texture(rng, spec.pool)

    def wall(origin, u, v, albedo):
        tex = surface_tex()
        if tex is None:
            return Quad(np.asarray(origin, float), u, v, None, albedo)
        # one copy of a photograph per surface, with a finer non-photo detail layer on top,
        # so that no two places on a wall look alike
        return Quad(np.asarray(origin, float), u, v, tex, albedo,
                    tile=float(max(np.linalg.norm(u), np.linalg.norm(v))) * rng.uniform(0.5, 1.0),
                    detail=texture(rng, spec.pool), detail_tile=rng.uniform(0.4, 0.9))

    quads = [
        wall(np.zeros(3), ex * X, ey * Y, rng.uniform(0.4, 0.7)),
        wall([0, 0, Z], ex * X, ey * Y, rng.uniform(0.6, 0.9)),
        wall(np.zeros(3), ex * X, ez * Z, rng.uniform(0.4, 0.8)),
        wall([0, Y, 0], ex * X, ez * Z, rng.uniform(0.4, 0.8)),
        wall(np.zeros(3), ey * Y, ez * Z, rng.uniform(0.4, 0.8)),
        wall([X, 0, 0], ey * Y, ez * Z, rng.uniform(0.4, 0.8)),
    ]
    centre = np.array([X / 2, Y / 2])
    for _ in range(spec.n_boxes):
        for _try in range(20):
            sz = rng.uniform([0.3, 0.3, 0.3], [1.2, 1.2, 1.6])
            xy = rng.uniform([0.1, 0.1], [X - 0.1 - sz[0], Y - 0.1 - sz[1]])
            if np.linalg.norm(xy + sz[:2] / 2 - centre) > 1.6:  # keep the middle free for cameras
                break
        lo = np.array([xy[0], xy[1], 0.0])
        quads += _box(lo, lo + sz, lambda: texture(rng, spec.pool), rng.uniform(0.3, 0.8))
    walls = [(np.array([0, 0.01, 0]), ex, X), (np.array([0, Y - 0.01, 0]), ex, X),
             (np.array([0.01, 0, 0]), ey, Y), (np.array([X - 0.01, 0, 0]), ey, Y)]
    for _ in range(spec.n_posters):
        base, along, length = walls[int(rng.integers(0, 4))]
        w, h = rng.uniform(0.5, 1.5), rng.uniform(0.4, 1.2)
        a = rng.uniform(0, length - w)
        z = rng.uniform(0.8, Z - h - 0.1)
        quads.append(Quad(base + along * a + ez * z, along * w, ez * h, texture(rng, spec.pool),
                          albedo=0.5, contrast=1.2, tile=max(w, h)))
    return quads


def look_pose(position: np.ndarray, yaw: float, pitch: float = 0.0, roll: float = 0.0) -> np.ndarray:
    """Camera-to-world pose at `position` looking along heading `yaw` (radians, about +z)."""
    fwd = np.array([np.cos(yaw) * np.cos(pitch), np.sin(yaw) * np.cos(pitch), np.sin(pitch)])
    right = np.cross(fwd, [0, 0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(fwd, right)
    R = np.stack([right, down, fwd], 1)
    c, s = np.cos(roll), np.sin(roll)
    R = R @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    return make_pose(R, position)


def loop_trajectory(rng: np.random.Generator, n: int, room: tuple[float, float, float],
                    radius: float, height: float, phase: float = 0.0, jitter: float = 0.1,
                    look_offset: float = 0.0) -> list[np.ndarray]:
    """n poses on an ellipse around the room centre, looking outwards with smooth wander."""
    X, Y, _ = room
    poses = []
    for i in range(n):
        a = phase + 2 * np.pi * i / n
        p = np.array([X / 2 + radius * 1.2 * np.cos(a), Y / 2 + radius * np.sin(a), height])
        p += rng.normal(0, jitter, 3) * [1, 1, 0.3]
        yaw = a + look_offset + 0.35 * np.sin(3 * a) + rng.normal(0, 0.05)
        pitch = 0.12 * np.sin(2 * a) + rng.normal(0, 0.03)
        roll = rng.normal(0, 0.03)
        poses.append(look_pose(p, yaw, pitch, roll))
    return poses


def default_K(height: int, width: int) -> np.ndarray:
    f = 0.9 * width  # ~58 degrees horizontal field of view
    return intrinsics(f, f, (width - 1) / 2, (height - 1) / 2)


def render_frames(quads: list[Quad], poses: list[np.ndarray], K: np.ndarray, height: int,
                  width: int, prefix: str, lights: list[Lighting] | None = None) -> list[Frame]:
    """Render each pose into an in-memory Frame (grey image + exact depth)."""
    frames = []
    for i, T in enumerate(poses):
        img, depth = render(quads, T, K, height, width, lights[i] if lights else None)
        frames.append(Frame(name=f"{prefix}{i:04d}", K=K.copy(), pose=T,
                            load_image=lambda im=img: im, load_depth=lambda d=depth: d,
                            source=f"synthetic:{prefix}{i:04d}"))
    return frames


def random_lighting(rng: np.random.Generator, strength: float = 1.0) -> Lighting:
    return Lighting(direction=rng.normal(0, 1, 3) + [0, 0, -2],
                    ambient=float(np.clip(0.55 + strength * rng.normal(0, 0.1), 0.3, 0.8)),
                    diffuse=float(np.clip(0.45 + strength * rng.normal(0, 0.1), 0.2, 0.7)),
                    gain=float(np.clip(1.0 + strength * rng.normal(0, 0.15), 0.6, 1.4)),
                    gamma=float(np.clip(1.0 + strength * rng.normal(0, 0.15), 0.7, 1.4)))


def room_and_loops(rng: np.random.Generator, spec: RoomSpec, n_train: int, n_test: int,
                   train_loop: tuple[float, float] = (1.0, 1.5),
                   test_loop: tuple[float, float] = (0.8, 1.35)):
    """A room and two camera loops in it, (radius, height) each: mapping frames on one, queries
    on the other, half a step out of phase and looking 0.1 rad off, so queries are new viewpoints
    of mapped surfaces. Returns (quads, train poses, test poses); draws from rng in that order."""
    quads = build_room(rng, spec)
    train = loop_trajectory(rng, n_train, spec.size, radius=train_loop[0], height=train_loop[1])
    test = loop_trajectory(rng, n_test, spec.size, radius=test_loop[0], height=test_loop[1],
                           phase=np.pi / max(1, n_test), look_offset=0.1)
    return quads, train, test


def generate_scene(out_dir, seed: int = 0, n_train: int = 80, n_test: int = 20, height: int = 480,
                   width: int | None = None, spec: RoomSpec | None = None,
                   lighting_change: float = 0.0) -> Path:
    """Write a synthetic room in ACE layout (train/ and test/, with depth/ as .npy).

    Mapping frames follow one loop, queries another (other radius, height and phase), so
    queries are new viewpoints of mapped surfaces. `lighting_change` > 0 perturbs the
    queries' lighting by that strength.
    """
    from acesel_ros.data.ace_layout import write_ace_folder

    rng = np.random.default_rng(seed)
    spec = spec or RoomSpec()
    width = width or int(round(height * 4 / 3))
    K = default_K(height, width)
    quads, train, test = room_and_loops(rng, spec, n_train, n_test)
    out = Path(out_dir)
    lights = [random_lighting(rng, lighting_change) for _ in test] if lighting_change > 0 else None
    write_ace_folder(render_frames(quads, train, K, height, width, "map_"), out / "train")
    write_ace_folder(render_frames(quads, test, K, height, width, "query_", lights), out / "test")
    return out
