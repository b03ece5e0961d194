"""The realization NLP (13)-(15) solved by Ipopt, checked against an independent SLSQP solution."""

import numpy as np
import pytest

from mnbv_opt import InputError, paper_camera
from mnbv_opt.bench.peers import NumpyNLP, slsqp_check
from mnbv_opt.geometry import exp_so3, rotation_angle
from mnbv_opt.realize.nlp import build_nlp, realize_nlp
from mnbv_opt.realize.spec import RealizationSpec, clip_motion, evaluate

from conftest import random_rotation

CAM = paper_camera()
START = np.array([0.0, -2.0, 1.0])
# five targets 1.8-2.9 m in front of the camera, spread wide horizontally (outer ones ~0.3-0.5 m inside the view)
TARGETS = np.array([[-1.1, 0.3, 1.0], [1.0, 0.0, 1.2], [0.1, 0.6, 0.7], [0.2, -0.2, 1.3], [-0.3, 0.9, 1.1]])


def look_at(pos, target, up=(0.0, 0.0, 1.0)):
    z = np.asarray(target, float) - pos
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def make_spec(frac=1.0, lateral=(0.0, 0.0), toward=0.0, margin=0.0, targets=TARGETS, objective=None, dv=(0, 0, 0)):
    """Camera at START looking at the centroid; p_o = the objective's current relative position scaled by
    ``frac``, moved ``toward`` metres toward the camera and shifted laterally (camera x, y)."""
    R0 = look_at(START, targets.mean(axis=0))
    obj = targets.mean(axis=0) if objective is None else objective
    p = R0.T @ (obj - START)
    view = p * frac - toward * p / np.linalg.norm(p) + np.array([*lateral, 0.0]) + np.asarray(dv, float)
    return RealizationSpec(CAM, START, R0, targets, obj, view, margin=margin)


def binding_spec(**kw):
    # the centroid wanted at 30 % of its current range: the outer targets would leave the view
    return make_spec(frac=0.3, **kw)


def assert_rotation(R, tol=1e-9):
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=tol)
    assert abs(np.linalg.det(R) - 1) < tol


def slacks(spec, res):
    return CAM.fov_slacks(spec.relative_targets(res.position, res.rotation))


# ------------------------------------------------------------------------------------ realizable
@pytest.mark.parametrize(
    "spec",
    [
        make_spec(toward=0.03),
        make_spec(toward=0.03, lateral=(0.01, -0.005)),
        make_spec(toward=0.02, objective=TARGETS[1]),
        make_spec(toward=0.03, targets=TARGETS[:1]),
    ],
    ids=["centroid", "centroid-lateral", "one-target", "single-target-set"],
)
def test_realizable_view_reaches_psi_zero(spec):
    res = realize_nlp(spec)
    assert res.method == "nlp"
    assert res.success, res.message
    assert res.status == "Solve_Succeeded"
    assert res.psi < 1e-10
    np.testing.assert_allclose(res.rotation @ spec.view + res.position, spec.objective, atol=1e-5)
    assert_rotation(res.rotation)
    assert np.all(CAM.in_view(spec.relative_targets(res.position, res.rotation)))
    assert res.min_fov_margin > 0
    # the reported numbers are those of the reference evaluation at the returned pose (the NLP
    # computes them in one compiled call of the same formulas: equal to rounding)
    psi, psi_hat, margin = evaluate(spec, res.position, res.rotation)
    assert res.psi == pytest.approx(psi, rel=1e-9, abs=1e-22)
    assert res.psi_hat == pytest.approx(psi_hat, rel=1e-13)
    assert res.min_fov_margin == pytest.approx(margin, rel=1e-13, abs=1e-15)
    assert np.isfinite(res.psi_hat) and res.psi_hat > res.psi
    assert res.iterations == res.extra["ipopt_iterations"] > 0
    assert res.seconds > 0
    # least motion: no more motion than the pure translation r = x̂_o - R0 p_o, which also gives ψ = 0
    r_t = spec.objective - spec.rotation @ spec.view
    assert evaluate(spec, r_t, spec.rotation)[2] > 0  # that pose is feasible here
    assert res.extra["motion"] <= float(np.sum((r_t - spec.position) ** 2)) + 1e-9


