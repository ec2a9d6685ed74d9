"""Rigid transforms, quaternions, pinhole cameras and pose errors (numpy only).

Conventions (docs/reference.md, "Conventions"): poses are camera-to-world 4x4, metres, OpenCV
camera axes.
Quaternions are (w, x, y, z), Hamilton convention.
"""
from __future__ import annotations

import numpy as np

from .errors import InputError


def is_rigid(T: np.ndarray, tol: float = 1e-3) -> bool:
    """True if T is a finite 4x4 rigid transform (orthonormal R, det +1, last row 0 0 0 1)."""
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        return False
    R = T[:3, :3]
    if np.abs(R @ R.T - np.eye(3)).max() > tol or abs(np.linalg.det(R) - 1.0) > tol:
        return False
    return bool(np.allclose(T[3], [0, 0, 0, 1], atol=tol))


def invert(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid 4x4 transform."""
    R, t = T[:3, :3], T[:3, 3]
    out = np.eye(4)
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ t
    return out


def make_pose(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(t).reshape(3)
    return T


def orthonormalize(R: np.ndarray) -> np.ndarray:
    """Nearest rotation matrix (SVD)."""
    U, _, Vt = np.linalg.svd(R)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


def rotmat_to_quat(R: np.ndarray) -> np.ndarray:
    """Rotation matrix -> unit quaternion (w, x, y, z) with w >= 0."""
    R = np.asarray(R, dtype=np.float64)
    tr = np.trace(R)
    if tr > 0:
        s = np.sqrt(tr + 1.0) * 2
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2]) * 2
        q = [(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s]
    elif R[1, 1] > R[2, 2]:
        s = np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2]) * 2
        q = [(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s]
    else:
        s = np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1]) * 2
        q = [(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s]
    q = np.array(q)
    q /= np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def quat_to_rotmat(q) -> np.ndarray:
    """Quaternion (w, x, y, z) -> rotation matrix (normalised first)."""
    w, x, y, z = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def slerp(q0, q1, u: float) -> np.ndarray:
    """Spherical interpolation between unit quaternions (w, x, y, z), u in [0, 1]."""
    q0 = np.asarray(q0, float) / np.linalg.norm(q0)
    q1 = np.asarray(q1, float) / np.linalg.norm(q1)
    d = float(np.dot(q0, q1))
    if d < 0:
        q1, d = -q1, -d
    if d > 0.9995:
        q = q0 + u * (q1 - q0)
        return q / np.linalg.norm(q)
    th = np.arccos(np.clip(d, -1, 1))
    return (np.sin((1 - u) * th) * q0 + np.sin(u * th) * q1) / np.sin(th)


def pose_error(T_est: np.ndarray, T_gt: np.ndarray) -> tuple[float, float]:
    """(rotation error in degrees, translation error in metres) of camera-to-world poses."""
    dR = T_est[:3, :3].T @ T_gt[:3, :3]
    cos = np.clip((np.trace(dR) - 1) / 2, -1.0, 1.0)
    return float(np.degrees(np.arccos(cos))), float(np.linalg.norm(T_est[:3, 3] - T_gt[:3, 3]))


def intrinsics(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    return np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]], dtype=np.float64)


def scale_intrinsics(K: np.ndarray, sx: float, sy: float | None = None) -> np.ndarray:
    """K of an image resized by (sx, sy), with pixel centres at integer + 0.5 convention kept."""
    sy = sx if sy is None else sy
    K2 = np.array(K, dtype=np.float64)
    K2[0, 0] *= sx
    K2[1, 1] *= sy
    K2[0, 2] = (K2[0, 2] + 0.5) * sx - 0.5
    K2[1, 2] = (K2[1, 2] + 0.5) * sy - 0.5
    return K2


# A skew |K[0, 1]| up to this many pixels is numerically zero (what decomposing a projection
# matrix leaves, e.g. 0.0002 px): it shifts no pixel by more than a hundredth of a pixel per
# image height and is treated as zero. A larger one is refused (mapping has no skew term).
SKEW_TOLERANCE_PX = 0.01


def skew_free(K: np.ndarray, what: str) -> np.ndarray:
    """K with a numerically zero skew (and lower-left entries) set to zero; InputError naming
    `what`, the value and the tolerance for a larger one."""
    K = np.array(K, dtype=np.float64).reshape(3, 3)
    for (i, j), name in (((0, 1), "skew K[0][1]"), ((1, 0), "K[1][0]")):
        v = K[i, j]
        if np.isfinite(v) and abs(v) > SKEW_TOLERANCE_PX:
            raise InputError(f"{what}: {name} is {v:g} px; only a numerically zero skew "
                             f"(|skew| <= {SKEW_TOLERANCE_PX:g} px, treated as 0) is supported")
        if np.isfinite(v):
            K[i, j] = 0.0
    return K


def valid_intrinsics(K: np.ndarray) -> bool:
    K = np.asarray(K, dtype=np.float64)
    return (K.shape == (3, 3) and bool(np.all(np.isfinite(K))) and K[0, 0] > 0 and K[1, 1] > 0
            and np.allclose(K[2], [0, 0, 1]))


def project(points_cam: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Nx3 camera-frame points -> Nx2 pixels."""
    p = points_cam @ K.T
    return p[:, :2] / p[:, 2:3]
