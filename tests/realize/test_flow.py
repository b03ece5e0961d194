"""The barrier gradient flow (19)-(25): gradients, SO(3) integration, step control, statuses."""

import numpy as np
import pytest

from mnbv_opt import InputError, paper_camera
from mnbv_opt.compiled import compile_enabled
from mnbv_opt.geometry import exp_so3, look_at_rotation, rotation_angle
from mnbv_opt.realize.barrier import BARRIER_INLINE_MAX_N
from mnbv_opt.realize.flow import barrier_gradient_ad, barrier_gradient_analytic, barrier_value, realize_flow
from mnbv_opt.realize.flow_graph import BALANCE_PULL, BALANCE_STEPS, NO_LIMIT, flow_runner
from mnbv_opt.realize.options import FlowOptions
from mnbv_opt.realize.spec import RealizationSpec, evaluate

CAM = paper_camera()
#: no early stop: the flow runs to max_iter, max_travel, psi_tol or grad_tol
NOSTOP = {"stall_steps": 0, "balance_tol": 0.0}
HALF = np.tan(np.radians(35.0))  # tan of half the field of view


# ------------------------------------------------------------------------------------ instances
def scene(seed, n=5, spread=0.6):
    """Camera at r0 looking at the origin; n targets at depths 1.5-3 m, within ``spread`` of the
    half field of view, returned with their relative positions."""
    rng = np.random.default_rng(seed)
    r0 = np.array([0.2, -2.5, 0.3]) + rng.normal(scale=0.1, size=3)
    R0 = look_at_rotation(r0, np.zeros(3))
    z = rng.uniform(1.5, 3.0, n)
    P = np.column_stack([rng.uniform(-1, 1, n) * spread * HALF * z, rng.uniform(-1, 1, n) * spread * HALF * z, z])
    return r0, R0, r0 + P @ R0.T, P


def realizable(seed, rho=1e-4, toward=0.03):
    """Objective = target 0, view = its current relative position moved ``toward`` m toward the
    camera (like a relative next best view): realizable with every target well inside the view."""
    r0, R0, X, P = scene(seed)
    view = P[0] - toward * P[0] / np.linalg.norm(P[0])
    return RealizationSpec(CAM, r0, R0, X, X[0], view, rho=rho)


def binding(seed, rho=1e-2):
    """Objective = a target with four more on a ring of radius ~0.9 m around it (in the plane facing
    the camera, 2.5 m away), wanted 30 cm in front of the camera. From 30 cm the ring points lie more
    than 67° off any direction out of the plane, outside every 70° view: the field of view binds
    for every orientation."""
    rng = np.random.default_rng(seed)
    r0 = np.array([0.2, -2.5, 0.3]) + rng.normal(scale=0.1, size=3)
    R0 = look_at_rotation(r0, np.zeros(3))
    ang = np.linspace(0, 2 * np.pi, 4, endpoint=False) + rng.uniform(0, np.pi / 2)
    rad = rng.uniform(0.8, 1.0, 4)
    P = np.vstack([[0.0, 0.0, 2.5], np.column_stack([rad * np.cos(ang), rad * np.sin(ang), 2.5 + rng.normal(scale=0.1, size=4)])])
    X = r0 + P @ R0.T
    return RealizationSpec(CAM, r0, R0, X, X[0], np.array([0.1, 0.05, 0.3]), rho=rho)


def centroid_spec(seed, n=5, rho=1e-2):
    """Objective = the centroid of the targets, view = its relative position 5 cm closer."""
    r0, R0, X, P = scene(seed, n)
    c = P.mean(axis=0)
    return RealizationSpec(CAM, r0, R0, X, X.mean(axis=0), c - 0.05 * c / np.linalg.norm(c), rho=rho)


def random_pose_spec(rng, n):
    """A generic instance at a random interior pose (for the gradient checks)."""
    r0, R0, X, _ = scene(int(rng.integers(1 << 30)), n)
    dr = rng.normal(scale=0.05, size=3)
    R = R0 @ exp_so3(rng.normal(scale=0.05, size=3))
    return RealizationSpec(CAM, r0 + dr, R, X, X[-1], np.array([0.1, -0.05, 1.8]), rho=1e-2)


def random_skew(rng):
    w = rng.normal(size=3)
    return np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])


def psi_hat_np(spec, r, R):
    return evaluate(spec, r, R)[1]