# --------------------------------------------------------------------------------- FOV binding
def test_fov_binding_stays_feasible_and_matches_slsqp():
    spec = binding_spec()
    # the view really binds: the least-motion ψ = 0 pose (pure translation) loses a target
    r_t = spec.objective - spec.rotation @ spec.view
    assert evaluate(spec, r_t, spec.rotation)[2] < 0

    res = realize_nlp(spec)
    assert res.success, res.message
    assert res.min_fov_margin >= -1e-9
    assert np.all(slacks(spec, res) >= -1e-9)
    assert res.psi > 1e-3
    assert res.extra["active_constraints"] >= 1
    assert_rotation(res.rotation)

    ref = slsqp_check(spec, starts=8)
    assert ref.method == "slsqp"
    assert ref.success, ref.message
    assert sum(u["valid"] and u["success"] for u in ref.extra["runs"]) >= 4
    assert abs(res.psi - ref.psi) <= 1e-4 * ref.psi
    assert res.psi <= ref.psi * (1 + 1e-6) + 1e-12
    # the two methods end at the same pose
    np.testing.assert_allclose(res.position, ref.position, atol=1e-4)
    np.testing.assert_allclose(res.rotation, ref.rotation, atol=1e-4)


def test_safety_margin_is_honoured():
    m = 0.02
    spec = make_spec(frac=0.4, lateral=(0.15, -0.05), margin=m)
    res = realize_nlp(spec)
    assert res.success, res.message
    s = slacks(spec, res)
    assert np.all(s >= m - 1e-9)
    assert s.min() <= m + 1e-5  # the margin, not the set (14) itself, is what binds
    assert res.extra["active_constraints"] >= 1
    assert res.psi > 1e-4
    # the margin-shrunk barrier value is finite (every slack > 0)
    assert np.isfinite(res.psi_hat)

    ref = slsqp_check(spec, starts=8)
    assert ref.success, ref.message
    assert ref.min_fov_margin >= m - 1e-9
    assert abs(res.psi - ref.psi) <= 1e-4 * ref.psi
    assert res.psi <= ref.psi * (1 + 1e-6) + 1e-12


# ----------------------------------------------------------------------------------- warm starts
@pytest.mark.parametrize(
    "base", [binding_spec, lambda **kw: make_spec(toward=0.03, **kw)], ids=["binding", "realizable"]
)
def test_warm_start_reproduces_solution_in_fewer_iterations(base):
    first = realize_nlp(base())
    assert first.success and first.extra["warm_started"] is False
    nxt = base(dv=(0.002, -0.001, 0.003))  # the next, slightly different instance
    cold = realize_nlp(nxt)
    warm = realize_nlp(nxt, warm=first.extra["warm"])
    assert cold.success and warm.success, (cold.message, warm.message)
    assert warm.extra["warm_started"] is True
    assert warm.iterations < cold.iterations
    assert abs(warm.psi - cold.psi) <= 1e-9 + 1e-7 * cold.psi
    np.testing.assert_allclose(warm.position, cold.position, atol=1e-6)
    np.testing.assert_allclose(warm.rotation, cold.rotation, atol=1e-6)
    # warming with a solution of the same instance converges at once
    again = realize_nlp(nxt, warm=warm.extra["warm"])
    assert again.success and again.iterations <= 2
    np.testing.assert_allclose(again.position, warm.position, atol=1e-8)


def test_warm_of_another_size_is_ignored():
    five = realize_nlp(make_spec(toward=0.03))
    four = realize_nlp(make_spec(toward=0.03, targets=TARGETS[:4]), warm=five.extra["warm"])
    assert four.success and four.extra["warm_started"] is False


# ---------------------------------------------------------------------------- failures reported
def test_iteration_cap_is_reported_not_raised():
    res = realize_nlp(binding_spec(), ipopt_options={"max_iter": 1})
    assert res.success is False
    assert res.status == "Maximum_Iterations_Exceeded"
    assert "Maximum_Iterations_Exceeded" in res.message
    assert res.iterations == 1
    assert res.position.shape == (3,) and res.rotation.shape == (3, 3)
    d = res.to_dict()
    assert d["status"] == "Maximum_Iterations_Exceeded"


