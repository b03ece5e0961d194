import casadi as ca
import numpy as np
import pytest

from mnbv_opt.geometry import exp_so3
from mnbv_opt.model.symbolic import BELIEFS, camera_graphs, sx_criterion, sx_exp_so3, sx_fused, sx_rint, sx_sigma_belief
from mnbv_opt.realize.barrier import sx_psi_field_jacobian, sx_w_step

from conftest import random_spd


def test_criteria_match_numpy(rng):
    X = ca.SX.sym("X", 3, 3)
    fns = {c: ca.Function(c, [X], [sx_criterion(X, c)]) for c in ("trace", "det", "max_eig")}
    for _ in range(20):
        M = random_spd(rng, 1e-3, 50)
        assert float(fns["trace"](M)) == np.trace(M)
        np.testing.assert_allclose(float(fns["det"](M)), np.linalg.det(M), rtol=1e-10)
        np.testing.assert_allclose(float(fns["max_eig"](M)), np.linalg.eigvalsh(M)[-1], rtol=1e-10)


def test_fused_form_equals_lemma(rng):
    A = ca.SX.sym("A", 3, 3)
    S = ca.SX.sym("S", 3, 3)
    f = ca.Function("f", [A, S], [sx_fused(A, S)])
    a, s = random_spd(rng), random_spd(rng, 1e-5, 1e3)
    np.testing.assert_allclose(np.array(f(a, s)), np.linalg.inv(np.linalg.inv(a) + np.linalg.inv(s)), rtol=1e-9)


def test_exp_so3_is_rotation_and_smooth_at_identity(rng):
    w = ca.SX.sym("w", 3)
    E = sx_exp_so3(w)
    f = ca.Function("E", [w], [E, ca.jacobian(ca.vec(E), w)])
    for v in [np.zeros(3), 1e-6 * rng.normal(size=3), rng.normal(size=3), np.array([np.pi - 1e-3, 0, 0])]:
        R, dR = (np.array(o) for o in f(v))
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-14)
        assert abs(np.linalg.det(R) - 1) < 1e-14
        assert np.all(np.isfinite(dR))
        np.testing.assert_allclose(R, exp_so3(v), atol=1e-15)
    # derivative at the identity is the generator of so(3)
    _, dR0 = f(np.zeros(3))
    np.testing.assert_allclose(np.array(dR0)[:, 2].reshape(3, 3, order="F"), [[0, -1, 0], [1, 0, 0], [0, 0, 0]])


def test_sx_rint_is_numpy_rint(rng):
    """Ties to even, the 0.5 - ulp case, large magnitudes and random values, as numpy.rint."""
    x = ca.SX.sym("x")
    F = ca.Function("rint", [x], [sx_rint(x)])
    special = [0.5, 1.5, 2.5, -0.5, -1.5, -2.5, 0.49999999999999994, -0.49999999999999994,
               3.4999999999999996, 2.0**52 - 0.5, 1e15 + 0.5, 0.0, 7.2, -7.7]
    v = np.concatenate([special, rng.normal(size=20000) * 2000, np.arange(-3000, 3000) + 0.5])
    got = np.array(F.map(v.size)(v.reshape(1, -1))).ravel()
    np.testing.assert_array_equal(got, np.rint(v))


def _psi_field_numpy(r, R, p, x, K):
    d = r - x
    return np.concatenate([K * 2 * (R @ p + d), np.cross(p, R.T @ d)])


def test_psi_field_jacobian_matches_finite_differences(rng):
    """J_ψ against central differences of ψ's field (21) at (r + δr, R Exp(θ))."""
    r, R, p, x, K = ca.SX.sym("r", 3), ca.SX.sym("R", 3, 3), ca.SX.sym("p", 3), ca.SX.sym("x", 3), ca.SX.sym("K")
    J = ca.Function("J", [r, R, p, x, K], [sx_psi_field_jacobian(r, R, p, x, K)])
    for _ in range(3):
        Rn = exp_so3(rng.normal(size=3))
        rn, pn, xn = rng.normal(size=(3, 3)) * 2
        Kn = 0.1
        Jn = np.array(J(rn, Rn, pn, xn, Kn))
        h = 1e-6
        Jfd = np.zeros((6, 6))
        for j in range(6):
            e = np.zeros(6)
            e[j] = h
            plus = _psi_field_numpy(rn + e[:3], Rn @ exp_so3(e[3:]), pn, xn, Kn)
            minus = _psi_field_numpy(rn - e[:3], Rn @ exp_so3(-e[3:]), pn, xn, Kn)
            Jfd[:, j] = (plus - minus) / (2 * h)
        np.testing.assert_allclose(Jn, Jfd, rtol=1e-7, atol=1e-8 * np.abs(Jn).max())