# ------------------------------------------------------------------------------------ gradients
@pytest.mark.parametrize("n", [1, 5, BARRIER_INLINE_MAX_N + 6])
def test_analytic_gradient_matches_ad(n):
    rng = np.random.default_rng(100 + n)
    for _ in range(4):
        spec = random_pose_spec(rng, n)
        r, R = spec.position, spec.rotation
        ga_r, ga_R = barrier_gradient_analytic(spec, r, R)
        gd_r, gd_R = barrier_gradient_ad(spec, r, R)
        scale = np.abs(ga_r).max() + np.abs(ga_R).max()
        assert np.abs(ga_r - gd_r).max() < 1e-11 * scale
        assert np.abs(ga_R - gd_R).max() < 1e-11 * scale
        assert np.abs(ga_R + ga_R.T).max() < 1e-14 * scale  # skew-symmetric
        # the flow's own core (inlined SX for small n, mapped kernel above) gives the same numbers
        from mnbv_opt.realize.barrier import barrier_graphs

        out = barrier_graphs(CAM, n).core(r, R, spec.targets.T, spec.view, spec.objective, spec.rho, np.ones((1, n)))
        psi, psi_hat, margin = evaluate(spec, r, R)
        assert float(out[0]) == pytest.approx(psi_hat, rel=1e-13)
        assert float(out[1]) == pytest.approx(psi, rel=1e-13)
        assert float(out[2]) == pytest.approx(margin, rel=1e-13)
        assert np.abs(np.array(out[3]).ravel() - ga_r).max() < 1e-11 * scale
        w = np.array(out[4]).ravel()
        assert np.abs(np.array([ga_R[2, 1], ga_R[0, 2], ga_R[1, 0]]) - w).max() < 1e-11 * scale


@pytest.mark.parametrize("n", [4, BARRIER_INLINE_MAX_N + 6])
def test_masked_targets_do_not_count(n):
    """A target masked out of the core (here one behind the camera, where its terms are not finite)
    changes nothing: the core equals the core of the other targets with ρ scaled so that ρ/n is
    over the counted ones, and the flow on all slots with that mask is the flow on the others."""
    from mnbv_opt.realize.barrier import barrier_graphs

    spec = centroid_spec(8, n=n)
    X = spec.targets.copy()
    X[1] = spec.position - 2.0 * spec.rotation[:, 2]  # behind the camera
    mask = np.ones((1, n))
    mask[0, 1] = 0
    keep = mask[0] > 0
    r, R = spec.position, spec.rotation
    full = barrier_graphs(CAM, n).core(r, R, X.T, spec.view, spec.objective, spec.rho * n / (n - 1), mask)
    sub = barrier_graphs(CAM, n - 1).core(r, R, X[keep].T, spec.view, spec.objective, spec.rho, np.ones((1, n - 1)))
    for a, b in zip(full, sub, strict=True):
        np.testing.assert_allclose(np.array(a), np.array(b), rtol=1e-12, atol=1e-15)
    sub_spec = RealizationSpec(CAM, r, R, X[keep], spec.objective, spec.view, rho=spec.rho)
    want = realize_flow(sub_spec, max_travel=0.02, **NOSTOP)
    run = flow_runner(CAM, n, masked=True)
    opts = FlowOptions(**NOSTOP)
    kw = dict(view=spec.view, objective=spec.objective, position=r, rotation=R, rho=spec.rho, gain=spec.gain,
              margin=sub_spec.margin, travel=0.02, options=opts, dt0=opts.dt0)
    with run.lock:
        s, _ = run.solve(X, mask=keep, **kw)
        run.solve(X[[0] * n], **kw)  # and back to all targets: the mask is reset
        assert run.mask.min() == 1.0
    np.testing.assert_allclose(s[:3], want.position, rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="no mask"):
        flow_runner(CAM, n).solve(X, mask=keep, **kw)
    assert NO_LIMIT > 1e100


def test_batched_barrier_equals_the_loop_builder():
    """The matrix-built (19) of the flow equals :func:`mnbv_opt.realize.barrier.sx_barrier` (a loop)."""
    import casadi as ca

    from mnbv_opt.realize.barrier import sx_barrier, sx_barrier_batch

    n = 7
    r, R, X = ca.SX.sym("r", 3), ca.SX.sym("R", 3, 3), ca.SX.sym("X", 3, n)
    F = ca.Function("F", [r, R, X], [sx_barrier(CAM, r, R, X, 1e-2) - sx_barrier_batch(CAM, r, R, X, 1e-2),
                                     sx_barrier(CAM, r, R, X, 1e-2)])
    spec = random_pose_spec(np.random.default_rng(3), n)
    diff, val = F(spec.position, spec.rotation, spec.targets.T)
    assert float(val) > 0 and abs(float(diff)) < 1e-15 * float(val)