def test_ipopt_success_with_an_invalid_pose_is_not_success():
    # a loose tolerance lets Ipopt declare success while RᵀR = I holds only to ~1e-2
    loose = {"constr_viol_tol": 1e-1, "compl_inf_tol": 1e-1, "dual_inf_tol": 1e-1, "mu_strategy": "monotone"}
    res = realize_nlp(binding_spec(), tol=1e-1, ipopt_options={"mu_init": 1e-1, **loose})
    assert res.status == "Solve_Succeeded"
    assert res.success is False
    assert res.extra["orthogonality_error"] > 1e-8
    assert "fails the check" in res.message and "orthogonal" in res.message


def test_infeasible_start_raises_input_error():
    R0 = look_at(START, TARGETS.mean(axis=0))
    behind = np.vstack([TARGETS, START - 0.5 * R0[:, 2]])
    spec = RealizationSpec(CAM, START, R0, behind, TARGETS.mean(axis=0), R0.T @ (TARGETS.mean(axis=0) - START))
    with pytest.raises(InputError, match="outside the field of view"):
        realize_nlp(spec)
    with pytest.raises(InputError, match="safety margin"):
        realize_nlp(make_spec(margin=0.5))  # the outer targets are only ~0.33 m inside the view


# ---------------------------------------------------------------------------------- reuse, check
def test_nlp_is_built_once_and_parameters_are_not_baked_in():
    a, b = make_spec(toward=0.03), binding_spec()
    prob = build_nlp(CAM, 5)
    assert build_nlp(CAM, 5) is prob
    ra = realize_nlp(a)
    n_solvers = len(prob.solvers)
    rb = realize_nlp(b)
    ra2 = realize_nlp(a)
    assert len(prob.solvers) == n_solvers  # no new solver for a new instance
    assert rb.psi > 1e-3 > ra.psi
    np.testing.assert_array_equal(ra.position, ra2.position)
    assert ra.psi == ra2.psi


def test_slsqp_jacobians_match_finite_differences():
    rng = np.random.default_rng(3)
    spec = binding_spec(margin=0.01)
    prob = NumpyNLP(spec, 1e-3)
    R = spec.rotation @ exp_so3(rng.normal(scale=0.2, size=3)) * 1.01  # not orthogonal on purpose
    z = np.concatenate([spec.position + rng.normal(scale=0.1, size=3), R.reshape(-1, order="F")])
    h = 1e-6
    for fun, jac in [(prob.f, prob.df), (prob.ceq, prob.dceq), (prob.cin, prob.dcin)]:
        J = np.atleast_2d(jac(z))
        fd = np.column_stack(
            [(np.atleast_1d(fun(z + h * e)) - np.atleast_1d(fun(z - h * e))) / (2 * h) for e in np.eye(12)]
        )
        np.testing.assert_allclose(J, fd, atol=1e-7)
    # and the numpy constraints are the signed set (14) shifted by the margin
    r, Rm = prob.split(z)
    s = CAM.fov_slacks(spec.relative_targets(r, Rm))
    g = prob.cin(z)[1:].reshape(-1, 5)
    np.testing.assert_allclose(np.minimum(g[:, 0], g[:, 1]), s[:, 0] - 0.01, atol=1e-12)
    np.testing.assert_allclose(np.minimum(g[:, 2], g[:, 3]), s[:, 1] - 0.01, atol=1e-12)
    np.testing.assert_allclose(g[:, 4], s[:, 2] - 0.01, atol=1e-12)


def test_guard_against_a_local_answer_worse_than_the_start():
    """Random binding instance #22 of seed 0 (as in notebook 02): Ipopt with mu_strategy=adaptive
    and the quality-function oracle returns, with Solve_Succeeded, a pose metres away whose ψ is 4x
    the start's; the guard re-solves with mu_strategy=monotone and returns a valid pose with ψ below
    the start's. The default (LOQO's oracle) finds that pose directly."""
    from mnbv_opt.io.instances import random_problem
    from mnbv_opt.twostage import solve

    rng = np.random.default_rng(0)
    for i in range(100):
        random_problem(rng, kind="easy", name=f"easy-{i:03d}")
    for i in range(23):
        p = random_problem(rng, kind="binding", name=f"binding-{i:03d}")
    res = solve(p, "nlp")
    spec = res.spec
    psi_start = evaluate(spec, spec.position, spec.rotation)[0]
    qf = realize_nlp(spec, ipopt_options={"mu_oracle": "quality-function"})
    assert qf.extra["retried"] and qf.success
    assert qf.psi < psi_start
    assert qf.min_fov_margin >= -1e-9
    nlp = res.results["nlp"]
    assert not nlp.extra["retried"] and nlp.success
    assert nlp.psi == pytest.approx(qf.psi, rel=1e-6)