def test_w_step_solves_the_linearly_implicit_system(rng):
    """Sherman-Morrison's δ against a dense solve of (I + h J_ψ) δ = -h G, small to huge h."""
    r, R, p, x, K, h = (ca.SX.sym(nm, *sh) for nm, sh in
                        (("r", (3,)), ("R", (3, 3)), ("p", (3,)), ("x", (3,)), ("K", (1,)), ("h", (1,))))
    Gr, Gt = ca.SX.sym("Gr", 3), ca.SX.sym("Gt", 3)
    J = ca.Function("J", [r, R, p, x, K], [sx_psi_field_jacobian(r, R, p, x, K)])
    W = ca.Function("W", [r, R, p, x, K, h, Gr, Gt], [ca.vertcat(*sx_w_step(r, R, p, x, K, h, Gr, Gt))])
    for hn in (1e-3, 0.7, 20.0, 1e3):
        Rn = exp_so3(rng.normal(size=3))
        rn, pn, xn = rng.normal(size=(3, 3)) * 2
        G = rng.normal(size=6)
        want = np.linalg.solve(np.eye(6) + hn * np.array(J(rn, Rn, pn, xn, 0.1)), -hn * G)
        got = np.array(W(rn, Rn, pn, xn, 0.1, hn, G[:3], G[3:])).ravel()
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12 * np.abs(want).max())
    # small h: the explicit Euler step
    got = np.array(W(rn, Rn, pn, xn, 0.1, 1e-9, G[:3], G[3:])).ravel()
    np.testing.assert_allclose(got, -1e-9 * G, rtol=1e-6)


# ------------------------------------------------------------------------------------ beliefs
def _stereo_numpy(cam, p):
    """σ² J Jᵀ from the pixels of p and the Jacobian of (1) as docs/model.md writes it, f from the
    image width and the field of view (not from the camera's own methods)."""
    b, s = cam.baseline, cam.pixel_sigma
    f = cam.width / (2 * np.tan(np.radians(cam.fov_deg) / 2))
    x, y, z = p
    xl, xr, yp = f * (x + b / 2) / z, f * (x - b / 2) / z, f * y / z
    d = xl - xr
    J = b / d**2 * np.array([[-xr, xl, 0.0], [-yp, yp, d], [-f, f, 0.0]])
    return s * s * J @ J.T, f


def _belief_points(rng):
    """Relative positions well off the optical axis (random, |x| and |y| at least 0.2 m), and one on it."""
    pts = [np.array([*(rng.choice([-1, 1], 2) * rng.uniform(0.2, 0.8, 2)), rng.uniform(0.5, 5.0)]) for _ in range(8)]
    return pts + [np.array([0.0, 0.0, 2.5])]


def test_belief_covariances_match_numpy(cam, rng):
    """stereo = σ² J Jᵀ; independent = its diagonal; isotropic = (σ z²/(f b))² I; all symmetric positive
    definite. Off the optical axis the independent belief drops non-zero correlations, on it none (to rounding)."""
    p_sym = ca.SX.sym("p", 3)
    F = {b: ca.Function(b, [p_sym], [sx_sigma_belief(cam, p_sym, b)]) for b in BELIEFS}
    for p in _belief_points(rng):
        S, f = _stereo_numpy(cam, p)
        got = {b: np.array(F[b](p)) for b in BELIEFS}
        np.testing.assert_allclose(got["stereo"], S, rtol=1e-12, atol=1e-15 * np.abs(S).max())
        np.testing.assert_allclose(got["independent"], np.diag(np.diag(S)), rtol=1e-12, atol=0)
        sz = cam.pixel_sigma * p[2] ** 2 / (f * cam.baseline)
        np.testing.assert_allclose(got["isotropic"], sz**2 * np.eye(3), rtol=1e-12, atol=0)
        for b, M in got.items():
            np.testing.assert_array_equal(M, M.T)
            assert np.linalg.eigvalsh(M).min() > 0, b
        off = np.abs(S - np.diag(np.diag(S))).max() / np.abs(S).max()
        assert (off > 1e-3) if p[0] != 0 else (off < 1e-15)


def test_belief_graphs_are_cached_per_camera_and_belief(cam):
    g = {b: camera_graphs(cam, b) for b in BELIEFS}
    assert camera_graphs(cam) is g["stereo"] and camera_graphs(cam, belief="stereo") is g["stereo"]
    assert len({id(v) for v in g.values()}) == len(BELIEFS)
    assert all(v.belief == b for b, v in g.items())
    # the true model's Function names are unchanged (the compile cache's libraries of the stereo model stay valid)
    assert g["stereo"].h["trace"].name() == "h_trace" and g["isotropic"].h["trace"].name() == "h_trace_isotropic"
    p, R = np.array([0.3, -0.2, 2.0]), exp_so3(np.array([0.1, 0.2, -0.3]))
    for b in BELIEFS:
        want = R @ np.array(sx_sigma_belief_dm(cam, p, b)) @ R.T
        np.testing.assert_allclose(np.array(g[b].covariance(p, R)), want, rtol=1e-12, atol=1e-14 * np.abs(want).max())
    with pytest.raises(ValueError, match="unknown belief 'correlated'"):
        camera_graphs(cam, "correlated")
    with pytest.raises(ValueError, match="unknown belief"):
        sx_sigma_belief(cam, ca.SX.sym("p", 3), "diagonal")


def sx_sigma_belief_dm(cam, p, belief):
    """``sx_sigma_belief`` evaluated at a numeric p."""
    q = ca.SX.sym("p", 3)
    return ca.Function("S", [q], [sx_sigma_belief(cam, q, belief)])(p)
