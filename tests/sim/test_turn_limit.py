"""The paper's planner under a rotation limit in the loop (``camera.angular_speed``): both
realizations keep every target in view and turn at most the frame's limit, the summaries count the
frames that ended at it, and a limit never reached changes nothing, bit for bit."""

import math

import numpy as np
import pytest

from mnbv_opt.planners.base import FRAME_END_CODE, FRAME_ENDS
from mnbv_opt.sim.loop import simulate_run
from mnbv_opt.sim.montecarlo import run_study
from mnbv_opt.sim.results import summarize
from mnbv_opt.sim.scenarios import load_scenario

FRAMES = 20


@pytest.mark.parametrize("realization, speed", [("flow", 30.0), ("nlp", 30.0), ("flow", 3.0)])
def test_the_rotation_limit_holds_in_the_loop(realization, speed):
    """A degree a frame (30 deg/s at 30 fps) binds the NLP, which turns the camera by up to ~7 degrees a
    frame without it, not the flow (under a degree in these frames); a tenth of a degree binds both."""
    free = simulate_run(load_scenario("olympic_rings"), "supremum", 0, realization=realization, frames=FRAMES)
    scn = load_scenario("olympic_rings", {"camera.angular_speed": speed})
    limit_deg = speed / scn.fps
    assert scn.max_turn == pytest.approx(math.radians(limit_deg), rel=1e-15)
    st = run_study(scn, objectives=("supremum",), runs=1, frames=FRAMES, realization=realization, workers=1,
                   progress=False)
    rr = st.runs["supremum"][0]
    assert (~rr.observed).sum() == 0  # no field-of-view violation
    assert rr.turn_deg.max() <= limit_deg + 1e-9
    # the rotation actually made between frames, from the recorded poses
    R = rr.camera_rotation
    c = (np.einsum("fij,fij->f", R[:-1], R[1:]) - 1) / 2
    assert np.degrees(np.arccos(np.clip(c, -1, 1))).max() <= limit_deg + 1e-9
    ends = summarize(st)["objectives"]["supremum"]["frame_ends"]
    assert set(ends) == set(FRAME_ENDS) and sum(ends.values()) == FRAMES
    assert ends["turn_limit"] == (rr.frame_end == FRAME_END_CODE["turn_limit"]).sum()
    binds = free.turn_deg.max() > limit_deg
    assert binds == (realization == "nlp" or speed < 30.0)
    if binds:
        assert ends["turn_limit"] > 0
    else:
        np.testing.assert_array_equal(rr.camera_rotation, free.camera_rotation)


@pytest.mark.parametrize("realization", ["flow", "nlp"])
def test_a_rotation_limit_never_reached_changes_nothing(realization):
    """1e5 deg/s (58 rad a frame): the flow's budget is a number it never reaches, the NLP's is at
    least π (no row); the runs equal the runs without a limit, array for array."""
    free = simulate_run(load_scenario("olympic_rings"), "centroid", 0, realization=realization, frames=10)
    scn = load_scenario("olympic_rings", {"camera.angular_speed": 1e5})
    assert 3.5 < scn.max_turn < 1e3
    huge = simulate_run(scn, "centroid", 0, realization=realization, frames=10)
    for k in ("camera_position", "camera_rotation", "error", "trace", "margin", "status", "frame_end",
              "path_length", "turn_deg"):
        np.testing.assert_array_equal(getattr(free, k), getattr(huge, k), err_msg=k)
