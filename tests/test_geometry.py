"""The shared geometry: SO(3) helpers and the one definition of the field of view (14)/(17), in numpy and
as CasADi expressions (the same formula evaluates to the same numbers)."""

import casadi as ca
import numpy as np
import pytest

from mnbv_opt import geometry as g
from mnbv_opt.model.camera import StereoCamera, paper_camera
from mnbv_opt.model.symbolic import sx_exp_so3, sx_fov_linear, sx_fov_phi

CAM = paper_camera()


def _points(rng, n=200):
    return np.column_stack([rng.uniform(-2, 2, n), rng.uniform(-2, 2, n), rng.uniform(-1, 3, n)])


def test_signed_slacks_are_the_definition(rng):
    """(14) by hand: |x| <= (wz - bf)/(2f), |y| <= wz/(2f), z >= bf/w."""
    P = _points(rng)
    w, b, f = CAM.width, CAM.baseline, CAM.focal
    want = np.column_stack([(w * P[:, 2] - b * f) / (2 * f) - np.abs(P[:, 0]), w * P[:, 2] / (2 * f) - np.abs(P[:, 1]),
                            P[:, 2] - b * f / w])
    np.testing.assert_allclose(g.fov_slacks(CAM, P), want, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(g.fov_slack_min(CAM, P), g.fov_slacks(CAM, P).min(axis=1))
    np.testing.assert_array_equal(CAM.fov_slacks(P), g.fov_slacks(CAM, P))
    # the five affine functions: their minimum is the smallest signed slack
    np.testing.assert_allclose(np.min(np.array(g.fov_affine(CAM, *P.T)), axis=0), g.fov_slack_min(CAM, P), atol=1e-15)


def test_in_view_geometry():
    """On the optical axis beyond the minimum range: in view; behind the camera: out, although every
    squared φ of (17) is positive there (the mirrored region the signed test exists for)."""
    z_min = g.fov_bounds(CAM, 1.0)[2]
    assert z_min == pytest.approx(CAM.min_range)
    front, behind = np.array([[0.0, 0.0, 2.0]]), np.array([[0.0, 0.0, -2.0]])
    assert g.fov_slack_min(CAM, front)[0] > 0 and g.fov_slack_min(CAM, behind)[0] < 0
    assert all(v > 0 for v in g.fov_phi(CAM, *behind[0]))
    # the corner of the view: every slack of the edges zero
    z = 2.0
    hx, hy, _ = g.fov_bounds(CAM, z)
    s = g.fov_slacks(CAM, np.array([[hx, hy, z]]))[0]
    assert s[0] == pytest.approx(0, abs=1e-15) and s[1] == pytest.approx(0, abs=1e-15)


def test_numpy_and_casadi_evaluate_the_same_formula(rng):
    p = ca.SX.sym("p", 3)
    lin = ca.Function("lin", [p], [sx_fov_linear(CAM, p)])
    phi = ca.Function("phi", [p], [sx_fov_phi(CAM, p)])
    for q in _points(rng, 30):
        np.testing.assert_array_equal(np.array(lin(q)).ravel(), np.array(g.fov_affine(CAM, *q)))
        np.testing.assert_array_equal(np.array(phi(q)).ravel(), np.array(g.fov_phi(CAM, *q)))


def test_exp_log_and_invariants(rng):
    w_sym = ca.SX.sym("w", 3)
    E = ca.Function("E", [w_sym], [sx_exp_so3(w_sym)])
    for scale in (1e-9, 1e-4, 0.3, 2.0, 3.1):
        w = rng.normal(size=3)
        w *= scale / np.linalg.norm(w)
        R = g.exp_so3(w)
        assert np.abs(R.T @ R - np.eye(3)).max() < 1e-14 and np.linalg.det(R) == pytest.approx(1.0, abs=1e-14)
        np.testing.assert_allclose(np.array(E(w)), R, atol=1e-15)
        np.testing.assert_allclose(g.log_so3(R), w, atol=1e-12)
        assert g.rotation_angle(np.eye(3), R) == pytest.approx(scale, abs=1e-7)
    v = rng.normal(size=3)
    u = rng.normal(size=3)
    np.testing.assert_allclose(g.skew(v) @ u, np.cross(v, u), atol=1e-15)
    np.testing.assert_allclose(g.vee(g.skew(v)), v, atol=1e-15)


def test_look_at(rng):
    for _ in range(20):
        r, t = rng.normal(size=3), rng.normal(size=3)
        R = g.look_at_rotation(r, t)
        assert np.abs(R.T @ R - np.eye(3)).max() < 1e-14 and np.linalg.det(R) == pytest.approx(1.0)
        np.testing.assert_allclose(R[:, 2], (t - r) / np.linalg.norm(t - r), atol=1e-14)
        assert abs(R[2, 0]) < 1e-12  # the baseline horizontal (world up is z)
    R = g.look_at_rotation(np.zeros(3), [0.0, 0.0, 5.0])  # along up: the world x axis stands in
    assert np.abs(R.T @ R - np.eye(3)).max() < 1e-14
    with pytest.raises(ValueError, match="coincides"):
        g.look_at_rotation(np.ones(3), np.ones(3))


def test_wider_camera_sees_more():
    wide = StereoCamera(baseline=0.1, width=1024, fov_deg=100.0)
    P = np.array([[1.5, 0.0, 2.0]])
    assert g.fov_slack_min(CAM, P)[0] < 0 < g.fov_slack_min(wide, P)[0]


def test_limit_rotation_moves_along_the_geodesic_by_the_limit():
    from mnbv_opt.geometry import exp_so3, limit_rotation, rotation_angle

    rng = np.random.default_rng(4)
    for _ in range(20):
        R0 = exp_so3(rng.normal(size=3))
        w = rng.normal(size=3)
        w *= rng.uniform(0.1, 3.0) / np.linalg.norm(w)
        R1 = R0 @ exp_so3(w)
        cap = 0.05
        R = limit_rotation(R0, R1, cap)
        assert rotation_angle(R0, R) == pytest.approx(cap, abs=1e-12)
        np.testing.assert_allclose(R, R0 @ exp_so3(w * cap / np.linalg.norm(w)), atol=1e-12)
        assert np.abs(R.T @ R - np.eye(3)).max() < 1e-12 and np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)
        assert limit_rotation(R0, R1, np.inf) is R1 or np.array_equal(limit_rotation(R0, R1, np.inf), R1)
        np.testing.assert_array_equal(limit_rotation(R0, R1, 4.0), R1)  # within the limit: unchanged


@pytest.mark.parametrize("angle", [0.0, 1e-9, 1e-7, 1e-5, 1e-2, 1.0, 2.9, 3.1])
def test_fast_log_and_batched_exp_agree_with_the_reference(rng, angle):
    """``log_so3_small`` (closed form, its series below 1e-6 rad, the quaternion route above 3 rad)
    and ``exp_so3_many`` against ``log_so3`` / ``exp_so3``, at angles from 0 to near π."""
    W = rng.normal(size=(20, 3))
    W *= angle / np.linalg.norm(W, axis=1)[:, None]
    E = g.exp_so3_many(W)
    for w, Ew in zip(W, E, strict=True):
        np.testing.assert_allclose(Ew, g.exp_so3(w), atol=2e-16 * 8)
        np.testing.assert_allclose(g.log_so3_small(Ew), g.log_so3(Ew), atol=1e-15 + 1e-14 * angle)
