"""A small TF buffer for offline use (no rclpy): stamped poses per edge, tree lookups.

`PoseTrack` holds the time-sorted samples of one moving transform and interpolates it
(linear translation, SLERP rotation) when both neighbours of the query time lie within a
maximum gap. `TFBuffer` stores the TF tree as child -> (parent, static transform or
PoseTrack) and answers `lookup(parent, child, t)` = the pose of `child` in `parent`
(p_parent = T @ p_child) by walking both frames up to their common ancestor.

Times are integer nanoseconds; quaternions are (w, x, y, z).
"""
from __future__ import annotations

import bisect
from typing import Optional

import numpy as np

from ...core.geometry import make_pose, quat_to_rotmat, slerp


class TFError(LookupError):
    """A structural TF problem (unknown frame, frames not connected, conflicting parents)."""


def _clean(frame: str) -> str:
    return str(frame).strip().lstrip("/")


class PoseTrack:
    """Time-sorted stamped poses of one transform, interpolated on demand."""

    def __init__(self):
        self._t: list[int] = []
        self._p: list[np.ndarray] = []
        self._q: list[np.ndarray] = []
        self._sorted = True

    def add(self, t_ns: int, translation, quat_wxyz) -> bool:
        """Add a sample; returns False (and ignores it) if it is not finite or q is ~0."""
        p = np.asarray(translation, dtype=np.float64).reshape(3)
        q = np.asarray(quat_wxyz, dtype=np.float64).reshape(4)
        n = float(np.linalg.norm(q))
        if not (np.all(np.isfinite(p)) and np.isfinite(n) and n > 1e-9):
            return False
        t_ns = int(t_ns)
        if self._t and t_ns < self._t[-1]:
            self._sorted = False
        self._t.append(t_ns)
        self._p.append(p)
        self._q.append(q / n)
        return True

    def _sort(self):
        if not self._sorted:
            order = sorted(range(len(self._t)), key=lambda i: self._t[i])  # stable: last wins
            self._t = [self._t[i] for i in order]
            self._p = [self._p[i] for i in order]
            self._q = [self._q[i] for i in order]
            self._sorted = True

    def __len__(self) -> int:
        return len(self._t)

    def time_range(self) -> Optional[tuple[int, int]]:
        if not self._t:
            return None
        self._sort()
        return self._t[0], self._t[-1]

    def at(self, t_ns: int, max_gap_ns: int) -> Optional[np.ndarray]:
        """4x4 transform at t, or None when t is outside the samples or a neighbour is too far."""
        self._sort()
        ts = self._t
        if not ts:
            return None
        t_ns = int(t_ns)
        i = bisect.bisect_right(ts, t_ns) - 1  # last sample at or before t
        if i >= 0 and ts[i] == t_ns:
            return make_pose(quat_to_rotmat(self._q[i]), self._p[i])
        if i < 0 or i + 1 >= len(ts):
            return None
        t0, t1 = ts[i], ts[i + 1]
        if t_ns - t0 > max_gap_ns or t1 - t_ns > max_gap_ns:
            return None
        u = (t_ns - t0) / (t1 - t0)
        p = (1.0 - u) * self._p[i] + u * self._p[i + 1]
        q = slerp(self._q[i], self._q[i + 1], u)
        return make_pose(quat_to_rotmat(q), p)