def test_position_gradient_matches_central_differences():
    rng = np.random.default_rng(7)
    h = 1e-6
    for _ in range(5):
        spec = random_pose_spec(rng, 5)
        r, R = spec.position, spec.rotation
        g_r, _ = barrier_gradient_analytic(spec, r, R)
        fd = np.array([(psi_hat_np(spec, r + h * e, R) - psi_hat_np(spec, r - h * e, R)) / (2 * h) for e in np.eye(3)])
        assert np.abs(fd - g_r).max() < 1e-6 * np.abs(g_r).max()


def test_rotation_gradient_is_the_directional_derivative_along_R_exp():
    """d/dε ψ̂(r, R Exp(εΩ)) at ε = 0 equals tr(∇_R ψ̂ᵀ Ω) for skew Ω (the convention of (21)-(25))."""
    rng = np.random.default_rng(8)
    eps = 1e-6
    for _ in range(5):
        spec = random_pose_spec(rng, 5)
        r, R = spec.position, spec.rotation
        _, g_R = barrier_gradient_analytic(spec, r, R)
        for _ in range(3):
            Om = random_skew(rng)
            w = np.array([Om[2, 1], Om[0, 2], Om[1, 0]])
            fd = (psi_hat_np(spec, r, R @ exp_so3(eps * w)) - psi_hat_np(spec, r, R @ exp_so3(-eps * w))) / (2 * eps)
            exact = np.trace(g_R.T @ Om)
            assert fd == pytest.approx(exact, rel=1e-6, abs=1e-9 * np.abs(g_R).max())


def test_barrier_value_matches_numpy_and_is_blind_behind_the_camera():
    spec = realizable(3)
    psi, psi_hat, margin = barrier_value(spec, spec.position, spec.rotation)
    assert (psi, psi_hat, margin) == pytest.approx(evaluate(spec, spec.position, spec.rotation), rel=1e-13)
    # turn the camera around: every target behind it, margin < 0, yet the formula (19) stays finite
    R_back = spec.rotation @ exp_so3([0.0, np.pi, 0.0])
    psi_b, psi_hat_b, margin_b = barrier_value(spec, spec.position, R_back)
    assert margin_b < 0 and np.isfinite(psi_hat_b) and psi_hat_b > 0
    assert evaluate(spec, spec.position, R_back)[1] == np.inf


# ------------------------------------------------------------------------------------ the flow
def test_rotation_stays_orthonormal_after_thousands_of_steps():
    spec = centroid_spec(11)
    res = realize_flow(spec, max_iter=6000, psi_tol=0.0, grad_tol=0.0, **NOSTOP, record=True)
    assert res.status == "max_iter" and res.iterations == 6000
    assert res.extra["accepted"] > 2000
    Rs = res.extra["trace_rotation"]
    err = np.linalg.norm(np.swapaxes(Rs, 1, 2) @ Rs - np.eye(3), axis=(1, 2))
    assert err.max() < 1e-10
    assert np.abs(np.linalg.det(Rs) - 1).max() < 1e-12
    assert np.linalg.norm(res.rotation.T @ res.rotation - np.eye(3)) < 1e-10
    # the pose moved: this is not a flow that sat still
    assert np.linalg.norm(res.rotation - spec.rotation) > 1e-2


