"""The paper's planner: its options read from files, and its frame equal to the public, checked calls
(objective, relative next best view, realize_flow / realize_nlp on a RealizationSpec)."""

import re

import numpy as np
import pytest

from mnbv_opt.errors import InputError
from mnbv_opt.io.tomlfile import Table
from mnbv_opt.model.objectives import objective_prior
from mnbv_opt.model.relative import next_best_view
from mnbv_opt.planners import MNBVOptions, MNBVPlanner, make_planner
from mnbv_opt.realize.flow import realize_flow
from mnbv_opt.realize.options import FlowOptions
from mnbv_opt.realize.spec import RealizationSpec

from conftest import planner_frames

FRAMES = planner_frames()[1]


def test_options_from_a_table_with_aliases():
    t = Table({"criterion": "det", "realize": "barrier", "rho": 1e-3, "barrier": {"max_iter": 9}}, "f [planner]")
    o = MNBVOptions.from_table(t)
    assert (o.criterion, o.realization, o.rho, o.flow.max_iter) == ("det", "flow", 1e-3, 9)
    assert o.flow.view_tol == FlowOptions.for_frames().view_tol  # the file changes only what it names
    with pytest.raises(InputError, match="unknown realization 'teleport'"):
        MNBVOptions.from_table(Table({"realization": "teleport"}, "f [planner]"))
    with pytest.raises(InputError, match="not both"):
        MNBVOptions.from_table(Table({"realization": "nlp", "realize": "flow"}, "f [planner]"))
    with pytest.raises(InputError, match="unknown objective"):
        MNBVOptions(objective="best")
    with pytest.raises(InputError, match="planner 'mnbv' takes MNBVOptions"):
        MNBVPlanner(FRAMES[0].camera, FlowOptions())


def test_the_belief_option():
    """``belief`` is read from the table and checked (one line), and only the relative next best view
    uses it: the same objective and prior, the view of next_best_view with that belief."""
    assert MNBVOptions().belief == "stereo"
    assert MNBVOptions.from_table(Table({"belief": "isotropic", "rho": 1e-3}, "f [planner]")).belief == "isotropic"
    for bad, where in ((lambda: MNBVOptions(belief="gaussian"), ""),
                       (lambda: MNBVOptions.from_table(Table({"belief": "gaussian"}, "f [planner]")), "f [planner]: ")):
        with pytest.raises(InputError, match="^" + re.escape(where) + "unknown belief 'gaussian'; expected one of "
                                             "stereo, independent, isotropic$"):
            bad()
    with pytest.raises(InputError, match="f \\[planner\\]: 'belief' must be a string"):
        MNBVOptions.from_table(Table({"belief": 3}, "f [planner]"))
    frame = FRAMES[0]
    views = {}
    for belief in ("stereo", "independent", "isotropic"):
        prior, p_start, views[belief] = make_planner("mnbv", frame.camera, MNBVOptions(belief=belief)).next_view(frame)
        ref = objective_prior("supremum", frame.positions, frame.covariances)
        assert prior.target == ref.target
        np.testing.assert_array_equal(prior.covariance, ref.covariance)
        want = next_best_view(frame.camera, prior.covariance, p_start, frame.rotation, frame.max_travel, "trace",
                              tol=MNBVOptions().nbv_tol, belief=belief).position
        np.testing.assert_array_equal(views[belief], want)
    assert np.linalg.norm(views["independent"] - views["stereo"]) > 1e-4
    assert np.linalg.norm(views["isotropic"] - views["stereo"]) > 1e-4


@pytest.mark.parametrize("objective", ["supremum", "centroid"])
def test_flow_plan_equals_the_public_calls(objective):
    """The planner calls the flow's compiled runner directly; the same frame through the public,
    checked realize_flow on a RealizationSpec gives the same pose bit for bit."""
    o = MNBVOptions(objective=objective)
    for frame in (f for f in FRAMES if f.all_in_view):  # a lost target: the planner masks it, a spec drops it
        plan = make_planner("mnbv", frame.camera, o).plan(frame)
        prior = objective_prior(objective, frame.positions, frame.covariances)
        start = frame.rotation.T @ (prior.position - frame.position)
        view = next_best_view(frame.camera, prior.covariance, start, frame.rotation, frame.max_travel, o.criterion,
                              tol=o.nbv_tol).position
        m = min(frame.margin, 0.5 * frame.slack.min())
        spec = RealizationSpec(frame.camera, frame.position, frame.rotation, frame.positions, prior.position, view,
                               rho=o.rho, gain=o.gain, margin=m)
        ref = realize_flow(spec, o.flow, max_travel=frame.max_travel)
        np.testing.assert_array_equal(plan.position, ref.position)
        np.testing.assert_array_equal(plan.rotation, ref.rotation)
        assert plan.status == ref.status and plan.margin == m and plan.target == prior.target
        assert plan.view_seconds > 0


