"""Camera positions -> the cells of a site.

Heights are taken along the `up` axis (given, e.g. `acesel-map --up`, or the world's z for
poses from TF; else the mean of the cameras' up, -y of their axes, which a camera pitched the
same way along a one-way drive tilts; z where the poses are not known): floors are bands `floor_height` tall from the lowest
camera, and frames of different floors never share a cell. On each floor the horizontal
positions are cut into cells: a grid of `cell_size` squares on a fixed origin, or k-means with
one cell per occupied square. A cell with fewer than `min_frames` frames of its own (its core)
is merged into the nearest cell of its floor. Each cell then takes in every frame of its floor
within `overlap` (horizontally) of one of its core frames, so neighbouring cells share the
frames along their border. Deterministic for a given input and seed.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

from ..core.clustering import kmeans
from ..core.config import PartitionConfig
from ..core.errors import InputError

_CHUNK = 4096  # rows of a distance block


@dataclass(frozen=True)
class PartitionCell:
    """One cell: `core` the frames that fell in it, `frames` those and the frames within the
    overlap (indices into the positions, sorted), `centre` the mean camera centre of the core,
    bounds the min / max of its frames' camera centres."""
    name: str
    floor: int
    core: np.ndarray
    frames: np.ndarray
    centre: np.ndarray
    bounds_min: np.ndarray
    bounds_max: np.ndarray


@dataclass(frozen=True)
class Partition:
    """The cells, the up axis, the horizontal axes (2 x 3: the top view's x and y) and each
    frame's floor."""
    cells: tuple[PartitionCell, ...]
    up: np.ndarray
    axes: np.ndarray
    floor_of_frame: np.ndarray

    def cells_of_frame(self) -> list[list[str]]:
        """For each frame, the names of the cells that hold it (core or overlap)."""
        out: list[list[str]] = [[] for _ in range(len(self.floor_of_frame))]
        for cell in self.cells:
            for i in cell.frames:
                out[int(i)].append(cell.name)
        return out


WORLD_UP = np.array([0.0, 0.0, 1.0])  # REP 103: z up in map / odom / world frames


def parse_up(text: str, what: str = "up") -> np.ndarray:
    """'X,Y,Z' -> a unit up axis; InputError naming `what` for anything else."""
    try:
        v = np.array([float(x) for x in str(text).split(",")], dtype=np.float64)
    except ValueError:
        v = np.zeros(0)
    n = float(np.linalg.norm(v)) if v.shape == (3,) and np.isfinite(v).all() else 0.0
    if n < 1e-9:
        raise InputError(f"{what}: expected three numbers X,Y,Z of a non-zero direction, got "
                         f"{text!r}")
    return v / n


def up_axis(poses: Optional[np.ndarray]) -> np.ndarray:
    """The mean camera up (-y of each camera-to-world rotation), unit length; z where there are
    no poses or their ups cancel out."""
    if poses is None or len(poses) == 0:
        return np.array([0.0, 0.0, 1.0])
    up = -np.asarray(poses, dtype=np.float64)[:, :3, 1].mean(0)
    n = np.linalg.norm(up)
    return up / n if np.isfinite(n) and n > 0.5 else np.array([0.0, 0.0, 1.0])


