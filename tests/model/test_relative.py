import numpy as np
import pytest
from scipy.optimize import minimize

from mnbv_opt import InputError, h_gradient_analytic, next_best_view, potential, potential_gradient
from mnbv_opt.geometry import exp_so3, fibonacci_sphere
from mnbv_opt.model.relative import planner, planner_pair, sigma_and_derivatives

from conftest import random_rotation, random_spd


def _random_instance(rng):
    A = random_spd(rng, scale=rng.uniform(2e-5, 5e-4), cond=30)
    p = np.array([rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6), rng.uniform(1.0, 5.0)])
    return A, p, random_rotation(rng)


def _fd_gradient(cam, A, p, R, criterion, h=1e-6, belief="stereo"):
    def f(q):
        return potential(cam, A, q, R, criterion, belief)

    return np.array([(f(p + h * e) - f(p - h * e)) / (2 * h) for e in np.eye(3)])


def test_closed_form_sigma_matches_camera(cam, rng):
    for _ in range(5):
        _, p, _ = _random_instance(rng)
        S, dS = sigma_and_derivatives(cam, p)
        np.testing.assert_allclose(S, cam.covariance(p), rtol=1e-12)
        for j, e in enumerate(np.eye(3)):
            fd = (cam.covariance(p + 1e-6 * e) - cam.covariance(p - 1e-6 * e)) / 2e-6
            np.testing.assert_allclose(dS[j], fd, rtol=1e-6, atol=1e-8 * np.abs(S).max())


def test_proposition_3_1_matches_ad_and_finite_differences(cam, rng):
    for _ in range(10):
        A, p, R = _random_instance(rng)
        h_ad, g_ad = potential_gradient(cam, A, p, R)
        h_an, g_an = h_gradient_analytic(cam, A, p, R)
        assert h_ad == pytest.approx(h_an, rel=1e-12)
        np.testing.assert_allclose(g_ad, g_an, rtol=1e-9, atol=1e-12 * np.linalg.norm(g_an))
        np.testing.assert_allclose(g_ad, _fd_gradient(cam, A, p, R, "trace"), rtol=1e-6, atol=1e-7 * np.linalg.norm(g_an))


@pytest.mark.parametrize("criterion", ["det", "max_eig"])
def test_other_criteria_gradients(cam, rng, criterion):
    for _ in range(5):
        A, p, R = _random_instance(rng)
        _, g = potential_gradient(cam, A, p, R, criterion)
        np.testing.assert_allclose(g, _fd_gradient(cam, A, p, R, criterion), rtol=1e-5, atol=1e-6 * np.linalg.norm(g))


@pytest.mark.parametrize("criterion", ["trace", "det", "max_eig"])
def test_next_best_view_near_best_in_travel_ball(cam, criterion):
    """On random instances, the decrease of the criterion along the flow of path length L is at
    least 97% of the best decrease on the sphere of radius L (brute force over 4000 points, refined
    locally); the step never exceeds L and never increases the criterion."""
    rng = np.random.default_rng({"trace": 1, "det": 2, "max_eig": 3}[criterion])
    from mnbv_opt.model.symbolic import camera_graphs

    hfun = camera_graphs(cam).h[criterion]
    dirs = fibonacci_sphere(4000)
    for _ in range(6):
        A, p, R = _random_instance(rng)
        L = rng.uniform(0.02, 0.1)
        res = next_best_view(cam, A, p, R, max_travel=L, criterion=criterion)
        assert np.linalg.norm(res.position - p) <= L + 1e-12
        assert res.path_length <= L + 1e-12
        assert res.value_after < res.value_before
        assert res.value_before == pytest.approx(potential(cam, A, p, R, criterion), rel=1e-12)
        assert res.value_after == pytest.approx(potential(cam, A, res.position, R, criterion), rel=1e-10)
        Arel = R.T @ A @ R
        vals = np.array(hfun.map(len(dirs))(p[:, None] + L * dirs.T, Arel)).ravel()
        d0 = dirs[np.argmin(vals)]
        ang0 = [np.arccos(np.clip(d0[2], -1, 1)), np.arctan2(d0[1], d0[0])]

        def on_sphere(a, p=p, L=L, Arel=Arel):
            d = np.array([np.sin(a[0]) * np.cos(a[1]), np.sin(a[0]) * np.sin(a[1]), np.cos(a[0])])
            return float(hfun(p + L * d, Arel))

        best = minimize(on_sphere, ang0, method="Nelder-Mead", options=dict(xatol=1e-10, fatol=1e-16)).fun
        best = min(best, vals.min())
        assert res.value_after >= best - 1e-9 * abs(best)  # the flow cannot beat the sphere's best
        gain, best_gain = res.value_before - res.value_after, res.value_before - best
        assert gain >= 0.97 * best_gain, (gain / best_gain)


