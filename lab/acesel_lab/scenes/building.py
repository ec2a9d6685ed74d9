"""The `building` family: one floor of an office building for multi-room (site) benchmarks.

Two rows of three rooms (each 3.6-4.6 x 3.6-4.4 m, 2.5-2.8 m high) either side of a corridor
(1.8-2.4 m wide), every room with one open door onto it. Walls are 12 cm thick (each side its
own surface), door openings have jambs, a lintel and a threshold. Every room has its own wall
tone and textures with one or two walls left plain, a textured floor, a ceiling, boxes along
the walls away from its door and posters; the corridor has mostly plain walls with posters.

The mapping walk is a robot's: down the corridor with a look left and right, into every room
(through the door to a loop around the room looking across it, then back out), to the far end,
turning round there; at 1.28-1.52 m. Queries are new viewpoints near it (0.2-0.45 m
aside, another height and heading, at least CLEAR from any surface), an equal share in every
room and in the corridor. Every frame's room is in scene.json ("frame_rooms": frame name ->
room_0 ... room_5 or corridor; a doorway counts to its room), with the plan ("building").

Plan: x along the corridor, y across it (corridor y in [0, W], south rooms below, north rooms
above), z up, metres.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .families import EX, EY, EZ, SceneDef, box
from .render import Quad
from .synthetic import look_pose
from .textures import texture

WALL = 0.12  # wall thickness (m)
EPS = 2e-3  # surfaces run on this far into hidden places, so that no ray slips through a seam
CLEAR = 0.35  # a query keeps at least this distance (m) from every surface
ROOMS_PER_ROW = 3
STEP = 0.05  # keyframe spacing of the walk: metres, or radians when turning
TURN_COST = 0.6  # metres of walk one radian of turning counts as, when spreading the frames


@dataclass(frozen=True)
class Space:
    """A room or the corridor: its free rectangle in plan, between its walls' inner faces."""

    name: str
    lo: tuple[float, float]
    hi: tuple[float, float]

    def contains(self, xy) -> bool:
        return bool(self.lo[0] <= xy[0] <= self.hi[0] and self.lo[1] <= xy[1] <= self.hi[1])

    @property
    def centre(self) -> np.ndarray:
        return (np.asarray(self.lo) + self.hi) / 2


@dataclass(frozen=True)
class Door:
    """The opening of `room` onto the corridor: x0..x1 through the wall whose faces are at y0, y1."""

    room: str
    x0: float
    x1: float
    y0: float
    y1: float
    height: float

    def contains(self, xy) -> bool:
        return bool(self.x0 <= xy[0] <= self.x1 and self.y0 <= xy[1] <= self.y1)


@dataclass
class Plan:
    """The free space of the floor: rooms, the corridor and the doors between them."""

    rooms: list[Space]
    corridor: Space
    doors: list[Door]
    ceiling: float

    def space_of(self, xy) -> str | None:
        """The room (a doorway counts to its room) or corridor holding a plan point; None outside."""
        for s in self.rooms:
            if s.contains(xy):
                return s.name
        for d in self.doors:
            if d.contains(xy):
                return d.room
        return self.corridor.name if self.corridor.contains(xy) else None

    def as_dict(self) -> dict:
        r = lambda v: [round(float(x), 6) for x in v]  # noqa: E731
        return {"ceiling_m": round(self.ceiling, 6), "wall_m": WALL,
                "spaces": [{"name": s.name, "lo": r(s.lo), "hi": r(s.hi)} for s in self.rooms + [self.corridor]],
                "doors": [{"room": d.room, "lo": r((d.x0, d.y0)), "hi": r((d.x1, d.y1)), "height_m": round(d.height, 6)}
                          for d in self.doors]}


def _layout(rng) -> Plan:
    ceiling, width = rng.uniform(2.5, 2.8), rng.uniform(1.8, 2.4)
    rooms, doors, ends = [], [], []
    for north in (False, True):
        x = 0.0
        for _ in range(ROOMS_PER_ROW):
            w, d = rng.uniform(3.6, 4.6), rng.uniform(3.6, 4.4)
            y_lo, y_hi = (width + WALL, width + WALL + d) if north else (-WALL - d, -WALL)
            name = f"room_{len(rooms)}"
            rooms.append(Space(name, (x, y_lo), (x + w, y_hi)))
            dw = rng.uniform(0.9, 1.1)
            cx = rng.uniform(x + 0.6 + dw / 2, x + w - 0.6 - dw / 2)
            ys = (width, width + WALL) if north else (-WALL, 0.0)
            doors.append(Door(name, cx - dw / 2, cx + dw / 2, *ys, rng.uniform(2.0, 2.15)))
            x += w + WALL
        ends.append(x - WALL)
    corridor = Space("corridor", (-rng.uniform(0.6, 1.5), 0.0), (max(ends) + rng.uniform(0.6, 1.5), width))
    return Plan(rooms, corridor, doors, ceiling)


