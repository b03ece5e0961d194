"""The receding-horizon planner's structured SQP (:mod:`mnbv_opt.planners.horizon_sqp`): its chain
kernel against the reference chain of :mod:`mnbv_opt.model.posterior` (values, gradients and
Hessians by CasADi's AD), Ipopt's optimum on the single-shooting NLP of
:mod:`mnbv_opt.planners.pose_nlp` (the same problem) as a fixed point of the SQP, cold-start
convergence for every objective and criterion, the row pruning of its QP, the projection onto the
limits, the multipliers' layout and the iteration budget."""

import dataclasses
import math

import casadi as ca
import numpy as np
import pytest

from mnbv_opt.geometry import exp_so3, log_so3, rotation_angle
from mnbv_opt.model.posterior import sx_horizon_covariances
from mnbv_opt.model.symbolic import sx_criterion, sx_exp_so3
from mnbv_opt.planners import PoseOptions, make_planner
from mnbv_opt.planners import horizon_kernels as hk
from mnbv_opt.planners import horizon_qp as hq
from mnbv_opt.planners import horizon_sqp as hs
from mnbv_opt.planners.horizon import _from_rows, _to_rows
from mnbv_opt.planners.pose_nlp import NLPLayout
from tests.conftest import planner_frames

SCN, FRAMES = planner_frames()
TURN = math.radians(2.5)
EASY = [dataclasses.replace(f, max_turn=TURN) for f in FRAMES[:4]]


def _poses_near(frame, N, seed=0, scale=0.01):
    rng = np.random.default_rng(seed)
    r = np.array([frame.position + scale * rng.normal(size=3) for _ in range(N)])
    R = np.array([frame.rotation @ exp_so3(scale * rng.normal(size=3)) for _ in range(N)])
    return r, R


def _problem(frame, N, criterion="trace", objective="mean", targets=2):
    X = np.stack([frame.predicted.x[frame.keep, :3]] * N)
    return hs.HorizonProblem(camera=frame.camera, model=frame.motion, criterion=criterion, objective=objective,
                             Zo=frame.predicted.x[:targets], Uo=frame.predicted.P[:targets], X=X,
                             r0=frame.position, R0=frame.rotation, margin=0.0, scale=1.0, travel=frame.max_travel,
                             turn=TURN, weights=np.ones(N))


def _evaluate(prob, r, R, om):
    K = hs.kernels(prob.camera, prob.criterion, prob.model, prob.steps)
    n = prob.X.shape[1]
    return hs._evaluate(prob, K, r, R, om, np.zeros((prob.steps, n, 5)), np.zeros((prob.steps, 2))), K


# ----------------------------------------------------------------------- the chain kernel
@pytest.mark.parametrize("criterion", ["trace", "det", "max_eig"])
def test_chain_kernel_matches_the_reference_chain_and_its_ad_gradient(criterion):
    """h and ∂h/∂ξ of the closed forms against the criteria of ``sx_horizon_covariances`` (written
    separately) and CasADi's AD through it, the poses perturbed as ``(r + δr, R Exp(δθ))``."""
    frame, N = FRAMES[10 % len(FRAMES)], 3
    prob = _problem(frame, N, criterion)
    r, R = _poses_near(frame, N)
    e, _ = _evaluate(prob, r, R, np.ones((2, N)))
    xi = ca.SX.sym("xi", 6 * N)
    poses = [(ca.DM(r[j]) + xi[6 * j: 6 * j + 3], ca.mtimes(ca.DM(R[j]), sx_exp_so3(xi[6 * j + 3: 6 * j + 6])))
             for j in range(N)]
    for t in range(2):
        Us = sx_horizon_covariances(frame.camera, ca.DM(prob.Zo[t]), ca.DM(prob.Uo[t]), poses, ca.DM(frame.motion.F),
                                    ca.DM(frame.motion.W))
        h = ca.vertcat(*[sx_criterion(U[:3, :3], criterion) for U in Us])
        ref = ca.Function("ref", [xi], [h, ca.jacobian(h, xi)])
        h0, J0 = (np.array(v) for v in ref(np.zeros(6 * N)))
        np.testing.assert_allclose(e.h[t], h0.ravel(), rtol=1e-11)
        np.testing.assert_allclose(e.Jh[t], J0, rtol=1e-8, atol=1e-10 * np.abs(J0).max())


