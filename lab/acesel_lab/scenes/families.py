"""Scene families for the sampling ablation: generated scenes that stress what the paper's
sampling is about (textureless walls, outdoor façades, large areas, lighting change and
moving occluders). Each is deterministic from its seed and written in ACE layout (train/ and
test/ with rgb/, poses/, calibration/) with exact depth (`depth/*.npy`), by the ray caster of
render.py.

    room_plain          indoor room, walls mostly plain, a few textured boxes and posters
    facade              street walk along a textured building front; ground; sky (no surface)
    large               a ~100 m open street lined with wall segments and crates (for ensembles)
    lighting_occluders  a textured room; queries under other lighting with pedestrian-sized
                        boxes in view that the mapping frames never saw
    building            one floor: six rooms either side of a corridor, a robot walk through
                        all of them (building.py)

World frame: z up, metres. Pixels with no surface (sky) have depth 0 (= unknown) and are
painted with a smooth featureless gradient.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable

import cv2
import numpy as np

from acesel_ros.core.atomic import write_text_atomic
from acesel_ros.core.errors import InputError
from acesel_ros.core.frames import Frame

from .render import Lighting, Quad, render
from .synthetic import RoomSpec, default_K, look_pose, random_lighting, room_and_loops
from .textures import procedural, texture

POOL = "held_out"  # scenes are textured from photographs the encoder never saw in pretraining
EX, EY, EZ = np.eye(3)


@dataclass
class SceneDef:
    """Everything needed to render a family instance; `quads` is the static (mapped) geometry."""

    family: str
    seed: int
    quads: list[Quad]
    K: np.ndarray
    height: int
    width: int
    train: list[np.ndarray]
    test: list[np.ndarray]
    test_lights: list[Lighting] | None = None
    test_occluders: list[list[Quad]] | None = None  # extra quads per query frame only
    info: dict = field(default_factory=dict)

    def extent_m(self) -> float:
        """Largest horizontal extent (x or y) covered by the cameras, metres."""
        p = np.stack([T[:3, 3] for T in self.train + self.test])
        return float(np.max(p[:, :2].max(0) - p[:, :2].min(0)))


def box(lo, hi, tex_fn: Callable[[], np.ndarray | None], albedo: float,
        tile: float | None = None) -> list[Quad]:
    """Axis-aligned box standing on its bottom face: 4 sides and the top."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    d = hi - lo
    t = float(tile or max(d))
    x0, y0, z0 = lo
    x1, y1, _ = hi
    faces = [((x0, y0, z0), EX * d[0], EZ * d[2]), ((x0, y1, z0), EX * d[0], EZ * d[2]),
             ((x0, y0, z0), EY * d[1], EZ * d[2]), ((x1, y0, z0), EY * d[1], EZ * d[2]),
             ((x0, y0, hi[2]), EX * d[0], EY * d[1])]
    return [Quad(np.array(o, float), u, v, tex_fn(), albedo=albedo, tile=t) for o, u, v in faces]


def _textured(rng, origin, u, v, albedo=0.6, pool=POOL) -> Quad:
    """A surface with one copy of a texture and a fine detail layer (no two places alike)."""
    size = float(max(np.linalg.norm(u), np.linalg.norm(v)))
    return Quad(np.asarray(origin, float), np.asarray(u, float), np.asarray(v, float),
                texture(rng, pool), albedo, tile=size * rng.uniform(0.5, 1.0),
                detail=texture(rng, pool), detail_tile=rng.uniform(0.4, 0.9))


