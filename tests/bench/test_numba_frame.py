"""The Numba peer of the frame (:mod:`mnbv_opt.bench.peers.numba_frame`) is the package's frame: from the
same saved states it takes the same flow steps and reaches the same pose.

Tolerance: the peer evaluates the same formulas in another order (numba's LLVM code against CasADi's
generated C), so every quantity agrees to rounding (about 1e-16 relative per step) and the flow's
accept / reject tests, which are comparisons, come out the same unless a value lands within rounding
of its threshold. Measured over these frames the poses differ by at most ~1e-14 m (rotation entries
~1e-14). The check is 1e-9 (m, and for the rotation entries): five orders above that, and far below
what a changed rule does (a different Δt control or acceptance test moves the pose by 1e-6 m or
more and changes the step counts, see the last test). Step counts and statuses must be equal.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from mnbv_opt.bench import frame as bf
from mnbv_opt.bench.peers import numba_frame as nf
from mnbv_opt.bench.suite import LOOP, olympic_instance, olympic_scenario, synthetic_scenario
from mnbv_opt.geometry import fov_bounds
from mnbv_opt.model.relative import MAX_STEPS, next_best_view
from mnbv_opt.realize.flow import realize_flow
from mnbv_opt.realize.options import FlowOptions

needs_numba = pytest.mark.skipif(not nf.numba_available(),
                                 reason="numba is not installed: the Numba frame peer cannot run (pip install numba)")

TOL = 1e-9  # m for positions, and for the entries of rotation matrices (see the module docstring)


def _states(scn, frames: int):
    """The composed loop's saved states at every frame (the same states the frame bench uses)."""
    _, saved = bf._frame_states(scn, "supremum", frames, peers_at=tuple(range(1, frames - 1)))
    return saved, scn.truth(frames)


@pytest.fixture(scope="module")
def olympic_states():
    scn = olympic_scenario()
    return (scn, *_states(scn, 14))


def test_ours_frame_is_the_loops_frame(olympic_states):
    """The reference, :func:`ours_frame` from a saved state, is exactly the frame the loop took."""
    scn, saved, X = olympic_states
    for k in sorted(saved)[:-1]:
        nxt, res, _ = bf.ours_frame(scn, "supremum", saved[k], X[k])
        r1, R1, pred1, dt1 = saved[k + 1]
        assert np.array_equal(nxt[0], r1) and np.array_equal(nxt[1], R1) and nxt[3] == dt1
        assert np.array_equal(nxt[2].x, pred1.x) and np.array_equal(nxt[2].P, pred1.P)


def _compare(scn, saved, X, objective="supremum", flow=None):
    flow = LOOP.flow if flow is None else flow
    peer = nf.NumbaFrame(scn, objective, flow, LOOP.nbv_tol)
    checked = 0
    for k in sorted(saved):
        state = saved[k]
        nxt, res, nbv = bf.ours_frame(scn, objective, state, X[k], flow=flow)
        out = peer(state, X[k])
        where = f"frame {k}"
        # observe + filter: the predicted filters
        np.testing.assert_allclose(out.predicted[0], nxt[2].x, rtol=1e-12, atol=1e-15, err_msg=where)
        np.testing.assert_allclose(out.predicted[1], nxt[2].P, rtol=1e-10, atol=1e-18, err_msg=where)
        # next best view: the same RK4 step doubling to the same endpoint
        assert out.nbv_steps == nbv.iterations, where
        np.testing.assert_allclose(out.view, nbv.position, rtol=0, atol=1e-12, err_msg=where)
        # the flow: the same steps, stop and pose
        assert (out.status, out.iterations, out.accepted, out.success) == (
            res.status, res.iterations, res.extra["accepted"], res.success), where
        np.testing.assert_allclose(out.position, nxt[0], rtol=0, atol=TOL, err_msg=where)
        np.testing.assert_allclose(out.rotation, nxt[1], rtol=0, atol=TOL, err_msg=where)
        assert math.isclose(out.dt, nxt[3], rel_tol=1e-8), where
        assert math.isclose(out.psi, res.psi, rel_tol=1e-8), where
        checked += res.iterations > 0
    assert checked >= len(saved) // 2  # most frames moved the camera: the flow was really compared


@needs_numba
def test_numba_frame_matches_the_composed_frame(olympic_states):
    scn, saved, X = olympic_states
    _compare(scn, saved, X)


@needs_numba
def test_numba_frame_matches_with_the_centroid(olympic_states):
    scn, saved, X = olympic_states
    _compare(scn, saved, X, objective="centroid")


@needs_numba
def test_numba_frame_matches_with_500_targets():
    scn = synthetic_scenario(500)
    saved, X = _states(scn, 6)
    _compare(scn, saved, X)


def _edge_view(spec):
    """The Olympic instance with its view moved toward the right edge of the field of view and a safety
    margin of 0.2 m, which then binds: the flow ends on it after dozens of steps rejected by the margin."""
    hx = fov_bounds(spec.camera, spec.view[2])[0]
    return replace(spec, view=np.array([0.8 * hx, 0.0, spec.view[2]]), margin=0.2)


