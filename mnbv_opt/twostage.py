"""One mNBV instance, the paper's two stages: the objective's prior (5)/(6), the relative next best
view (10)-(12) from the objective's current relative position, and the world-frame realization
(13)-(25) by the barrier gradient flow and/or the Ipopt NLP, side by side.

Next to them, :func:`solve_direct`: the ``"direct"`` planner's pose for the same instance (the next
pose optimized on every target's criterion after the next observation, one NLP) and every target's
posterior criterion at the current pose, at each realization of the paper's answer and at the
direct pose, computed in numpy (:func:`posterior_criteria`), not taken from either optimizer.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from mnbv_opt.errors import InputError, SolverError
from mnbv_opt.geometry import rotation_angle
from mnbv_opt.io.problem import Problem
from mnbv_opt.model.relative import NBVResult, next_best_view
from mnbv_opt.planners.mnbv import REALIZATIONS, realization_name
from mnbv_opt.realize.flow import realize_flow
from mnbv_opt.realize.nlp import realize_nlp
from mnbv_opt.realize.spec import Realization, RealizationSpec, evaluate

#: the realizations ``solve`` runs with ``method="both"``, in this order
METHODS = REALIZATIONS

@dataclass
class SolveResult:
    """The two stages on one problem: the relative next best view and its realization(s).

    ``results`` maps each method that was run ("flow", "nlp") to its :class:`Realization`.
    ``objective_target`` is the supremum's target index (0-based), None for the centroid.
    """

    problem: str
    objective: str
    criterion: str
    objective_target: int | None
    objective_position: np.ndarray
    nbv: NBVResult
    spec: RealizationSpec
    results: dict

    @property
    def success(self) -> bool:
        return all(res.success for res in self.results.values())

    def failures(self) -> list[Realization]:
        return [res for res in self.results.values() if not res.success]

    def to_dict(self) -> dict:
        """The JSON object of ``mnbv solve --json`` (non-finite floats become null)."""
        d = {
            "problem": self.problem,
            "objective": self.objective,
            "criterion": self.criterion,
            "objective_target": None if self.objective_target is None else int(self.objective_target),
            "relative": {
                "start": [float(v) for v in self.nbv.start],
                "next_best_view": [float(v) for v in self.nbv.position],
                "value_before": float(self.nbv.value_before),
                "value_after": float(self.nbv.value_after),
            },
        }
        for m in METHODS:
            if m in self.results:
                d[m] = self.results[m].to_dict()
        return finite_or_null(d)


def finite_or_null(obj):
    if isinstance(obj, dict):
        return {k: finite_or_null(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [finite_or_null(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def _methods(method: str) -> tuple:
    if method == "both":
        return METHODS
    try:
        return (realization_name(method),)
    except InputError:
        raise InputError(f"unknown realization {method!r}; expected flow, nlp or both ('barrier' means flow)") from None


def _failed(method: str, spec: RealizationSpec, err: Exception, seconds: float) -> Realization:
    """A method that raised SolverError: reported at the start pose with status 'error', success False."""
    psi, psi_hat, margin = evaluate(spec, spec.position, spec.rotation)
    msg = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
    return Realization(method, "error", False, spec.position.copy(), spec.rotation.copy(), psi, psi_hat,
                       margin, 0, seconds, message=msg)


def run_realization(spec: RealizationSpec, method: str, options=None) -> Realization:
    """Run one realization ("flow" or "nlp"; "barrier" means flow) on a spec with its options
    (:class:`~mnbv_opt.realize.options.FlowOptions` or :class:`~mnbv_opt.realize.options.NLPOptions`).

    A :class:`SolverError` raised by the method becomes a Realization with status "error" and
    ``success = False`` (at the start pose); an :class:`InputError` propagates.
    """
    method = realization_name(method)
    t0 = time.perf_counter()
    try:
        if method == "flow":
            return realize_flow(spec, options)
        return realize_nlp(spec, options)
    except SolverError as e:
        return _failed(method, spec, e, time.perf_counter() - t0)


def solve(problem: Problem, method: str = "both") -> SolveResult:
    """Solve one mNBV instance.

    1. The objective's prior (5) or (6) from the targets' predicted positions and covariances.
    2. Its current relative position ``start = Rᵀ(x̂_o − r)`` and the relative next best view
       ``next_best_view(camera, prior, start, R, max_travel, criterion)``.
    3. ``RealizationSpec(view = p_o, targets = every target, objective = x̂_o, rho, gain, margin)``
       realized by ``method``: "flow" (the paper's barrier gradient flow; "barrier" is accepted),
       "nlp" (Ipopt) or "both".

    Raises InputError for a bad method or an instance that starts infeasible. A realization that
    fails is returned with ``success = False`` (see :attr:`SolveResult.success`), never raised.
    """
    if not isinstance(problem, Problem):
        raise InputError(f"solve expects a Problem, got {type(problem).__name__}")
    if problem.planner != "mnbv":
        raise InputError(f"{problem.name}: solve runs the paper's two-stage planner; this problem names planner "
                         f"{problem.planner!r} (plan it with plan_instance, or `mnbv solve`)")
    methods = _methods(method)
    prior = problem.prior()
    start = problem.rotation.T @ (prior.position - problem.position)
    if not start[2] > 0:
        raise InputError(f"{problem.name}: the objective is behind the camera at the start (z = {start[2]:.4g} m)")
    nbv = next_best_view(problem.camera, prior.covariance, start, problem.rotation,
                         max_travel=problem.max_travel, criterion=problem.criterion)
    spec = problem.realization_spec(nbv.position, prior.position)
    try:
        spec.check_start()
    except InputError as e:
        raise InputError(f"{problem.name}: {e}") from None
    options = {"flow": problem.flow, "nlp": problem.nlp}
    results = {m: run_realization(spec, m, options[m]) for m in methods}
    return SolveResult(
        problem=problem.name,
        objective=problem.objective,
        criterion=problem.criterion,
        objective_target=prior.target,
        objective_position=np.asarray(prior.position, float).copy(),
        nbv=nbv,
        spec=spec,
        results=results,
    )


# ------------------------------------------------------------------------------ another planner
def instance_frame(problem: Problem):
    """The instance as one :class:`~mnbv_opt.planners.base.Frame`: the targets' predicted positions
    and covariances as the filters' predictions (velocity and acceleration zero with unit variance),
    a frame of 1/30 s without process noise, the problem's pose, travel, margin and rotation limit
    (``[planner.nlp] max_turn``, the one the paper's NLP realization keeps; none if not given)."""
    from mnbv_opt.model.filter import MotionModel, TargetFilters
    from mnbv_opt.planners.base import Frame

    n = problem.n
    x = np.zeros((n, 9))
    x[:, :3] = problem.targets
    P = np.zeros((n, 9, 9))
    P[:, :3, :3] = problem.covariances
    P[:, 3:, 3:] = np.eye(6)
    slack = problem.start_margins()
    keep = slack > 0
    return Frame(k=0, camera=problem.camera, position=problem.position, rotation=problem.rotation,
                 predicted=TargetFilters(x, P), motion=MotionModel(1.0 / 30.0, "jerk", 0.0),
                 max_travel=problem.max_travel, margin=problem.margin, slack=slack, keep=keep,
                 all_in_view=bool(keep.all()),
                 max_turn=float("inf") if problem.nlp.max_turn is None else float(problem.nlp.max_turn))


def plan_instance(problem: Problem):
    """The plan of the problem's registered planner (``[planner] kind``) for :func:`instance_frame`."""
    from mnbv_opt.planners.base import make_planner

    return make_planner(problem.planner, problem.camera, problem.planner_options).plan(instance_frame(problem))


# ------------------------------------------------------------------------ the direct planner's pose
def posterior_criteria(camera, positions, covariances, r, R, criterion: str = "trace") -> tuple[np.ndarray, np.ndarray]:
    """Each target's criterion after one image pair from the pose (r, R), in numpy.

    A target at world ``x̂`` with position covariance A (world frame) inside the signed view (14) at
    its relative position ``p = Rᵀ(x̂ - r)`` is fused by Lemma 2.1, ``Ξ = A - A (A + S)⁻¹ A`` with
    ``S = R J Q Jᵀ Rᵀ``, J the Jacobian of (1) at the continuous pixels of p
    (:meth:`~mnbv_opt.model.camera.StereoCamera.project`, :meth:`~mnbv_opt.model.camera.StereoCamera.jacobian`,
    :func:`~mnbv_opt.model.filter.fused_covariance`); a target outside the view is not observed and
    keeps its prior's criterion. Returns ``(values (n,), in_view (n,) bool)``.
    """
    from mnbv_opt.model.filter import fused_covariance
    from mnbv_opt.planners.true_objective import criterion_value

    X = np.asarray(positions, float).reshape(-1, 3)
    A = np.asarray(covariances, float).reshape(-1, 3, 3)
    r, R = np.asarray(r, float), np.asarray(R, float)
    P = (X - r) @ R
    seen = np.atleast_1d(np.asarray(camera.in_view(P), bool))
    values = np.array(criterion_value(A, criterion), float)
    if seen.any():
        J = np.asarray(camera.jacobian(camera.project(P[seen]))).reshape(-1, 3, 3)
        S = R @ (camera.pixel_sigma**2 * J @ np.swapaxes(J, 1, 2)) @ R.T
        values[seen] = criterion_value(fused_covariance(A[seen], S), criterion)
    return values, seen


@dataclass
class DirectResult:
    """The direct planner's pose for one instance and every target's posterior criterion at each pose.

    ``poses`` maps "current", each realization run ("flow", "nlp") and, when the direct solve
    succeeded, "direct" to ``(position, rotation)``; ``criteria`` and ``in_view`` map the same names
    to (n,) arrays (:func:`posterior_criteria`). ``ok`` is False when the direct planner gave no pose
    of its own (an exception, or no NLP solve accepted); ``message`` then says why in one line.
    ``nlp_criteria`` are the direct NLP's own values at its pose (``PosePlanner.solve``'s ``criteria``),
    for the check against ``criteria["direct"]``; ``end`` is the plan's frame end (which limit bound).
    """

    objective: str
    criterion: str
    ok: bool
    message: str
    status: str
    end: str | None
    iterations: int
    seconds: float
    start: tuple
    max_travel: float
    poses: dict
    criteria: dict
    in_view: dict
    nlp_criteria: np.ndarray | None = None

    def supremum(self, name: str) -> float:
        """The largest criterion over the targets at pose ``name`` (the direct planner's supremum objective)."""
        return float(np.max(self.criteria[name]))

    @property
    def position(self):
        return self.poses["direct"][0] if self.ok else None

    @property
    def rotation(self):
        return self.poses["direct"][1] if self.ok else None

    def to_dict(self) -> dict:
        """The ``"direct"`` object of ``mnbv solve --json`` (docs/files.md)."""
        d = {"ok": bool(self.ok), "message": self.message, "status": self.status, "end": self.end,
             "objective": self.objective, "criterion": self.criterion,
             "position": None, "rotation": None, "moved": None, "turned_deg": None,
             "iterations": int(self.iterations), "seconds": float(self.seconds)}
        r0, R0 = self.start
        if self.ok:
            r, R = self.poses["direct"]
            d.update(position=[float(v) for v in r], rotation=[[float(v) for v in row] for row in R],
                     moved=float(np.linalg.norm(r - r0)), turned_deg=math.degrees(rotation_angle(R0, R)))
        d["posterior"] = {name: [float(v) for v in vals] for name, vals in self.criteria.items()}
        d["in_view"] = {name: [bool(v) for v in vals] for name, vals in self.in_view.items()}
        d["supremum"] = {name: self.supremum(name) for name in self.criteria}
        return finite_or_null(d)


def solve_direct(problem: Problem, result: SolveResult | None = None, options=None) -> DirectResult:
    """The ``"direct"`` planner's pose for the instance, and each target's posterior criterion at the
    current pose, at each realization of ``result`` (the paper's answer, :func:`solve`) and at the
    direct pose (:func:`posterior_criteria`).

    The frame is :func:`instance_frame` (the direct planner's "fused" form reads only the predicted
    positions and position covariances); the options default to the supremum of the problem's
    criterion (:class:`~mnbv_opt.planners.direct.DirectOptions`). The pose moves at most the
    problem's step budget ``max_travel`` and turns at most the problem's ``[planner.nlp] max_turn``
    (none if not given), and keeps every target that is in view at the start inside it with the problem's
    margin.

    The first solve for a number of targets compiles the NLP's C code (about 20 s, cached on disk
    under ``MNBV_CACHE_DIR``); later solves take milliseconds. A failure of the direct planner (an
    exception, or no NLP solve accepted) is returned with ``ok = False`` and a one-line message, never
    raised; the current pose and the paper's poses are still evaluated.
    """
    from mnbv_opt.planners.direct import DirectOptions, DirectPlanner

    if options is None:
        options = DirectOptions(criterion=problem.criterion)
    criterion = options.criterion
    poses = {"current": (problem.position.copy(), problem.rotation.copy())}
    if result is not None:
        for m in METHODS:
            if m in result.results:
                res = result.results[m]
                poses[m] = (np.asarray(res.position, float), np.asarray(res.rotation, float))
    ok, message, status, end, its, nlp_crit = False, "", "error", None, 0, None
    t0 = time.perf_counter()
    try:
        planner = DirectPlanner(problem.camera, options)
        plan = planner.plan(instance_frame(problem))
        last = planner.last or {}
        status, end, its = plan.status, plan.end, int(plan.iterations)
        if last.get("ok"):
            ok = True
            poses["direct"] = (np.asarray(plan.position, float), np.asarray(plan.rotation, float))
            nlp_crit = np.asarray(last["criteria"], float)[:, 0].copy()
        else:
            tried = last.get("tried") or []
            why = "; ".join(f"{s} ({'warm' if w else 'cold'}): {st}" + (f" [{', '.join(pr)}]" if pr else "")
                            for s, w, st, pr in tried)
            message = f"no NLP solve accepted ({why or 'none tried'}); the planner's fallback: {status}"
    except Exception as e:  # noqa: BLE001 - the direct pose is an addition: its failure must not end the report
        text = str(e).strip().splitlines()[0] if str(e).strip() else ""
        message = f"{type(e).__name__}: {text}" if text else type(e).__name__
    seconds = time.perf_counter() - t0
    criteria, in_view = {}, {}
    for name, (r, R) in poses.items():
        criteria[name], in_view[name] = posterior_criteria(problem.camera, problem.targets, problem.covariances, r, R,
                                                           criterion)
    return DirectResult(objective=options.objective, criterion=criterion, ok=ok, message=" ".join(message.split()),
                        status=status, end=end, iterations=its, seconds=seconds,
                        start=(problem.position.copy(), problem.rotation.copy()), max_travel=float(problem.max_travel),
                        poses=poses, criteria=criteria, in_view=in_view, nlp_criteria=nlp_crit)
