"""The rule-based baselines (orbit, approach, random) behind the planner interface: each does what
its rule says, keeps the targets in view, and respects the motion limits in the loop."""

import dataclasses

import numpy as np
import pytest

from mnbv_opt.errors import InputError
from mnbv_opt.planners import PLANNERS, ApproachPlanner, OrbitPlanner, RandomPlanner
from mnbv_opt.planners.looking import slack_of
from mnbv_opt.sim.loop import simulate_run
from mnbv_opt.sim.scenarios import bundled_scenario

from conftest import planner_frames

SCN, FRAMES = planner_frames(3)


def _centroid(f):
    return f.positions[f.kept_inside].mean(axis=0)


def test_orbit_moves_the_full_travel_on_the_sphere_of_the_start_range():
    f = FRAMES[0]
    pl = OrbitPlanner(SCN.camera)
    plan = pl.plan(f)
    c = _centroid(f)
    d0 = np.linalg.norm(f.position - c)
    assert np.linalg.norm(plan.position - c) == pytest.approx(d0, rel=1e-12)
    assert np.linalg.norm(plan.position - f.position) == pytest.approx(f.max_travel, rel=1e-3)
    # along the image's +x (ccw) and -x (cw)
    assert (plan.position - f.position) @ f.rotation[:, 0] > 0
    cw = OrbitPlanner(SCN.camera, OrbitPlanner.Options(direction="cw")).plan(f)
    assert (cw.position - f.position) @ f.rotation[:, 0] < 0
    assert plan.rotation[:, 2] == pytest.approx((c - plan.position) / np.linalg.norm(c - plan.position), abs=1e-12)


def test_approach_closes_in_while_the_margin_holds_and_stops_where_it_would_not():
    f = FRAMES[0]
    c = _centroid(f)
    plan = ApproachPlanner(SCN.camera).plan(f)
    # far from the targets with room in the view: the full travel toward the centroid
    step = plan.position - f.position
    assert np.linalg.norm(step) == pytest.approx(f.max_travel, rel=1e-9)
    assert step @ (c - f.position) > 0 and plan.end == "travel_limit"
    # a margin that the full step would violate: a shorter (or backward) step that keeps it
    X = f.positions[f.kept_inside]
    s_full = slack_of(SCN.camera, X, plan.position, plan.rotation)
    tight = dataclasses.replace(f, margin=s_full + 0.002)
    p2 = ApproachPlanner(SCN.camera).plan(tight)
    assert slack_of(SCN.camera, X, p2.position, p2.rotation) >= tight.margin
    assert np.linalg.norm(p2.position - c) > np.linalg.norm(plan.position - c)


def test_approach_in_the_loop_ends_closer_than_it_starts_and_keeps_the_targets():
    scn = bundled_scenario("olympic_rings")
    rr = simulate_run(scn, "approach", 0, frames=90, planner=("approach", ApproachPlanner.Options()))
    c = scn.truth(90).mean(axis=1)
    d = np.linalg.norm(rr.camera_position - c, axis=1)
    assert d[-1] < d[0] - 0.3 and rr.fov_violations == 0
    assert (rr.fov_slack[1:].min(axis=1) > 0).all()


def test_random_moves_the_full_travel_and_follows_its_seed():
    f = FRAMES[0]

    def plan(seed):
        pl = RandomPlanner(SCN.camera)
        pl.reset(np.random.SeedSequence(seed))
        return pl.plan(f)

    a, b, other = plan(5), plan(5), plan(6)
    np.testing.assert_array_equal(a.position, b.position)
    assert not np.array_equal(a.position, other.position)
    assert np.linalg.norm(a.position - f.position) == pytest.approx(f.max_travel, rel=1e-12)


def test_random_runs_use_their_own_streams_and_the_same_starts():
    scn = bundled_scenario("olympic_rings")
    opts = RandomPlanner.Options()
    r0, r0b, r1 = (simulate_run(scn, "random", i, frames=6, planner=("random", opts)) for i in (0, 0, 1))
    np.testing.assert_array_equal(r0.camera_position, r0b.camera_position)
    assert not np.array_equal(r0.camera_position[1:], r1.camera_position[1:])
    # common random numbers: the same start as any other planner's run 0
    st = simulate_run(scn, "static", 0, frames=2, planner=("static", PLANNERS["static"].Options()))
    np.testing.assert_array_equal(r0.camera_position[0], st.camera_position[0])


@pytest.mark.parametrize("kind", ["orbit", "approach", "random", "static"])
def test_baselines_respect_the_scenarios_motion_limits(kind):
    scn = bundled_scenario("olympic_rings", {"camera.angular_speed": 15.0})
    rr = simulate_run(scn, kind, 0, frames=40, planner=(kind, PLANNERS[kind].Options()))
    assert rr.fov_violations == 0
    assert rr.travel.max() <= scn.max_travel * (1 + 1e-12)
    assert rr.turn_deg.max() <= 15.0 / scn.fps + 1e-9


@pytest.mark.parametrize("kind, table, match", [
    ("orbit", {"direction": "up"}, "direction"),
    ("approach", {"steps": 0}, "steps"),
    ("random", {"tries": 1.5}, "tries"),
    ("random", {"seed": 3}, "seed"),
])
def test_bad_options_are_one_line_errors(kind, table, match):
    from mnbv_opt.io.tomlfile import Table

    with pytest.raises(InputError, match=match) as e:
        PLANNERS[kind].Options.from_table(Table(table, "[planner]"))
    assert "\n" not in str(e.value)