@pytest.mark.parametrize("criterion", ["trace", "det", "max_eig"])
def test_the_values_kernel_gives_the_full_evaluations_values(criterion):
    """The line search's trial evaluation (the chain's values kernel, no weights) against the full
    evaluation at the same poses: criteria, rows, objective and violations."""
    frame, N = FRAMES[10 % len(FRAMES)], 4
    for objective in ("supremum", "mean"):
        prob = _problem(frame, N, criterion, objective)
        r, R = _poses_near(frame, N, seed=3, scale=0.05)
        full, K = _evaluate(prob, r, R, np.ones((2, N)))
        trial = hs._evaluate(prob, K, r, R)
        np.testing.assert_allclose(trial.h, full.h, rtol=1e-12)
        np.testing.assert_array_equal(trial.fg, full.fg)
        np.testing.assert_array_equal(trial.lg, full.lg)
        assert trial.f == pytest.approx(full.f, rel=1e-12)
        np.testing.assert_allclose(trial.viol, full.viol, rtol=0, atol=1e-15)
        assert trial.ok and full.ok


@pytest.mark.parametrize("criterion, N, targets", [("trace", 3, 2), ("det", 3, 2), ("max_eig", 3, 2), ("trace", 1, 1),
                                                   ("det", 4, 1)])
def test_objective_hessian_is_the_exact_second_derivative(criterion, N, targets):
    """The Hessian (local parts + the chain's coupling + the criterion's own curvature) of
    ``Σ ω_ij h_ij`` against CasADi's exact second derivative of the reference chain, block by block,
    the poses perturbed as ``(r + δr, R Exp(δθ))``; and against central differences of the kernel's
    own values (one more, independent check of the perturbation's convention)."""
    frame = FRAMES[10 % len(FRAMES)]
    prob = _problem(frame, N, criterion, targets=targets)
    r, R = _poses_near(frame, N)
    om = np.random.default_rng(4).uniform(0.5, 1.5, (targets, N))
    e, K = _evaluate(prob, r, R, om)
    H = hk.objective_hessian(prob, K, e)
    xi = ca.SX.sym("xi", 6 * N)
    poses = [(ca.DM(r[j]) + xi[6 * j: 6 * j + 3], ca.mtimes(ca.DM(R[j]), sx_exp_so3(xi[6 * j + 3: 6 * j + 6])))
             for j in range(N)]
    L = 0
    for t in range(targets):
        Us = sx_horizon_covariances(frame.camera, ca.DM(prob.Zo[t]), ca.DM(prob.Uo[t]), poses, ca.DM(frame.motion.F),
                                    ca.DM(frame.motion.W))
        L += sum(om[t, j] * sx_criterion(U[:3, :3], criterion) for j, U in enumerate(Us))
    H_ad = np.array(ca.Function("H", [xi], [ca.hessian(L, xi)[0]])(np.zeros(6 * N)))
    for a in range(N):
        for b in range(N):
            blk, ref = H[6 * a: 6 * a + 6, 6 * b: 6 * b + 6], H_ad[6 * a: 6 * a + 6, 6 * b: 6 * b + 6]
            np.testing.assert_allclose(blk, ref, rtol=1e-9, atol=1e-12 * np.abs(H_ad).max())

    def phi(x):
        x = x.reshape(N, 6)
        R2 = np.array([R[j] @ exp_so3(x[j, 3:]) for j in range(N)])
        return float((om * _evaluate(prob, r + x[:, :3], R2, om)[0].h).sum())

    a, b, eps = 0, 6 * N - 1, 1e-4  # one mixed entry by central differences (first frame's δr_x, last frame's δθ_z)
    ea, eb = np.eye(6 * N)[a] * eps, np.eye(6 * N)[b] * eps
    fd = (phi(ea + eb) - phi(ea - eb) - phi(eb - ea) + phi(-ea - eb)) / (4 * eps * eps)
    assert fd == pytest.approx(H[a, b], rel=1e-4, abs=1e-6 * np.abs(H).max())


