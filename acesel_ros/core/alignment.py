"""The acesel map frame's place in another frame (e.g. the robot's `map`): a similarity
X_map = s R X_acesel + t, estimated from points known in both frames (Umeyama 1991), and
applied to poses and their covariances.

A map made from SfM poses (COLMAP, a phone capture) has its own origin, axes and unit; `s`
turns that unit into metres. A map made from metric poses has s = 1 (a rigid alignment).

Poses are camera-to-world 4x4 (core/geometry.py). Applying the similarity to a pose gives a
rigid pose again: R' = R R_pose, t' = s R t_pose + t (the camera position is a point; the
camera's axes only rotate; the scale changes lengths, not orientations).

Covariance (6x6 over the position and a rotation vector about the fixed world axes, the
geometry_msgs order): a position change dc becomes s R dc and a rotation dθ becomes R dθ, so
J = blockdiag(s R, R) and C' = J C Jᵀ: the position block is rotated and scaled by s², the
rotation block rotated, the cross blocks rotated and scaled by s.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from .errors import InputError
from .geometry import make_pose, quat_to_rotmat, rotmat_to_quat


@dataclass(frozen=True)
class Similarity:
    """X_dst = scale * rotation @ X_src + translation."""
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    translation: np.ndarray = field(default_factory=lambda: np.zeros(3))
    scale: float = 1.0

    @classmethod
    def from_params(cls, xyz_qwxyz: Sequence[float], scale: float = 1.0) -> "Similarity":
        """From [x, y, z, qw, qx, qy, qz] (the source frame's pose in the destination frame,
        quaternion normalised) and a scale > 0. Raises InputError on malformed values."""
        v = np.asarray([float(x) for x in xyz_qwxyz], dtype=np.float64)
        if v.shape != (7,) or not np.all(np.isfinite(v)):
            raise InputError(f"alignment must be 7 finite numbers [x, y, z, qw, qx, qy, qz], "
                             f"got {list(xyz_qwxyz)}")
        if np.linalg.norm(v[3:]) < 1e-9:
            raise InputError("alignment has a zero quaternion (qw, qx, qy, qz)")
        if not (np.isfinite(scale) and scale > 0):
            raise InputError(f"alignment scale must be a finite number > 0, got {scale!r}")
        return cls(quat_to_rotmat(v[3:]), v[:3].copy(), float(scale))

    def params(self) -> list[float]:
        """[x, y, z, qw, qx, qy, qz] (w >= 0); the scale is `self.scale`."""
        return [*map(float, self.translation), *map(float, rotmat_to_quat(self.rotation))]

    @property
    def is_identity(self) -> bool:
        return (self.scale == 1.0 and np.array_equal(self.rotation, np.eye(3))
                and not np.any(self.translation))

    def matrix(self) -> np.ndarray:
        """4x4 homogeneous [sR | t]."""
        return make_pose(self.scale * self.rotation, self.translation)

    def inverse(self) -> "Similarity":
        r = self.rotation.T
        return Similarity(r, -(r @ self.translation) / self.scale, 1.0 / self.scale)

    def apply_points(self, points: np.ndarray) -> np.ndarray:
        p = np.asarray(points, dtype=np.float64)
        return self.scale * p @ self.rotation.T + self.translation

    def apply_pose(self, T: np.ndarray) -> np.ndarray:
        T = np.asarray(T, dtype=np.float64)
        return make_pose(self.rotation @ T[:3, :3],
                         self.scale * self.rotation @ T[:3, 3] + self.translation)

    def jacobian(self) -> np.ndarray:
        """6x6 blockdiag(s R, R): (position, rotation-vector) changes source -> destination."""
        J = np.zeros((6, 6))
        J[:3, :3] = self.scale * self.rotation
        J[3:, 3:] = self.rotation
        return J

    def apply_covariance(self, cov: np.ndarray) -> np.ndarray:
        J = self.jacobian()
        return J @ np.asarray(cov, dtype=np.float64) @ J.T


@dataclass(frozen=True)
class AlignmentFit:
    similarity: Similarity
    residuals: np.ndarray  # (N,) |s R src + t - dst| per point, destination units

    @property
    def rms(self) -> float:
        return float(np.sqrt(np.mean(self.residuals ** 2)))


def umeyama(src: np.ndarray, dst: np.ndarray, with_scale: bool = True) -> AlignmentFit:
    """Least-squares similarity (or rigid transform, with_scale=False) with dst ≈ s R src + t.

    Umeyama, "Least-squares estimation of transformation parameters between two point
    patterns", PAMI 1991: with centred point sets and Σ = dstᶜᵀ srcᶜ / N = U D Vᵀ,
    R = U S Vᵀ (S = diag(1, 1, det(U)det(V)) rules out a reflection), s = tr(D S) / σ²_src,
    t = mean_dst - s R mean_src. Needs >= 3 points not on one line (InputError otherwise).
    """
    a = np.asarray(src, dtype=np.float64)
    b = np.asarray(dst, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3 or a.shape != b.shape:
        raise InputError(f"alignment needs two N x 3 point sets of the same size, got "
                         f"{a.shape} and {b.shape}")
    n = len(a)
    if n < 3:
        raise InputError(f"alignment needs at least 3 points known in both frames, got {n}")
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        raise InputError("alignment points contain NaN or infinity")
    mu_a, mu_b = a.mean(0), b.mean(0)
    ac, bc = a - mu_a, b - mu_b
    var_a = float(np.mean(np.sum(ac * ac, axis=1)))
    sv_a = np.linalg.svd(ac, compute_uv=False)
    if var_a <= 0 or sv_a[1] <= 1e-9 * max(sv_a[0], 1e-300):
        raise InputError(f"alignment points are degenerate (all on one line or one point): "
                         f"{n} points, singular values {sv_a.round(9).tolist()}")
    sigma = bc.T @ ac / n
    U, D, Vt = np.linalg.svd(sigma)
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1.0
    R = U @ S @ Vt
    s = float(np.trace(np.diag(D) @ S) / var_a) if with_scale else 1.0
    t = mu_b - s * R @ mu_a
    sim = Similarity(R, t, s)
    return AlignmentFit(sim, np.linalg.norm(sim.apply_points(a) - b, axis=1))


def rotation_residuals_deg(fit: Similarity, R_src: np.ndarray, R_dst: np.ndarray) -> np.ndarray:
    """(N,) angle between R R_src_i and R_dst_i in degrees: how well the orientations of the
    poses agree once aligned (a check; the fit itself uses positions only)."""
    Rs = np.einsum("ij,njk->nik", fit.rotation, np.asarray(R_src, dtype=np.float64))
    dR = np.einsum("nji,njk->nik", Rs, np.asarray(R_dst, dtype=np.float64))
    # atan2(sin, cos) of the angle: accurate near 0 (arccos of the trace is not)
    sin = 0.5 * np.linalg.norm(np.stack([dR[:, 2, 1] - dR[:, 1, 2], dR[:, 0, 2] - dR[:, 2, 0],
                                         dR[:, 1, 0] - dR[:, 0, 1]], axis=1), axis=1)
    cos = (np.trace(dR, axis1=1, axis2=2) - 1) / 2
    return np.degrees(np.arctan2(sin, cos))
