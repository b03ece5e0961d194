"""The shared base of the planners that choose the camera pose on the true objective: the criterion
of every target's covariance after the next image pair (:mod:`mnbv_opt.planners.direct`) or after
the next N (:mod:`mnbv_opt.planners.horizon`), under the field-of-view, travel and rotation limits.
The NLP and its check live in :mod:`mnbv_opt.planners.pose_nlp`.

Each frame (:meth:`PosePlanner.plan`):

1. the kept targets (every target observed at this frame, :attr:`~mnbv_opt.planners.base.Frame.keep`)
   must stay inside the signed view with the frame's margin m at every planned frame; the objective
   is over them (supremum, mean) or over their centroid (a virtual target with the mean state and the
   mean covariance);
2. the NLP is solved from the warm start: the previous frame's solution shifted by one frame (for
   N = 1 the previous step itself: the camera keeps its motion), with its multipliers; if the SQP
   fails, again cold; then by Ipopt (warm, cold);
3. the answer is checked independently (:func:`~mnbv_opt.planners.pose_nlp.check_pose`): a rotation to
   1e-10, the limits, every kept target inside the view with the margin at the first planned pose;
4. when the current pose already violates the margin (targets drifting outward) and no solve keeps
   m, the margin ``max(s/2, 0)`` (s the current smallest slack) is tried, as the paper's NLP
   realization does; when nothing is found the camera backs off along its optical axis if that gives
   the targets more room (:func:`~mnbv_opt.planners.mnbv.retreat`), else it keeps its pose with the
   status ``realization_failed``.

The first planned pose is executed; the plan's frame end says which limit bound it (``turn_limit``
before ``travel_limit``, as for the NLP realization) or ``view_reached`` when none did.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from mnbv_opt.checks import as_count, as_positive
from mnbv_opt.errors import InputError
from mnbv_opt.model.symbolic import CRITERIA
from mnbv_opt.planners.base import Frame, Plan, Planner
from mnbv_opt.planners.pose_nlp import POSE_OBJECTIVES, SOLVERS, build_pose_nlp, check_pose, onto_ball, pose_sequence

#: the solvers' words for a solved NLP (sqpmethod and Ipopt)
SOLVED = ("Solve_Succeeded", "Solved_To_Acceptable_Level")
#: a limit binds the first planned pose when its scaled variable has at least this norm
ACTIVE = 1 - 1e-6


def failed_solve(status: str, iterations: int = 0) -> dict:
    """The answer of a solve that gave no pose: an exception's first line, or a solver's status word."""
    if status.startswith("Exception: "):
        return {"ok": False, "status": status.splitlines()[0], "iterations": iterations, "problems": []}
    return {"ok": False, "status": status, "iterations": iterations, "problems": [f"not solved: {status}"]}


def criterion_value(C: np.ndarray, criterion: str) -> np.ndarray:
    """The criterion of covariances C (k, 3, 3) in numpy: trace, determinant or largest eigenvalue."""
    if criterion == "trace":
        return np.trace(C, axis1=1, axis2=2)
    if criterion == "det":
        return np.linalg.det(C)
    return np.linalg.eigvalsh(C)[:, -1]


@dataclass(frozen=True)
class PoseOptions:
    """Options of the planners on the true objective.

    Parameters
    ----------
    objective : {"supremum", "mean", "centroid"}
        The worst kept target (an epigraph: min t subject to every target's criterion <= t), the mean
        over the kept targets, or the paper's centroid virtual target (mean state, mean covariance).
    criterion : {"trace", "det", "max_eig"}
        Of each target's position covariance after the update (the paper's: the trace).
    steps : int
        N, the frames planned ahead (the direct planner: 1).
    terminal_weight : float
        The weight c_N of the last frame's term (1: the plain sum over the horizon).
    solver : {"sqp", "ipopt"}
        The first solver tried: CasADi's sqpmethod with the QP solver DAQP (default), or Ipopt; Ipopt is
        the fallback of the SQP.
    """

    objective: str = "supremum"
    criterion: str = "trace"
    steps: int = 10
    terminal_weight: float = 1.0
    solver: str = "sqp"

    def __post_init__(self):
        if self.objective not in POSE_OBJECTIVES:
            raise InputError(f"unknown objective {self.objective!r}; expected one of {', '.join(POSE_OBJECTIVES)}")
        if self.criterion not in CRITERIA:
            raise InputError(f"unknown criterion {self.criterion!r}; expected one of {', '.join(CRITERIA)}")
        if self.solver not in SOLVERS:
            raise InputError(f"unknown solver {self.solver!r}; expected one of {', '.join(SOLVERS)}")
        object.__setattr__(self, "steps", as_count(self.steps, "steps"))
        object.__setattr__(self, "terminal_weight", as_positive(self.terminal_weight, "terminal_weight"))

    @classmethod
    def from_table(cls, t, base=None):
        """Read ``objective``, ``criterion``, ``steps``, ``terminal_weight`` and ``solver``."""
        base = cls() if base is None else base
        kw = {}
        for k in ("objective", "criterion", "solver"):
            if t.has(k):
                kw[k] = t.string(k)
        if t.has("steps"):
            kw["steps"] = t.number("steps", positive=True, integer=True)
        if t.has("terminal_weight"):
            kw["terminal_weight"] = t.number("terminal_weight", positive=True)
        try:
            return replace(base, **kw)
        except InputError as e:
            raise InputError(f"{t.where}: {e}") from None


class PosePlanner(Planner):
    """A planner on the true objective (module docstring); subclasses fix the posterior's ``form``."""

    Options = PoseOptions
    objectives = POSE_OBJECTIVES
    #: the posterior's form in the NLP (:data:`~mnbv_opt.planners.pose_nlp.FORMS`)
    form = "kalman"

    def __init__(self, camera, options=None):
        super().__init__(camera, options)
        self._warm = None  # the last accepted solve: (x, lam_g)
        self.last = None  # diagnostics of the last solve (a dict)

    # ---------------------------------------------------------------------------- the NLP
    def problem(self, frame: Frame):
        o = self.options
        return build_pose_nlp(frame.camera, frame.n, o.steps, o.objective, o.criterion, frame.motion, self.form)

    def parameters(self, prob, frame: Frame, keep: np.ndarray, margin: float) -> np.ndarray:
        """The NLP's parameter vector for this frame (layout of :class:`~mnbv_opt.planners.pose_nlp.PoseNLP`)."""
        o = self.options
        d = prob.dim
        Z = frame.predicted.x[:, :d]
        U = frame.predicted.P[:, :d, :d]
        kappa = keep.astype(float)
        Zo, Uo, scale = self.objective_targets(frame, keep, d)
        extra = [Zo[0], Uo[0].ravel()] if o.objective == "centroid" else []
        turn = frame.max_turn if frame.max_turn < math.pi else math.pi
        return np.concatenate([Z.ravel(), U.reshape(frame.n, -1).ravel(), kappa, *extra, frame.position,
                               frame.rotation.ravel(order="F"), [margin, scale, frame.max_travel, turn,
                                                                 o.terminal_weight]])

    def objective_targets(self, frame: Frame, keep: np.ndarray, d: int = 9):
        """``(Zo (k, d), Uo (k, d, d), s)``: the objective targets' predicted states and covariances
        (the kept targets for the supremum and the mean; for the centroid one virtual target, the mean
        state and the mean covariance of the kept targets) and the scale ``s = 1 / max_i h(prior_i)``
        that makes the objective of order one."""
        Z, U = frame.predicted.x[keep, :d], frame.predicted.P[keep, :d, :d]
        if self.options.objective == "centroid":
            Z, U = Z.mean(0)[None], U.mean(0)[None]
        h0 = float(criterion_value(U[:, :3, :3], self.options.criterion).max())
        return Z, U, (1.0 / h0 if h0 > 0 else 1.0)

    def _start(self, prob, warm):
        """The primal-dual start: the warm point shifted by one frame, or the current pose (cold)."""
        N = prob.steps
        if warm is None:
            x0 = np.zeros(prob.nx)
            if prob.epigraph:
                x0[6 * N:] = 1.0
            return x0, np.zeros(prob.ng)
        x, lam = warm
        sh = np.concatenate([x[6:6 * N], x[6 * (N - 1):6 * N]])
        if prob.epigraph:
            t = x[6 * N:]
            sh = np.concatenate([sh, t[1:], t[-1:]])
        k = prob.rows_per_step
        lam = np.concatenate([lam[k:], lam[-k:]]) if N > 1 else lam
        return sh, lam

    def solve(self, frame: Frame, keep: np.ndarray, margin: float, warm, solver: str) -> dict:
        """One solve; a dict with ``ok``, the poses, ``x``, ``lam_g``, ``iterations``, ``status``,
        ``problems``, ``criteria`` (objective targets × frames, at the solution)."""
        prob = self.problem(frame)
        try:
            B = prob.solver(solver)
        except (RuntimeError, OSError) as exc:  # e.g. a QP plugin missing from this CasADi build
            return failed_solve(f"Exception: {exc}")
        ins = B.ins
        p = self.parameters(prob, frame, keep, margin)
        ins["p"][:] = p
        lbg, ubg = prob.bounds(keep)
        ins["lbg"][:], ins["ubg"][:] = lbg, ubg
        x0, lam0 = self._start(prob, warm)
        ins["x0"][:], ins["lam_g0"][:] = x0, lam0
        ins["lam_x0"][:] = 0.0
        try:
            B()
            stats = B.stats()
        except RuntimeError as exc:
            return failed_solve(f"Exception: {exc}")
        status = str(stats.get("return_status", "unknown"))
        its = int(stats.get("iter_count", 0))
        x = onto_ball(B.outs["x"], prob.steps)
        # (sqpmethod's "success" flag can be False after a converged solve, "Solve_Succeeded": the status
        # word decides, and the pose is checked independently below)
        if not (status in SOLVED and np.all(np.isfinite(x))):
            return failed_solve(status, its)
        return self.checked(frame, keep, margin, x.copy(), B.outs["lam_g"].copy(),
                            np.atleast_2d(np.array(prob.criteria(x, p))), status, its)

    def checked(self, frame: Frame, keep: np.ndarray, margin: float, x: np.ndarray, lam_g: np.ndarray,
                criteria: np.ndarray, status: str, iterations: int) -> dict:
        """A solve's answer ``x`` (the NLP's layout) with its poses and the independent check of the
        first (:func:`~mnbv_opt.planners.pose_nlp.check_pose`): the dict :meth:`solve` returns."""
        turn = frame.max_turn if frame.max_turn < math.pi else math.pi
        poses = pose_sequence(x, self.options.steps, frame.position, frame.rotation, frame.max_travel, turn)
        r1, R1 = poses[0]
        problems = check_pose(frame.camera, frame.position, frame.rotation, r1, R1, frame.positions[keep], margin,
                              frame.max_travel, frame.max_turn)
        return {"ok": not problems, "status": status, "iterations": iterations, "problems": problems, "x": x,
                "lam_g": lam_g, "poses": poses, "criteria": criteria, "margin": margin}

    def solver_order(self) -> list[str]:
        """The solvers tried in turn: the options' first, then the others (:data:`SOLVERS`)."""
        first = self.options.solver
        return [first] + [s for s in SOLVERS if s != first]

    # --------------------------------------------------------------------------- the plan
    def plan(self, frame: Frame) -> Plan:
        from mnbv_opt.planners.mnbv import retreat

        keep = frame.keep
        if not keep.any():
            return self.hold(frame, "no_target_in_view")
        s_now = float(frame.slack[keep].min())
        margins = [frame.margin] if s_now >= frame.margin else [frame.margin, max(0.5 * s_now, 0.0)]
        attempts = [(m, solver, warm) for m in margins for solver in self.solver_order()
                    for warm in ((self._warm, None) if self._warm is not None else (None,))]
        its, tried, res = 0, [], None
        for m, solver, warm in attempts:  # until one solve passes the check
            res = self.solve(frame, keep, m, warm, solver)
            its += res["iterations"]
            tried.append((solver, warm is not None, res["status"], tuple(res["problems"])))
            if res["ok"]:
                break
        self.last = {"tried": tried, **(res or {})}
        if not (res and res["ok"]):
            self._warm = None
            back = retreat(frame, frame.positions[keep])
            if back is None:
                return self.hold(frame, "realization_failed", iterations=its)
            r, R, m = back
            return Plan(position=r, rotation=R, status="converged", margin=m, iterations=its, end="travel_limit")
        self._warm = (res["x"], res["lam_g"])
        r1, R1 = res["poses"][0]
        x = res["x"]
        end = "view_reached"
        if 0 < frame.max_turn < math.pi and np.linalg.norm(x[3:6]) >= ACTIVE:
            end = "turn_limit"
        elif np.linalg.norm(x[:3]) >= ACTIVE:
            end = "travel_limit"
        target = None  # the supremum's and the mean's worst kept target at the first planned pose
        if self.options.objective != "centroid":
            target = int(np.flatnonzero(keep)[np.argmax(res["criteria"][keep, 0])])
        return Plan(position=r1, rotation=R1, status="converged", margin=res["margin"], iterations=its, target=target,
                    end=end)


__all__ = ["PoseOptions", "PosePlanner", "criterion_value", "failed_solve"]