# --------------------------------------------------------------- the same problem as Ipopt's
CASES = [(k, "supremum", "trace") for k in range(len(EASY))] + [(0, "supremum", "det"), (0, "centroid", "trace"),
                                                                (1, "mean", "max_eig")]


def _objective(objective, h):
    return (h.max(0) if objective == "supremum" else h.mean(0)).sum()


@pytest.mark.parametrize("k, objective, criterion", CASES)
def test_sqp_stays_at_the_single_shooting_optimum(k, objective, criterion):
    """Ipopt on the single-shooting NLP (N = 2), then the structured SQP started at its poses and
    multipliers: a KKT point of one is one of the other, so the SQP stops there (same poses to 1e-6 of
    a frame's limits, same objective to 1e-8)."""
    frame = EASY[k]
    opts = PoseOptions(steps=2, objective=objective, criterion=criterion)
    ip = make_planner("horizon", frame.camera, dataclasses.replace(opts, solver="ipopt"))
    res = ip.solve(frame, frame.keep, frame.margin, None, "ipopt")
    assert res["ok"], res["status"]
    pl = make_planner("horizon", frame.camera, opts)
    prob = pl.horizon_problem(frame, frame.keep, frame.margin)
    r = np.array([p[0] for p in res["poses"]])
    R = np.array([p[1] for p in res["poses"]])
    out = hs.solve(prob, r, R, _from_rows(NLPLayout(frame.n, 2, objective), res["lam_g"], frame.keep))
    assert out["status"] == "Solve_Succeeded"
    assert out["iterations"] <= 5
    crit = res["criteria"][frame.keep] if objective != "centroid" else res["criteria"]
    f_sqp, f_ip = _objective(objective, out["h"]), _objective(objective, crit)
    # (Ipopt's tolerance is on the planner's scale, s = 1 / max h(prior), at which the determinant's
    # posterior objective is ~1e-6: it stops short there, measured 2e-5 above the SQP's optimum, while
    # the SQP rescales; so for the determinant the SQP may improve on Ipopt's point, never worsen it)
    tol = 1e-3 if criterion == "det" else 1e-6
    np.testing.assert_allclose(out["r"], r, atol=tol * frame.max_travel)
    np.testing.assert_allclose(out["R"], R, atol=tol * TURN)
    assert f_sqp <= f_ip * (1 + 1e-8)
    assert f_sqp == pytest.approx(f_ip, rel=1e-4 if criterion == "det" else 1e-8)


@pytest.mark.parametrize("objective, criterion", [("supremum", "det"), ("centroid", "trace"), ("mean", "max_eig"),
                                                  ("supremum", "trace")])
def test_sqp_converges_from_the_current_pose_for_every_objective_and_criterion(objective, criterion):
    """Cold starts (every planned pose at the current one) on the easy frames: converged within the
    iteration budget, whatever the criterion's scale (the determinant's posterior values are orders of
    magnitude below the prior's that set the planner's scale), and no worse than the start."""
    for frame in EASY:
        pl = make_planner("horizon", frame.camera, PoseOptions(steps=2, objective=objective, criterion=criterion))
        prob = pl.horizon_problem(frame, frame.keep, frame.margin)
        out = hs.solve(prob, np.array([frame.position] * 2), np.array([frame.rotation] * 2))
        assert out["status"] in ("Solve_Succeeded", "Solved_To_Acceptable_Level"), (out["status"], out["iterations"])
        assert out["f"] <= out["f_start"]