def _check_path(spec, res):
    """The recorded path: every pose strictly inside the (margin-shrunk) signed set (14), checked
    independently in numpy, and ψ̂ strictly decreasing."""
    ps, Rs = res.extra["trace_position"], res.extra["trace_rotation"]
    assert len(ps) == res.extra["accepted"] + 1
    assert np.allclose(ps[0], spec.position) and np.allclose(Rs[0], spec.rotation)
    for r, R in zip(ps, Rs, strict=True):
        rel = spec.relative_targets(r, R)
        assert rel[:, 2].min() > 0  # in front of the camera
        assert CAM.fov_slacks(rel).min() > spec.margin
    ph = res.extra["trace_psi_hat"]
    assert np.all(np.diff(ph) < 0)
    # the traced values are the model's values at the traced poses
    for k in np.linspace(0, len(ps) - 1, 7).astype(int):
        psi, psi_hat, margin = evaluate(spec, ps[k], Rs[k])
        assert ph[k] == pytest.approx(psi_hat, rel=1e-12)
        assert res.extra["trace_psi"][k] == pytest.approx(psi, rel=1e-9, abs=1e-18)
        assert res.extra["trace_margin"][k] == pytest.approx(margin, rel=1e-12)
    # the path length is the sum of the recorded steps
    assert res.extra["path_length"] == pytest.approx(np.linalg.norm(np.diff(ps, axis=0), axis=1).sum(), rel=1e-12)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_realizable_view_is_realized(seed):
    spec = realizable(seed)
    assert evaluate(spec, spec.position, spec.rotation)[0] > 5e-4  # the start is 3 cm off
    res = realize_flow(spec, max_iter=3000, record=True)
    assert res.method == "flow" and res.success
    assert res.status in ("converged", "max_iter")
    assert res.psi < 1e-6
    assert res.min_fov_margin > 0.2  # every target well in view
    psi, psi_hat, margin = evaluate(spec, res.position, res.rotation)
    assert res.psi == pytest.approx(psi, rel=1e-9, abs=1e-18)
    assert res.psi_hat == pytest.approx(psi_hat, rel=1e-12)
    assert res.min_fov_margin == pytest.approx(margin, rel=1e-12)
    assert res.extra["grad_norm"] >= 0 and res.extra["path_length"] > 0.02
    _check_path(spec, res)


@pytest.mark.parametrize("seed", [0, 1])
def test_fov_binding_view_stays_feasible(seed):
    spec = binding(seed)
    # the instance binds: placing the objective exactly at the view (r = x̂_o - R p_o) loses a target
    # for the start orientation and for 300 random orientations
    rng = np.random.default_rng(seed)
    for k in range(301):
        R = spec.rotation if k == 0 else spec.rotation @ exp_so3(rng.normal(scale=1.5, size=3))
        r = spec.objective - R @ spec.view
        assert CAM.fov_slacks(spec.relative_targets(r, R)).min() < 0
    res = realize_flow(spec, max_iter=3000, record=True)
    assert res.success
    assert res.min_fov_margin > 0
    assert res.psi > 1e-3  # the view is not reached, every target stays in view
    assert res.psi < 0.5 * evaluate(spec, spec.position, spec.rotation)[0]  # but it got closer
    _check_path(spec, res)


def test_binding_with_safety_margin():
    base = binding(0)
    m = 0.05
    spec = RealizationSpec(CAM, base.position, base.rotation, base.targets, base.objective, base.view, rho=base.rho,
                           margin=m)
    res = realize_flow(spec, max_iter=2000, record=True)
    assert res.success and res.min_fov_margin > m
    _check_path(spec, res)


def mirrored_case():
    """The objective on the optical axis 5 m ahead is wanted at 1.5 m; two more targets sit 2.5 m
    ahead, 20 cm off the axis. The position gradient 2(R p_o - x̂_o + r) is 7 m long along the axis;
    one Euler step with K Δt = 0.5 realizes ψ = 0 exactly, moving the camera 3.5 m forward, past
    the two nearer targets into the mirrored region behind the camera."""
    r0 = np.array([0.0, 0.0, 0.0])
    R0 = look_at_rotation(r0, [0.0, 3.0, 0.0])
    P = np.array([[0.0, 0.0, 5.0], [0.2, 0.0, 2.5], [-0.2, 0.0, 2.5]])
    X = r0 + P @ R0.T
    return RealizationSpec(CAM, r0, R0, X, X[0], np.array([0.0, 0.0, 1.5]), rho=1e-2, gain=0.1)


def euler_step(spec, r, R, dt):
    """Plain explicit Euler of (20) with a fixed step and no control (for comparison)."""
    g_r, g_R = barrier_gradient_analytic(spec, r, R)
    w = np.array([g_R[2, 1], g_R[0, 2], g_R[1, 0]])
    return r - dt * spec.gain * g_r, R @ exp_so3(-dt * w)


def test_fixed_step_jumps_behind_the_camera_but_the_flow_does_not():
    spec = mirrored_case()
    dt = 5.0
    r1, R1 = euler_step(spec, spec.position, spec.rotation, dt)
    rel = spec.relative_targets(r1, R1)
    assert np.all(CAM.fov_margins(rel) > 0)  # the squared φ of (17) all say "in view" ...
    assert np.all(rel[1:, 2] < 0)  # ... but the two nearer targets are behind the camera
    assert CAM.fov_slacks(rel).min() < 0
    # and the formula (19) is much lower there: a test on ψ̂ and φ > 0 alone would accept the jump
    assert barrier_value(spec, r1, R1)[1] < 0.1 * barrier_value(spec, spec.position, spec.rotation)[1]

    res = realize_flow(spec, dt0=dt, max_iter=3000, record=True)
    assert res.success and res.min_fov_margin > 0
    assert res.extra["rejected"] >= 1  # the first try (the jump) was refused
    _check_path(spec, res)
    assert res.psi < 0.5 * evaluate(spec, spec.position, spec.rotation)[0]


