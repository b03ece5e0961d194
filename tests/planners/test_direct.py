"""The planners on the true objective (direct, horizon): derivatives of their NLP against finite
differences, the horizon with N = 1 against the direct planner (two forms of the posterior), the SQP
against Ipopt, the direct pose against the paper's at the same budget, the independent pose check,
and a failed solve."""

import dataclasses
import math

import casadi as ca
import numpy as np
import pytest

from mnbv_opt.errors import InputError
from mnbv_opt.geometry import exp_so3, fov_slack_min, rotation_angle
from mnbv_opt.io.tomlfile import Table
from mnbv_opt.planners import DirectOptions, MNBVOptions, PoseOptions, make_planner
from mnbv_opt.planners.pose_nlp import build_pose_nlp, check_pose
from mnbv_opt.planners.true_objective import PosePlanner
from mnbv_opt.twostage import posterior_criteria
from tests.conftest import planner_frames

SCN, FRAMES = planner_frames()
#: the frames with every target in view, with the study's kind of rotation limit (2.5° per frame)
TURN = math.radians(2.5)
EASY = [dataclasses.replace(f, max_turn=TURN) for f in FRAMES[:4]]


def _numpy_sup_trace(cam, frame, r, R):
    """max over the kept targets of tr(A - A (A + S)⁻¹ A), S = R σ² J Jᵀ Rᵀ at the target's relative
    position from (r, R) (numpy, :func:`~mnbv_opt.twostage.posterior_criteria`): the direct planner's
    supremum objective, independent of its NLP."""
    k = frame.keep
    values, seen = posterior_criteria(cam, frame.positions[k], frame.covariances[k], r, R)
    assert seen.all()
    return float(values.max())


# ------------------------------------------------------------------------ derivatives
@pytest.mark.parametrize("objective, steps, form", [("supremum", 1, "fused"), ("mean", 1, "fused"),
                                                    ("centroid", 1, "fused"), ("supremum", 2, "kalman")])
def test_nlp_gradients_and_hessians_match_finite_differences(objective, steps, form):
    frame = EASY[0]
    prob = build_pose_nlp(frame.camera, frame.n, steps, objective, "trace", frame.motion, form)
    planner = make_planner("horizon", frame.camera, PoseOptions(objective=objective, steps=steps))
    p = planner.parameters(prob, frame, frame.keep, frame.margin)
    x, sp = prob.nlp["x"], prob.nlp["p"]
    f = prob.nlp["f"] + ca.sum1(prob.nlp["g"] * ca.DM(np.linspace(0.5, 1.5, prob.ng)))  # a Lagrangian
    F = ca.Function("F", [x, sp], [f, ca.gradient(f, x), ca.hessian(f, x)[0]])
    x0 = np.random.default_rng(1).uniform(-0.3, 0.3, prob.nx)
    if prob.epigraph:
        x0[6 * steps:] = 0.8
    f0, g0, H0 = (np.array(v) for v in F(x0, p))
    h = 1e-5
    g_fd = np.zeros(prob.nx)
    H_fd = np.zeros((prob.nx, prob.nx))
    for k in range(prob.nx):
        e = np.zeros(prob.nx)
        e[k] = h
        fp, gp, _ = F(x0 + e, p)
        fm, gm, _ = F(x0 - e, p)
        g_fd[k] = (float(fp) - float(fm)) / (2 * h)
        H_fd[:, k] = (np.array(gp) - np.array(gm)).ravel() / (2 * h)
    np.testing.assert_allclose(g0.ravel(), g_fd, rtol=1e-6, atol=1e-7 * np.abs(g_fd).max())
    np.testing.assert_allclose(H0, H_fd, rtol=1e-5, atol=1e-6 * np.abs(H_fd).max())