# ---------------------------------------------------------------------------------------------
# surfaces


def _look(rng, plain: bool, albedo: float, size: float, pool: str):
    """(origin, u, v) -> Quad, giving every piece of one surface the same appearance."""
    if plain:
        return lambda o, u, v: Quad(np.asarray(o, float), u, v, None, albedo)
    tex, det = texture(rng, pool), texture(rng, pool)
    tile, dtile = size * rng.uniform(0.5, 1.0), rng.uniform(0.4, 0.9)
    return lambda o, u, v: Quad(np.asarray(o, float), u, v, tex, albedo, tile=tile, detail=det, detail_tile=dtile)


def _wall(look, start, along, length: float, top: float, openings) -> list[Quad]:
    """One wall face from `start` (on the floor) along the unit vector `along`: solid pieces
    between the openings ((a0, a1, height) along it, sorted) and a lintel over each."""
    start = np.asarray(start, float)
    quads, a = [], -EPS
    for a0, a1, h in openings:
        quads.append(look(start + along * a - EZ * EPS, along * (a0 - a), EZ * (top + 2 * EPS)))
        quads.append(look(start + along * a0 + EZ * h, along * (a1 - a0), EZ * (top + EPS - h)))
        a = a1
    quads.append(look(start + along * a - EZ * EPS, along * (length + EPS - a), EZ * (top + 2 * EPS)))
    return quads


def _faces(s: Space):
    """The 4 wall faces of a space: (start, along, length, inward normal, face coordinate along y
    or None for the x = const faces)."""
    (x0, y0), (x1, y1) = s.lo, s.hi
    return [((x0, y0, 0), EX, x1 - x0, EY, y0), ((x0, y1, 0), EX, x1 - x0, -EY, y1),
            ((x0, y0, 0), EY, y1 - y0, EX, None), ((x1, y0, 0), EY, y1 - y0, -EX, None)]


def _openings(doors: list[Door], face) -> list[tuple[float, float, float]]:
    """The doors through a face (one of `_faces`), as (a0, a1, height) along it, sorted."""
    (x_start, _, _), _, length, _, face_y = face
    if face_y is None:
        return []
    return sorted((d.x0 - x_start, d.x1 - x_start, d.height) for d in doors
                  if (abs(d.y0 - face_y) < 1e-9 or abs(d.y1 - face_y) < 1e-9)
                  and x_start <= d.x0 and d.x1 <= x_start + length)


def _floor_and_ceiling(rng, s: Space, top: float, pool: str, ceiling_plain: bool) -> list[Quad]:
    (x0, y0), (x1, y1) = s.lo, s.hi
    size = max(x1 - x0, y1 - y0)
    o = np.array([x0 - EPS, y0 - EPS, 0.0])
    u, v = EX * (x1 - x0 + 2 * EPS), EY * (y1 - y0 + 2 * EPS)
    floor = _look(rng, False, rng.uniform(0.35, 0.6), size, pool)(o, u, v)
    ceil = _look(rng, ceiling_plain, rng.uniform(0.75, 0.9), size, pool)(o + EZ * top, u, v)
    return [floor, ceil]


def _posters(rng, faces, openings_of, top: float, n: int, pool: str) -> list[Quad]:
    """n posters on the faces (1 cm in front of them), clear of door openings."""
    quads = []
    for _ in range(n):
        for _try in range(20):
            k = int(rng.integers(0, len(faces)))
            start, along, length, inward, _ = faces[k]
            w, h = rng.uniform(0.5, 1.2), rng.uniform(0.4, 0.9)
            if length < w + 0.3:
                continue
            a = rng.uniform(0.1, length - w - 0.1)
            if all(a + w < a0 - 0.1 or a > a1 + 0.1 for a0, a1, _ in openings_of[k]):
                break
        else:
            continue
        z = rng.uniform(0.9, top - h - 0.15)
        quads.append(Quad(np.asarray(start, float) + along * a + inward * 0.01 + EZ * z, along * w, EZ * h,
                          texture(rng, pool), albedo=0.5, contrast=1.2, tile=max(w, h)))
    return quads


