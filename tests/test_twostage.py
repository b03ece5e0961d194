"""solve(): the relative next best view and its realization by both methods on the bundled problems."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import minimize

from mnbv_opt.errors import InputError, SolverError
from mnbv_opt.geometry import exp_so3
from mnbv_opt.io.instances import random_problem
from mnbv_opt.io.problem import PROBLEMS_DIR, Problem
from mnbv_opt.model.objectives import objective_prior
from mnbv_opt.model.relative import next_best_view
from mnbv_opt.realize.spec import evaluate
from mnbv_opt.twostage import SolveResult, solve

REALIZABLE = ["olympic_instance", "single_target", "asymmetric_outlier", "many_targets"]

_CACHE: dict[str, SolveResult] = {}


def solved(name: str) -> SolveResult:
    """Each bundled problem solved once per test session (both methods)."""
    if name not in _CACHE:
        _CACHE[name] = solve(Problem.from_toml(PROBLEMS_DIR / f"{name}.toml"), method="both")
    return _CACHE[name]


def _check_pose(res, spec):
    R = res.rotation
    assert np.max(np.abs(R.T @ R - np.eye(3))) < 1e-8
    assert np.linalg.det(R) > 0
    psi, _, margin = evaluate(spec, res.position, R)
    assert psi == pytest.approx(res.psi, rel=1e-6, abs=1e-15)
    assert margin == pytest.approx(res.min_fov_margin, rel=1e-6, abs=1e-12)


def test_solve_stages_match_the_core_api():
    p = Problem.from_toml(PROBLEMS_DIR / "olympic_instance.toml")
    res = solved("olympic_instance")
    prior = objective_prior(p.objective, p.targets, p.covariances)
    start = p.rotation.T @ (prior.position - p.position)
    nbv = next_best_view(p.camera, prior.covariance, start, p.rotation, p.max_travel, p.criterion)
    assert np.allclose(res.nbv.start, start) and np.allclose(res.nbv.position, nbv.position)
    assert res.objective_target == prior.target == 3
    assert res.objective == "supremum" and res.criterion == "trace" and res.problem == "olympic_instance"
    spec = res.spec
    assert np.array_equal(spec.targets, p.targets) and np.allclose(spec.objective, prior.position)
    assert np.allclose(spec.view, nbv.position) and (spec.rho, spec.gain, spec.margin) == (p.rho, p.gain, p.margin)
    assert set(res.results) == {"flow", "nlp"}
    assert res.results["flow"].method == "flow" and res.results["nlp"].method == "nlp"


@pytest.mark.parametrize("name", REALIZABLE)
def test_realizable_problems_reach_psi_zero_with_every_target_in_view(name):
    res = solved(name)
    spec = res.spec
    psi_start = float(np.sum((res.nbv.position - res.nbv.start) ** 2))  # ψ at the start pose
    assert psi_start > 0
    assert res.success, [r.message for r in res.failures()]
    nlp, bar = res.results["nlp"], res.results["flow"]
    # the NLP realizes the view exactly; the barrier stops at its interior floor,
    # |e| ≈ (ρ/2n)|Σ ∇ barrier|, mm-level here, far below the step being realized
    assert nlp.psi < 1e-12
    assert bar.psi < 0.05 * psi_start
    for r in (nlp, bar):
        assert r.min_fov_margin > 0
        assert np.all(spec.camera.in_view(spec.relative_targets(r.position, r.rotation)))
        _check_pose(r, spec)


def test_fov_binding_stays_feasible_and_nlp_is_no_worse():
    res = solved("fov_binding")
    bar, nlp = res.results["flow"], res.results["nlp"]
    assert bar.success and nlp.success
    assert bar.min_fov_margin > 0
    assert nlp.min_fov_margin >= -1e-9
    assert nlp.psi <= bar.psi + 1e-12
    # it really binds: ψ stays well above zero for both methods
    assert nlp.psi > 1e-4 and bar.psi > 1e-4
    _check_pose(bar, res.spec)
    _check_pose(nlp, res.spec)


def test_fov_binding_really_binds():
    """Independent of both methods: over every rotation with ψ = 0 (r = x̂_o − R p_o) the best
    smallest signed field-of-view slack is negative."""
    res = solved("fov_binding")
    spec = res.spec

    def neg_margin(w):
        R = spec.rotation @ exp_so3(w)
        r = spec.objective - R @ spec.view
        return -spec.camera.fov_slacks(spec.relative_targets(r, R)).min()

    rng = np.random.default_rng(0)
    best = -np.inf
    for k in range(6):
        w0 = np.zeros(3) if k == 0 else rng.normal(scale=0.2, size=3)
        out = minimize(neg_margin, w0, method="Nelder-Mead", options={"xatol": 1e-9, "fatol": 1e-12, "maxiter": 3000})
        best = max(best, -out.fun)
    assert best < -0.01


def test_fov_binding_nlp_agrees_with_slsqp():
    from mnbv_opt.bench.peers import slsqp_check

    res = solved("fov_binding")
    ref = slsqp_check(res.spec, starts=4)
    nlp = res.results["nlp"]
    assert ref.min_fov_margin >= -1e-8
    assert nlp.psi <= ref.psi * (1 + 1e-5) + 1e-12
    assert nlp.psi == pytest.approx(ref.psi, rel=1e-3)


def test_random_binding_instance_nlp_no_worse_than_barrier():
    p = random_problem(np.random.default_rng(11), 5, "binding")
    res = solve(p)
    bar, nlp = res.results["flow"], res.results["nlp"]
    assert bar.success and nlp.success
    assert bar.min_fov_margin > 0 and nlp.min_fov_margin >= -1e-9
    assert nlp.psi <= bar.psi + 1e-12


def test_single_method_and_json_record():
    p = Problem.from_toml(PROBLEMS_DIR / "single_target.toml")
    res = solve(p, method="nlp")
    assert set(res.results) == {"nlp"}
    d = res.to_dict()
    assert list(d) == ["problem", "objective", "criterion", "objective_target", "relative", "nlp"]
    assert d["objective_target"] == 0 and d["criterion"] == "det"
    with pytest.raises(InputError, match="unknown realization"):
        solve(p, method="gradient")
    with pytest.raises(InputError, match="expects a Problem"):
        solve("problems/single_target.toml")


def test_centroid_objective_has_no_target():
    p = Problem.from_toml(PROBLEMS_DIR / "asymmetric_outlier.toml")
    import dataclasses

    q = dataclasses.replace(p, objective="centroid")
    res = solve(q, method="nlp")
    assert res.objective_target is None and res.to_dict()["objective_target"] is None
    assert np.allclose(res.objective_position, p.targets.mean(axis=0))
    assert res.results["nlp"].success and res.results["nlp"].psi < 1e-12


def test_solver_error_becomes_a_failed_result(monkeypatch):
    import mnbv_opt.twostage as solve_mod

    def boom(spec, options=None, **kw):
        raise SolverError("flow blew up\nsecond line")

    monkeypatch.setattr(solve_mod, "realize_flow", boom)
    res = solve(Problem.from_toml(PROBLEMS_DIR / "single_target.toml"), method="both")
    bar = res.results["flow"]
    assert not bar.success and bar.status == "error" and bar.message == "flow blew up"
    assert not res.success and res.failures() == [bar]
    assert res.results["nlp"].success
    assert res.to_dict()["flow"]["status"] == "error"


def test_options_are_passed_to_the_methods(monkeypatch):
    import mnbv_opt.twostage as solve_mod
    from mnbv_opt.realize.options import FlowOptions, NLPOptions

    seen = {}
    real_flow, real_nlp = solve_mod.realize_flow, solve_mod.realize_nlp

    def flow(spec, options=None, **kw):
        seen["flow"] = options
        return real_flow(spec, options, **kw)

    def nlp(spec, options=None, **kw):
        seen["nlp"] = options
        return real_nlp(spec, options, **kw)

    monkeypatch.setattr(solve_mod, "realize_flow", flow)
    monkeypatch.setattr(solve_mod, "realize_nlp", nlp)
    import dataclasses

    p = dataclasses.replace(Problem.from_toml(PROBLEMS_DIR / "single_target.toml"),
                            flow=FlowOptions(max_iter=50), nlp=NLPOptions(ipopt={"max_iter": 2}))
    res = solve(p)
    assert seen == {"flow": FlowOptions(max_iter=50), "nlp": NLPOptions(ipopt={"max_iter": 2})}
    assert res.results["flow"].iterations <= 50 + 64  # a chunk may overrun the stop
    nlp_res = res.results["nlp"]
    assert not nlp_res.success and nlp_res.status == "Maximum_Iterations_Exceeded"


# ------------------------------------------------------------------ solve_direct: the direct planner's pose
#: instances whose every target stays in view (the first direct solve of each compiles its NLP, cached)
DIRECT_EASY = ["olympic_instance", "single_target", "asymmetric_outlier"]
_DIRECT: dict = {}


def solved_direct(name: str):
    from mnbv_opt.twostage import solve_direct

    if name not in _DIRECT:
        _DIRECT[name] = solve_direct(Problem.from_toml(PROBLEMS_DIR / f"{name}.toml"), solved(name))
    return _DIRECT[name]


@pytest.mark.parametrize("name", DIRECT_EASY)
def test_direct_pose_is_no_worse_than_the_paper_on_the_true_objective(name):
    d = solved_direct(name)
    p = Problem.from_toml(PROBLEMS_DIR / f"{name}.toml")
    assert d.ok and d.message == "" and list(d.criteria) == ["current", "flow", "nlp", "direct"]
    r, R = d.poses["direct"]
    assert np.linalg.norm(r - p.position) <= p.max_travel * (1 + 1e-9)
    assert np.max(np.abs(R.T @ R - np.eye(3))) < 1e-10
    for name_ in d.criteria:
        assert d.in_view[name_].all()
    # the supremum of the posterior criteria (the direct planner's objective): an empirical fact on these
    # instances, not a theorem (the flow may travel beyond the step budget, and the NLP is not convex)
    best_paper = min(d.supremum(m) for m in ("flow", "nlp"))
    assert d.supremum("direct") <= best_paper * (1 + 1e-9)
    assert d.supremum("direct") < d.supremum("current")


@pytest.mark.parametrize("name", DIRECT_EASY)
def test_direct_numpy_criteria_match_the_nlp(name):
    d = solved_direct(name)
    assert d.nlp_criteria is not None and d.nlp_criteria.shape == d.criteria["direct"].shape
    np.testing.assert_allclose(d.criteria["direct"], d.nlp_criteria, rtol=1e-10, atol=0)


def test_posterior_criteria_is_lemma_2_1():
    from mnbv_opt.model.filter import fused_covariance
    from mnbv_opt.twostage import posterior_criteria

    p = Problem.from_toml(PROBLEMS_DIR / "olympic_instance.toml")
    X, A = p.targets.copy(), p.covariances
    X[1] = p.position - 2.0 * p.rotation[:, 2]  # behind the camera: not observed
    vals, seen = posterior_criteria(p.camera, X, A, p.position, p.rotation, "trace")
    assert seen.tolist() == [True, False, True, True, True]
    S = p.camera.covariance((X[seen] - p.position) @ p.rotation, p.rotation)  # the CasADi graph's Σ
    np.testing.assert_allclose(vals[seen], np.trace(fused_covariance(A[seen], S), axis1=1, axis2=2), rtol=1e-12)
    assert vals[1] == np.trace(A[1])
    assert np.all(vals[seen] < np.trace(A[seen], axis1=1, axis2=2))
    det, _ = posterior_criteria(p.camera, X, A, p.position, p.rotation, "det")
    assert det[1] == pytest.approx(np.linalg.det(A[1]), rel=1e-12)


def test_direct_json_record_is_finite():
    d = solved_direct("olympic_instance").to_dict()
    assert list(d) == ["ok", "message", "status", "end", "objective", "criterion", "position", "rotation", "moved",
                       "turned_deg", "iterations", "seconds", "posterior", "in_view", "supremum"]
    assert d["ok"] is True and d["objective"] == "supremum" and d["criterion"] == "trace"
    names = ["current", "flow", "nlp", "direct"]
    for k in ("posterior", "in_view", "supremum"):
        assert list(d[k]) == names
    for nm in names:
        assert len(d["posterior"][nm]) == 5 and all(np.isfinite(v) and v > 0 for v in d["posterior"][nm])
        assert d["supremum"][nm] == max(d["posterior"][nm])
    assert all(np.isfinite(v) for v in [*d["position"], *np.ravel(d["rotation"]), d["moved"], d["turned_deg"]])


def test_direct_failure_is_reported_not_raised(monkeypatch):
    from mnbv_opt.planners.direct import DirectPlanner
    from mnbv_opt.twostage import solve_direct

    def boom(self, frame):
        raise RuntimeError("no pose today\nsecond line")

    monkeypatch.setattr(DirectPlanner, "plan", boom)
    p = Problem.from_toml(PROBLEMS_DIR / "olympic_instance.toml")
    d = solve_direct(p, solved("olympic_instance"))
    assert not d.ok and d.message == "RuntimeError: no pose today" and d.position is None
    assert list(d.criteria) == ["current", "flow", "nlp"]
    j = d.to_dict()
    assert j["position"] is None and "direct" not in j["posterior"] and j["ok"] is False


def test_direct_without_an_accepted_solve_says_so(monkeypatch):
    from mnbv_opt.planners.direct import DirectPlanner
    from mnbv_opt.twostage import solve_direct

    def unsolved(self, frame, keep, margin, warm, solver):
        return {"ok": False, "status": "Infeasible_Problem_Detected", "iterations": 3,
                "problems": ["not solved: Infeasible_Problem_Detected"]}

    monkeypatch.setattr(DirectPlanner, "solve", unsolved)
    d = solve_direct(Problem.from_toml(PROBLEMS_DIR / "olympic_instance.toml"))
    assert not d.ok and "direct" not in d.criteria and list(d.criteria) == ["current"]
    assert d.message.startswith("no NLP solve accepted (sqp (cold): Infeasible_Problem_Detected")
    assert "\n" not in d.message and "the planner's fallback" in d.message