# ---------------------------------------------------------------- the same pose two ways
@pytest.mark.parametrize("k", range(len(EASY)))
def test_horizon_with_one_step_gives_the_direct_pose(k):
    """N = 1 through the Kalman form (the 9x9 update) and the structured SQP of the horizon planner,
    and the direct planner through Lemma 2.1 on the position block and CasADi's sqpmethod: two graphs
    and two solvers, one optimum. The objective agrees to rounding; the rotation to 1e-6 (the worst
    posterior trace is nearly flat in one rotation direction: 1.4e-7 apart on frame 0 at equal
    objectives to 16 digits, measured)."""
    frame = EASY[k]
    a = make_planner("direct", frame.camera, DirectOptions()).plan(frame)
    b = make_planner("horizon", frame.camera, PoseOptions(steps=1)).plan(frame)
    assert a.status == b.status == "converged"
    fa, fb = (_numpy_sup_trace(frame.camera, frame, p.position, p.rotation) for p in (a, b))
    assert fb == pytest.approx(fa, rel=1e-12)
    np.testing.assert_allclose(a.position, b.position, atol=1e-8)
    np.testing.assert_allclose(a.rotation, b.rotation, atol=1e-6)


@pytest.mark.parametrize("k", range(len(EASY)))
def test_sqp_and_ipopt_find_the_same_direct_pose(k):
    frame = EASY[k]
    a = make_planner("direct", frame.camera, DirectOptions(solver="sqp")).plan(frame)
    b = make_planner("direct", frame.camera, DirectOptions(solver="ipopt")).plan(frame)
    cam = frame.camera
    fa, fb = _numpy_sup_trace(cam, frame, a.position, a.rotation), _numpy_sup_trace(cam, frame, b.position, b.rotation)
    assert fa == pytest.approx(fb, rel=1e-7)
    np.testing.assert_allclose(a.position, b.position, atol=1e-6)


@pytest.mark.parametrize("k", range(len(EASY)))
def test_direct_is_no_worse_than_the_paper_on_its_own_objective(k):
    """At the same travel and rotation limits the direct pose's worst posterior trace (evaluated in
    numpy) is at most the paper's two-stage pose's (NLP realization), within the solver's tolerance."""
    frame = EASY[k]
    cam = frame.camera
    d = make_planner("direct", cam, DirectOptions()).plan(frame)
    m = make_planner("mnbv", cam, MNBVOptions(realization="nlp")).plan(frame)
    assert d.status == "converged" and m.status in ("converged", "nlp_clipped")
    assert rotation_angle(frame.rotation, m.rotation) <= TURN * (1 + 1e-9)
    f_direct = _numpy_sup_trace(cam, frame, d.position, d.rotation)
    f_paper = _numpy_sup_trace(cam, frame, m.position, m.rotation)
    f_now = _numpy_sup_trace(cam, frame, frame.position, frame.rotation)
    assert f_direct <= f_paper * (1 + 1e-9)
    assert f_direct < f_now


# --------------------------------------------------------------------------- checks
def test_every_direct_pose_passes_the_independent_check():
    for frame in EASY + FRAMES[4:]:
        pl = make_planner("direct", frame.camera, DirectOptions())
        a = pl.plan(frame)
        assert a.status == "converged", pl.last["tried"]
        R = a.rotation
        assert np.abs(R.T @ R - np.eye(3)).max() <= 1e-10 and np.linalg.det(R) > 0
        assert np.linalg.norm(a.position - frame.position) <= frame.max_travel * (1 + 1e-9)
        assert rotation_angle(frame.rotation, R) <= frame.max_turn * (1 + 1e-9) + 1e-12
        X = frame.positions[frame.keep]
        assert fov_slack_min(frame.camera, (X - a.position) @ R).min() >= a.margin


def test_check_pose_names_each_problem():
    frame = EASY[0]
    cam, r0, R0 = frame.camera, frame.position, frame.rotation
    X = frame.positions
    ok = check_pose(cam, r0, R0, r0, R0, X, 0.0, 0.03, TURN)
    assert ok == []
    assert "not a rotation" in check_pose(cam, r0, R0, r0, 1.001 * R0, X, 0.0, 0.03, TURN)[0]
    assert "travel limit" in check_pose(cam, r0, R0, r0 + [0.05, 0, 0], R0, X, 0.0, 0.03, TURN)[0]
    turned = R0 @ exp_so3([0.0, 0.0, 2 * TURN])
    assert "rotation limit" in check_pose(cam, r0, R0, r0, turned, X, 0.0, 0.03, TURN)[0]
    s = float(fov_slack_min(cam, (X - r0) @ R0).min())
    assert "below the margin" in check_pose(cam, r0, R0, r0, R0, X, s + 1e-6, 0.03, TURN)[0]


