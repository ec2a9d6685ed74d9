"""Frame thinning for sequences: keyframes by motion, then an even cap on the count."""
from __future__ import annotations

from typing import Optional, Sequence

import numpy as np


def motion(T_a: np.ndarray, T_b: np.ndarray) -> tuple[float, float]:
    """(translation in metres, rotation in degrees) between two camera-to-world poses."""
    dR = T_a[:3, :3].T @ T_b[:3, :3]
    cos = np.clip((np.trace(dR) - 1.0) / 2.0, -1.0, 1.0)
    return float(np.linalg.norm(T_b[:3, 3] - T_a[:3, 3])), float(np.degrees(np.arccos(cos)))


def select_keyframes(poses: Sequence[np.ndarray], min_translation: float = 0.0,
                     min_rotation_deg: float = 0.0) -> list[int]:
    """Indices of poses kept: the first, then each that moved at least `min_translation`
    metres OR turned at least `min_rotation_deg` degrees from the last kept one.
    A threshold of 0 is off; with both off every pose is kept."""
    if min_translation <= 0 and min_rotation_deg <= 0:
        return list(range(len(poses)))
    keep: list[int] = []
    for i, T in enumerate(poses):
        if not keep:
            keep.append(i)
            continue
        dt, dr = motion(poses[keep[-1]], T)
        if (min_translation > 0 and dt >= min_translation) or \
                (min_rotation_deg > 0 and dr >= min_rotation_deg):
            keep.append(i)
    return keep


def spread(n: int, max_count: Optional[int]) -> list[int]:
    """At most `max_count` indices of range(n), evenly spread, first and last included."""
    if max_count is None or n <= max_count:
        return list(range(n))
    if max_count <= 1:
        return [0] if max_count == 1 else []
    return sorted({int(round(x)) for x in np.linspace(0, n - 1, max_count)})
