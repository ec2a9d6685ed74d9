"""RANSAC PnP over dense 2D-3D correspondences, with LM refinement and a pose covariance.

`solve_pose(pts2d, pts3d, K, config)` returns the camera-to-world pose (4x4, metres, OpenCV
camera axes) of the camera that sees world points `pts3d` at pixels `pts2d`. Steps:

1. drop rows with a non-finite value; fewer than `max(4, min_inliers)` left -> ok=False;
2. RANSAC with a P3P-type minimal solver on at most `max_points` rows drawn at random.
   Backends: "poselib" (poselib.estimate_absolute_pose, LO-RANSAC; optional package, imported
   lazily), "opencv" (cv2.solvePnPRansac with cv2.UsacParams: uniform sampling, MSAC score,
   inner local optimisation), "opencv-ransac" (classic cv2.solvePnPRansac with SOLVEPNP_AP3P;
   kept for comparison, 4-10x slower at high outlier ratios), "auto" (default: poselib if it
   is installed, else opencv);
3. inliers recounted on *all* rows at `threshold_px` (point in front of the camera and
   reprojection error below the threshold); with `refine`, cv2.solvePnPRefineLM on those
   inliers and recount, up to `refine_rounds` times;
4. ok = inliers >= min_inliers; covariance (see `pose_covariance`) from the final inliers.

Iteration budget: ACE draws 64 hypotheses and scores them DSAC*-style (soft inlier count, then
refines the best). A plain RANSAC needs more samples than that when the inlier ratio is low
(P3P at 90 % outliers: ~7000 samples for 99.9 %), so here `hypotheses` is the *minimum* number
of samples (poselib honours it; OpenCV has no minimum) and sampling stops adaptively once
`confidence` is reached or `max_iterations` samples were drawn. RANSAC scores hypotheses on a
random subset of `max_points` rows (cost per sample scales with it); the final refinement and
inlier count use all rows, so accuracy does not depend on it. Defaults were chosen by
measurement: docs/solver.md, `python -m acesel_lab.diagnostics.bench_solver`.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Optional

import cv2
import numpy as np

from .errors import InputError
from .geometry import invert, valid_intrinsics

# poselib draws 3x the samples its confidence needs by default; 1x = OpenCV's meaning
DYN_TRIALS_MULT = 1.0
BACKENDS = ("auto", "poselib", "opencv", "opencv-ransac")


@dataclass
class SolverConfig:
    hypotheses: int = 64          # minimum RANSAC samples (ACE draws 64); see module docstring
    max_iterations: int = 10000   # adaptive RANSAC stops at `confidence` or after this many
    confidence: float = 0.999     # probability of having drawn one all-inlier sample
    threshold_px: float = 10.0    # inlier reprojection threshold (ACE: 10 px)
    min_inliers: int = 100        # fewer inliers -> ok=False
    refine: bool = True           # LM refinement on the inliers after RANSAC
    refine_rounds: int = 2        # refine -> recount rounds
    backend: str = "auto"         # "auto" (poselib if installed, else opencv), "poselib",
                                  # "opencv" (USAC), "opencv-ransac" (classic, slower)
    max_points: int = 512         # RANSAC scores on at most this many rows (0 = all)
    seed: int = 0                 # subsampling (and poselib) seed


@dataclass
class PoseResult:
    ok: bool
    pose: Optional[np.ndarray]          # 4x4 camera-to-world
    inliers: int
    inlier_mask: Optional[np.ndarray]   # (N,) bool over the input rows
    covariance: Optional[np.ndarray]    # 6x6, (x, y, z, rot_x, rot_y, rot_z), world frame


@functools.lru_cache(maxsize=1)
def poselib_available() -> bool:
    try:
        import poselib  # noqa: F401
    except ImportError:
        return False
    return True


def resolve_backend(name: str) -> str:
    """The backend "auto" stands for here: "poselib" when it can be imported, else "opencv"."""
    if name not in BACKENDS:
        raise InputError(f"solver backend '{name}' is not one of {', '.join(BACKENDS)}")
    if name == "auto":
        return "poselib" if poselib_available() else "opencv"
    return name


def _fail(n: int, inliers: int = 0, mask: Optional[np.ndarray] = None) -> PoseResult:
    return PoseResult(False, None, inliers, mask if mask is not None else np.zeros(n, bool), None)


def reprojection_residuals(R_wc: np.ndarray, t_wc: np.ndarray, pts2d: np.ndarray,
                           pts3d: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(residuals (N,2) = projection - observation, depth z (N,)) under world-to-camera R, t."""
    pc = pts3d @ R_wc.T + t_wc
    z = pc[:, 2]
    zs = np.where(np.abs(z) > 1e-12, z, 1e-12)
    p = pc @ K.T
    return p[:, :2] / zs[:, None] - pts2d, z


