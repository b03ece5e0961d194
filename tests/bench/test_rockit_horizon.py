"""The rockit peer of the receding-horizon planner (:mod:`mnbv_opt.bench.peers.rockit_horizon`): the same
horizon problem written as a discrete-time optimal-control problem in rockit and solved by Ipopt
reaches the optimum of the package's structured SQP (:func:`mnbv_opt.planners.horizon_sqp.solve`)
from the same start. Skipped when rockit (``rockit-meco``) is not installed."""

import dataclasses
import math

import numpy as np
import pytest

from mnbv_opt.geometry import exp_so3
from mnbv_opt.planners import PoseOptions, make_planner
from mnbv_opt.planners import horizon_sqp as hs
from mnbv_opt.planners.pose_nlp import check_pose
from tests.conftest import planner_frames

rockit = pytest.importorskip("rockit", reason="rockit-meco is not installed (pip install mnbv-opt[bench])")
rh = pytest.importorskip("mnbv_opt.bench.peers.rockit_horizon")

SCN, FRAMES = planner_frames()
TURN = math.radians(2.5)
#: objective: relative (measured: 1.2e-10 at most); poses: a fraction of a frame's travel and rotation
#: limits (measured: 2e-8 of the travel and 1.6e-7 of the turn at most, on the N = 5 case: Ipopt stops
#: ~1e-8 m inside the binding field-of-view rows, which are curved in the rotation, and the objective is
#: flat to second order along them); the peer with the margin 1 mm lower moves the poses by 2e-3 and 1e-2
#: of the travel and the objective by 4e-6 and 3e-5: both tolerances tell it apart
F_RTOL = 1e-6
POSE_TOL = 1e-5


def _problem(index, N, targets, extra=0.0):
    """Recorded frame ``index`` (the rotation limit of the SQP's tests), its first ``targets`` kept
    targets, N frames ahead, the supremum of the trace (the bench's objective), the margin raised by
    ``extra`` (m)."""
    frame = dataclasses.replace(FRAMES[index], max_turn=TURN)
    keep = np.zeros(frame.n, bool)
    keep[:targets] = True
    keep &= frame.keep
    assert keep.sum() == targets
    pl = make_planner("horizon", frame.camera, PoseOptions(steps=N, objective="supremum", criterion="trace"))
    return frame, keep, pl.horizon_problem(frame, keep, frame.margin + extra)


#: (frame, N, targets, margin raised by (m)): the margins are raised so that field-of-view rows bind at
#: the optimum while the current pose stays inside them; the travel limit binds too
CASES = [(0, 3, 3, 0.25), (1, 5, 2, 0.6)]


def _warm_start(prob, frame, N, seed=1, size=0.01):
    """A start like the receding horizon's warm start: near a solution (the SQP's from the current
    pose), every pose moved by ``size`` of the limits at random (seeded), projected onto the limits.
    The problem has several local minima (measured on the first case: 0.652986 and 0.652792, the SQP and
    Ipopt each reaching a different one from the current pose), so the same-answer check starts both
    inside one basin."""
    sol = hs.solve(prob, np.array([frame.position] * N), np.array([frame.rotation] * N), stall_rtol=0.0)
    assert sol["status"] == "Solve_Succeeded", sol["status"]
    rng = np.random.default_rng(seed)
    r = sol["r"] + size * frame.max_travel * rng.normal(size=(N, 3))
    R = np.array([sol["R"][j] @ exp_so3(size * TURN * rng.normal(size=3)) for j in range(N)])
    return hs._onto_limits(prob, r, R)


