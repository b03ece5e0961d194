"""The posterior covariances of a pose sequence (mnbv_opt.model.posterior) against independent numpy
computations: Lemma 2.1 in the world frame, the filter module's Joseph-form update and prediction."""

import casadi as ca
import numpy as np
import pytest

from mnbv_opt.geometry import exp_so3
from mnbv_opt.model.filter import MotionModel, TargetFilters, predict, update
from mnbv_opt.model.posterior import sx_fused_at_pose, sx_horizon_covariances, sx_kalman_update
from tests.conftest import random_spd


def _numpy_sigma(cam, x, r, R):
    """World-frame measurement covariance R σ² J Jᵀ Rᵀ at the relative position of x (numpy only)."""
    p = R.T @ (x - r)
    J = cam.jacobian(cam.project(p))
    return R @ (cam.pixel_sigma**2 * J @ J.T) @ R.T


def _pose(rng):
    R = exp_so3(rng.normal(scale=0.3, size=3))
    r = rng.normal(scale=0.2, size=3)
    x = r + R @ np.array([rng.uniform(-0.2, 0.2), rng.uniform(-0.2, 0.2), rng.uniform(1.0, 2.5)])
    return r, R, x


def _state_cov(rng):
    """A random 9x9 SPD covariance with a realistic spread of scales (mm, m/s, m/s²)."""
    M = rng.normal(size=(9, 9))
    D = np.diag([1e-2] * 3 + [0.3] * 3 + [1.0] * 3)
    return D @ (M @ M.T / 9 + 0.1 * np.eye(9)) @ D


@pytest.mark.parametrize("seed", range(3))
def test_fused_at_pose_has_the_world_frame_criteria(cam, seed):
    rng = np.random.default_rng(seed)
    r, R, x = _pose(rng)
    A = random_spd(rng, 1e-4, 30.0)
    S = _numpy_sigma(cam, x, r, R)
    Xi_world = A - A @ np.linalg.solve(A + S, A)  # Lemma 2.1 in the world frame
    sA, sx, sr, sR = ca.SX.sym("A", 3, 3), ca.SX.sym("x", 3), ca.SX.sym("r", 3), ca.SX.sym("R", 3, 3)
    Xi_cam = np.array(ca.Function("f", [sA, sx, sr, sR], [sx_fused_at_pose(cam, sA, sx, sr, sR)])(A, x, r, R))
    np.testing.assert_allclose(Xi_cam, R.T @ Xi_world @ R, rtol=1e-10, atol=1e-18)
    assert np.trace(Xi_cam) == pytest.approx(np.trace(Xi_world), rel=1e-12)
    assert np.linalg.det(Xi_cam) == pytest.approx(np.linalg.det(Xi_world), rel=1e-9)


@pytest.mark.parametrize("seed", range(3))
def test_kalman_update_is_the_filters_update(cam, seed):
    """The update U - C (A + S)⁻¹ Cᵀ equals the filter module's Joseph form, and its position block
    Lemma 2.1 with the position block as the prior."""
    rng = np.random.default_rng(seed)
    r, R, x = _pose(rng)
    U = _state_cov(rng)
    S = _numpy_sigma(cam, x, r, R)
    sU, sx, sr, sR = ca.SX.sym("U", 9, 9), ca.SX.sym("x", 3), ca.SX.sym("r", 3), ca.SX.sym("R", 3, 3)
    U1 = np.array(ca.Function("f", [sU, sx, sr, sR], [sx_kalman_update(cam, sU, sx, sr, sR)])(U, x, r, R))
    z = np.concatenate([x, np.zeros(6)])
    ref = update(TargetFilters(z[None], U[None]), x[None], S[None]).P[0]
    np.testing.assert_allclose(U1, ref, rtol=1e-9, atol=1e-14 * np.abs(U).max())
    A = U[:3, :3]
    np.testing.assert_allclose(U1[:3, :3], A - A @ np.linalg.solve(A + S, A), rtol=1e-9, atol=1e-18)


def test_horizon_covariances_follow_the_filter_frame_by_frame(cam):
    """Three frames of the Kalman chain against the filter module's predict/update, the measurement
    covariance of each frame at that frame's predicted target position and pose."""
    rng = np.random.default_rng(7)
    model = MotionModel(dt=1 / 30, process_noise="jerk", q=0.4)
    z = np.concatenate([[0.1, -0.05, 1.6], rng.normal(scale=0.3, size=3), rng.normal(scale=0.5, size=3)])
    U = _state_cov(rng)
    poses = []
    r, R = np.zeros(3), np.eye(3)
    for _ in range(3):
        r = r + rng.normal(scale=0.02, size=3)
        R = R @ exp_so3(rng.normal(scale=0.02, size=3))
        poses.append((r.copy(), R.copy()))
    sz, sU = ca.SX.sym("z", 9), ca.SX.sym("U", 9, 9)
    syms = [(ca.SX.sym(f"r{j}", 3), ca.SX.sym(f"R{j}", 3, 3)) for j in range(3)]
    out = sx_horizon_covariances(cam, sz, sU, syms, ca.DM(model.F), ca.DM(model.W))
    flat = [a for pr in syms for a in pr]
    vals = [v for pr in poses for v in pr]
    got = [np.array(M) for M in ca.Function("f", [sz, sU, *flat], out)(z, U, *vals)]
    f = TargetFilters(z[None].copy(), U[None].copy())
    for j, (r, R) in enumerate(poses):
        if j:
            f = predict(f, model)
        x = f.x[0, :3]
        f = update(f, x[None], _numpy_sigma(cam, x, r, R)[None])  # y = the prediction: the mean stays
        np.testing.assert_allclose(got[j], f.P[0], rtol=1e-8, atol=1e-13 * np.abs(U).max())