def inlier_mask(R_wc, t_wc, pts2d, pts3d, K, threshold: float) -> np.ndarray:
    """Rows whose point lies in front of the camera (world-to-camera R_wc, t_wc) and
    reprojects within `threshold` pixels of its pixel."""
    r, z = reprojection_residuals(R_wc, t_wc, pts2d, pts3d, K)
    return (z > 0) & (np.einsum("ij,ij->i", r, r) < threshold * threshold)


def pose_covariance(R_wc: np.ndarray, t_wc: np.ndarray, pts2d: np.ndarray, pts3d: np.ndarray,
                    K: np.ndarray) -> Optional[np.ndarray]:
    """6x6 covariance of the camera-to-world pose from the reprojection residuals of `pts`.

    Parameterisation (ROS PoseWithCovariance): T_cw = [Exp(dθ) R_cw | c + dc], with
    dc the camera position change in the world frame and dθ a rotation vector about the fixed
    world axes, applied on the left; order (dc_x, dc_y, dc_z, dθ_x, dθ_y, dθ_z).

    With p_i = R_wc X_i + t_wc = R_cw^T (X_i - c) the camera-frame point and
    u_i = (K p_i)[:2] / z_i its projection, to first order
        dp_i = -R_cw^T dc + R_cw^T [X_i - c]_x dθ,      du_i/dp_i = (K[:2] - u_i e_3^T) / z_i,
    so J_i = du_i/dp_i [-R_cw^T, R_cw^T [X_i - c]_x] (2x6) is the Gauss-Newton Jacobian directly in
    that parameterisation. Then
        H = Σ J_i^T J_i,   σ² = Σ |r_i|² / (2n - 6),   Cov = σ² H^-1.
    None if fewer than 4 points, a point is not in front of the camera, or H is singular.
    """
    n = len(pts2d)
    if n < 4:
        return None
    r, z = reprojection_residuals(R_wc, t_wc, pts2d, pts3d, K)
    if np.any(z <= 1e-9):
        return None
    R_cw = R_wc.T
    c = -R_cw @ t_wc
    u = r + pts2d
    e3 = np.array([0.0, 0.0, 1.0])
    du_dp = (K[None, :2, :] - u[:, :, None] * e3[None, None, :]) / z[:, None, None]
    d = pts3d - c                                           # X_i - c, world frame
    skew = np.zeros((n, 3, 3))
    skew[:, 0, 1], skew[:, 0, 2] = -d[:, 2], d[:, 1]
    skew[:, 1, 0], skew[:, 1, 2] = d[:, 2], -d[:, 0]
    skew[:, 2, 0], skew[:, 2, 1] = -d[:, 1], d[:, 0]
    dp = np.concatenate([np.broadcast_to(-R_wc, (n, 3, 3)), R_wc[None] @ skew], axis=2)  # n,3,6
    J = (du_dp @ dp).reshape(2 * n, 6)
    H = J.T @ J
    sigma2 = float(np.sum(r * r)) / max(2 * n - 6, 1)
    if not np.all(np.isfinite(H)) or np.linalg.cond(H) > 1e14:
        return None
    cov = sigma2 * np.linalg.inv(H)
    return 0.5 * (cov + cov.T)


def _to_Rt(rvec, tvec) -> tuple[np.ndarray, np.ndarray]:
    R = cv2.Rodrigues(np.asarray(rvec, np.float64).reshape(3))[0]
    return R, np.asarray(tvec, np.float64).reshape(3)


def _ransac_opencv(p2, p3, K, cfg: SolverConfig):
    params = cv2.UsacParams()
    params.threshold = float(cfg.threshold_px)
    params.confidence = float(cfg.confidence)
    params.maxIterations = int(max(cfg.max_iterations, 1))
    params.randomGeneratorState = int(cfg.seed) & 0x7FFFFFFF
    params.sampler = cv2.SAMPLING_UNIFORM
    params.score = cv2.SCORE_METHOD_MSAC
    params.loMethod = cv2.LOCAL_OPTIM_INNER_LO
    ok, _, rvec, tvec, _ = cv2.solvePnPRansac(p3, p2, K.copy(), np.zeros(5), params=params)
    if not ok or rvec is None or not np.all(np.isfinite(rvec)) or not np.all(np.isfinite(tvec)):
        return None
    return _to_Rt(rvec, tvec)


def _ransac_opencv_classic(p2, p3, K, cfg: SolverConfig):
    ok, rvec, tvec, _ = cv2.solvePnPRansac(
        p3, p2, K, None, iterationsCount=int(max(cfg.max_iterations, 1)),
        reprojectionError=float(cfg.threshold_px), confidence=float(cfg.confidence),
        flags=cv2.SOLVEPNP_AP3P)
    if not ok or rvec is None or not np.all(np.isfinite(rvec)) or not np.all(np.isfinite(tvec)):
        return None
    return _to_Rt(rvec, tvec)