@pytest.mark.parametrize("index, N, targets, extra", CASES)
def test_rockit_peer_reaches_the_sqp_optimum(index, N, targets, extra):
    """Both from the same start (:func:`_warm_start`): the SQP run to its step tolerance (no
    acceptable-level stop), Ipopt on the rockit problem to its tolerance (1e-9). Same objective to
    F_RTOL (both evaluated by the SQP's own kernels at each solution's poses), same poses to POSE_TOL
    of the limits, the peer's own criteria equal to the kernels' at its poses (its Kalman chain is the
    package's), its first pose passing the planner's independent check and every frame's rows holding
    with the margin; the SQP started at the peer's answer stays there (a KKT point of one problem is one
    of the other). And the comparison can tell a different problem: the peer with the margin 1 mm lower
    lands elsewhere (measured: the objective 4e-6 and 3e-5 lower, the poses 2e-3 and 1e-2 of the travel
    away)."""
    frame, keep, prob = _problem(index, N, targets, extra)
    r, R = _warm_start(prob, frame, N)
    ours = hs.solve(prob, r, R, stall_rtol=0.0)
    assert ours["status"] == "Solve_Succeeded", ours["status"]
    peer = rh.solve(prob, r, R)
    assert peer["status"] == "Solve_Succeeded", (peer["status"], peer["iterations"])
    K = hs.kernels(prob.camera, prob.criterion, prob.model, N)
    e_peer = hs._evaluate(prob, K, peer["r"].copy(), peer["R"].copy())
    e_ours = hs._evaluate(prob, K, ours["r"].copy(), ours["R"].copy())
    # the peer's chain is the package's: its criteria at its poses are the kernels'
    np.testing.assert_allclose(peer["h"], e_peer.h, rtol=1e-9)
    assert peer["f"] == pytest.approx(e_peer.f, rel=1e-9)
    # the case binds field-of-view rows and the travel limit
    assert e_ours.fg.min() <= 1e-7 and e_ours.lg.max() >= 1 - 1e-6, (e_ours.fg.min(), e_ours.lg.max())
    # the same optimum
    assert e_peer.f == pytest.approx(e_ours.f, rel=F_RTOL)
    np.testing.assert_allclose(peer["r"], ours["r"], rtol=0, atol=POSE_TOL * frame.max_travel)
    np.testing.assert_allclose(peer["R"], ours["R"], rtol=0, atol=POSE_TOL * TURN)
    # feasible: every frame's field-of-view rows with the margin (the pad's tolerance), the limits
    assert e_peer.fg.min() >= -1e-8, e_peer.fg.min()
    assert e_peer.lg.max() <= 1 + 1e-8, e_peer.lg.max()
    assert check_pose(frame.camera, frame.position, frame.rotation, peer["r"][0], peer["R"][0],
                      frame.positions[keep], prob.margin, frame.max_travel, TURN) == []
    assert peer["defect"] <= 1e-7  # the states' poses are the controls' (the dynamics hold)
    # the SQP from the peer's answer: converged where it starts
    back = hs.solve(prob, peer["r"], peer["R"], stall_rtol=0.0)
    assert back["status"] == "Solve_Succeeded" and back["iterations"] <= 5, (back["status"], back["iterations"])
    np.testing.assert_allclose(back["r"], peer["r"], rtol=0, atol=POSE_TOL * frame.max_travel)
    # a different problem is told apart
    other = rh.solve(dataclasses.replace(prob, margin=prob.margin - 1e-3), r, R)
    e_other = hs._evaluate(prob, K, other["r"].copy(), other["R"].copy())
    assert e_other.f < e_ours.f * (1 - F_RTOL)
    assert np.abs(other["r"] - ours["r"]).max() > POSE_TOL * frame.max_travel


def test_rockit_peer_is_built_once_per_shape():
    """The cache: two frames of the same shape (camera, k, n, N, objective, criterion, motion model)
    share one built problem; each frame's numbers go through its parameters."""
    _, _, p0 = _problem(0, 3, 3)
    _, _, p1 = _problem(1, 3, 3)
    assert rh.rockit_horizon(p0) is rh.rockit_horizon(p1)
    assert rh.rockit_horizon(p0).build_seconds > 0