def test_travel_limit():
    spec = realizable(4)
    for limit in (0.005, 0.0333):
        res = realize_flow(spec, max_travel=limit, **NOSTOP, record=True)
        assert res.status == "travel_limit" and res.success
        assert res.extra["path_length"] <= limit + 1e-12
        assert res.extra["path_length"] == pytest.approx(limit, abs=1e-12)
        assert np.linalg.norm(res.position - spec.position) <= limit + 1e-12
        assert np.all(res.extra["trace_path"] <= limit + 1e-12)
        _check_path(spec, res)
    # without the cap the same flow goes further
    free = realize_flow(spec, max_iter=2000, **NOSTOP)
    assert free.extra["path_length"] > 0.0333
    # zero travel: nothing moves
    res0 = realize_flow(spec, max_travel=0.0)
    assert res0.status == "travel_limit" and np.array_equal(res0.position, spec.position)


@pytest.mark.parametrize("make, seed", [(realizable, 4), (binding, 1), (centroid_spec, 3)])
def test_turn_limit(make, seed):
    """A binding rotation limit: the flow follows the free flow's path step for step until the step
    that would pass the limit, which is shortened to end on it, and stops there (turn_limit), every
    target in view; the free flow turns by more than the limit, and ψ̂ (decreasing along the path)
    ends no lower than the free flow's."""
    spec = make(seed)
    L = 0.0333
    free = realize_flow(spec, max_travel=L, **NOSTOP, record=True)
    assert free.status == "travel_limit"
    limit = 0.3 * rotation_angle(spec.rotation, free.rotation)
    res = realize_flow(spec, max_travel=L, max_turn=limit, **NOSTOP, record=True)
    assert res.status == "turn_limit" and res.success and "max_turn" in res.extra["stop"]
    assert res.extra["turn"] == pytest.approx(limit, rel=1e-12)
    assert res.extra["turn"] <= limit + 1e-12
    assert rotation_angle(spec.rotation, res.rotation) <= limit + 1e-12  # Σ|δθ| bounds the end's angle
    assert np.all(np.diff(res.extra["trace_turn"]) > 0) and res.extra["trace_turn"][-1] == res.extra["turn"]
    assert res.min_fov_margin > spec.margin and res.extra["path_length"] < L
    assert res.psi_hat >= free.psi_hat
    k = len(res.extra["trace_position"]) - 1  # the accepted steps before the shortened one are the free flow's
    np.testing.assert_array_equal(res.extra["trace_position"][:k], free.extra["trace_position"][:k])
    np.testing.assert_array_equal(res.extra["trace_rotation"][:k], free.extra["trace_rotation"][:k])
    assert free.extra["trace_turn"][k] > limit
    _check_path(spec, res)
    # zero turn: nothing moves
    res0 = realize_flow(spec, max_turn=0.0)
    assert res0.status == "turn_limit" and res0.iterations == 0 and np.array_equal(res0.position, spec.position)


@pytest.mark.parametrize("native", [True, False] if compile_enabled() else [False])
def test_no_turn_limit_is_a_huge_one_bit_for_bit(native):
    """A limit the flow never reaches gives the flow without a limit exactly (the step's scale is the
    travel's own value unless the turn caps it), compiled or in the virtual machine."""
    spec = binding(0)
    a = realize_flow(spec, max_travel=0.0333, native=native, **NOSTOP, record=True)
    b = realize_flow(spec, max_travel=0.0333, max_turn=1e3, native=native, **NOSTOP, record=True)
    c = realize_flow(spec, max_travel=0.0333, max_turn=float("inf"), native=native, **NOSTOP)
    assert a.status == b.status == "travel_limit" and a.iterations == b.iterations == c.iterations
    for x in (b, c):
        np.testing.assert_array_equal(a.position, x.position)
        np.testing.assert_array_equal(a.rotation, x.rotation)
        assert a.extra["turn"] == x.extra["turn"] and a.extra["dt"] == x.extra["dt"]
    np.testing.assert_array_equal(a.extra["trace_rotation"], b.extra["trace_rotation"])
    assert FlowOptions(max_turn=float("inf")).max_turn is None