def _ransac_poselib(p2, p3, K, cfg: SolverConfig):
    try:
        import poselib  # optional dependency, imported only when asked for
    except ImportError:
        raise InputError("solver backend 'poselib' needs the poselib package (pip install poselib)")
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    camera = {"model": "PINHOLE", "width": int(max(2 * cx, 1)), "height": int(max(2 * cy, 1)),
              "params": [float(fx), float(fy), float(cx), float(cy)]}
    ransac = {"max_reproj_error": float(cfg.threshold_px), "min_iterations": int(cfg.hypotheses),
              "max_iterations": int(max(cfg.max_iterations, cfg.hypotheses)),
              "success_prob": float(cfg.confidence), "seed": int(cfg.seed),
              "dyn_num_trials_mult": float(DYN_TRIALS_MULT)}
    bundle = {} if cfg.refine else {"max_iterations": 0}
    pose, info = poselib.estimate_absolute_pose(p2, p3, camera, ransac, bundle)
    if info.get("num_inliers", 0) < 4:
        return None
    R, t = np.asarray(pose.R, np.float64), np.asarray(pose.t, np.float64)
    if not (np.all(np.isfinite(R)) and np.all(np.isfinite(t))):
        return None
    return R, t


def solve_pose(pts2d: np.ndarray, pts3d: np.ndarray, K: np.ndarray,
               config: Optional[SolverConfig] = None) -> PoseResult:
    """Camera-to-world pose from pixels `pts2d` (N,2) seeing world points `pts3d` (N,3).

    Never raises on too few or bad points (ok=False then); raises InputError for invalid
    intrinsics or an unknown / unavailable backend, ValueError for mismatched array shapes.
    """
    cfg = config or SolverConfig()
    resolve_backend(cfg.backend)
    K = np.asarray(K, dtype=np.float64)
    if not valid_intrinsics(K):
        raise InputError(f"camera intrinsics K are not a valid pinhole matrix: {K.tolist()}")
    pts2d = np.asarray(pts2d, dtype=np.float64).reshape(-1, 2)
    pts3d = np.asarray(pts3d, dtype=np.float64).reshape(-1, 3)
    if len(pts2d) != len(pts3d):
        raise ValueError(f"solve_pose: {len(pts2d)} 2-D points but {len(pts3d)} 3-D points")
    n = len(pts2d)
    valid = np.isfinite(pts2d).all(1) & np.isfinite(pts3d).all(1)
    idx = np.flatnonzero(valid)
    if len(idx) < max(4, cfg.min_inliers):
        return _fail(n)
    p2, p3 = np.ascontiguousarray(pts2d[idx]), np.ascontiguousarray(pts3d[idx])
    if K[0, 1] != 0.0:
        # OpenCV's and poselib's pinhole models have no skew: shear the pixels so that
        # u' = fx x + cx, v = fy y + cy, and solve with the skew-free K
        p2[:, 0] -= K[0, 1] * (p2[:, 1] - K[1, 2]) / K[1, 1]
        K = K.copy()
        K[0, 1] = 0.0

    sub = np.arange(len(idx))
    if cfg.max_points and len(idx) > cfg.max_points:
        rng = np.random.default_rng(cfg.seed)
        sub = np.sort(rng.choice(len(idx), cfg.max_points, replace=False))
    ransac = {"opencv": _ransac_opencv, "opencv-ransac": _ransac_opencv_classic,
              "poselib": _ransac_poselib}[resolve_backend(cfg.backend)]
    try:
        Rt = ransac(np.ascontiguousarray(p2[sub]), np.ascontiguousarray(p3[sub]), K, cfg)
    except cv2.error:
        Rt = None
    if Rt is None:
        return _fail(n)
    R, t = Rt
    inl = inlier_mask(R, t, p2, p3, K, cfg.threshold_px)
    for _ in range(cfg.refine_rounds if cfg.refine else 0):
        if inl.sum() < 4:
            break
        rvec, tvec = cv2.solvePnPRefineLM(p3[inl], p2[inl], K, None,
                                          cv2.Rodrigues(R)[0], t.reshape(3, 1).copy())
        R2, t2 = _to_Rt(rvec, tvec)
        inl2 = inlier_mask(R2, t2, p2, p3, K, cfg.threshold_px)
        if inl2.sum() < 0.95 * inl.sum():  # LM went astray: keep the RANSAC pose
            break
        changed = not np.array_equal(inl2, inl)
        R, t, inl = R2, t2, inl2
        if not changed:
            break

    mask = np.zeros(n, bool)
    mask[idx[inl]] = True
    count = int(inl.sum())
    if count < max(4, cfg.min_inliers):
        return _fail(n, count, mask)
    T_wc = np.eye(4)
    T_wc[:3, :3], T_wc[:3, 3] = R, t
    cov = pose_covariance(R, t, p2[inl], p3[inl], K)
    return PoseResult(True, invert(T_wc), count, mask, cov)