def _boxes(rng, faces, door_face: int, pool: str) -> list[Quad]:
    """2-4 boxes against the walls other than the door's, apart from each other (at most 0.5 m
    deep, so the room's middle stays free)."""
    quads, corners = [], []
    for _ in range(int(rng.integers(2, 5))):
        for _try in range(20):
            k = int(rng.choice([i for i in range(4) if i != door_face]))
            start, along, length, inward, _ = faces[k]
            ln, dp, ht = rng.uniform(0.4, 1.2), rng.uniform(0.3, 0.5), rng.uniform(0.4, 1.3)
            a = rng.uniform(0.05, length - ln - 0.05)
            p0 = np.asarray(start, float) + along * a + inward * 0.02
            p1 = p0 + along * ln + inward * dp + EZ * ht
            lo, hi = np.minimum(p0, p1), np.maximum(p0, p1)
            if all(np.any(lo[:2] > h2[:2] + 0.1) or np.any(hi[:2] < l2[:2] - 0.1) for l2, h2 in corners):
                break
        else:
            continue
        corners.append((lo, hi))
        quads += box(lo, hi, lambda: texture(rng, pool), rng.uniform(0.3, 0.8))
    return quads


def _surfaces(rng, plan: Plan, pool: str) -> list[Quad]:
    top = plan.ceiling
    quads: list[Quad] = []
    for room in plan.rooms:
        faces = _faces(room)
        openings = [_openings(plan.doors, f) for f in faces]
        door_face = next(k for k, o in enumerate(openings) if o)
        tone = rng.uniform(0.45, 0.85)  # the room's paint
        plain = set(rng.choice(4, size=int(rng.integers(1, 3)), replace=False).tolist())
        for k, (start, along, length, _, _) in enumerate(faces):
            look = _look(rng, k in plain, tone + rng.normal(0, 0.03), length, pool)
            quads += _wall(look, start, along, length, top, openings[k])
        quads += _floor_and_ceiling(rng, room, top, pool, ceiling_plain=rng.random() < 0.6)
        quads += _boxes(rng, faces, door_face, pool)
        quads += _posters(rng, faces, openings, top, int(rng.integers(2, 5)), pool)
    c = plan.corridor
    faces = _faces(c)
    openings = [_openings(plan.doors, f) for f in faces]
    tone = rng.uniform(0.6, 0.85)
    for k, (start, along, length, _, _) in enumerate(faces):
        look = _look(rng, k < 2 and rng.random() < 0.6, tone, length, pool)  # long walls mostly plain
        quads += _wall(look, start, along, length, top, openings[k])
    quads += _floor_and_ceiling(rng, c, top, pool, ceiling_plain=True)
    quads += _posters(rng, faces[:2], openings[:2], top, int(rng.integers(5, 9)), pool)
    for d in plan.doors:  # jambs, lintel underside and threshold, each 2 mm past both faces
        y0, depth, w = d.y0 - EPS, EY * (d.y1 - d.y0 + 2 * EPS), EX * (d.x1 - d.x0)
        frame = rng.uniform(0.75, 0.95)
        quads += [Quad(np.array([d.x0, y0, 0.0]), depth, EZ * d.height, None, frame),
                  Quad(np.array([d.x1, y0, 0.0]), depth, EZ * d.height, None, frame),
                  Quad(np.array([d.x0, y0, d.height]), w, depth, None, frame),
                  Quad(np.array([d.x0, y0, 0.0]), w, depth, None, 0.3)]
    return quads


# ---------------------------------------------------------------------------------------------
# the walk


