"""The contract every realization and every registered planner must pass.

A returned pose is a rotation to 1e-10 (RᵀR = I, det R = 1); every target that must stay in view is
inside the signed field of view (14) with the margin the method reports; the camera moves at most
the travel limit and turns at most the rotation limit; and the same inputs (and seed) give the same
answer (deterministic). A new planner is added
to this test by registering it: the parametrization reads the registry.
"""

import dataclasses

import numpy as np
import pytest

from mnbv_opt.geometry import fov_slack_min, rotation_angle
from mnbv_opt.io.instances import random_problem
from mnbv_opt.model.relative import next_best_view
from mnbv_opt.planners import PLAN_STATUSES, PLANNERS, make_planner
from mnbv_opt.planners.base import FAILURE_STATUSES
from mnbv_opt.planners.mnbv import MNBVPlanner
from mnbv_opt.realize.flow import realize_flow
from mnbv_opt.realize.nlp import realize_nlp

from conftest import planner_frames

ROT_TOL = 1e-10
TRAVEL = 1 / 30


def assert_pose(r, R, camera, targets, margin, r0, travel, strict):
    assert np.all(np.isfinite(r)) and np.all(np.isfinite(R))
    assert np.abs(R.T @ R - np.eye(3)).max() <= ROT_TOL
    assert abs(np.linalg.det(R) - 1.0) <= ROT_TOL
    slack = fov_slack_min(camera, (targets - r) @ R)
    if strict:
        assert slack.min() > margin
    else:  # an interior-point solution satisfies its constraints to the solver's tolerance
        assert slack.min() >= margin - 1e-9
    assert np.linalg.norm(r - r0) <= travel + 1e-9


# ------------------------------------------------------------------------------- realizations
REALIZATIONS = {"flow": realize_flow, "nlp": realize_nlp}


def _specs():
    """Random instances, half with a binding field of view, with a 1 cm safety margin."""
    rng = np.random.default_rng(7)
    out = []
    for i in range(6):
        p = random_problem(rng, kind="easy" if i % 2 == 0 else "binding")
        prior = p.prior()
        start = p.rotation.T @ (prior.position - p.position)
        nbv = next_best_view(p.camera, prior.covariance, start, p.rotation, p.max_travel, p.criterion)
        out.append(dataclasses.replace(p.realization_spec(nbv.position, prior.position), margin=0.01))
    return out


SPECS = _specs()


@pytest.mark.parametrize("method", sorted(REALIZATIONS))
@pytest.mark.parametrize("k", range(len(SPECS)))
def test_realization_contract(method, k):
    spec = SPECS[k]
    realize = REALIZATIONS[method]
    a = realize(spec, max_travel=TRAVEL)
    assert a.success, a.message
    assert_pose(a.position, a.rotation, spec.camera, spec.targets, spec.margin, spec.position, TRAVEL,
                strict=method == "flow")
    b = realize(spec, max_travel=TRAVEL)
    np.testing.assert_array_equal(a.position, b.position)
    np.testing.assert_array_equal(a.rotation, b.rotation)


# ------------------------------------------------------------------------------------ planners
SCN, FRAMES = planner_frames()
#: options that keep a planner's contract test quick (the horizon planner's default N = 10 takes a
#: minute to build and solve on the virtual machine; N = 2 exercises the same code: the shift, the chain)
QUICK = {"horizon": {"steps": 2}}
VARIANTS = [(kind, QUICK.get(kind, {})) for kind in sorted(PLANNERS) if kind != "mnbv"]
VARIANTS += [("horizon", {"steps": 2, "objective": o}) for o in ("mean", "centroid")]
VARIANTS += [("direct", {"objective": o}) for o in ("mean", "centroid")]
VARIANTS += [("mnbv", {"realization": r, "objective": o}) for r in ("flow", "nlp") for o in ("supremum", "centroid")]
# the paper's planner's subclasses (another belief, ...): their other realization too
VARIANTS += [(kind, {"realization": "nlp"}) for kind, cls in sorted(PLANNERS.items())
             if kind != "mnbv" and issubclass(cls, MNBVPlanner) and cls.Options().realization != "nlp"]