@pytest.mark.skipif(not compile_enabled(), reason="no C compiler: only the virtual machine path exists")
def test_turn_limit_native_and_virtual_machine_agree():
    spec = binding(2)
    limit = 0.004
    a = realize_flow(spec, max_travel=0.0333, max_turn=limit, native=True, **NOSTOP)
    b = realize_flow(spec, max_travel=0.0333, max_turn=limit, native=False, **NOSTOP)
    assert a.status == b.status == "turn_limit" and a.iterations == b.iterations
    assert np.abs(a.position - b.position).max() < 1e-10 and np.abs(a.rotation - b.rotation).max() < 1e-10
    assert max(a.extra["turn"], b.extra["turn"]) <= limit + 1e-12


def test_statuses_and_extra():
    spec = centroid_spec(5)
    res = realize_flow(spec, max_iter=50, **NOSTOP)
    assert res.status == "max_iter" and res.iterations == 50 and not res.success  # cut off: not a success
    assert res.min_fov_margin > spec.margin  # (the pose itself is feasible)
    assert res.extra["accepted"] + res.extra["rejected"] == 50
    for key in ("path_length", "grad_norm", "dt", "accepted", "rejected", "stop"):
        assert key in res.extra
    assert "trace_psi_hat" not in res.extra
    loose = realize_flow(spec, psi_tol=1e-7, **NOSTOP)
    assert loose.status == "converged" and loose.iterations < 20000
    assert "psi_tol" in loose.extra["stop"] or "barrier objective" in loose.extra["stop"]
    big = realize_flow(spec, grad_tol=1e3)
    assert big.status == "converged" and big.iterations == 0 and "gradient" in big.extra["stop"]
    assert np.array_equal(big.position, spec.position)
    d = res.to_dict()
    assert d["status"] == "max_iter" and len(d["rotation"]) == 3


def test_view_tol_stops_when_the_view_is_realized():
    spec = realizable(4)
    full = realize_flow(spec, max_travel=0.0333, **NOSTOP, record=True)
    tp = full.extra["trace_psi"]
    k = int(np.argmax(tp < 1e-6))  # first accepted step with ψ < 1e-6 on the same path
    assert 0 < k < len(tp) - 1
    res = realize_flow(spec, max_travel=0.0333, view_tol=1e-6, **NOSTOP)
    assert res.status == "converged" and "view" in res.extra["stop"] and res.success
    assert res.psi < 1e-6
    assert res.extra["accepted"] == k  # stopped right there, before the budget was used up
    assert np.allclose(res.position, full.extra["trace_position"][k], atol=1e-15, rtol=0)
    assert res.extra["path_length"] < full.extra["path_length"]
    # a view realized at the start: no step at all
    same = RealizationSpec(CAM, spec.position, spec.rotation, spec.targets, spec.objective,
                           spec.relative_targets()[0], rho=spec.rho)
    res0 = realize_flow(same, view_tol=1e-12)
    assert res0.status == "converged" and res0.iterations == 0


def _balance_numpy(spec, r, R):
    """The balance ratio |⟨∇ψ, ∇ψ̂⟩| / ⟨∇ψ, ∇ψ⟩ (metric K on r, 2 on w) and the pull ratio
    |∇_r ψ̂| / |∇_r ψ| from the numpy gradients."""
    g_r, g_R = barrier_gradient_analytic(spec, r, R)
    w = np.array([g_R[2, 1], g_R[0, 2], g_R[1, 0]])
    d = r - spec.objective
    g_psi, w_psi = 2 * (R @ spec.view + d), np.cross(spec.view, R.T @ d)
    K = spec.gain
    ratio = abs(K * g_psi @ g_r + 2 * w_psi @ w) / (K * g_psi @ g_psi + 2 * w_psi @ w_psi)
    return ratio, np.linalg.norm(g_r) / np.linalg.norm(g_psi)


