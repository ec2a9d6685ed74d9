"""The node's output maths in core/: covariance scale and floors, the map alignment (Umeyama
similarity) and their composition with the camera-to-base extrinsic. Hand-computed numbers."""
from __future__ import annotations

import math

import numpy as np
import pytest

from acesel_ros.core.alignment import Similarity, rotation_residuals_deg, umeyama
from acesel_ros.core.covariance import (FALLBACK_COVARIANCE, CovariancePolicy, floor_covariance,
                                        scale_covariance, symmetric_psd)
from acesel_ros.core.errors import InputError
from acesel_ros.core.extrinsic import camera_to_base_covariance
from acesel_ros.core.geometry import invert, is_rigid, make_pose, quat_to_rotmat
from acesel_ros.core.pose_output import PoseOutput


def rz(deg):
    a = math.radians(deg)
    return np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])


# ----- covariance -----

def test_scale_and_floors_on_a_known_jacobian():
    # J (16 x 6): J^T J = diag(4, 4, 4, 100, 100, 100); sigma^2 = 2
    J = np.zeros((16, 6))
    J[0:4, 0] = J[4:8, 1] = J[8:12, 2] = 1.0
    J[12, 3] = J[13, 4] = J[14, 5] = 10.0
    np.testing.assert_array_equal(J.T @ J, np.diag([4.0, 4, 4, 100, 100, 100]))
    solver = 2.0 * np.linalg.inv(J.T @ J)  # sigma^2 (J^T J)^-1 = diag(0.5 x3, 0.02 x3)
    policy = CovariancePolicy(scale=3.0, min_position_std_m=1.5, min_rotation_std_deg=10.0)
    scaled = scale_covariance(solver, policy.scale)
    np.testing.assert_allclose(np.diag(scaled), [1.5, 1.5, 1.5, 0.06, 0.06, 0.06], rtol=1e-15)
    out = floor_covariance(scaled, policy.floor_variances)
    # position variance 1.5 < 1.5^2 = 2.25 -> raised; rotation 0.06 > (10 deg)^2 = 0.030462 -> kept
    np.testing.assert_allclose(np.diag(out), [2.25, 2.25, 2.25, 0.06, 0.06, 0.06], rtol=1e-15)
    assert math.radians(10.0) ** 2 == pytest.approx(0.0304617, abs=1e-7)
    assert np.count_nonzero(out - np.diag(np.diag(out))) == 0


def test_floors_keep_off_diagonals_symmetry_and_psd():
    C = np.zeros((6, 6))
    C[:2, :2] = [[0.04, 0.03], [0.03, 0.09]]  # sigma_x 0.2 m, sigma_y 0.3 m, correlated
    C[2, 2] = 0.16
    C[3:, 3:] = np.diag([1e-4, 4e-4, 9e-4])
    out = floor_covariance(C, CovariancePolicy(1.0, 0.3, 1.0).floor_variances)
    r = math.radians(1.0) ** 2  # 3.0462e-4
    np.testing.assert_allclose(np.diag(out), [0.09, 0.09, 0.16, r, 4e-4, 9e-4], rtol=1e-12)
    assert out[0, 1] == out[1, 0] == 0.03  # the covariance term is kept
    np.testing.assert_array_equal(out, out.T)
    w_before, w_after = np.linalg.eigvalsh(C), np.linalg.eigvalsh(out)
    assert np.all(w_after >= w_before - 1e-15)  # adding a PSD diagonal never lowers one
    np.testing.assert_allclose(np.linalg.eigvalsh(out[:2, :2]), [0.06, 0.12], rtol=1e-12)


def test_no_floor_no_scale_is_the_identity_and_round_off_is_made_psd():
    rng = np.random.default_rng(1)
    A = rng.normal(size=(6, 6))
    C = A @ A.T
    np.testing.assert_array_equal(floor_covariance(C, CovariancePolicy().floor_variances), C)
    bad = np.diag([1.0, 1, 1, 1, 1, -1e-12])
    fixed = symmetric_psd(bad)
    assert np.linalg.eigvalsh(fixed).min() >= 0 and fixed[5, 5] == 0.0
    with pytest.raises(ValueError):
        CovariancePolicy(scale=0.0)
    with pytest.raises(ValueError):
        CovariancePolicy(min_position_std_m=float("nan"))


# ----- alignment -----

def known_similarity():
    return Similarity(quat_to_rotmat([0.7, 0.1, -0.5, 0.3]), np.array([3.0, -1.0, 0.5]), 2.5)


def test_umeyama_recovers_a_known_similarity():
    rng = np.random.default_rng(0)
    src = rng.uniform(-5, 5, size=(12, 3))
    sim = known_similarity()
    fit = umeyama(src, sim.apply_points(src))
    np.testing.assert_allclose(fit.similarity.rotation, sim.rotation, atol=1e-9)
    np.testing.assert_allclose(fit.similarity.translation, sim.translation, atol=1e-9)
    assert fit.similarity.scale == pytest.approx(2.5, abs=1e-9)
    assert fit.rms < 1e-9