@pytest.mark.parametrize("kind, changes", VARIANTS, ids=[f"{k}-{'-'.join(map(str, c.values()))}" for k, c in VARIANTS])
def test_planner_contract(kind, changes):
    """On frames as the loop builds them — every target in view, a lost target, a safety margin the
    current pose violates — and read-only: a proper rotation, every kept target in view with at
    least the margin a planner may fall back to (the frame's, or half the smallest current slack
    when the pose already violates it), the travel limit, the same answer twice."""
    cls = PLANNERS[kind]
    options = dataclasses.replace(cls.Options(), **changes) if changes else cls.Options()
    for frame in FRAMES:
        a = _planner(kind, frame, options).plan(frame)
        assert a.status in PLAN_STATUSES
        assert a.status not in FAILURE_STATUSES, a
        s_min = float(frame.slack[frame.keep].min())
        floor = min(frame.margin, 0.5 * s_min)
        assert floor - 1e-15 <= a.margin <= frame.margin + 1e-15
        assert_pose(a.position, a.rotation, frame.camera, frame.positions[frame.keep], floor, frame.position,
                    frame.max_travel, strict=getattr(options, "realization", None) == "flow")
        b = _planner(kind, frame, options).plan(frame)  # a fresh planner: no warm start
        np.testing.assert_array_equal(a.position, b.position)
        np.testing.assert_array_equal(a.rotation, b.rotation)
        assert a.status == b.status


def _planner(kind, frame, options, seed=0):
    pl = make_planner(kind, frame.camera, options)
    pl.reset(np.random.SeedSequence(seed))
    return pl


#: a rotation limit that binds: 0.1 degree per frame (the looks at the start and the paper's flow turn
#: by more); the paper's NLP realizes these frames' views turning by 0.01-0.3 degrees, so 0.01 for it
TURN = np.radians(0.1)
TURN_VARIANTS = [(kind, QUICK.get(kind, {}), TURN) for kind in sorted(PLANNERS) if kind != "mnbv"]
TURN_VARIANTS += [("mnbv", {"realization": r, "objective": o}, TURN if r == "flow" else TURN / 10)
                  for r in ("flow", "nlp") for o in ("supremum", "centroid")]


@pytest.mark.parametrize("kind, changes, turn", TURN_VARIANTS,
                         ids=[f"{k}-{'-'.join(map(str, c.values()))}" for k, c, _ in TURN_VARIANTS])
def test_planner_turns_at_most_the_rotation_limit(kind, changes, turn):
    """With a rotation limit the plan turns at most that far and is still a pose of the contract: a
    proper rotation, every kept target in view with the margin a planner may fall back to, within
    the travel limit."""
    cls = PLANNERS[kind]
    options = dataclasses.replace(cls.Options(), **changes) if changes else cls.Options()
    turned = []
    for frame in FRAMES:
        f = dataclasses.replace(frame, max_turn=turn)
        a = _planner(kind, f, options).plan(f)
        free = _planner(kind, frame, options).plan(frame)
        turned.append(rotation_angle(frame.rotation, free.rotation))
        assert a.status in PLAN_STATUSES and a.status not in FAILURE_STATUSES, a
        assert rotation_angle(f.rotation, a.rotation) <= turn + 1e-12
        floor = min(frame.margin, 0.5 * float(frame.slack[frame.keep].min()))
        assert_pose(a.position, a.rotation, frame.camera, frame.positions[frame.keep], floor, frame.position,
                    frame.max_travel, strict=changes.get("realization") == "flow")
    assert max(turned) > turn  # the limit did bind somewhere


@pytest.mark.parametrize("kind", sorted(PLANNERS))
def test_a_planner_with_a_seed_is_reproducible(kind):
    """The loop's reset seed fixes a planner's answer (a planner without randomness ignores it)."""
    frame = FRAMES[0]
    options = dataclasses.replace(PLANNERS[kind].Options(), **QUICK.get(kind, {}))
    a = _planner(kind, frame, options, seed=3).plan(frame)
    b = _planner(kind, frame, options, seed=3).plan(frame)
    np.testing.assert_array_equal(a.position, b.position)
    np.testing.assert_array_equal(a.rotation, b.rotation)


def test_the_cli_reads_the_registry():
    from mnbv_opt.cli.app import build_parser

    assert build_parser().parse_args(["simulate", "olympic_rings", "--planner", "mnbv"]).planner == "mnbv"
    with pytest.raises(Exception, match="invalid choice"):
        build_parser().parse_args(["simulate", "olympic_rings", "--planner", "teleport"])