def test_warm_start_state_lives_in_the_instance():
    frame = FRAMES[0]
    p = make_planner("mnbv", frame.camera, MNBVOptions())
    assert p._dt is None
    p.plan(frame)
    assert p._dt is not None and make_planner("mnbv", frame.camera)._dt is None


def _edge_frame():
    """The first planner frame with target 4's prediction moved 1 cm outside the view (across the
    edge along the camera's x axis) but still kept: a target at the edge moving outward."""
    import dataclasses

    from mnbv_opt.geometry import fov_bounds, fov_slack_min
    from mnbv_opt.model.observe import predicted_guard

    scn, frames = planner_frames(1)
    f = frames[0]
    pred = f.predicted.copy()
    p = (pred.x[4, :3] - f.position) @ f.rotation
    hx = fov_bounds(f.camera, p[2])[0]
    p = np.array([hx + 0.01, 0.0, p[2]])
    pred.x[4, :3] = f.position + f.rotation @ p
    slack, _ = predicted_guard(f.camera, f.position, f.rotation, pred.x[:, :3], pred.P[:, :3, :3])
    assert slack[4] < 0 < slack[:4].min()
    assert fov_slack_min(f.camera, ((pred.x[:, :3] - f.position) @ f.rotation)[4:5])[0] < 0
    return scn, dataclasses.replace(f, predicted=pred, slack=slack, keep=np.ones(5, bool), all_in_view=True)


def test_nlp_brings_back_a_kept_target_predicted_outside_the_view():
    from mnbv_opt.geometry import fov_slack_min

    scn, f = _edge_frame()
    plan = MNBVPlanner(scn.camera, scn.planner_options.with_(realization="nlp", objective="supremum")).plan(f)
    assert plan.status in ("converged", "nlp_clipped")
    s = fov_slack_min(scn.camera, (f.predicted.x[:, :3] - plan.position) @ plan.rotation)
    assert s.min() >= -1e-9  # every kept target back inside the view, target 4 included
    assert np.linalg.norm(plan.position - f.position) <= scn.max_travel + 1e-9


def test_flow_leaves_out_a_kept_target_it_cannot_start_inside():
    scn, f = _edge_frame()
    plan = MNBVPlanner(scn.camera, scn.planner_options.with_(realization="flow", objective="centroid")).plan(f)
    assert plan.status in ("converged", "travel_limit", "max_iter")
    assert np.all(np.isfinite(plan.position)) and np.linalg.norm(plan.position - f.position) <= scn.max_travel + 1e-9


def test_a_failed_warm_nlp_solve_is_repeated_cold(monkeypatch):
    scn, frames = planner_frames(1)
    pl = MNBVPlanner(scn.camera, scn.planner_options.with_(realization="nlp", objective="supremum"))
    pl.plan(frames[0])
    assert pl._warm is not None
    calls = []
    real = MNBVPlanner._nlp_step

    def flaky(self, frame, X, x_o, view, m, s_min, warm):
        calls.append(warm is None)
        if warm is not None:
            return frame.position, frame.rotation, "realization_failed", m, 0, "realization_failed"
        return real(self, frame, X, x_o, view, m, s_min, warm)

    monkeypatch.setattr(MNBVPlanner, "_nlp_step", flaky)
    plan = pl.plan(frames[0])
    assert calls == [False, True] and plan.status in ("converged", "nlp_clipped")


#: a rotation limit that binds on the planner frames: 0.1 degree per frame
TURN = np.radians(0.1)


@pytest.mark.parametrize("objective", ["supremum", "centroid"])
def test_flow_plan_stops_at_the_frames_rotation_limit(objective):
    """The planner hands the frame's rotation limit to the flow: the same pose, bit for bit, as the
    public realize_flow with ``max_turn``, ending at the limit (status and frame end turn_limit)."""
    import dataclasses

    from mnbv_opt.geometry import rotation_angle

    o = MNBVOptions(objective=objective)
    for frame in (dataclasses.replace(f, max_turn=TURN) for f in FRAMES if f.all_in_view):
        plan = make_planner("mnbv", frame.camera, o).plan(frame)
        prior = objective_prior(objective, frame.positions, frame.covariances)
        start = frame.rotation.T @ (prior.position - frame.position)
        view = next_best_view(frame.camera, prior.covariance, start, frame.rotation, frame.max_travel, o.criterion,
                              tol=o.nbv_tol).position
        spec = RealizationSpec(frame.camera, frame.position, frame.rotation, frame.positions, prior.position, view,
                               rho=o.rho, gain=o.gain, margin=min(frame.margin, 0.5 * frame.slack.min()))
        ref = realize_flow(spec, o.flow, max_travel=frame.max_travel, max_turn=TURN)
        np.testing.assert_array_equal(plan.position, ref.position)
        np.testing.assert_array_equal(plan.rotation, ref.rotation)
        assert plan.status == plan.end == ref.status == "turn_limit"
        assert plan.turn_deg == pytest.approx(0.1, rel=1e-12)
        assert rotation_angle(frame.rotation, plan.rotation) <= TURN + 1e-12