def test_balance_rule_stops_when_the_view_has_settled():
    """Default stop on a realizable instance: once the barrier holds ψ at its floor (the flow
    changes ψ at < 5 % of the rate ψ alone would, ψ̂'s translational gradient at most half of ψ's,
    ψ̂ settled) for 20 accepted steps, it stops. On the same path as the drifting flow (no early
    stop) the 20 accepted poses before the stop all pass the two gradient tests, recomputed in numpy
    from the recorded poses, and the start does not; ψ is below 0.1 % of its start and within 50 % of
    the lowest ψ the drifting flow reaches in 2000 steps (metres further on), with far less travel."""
    BALANCE_TOL = FlowOptions().balance_tol

    spec = realizable(4)
    full = realize_flow(spec, max_iter=2000, **NOSTOP, record=True)
    res = realize_flow(spec)
    assert res.status == "converged" and "balanced" in res.extra["stop"] and res.success
    k = res.extra["accepted"]
    assert np.allclose(res.position, full.extra["trace_position"][k], atol=1e-15, rtol=0)
    held = [ratio < BALANCE_TOL and pull <= BALANCE_PULL
            for ratio, pull in (_balance_numpy(spec, r, R)
                                for r, R in zip(full.extra["trace_position"], full.extra["trace_rotation"], strict=True))]
    assert all(held[k - BALANCE_STEPS + 1 : k + 1]) and not held[0]
    tp = full.extra["trace_psi"]
    assert res.psi <= 1e-3 * tp[0] and res.psi <= 1.5 * tp.min()
    assert res.extra["path_length"] < 0.1 * full.extra["path_length"]
    with pytest.raises(InputError, match="balance_tol"):
        realize_flow(spec, balance_tol=-1.0)


def test_balance_rule_waits_out_a_binding_transient():
    """A field-of-view-binding instance where the barrier holds ψ at ~2 m² for a while before the
    flow finds its way to ψ ~ 1e-5 m² (found by a review: the bare ratio test stopped there): the
    default stop must not end the flow at the transient."""
    seed = 298
    rng = np.random.default_rng(1000 + seed)
    r0, R0, X, P = scene(seed, n=5, spread=0.95)
    view = P[0] * np.array([rng.uniform(-2, 2), rng.uniform(-2, 2), rng.uniform(0.3, 1.0)])
    view[2] = max(view[2], 0.3)
    spec = RealizationSpec(CAM, r0, R0, X, X[0], view, rho=1e-2)
    free = realize_flow(spec, **NOSTOP)
    res = realize_flow(spec)
    assert res.success and free.psi < 1e-4
    assert res.psi < 1e-3  # not the transient's ~2 m²


def test_stall_rule_stops_a_creeping_flow():
    """With the balance stop off, the stall rule (50 accepted steps in which neither ψ fell by
    0.1 % nor ψ̂ at a rate above 1e-5 per unit of flow time) ends the drift along ψ's minimizers:
    ψ has settled at its floor by then."""
    spec = realizable(4)
    res = realize_flow(spec, balance_tol=0.0, record=True)
    assert res.status == "converged" and "stalled" in res.extra["stop"] and res.success
    tp = res.extra["trace_psi"]
    assert tp[-1] <= 1e-3 * tp[0] and np.all(tp[-50:] >= tp[-51] * (1 - 1e-3))
    with pytest.raises(InputError, match="stall_steps"):
        realize_flow(spec, stall_steps=-1)


def test_default_stops_wait_for_the_barrier_on_binding_instances():
    """On a field-of-view-binding instance (the view cannot be realized: ψ's floor is metres²) the
    default stop comes once ψ and ψ̂ have settled near what the flow reaches without early stops,
    with fewer steps."""
    spec = binding(2)
    free = realize_flow(spec, **NOSTOP, record=True)
    assert free.status == "converged" and free.psi > 0.1
    th = free.extra["trace_psi_hat"]
    res = realize_flow(spec)
    assert "balanced" in res.extra["stop"] and res.iterations < free.iterations / 2
    assert free.psi_hat - 1e-15 <= res.psi_hat <= (1 + 3e-3) * free.psi_hat
    assert res.psi <= 1.01 * free.psi
    assert th[0] - res.psi_hat >= 0.999 * (th[0] - free.psi_hat)