def test_a_failed_solve_keeps_the_pose_and_the_loop_goes_on(monkeypatch):
    from mnbv_opt.planners.base import PLAN_STATUSES
    from mnbv_opt.sim.loop import simulate_run

    calls = []

    def failing(self, frame, keep, margin, warm, solver):
        calls.append(frame.k)
        return {"ok": False, "status": "Infeasible_Problem_Detected", "iterations": 3, "problems": []}

    monkeypatch.setattr(PosePlanner, "solve", failing)
    monkeypatch.setattr("mnbv_opt.planners.mnbv.retreat", lambda frame, X: None)
    frame = EASY[0]
    plan = make_planner("direct", frame.camera, DirectOptions()).plan(frame)
    assert plan.status == "realization_failed"
    np.testing.assert_array_equal(plan.position, frame.position)
    np.testing.assert_array_equal(plan.rotation, frame.rotation)
    res = simulate_run(SCN, "supremum", 0, planner=("direct", DirectOptions()), frames=6)
    assert [PLAN_STATUSES[s] for s in res.status] == ["realization_failed"] * 5 + ["last_frame"]
    assert np.all(res.camera_position == res.camera_position[0])
    assert sorted(set(calls)) == list(range(5))


# --------------------------------------------------------------------------- options
def test_options_are_checked():
    with pytest.raises(InputError, match="one frame ahead"):
        DirectOptions(steps=2)
    with pytest.raises(InputError, match="unknown objective"):
        PoseOptions(objective="worst")
    with pytest.raises(InputError, match="unknown solver"):
        PoseOptions(solver="snopt")
    with pytest.raises(InputError, match="terminal_weight"):
        PoseOptions(terminal_weight=0.0)
    with pytest.raises(InputError, match="steps"):
        PoseOptions(steps=0)
    o = PoseOptions.from_table(Table({"steps": 5, "objective": "mean", "terminal_weight": 2.0}, "[planner]"))
    assert (o.steps, o.objective, o.terminal_weight) == (5, "mean", 2.0)


@pytest.mark.parametrize("criterion", ["det", "max_eig"])
def test_the_other_criteria_plan_a_checked_pose_that_lowers_them(criterion, monkeypatch):
    """det and max_eig (on the virtual machine: these graphs are not worth compiling in a test): a
    pose that passes the check and lowers the worst target's criterion below the current pose's."""
    monkeypatch.setenv("MNBV_COMPILE", "0")
    frame = EASY[1]
    pl = make_planner("direct", frame.camera, DirectOptions(criterion=criterion))
    a = pl.plan(frame)
    assert a.status == "converged", pl.last["tried"]
    assert not check_pose(frame.camera, frame.position, frame.rotation, a.position, a.rotation,
                          frame.positions[frame.keep], a.margin, frame.max_travel, frame.max_turn)
    crit = pl.last["criteria"][:, 0]
    prob = build_pose_nlp(frame.camera, frame.n, 1, "supremum", criterion, None, "fused")
    p = pl.parameters(prob, frame, frame.keep, frame.margin)
    x0 = np.zeros(prob.nx)
    now = np.array(prob.criteria(x0, p)).ravel()
    assert crit.max() < now.max()


@pytest.mark.parametrize("theta", [1e-2, 1e-4, 1e-6])
def test_check_pose_accepts_a_turn_exactly_at_a_small_limit(theta):
    """A rotation of exactly the limit passes however small the limit (the angle is taken from
    ‖R - R0‖_F, not from acos of the trace, which loses half the digits near 0)."""
    frame = EASY[0]
    rng = np.random.default_rng(3)
    refused = 0
    for _ in range(200):
        v = rng.normal(size=3)
        R = frame.rotation @ exp_so3(theta * v / np.linalg.norm(v))
        refused += bool(check_pose(frame.camera, frame.position, frame.rotation, frame.position, R, frame.positions,
                                   0.0, 0.03, theta))
    assert refused == 0
    assert check_pose(frame.camera, frame.position, frame.rotation, frame.position,
                      frame.rotation @ exp_so3([0.0, 0.0, 1.001 * theta]), frame.positions, 0.0, 0.03, theta)