@pytest.mark.parametrize("objective", ["supremum", "centroid"])
def test_nlp_plan_ends_at_the_frames_rotation_limit(objective):
    """Bringing back a target predicted outside the view turns the NLP's camera by ~20 degrees; with the
    frame's rotation limit the turn constraint is active at the optimum: the plan turns at most the
    limit, keeps every target, and its frame ends at turn_limit."""
    import dataclasses

    from mnbv_opt.geometry import fov_slack_min, rotation_angle

    scn, f = _edge_frame()
    o = scn.planner_options.with_(realization="nlp", objective=objective)
    free = MNBVPlanner(scn.camera, o).plan(f)
    assert rotation_angle(f.rotation, free.rotation) > 10 * TURN and free.end == "view_reached"
    g = dataclasses.replace(f, max_turn=TURN)
    plan = MNBVPlanner(scn.camera, o).plan(g)
    assert plan.status == "converged" and plan.end == "turn_limit"
    assert TURN * (1 - 1e-4) <= rotation_angle(f.rotation, plan.rotation) <= TURN + 1e-12
    assert fov_slack_min(scn.camera, (f.predicted.x[:, :3] - plan.position) @ plan.rotation).min() >= -1e-9
    assert np.linalg.norm(plan.position - f.position) <= scn.max_travel + 1e-9


def test_nlp_rotation_past_the_limit_by_the_solvers_tolerance_is_clipped(monkeypatch):
    """A pose that turns past the frame's limit by the solver's tolerance is cut back onto it exactly
    (clip_motion), every kept target still in view, and the plan says so (nlp_clipped)."""
    import dataclasses

    from mnbv_opt.geometry import exp_so3, fov_slack_min, log_so3, rotation_angle
    from mnbv_opt.realize import nlp

    real = nlp.realize_nlp

    def overshoot(spec, *a, **kw):
        res = real(spec, *a, **kw)
        w = log_so3(spec.rotation.T @ res.rotation)
        res.rotation = spec.rotation @ exp_so3(w * (1 + 1e-7) * kw["max_turn"] / np.linalg.norm(w))
        return res

    monkeypatch.setattr(nlp, "realize_nlp", overshoot)
    scn, f = _edge_frame()
    g = dataclasses.replace(f, max_turn=TURN)
    plan = MNBVPlanner(scn.camera, scn.planner_options.with_(realization="nlp")).plan(g)
    assert plan.status == plan.end == "nlp_clipped"
    assert rotation_angle(f.rotation, plan.rotation) <= TURN + 1e-12
    assert fov_slack_min(scn.camera, (f.predicted.x[:, :3] - plan.position) @ plan.rotation).min() >= -1e-9


def test_the_nlp_backs_off_when_no_solve_finds_a_pose():
    """A kept target slipped beside the camera (in front of it, but nearer than the stereo pair's
    overlap, z < b f / w): no NLP can start there, so the planner backs off along the optical axis by
    the full travel, the rotation kept — the targets get more room than holding would give."""
    import dataclasses

    import numpy as np

    from mnbv_opt.geometry import fov_slack_min
    from mnbv_opt.model.observe import predicted_guard
    from mnbv_opt.planners import MNBVPlanner

    from conftest import planner_frames

    scn, frames = planner_frames(1)
    f = frames[0]
    r, R = f.position, f.rotation
    pred = f.predicted.copy()
    pred.x.flags.writeable = True
    pred.x[0, :3] = r + 0.05 * R[:, 2] + 0.01 * R[:, 0]  # 5 cm ahead: z < z_min (7 cm)
    slack, _ = predicted_guard(scn.camera, r, R, pred.x[:, :3], pred.P[:, :3, :3])
    keep = np.ones(f.n, bool)
    g = dataclasses.replace(f, predicted=pred, slack=slack, keep=keep, all_in_view=True)
    opts = MNBVPlanner.Options(realization="nlp")
    plan = MNBVPlanner(scn.camera, opts).plan(g)
    np.testing.assert_allclose(plan.position, r - scn.max_travel * R[:, 2], atol=1e-15)
    np.testing.assert_array_equal(plan.rotation, R)
    assert plan.status == "converged" and plan.end == "travel_limit"
    before = fov_slack_min(scn.camera, (pred.x[:, :3] - r) @ R).min()
    after = fov_slack_min(scn.camera, (pred.x[:, :3] - plan.position) @ R).min()
    assert after > before and plan.margin == min(g.margin, after)