def horizontal_axes(up: np.ndarray) -> np.ndarray:
    """Two unit axes perpendicular to `up` (2 x 3): world x (or y where x is near `up`) with its
    `up` part removed, and up x that; for up = z they are x and y."""
    a = np.array([1.0, 0.0, 0.0]) if abs(up[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = a - (a @ up) * up
    e1 /= np.linalg.norm(e1)
    return np.stack([e1, np.cross(up, e1)])


def _floors(heights: np.ndarray, cfg: PartitionConfig) -> np.ndarray:
    """Floor index per frame (0 = lowest): bands floor_height tall, the first centred on the
    lowest camera; a band with fewer than min_frames frames joins the band nearest in height."""
    band = np.floor((heights - heights.min()) / cfg.floor_height + 0.5).astype(np.int64)
    values, counts = np.unique(band, return_counts=True)
    big = values[counts >= cfg.min_frames]
    if len(big) == 0:
        return np.zeros(len(heights), np.int64)
    nearest = big[np.argmin(np.abs(values[:, None] - big[None, :]), 1)]  # ties: the lower one
    band = nearest[np.searchsorted(values, band)]
    return np.searchsorted(big, band)


def _cut_floor(uv: np.ndarray, cfg: PartitionConfig, rng: np.random.Generator):
    """(labels, sort keys) of one floor's horizontal positions before merging."""
    squares = np.floor(uv / cfg.cell_size).astype(np.int64)
    keys, labels = np.unique(squares, axis=0, return_inverse=True)
    labels = labels.reshape(-1)
    if cfg.method == "grid" or len(keys) == 1:
        return labels, [tuple(k) for k in keys]
    k = int(min(len(keys), max(1, len(uv) // cfg.min_frames)))
    centres, labels = kmeans(uv, k, rng)
    return labels, [tuple(c) for c in centres]


def _merge_small(uv: np.ndarray, labels: np.ndarray, min_frames: int) -> np.ndarray:
    """Merge the smallest cell under min_frames into the cell whose mean is nearest, until none
    is left under it (or one cell remains)."""
    k = int(labels.max()) + 1
    counts = np.bincount(labels, minlength=k).astype(np.float64)
    sums = np.stack([np.bincount(labels, uv[:, a], minlength=k) for a in range(2)], 1)
    into = np.arange(k)  # where each label's frames went
    alive = counts > 0
    while alive.sum() > 1:
        sizes = np.where(alive, counts, np.inf)
        small = int(np.argmin(sizes))  # the smallest; ties: the lowest label
        if sizes[small] >= min_frames:
            break
        means = sums / np.maximum(counts, 1)[:, None]
        d = np.where(alive, np.linalg.norm(means - means[small], axis=1), np.inf)
        d[small] = np.inf
        big = int(np.argmin(d))
        counts[big] += counts[small]
        sums[big] += sums[small]
        alive[small] = False
        into[into == small] = big
    return into[labels]


def _within(points: np.ndarray, core: np.ndarray, radius: float) -> np.ndarray:
    """Whether each of `points` lies within `radius` of some row of `core` (both M x 2)."""
    out = np.zeros(len(points), bool)
    r2 = radius * radius
    csq = (core * core).sum(1)
    for s in range(0, len(points), _CHUNK):
        p = points[s:s + _CHUNK]
        for t in range(0, len(core), _CHUNK):
            c, cs = core[t:t + _CHUNK], csq[t:t + _CHUNK]
            d2 = (p * p).sum(1)[:, None] - 2.0 * p @ c.T + cs[None]
            out[s:s + _CHUNK] |= (d2 <= r2 + 1e-9).any(1)
    return out


def _grown(uv: np.ndarray, core: np.ndarray, same_floor: np.ndarray, overlap: float) -> np.ndarray:
    """The core indices and every frame of the same floor within `overlap` of a core frame."""
    if overlap <= 0:
        return core
    lo, hi = uv[core].min(0) - overlap, uv[core].max(0) + overlap
    near = np.nonzero(same_floor & np.all((uv >= lo) & (uv <= hi), 1))[0]
    near = near[_within(uv[near], uv[core], overlap)]
    return np.union1d(core, near)


def partition(positions: np.ndarray, cfg: PartitionConfig, up: Optional[np.ndarray] = None) -> Partition:
    """The cells of the camera centres `positions` (N x 3); `up` the vertical axis (default z)."""
    pos = np.asarray(positions, dtype=np.float64)
    if pos.ndim != 2 or pos.shape[1] != 3 or len(pos) == 0:
        raise InputError(f"partition: expected N x 3 camera positions, got shape {pos.shape}")
    if not np.isfinite(pos).all():
        raise InputError("partition: camera positions must be finite")
    up = np.array([0.0, 0.0, 1.0]) if up is None else np.asarray(up, dtype=np.float64)
    n = np.linalg.norm(up)
    if up.shape != (3,) or not np.isfinite(n) or n == 0:
        raise InputError(f"partition: up must be a non-zero 3-vector, got {up}")
    up = up / n
    axes = horizontal_axes(up)
    uv = pos @ axes.T
    floor = _floors(pos @ up, cfg)
    rng = np.random.default_rng(cfg.seed)
    found = []  # (floor, sort key, core indices)
    for f in range(int(floor.max()) + 1):
        idx = np.nonzero(floor == f)[0]
        labels, keys = _cut_floor(uv[idx], cfg, rng)
        labels = _merge_small(uv[idx], labels, cfg.min_frames)
        for lab in np.unique(labels):
            found.append((f, keys[lab], idx[labels == lab]))
    found.sort(key=lambda c: (c[0], c[1]))
    cells = []
    for j, (f, _, core) in enumerate(found):
        members = _grown(uv, core, floor == f, cfg.overlap)
        cells.append(PartitionCell(name=f"c{j:03d}", floor=f, core=core, frames=members,
                                   centre=pos[core].mean(0), bounds_min=pos[members].min(0),
                                   bounds_max=pos[members].max(0)))
    return Partition(cells=tuple(cells), up=up, axes=axes, floor_of_frame=floor)