@pytest.mark.parametrize("seed", [4, 5])
def test_travel_limited_flow_lands_where_radau_puts_the_continuous_flow(seed):
    """The linearly implicit integration with error control follows the flow (20) itself: the pose
    where the camera's path reaches the travel limit agrees with scipy's Radau (rtol 1e-10) on the
    same ODE (analytic gradients, R integrated as 9 entries, path length as a 13th state with a
    terminal event), and the gap shrinks with step_tol (first order: ~sqrt(step_tol))."""
    from scipy.integrate import solve_ivp

    spec = realizable(seed)
    L, K = 0.0333, spec.gain

    def rhs(t, y):
        R = y[3:12].reshape(3, 3)
        g_r, g_R = barrier_gradient_analytic(spec, y[:3], R)
        return np.concatenate([-K * g_r, (-R @ g_R).ravel(), [K * np.linalg.norm(g_r)]])

    def reach(t, y):
        return y[12] - L

    reach.terminal = True
    y0 = np.concatenate([spec.position, spec.rotation.ravel(), [0.0]])
    sol = solve_ivp(rhs, (0, 1e6), y0, method="Radau", rtol=1e-10, atol=1e-12, events=reach)
    assert sol.status == 1
    r_ref, R_ref = sol.y_events[0][0][:3], sol.y_events[0][0][3:12].reshape(3, 3)
    gaps = []
    for tol in (1e-4, 1e-6):
        res = realize_flow(spec, max_travel=L, step_tol=tol, **NOSTOP)
        assert res.status == "travel_limit"
        angle = np.arccos(np.clip((np.trace(res.rotation.T @ R_ref) - 1) / 2, -1, 1))
        gaps.append((np.linalg.norm(res.position - r_ref), angle))
    assert gaps[0][0] < 3e-4 and gaps[0][1] < 3e-3
    assert gaps[1][0] < 3e-5 and gaps[1][1] < 3e-4
    assert gaps[1][0] < 0.3 * gaps[0][0]


def test_step_tol_trades_steps_for_accuracy():
    spec = realizable(4)
    coarse = realize_flow(spec, max_travel=0.0333, step_tol=1e-3, **NOSTOP)
    fine = realize_flow(spec, max_travel=0.0333, step_tol=1e-6, **NOSTOP)
    assert coarse.iterations < fine.iterations / 5
    off = realize_flow(spec, max_travel=0.0333, step_tol=0.0, **NOSTOP)  # only ψ̂ and the field of view
    assert off.success and off.iterations <= coarse.iterations
    with pytest.raises(InputError, match="step_tol"):
        realize_flow(spec, step_tol=-1e-4)


def test_warm_dt_and_chunk_size_do_not_change_the_path():
    spec = realizable(6)
    a = realize_flow(spec, max_iter=700, **NOSTOP)
    b = realize_flow(spec, max_iter=700, **NOSTOP, chunk=8)
    assert a.iterations == b.iterations == 700
    assert np.allclose(a.position, b.position, atol=1e-14, rtol=0)
    c = realize_flow(spec, max_iter=700, dt0=a.extra["dt"])
    assert c.success and c.psi_hat <= evaluate(spec, spec.position, spec.rotation)[1]


@pytest.mark.skipif(not compile_enabled(), reason="no C compiler: only the virtual machine path exists")
def test_native_and_virtual_machine_agree():
    spec = binding(2)
    a = realize_flow(spec, max_iter=1000, native=True)
    b = realize_flow(spec, max_iter=1000, native=False)
    assert flow_runner(CAM, 5, 32, True).native and not flow_runner(CAM, 5, 32, False).native
    assert a.iterations == b.iterations
    assert np.abs(a.position - b.position).max() < 1e-10
    assert np.abs(a.rotation - b.rotation).max() < 1e-10


def test_many_targets_use_the_mapped_kernel():
    n = 60
    spec = centroid_spec(21, n=n)
    res = realize_flow(spec, max_iter=300, **NOSTOP, record=True)
    assert res.status == "max_iter" and not res.success and res.iterations == 300
    _check_path(spec, res)


def test_infeasible_start_raises_naming_the_target():
    r0, R0, X, P = scene(9)
    X = X.copy()
    X[2] = r0 - 1.0 * R0[:, 2]  # one metre behind the camera
    spec = RealizationSpec(CAM, r0, R0, X, X[0], P[0] * 0.98)
    with pytest.raises(InputError, match="target 2"):
        realize_flow(spec)
    # a target inside the view but closer to its edge than the safety margin is refused too
    X2 = r0 + np.array([[0.0, 0.0, 2.0], [0.68, 0.0, 1.0]]) @ R0.T
    spec2 = RealizationSpec(CAM, r0, R0, X2, X2[0], np.array([0, 0, 1.9]), margin=0.05)
    with pytest.raises(InputError, match="target 1"):
        realize_flow(spec2)


@pytest.mark.parametrize("bad", [{"max_travel": -1.0}, {"max_travel": float("nan")}, {"max_turn": -0.1},
                                 {"max_turn": float("nan")}, {"max_turn": "x"}, {"max_iter": -3},
                                 {"max_iter": float("inf")}, {"dt0": 0.0}, {"grad_tol": -1.0}, {"chunk": 0},
                                 {"view_tol": -1.0}])
def test_bad_options(bad):
    with pytest.raises(InputError):
        realize_flow(realizable(0), **bad)