@needs_numba
@pytest.mark.parametrize("edge, overrides", [
    (False, {}),  # the single-instance stops: balance on (it ends this one)
    (False, {"balance_tol": 0}),  # then the stall stop ends it
    (False, {"max_travel": 1 / 30}),  # the travel cap shortens the last step
    (False, {"max_turn": math.radians(0.5)}),  # the turn cap
    (False, {"balance_tol": 0, "stall_steps": 0, "max_iter": 400}),  # max_iter
    (False, {"step_tol": 0, "max_iter": 500}),  # no error control: Δt grows by GROW up to DT_MAX
    (False, {"floor_factor": 1.5, "balance_tol": 0, "stall_steps": 0}),  # the floor stop
    (True, {}),  # the safety margin rejects steps
])
def test_numba_flow_follows_the_compiled_flow(edge, overrides):
    """The flow kernel alone on the bundled Olympic instance, every stop rule of FlowOptions."""
    _, _, _, spec = olympic_instance()
    if edge:
        spec = _edge_view(spec)
    a = realize_flow(spec, **overrides)
    if edge:
        assert a.min_fov_margin < 1.01 * spec.margin and a.extra["rejected"] > 10  # the margin binds
    b = nf.numba_realize_flow(spec, **overrides)
    assert (b["status"], b["iterations"], b["accepted"]) == (a.status, a.iterations, a.extra["accepted"])
    assert a.iterations > 10
    np.testing.assert_allclose(b["position"], a.position, rtol=0, atol=TOL)
    np.testing.assert_allclose(b["rotation"], a.rotation, rtol=0, atol=TOL)
    assert math.isclose(b["dt"], a.extra["dt"], rel_tol=1e-8)
    assert math.isclose(b["psi_hat"], a.psi_hat, rel_tol=1e-12)


@needs_numba
@pytest.mark.parametrize("tol, travel", [(1e-6, 1 / 30), (1e-7, 1 / 30), (1e-9, 1 / 30), (1e-8, 0.3), (1e-10, 0.3)])
def test_numba_next_best_view_refines_as_the_planner(tol, travel):
    """The next best view kernel alone, with tolerances and travels that need the step doubling's
    refinement (the frames' 1 µm stops at the first pair): the same step counts, the same endpoint."""
    pb, prior, p0, _ = olympic_instance()
    ref = next_best_view(pb.camera, prior.covariance, p0, pb.rotation, travel, tol=tol)
    cam = (pb.camera.focal, pb.camera.baseline, pb.camera.width, pb.camera.pixel_sigma)
    p, steps, ok = nf._next_best_view(cam, np.ascontiguousarray(prior.covariance), np.ascontiguousarray(pb.rotation),
                                      p0, travel, tol, MAX_STEPS)
    assert ok and steps == ref.iterations
    if tol < 1e-7:
        assert steps > 8  # refined beyond the first pair
    np.testing.assert_allclose(p, ref.position, rtol=0, atol=1e-12)


@needs_numba
@pytest.mark.parametrize("name, value", [("shrink", 0.5), ("grow", 1.5), ("step_tol", 2e-4)])
def test_a_wrong_step_rule_is_caught(name, value):
    """The comparison can fail: the kernel with another Δt rule (shrink 0.5 instead of 0.2 after a
    rejected step, grow 1.5 instead of 2 after an accepted one, twice the error tolerance) takes
    other steps to another pose, by far more than the tolerance (on this instance 1e-4 m and more;
    on its travel-limited version, where every rule ends on the same path, still 2e-8 m and 3e-7 in
    the rotation for the shrink)."""
    _, _, _, spec = olympic_instance()
    a = realize_flow(spec)
    o = FlowOptions()
    wrong = np.array(o.stop_vector(), float)
    wrong[nf._S[name]] = value
    cam = (spec.camera.focal, spec.camera.baseline, spec.camera.width, spec.camera.pixel_sigma)
    r, R, code, its, *_ = nf._flow(cam, spec.targets, spec.view, spec.objective, spec.position, spec.rotation,
                                   spec.rho, spec.gain, spec.margin, spec.margin, nf.NO_LIMIT, nf.NO_LIMIT, wrong, o.dt0)
    assert its != a.iterations
    assert float(np.max(np.abs(r - a.position))) > 1e4 * TOL
    assert float(np.max(np.abs(R - a.rotation))) > 1e4 * TOL


def test_without_numba_the_bench_reports_it_skipped(monkeypatch):
    """No numba: the peer says so instead of failing (the bench's entry and the peer's constructor)."""
    monkeypatch.setattr(nf, "numba", None)
    assert not nf.numba_available()
    assert bf._numba_peer(None, "supremum", {}, None, {}, 1) == {"skipped": nf.SKIP_REASON}
    assert nf.SKIP_REASON == "skipped: numba not installed"
    with pytest.raises(ImportError, match="numba"):
        nf.NumbaFrame(olympic_scenario(), "supremum", LOOP.flow, LOOP.nbv_tol)