def test_sqp_converges_quadratically_near_the_solution():
    frame = EASY[0]
    pl = make_planner("horizon", frame.camera, PoseOptions(steps=3))
    prob = pl.horizon_problem(frame, frame.keep, frame.margin)
    r = np.array([frame.position] * 3)
    R = np.array([frame.rotation] * 3)
    out = hs.solve(prob, r, R, stall_rtol=0.0)  # (no acceptable-level stop: to the step tolerance)
    assert out["status"] == "Solve_Succeeded"
    steps = [h[1] for h in out["history"] if h[3] == 1.0] + [out["last_step"]]
    small = [s for s in steps if s < 1e-2]
    # (quadratic: the last contraction far below the 0.3-0.5 per step measured without the coupling term)
    assert len(small) >= 2 and small[-1] <= 100 * small[-2] ** 2 and small[-1] <= 0.01 * small[-2], steps


# ------------------------------------------------------------------------------- pieces
def test_rows_that_cannot_bind_are_dropped_without_changing_the_qp():
    """The QP on the kept rows (:func:`~mnbv_opt.planners.horizon_qp.may_bind`) and on all rows have
    the same solution, and every dropped row holds at it."""
    rng = np.random.default_rng(3)
    ny, nt, N = 12, 2, 2
    nv = ny + nt + N
    n_epi, nfov = 6, 20
    A = np.zeros((n_epi + nfov + 2 * N, nv))
    A[:n_epi, :ny] = rng.normal(size=(n_epi, ny))
    for i in range(n_epi):
        A[i, ny + i % N] = -1.0
    A[n_epi:n_epi + nfov, :ny] = rng.normal(size=(nfov, ny)) * 0.1
    A[n_epi:n_epi + nfov, ny + nt + np.arange(nfov) % N] = 1.0
    A[n_epi + nfov:, :ny] = rng.normal(size=(2 * N, ny))
    lba = np.r_[np.full(n_epi, -np.inf), -rng.uniform(-0.05, 2.0, nfov), np.full(2 * N, -np.inf)]
    uba = np.r_[-rng.uniform(0, 1.0, n_epi), np.full(nfov, np.inf), rng.uniform(0.0, 3.0, 2 * N)]
    Q = rng.normal(size=(nv, nv))
    H = Q @ Q.T + np.eye(nv)
    g = rng.normal(size=nv)
    delta = 0.5
    lbx = np.r_[np.full(ny, -delta), np.full(nt, -np.inf), np.zeros(N)]
    ubx = np.r_[np.full(ny, delta), np.full(nt, np.inf), np.full(N, np.inf)]
    keep = hq.may_bind(A, lba, uba, delta, ny, nt, n_epi, N)
    assert 0 < keep.sum() < len(A)
    ok_all, d_all, _ = hq.solve_qp(H, g, A, lba, uba, lbx, ubx, np.ones(len(A), bool))
    ok, d, _ = hq.solve_qp(H, g, A, lba, uba, lbx, ubx, keep)
    assert ok and ok_all
    np.testing.assert_allclose(d, d_all, atol=1e-8)


def test_the_projection_keeps_every_step_within_its_limits():
    frame = EASY[1]
    prob = _problem(frame, 4)
    rng = np.random.default_rng(5)
    r = frame.position + np.cumsum(rng.normal(size=(4, 3)) * frame.max_travel, axis=0)
    R = np.array([frame.rotation @ exp_so3(w) for w in np.cumsum(rng.normal(size=(4, 3)) * 0.1, axis=0)])
    r2, R2 = hs._onto_limits(prob, r.copy(), R.copy())
    rp, Rp = frame.position, frame.rotation
    turned = 0
    for j in range(4):
        assert np.linalg.norm(r2[j] - rp) <= prob.travel * (1 + 1e-12)
        assert rotation_angle(Rp, R2[j]) <= TURN * (1 + 1e-9)
        assert np.abs(R2[j].T @ R2[j] - np.eye(3)).max() <= 1e-12
        assert np.linalg.det(R2[j]) == pytest.approx(1.0, abs=1e-12)
        # a step beyond the limit is pulled back along its own geodesic, onto the limit
        w, w2 = log_so3(Rp.T @ R[j]), log_so3(Rp.T @ R2[j])
        if np.linalg.norm(w) > TURN:
            turned += 1
            assert np.linalg.norm(w2) == pytest.approx(TURN, rel=1e-9)
            np.testing.assert_allclose(w2 / TURN, w / np.linalg.norm(w), atol=1e-9)
        rp, Rp = r2[j], R2[j]
    assert turned  # (the instance exercises the rotation's projection)


