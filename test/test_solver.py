"""RANSAC PnP solver: accuracy, inlier counts, failure modes, pose convention, covariance."""
from __future__ import annotations

import dataclasses
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from acesel_ros.core import solver
from acesel_ros.core.errors import InputError
from acesel_ros.core.geometry import invert, pose_error, project
from acesel_ros.core.solver import PoseResult, SolverConfig, pose_covariance, solve_pose

ROOT = Path(__file__).resolve().parents[1]
K = np.array([[525.0, 0, 319.5], [0, 525.0, 239.5], [0, 0, 1]])
BACKENDS = ["opencv", "opencv-ransac"] + (["poselib"] if solver.poselib_available() else [])


def rot(axis, deg) -> np.ndarray:
    return cv2.Rodrigues(np.asarray(axis, float) / np.linalg.norm(axis) * np.radians(deg))[0]


def camera_to_world() -> np.ndarray:
    """A camera far from the origin and strongly rotated: world-to-camera differs a lot."""
    T = np.eye(4)
    T[:3, :3] = rot([0.3, -1.0, 0.4], 70.0)
    T[:3, 3] = [4.0, -2.5, 1.5]
    return T


def problem(T, n_side=(40, 30), outliers=0.5, noise=1.0, seed=0, K=K, window=(4, 4, 636, 476)):
    """Pixels on a grid over 640x480 seeing points 1-4 m deep; `outliers` of the rows get a
    random 3-D point from the scene's bounding box. Returns pts2d, pts3d, true inlier mask
    (rows within 10 px of their true projection)."""
    rng = np.random.default_rng(seed)
    u, v = np.meshgrid(np.linspace(window[0], window[2], n_side[0]),
                       np.linspace(window[1], window[3], n_side[1]))
    uv = np.stack([u.ravel(), v.ravel()], 1)
    z = rng.uniform(1.0, 4.0, len(uv))
    rays = np.linalg.solve(K, np.concatenate([uv, np.ones((len(uv), 1))], 1).T).T
    world = (rays * z[:, None]) @ T[:3, :3].T + T[:3, 3]
    bad = rng.random(len(uv)) < outliers
    world[bad] = rng.uniform(world.min(0), world.max(0), (int(bad.sum()), 3))
    pts2d = uv + rng.normal(0.0, noise, uv.shape)
    cam = (world - T[:3, 3]) @ T[:3, :3]
    err = np.linalg.norm(project(cam, K) - pts2d, axis=1)
    return pts2d, world, (cam[:, 2] > 0) & (err < 10.0)


@pytest.mark.parametrize("backend", BACKENDS)
def test_recovers_pose_with_half_outliers(backend):
    T = camera_to_world()
    p2, p3, true_inl = problem(T, outliers=0.5, noise=1.0, seed=1)
    res = solve_pose(p2, p3, K, SolverConfig(backend=backend))
    assert isinstance(res, PoseResult) and res.ok
    r_deg, t_m = pose_error(res.pose, T)
    assert r_deg < 0.1 and t_m < 0.01, (r_deg, t_m)
    assert abs(res.inliers - true_inl.sum()) <= 0.01 * true_inl.sum() + 2
    assert res.inlier_mask.shape == (len(p2),) and res.inlier_mask.sum() == res.inliers
    assert (res.inlier_mask & true_inl).sum() >= 0.99 * true_inl.sum()


def test_pose_is_camera_to_world():
    T = camera_to_world()
    p2, p3, _ = problem(T, outliers=0.0, noise=0.0)
    res = solve_pose(p2, p3, K, SolverConfig(backend="opencv"))
    assert res.ok
    # translation is the camera centre in the world (world-to-camera would give -R^T c)
    np.testing.assert_allclose(res.pose[:3, 3], T[:3, 3], atol=1e-6)
    np.testing.assert_allclose(res.pose[:3, :3], T[:3, :3], atol=1e-6)
    # and inverting it maps world points to pixels
    cam = (np.c_[p3, np.ones(len(p3))] @ invert(res.pose).T)[:, :3]
    assert np.abs(project(cam, K) - p2).max() < 1e-3