class TFBuffer:
    """The TF tree from /tf and /tf_static samples."""

    def __init__(self):
        self._parent: dict[str, str] = {}
        self._static: dict[str, np.ndarray] = {}
        self._dynamic: dict[str, PoseTrack] = {}
        self._conflicts: dict[str, set[str]] = {}
        self._seen: set[str] = set()

    def add(self, parent: str, child: str, t_ns: int, translation, quat_wxyz,
            static: bool = False) -> bool:
        """Record the pose of `child` in `parent` at t (ignored time for static edges)."""
        parent, child = _clean(parent), _clean(child)
        if not parent or not child or parent == child:
            return False
        p = np.asarray(translation, dtype=np.float64).reshape(3)
        q = np.asarray(quat_wxyz, dtype=np.float64).reshape(4)
        n = float(np.linalg.norm(q))
        if not (np.all(np.isfinite(p)) and np.isfinite(n) and n > 1e-9):
            return False
        old = self._parent.get(child)
        if old is not None and old != parent:
            self._conflicts.setdefault(child, {old}).add(parent)
        self._parent[child] = parent
        self._seen.update((parent, child))
        if static:
            self._static[child] = make_pose(quat_to_rotmat(q / n), p)
            return True
        return self._dynamic.setdefault(child, PoseTrack()).add(t_ns, p, q)

    def frames(self) -> set[str]:
        return set(self._seen)

    def _path_up(self, frame: str) -> list[str]:
        path = [frame]
        seen = {frame}
        while path[-1] in self._parent:
            if path[-1] in self._conflicts:
                parents = ", ".join(sorted(self._conflicts[path[-1]]))
                raise TFError(f"frame '{path[-1]}' has more than one parent in the TF tree "
                              f"({parents})")
            nxt = self._parent[path[-1]]
            if nxt in seen:
                raise TFError(f"TF has a cycle through frame '{nxt}'")
            path.append(nxt)
            seen.add(nxt)
        return path

    def chain(self, parent: str, child: str) -> tuple[list[str], list[str]]:
        """(child..ancestor, parent..ancestor) frame paths; raises TFError when impossible."""
        parent, child = _clean(parent), _clean(child)
        known = self.frames()
        for f in (parent, child):
            if f not in known:
                listing = ", ".join(sorted(known)) or "none"
                raise TFError(f"frame '{f}' is not in the TF tree (frames: {listing})")
        up_c, up_p = self._path_up(child), self._path_up(parent)
        in_p = set(up_p)
        anc = next((f for f in up_c if f in in_p), None)
        if anc is None:
            raise TFError(f"frames '{parent}' and '{child}' are not connected in the TF tree "
                          f"(roots '{up_p[-1]}' and '{up_c[-1]}')")
        up_c = up_c[:up_c.index(anc) + 1]
        up_p = up_p[:up_p.index(anc) + 1]
        return up_c, up_p

    def _edge(self, child: str, t_ns: int, max_gap_ns: int) -> Optional[np.ndarray]:
        if child in self._static:
            return self._static[child]
        return self._dynamic[child].at(t_ns, max_gap_ns)

    def _to_ancestor(self, path: list[str], t_ns: int, max_gap_ns: int) -> Optional[np.ndarray]:
        T = np.eye(4)
        for f in path[:-1]:  # f's parent is the next frame on the path
            E = self._edge(f, t_ns, max_gap_ns)
            if E is None:
                return None
            T = E @ T
        return T

    def lookup(self, parent: str, child: str, t_ns: int, max_gap_ns: int) -> Optional[np.ndarray]:
        """Pose of `child` in `parent` at t (4x4), or None if a moving edge has no sample
        within max_gap of t. Raises TFError for unknown or unconnected frames."""
        up_c, up_p = self.chain(parent, child)
        A_c = self._to_ancestor(up_c, t_ns, max_gap_ns)
        A_p = self._to_ancestor(up_p, t_ns, max_gap_ns)
        if A_c is None or A_p is None:
            return None
        R, p = A_p[:3, :3], A_p[:3, 3]
        inv = make_pose(R.T, -R.T @ p)
        return inv @ A_c

    def time_range(self, parent: str, child: str) -> Optional[tuple[int, int]]:
        """Times covered by every moving edge of the chain (None = all static)."""
        up_c, up_p = self.chain(parent, child)
        lo, hi = None, None
        for f in up_c[:-1] + up_p[:-1]:
            if f in self._static:
                continue
            r = self._dynamic[f].time_range()
            if r is None:
                continue
            lo = r[0] if lo is None else max(lo, r[0])
            hi = r[1] if hi is None else min(hi, r[1])
        return None if lo is None else (lo, hi)

    def is_static_edge(self, child: str) -> bool:
        return _clean(child) in self._static