def _noise(rng, h: int, w: int, cells: int = 8) -> np.ndarray:
    g = rng.random((max(2, h * cells // max(h, w)), max(2, w * cells // max(h, w)))).astype(np.float32)
    return cv2.resize(g, (w, h), interpolation=cv2.INTER_CUBIC)


def facade_texture(rng, width_m: float, height_m: float, px_per_m: int = 40) -> np.ndarray:
    """A building front: wall tone with noise, rows of framed windows (lit or dark, some with
    blinds), a ground floor of shop windows and a door. Row 0 is the bottom (v grows upwards)."""
    w, h = int(width_m * px_per_m), int(height_m * px_per_m)
    tex = (rng.uniform(0.35, 0.75) + 0.12 * (_noise(rng, h, w, 24) - 0.5)
           + 0.06 * (_noise(rng, h, w, 96) - 0.5))
    floor_h = rng.uniform(2.8, 3.4)
    pitch = rng.uniform(1.8, 2.8)
    win_w, win_h = rng.uniform(0.8, 1.4), rng.uniform(1.2, 1.8)
    m = px_per_m
    # ground floor: two or three shop windows and a door
    shop_y0, shop_y1 = int(0.3 * m), int(min(floor_h - 0.4, 2.6) * m)
    x = rng.uniform(0.3, 1.0)
    while x < width_m - 1.0:
        sw = rng.uniform(1.0, 3.0) if rng.random() < 0.75 else 1.0
        x1 = min(x + sw, width_m - 0.3)
        val = rng.uniform(0.05, 0.3) if sw > 1.0 else rng.uniform(0.15, 0.5)
        cv2.rectangle(tex, (int(x * m), shop_y0), (int(x1 * m), shop_y1), float(val), -1)
        cv2.rectangle(tex, (int(x * m), shop_y0), (int(x1 * m), shop_y1), float(rng.uniform(0.7, 0.95)), 3)
        x = x1 + rng.uniform(0.4, 1.5)
    # upper floors: a window grid with per-window variation
    y = floor_h + (floor_h - win_h) / 2
    while y + win_h < height_m - 0.3:
        x = (width_m - pitch * int(width_m // pitch)) / 2 + (pitch - win_w) / 2
        while x + win_w < width_m:
            x0p, y0p, x1p, y1p = int(x * m), int(y * m), int((x + win_w) * m), int((y + win_h) * m)
            lit = rng.random() < 0.3
            cv2.rectangle(tex, (x0p, y0p), (x1p, y1p), float(rng.uniform(0.65, 0.95) if lit
                                                             else rng.uniform(0.05, 0.3)), -1)
            if rng.random() < 0.35:  # blinds pulled down part way (from the top: high rows)
                yb = int(y1p - rng.uniform(0.2, 0.9) * (y1p - y0p))
                cv2.rectangle(tex, (x0p, yb), (x1p, y1p), float(rng.uniform(0.5, 0.8)), -1)
            frame = float(rng.uniform(0.8, 1.0))
            cv2.rectangle(tex, (x0p, y0p), (x1p, y1p), frame, 2)
            cv2.line(tex, ((x0p + x1p) // 2, y0p), ((x0p + x1p) // 2, y1p), frame, 2)
            sill = float(rng.uniform(0.6, 0.9))
            cv2.rectangle(tex, (x0p - 4, y0p - 8), (x1p + 4, y0p - 2), sill, -1)
            x += pitch
        y += floor_h
    return np.clip(tex, 0, 1).astype(np.float32)


# ---------------------------------------------------------------------------------------------
# families


def _room_plain(rng, n_train, n_test, K, height, width) -> SceneDef:
    spec = RoomSpec(size=(6.0, 5.0, 3.0), n_boxes=4, n_posters=10, plain_fraction=0.85, pool=POOL)
    quads, train, test = room_and_loops(rng, spec, n_train, n_test)
    return SceneDef("room_plain", 0, quads, K, height, width, train, test,
                    info={"room_m": list(spec.size), "plain_fraction": spec.plain_fraction})


def _street_walk(rng, us, x0: float, x1: float, y: float, z: float, yaw0: float,
                 swing: float, period: float, phase: float, pitch: float) -> list[np.ndarray]:
    """Poses walking along +x at (y, z), at fractions `us` of [x0, x1], heading yaw0 with a
    sinusoidal look-around."""
    poses = []
    for u in us:
        x = x0 + (x1 - x0) * u
        p = np.array([x, y, z]) + rng.normal(0, 0.08, 3) * [1, 1, 0.3]
        yaw = yaw0 + swing * np.sin(2 * np.pi * x / period + phase) + rng.normal(0, 0.04)
        poses.append(look_pose(p, yaw, pitch + rng.normal(0, 0.03), rng.normal(0, 0.02)))
    return poses


def _even(n: int) -> np.ndarray:
    return (np.arange(n) + 0.5) / n


def _facade(rng, n_train, n_test, K, height, width) -> SceneDef:
    length, depth = 40.0, 10.0  # façade length along x; distance of the building line from y=0
    quads: list[Quad] = []
    x, prev = 0.0, None
    while x < length - 1e-6:
        w = min(rng.uniform(6.0, 10.0), length - x)
        h = rng.uniform(8.0, 15.0)
        y = depth + rng.uniform(0.0, 1.2)  # setback
        quads.append(Quad(np.array([x, y, 0.0]), EX * w, EZ * h, facade_texture(rng, w, h), 0.6,
                          tile=max(w, h), detail=texture(rng, POOL), detail_tile=rng.uniform(0.5, 0.9)))
        if prev is not None and abs(prev[0] - y) > 1e-3:  # the side wall of the protruding one
            yf, hf = (prev[0], prev[1]) if prev[0] < y else (y, h)
            quads.append(Quad(np.array([x, yf, 0.0]), EY * abs(prev[0] - y), EZ * hf,
                              procedural(rng), 0.5, tile=max(hf, 1.0)))
        prev = (y, h)
        x += w
    walk = depth - 3.0  # sidewalk from here to the building line, 12 cm above the road
    quads.append(Quad(np.array([-30.0, walk, 0.12]), EX * (length + 60), EY * 4.5, procedural(rng), 0.55,
                      tile=3.0, detail=texture(rng, POOL), detail_tile=0.5))
    quads.append(Quad(np.array([-30.0, walk, 0.0]), EX * (length + 60), EZ * 0.12, None, 0.8))  # kerb
    quads.append(Quad(np.array([-30.0, -20.0, 0.0]), EX * (length + 60), EY * (20 + walk), procedural(rng),
                      0.35, tile=4.0, detail=texture(rng, POOL), detail_tile=0.6))  # road
    for _ in range(6):  # street furniture on the sidewalk: bins, kiosks, planters
        sz = rng.uniform([0.5, 0.5, 0.6], [2.0, 1.2, 2.2])
        lo = np.array([rng.uniform(1.0, length - 1.0 - sz[0]),
                       rng.uniform(walk + 0.3, depth - 0.2 - sz[1]), 0.12])
        quads += box(lo, lo + sz, lambda: texture(rng, POOL), rng.uniform(0.3, 0.8))
    train = _street_walk(rng, _even(n_train), 2.0, length - 2.0, 1.0, 1.6, np.pi / 2, 0.45, 13.0, 0.0, 0.12)
    test = _street_walk(rng, _even(n_test), 3.0, length - 3.0, 2.3, 1.5, np.pi / 2 + 0.05, 0.4, 11.0, 1.3,
                        0.08)
    return SceneDef("facade", 0, quads, K, height, width, train, test,
                    info={"facade_m": length, "distance_m": depth})


def _large(rng, n_train, n_test, K, height, width) -> SceneDef:
    length, wide, wall_h = 100.0, 10.0, 6.0
    quads: list[Quad] = []
    for y in (0.0, wide):  # the two sides, in segments with their own textures
        x = 0.0
        while x < length - 1e-6:
            w = min(rng.uniform(5.0, 10.0), length - x)
            h = wall_h * rng.uniform(0.8, 1.2)
            if rng.random() < 0.4:
                quads.append(Quad(np.array([x, y, 0.0]), EX * w, EZ * h, facade_texture(rng, w, h), 0.6,
                                  tile=max(w, h), detail=texture(rng, POOL), detail_tile=0.6))
            else:
                quads.append(_textured(rng, [x, y, 0.0], EX * w, EZ * h))
            x += w
    quads.append(_textured(rng, [0.0, 0.0, 0.0], EY * wide, EZ * wall_h))  # the two ends
    quads.append(_textured(rng, [length, 0.0, 0.0], EY * wide, EZ * wall_h))
    for x in np.arange(0.0, length, 10.0):  # ground in 10 m tiles
        quads.append(Quad(np.array([x, 0.0, 0.0]), EX * 10.0, EY * wide, procedural(rng), 0.45, tile=5.0,
                          detail=texture(rng, POOL), detail_tile=0.6))
    for _ in range(28):  # crates and containers along both sides, the middle kept free
        sz = rng.uniform([0.6, 0.6, 0.5], [3.0, 2.0, 2.5])
        side = rng.random() < 0.5
        y0 = rng.uniform(0.3, 3.2 - sz[1]) if side else rng.uniform(6.8, wide - 0.3 - sz[1])
        lo = np.array([rng.uniform(1.0, length - 1.0 - sz[0]), y0, 0.0])
        quads += box(lo, lo + sz, lambda: texture(rng, POOL), rng.uniform(0.3, 0.8))
    # one walk covering the whole street; each query lies midway between two mapping frames
    u_train = _even(n_train)
    k = np.floor((np.arange(n_test) + 0.5) * (n_train - 1) / n_test).astype(int)
    u_test = (u_train[k] + u_train[k + 1]) / 2
    walk = dict(x0=3.0, x1=length - 3.0, y=wide / 2, z=1.6, yaw0=0.0, swing=1.25, period=16.0, phase=0.0,
                pitch=0.0)
    train = _street_walk(rng, u_train, **walk)
    test = _street_walk(rng, u_test, **walk)
    return SceneDef("large", 0, quads, K, height, width, train, test,
                    info={"street_m": [length, wide]})


def _pedestrians(rng, pose: np.ndarray, room: tuple[float, float, float]) -> list[Quad]:
    """1-3 person-sized boxes in front of the camera, inside the room."""
    X, Y, _ = room
    c = pose[:3, 3]
    fwd = pose[:3, 2].copy()
    heading = np.arctan2(fwd[1], fwd[0])
    quads = []
    for k in range(int(rng.integers(1, 4))):
        bearing = heading + (rng.uniform(-0.2, 0.2) if k == 0 else rng.uniform(-0.45, 0.45))
        d = np.array([np.cos(bearing), np.sin(bearing)])
        with np.errstate(divide="ignore"):  # distance to the wall along the bearing
            t_wall = np.min([(X - c[0]) / d[0] if d[0] > 0 else (-c[0] / d[0] if d[0] < 0 else np.inf),
                             (Y - c[1]) / d[1] if d[1] > 0 else (-c[1] / d[1] if d[1] < 0 else np.inf)])
        dist = rng.uniform(1.0, max(1.05, min(2.5, t_wall - 0.6)))
        xy = c[:2] + dist * d
        half = np.array([0.22, 0.17]) * rng.uniform(0.9, 1.2)
        lo = np.array([*(xy - half), 0.0])
        hi = np.array([*(xy + half), rng.uniform(1.6, 1.9)])
        quads += box(lo, hi, lambda: procedural(rng), rng.uniform(0.2, 0.8), tile=0.6)
    return quads


def _lighting_occluders(rng, n_train, n_test, K, height, width) -> SceneDef:
    spec = RoomSpec(size=(8.0, 6.0, 3.0), n_boxes=6, n_posters=8, plain_fraction=0.25, pool=POOL)
    quads, train, test = room_and_loops(rng, spec, n_train, n_test, (1.2, 1.5), (1.0, 1.4))
    lights = []
    for _ in test:  # "evening": darker, from another side, with per-frame variation
        lt = random_lighting(rng, strength=0.5)
        lights.append(replace(lt, direction=np.asarray(lt.direction, float) * [-1, -1, 1],
                              ambient=0.85 * lt.ambient, gain=0.75 * lt.gain, gamma=1.2 * lt.gamma))
    occluders = [_pedestrians(rng, T, spec.size) for T in test]
    return SceneDef("lighting_occluders", 0, quads, K, height, width, train, test, lights, occluders,
                    info={"room_m": list(spec.size),
                          "query_lighting": "darker, lit from another side (gain x0.75, gamma x1.2)",
                          "occluders": "1-3 person-sized boxes per query, 1-2.5 m away"})


def _building(rng, n_train, n_test, K, height, width) -> SceneDef:
    from .building import building_scene  # building.py builds on this module's SceneDef and box

    return building_scene(rng, n_train, n_test, K, height, width, POOL)


@dataclass(frozen=True)
class Family:
    build: Callable
    description: str
    n_train: int = 120  # defaults for the benchmark
    n_test: int = 30
    headline: str = "pct_10cm10deg"  # the accuracy column the bench summary ranks by


FAMILIES: dict[str, Family] = {
    "room_plain": Family(_room_plain, "6 x 5 m room, ~85 % of walls plain, a few textured boxes/posters",
                         headline="pct_5cm5deg"),
    "facade": Family(_facade, "40 m street walk facing a textured building front; ground; sky",
                     headline="pct_50cm5deg"),
    "large": Family(_large, "100 x 10 m street with wall segments and crates; test interleaved",
                    n_train=200, n_test=50, headline="pct_50cm5deg"),
    "lighting_occluders": Family(_lighting_occluders,
                                 "8 x 6 m room; queries darker and with pedestrian boxes in view",
                                 headline="pct_10cm10deg"),
    "building": Family(_building, "6 rooms of ~4 x 4 m either side of a corridor, open doors; a robot walk "
                       "through every room, queries in each", n_train=300, n_test=60, headline="pct_10cm10deg"),
}


def headline(name: str) -> str:
    """The accuracy column a family's (or a real capture's) rows are ranked by."""
    from .real import REAL_CAPTURES

    return (FAMILIES.get(name) or REAL_CAPTURES[name]).headline


def _family(name: str) -> Family:
    if name not in FAMILIES:
        raise InputError(f"--families: unknown scene family {name!r} (choose from {', '.join(FAMILIES)})")
    return FAMILIES[name]


def build_family(name: str, seed: int = 0, n_train: int | None = None, n_test: int | None = None,
                 height: int = 480, width: int | None = None) -> SceneDef:
    """The geometry, cameras and query conditions of one family instance (nothing rendered)."""
    fam = _family(name)
    n_train = fam.n_train if n_train is None else int(n_train)
    n_test = fam.n_test if n_test is None else int(n_test)
    if n_train < 2 or n_test < 1 or height < 8:
        raise InputError(f"scene {name}: need n_train >= 2, n_test >= 1, height >= 8 "
                         f"(got {n_train}, {n_test}, {height})")
    width = width or int(round(height * 4 / 3))
    # the family name is mixed into the seed so that families never share random draws
    rng = np.random.default_rng([seed, sum(map(ord, name))])
    scene = fam.build(rng, n_train, n_test, default_K(height, width), height, width)
    scene.seed = seed
    return scene


def _visible(quads: list[Quad], pose: np.ndarray, K: np.ndarray, height: int, width: int) -> list[Quad]:
    """Conservative frustum culling: drop quads entirely behind the camera or projecting
    entirely outside the image. Dropped quads hit no pixel, so the image is unchanged."""
    R, c = pose[:3, :3], pose[:3, 3]
    keep = []
    for q in quads:
        corners = np.stack([q.origin, q.origin + q.u, q.origin + q.v, q.origin + q.u + q.v])
        cam = (corners - c) @ R
        z = cam[:, 2]
        if np.all(z <= 1e-3):
            continue
        if np.all(z > 1e-3):
            p = cam @ K.T
            uv = p[:, :2] / p[:, 2:3]
            if (uv[:, 0].max() < -1 or uv[:, 0].min() > width or uv[:, 1].max() < -1
                    or uv[:, 1].min() > height):
                continue
        keep.append(q)
    return keep


def render_view(quads: list[Quad], pose: np.ndarray, K: np.ndarray, height: int, width: int,
                light: Lighting | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(grey uint8, depth float32) with sky (no surface, depth 0) painted as a plain gradient."""
    img, depth = render(_visible(quads, pose, K, height, width), pose, K, height, width, light)
    sky = depth <= 0
    if sky.any():
        rows = np.broadcast_to(np.linspace(0.92, 0.72, height, dtype=np.float32)[:, None], (height, width))
        gain = light.gain if light is not None else 1.0
        img = img.copy()
        img[sky] = (np.clip(rows[sky] * gain, 0, 1) * 255 + 0.5).astype(np.uint8)
    return img, depth


def query_conditions(scene: SceneDef) -> list[tuple[str, SceneDef]]:
    """The scene as benchmarked and, where its queries differ from the mapping frames in
    lighting or occluders, the same queries without the occluders, under the mapping lighting,
    and with neither: the splits that tell which condition costs what."""
    out = [("as benchmarked", scene)]
    if scene.test_lights or scene.test_occluders:
        out += [("no occluders", replace(scene, test_occluders=None)),
                ("mapping lighting", replace(scene, test_lights=None)),
                ("neither", replace(scene, test_lights=None, test_occluders=None))]
    return out


def render_family(scene: SceneDef) -> tuple[list[Frame], list[Frame]]:
    """Render mapping frames (static geometry, default lighting) and query frames (with the
    family's query lighting and occluders)."""
    def frames(poses, prefix, lights, extra):
        out = []
        for i, T in enumerate(poses):
            quads = scene.quads + (extra[i] if extra else [])
            light = lights[i] if lights else None
            img, depth = render_view(quads, T, scene.K, scene.height, scene.width, light)
            out.append(Frame(name=f"{prefix}{i:04d}", K=scene.K.copy(), pose=T, load_image=lambda im=img: im,
                             load_depth=lambda d=depth: d, source=f"{scene.family}:{prefix}{i:04d}"))
        return out

    return (frames(scene.train, "map_", None, None),
            frames(scene.test, "query_", scene.test_lights, scene.test_occluders))


def generate_family(name: str, out_dir, seed: int = 0, n_train: int | None = None,
                    n_test: int | None = None, height: int = 480) -> Path:
    """Write one family instance as SCENE/train and SCENE/test (ACE layout with depth), plus
    SCENE/scene.json (family, seed, sizes, extent) written last; returns SCENE."""
    from acesel_ros.data.ace_layout import write_ace_folder

    scene = build_family(name, seed, n_train, n_test, height)
    train, test = render_family(scene)
    out = Path(out_dir)
    write_ace_folder(train, out / "train")
    write_ace_folder(test, out / "test")
    meta = {"family": name, "seed": seed, "n_train": len(train), "n_test": len(test), "height": scene.height,
            "width": scene.width, "extent_m": round(scene.extent_m(), 2), "quads": len(scene.quads),
            "description": FAMILIES[name].description, **scene.info}
    write_text_atomic(out / "scene.json", json.dumps(meta, indent=1) + "\n")
    return out
