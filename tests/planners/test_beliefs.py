"""The fixed-belief baselines: the paper's planner with another belief of the measurement noise in its
relative next best view only. Their options are the paper's with the belief fixed; their runs keep
every target in view; their filters fuse the loop's true observations (the poses are all that differ)."""

import re
from dataclasses import dataclass

import numpy as np
import pytest

from mnbv_opt.errors import InputError
from mnbv_opt.io.tomlfile import Table
from mnbv_opt.planners import (
    PLANNERS,
    IndependentOptions,
    IndependentPlanner,
    IsotropicOptions,
    IsotropicPlanner,
    MNBVOptions,
    MNBVPlanner,
    Plan,
    Planner,
    make_planner,
)
from mnbv_opt.sim.loop import simulate_run
from mnbv_opt.sim.scenarios import bundled_scenario

from conftest import planner_frames

BASELINES = {"independent": (IndependentPlanner, IndependentOptions), "isotropic": (IsotropicPlanner, IsotropicOptions)}


@pytest.mark.parametrize("kind", sorted(BASELINES))
def test_registered_subclasses_of_the_paper_planner(kind):
    cls, opts = BASELINES[kind]
    assert PLANNERS[kind] is cls and issubclass(cls, MNBVPlanner) and cls.Options is opts
    assert cls.objectives == MNBVPlanner.objectives
    assert opts().belief == kind and isinstance(opts(), MNBVOptions)


@pytest.mark.parametrize("kind", sorted(BASELINES))
def test_options_fix_the_belief_and_take_every_other_key(kind):
    opts = BASELINES[kind][1]
    t = Table({"objective": "centroid", "criterion": "det", "realization": "nlp", "rho": 2e-3, "gain": 0.2,
               "nbv_tol": 1e-7, "frame_stop": "floor", "flow": {"max_iter": 99}, "nlp": {"tol": 1e-9}}, "f [planner]")
    o = opts.from_table(t)
    assert type(o) is opts and o.belief == kind
    got = (o.objective, o.criterion, o.realization, o.rho, o.gain, o.nbv_tol)
    assert got == ("centroid", "det", "nlp", 2e-3, 0.2, 1e-7)
    assert (o.frame_stop, o.flow.max_iter, o.nlp.tol) == ("floor", 99, 1e-9)
    assert opts.from_table(Table({"belief": kind}, "f [planner]")).belief == kind
    assert o.with_(objective="supremum").belief == kind and type(o.with_(rho=1.0)) is opts
    other = "stereo"
    msg = f"planner '{kind}' plans with the belief '{kind}' only, got belief = '{other}'"
    for make, where in ((lambda: opts(belief=other), ""), (lambda: o.with_(belief=other), ""),
                        (lambda: opts.from_table(Table({"belief": other}, "f [planner]")), "f [planner]: ")):
        with pytest.raises(InputError, match="^" + re.escape(where + msg)) as e:
            make()
        assert "\n" not in str(e.value)
    with pytest.raises(InputError, match="unknown objective"):  # the paper's checks still apply
        opts(objective="best")
    with pytest.raises(InputError, match=f"planner '{kind}' takes {opts.__name__}"):
        make_planner(kind, planner_frames(1)[0].camera, MNBVOptions(belief=kind))


@pytest.mark.parametrize("kind", sorted(BASELINES))
def test_the_plan_is_the_paper_planner_with_the_belief(kind):
    """Bit for bit the paper's planner given the same belief; its view differs from the stereo one,
    its objective does not."""
    frames = planner_frames(2)[1]
    for realization in ("flow", "nlp"):
        o = BASELINES[kind][1](realization=realization)
        for frame in frames[:2]:
            a = make_planner(kind, frame.camera, o).plan(frame)
            b = make_planner("mnbv", frame.camera, MNBVOptions(belief=kind, realization=realization)).plan(frame)
            np.testing.assert_array_equal(a.position, b.position)
            np.testing.assert_array_equal(a.rotation, b.rotation)
            assert (a.status, a.margin, a.target) == (b.status, b.margin, b.target)
            prior, _, view = make_planner(kind, frame.camera, o).next_view(frame)
            prior_s, _, view_s = make_planner("mnbv", frame.camera, MNBVOptions()).next_view(frame)
            assert prior.target == prior_s.target and np.linalg.norm(view - view_s) > 1e-4


@dataclass(frozen=True)
class ReplayOptions:
    positions: np.ndarray
    rotations: np.ndarray


class Replay(Planner):
    """Moves the camera along recorded poses (frame k plans the pose of frame k + 1)."""

    name = "test-replay"
    Options = ReplayOptions

    def plan(self, frame):
        o = self.options
        return Plan(position=o.positions[frame.k + 1].copy(), rotation=o.rotations[frame.k + 1].copy(),
                    status="converged", margin=frame.margin)


def _same_filters(a, b):
    np.testing.assert_array_equal(a.camera_position, b.camera_position)
    np.testing.assert_array_equal(a.camera_rotation, b.camera_rotation)
    for k in ("estimate", "trace", "error", "observed"):
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k), err_msg=k)


@pytest.mark.parametrize("kind", sorted(BASELINES))
def test_a_short_run_keeps_every_target_in_view_and_the_true_filter(kind):
    """10 frames of the Olympic scenario: no field-of-view violation; the poses differ from the paper's
    planner's; and the filters are a function of the poses alone: replaying the run's poses (with no
    belief at all) gives the same estimates and covariances bit for bit, as does replaying the stereo
    run's poses give the stereo run's."""
    scn = bundled_scenario("olympic_rings")
    cls, opts = BASELINES[kind]
    run = simulate_run(scn, "supremum", 0, frames=10, planner=(kind, opts()))
    stereo = simulate_run(scn, "supremum", 0, frames=10, planner=("mnbv", MNBVOptions()))
    assert run.fov_violations == 0 and stereo.fov_violations == 0
    assert np.all(np.isfinite(run.error)) and (run.margin[:-1] > 0).all()
    np.testing.assert_array_equal(run.camera_position[0], stereo.camera_position[0])  # the same start
    assert np.abs(run.camera_position[1:] - stereo.camera_position[1:]).max() > 1e-3
    assert np.abs(run.trace[1:] - stereo.trace[1:]).max() > 0
    for rr in (run, stereo):
        replay = simulate_run(scn, "supremum", 0, frames=10,
                              planner=(Replay, ReplayOptions(rr.camera_position, rr.camera_rotation)))
        _same_filters(replay, rr)