def test_next_best_view_is_accurate_and_converges(cam, rng):
    A, p, R = _random_instance(rng)
    a = next_best_view(cam, A, p, R, max_travel=0.05, tol=1e-6)
    b = next_best_view(cam, A, p, R, max_travel=0.05, tol=1e-12)
    assert b.iterations >= a.iterations
    assert np.linalg.norm(a.position - b.position) < 1e-6
    assert b.error_estimate <= 1e-12 or b.iterations >= 1024
    assert b.path_length == pytest.approx(0.05, rel=1e-8)


def test_zero_travel_and_rotation_invariance(cam, rng):
    A, p, R = _random_instance(rng)
    r0 = next_best_view(cam, A, p, R, max_travel=0.0)
    np.testing.assert_array_equal(r0.position, p)
    assert r0.value_after == r0.value_before and r0.iterations == 0
    # the world prior A seen through R equals the relative prior RᵀAR seen through the identity
    r1 = next_best_view(cam, A, p, R, max_travel=0.03)
    r2 = next_best_view(cam, R.T @ A @ R, p, None, max_travel=0.03)
    np.testing.assert_allclose(r1.position, r2.position, atol=1e-12)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(p_start=[0, 0, -1.0]), "behind the camera"),
        (dict(p_start=[0, 0, 0.0]), "behind the camera"),
        (dict(prior=-np.eye(3)), "positive definite"),
        (dict(prior=np.array([[1, 1e-3, 0], [0, 1, 0], [0, 0, 1.0]]) * 1e-4), "symmetric"),
        (dict(max_travel=-0.1), "max_travel"),
        (dict(criterion="logdet"), "criterion"),
        (dict(belief="correlated"), "unknown belief 'correlated'; expected one of stereo, independent, isotropic"),
        (dict(R=np.diag([1.0, 1.0, -1.0])), "not a rotation"),
    ],
)
def test_next_best_view_bad_input(cam, kwargs, message):
    args = dict(prior=1e-4 * np.eye(3), p_start=[0, 0, 2.0], R=None, max_travel=0.03, criterion="trace")
    args.update(kwargs)
    with pytest.raises(InputError, match=message) as e:
        next_best_view(cam, **args)
    assert "\n" not in str(e.value)


# ------------------------------------------------------------------------------------ beliefs
#: an instance off the optical axis with a correlated prior (camera frame), where the correlations of
#: the stereo covariance matter: the three beliefs plan three different views
_Q = exp_so3(np.array([0.3, -0.2, 0.5]))
OFF_AXIS = dict(prior=_Q @ np.diag([2e-4, 5e-5, 1.2e-3]) @ _Q.T, p_start=np.array([0.5, -0.35, 2.2]), R=None,
                max_travel=0.05)


@pytest.mark.parametrize("criterion", ["trace", "det", "max_eig"])
@pytest.mark.parametrize("belief", ["independent", "isotropic"])
def test_belief_gradients_match_finite_differences(cam, rng, belief, criterion):
    for _ in range(4):
        A, p, R = _random_instance(rng)
        h, g = potential_gradient(cam, A, p, R, criterion, belief)
        assert h != potential(cam, A, p, R, criterion)  # not the stereo potential
        np.testing.assert_allclose(g, _fd_gradient(cam, A, p, R, criterion, belief=belief), rtol=1e-5,
                                   atol=1e-6 * np.linalg.norm(g))