def test_umeyama_rigid_case():
    rng = np.random.default_rng(2)
    src = rng.uniform(-2, 2, size=(6, 3))
    rigid = Similarity(rz(37.0), np.array([0.2, 0.4, -1.0]), 1.0)
    fit = umeyama(src, rigid.apply_points(src), with_scale=False)
    assert fit.similarity.scale == 1.0
    np.testing.assert_allclose(fit.similarity.rotation, rz(37.0), atol=1e-9)
    np.testing.assert_allclose(fit.similarity.translation, [0.2, 0.4, -1.0], atol=1e-9)
    # a scaled set fitted rigidly keeps scale 1 and shows the misfit
    scaled = Similarity(rz(37.0), np.zeros(3), 2.0).apply_points(src)
    assert umeyama(src, scaled, with_scale=False).rms > 0.5
    assert umeyama(src, scaled).similarity.scale == pytest.approx(2.0, abs=1e-9)


def test_umeyama_never_returns_a_reflection_and_refuses_degenerate_input():
    rng = np.random.default_rng(3)
    src = rng.uniform(-1, 1, size=(8, 3))
    fit = umeyama(src, src * [1.0, 1.0, -1.0])  # a mirror image
    assert np.linalg.det(fit.similarity.rotation) == pytest.approx(1.0)
    line = np.outer(np.arange(5.0), [1.0, 2.0, 3.0])
    with pytest.raises(InputError, match="degenerate"):
        umeyama(line, line + 1.0)
    with pytest.raises(InputError, match="at least 3 points"):
        umeyama(src[:2], src[:2])
    with pytest.raises(InputError, match="same size"):
        umeyama(src, src[:5])


def test_similarity_on_poses_and_covariances():
    sim = Similarity(rz(90.0), np.array([1.0, 2.0, 3.0]), 2.0)
    T = make_pose(rz(30.0), [1.0, 0.0, 0.0])
    out = sim.apply_pose(T)
    assert is_rigid(out)
    np.testing.assert_allclose(out[:3, :3], rz(120.0), atol=1e-12)
    np.testing.assert_allclose(out[:3, 3], [1.0, 4.0, 3.0], atol=1e-12)  # 2 * Rz90 [1,0,0] + t
    C = np.diag([1.0, 4.0, 9.0, 0.01, 0.04, 0.09])
    C[0, 3] = C[3, 0] = 0.05
    out_c = sim.apply_covariance(C)
    # x <-> y swap under Rz(90), positions x s^2 = 4, rotations unscaled, cross terms x s
    np.testing.assert_allclose(np.diag(out_c), [16.0, 4.0, 36.0, 0.04, 0.01, 0.09], atol=1e-12)
    assert out_c[1, 4] == pytest.approx(2.0 * 0.05) and out_c[0, 3] == pytest.approx(0.0)
    back = sim.inverse()
    np.testing.assert_allclose(back.apply_pose(out), T, atol=1e-12)
    np.testing.assert_allclose(back.apply_covariance(out_c), C, atol=1e-12)
    p = Similarity.from_params(sim.params(), sim.scale)
    np.testing.assert_allclose(p.matrix(), sim.matrix(), atol=1e-12)
    assert Similarity.from_params([0, 0, 0, 1, 0, 0, 0]).is_identity
    for bad, msg in (([0, 0, 0, 0, 0, 0, 0], "zero quaternion"), ([0, 0, 1], "7 finite")):
        with pytest.raises(InputError, match=msg):
            Similarity.from_params(bad)
    with pytest.raises(InputError, match="scale"):
        Similarity.from_params([0, 0, 0, 1, 0, 0, 0], 0.0)


def test_rotation_residuals_of_aligned_poses():
    sim = known_similarity()
    Rs = np.stack([rz(10.0 * i) for i in range(4)])
    Rd = np.einsum("ij,njk->nik", sim.rotation, Rs)
    Rd[2] = Rd[2] @ rz(5.0)  # one pose's orientation off by 5 degrees
    np.testing.assert_allclose(rotation_residuals_deg(sim, Rs, Rd), [0, 0, 5.0, 0], atol=1e-9)


# ----- composition -----

def test_pose_output_composes_scale_alignment_extrinsic_and_floors():
    sim = Similarity(rz(90.0), np.array([10.0, 0.0, 0.0]), 2.0)
    T_base_cam = make_pose(quat_to_rotmat([0.5, -0.5, 0.5, -0.5]), [0.2, 0.0, 1.0])
    policy = CovariancePolicy(scale=4.0, min_position_std_m=0.5, min_rotation_std_deg=0.0)
    out = PoseOutput(sim, T_base_cam, policy)
    T = make_pose(rz(15.0), [1.0, 2.0, 0.5])
    C = np.diag([0.01, 0.02, 0.03, 1e-4, 2e-4, 3e-4])
    T_out, C_out = out.apply(T, C)
    T_map_cam = sim.apply_pose(T)
    np.testing.assert_allclose(T_out, T_map_cam @ invert(T_base_cam), atol=1e-12)
    want = camera_to_base_covariance(sim.apply_covariance(4.0 * C), T_map_cam, T_base_cam)
    want = want + np.diag(np.clip([0.25, 0.25, 0.25, 0, 0, 0] - np.diag(want), 0, None))
    np.testing.assert_allclose(C_out, want, atol=1e-15)
    assert np.all(np.diag(C_out)[:3] >= 0.25)
    # no covariance from the localizer: the fallback, floored, never scaled
    _, C_none = out.apply(T, None)
    np.testing.assert_allclose(np.diag(C_none), [0.25, 0.25, 0.25, 0.01, 0.01, 0.01])
    assert FALLBACK_COVARIANCE[0, 0] == 0.01
    # the default output is the identity
    T_id, C_id = PoseOutput().apply(T, C)
    np.testing.assert_array_equal(T_id, T)
    np.testing.assert_array_equal(C_id, C)