@pytest.mark.parametrize("objective", ["supremum", "mean", "centroid"])
def test_multipliers_survive_the_row_layout_round_trip(objective):
    frame = EASY[0]
    lay = NLPLayout(frame.n, 3, objective)
    keep = frame.keep.copy()
    keep[0] = False
    k = int(keep.sum())
    rng = np.random.default_rng(2)
    om = rng.uniform(0, 1, (k, 3)) if objective == "supremum" else np.zeros((1 if objective == "centroid" else k, 3))
    lam = {"om": om, "mu": -rng.uniform(0, 1, (3, k, 5)), "lam": rng.uniform(0, 1, (3, 2))}
    back = _from_rows(lay, _to_rows(lay, lam, keep), keep)
    for key in lam:
        np.testing.assert_array_equal(back[key], lam[key])


def test_a_spent_budget_leaves_a_feasible_improved_plan(monkeypatch):
    """With one iteration the SQP stops at "Maximum_Iterations_Exceeded"; the point is feasible and
    no worse than the start, and the planner uses it (its status word in ``last``)."""
    frame = EASY[2]
    pl = make_planner("horizon", frame.camera, PoseOptions(steps=3))
    prob = pl.horizon_problem(frame, frame.keep, frame.margin)
    r = np.array([frame.position] * 3)
    R = np.array([frame.rotation] * 3)
    start, _ = _evaluate(prob, r, R, np.zeros((prob.Zo.shape[0], 3)))
    out = hs.solve(prob, r, R, max_iter=1)
    assert out["status"] == "Maximum_Iterations_Exceeded" and out["viol"] <= hs.FEAS_TOL
    assert prob.scale * out["h"].max(0).sum() <= start.f
    real = hs.solve
    monkeypatch.setattr(hs, "solve", lambda *a, **kw: real(*a, **{**kw, "max_iter": 1}))
    plan = pl.plan(frame)
    assert plan.status == "converged"
    assert pl.last["status"] == "Iteration_Budget_Spent"


def test_a_spent_budget_returns_the_best_feasible_iterate():
    """When the iterations run out, the solver returns the feasible iterate with the lowest objective
    seen so far (the start included) rather than the last one, which may lie a few nanometres outside
    a row (the horizon's target loss on the rings, docs/planners.md); with none feasible, the last.
    Checked against the iterates of one long run (the iteration is deterministic: a run with budget k
    takes the first k steps of it), from infeasible starts (a margin raised so that the rows bind)."""
    exercised = False
    for frame in EASY[:2]:
        pl = make_planner("horizon", frame.camera, PoseOptions(steps=3))
        s_now = float(frame.slack[frame.keep].min())  # (the margin 5 mm beyond the current slack)
        prob = dataclasses.replace(pl.horizon_problem(frame, frame.keep, frame.margin), margin=s_now + 0.005)
        r, R = np.array([frame.position] * 3), np.array([frame.rotation] * 3)
        full = hs.solve(prob, r, R, max_iter=25, stall_rtol=0)
        assert full["viol_start"] > hs.FEAS_TOL  # (the start is infeasible)
        hist = full["history"]
        for k in range(1, len(hist) + 1):
            out = hs.solve(prob, r, R, max_iter=k, stall_rtol=0)
            if out["status"] != "Maximum_Iterations_Exceeded":
                continue
            assert out["history"] == hist[:k]
            feasible = [h[0] for h in hist[:k] if h[2] <= hs.FEAS_TOL]
            if feasible:
                assert out["viol"] <= hs.FEAS_TOL
                assert out["f"] == min(feasible)
                exercised |= hist[k - 1][2] > hs.FEAS_TOL or hist[k - 1][0] > min(feasible)
            else:
                assert out["f"] == hist[k - 1][0]
    assert exercised  # (some budget ended where the last iterate was not the best feasible one)
