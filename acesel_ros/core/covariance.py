"""Making the solver's pose covariance fit for a filter: a scale and per-axis floors.

The solver's covariance is σ²(JᵀJ)⁻¹ over the final RANSAC inliers (core/solver.py,
`pose_covariance`). It treats every pixel residual as independent, but neighbouring feature
cells share receptive fields and one head's scene coordinates are correlated, so it claims more
certainty than the data carry, the more so the more inliers there are (thousands of inliers can
give millimetres). A filter fusing it (robot_localization, AMCL's initial pose) would then snap to
every small regression error. How far off it is depends on the scene and the map: measure it
against ground truth (e.g. acesel-evaluate) and set the knobs from that.

Two knobs, applied in the output frame:

- `scale` multiplies σ²(JᵀJ)⁻¹ (a variance factor: `scale` = 4 doubles every standard deviation).
- floors: each variance on the diagonal is raised to at least floor² (positions in metres,
  rotations in radians). The floor is added as an independent term on the diagonal,
  D = diag(max(0, floor² - C_ii)), so C + D keeps C's symmetry and positive semi-definiteness
  (D is PSD and the sum of PSD matrices is PSD), no variance ever decreases, off-diagonal
  covariances are kept and a correlation only shrinks where an axis was raised. Scaling the
  eigen-spectrum instead would also inflate axes that were already above their floor.

Order (core/pose_output.py): scale on the solver's matrix, then frame changes, floors last, so
the floors hold on the axes of the frame the consumer reads.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import numpy as np

# used when the localizer gives no covariance: 0.1 m and ~5.7 degrees standard deviation
FALLBACK_COVARIANCE = np.diag([0.01, 0.01, 0.01, 0.01, 0.01, 0.01])


@dataclass(frozen=True)
class CovariancePolicy:
    """`scale` for the solver's σ²(JᵀJ)⁻¹; floors as standard deviations (0 = none)."""
    scale: float = 1.0
    min_position_std_m: float = 0.0
    min_rotation_std_deg: float = 0.0

    def __post_init__(self):
        for name in ("scale", "min_position_std_m", "min_rotation_std_deg"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0) or (name == "scale" and v <= 0):
                raise ValueError(f"CovariancePolicy.{name} out of range: {v!r}")

    @property
    def floor_variances(self) -> np.ndarray:
        """(6,) variance floors in the (x, y, z, rot X, rot Y, rot Z) order (m², rad²)."""
        p = self.min_position_std_m ** 2
        r = math.radians(self.min_rotation_std_deg) ** 2
        return np.array([p, p, p, r, r, r])


def symmetric_psd(cov: np.ndarray) -> np.ndarray:
    """Exactly symmetric, with negative eigenvalues (round-off) clipped to zero."""
    c = np.asarray(cov, dtype=np.float64)
    c = 0.5 * (c + c.T)
    w, v = np.linalg.eigh(c)
    if w.min() >= 0:
        return c
    c = (v * np.clip(w, 0.0, None)) @ v.T
    return 0.5 * (c + c.T)


def scale_covariance(cov: np.ndarray, scale: float) -> np.ndarray:
    return float(scale) * np.asarray(cov, dtype=np.float64)


def floor_covariance(cov: np.ndarray, floor_variances) -> np.ndarray:
    """C + diag(max(0, floor - C_ii)): diagonal >= floor, symmetric PSD (see module doc)."""
    c = symmetric_psd(cov)
    f = np.asarray(floor_variances, dtype=np.float64).reshape(-1)
    return c + np.diag(np.clip(f - np.diag(c), 0.0, None))


def usable_covariance(cov: Optional[np.ndarray]) -> bool:
    if cov is None:
        return False
    c = np.asarray(cov, dtype=np.float64)
    return c.shape == (6, 6) and bool(np.all(np.isfinite(c)))