class _Walk:
    """Keyframes of a robot's walk in plan: positions and (unwrapped) headings, STEP apart."""

    def __init__(self, xy, yaw: float):
        self.xy, self.yaw, self.retraced = [np.asarray(xy, float)], [float(yaw)], [False]

    def _add(self, xy, yaw, retraced=False):
        self.xy.append(np.asarray(xy, float))
        self.yaw.append(float(yaw))
        self.retraced.append(retraced)

    def turn_to(self, yaw: float) -> None:
        y0 = self.yaw[-1]
        d = (yaw - y0 + np.pi) % (2 * np.pi) - np.pi
        n = int(np.ceil(abs(d) / STEP))
        for k in range(1, n + 1):
            self._add(self.xy[-1], y0 + d * k / n)

    def walk_to(self, xy, sway: float = 0.0, period: float = 3.0, retraced: bool = False) -> None:
        """Turn on the spot towards xy, then walk there, looking up to `sway` rad left and right;
        `retraced`: back along a way already walked (no new places for queries)."""
        p0 = self.xy[-1]
        d = np.asarray(xy, float) - p0
        dist = float(np.linalg.norm(d))
        if dist < 1e-9:
            return
        self.turn_to(np.arctan2(d[1], d[0]))
        heading = self.yaw[-1]
        n = int(np.ceil(dist / STEP))
        for k in range(1, n + 1):
            self._add(p0 + d * k / n, heading + sway * np.sin(2 * np.pi * dist * k / n / period), retraced)

    def loop(self, centre, rx: float, ry: float) -> None:
        """From the current point, once round the ellipse (centre, rx, ry) looking inwards,
        across the room's middle, with a slow look left and right."""
        rel = (self.xy[-1] - centre) / [rx, ry]
        a0 = float(np.arctan2(rel[1], rel[0]))
        self.turn_to(a0 + np.pi)
        y0 = self.yaw[-1]
        n = int(np.ceil(2 * np.pi * max(rx, ry) / STEP))
        for k in range(1, n + 1):
            a = 2 * np.pi * k / n
            self._add(centre + [rx * np.cos(a0 + a), ry * np.sin(a0 + a)], y0 + a + 0.35 * np.sin(3 * a))

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(positions K x 2, headings K, progress at each keyframe K: metres walked plus
        TURN_COST per radian turned, along which the frames are spread evenly)."""
        xy, yaw = np.stack(self.xy), np.asarray(self.yaw)
        cost = np.linalg.norm(np.diff(xy, axis=0), axis=1) + TURN_COST * np.abs(np.diff(yaw))
        return xy, yaw, np.r_[0.0, np.cumsum(cost)]

    def metres(self) -> float:
        return float(np.linalg.norm(np.diff(np.stack(self.xy), axis=0), axis=1).sum())


def _walk(plan: Plan) -> _Walk:
    """Down the corridor into every room in turn and out again, to the far end, turning round
    there."""
    c = plan.corridor
    yc = c.centre[1]
    walk = _Walk((c.lo[0] + 0.6, yc), 0.0)
    rooms = {r.name: r for r in plan.rooms}
    for d in sorted(plan.doors, key=lambda d: (d.x0 + d.x1) / 2):
        room = rooms[d.room]
        dx = (d.x0 + d.x1) / 2
        face = d.y0 if room.hi[1] <= d.y0 + 1e-9 else d.y1  # the room's side of the doorway
        walk.walk_to((dx, yc), sway=0.45)
        walk.walk_to((dx, face), sway=0.15)
        centre = room.centre
        w, h = np.subtract(room.hi, room.lo)
        rx, ry = 0.22 * w, 0.22 * h
        to_door = np.array([dx, face]) - centre
        a = np.arctan2(to_door[1] / ry, to_door[0] / rx)
        walk.walk_to(centre + [rx * np.cos(a), ry * np.sin(a)], sway=0.15)
        walk.loop(centre, rx, ry)
        walk.walk_to((dx, face), sway=0.15, retraced=True)
        walk.walk_to((dx, yc), retraced=True)
    walk.walk_to((c.hi[0] - 0.6, yc), sway=0.45)
    walk.turn_to(np.pi)
    return walk


def _height(s):
    return 1.4 + 0.12 * np.sin(2 * np.pi * s / 9.0)


def _pitch(s):
    return 0.1 * np.sin(2 * np.pi * s / 7.0 + 1.0)


def _mapping_poses(rng, walk: _Walk, n: int) -> list[np.ndarray]:
    xy, yaw, s = walk.arrays()
    at = (np.arange(n) + 0.5) / n * s[-1]
    poses = []
    for t in at:
        p = np.array([np.interp(t, s, xy[:, 0]), np.interp(t, s, xy[:, 1]), _height(t)])
        p += rng.normal(0, [0.02, 0.02, 0.01])
        poses.append(look_pose(p, np.interp(t, s, yaw) + rng.normal(0, 0.03),
                               _pitch(t) + rng.normal(0, 0.02), rng.normal(0, 0.02)))
    return poses


def surface_distance(quads: list[Quad], points: np.ndarray) -> np.ndarray:
    """Distance (m) from each 3-D point (N x 3) to the nearest quad (all quads are rectangles)."""
    o = np.stack([q.origin for q in quads])
    u, v = np.stack([q.u for q in quads]), np.stack([q.v for q in quads])
    d = np.asarray(points, float)[:, None, :] - o[None]  # N x Q x 3
    a = np.clip(np.einsum("nqk,qk->nq", d, u) / np.einsum("qk,qk->q", u, u), 0, 1)
    b = np.clip(np.einsum("nqk,qk->nq", d, v) / np.einsum("qk,qk->q", v, v), 0, 1)
    near = o[None] + a[..., None] * u[None] + b[..., None] * v[None]
    return np.linalg.norm(np.asarray(points, float)[:, None, :] - near, axis=2).min(1)


def _query_poses(rng, plan: Plan, quads: list[Quad], walk: _Walk, n: int) -> list[np.ndarray]:
    """n queries, an equal share per room and the corridor (rooms first for the remainder),
    each 0.2-0.45 m aside a keyframe of its space (spread along the ways first walked there),
    at least 0.15 m off the walk in plan and CLEAR from every surface; in walk order."""
    xy, yaw, s = walk.arrays()
    labels = np.array([plan.space_of(p) for p in xy])
    step = np.r_[0.0, np.linalg.norm(np.diff(xy, axis=0), axis=1)] * ~np.asarray(walk.retraced)
    names = [r.name for r in plan.rooms] + [plan.corridor.name]
    share = [n // len(names) + (k < n % len(names)) for k in range(len(names))]
    out = []
    for name, m in zip(names, share):
        sel = np.nonzero(labels == name)[0]
        walked = np.cumsum(step[sel])  # metres walked in this space: queries spread evenly along them
        for j in range(m):
            k0 = sel[min(len(sel) - 1, int(np.searchsorted(walked, (j + 0.5) / m * walked[-1])))]
            for attempt in range(200):
                k = k0 if attempt < 20 else int(rng.choice(sel))
                a, r = rng.uniform(0, 2 * np.pi), rng.uniform(0.2, 0.45)
                p = xy[k] + r * np.array([np.cos(a), np.sin(a)])
                z = float(np.clip(_height(s[k]) + rng.uniform(-0.2, 0.2), 1.2, 1.6))
                turn = rng.choice([-1.0, 1.0]) * rng.uniform(0.1, 0.3)
                if (plan.space_of(p) == name and np.min(np.linalg.norm(xy - p, axis=1)) >= 0.15
                        and surface_distance(quads, np.array([[p[0], p[1], z]]))[0] >= CLEAR):
                    break
            else:
                raise RuntimeError(f"building: no free query place in {name}")
            out.append((s[k], look_pose(np.array([p[0], p[1], z]), yaw[k] + turn,
                                        _pitch(s[k]) + rng.normal(0, 0.04), rng.normal(0, 0.02))))
    return [T for _, T in sorted(out, key=lambda e: e[0])]


def building_scene(rng, n_train: int, n_test: int, K, height: int, width: int, pool: str) -> SceneDef:
    """The family's scene: plan, surfaces and mapping walk drawn first (the same for any query
    count), then the queries."""
    plan = _layout(rng)
    quads = _surfaces(rng, plan, pool)
    walk = _walk(plan)
    train = _mapping_poses(rng, walk, n_train)
    test = _query_poses(rng, plan, quads, walk, n_test)
    rooms = {f"map_{i:04d}": plan.space_of(T[:2, 3]) for i, T in enumerate(train)}  # render_family's names
    rooms.update({f"query_{i:04d}": plan.space_of(T[:2, 3]) for i, T in enumerate(test)})
    return SceneDef("building", 0, quads, K, height, width, train, test,
                    info={"building": plan.as_dict(), "walk_m": round(walk.metres(), 1),
                          "frame_rooms": rooms})


def frame_rooms(scene_dir) -> dict[str, str]:
    """Frame name -> room (or corridor) of a generated building scene, from its scene.json."""
    return dict(json.loads((Path(scene_dir) / "scene.json").read_text())["frame_rooms"])