def test_non_finite_rows_are_dropped():
    T = camera_to_world()
    p2, p3, _ = problem(T, outliers=0.3, noise=1.0, seed=2)
    p2[::7, 0] = np.nan
    p3[3::11, 2] = np.inf
    res = solve_pose(p2, p3, K, SolverConfig(backend="opencv"))
    assert res.ok and pose_error(res.pose, T)[0] < 0.1
    assert not res.inlier_mask[::7].any() and not res.inlier_mask[3::11].any()


@pytest.mark.parametrize("n", [0, 3, 50])
def test_too_few_points_is_not_ok(n):
    T = camera_to_world()
    p2, p3, _ = problem(T, outliers=0.0)
    res = solve_pose(p2[:n], p3[:n], K, SolverConfig(min_inliers=100))
    assert not res.ok and res.pose is None and res.covariance is None
    assert res.inlier_mask.shape == (n,)


def test_too_few_inliers_is_not_ok():
    T = camera_to_world()
    p2, p3, true_inl = problem(T, outliers=0.5, seed=3)
    cfg = SolverConfig(backend="opencv", min_inliers=int(true_inl.sum()) + 50)
    res = solve_pose(p2, p3, K, cfg)
    assert not res.ok and res.pose is None
    assert abs(res.inliers - true_inl.sum()) < 0.02 * true_inl.sum()   # still reported
    all_nan = solve_pose(np.full((500, 2), np.nan), np.full((500, 3), np.nan), K)
    assert not all_nan.ok and all_nan.inliers == 0


def test_pure_outliers_are_not_ok():
    rng = np.random.default_rng(4)
    p2 = rng.uniform([0, 0], [640, 480], (1000, 2))
    p3 = rng.uniform(-3, 3, (1000, 3))
    assert not solve_pose(p2, p3, K, SolverConfig(backend="opencv", max_iterations=300)).ok


@pytest.mark.parametrize("backend", BACKENDS)
def test_skewed_intrinsics(backend):
    Ks = K.copy()
    Ks[0, 1] = 3.0
    Ks[1, 1] = 540.0
    T = camera_to_world()
    p2, p3, _ = problem(T, outliers=0.3, noise=0.5, seed=5, K=Ks)
    res = solve_pose(p2, p3, Ks, SolverConfig(backend=backend))
    assert res.ok and pose_error(res.pose, T)[0] < 0.1 and pose_error(res.pose, T)[1] < 0.01


def test_same_seed_same_result():
    T = camera_to_world()
    p2, p3, _ = problem(T, outliers=0.6, seed=6)
    a = solve_pose(p2, p3, K, SolverConfig(seed=3))
    b = solve_pose(p2, p3, K, SolverConfig(seed=3))
    np.testing.assert_array_equal(a.pose, b.pose)
    np.testing.assert_array_equal(a.inlier_mask, b.inlier_mask)


def _cov(noise, n_side, seed=7):
    T = camera_to_world()
    p2, p3, _ = problem(T, n_side=n_side, outliers=0.2, noise=noise, seed=seed)
    res = solve_pose(p2, p3, K, SolverConfig(backend="opencv"))
    assert res.ok
    return res.covariance


def test_covariance_spd_and_shrinks():
    c = _cov(1.0, (40, 30))
    assert c.shape == (6, 6)
    np.testing.assert_allclose(c, c.T, rtol=0, atol=1e-15)
    assert np.linalg.eigvalsh(c).min() > 0
    # variance scales with the noise variance (4x noise -> 16x) ...
    ratio = np.diag(_cov(2.0, (40, 30))) / np.diag(_cov(0.5, (40, 30)))
    assert np.all((ratio > 10) & (ratio < 25)), ratio
    # ... and inversely with the number of points (4x points -> ~1/4)
    ratio = np.diag(_cov(1.0, (80, 60))) / np.diag(_cov(1.0, (40, 30)))
    assert np.all((ratio > 0.15) & (ratio < 0.4)), ratio


