"""The receding-horizon planner's structured SQP (:mod:`mnbv_opt.planners.horizon_sqp`): its chain
kernel against the reference chain of :mod:`mnbv_opt.model.posterior` (values, and gradients by
CasADi's AD), its exact Hessian against finite differences for every criterion, its answer against
Ipopt on the single-shooting NLP of :mod:`mnbv_opt.planners.pose_nlp` (the same problem), the row
pruning of its QP, the projection onto the limits, and the iteration budget."""

import dataclasses
import math

import casadi as ca
import numpy as np
import pytest

from mnbv_opt.geometry import exp_so3, rotation_angle
from mnbv_opt.model.posterior import sx_horizon_covariances
from mnbv_opt.model.symbolic import sx_criterion, sx_exp_so3
from mnbv_opt.planners import PoseOptions, make_planner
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
def test_objective_hessian_matches_finite_differences(criterion):
    """The exact Hessian (local parts + the chain's coupling + the criterion's own curvature) of
    ``Σ ω_ij h_ij`` against central differences of the chain's values."""
    frame, N = FRAMES[10 % len(FRAMES)], 3
    prob = _problem(frame, N, criterion)
    r, R = _poses_near(frame, N)
    om = np.array([[0.7, 1.2, 0.9], [1.1, 0.6, 1.4]])
    e, K = _evaluate(prob, r, R, om)
    H = hs._objective_hessian(prob, K, e)

    def phi(x):
        x = x.reshape(N, 6)
        R2 = np.array([R[j] @ exp_so3(x[j, 3:]) for j in range(N)])
        return float((om * _evaluate(prob, r + x[:, :3], R2, om)[0].h).sum())

    n, eps = 6 * N, 1e-4
    H_fd = np.zeros((n, n))
    for a in range(n):
        ea = np.eye(n)[a] * eps
        for b in range(a, n):
            eb = np.eye(n)[b] * eps
            H_fd[a, b] = H_fd[b, a] = (phi(ea + eb) - phi(ea - eb) - phi(eb - ea) + phi(-ea - eb)) / (4 * eps * eps)
    assert np.abs(H - H_fd).max() <= 2e-5 * np.abs(H_fd).max()


# --------------------------------------------------------------- the same problem as Ipopt's
@pytest.mark.parametrize("k", range(len(EASY)))
def test_sqp_stays_at_the_single_shooting_optimum(k):
    """Ipopt on the single-shooting NLP (N = 2), then the structured SQP started at its poses: a KKT
    point of one is one of the other, so the SQP stops there (same poses to 1e-6 of a frame's limits,
    same objective)."""
    frame = EASY[k]
    ip = make_planner("horizon", frame.camera, PoseOptions(steps=2, solver="ipopt"))
    res = ip.solve(frame, frame.keep, frame.margin, None, "ipopt")
    assert res["ok"], res["status"]
    pl = make_planner("horizon", frame.camera, PoseOptions(steps=2))
    prob = pl.horizon_problem(frame, frame.keep, frame.margin)
    r = np.array([p[0] for p in res["poses"]])
    R = np.array([p[1] for p in res["poses"]])
    out = hs.solve(prob, r, R, _from_rows(NLPLayout(frame.n, 2, "supremum"), res["lam_g"], frame.keep))
    assert out["status"] == "Solve_Succeeded"
    assert out["iterations"] <= 4
    np.testing.assert_allclose(out["r"], r, atol=1e-6 * frame.max_travel)
    f_ip = np.nanmax(res["criteria"], axis=0).sum()
    assert out["h"].max(0).sum() == pytest.approx(f_ip, rel=1e-8)


def test_sqp_converges_quadratically_near_the_solution():
    frame = EASY[0]
    pl = make_planner("horizon", frame.camera, PoseOptions(steps=3))
    prob = pl.horizon_problem(frame, frame.keep, frame.margin)
    r = np.array([frame.position] * 3)
    R = np.array([frame.rotation] * 3)
    out = hs.solve(prob, r, R)
    assert out["status"] == "Solve_Succeeded"
    steps = [h[1] for h in out["history"] if h[3] == 1.0] + [out["last_step"]]
    small = [s for s in steps if s < 1e-2]
    # (quadratic: the last contraction far below the 0.3-0.5 per step measured without the coupling term)
    assert len(small) >= 2 and small[-1] <= 100 * small[-2] ** 2 and small[-1] <= 0.01 * small[-2], steps


# ------------------------------------------------------------------------------- pieces
def test_rows_that_cannot_bind_are_dropped_without_changing_the_qp():
    """The QP on the kept rows (:func:`~mnbv_opt.planners.horizon_sqp._may_bind`) and on all rows have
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
    keep = hs._may_bind(A, lba, uba, delta, ny, nt, n_epi, N)
    assert 0 < keep.sum() < len(A)
    ok_all, d_all, _ = hs._solve_qp(H, g, A, lba, uba, lbx, ubx, np.ones(len(A), bool))
    ok, d, lam = hs._solve_qp(H, g, A, lba, uba, lbx, ubx, keep)
    assert ok and ok_all
    np.testing.assert_allclose(d, d_all, atol=1e-8)
    assert np.all(lam[~keep] == 0)


def test_the_projection_keeps_every_step_within_its_limits():
    frame = EASY[1]
    prob = _problem(frame, 4)
    rng = np.random.default_rng(5)
    r = frame.position + np.cumsum(rng.normal(size=(4, 3)) * frame.max_travel, axis=0)
    R = np.array([frame.rotation @ exp_so3(w) for w in np.cumsum(rng.normal(size=(4, 3)) * 0.1, axis=0)])
    r2, R2 = hs._onto_limits(prob, r.copy(), R.copy())
    rp, Rp = frame.position, frame.rotation
    for j in range(4):
        assert np.linalg.norm(r2[j] - rp) <= prob.travel * (1 + 1e-12)
        assert rotation_angle(Rp, R2[j]) <= TURN * (1 + 1e-9)
        assert np.abs(R2[j].T @ R2[j] - np.eye(3)).max() <= 1e-12
        rp, Rp = r2[j], R2[j]


def test_multipliers_survive_the_row_layout_round_trip():
    frame = EASY[0]
    lay = NLPLayout(frame.n, 3, "supremum")
    keep = frame.keep.copy()
    keep[0] = False
    k = int(keep.sum())
    rng = np.random.default_rng(2)
    lam = {"om": rng.uniform(0, 1, (k, 3)), "mu": -rng.uniform(0, 1, (3, k, 5)), "lam": rng.uniform(0, 1, (3, 2))}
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