def test_travel_limit_inside_the_nlp():
    """With max_travel the camera position moves at most that far (a constraint of the NLP, not a
    clip afterwards), the pose stays feasible, and ψ is no lower than without the limit."""
    from mnbv_opt.io.problem import Problem, bundled_problems
    from mnbv_opt.twostage import solve

    path = next(p for p in bundled_problems() if p.name == "fov_binding.toml")
    spec = solve(Problem.from_toml(path), "nlp").spec
    free = realize_nlp(spec)
    moved_free = np.linalg.norm(free.position - spec.position)
    L = 0.1 * moved_free
    lim = realize_nlp(spec, max_travel=L)
    assert lim.success and lim.min_fov_margin >= -1e-9
    assert np.linalg.norm(lim.position - spec.position) <= L + 1e-9
    assert lim.psi >= free.psi - 1e-12
    assert lim.psi < evaluate(spec, spec.position, spec.rotation)[0]
    with pytest.raises(InputError, match="max_travel"):
        realize_nlp(spec, max_travel=-1.0)


def _fov_binding_spec():
    from mnbv_opt.io.problem import Problem, bundled_problems
    from mnbv_opt.twostage import solve

    path = next(p for p in bundled_problems() if p.name == "fov_binding.toml")
    return solve(Problem.from_toml(path), "nlp").spec


@pytest.mark.parametrize("make", [_fov_binding_spec, binding_spec], ids=["fov_binding", "binding"])
def test_turn_limit_inside_the_nlp(make):
    """With max_turn the rotation turns at most that far (the constraint tr(R0ᵀ R) >= 1 + 2 cos θ_max,
    to Ipopt's tolerance; exactly after clip_motion), every target stays in view, and ψ is no lower
    than without the limit; the free answer turns by more, so the constraint is active."""
    spec = make()
    free = realize_nlp(spec)
    turned = rotation_angle(spec.rotation, free.rotation)
    limit = 0.4 * turned
    res = realize_nlp(spec, max_turn=limit)
    assert res.success, res.message
    angle = rotation_angle(spec.rotation, res.rotation)
    assert res.extra["turn"] == pytest.approx(angle, rel=1e-9) and free.extra["turn"] == pytest.approx(turned, rel=1e-9)
    assert np.sum(spec.rotation * res.rotation) >= 1 + 2 * np.cos(limit) - 1e-9  # the row, to the tolerance
    assert limit * (1 - 1e-4) <= angle <= limit * (1 + 1e-6)  # active, and held to the solver's tolerance
    lam = res.extra["warm"]["lam_g"]
    assert lam.size == build_nlp(CAM, spec.n).ng and lam[-1] != 0.0  # the turn row's multiplier
    assert res.min_fov_margin >= spec.margin - 1e-9
    assert res.psi >= free.psi - 1e-12
    # the clip makes the limit exact, with every target still in view
    need = min(spec.margin, res.min_fov_margin)
    r, R, t = clip_motion(spec, res.position, res.rotation, np.inf, required=need, max_turn=limit)
    assert t == 1.0 and np.array_equal(r, res.position)
    assert rotation_angle(spec.rotation, R) <= limit + 1e-12
    assert CAM.fov_slacks(spec.relative_targets(r, R)).min() >= need
    assert np.abs(R - res.rotation).max() < 1e-6
    assert_rotation(R, 1e-12)
    with pytest.raises(InputError, match="max_turn"):
        realize_nlp(spec, max_turn=-0.1)