def _log_rot(R):
    return cv2.Rodrigues(R)[0].ravel()


def test_covariance_matches_scatter_in_world_frame():
    """Predicted covariance against the scatter of the pose error over noise draws, with the
    error in the ROS parameterisation: (camera position error, left rotation error) in the
    world frame. A covariance of the world-to-camera pose, or in camera axes, fails this
    because the geometry is strongly anisotropic (depth) and the camera strongly rotated."""
    T = camera_to_world()
    rng = np.random.default_rng(8)
    # a narrow field of view: the position is much less certain along the optical axis
    p2_clean, p3, _ = problem(T, n_side=(16, 12), outliers=0.0, noise=0.0,
                              window=(220, 165, 420, 315))
    cfg = SolverConfig(backend="opencv", min_inliers=50)
    errs, covs = [], []
    for _ in range(150):
        res = solve_pose(p2_clean + rng.normal(0, 2.0, p2_clean.shape), p3, K, cfg)
        assert res.ok
        dc = res.pose[:3, 3] - T[:3, 3]
        dth = _log_rot(res.pose[:3, :3] @ T[:3, :3].T)
        errs.append(np.r_[dc, dth])
        covs.append(res.covariance)
    errs, C = np.array(errs), np.mean(covs, axis=0)
    emp = errs.T @ errs / len(errs)
    ratio = np.diag(emp) / np.diag(C)
    assert np.all((ratio > 0.6) & (ratio < 1.6)), ratio
    maha = np.einsum("ij,jk,ik->i", errs, np.linalg.inv(C), errs).mean()
    assert 4.8 < maha < 7.4, maha   # chi^2 with 6 dof has mean 6
    # the anisotropy is real, and along the optical axis in the world frame
    w, V = np.linalg.eigh(C[:3, :3])
    assert w[-1] > 5 * w[0], w
    assert abs(V[:, -1] @ T[:3, 2]) > 0.95


def test_pose_covariance_degenerate_is_none():
    R, t = np.eye(3), np.array([0.0, 0.0, 5.0])
    pts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float)
    assert pose_covariance(R, t, project(pts + t, K), pts, K) is None
    behind = np.array([[0, 0, -10], [1, 0, 0], [0, 1, 0], [1, 1, 0]], float)
    assert pose_covariance(R, t, np.zeros((4, 2)), behind, K) is None


def test_bad_arguments():
    p2, p3, _ = problem(camera_to_world())
    with pytest.raises(InputError, match="backend 'nope'"):
        solve_pose(p2, p3, K, SolverConfig(backend="nope"))
    with pytest.raises(InputError, match="intrinsics"):
        solve_pose(p2, p3, np.full((3, 3), np.nan))
    with pytest.raises(ValueError):
        solve_pose(p2, p3[:-1], K)


def test_poselib_is_optional(monkeypatch):
    out = subprocess.run([sys.executable, "-c", "import sys, acesel_ros.core.solver; "
                          "print('poselib' in sys.modules)"], cwd=ROOT, capture_output=True,
                         text=True, check=True).stdout.strip()
    assert out == "False"
    monkeypatch.setitem(sys.modules, "poselib", None)   # import poselib -> ImportError
    solver.poselib_available.cache_clear()
    try:
        assert solver.resolve_backend("auto") == "opencv"
        p2, p3, _ = problem(camera_to_world(), outliers=0.3)
        assert solve_pose(p2, p3, K, SolverConfig(backend="auto")).ok
        with pytest.raises(InputError, match="pip install poselib"):
            solve_pose(p2, p3, K, dataclasses.replace(SolverConfig(), backend="poselib"))
    finally:
        solver.poselib_available.cache_clear()