def test_isotropic_potential_depends_on_the_depth_only(cam, rng):
    """With Σ = s(z) I, s = (σ z²/(f b))², h = tr (A⁻¹ + I/s)⁻¹ and dh/dz = tr(Ξ²) s'/s²: the gradient
    points along the optical axis."""
    k = (cam.pixel_sigma / (cam.focal * cam.baseline)) ** 2
    for _ in range(4):
        A, p, R = _random_instance(rng)
        s, ds = k * p[2] ** 4, 4 * k * p[2] ** 3
        Xi = np.linalg.inv(np.linalg.inv(R.T @ A @ R) + np.eye(3) / s)
        h, g = potential_gradient(cam, A, p, R, belief="isotropic")
        assert h == pytest.approx(np.trace(Xi), rel=1e-12)
        np.testing.assert_allclose(g, [0, 0, np.trace(Xi @ Xi) * ds / s**2], rtol=1e-10, atol=1e-14 * abs(g[2]))


def test_stereo_belief_is_the_true_model_as_before(cam):
    """belief="stereo" is the default, bit for bit, with the same cached planner and the closed-form
    graph of before (its name unchanged); the pinned view was computed before beliefs existed."""
    a = next_best_view(cam, **OFF_AXIS)
    b = next_best_view(cam, **OFF_AXIS, belief="stereo")
    np.testing.assert_array_equal(a.position, b.position)
    assert (a.value_after, a.iterations, a.belief, b.belief) == (b.value_after, b.iterations, "stereo", "stereo")
    pinned = [0.543887439310858, -0.3324277369676799, 2.183732132554783]
    np.testing.assert_allclose(a.position, pinned, rtol=0, atol=1e-12)
    assert a.value_after == pytest.approx(0.0006472758630143241, rel=1e-12)
    assert planner(cam) is planner(cam, "trace", "stereo") is not planner(cam, "trace", "independent")
    assert planner_pair(cam, "trace").name() == "nbv_plan_trace_4"
    assert planner_pair(cam, "trace", belief="independent").name() == "nbv_plan_trace_independent_4"


def test_beliefs_plan_different_views_off_the_optical_axis(cam):
    """Off the axis, dropping the correlations changes the view by centimetres; isotropic noise only
    asks for a shorter range (straight along the axis); each view decreases its own belief's potential."""
    views = {b: next_best_view(cam, **OFF_AXIS, belief=b) for b in ("stereo", "independent", "isotropic")}
    p0, L = OFF_AXIS["p_start"], OFF_AXIS["max_travel"]
    for b, v in views.items():
        assert v.belief == b and v.value_after < v.value_before
        assert v.value_after == pytest.approx(potential(cam, OFF_AXIS["prior"], v.position, None, belief=b), rel=1e-10)
        assert np.linalg.norm(v.position - p0) <= L + 1e-12
    assert np.linalg.norm(views["independent"].position - views["stereo"].position) > 0.03
    np.testing.assert_allclose(views["isotropic"].position, p0 - [0, 0, L], atol=1e-9)
    # the stereo view is better than the others under the true model (the one each view is observed with)
    h_true = {b: potential(cam, OFF_AXIS["prior"], v.position) for b, v in views.items()}
    assert h_true["stereo"] < min(h_true["independent"], h_true["isotropic"])


def test_independent_equals_stereo_on_the_optical_axis(cam):
    """On the axis with an axis-aligned prior the stereo covariance is diagonal along the whole path:
    dropping its (zero) correlations changes nothing."""
    kw = dict(prior=np.diag([2e-4, 5e-5, 1.2e-3]), p_start=np.array([0.0, 0.0, 2.2]), R=None, max_travel=0.05)
    a = next_best_view(cam, **kw)
    b = next_best_view(cam, **kw, belief="independent")
    np.testing.assert_allclose(b.position, a.position, rtol=0, atol=1e-10)
    assert b.value_after == pytest.approx(a.value_after, rel=1e-12)
