"""The hybrid system of the paper, frame after frame.

One frame k (time ``t_k = k / fps``), camera at ``(r_k, R_k)``:

1. **Observe** (:func:`~mnbv_opt.model.observe.observe`). Every true target ``x_i(t_k)`` is taken to
   the camera frame. A target outside the TRUE signed field of view (14) is not observed: that
   target-frame counts as a field-of-view violation and its filter only predicts. The others are
   projected into both images, rounded to whole pixels and triangulated (1); the observation has
   the covariance ``Σ = R_k J Q Jᵀ R_kᵀ`` (9), J at the observed (rounded) pixels.
2. **Filter.** Frame 0 initializes the filters (:func:`~mnbv_opt.model.filter.initialize`, velocity and
   acceleration zero with the scenario's ``velocity_std``, ``acceleration_std``); later frames update
   them (3c)-(3e), only the observed targets. The updated estimates and covariance traces
   ``tr(H U_{k|k} Hᵀ)`` are recorded (the errors ``‖x̂_{k|k} - x_k‖`` after the loop). Then all
   filters predict to frame k+1 (3a)-(3b); update and prediction of all targets are one compiled
   call (:func:`~mnbv_opt.model.filter.filter_bank`).
3. **Plan.** The predicted targets' smallest signed slacks at the current pose and the safety margin
   ``m = margin_sigmas · max_i sqrt(λ_max(H U_{i,k+1|k} Hᵀ)) + margin_floor`` over the targets still
   in view (:func:`safety_margin`) go to the run's planner as a :class:`~mnbv_opt.planners.base.Frame`;
   its :class:`~mnbv_opt.planners.base.Plan` is the pose ``(r_{k+1}, R_{k+1})``. The paper's planner
   (:mod:`mnbv_opt.planners.mnbv`) picks the objective, the relative next best view and realizes it.
   The targets observed at this frame are kept, also one whose prediction already lies outside the
   current view (a target at the edge, moving outward): the plan must bring it back. A target not
   observed is lost (its filter keeps predicting); with none kept nothing is planned and the pose is
   kept. Per frame the run records
   the plan's status, how its motion ended (:data:`~mnbv_opt.planners.base.FRAME_ENDS`: the view
   reached, ψ at the barrier's floor, the travel limit, ...), the camera's path length and the
   rotation angle along it (the flow's steps; for other realizations the straight line and the
   angle of ``R_kᵀ R_{k+1}``).

The camera's start: a uniformly random point of the scenario's start sphere, oriented toward the
targets' centroid (:func:`~mnbv_opt.geometry.look_at_rotation`); a start that does not see every
target with ``start.min_slack`` to spare is resampled (the number of tries is recorded).

Randomness: the start (the observations are deterministic roundings) and, for a planner that draws
random numbers, its own stream. Run ``i`` draws the start from ``np.random.SeedSequence(seed,
spawn_key=(i,))`` — the i-th child of ``SeedSequence(seed).spawn`` — and hands the planner
``SeedSequence(seed, spawn_key=(i, 1))`` (:meth:`~mnbv_opt.planners.base.Planner.reset`), so results
do not depend on how runs are spread over workers, and every planner and objective sees the same
truths and starts (common random numbers; the observations are the same deterministic rounding,
at each planner's own poses).

Motion limits: the plan's pose may be at most ``max_travel = speed / fps`` from the current one and
turn at most ``max_turn = angular_speed / fps`` (none by default); the run records the travel and
the rotation of every frame, so a planner that exceeds them shows it.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from mnbv_opt.errors import InputError, SolverError
from mnbv_opt.geometry import fov_slack_min, look_at_rotation, rotation_angle
from mnbv_opt.model.filter import filter_bank, initialize, predict
from mnbv_opt.model.observe import observe, predicted_guard
from mnbv_opt.planners.base import END_OF_STATUS, FRAME_END_CODE, STATUS_CODE, Frame, make_planner, planner_class, vary
from mnbv_opt.sim.scenarios import Scenario

#: the per-frame time split recorded in :attr:`RunResult.stage_seconds`: observation, filter, the
#: planner's choice of a view (its ``view_seconds``) and the rest of the plan (the realization)
STAGES = ("observe", "filter", "plan", "realize")
_LAST, _NO_TARGET, _FAILED = (STATUS_CODE[s] for s in ("last_frame", "no_target_in_view", "realization_failed"))
#: the planner's random stream of run i: ``SeedSequence(seed, spawn_key=(i, 1))`` (the start's is ``(i,)``)
PLANNER_STREAM = 1
_END_LAST, _END_NO_TARGET, _END_FAILED = (FRAME_END_CODE[s] for s in ("last_frame", "no_target_in_view",
                                                                       "realization_failed"))


def safety_margin(scn: Scenario, pos_cov: np.ndarray) -> float:
    """The loop's safety margin for predicted position covariances C (n, 3, 3):
    ``margin_sigmas · max_i sqrt(λ_max(C_i)) + margin_floor`` (:meth:`Scenario.safety_margin`)."""
    return scn.safety_margin(float(np.linalg.eigvalsh(pos_cov)[:, -1].max()))


def start_view(scn: Scenario, r: np.ndarray, X0: np.ndarray, c: np.ndarray | None = None):
    """The start rule's view from the camera position ``r``: the rotation looking at ``c``, the
    centroid of the targets X0 (n, 3) (:func:`~mnbv_opt.geometry.look_at_rotation`), and the smallest
    signed slack of (14) of the targets there (m); returns ``(R, slack)``."""
    R = look_at_rotation(r, X0.mean(axis=0) if c is None else c)
    return R, float(fov_slack_min(scn.camera, (X0 - r) @ R).min())


def sample_start(scn: Scenario, rng: np.random.Generator, X0: np.ndarray):
    """A start pose on the scenario's sphere, looking at the centroid of X0, seeing every target with
    ``start_min_slack`` to spare (:func:`start_view`); returns ``(r, R, tries)``."""
    c = X0.mean(axis=0)
    for tries in range(1, scn.start_max_tries + 1):
        u = rng.normal(size=3)
        nu = np.linalg.norm(u)
        if nu == 0:
            continue
        r = scn.start_center + scn.start_radius * u / nu
        if np.linalg.norm(c - r) == 0:
            continue
        R, slack = start_view(scn, r, X0, c)
        if slack >= scn.start_min_slack:
            return r, R, tries
    raise InputError(
        f"{scn.source}: no start on the sphere of radius {scn.start_radius} m sees every target with "
        f"{scn.start_min_slack} m to spare after {scn.start_max_tries} tries (enlarge [start] radius)"
    )


@dataclass
class RunResult:
    """One simulated run. Arrays are per frame (F) and per target (n)."""

    objective: str
    run: int
    error: np.ndarray  # (F, n) ‖x̂_{k|k} - x_k‖, m
    trace: np.ndarray  # (F, n) tr(H U_{k|k} Hᵀ), m²
    estimate: np.ndarray  # (F, n, 3) x̂_{k|k}, m
    camera_position: np.ndarray  # (F, 3) r_k
    camera_rotation: np.ndarray  # (F, 3, 3) R_k
    observed: np.ndarray  # (F, n) bool
    fov_slack: np.ndarray  # (F, n) smallest true signed slack of (14), m
    margin: np.ndarray  # (F,) safety margin the plan kept for frame k -> k+1, m (0: none)
    status: np.ndarray  # (F,) the plan's status, an index into PLAN_STATUSES
    travel: np.ndarray  # (F,) ‖r_{k+1} - r_k‖, m
    start_tries: int
    seconds: float
    stage_seconds: np.ndarray = field(default_factory=lambda: np.zeros(len(STAGES)))
    # (None in runs saved before they were recorded)
    frame_end: np.ndarray | None = None  # (F,) how the frame's motion ended, an index into FRAME_ENDS
    path_length: np.ndarray | None = None  # (F,) the camera's path k -> k+1 (the flow's steps; else ‖r_{k+1} - r_k‖), m
    turn_deg: np.ndarray | None = None  # (F,) the rotation angle along it (the flow's steps; else of R_kᵀ R_{k+1}), deg

    @property
    def fov_violations(self) -> int:
        return int((~self.observed).sum())


def simulate_run(
    scn: Scenario,
    objective: str,
    run: int,
    *,
    seed: int | None = None,
    realization: str | None = None,
    frames: int | None = None,
    truth: np.ndarray | None = None,
    planner=None,
    stop=None,
    realize: str | None = None,
) -> RunResult:
    """Simulate run number ``run`` of ``scn`` with ``objective`` (for a planner without objectives,
    only the run's label); see the module docstring.

    ``seed`` (default ``scn.seed``), ``realization`` (``"flow"`` | ``"nlp"``, for the paper's planner;
    default the scenario's) and ``frames`` (default ``scn.frames``) override the scenario; ``truth``
    (frames, n, 3) replaces the scenario's trajectories (used by tests to force a target out of
    view); ``planner`` a ``(kind, options)`` pair replaces the scenario's planner (``kind`` a registered
    name or a :class:`~mnbv_opt.planners.base.Planner` subclass); ``stop``: an object with ``is_set()``
    (a ``threading.Event``) checked every frame — when set, the run ends with ``KeyboardInterrupt``.

    A plan whose pose is not finite is not taken: the camera keeps its pose and the frame's status
    is ``realization_failed`` (no NaN reaches the outputs).
    """
    if realize is not None:  # the keyword of earlier versions
        realization = realize if realization is None else realization
    if planner is None:
        # a planner without objectives takes ``objective`` as the run's label only
        aim = objective if planner_class(scn.planner).objectives else None
        kind, options = scn.planner, vary(scn.planner, scn.planner_options, aim, realization)
    else:
        kind, options = planner
    seed = scn.seed if seed is None else int(seed)
    X = scn.truth(frames) if truth is None else np.asarray(truth, float)
    F, n = X.shape[0], X.shape[1]
    cam, model = scn.camera, scn.motion_model
    bank = filter_bank(model, n)
    travel_limit, turn_limit = scn.max_travel, scn.max_turn
    pl = kind(cam, options) if isinstance(kind, type) else make_planner(kind, cam, options)

    t_run = time.perf_counter()
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(int(run),)))
    pl.reset(np.random.SeedSequence(seed, spawn_key=(int(run), PLANNER_STREAM)))
    r, R, tries = sample_start(scn, rng, X[0])

    out = RunResult(
        objective=objective,
        run=int(run),
        error=np.zeros((F, n)),
        trace=np.zeros((F, n)),
        estimate=np.zeros((F, n, 3)),
        camera_position=np.zeros((F, 3)),
        camera_rotation=np.zeros((F, 3, 3)),
        observed=np.zeros((F, n), bool),
        fov_slack=np.zeros((F, n)),
        margin=np.zeros(F),
        status=np.full(F, _LAST, np.int8),
        travel=np.zeros(F),
        start_tries=tries,
        seconds=0.0,
        frame_end=np.full(F, _END_LAST, np.int8),
        path_length=np.zeros(F),
        turn_deg=np.zeros(F),
    )
    st = out.stage_seconds
    filt = None
    clock = time.perf_counter
    for k in range(F):
        if stop is not None and stop.is_set():
            raise KeyboardInterrupt
        t0 = clock()
        out.camera_position[k] = r
        out.camera_rotation[k] = R
        y, S, vis, slack = observe(cam, r, R, X[k])
        out.observed[k] = vis
        out.fov_slack[k] = slack
        t1 = clock()
        if filt is None:
            if not vis.all():  # sample_start sees every target; a custom truth, or a disparity that rounds to 0
                raise InputError(f"run {run}: targets {np.flatnonzero(~vis).tolist()} are not seen at the first frame "
                                 "(outside the view, or too far for a whole pixel of disparity)")
            upd = initialize(y, S, scn.velocity_std, scn.acceleration_std)
            pred = predict(upd, model) if k < F - 1 else None
        else:
            # update (3c)-(3e) of the observed targets (the others keep their prediction) and
            # predict (3a)-(3b), all targets in one compiled call
            upd, pred = bank.step(filt, y, S, vis)
        out.estimate[k] = upd.x[:, :3]  # the errors ‖x̂ - x‖ are computed after the loop
        Pu = upd.P
        out.trace[k] = Pu[:, 0, 0] + Pu[:, 1, 1] + Pu[:, 2, 2]
        if k == F - 1:
            st[0] += t1 - t0
            st[1] += clock() - t1
            break
        filt = pred
        t2 = clock()

        # plan: the predicted targets in view, the safety margin over them, then the planner
        slack_now, lam_all = predicted_guard(cam, r, R, filt.x[:, :3], filt.P[:, :3, :3])
        # the targets observed now are kept (their predictions are fresh), even one whose prediction
        # already lies outside the current view (a target at the edge moving outward): the plan
        # brings it back; a target not observed is lost
        keep = vis.copy()
        every = bool(keep.all())
        view_s = 0.0
        path = turn = math.nan
        if not (every or keep.any()):
            code, end, r_new, R_new = _NO_TARGET, _END_NO_TARGET, r, R
        else:
            lam = float(lam_all.max() if every else lam_all[keep].max())
            frame = Frame(k=k, camera=cam, position=r, rotation=R, predicted=filt, motion=model,
                          max_travel=travel_limit, margin=scn.safety_margin(lam), slack=slack_now, keep=keep,
                          all_in_view=every, max_turn=turn_limit)
            try:
                plan = pl.plan(frame)
            except (SolverError, ArithmeticError, np.linalg.LinAlgError):
                plan = pl.hold(frame, "realization_failed")
            code = STATUS_CODE.get(plan.status)
            if code is None:
                raise SolverError(f"planner {pl.name!r} returned the status {plan.status!r}, which is not one of "
                                  f"{', '.join(STATUS_CODE)}")
            end = FRAME_END_CODE.get(END_OF_STATUS[plan.status] if plan.end is None else plan.end)
            if end is None:
                raise SolverError(f"planner {pl.name!r} returned the frame end {plan.end!r}, which is not one of "
                                  f"{', '.join(FRAME_END_CODE)}")
            r_new, R_new, view_s = plan.position, plan.rotation, plan.view_seconds
            path, turn = plan.path_length, plan.turn_deg
            if plan.margin == plan.margin:  # not nan: a realization was attempted with this margin
                out.margin[k] = plan.margin
            r_new, R_new = np.asarray(r_new, float), np.asarray(R_new, float)
            if not all(map(math.isfinite, r_new.tolist() + R_new.ravel().tolist())):
                code, end, r_new, R_new, path, turn = _FAILED, _END_FAILED, r, R, math.nan, math.nan
        out.status[k] = code
        out.frame_end[k] = end
        dr = r_new - r
        out.travel[k] = math.sqrt(dr @ dr)  # = np.linalg.norm(dr), without its dispatch
        # the path and rotation the planner reports (the flow's steps), else the straight line and the geodesic
        out.path_length[k] = out.travel[k] if path != path else path
        out.turn_deg[k] = math.degrees(rotation_angle(R, R_new)) if turn != turn else turn
        r, R = np.asarray(r_new, float).copy(), np.asarray(R_new, float).copy()
        t4 = clock()
        st += (t1 - t0, t2 - t1, view_s, t4 - t2 - view_s)
    E = out.estimate - X[:F]
    out.error[:] = np.sqrt(np.einsum("kij,kij->ki", E, E))
    out.seconds = time.perf_counter() - t_run
    return out


__all__ = ["simulate_run", "RunResult", "sample_start", "safety_margin", "STAGES"]