def test_no_turn_limit_is_the_nlp_without_the_row_bit_for_bit():
    """Without a rotation limit (None, inf, or any limit of at least π, which every rotation meets)
    the solve is the NLP without the turn row, bit for bit; a limit just below π keeps the row
    (inactive) and lands on the same answer to the solver's tolerance."""
    spec = _fov_binding_spec()
    a = realize_nlp(spec)
    assert a.extra["warm"]["lam_g"][-1] == 0.0  # the row's multiplier, in the full layout
    for lim in (1e3, np.inf, np.pi):
        b = realize_nlp(spec, max_turn=lim)
        np.testing.assert_array_equal(a.position, b.position)
        np.testing.assert_array_equal(a.rotation, b.rotation)
        np.testing.assert_array_equal(a.extra["warm"]["lam_g"], b.extra["warm"]["lam_g"])
        assert a.iterations == b.iterations
    c = realize_nlp(spec, max_turn=3.0)
    assert c.success and c.extra["warm"]["lam_g"][-1] != 0.0
    np.testing.assert_allclose(c.position, a.position, rtol=0, atol=1e-7)
    np.testing.assert_allclose(c.rotation, a.rotation, rtol=0, atol=1e-7)


def test_warm_starts_pass_between_solves_with_and_without_a_turn_limit():
    spec = _fov_binding_spec()
    free = realize_nlp(spec)
    limit = 0.4 * free.extra["turn"]
    cold = realize_nlp(spec, max_turn=limit)
    warm = realize_nlp(spec, max_turn=limit, warm=free.extra["warm"])
    assert warm.success and warm.extra["warm_started"]
    np.testing.assert_allclose(warm.rotation, cold.rotation, rtol=0, atol=1e-7)
    back = realize_nlp(spec, warm=warm.extra["warm"])  # the turn multiplier dropped
    assert back.success and back.extra["warm_started"]
    np.testing.assert_allclose(back.position, free.position, rtol=0, atol=1e-7)


def test_compiled_pose_report_matches_numpy(rng):
    """The one-call report of a pose (ψ, ψ̂, per-target slack, orthogonality error, det) against
    evaluate() and check_pose(), also for a perturbed, non-orthogonal R."""
    r0 = np.array([0.0, -4.0, 0.5])
    R0 = random_rotation(rng)
    P = np.column_stack([rng.uniform(-0.3, 0.3, 4), rng.uniform(-0.3, 0.3, 4), rng.uniform(1.5, 3.0, 4)])
    spec = RealizationSpec(CAM, r0, R0, P @ R0.T + r0, P[0] @ R0.T + r0, P[0] * 0.97)
    prob = build_nlp(spec.camera, spec.n)
    for R in (spec.rotation, spec.rotation + 1e-3 * rng.normal(size=(3, 3))):
        r = spec.position + 1e-2 * rng.normal(size=3)
        psi, psi_hat, slack, ortho, det = prob.report(spec, r, R)
        want = evaluate(spec, r, R)
        assert psi == pytest.approx(want[0], rel=1e-12) and psi_hat == pytest.approx(want[1], rel=1e-12)
        np.testing.assert_allclose(slack, CAM.fov_slacks(spec.relative_targets(r, R)).min(axis=1), rtol=0, atol=1e-14)
        assert ortho == pytest.approx(np.abs(R.T @ R - np.eye(3)).max(), rel=1e-9, abs=1e-16)
        assert det == pytest.approx(np.linalg.det(R), rel=1e-13)


def test_guard_needs_a_feasible_start():
    """From a start that violates the safety margin (the hybrid loop's "restore the margin first",
    through a spec that lets such a start in) the answer's ψ must exceed the start's ψ = 0: the
    guard does not re-solve, and the margin is restored."""
    r0 = np.array([0.0, -3.0, 0.0])
    R0 = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])  # looking along +y
    P = np.array([[0.55, 0.0, 2.0], [0.0, 0.0, 2.0], [-0.3, 0.2, 2.5]])  # the objective near the edge
    X = P @ R0.T + r0
    base = RealizationSpec(CAM, r0, R0, X, X[0], P[0])  # the view: hold the objective (ψ = 0)
    slack = CAM.fov_slacks(P).min(axis=1)
    # above the objective's slack: the start violates it, and holding the objective there cannot
    # restore it, so ψ must grow
    margin = 0.5 * (slack[0] + slack.max())
    spec = RealizationSpec(CAM, r0, R0, X, X[0], P[0], rho=base.rho, gain=base.gain, margin=margin, restoring=True)
    res = realize_nlp(spec)
    assert res.success and not res.extra["retried"]
    assert res.psi > 0 and res.min_fov_margin >= margin - 1e-9
