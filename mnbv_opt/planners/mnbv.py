"""The paper's planner: objective → relative next best view → realization in the world frame.

Each frame (Freundlich, Mordohai and Zavlanos, IEEE CDC 2013, Sections III-IV):

1. **Objective.** Supremum (5) or centroid (6) from the predicted targets: the prior covariance A
   and the world point ``x̂_o`` the view is planned for.
2. **Relative next best view** (10)-(12) from ``p_start = R_kᵀ (x̂_o - r_k)`` along a path of length
   ``max_travel`` (:func:`~mnbv_opt.model.relative.next_best_view`, A rotated by ``R_k``), with the
   measurement covariance Σ(p) of ``options.belief`` (the true stereo model unless a baseline of
   :mod:`mnbv_opt.planners.beliefs` believes otherwise; the only stage that uses it).
3. **Realization** of the view ``p_o`` keeping every kept target in view with the frame's safety
   margin m: by the paper's barrier gradient flow (default) with the frame's travel limit, until
   the view is realized or the travel is spent (:meth:`FlowOptions.for_frames
   <mnbv_opt.realize.options.FlowOptions.for_frames>`; "realized" as the frame stop says,
   :data:`~mnbv_opt.realize.options.FRAME_STOPS`: ψ below 1 mm² by default, or ψ within a factor of
   the barrier's floor on ψ with ``frame_stop = "floor"``), or by the Ipopt NLP with the travel as a
   constraint (its pose clipped to the limit only against the solver's tolerance,
   :func:`~mnbv_opt.realize.spec.clip_motion`). For the NLP, which has no barrier, the view is
   realized when Ipopt's optimum of ψ (with the field of view as constraints) lies inside the travel
   limit (frame end ``view_reached``); with the travel constraint active the frame ends at the travel
   limit, and a pose clipped against the solver's tolerance is ``nlp_clipped``. The frame stop does
   not change the NLP.

   The frame's rotation limit (:attr:`~mnbv_opt.planners.base.Frame.max_turn`, none by default) is
   kept as the travel limit is: the flow's steps are shortened so that their rotation angles, summed,
   never exceed it, and the flow stops when it is used up (status and frame end ``turn_limit``); the
   NLP has it as the constraint ``tr(R_kᵀ R) >= 1 + 2 cos(max_turn)``, its pose's rotation cut back onto
   the limit on the geodesic against the solver's tolerance (``nlp_clipped``), and its frame ends at
   ``turn_limit`` when that constraint is active at the optimum (before the travel's test).

Each plan says how its motion ended (:data:`~mnbv_opt.planners.base.FRAME_ENDS`) and, for the flow,
the camera's path length and the rotation angle along it.

When the current pose already violates the margin for the new predictions (targets drift outward
between frames): the flow, which must start inside its margin, gets ``min(m, s/2)`` with s the
current smallest slack (its barrier then pushes the targets back in); the NLP keeps m as a hard
constraint from the infeasible start, and its goal is the objective's current relative position
instead of the next best view (restore the margin first, chase the view later); a failed warm-started
solve is repeated from a cold start; if that fails too, ``s/2`` (0 when a kept target's prediction
is already outside the view: bring it back in); when no solve finds a pose (no pose within the travel
and rotation limits keeps the targets, or one slipped beside the camera where no NLP can start), the
camera backs off along its optical axis by the full travel if that gives the targets more room
(:meth:`MNBVPlanner._retreat`). A failed step keeps the pose and says so in the plan's status.

Warm starts across frames (the flow's last Δt, the NLP's primal-dual point) live in the planner
instance, which lasts one run.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace

import numpy as np

from mnbv_opt.checks import as_positive
from mnbv_opt.errors import InputError, SolverError
from mnbv_opt.geometry import fov_slack_min
from mnbv_opt.model.objectives import OBJECTIVES, objective_prior
from mnbv_opt.model.relative import next_best_view
from mnbv_opt.model.symbolic import BELIEFS, CRITERIA
from mnbv_opt.planners.base import Frame, Plan, Planner, register
from mnbv_opt.realize.flow_graph import flow_end, flow_runner
from mnbv_opt.realize.options import FRAME_STOPS, GAIN, RHO, FlowOptions, NLPOptions, frame_stop_settings
from mnbv_opt.realize.spec import RealizationSpec, clip_motion

#: an NLP frame ends at the travel limit when the camera moved at least (1 - this) times the limit
#: (the constraint ‖r - r_k‖ ≤ L is then active at Ipopt's optimum, to its tolerance)
NLP_TRAVEL_ACTIVE = 1e-6

#: the two realizations of the paper's planner; "barrier" is accepted for "flow" (earlier spelling)
REALIZATIONS = ("flow", "nlp")
ALIASES = {"barrier": "flow"}


def realization_name(name: str) -> str:
    """``"flow"`` or ``"nlp"`` (``"barrier"`` means the flow); an :class:`InputError` otherwise."""
    v = ALIASES.get(name, name)
    if v not in REALIZATIONS:
        raise InputError(f"unknown realization {name!r}; expected one of {', '.join(REALIZATIONS)}")
    return v


@dataclass(frozen=True)
class MNBVOptions:
    """Options of the paper's planner.

    Parameters
    ----------
    objective : {"supremum", "centroid"}
        The supremum (5) plans for the worst-localized target, the centroid (6) for a virtual
        target at the mean position with the mean covariance.
    criterion : {"trace", "det", "max_eig"}
        The criterion of the fused covariance in (10) (the paper's: the trace).
    belief : {"stereo", "independent", "isotropic"}
        The measurement covariance Σ(p) the relative next best view (stage 2) believes in
        (:data:`~mnbv_opt.model.symbolic.BELIEFS`): the paper's stereo ``J Q Jᵀ`` (the true model),
        its diagonal ``diag(J Q Jᵀ)`` (range and bearing errors believed independent), or
        ``σ_z(z)² I`` with ``σ_z(z) = σ z²/(f b)``. The objective, the realization and the filter
        keep the true model.
    realization : {"flow", "nlp"}
        The paper's barrier gradient flow or the Ipopt NLP with hard field-of-view constraints.
    rho, gain : float
        ρ of (19) and K of (20a) (the paper's 1e-2 and 0.1).
    nbv_tol : float
        Accuracy of the relative next best view's endpoint (m): a micrometre, far below the pixel
        scale (a pixel of disparity is centimetres of range at 1-2 m) and the realization's floor.
    flow : FlowOptions
        The flow's options; by default the frame rule "until the view is realized (ψ < 1 mm²) or the
        travel is spent" (the frame stop ``"view_tol"``; :meth:`FlowOptions.for_frames
        <mnbv_opt.realize.options.FlowOptions.for_frames>` gives the others, the scenario's
        ``[planner] frame_stop`` picks one, :attr:`frame_stop` names it).
    nlp : NLPOptions
        The NLP's options.
    """

    objective: str = "supremum"
    criterion: str = "trace"
    belief: str = "stereo"
    realization: str = "flow"
    rho: float = RHO
    gain: float = GAIN
    nbv_tol: float = 1e-6
    flow: FlowOptions = FlowOptions.for_frames()
    nlp: NLPOptions = NLPOptions()

    def __post_init__(self):
        if self.objective not in OBJECTIVES:
            raise InputError(f"unknown objective {self.objective!r}; expected one of {', '.join(OBJECTIVES)}")
        if self.criterion not in CRITERIA:
            raise InputError(f"unknown criterion {self.criterion!r}; expected one of {', '.join(CRITERIA)}")
        if self.belief not in BELIEFS:
            raise InputError(f"unknown belief {self.belief!r}; expected one of {', '.join(BELIEFS)}")
        object.__setattr__(self, "realization", realization_name(self.realization))
        for k in ("rho", "gain", "nbv_tol"):
            object.__setattr__(self, k, as_positive(getattr(self, k), k))
        if not isinstance(self.flow, FlowOptions) or not isinstance(self.nlp, NLPOptions):
            raise InputError("flow and nlp must be FlowOptions and NLPOptions")

    def with_(self, **changes) -> MNBVOptions:
        """A validated copy with some fields changed."""
        return replace(self, **changes) if changes else self

    @property
    def frame_stop(self) -> str:
        """The flow's frame stop, a name of :data:`~mnbv_opt.realize.options.FRAME_STOPS` (``"custom"``
        for other stop settings); it is read off :attr:`flow`, which holds it."""
        return self.flow.frame_stop

    @classmethod
    def from_table(cls, t, base: MNBVOptions | None = None) -> MNBVOptions:
        """Read ``objective``, ``criterion``, ``belief``, ``realization`` (or ``realize``), ``rho``, ``gain``,
        ``nbv_tol``, ``frame_stop`` and the sub-tables ``[flow]`` (or ``[barrier]``) and ``[nlp]`` of a
        TOML table. ``frame_stop`` (one of :data:`~mnbv_opt.realize.options.FRAME_STOPS`) sets the
        flow's stop settings; keys of ``[flow]`` then change the flow on top of it."""
        base = cls() if base is None else base
        kw = {}
        if t.has("frame_stop"):
            name = t.string("frame_stop", choices=tuple(FRAME_STOPS))
            base = replace(base, flow=base.flow.with_(**frame_stop_settings(name)))
        for k in ("objective", "criterion", "belief"):
            if t.has(k):
                kw[k] = t.string(k)
        for key in ("realization", "realize"):
            if t.has(key):
                if "realization" in kw:
                    raise InputError(f"{t.where}: give 'realization' or its alias 'realize', not both")
                kw["realization"] = t.string(key)
        for k in ("rho", "gain", "nbv_tol"):
            if t.has(k):
                kw[k] = t.number(k, positive=True)
        flow_key = [k for k in ("flow", "barrier") if t.has(k)]
        if len(flow_key) > 1:
            raise InputError(f"{t.where}: give [flow] or its alias [barrier], not both")
        if flow_key:
            kw["flow"] = FlowOptions.from_table(t.table(flow_key[0]), base.flow)
        if t.has("nlp"):
            kw["nlp"] = NLPOptions.from_table(t.table("nlp"), base.nlp)
        try:
            return replace(base, **kw)
        except InputError as e:
            raise InputError(f"{t.where}: {e}") from None


@register
class MNBVPlanner(Planner):
    """The paper's two-stage mNBV planner (module docstring); ``options.realization`` picks the flow
    or the NLP."""

    name = "mnbv"
    Options = MNBVOptions
    objectives = OBJECTIVES

    def __init__(self, camera, options=None):
        super().__init__(camera, options)
        self._dt = None  # the flow's last Δt (warm start)
        self._warm = None  # the NLP's last primal-dual point (warm start)

    # ------------------------------------------------------------------------------- stages
    def next_view(self, frame: Frame):
        """Stages 1-2: ``(prior, p_start, view)``; view None when there is none (objective behind
        the camera, or the relative step failed). Only stage 2 uses ``options.belief``."""
        o = self.options
        r, R, P = frame.position, frame.rotation, frame.predicted
        prior = objective_prior(o.objective, P.x[:, :3], P.P[:, :3, :3])
        p_start = R.T @ (prior.position - r)
        view = None
        if p_start[2] > 0:
            try:
                view = next_best_view(frame.camera, prior.covariance, p_start, R, frame.max_travel, o.criterion,
                                      tol=o.nbv_tol, belief=o.belief).position
            except (InputError, SolverError):
                view = None
        return prior, p_start, view

    def plan(self, frame: Frame) -> Plan:
        t0 = time.perf_counter()
        prior, p_start, view = self.next_view(frame)
        t_view = time.perf_counter() - t0
        if view is None:
            return self.hold(frame, "nbv_failed", view_seconds=t_view, target=prior.target)
        # the NLP keeps every kept target, restoring one predicted outside the view (a hard constraint
        # from an infeasible start); the flow's barrier needs a start inside the view, so it keeps those inside
        keep = frame.keep if self.options.realization == "nlp" else frame.kept_inside
        if not keep.any():
            return self.hold(frame, "no_target_in_view", view_seconds=t_view, target=prior.target)
        s_min = float(frame.slack[keep].min())
        path = turn = math.nan
        try:
            if self.options.realization == "flow":
                r, R, status, m, its, end, path, turn = self._flow(frame, prior.position, view, keep, s_min)
            else:
                r, R, status, m, its, end = self._nlp(frame, prior.position, p_start, view, keep, s_min)
        except (InputError, SolverError, RuntimeError):
            r, R, status, m, its, end = frame.position, frame.rotation, "realization_failed", math.nan, 0, None
        return Plan(position=r, rotation=R, status=status, margin=m, iterations=its, view_seconds=t_view,
                    target=prior.target, end=end, path_length=path, turn_deg=turn)

    # ---------------------------------------------------------------------- realizations
    # the realizations return (position, rotation, status, margin kept, iterations, frame end), the
    # flow also its path length (m) and rotation angle along it (degrees)
    def _flow(self, frame: Frame, x_o, view, keep, s_min: float) -> tuple:
        o = self.options
        every = bool(keep.all())
        # the flow needs a start inside the margin; its barrier then pushes the targets back inward,
        # so a shrunk margin recovers by itself (and the floor stop waits for the frame's margin:
        # a view is not realized at a pose that has not restored it)
        m = min(frame.margin, 0.5 * s_min)
        if not view[2] > 0:
            raise InputError("desired view is behind the camera")
        # warm start: the last frame's Δt, but not below the default start (a frame that ended on
        # rejected steps leaves a tiny Δt that would freeze the next)
        dt0 = o.flow.dt0 if self._dt is None else max(self._dt, o.flow.dt0)
        # every target at once, the lost ones masked out (one compiled graph per n)
        run = flow_runner(frame.camera, frame.n, o.flow.chunk, o.flow.native, masked=not every)
        X, r, R = frame.predicted.x[:, :3], frame.position, frame.rotation
        mask = None if every else keep
        with run.lock:
            s, _ = run.solve(X, view=view, objective=x_o, position=r, rotation=R, rho=o.rho, gain=o.gain, margin=m,
                             travel=frame.max_travel, turn=frame.max_turn, options=o.flow, dt0=dt0, mask=mask,
                             floor_margin=frame.margin)
            if s is None:  # the start is not clearly inside the margin: check it as realize_flow does
                RealizationSpec(frame.camera, r, R, X if every else X[keep], x_o, view,
                                rho=o.rho, gain=o.gain, margin=m).check_start()
                s, _ = run.solve(X, view=view, objective=x_o, position=r, rotation=R, rho=o.rho, gain=o.gain,
                                 margin=m, travel=frame.max_travel, turn=frame.max_turn, options=o.flow, dt0=dt0,
                                 mask=mask, checked=True, floor_margin=frame.margin)
        end = flow_end(s)
        if not end.feasible(m):
            return r, R, "realization_failed", m, end.iterations, "realization_failed", 0.0, 0.0
        self._dt = end.dt
        status = end.status if end.status in ("converged", "travel_limit", "turn_limit") else "max_iter"
        return (end.position, end.rotation, status, m, end.iterations, end.frame_end, end.path_length,
                math.degrees(end.turn))

    def _nlp(self, frame: Frame, x_o, p_start, view, keep, s_min: float) -> tuple:
        m_want = frame.margin
        X = frame.positions[keep]
        # safety first: while the margin is violated, hold the objective's current relative position
        # (ψ = 0 there) and let the NLP only restore the margin
        goal = view if s_min > m_want else p_start
        warm = self._warm
        failed = (frame.position, frame.rotation, "realization_failed", math.nan, 0, None)
        try:
            out = self._nlp_step(frame, X, x_o, goal, m_want, s_min, warm)
            if out[2] == "realization_failed" and warm is not None:  # a stale warm start: once more, cold
                out = self._nlp_step(frame, X, x_o, goal, m_want, s_min, None)
            if out[2] == "realization_failed" and s_min <= m_want:
                # the margin cannot be restored: keep what is left (or, with a kept target already
                # outside the view, at least bring it back in: margin 0), from a cold start
                out = self._nlp_step(frame, X, x_o, view, max(0.5 * s_min, 0.0), s_min, None)
        except (InputError, SolverError, RuntimeError):  # e.g. a kept target slipped beside the camera
            self._warm = None
            out = failed
        if out[2] == "realization_failed":
            out = self._retreat(frame, X, out)
        return out

    def _retreat(self, frame: Frame, X, failed: tuple) -> tuple:
        """The NLP's last resort when no solve found a pose: :func:`retreat`, else ``failed``."""
        back = retreat(frame, X)
        if back is None:
            return failed
        r, R, m = back
        return r, R, "converged", m, 0, "travel_limit"

    def _nlp_step(self, frame: Frame, X, x_o, view, m: float, s_min: float, warm) -> tuple:
        """One NLP realization within the travel and rotation limits (constraints of the NLP; the clip
        afterwards only guards against the solver's tolerance)."""
        from mnbv_opt.realize.nlp import TURN_ACTIVE, realize_nlp

        o = self.options
        r, R = frame.position, frame.rotation
        spec = RealizationSpec(frame.camera, r, R, X, x_o, view, rho=o.rho, gain=o.gain, margin=m,
                               restoring=not s_min > m)
        if warm is not None:
            warm = dict(warm)
            warm["x"] = np.concatenate([r, R.ravel(order="F")])  # primal start: the current pose
        res = realize_nlp(spec, o.nlp, warm=warm, max_travel=frame.max_travel, max_turn=frame.max_turn)
        if not (res.success and np.all(np.isfinite(res.position))):
            self._warm = None
            return r, R, "realization_failed", m, res.iterations, "realization_failed"
        r1, R1, t = clip_motion(spec, res.position, res.rotation, frame.max_travel, required=min(m, s_min),
                                max_turn=frame.max_turn)
        clipped = t < 1.0 or not np.array_equal(R1, res.rotation)  # (a rotation cut to the limit is a new matrix)
        status = "converged" if not clipped else ("nlp_clipped" if t > 0 else "realization_failed")
        end = status
        if status == "converged":  # the optimum inside the limits: the view realized; else a limit binds
            moved = float(np.linalg.norm(r1 - r))
            if res.extra["turn"] >= frame.max_turn * (1 - TURN_ACTIVE):  # (R1 is the NLP's rotation here)
                end = "turn_limit"
            else:
                end = "travel_limit" if moved >= frame.max_travel * (1 - NLP_TRAVEL_ACTIVE) else "view_reached"
        self._warm = res.extra.get("warm")
        return r1, R1, status, m, res.iterations, end


def retreat(frame: Frame, X: np.ndarray):
    """The last resort of a planner whose solves all failed (a formation spreading, or a target
    slipping beside the camera, faster than the travel and rotation limits let it follow): back off
    along the optical axis by the full travel, the rotation kept, if that leaves the kept targets X
    (k, 3) more room (a larger smallest signed slack (14)) than holding the pose. Returns
    ``(position, rotation, margin kept)``, or None when backing off does not help."""
    r, R = frame.position, frame.rotation
    back = r - frame.max_travel * R[:, 2]
    now = float(fov_slack_min(frame.camera, (X - r) @ R).min())
    after = float(fov_slack_min(frame.camera, (X - back) @ R).min())
    if not after > now:
        return None
    return back, R.copy(), min(frame.margin, after)


__all__ = ["MNBVPlanner", "MNBVOptions", "REALIZATIONS", "realization_name", "retreat"]
