"""``"horizon"``: the camera's poses over the next N frames on the true objective, receding horizon.

Each frame the planner optimizes the poses of frames k+1 .. k+N (default N = 10, a third of a
second at 30 fps) on the sum over the horizon of the criterion of the kept targets' covariances
(supremum, mean or centroid, as :mod:`mnbv_opt.planners.direct`), optionally with a terminal weight
on the last frame. The targets are predicted by the filters' motion model and their covariances
propagated through the Kalman update with each frame's pose-dependent measurement covariance and the
prediction (:func:`~mnbv_opt.model.posterior.sx_horizon_covariances`): given the poses they are
deterministic, so no measurement is needed to plan. Every frame of the horizon keeps the kept
targets' predictions in the view with the margin and moves within the travel and rotation limits.
The first pose is executed; the solution, shifted by one frame, is the next frame's warm start.

The solver (``solver = "sqp"``, the default) is the structure-exploiting SQP of
:mod:`mnbv_opt.planners.horizon_sqp`, its kernels compiled and cached per (camera, criterion, motion
model, N); up to N = 5 Ipopt on the single-shooting NLP of :mod:`mnbv_opt.planners.pose_nlp` is its
fallback (``solver = "ipopt"`` tries that NLP first, at any N, and builds it: tens of seconds and
seconds per frame beyond N = 5). With N = 1 the planner solves the direct planner's problem through
the Kalman form instead of Lemma 2.1 (the tests compare the two).
"""

from __future__ import annotations

import math

import numpy as np

from mnbv_opt.geometry import log_so3_small
from mnbv_opt.planners import horizon_sqp
from mnbv_opt.planners.base import Frame, register
from mnbv_opt.planners.pose_nlp import EXACT_HESSIAN_STEPS, NLPLayout, onto_ball, pose_sequence
from mnbv_opt.planners.true_objective import SOLVED, PoseOptions, PosePlanner, failed_solve


@register
class HorizonPlanner(PosePlanner):
    """The receding-horizon planner on the true objective (module docstring). Its ``"sqp"`` solver is
    the structured SQP of :mod:`mnbv_opt.planners.horizon_sqp`; ``"ipopt"`` (the fallback) solves the
    single-shooting NLP of :mod:`mnbv_opt.planners.pose_nlp`."""

    name = "horizon"
    Options = PoseOptions
    form = "kalman"

    def solver_order(self) -> list[str]:
        """With ``solver = "sqp"``: the structured SQP alone above
        :data:`~mnbv_opt.planners.pose_nlp.EXACT_HESSIAN_STEPS` frames (the single-shooting NLP Ipopt
        would solve is then built in tens of seconds and solved in seconds, with an approximate
        Hessian); else as the direct planner (the first solver, then the other)."""
        order = super().solver_order()
        if self.options.steps > EXACT_HESSIAN_STEPS and order[0] == "sqp":
            return ["sqp"]
        return order

    def horizon_problem(self, frame: Frame, keep: np.ndarray, margin: float) -> horizon_sqp.HorizonProblem:
        """This frame's :class:`~mnbv_opt.planners.horizon_sqp.HorizonProblem`."""
        o = self.options
        Zo, Uo, scale = self.objective_targets(frame, keep)
        F = frame.motion.F
        z, X = frame.predicted.x[keep], []
        for j in range(o.steps):
            if j:
                z = z @ F.T
            X.append(z[:, :3])
        turn = frame.max_turn if frame.max_turn < math.pi else math.pi
        weights = np.ones(o.steps)
        weights[-1] = o.terminal_weight
        return horizon_sqp.HorizonProblem(
            camera=frame.camera, model=frame.motion, criterion=o.criterion, objective=o.objective, Zo=Zo, Uo=Uo,
            X=np.stack(X), r0=np.asarray(frame.position, float), R0=np.asarray(frame.rotation, float), margin=margin,
            scale=scale, travel=frame.max_travel, turn=turn, weights=weights)

    def solve(self, frame: Frame, keep: np.ndarray, margin: float, warm, solver: str) -> dict:
        if solver != "sqp":
            return super().solve(frame, keep, margin, warm, solver)
        o = self.options
        N = o.steps
        lay = NLPLayout(frame.n, N, o.objective)
        prob = self.horizon_problem(frame, keep, margin)
        turn = prob.turn
        x0, lam_g = self._start(lay, warm)
        poses = pose_sequence(x0, N, prob.r0, prob.R0, prob.travel, turn)
        r = np.array([q[0] for q in poses])
        R = np.array([q[1] for q in poses])
        lam0 = None if warm is None else _from_rows(lay, lam_g, keep)
        try:
            res = horizon_sqp.solve(prob, r, R, lam0)
        except RuntimeError as exc:  # e.g. the QP plugin missing from this CasADi build
            return failed_solve(f"Exception: {exc}")
        status, its = res["status"], res["iterations"]
        if (status == "Maximum_Iterations_Exceeded" and res["viol"] <= horizon_sqp.FEAS_TOL
                and (res["viol_start"] > horizon_sqp.FEAS_TOL or res["f"] <= res["f_start"])):
            # the iteration budget is spent at a feasible point that improves on the start (feasible
            # where the start was not, or a lower objective): its first pose is used if it passes the
            # check, as a real-time iteration scheme would (the bench counts these frames)
            status = "Iteration_Budget_Spent"
        elif status not in SOLVED:
            return failed_solve(status, its)
        x = onto_ball(_to_x(lay, prob, res["r"], res["R"], res["h"]), N)
        crit = np.full((lay.n_obj, N), np.nan)
        crit[keep if o.objective != "centroid" else slice(None)] = res["h"]
        return self.checked(frame, keep, margin, x, _to_rows(lay, res["lam"], keep), crit, status, its)


def _to_x(lay: NLPLayout, prob, r, R, h) -> np.ndarray:
    """Poses (N, 3), (N, 3, 3) as the NLP's variables (scaled steps, the epigraph at the supremum)."""
    x = np.zeros(lay.nx)
    rp, Rp = prob.r0, prob.R0
    for j in range(lay.steps):
        x[6 * j: 6 * j + 3] = (r[j] - rp) / prob.travel
        x[6 * j + 3: 6 * j + 6] = log_so3_small(Rp.T @ R[j]) / prob.turn
        rp, Rp = r[j], R[j]
    if lay.epigraph:
        x[6 * lay.steps:] = prob.scale * h.max(0)
    return x


def _to_rows(lay: NLPLayout, lam: dict, keep: np.ndarray) -> np.ndarray:
    """The structured solver's multipliers in the NLP's row layout (lost targets' rows 0; the rotation
    row's multiplier, of the chordal form, stands for the ‖v‖² row's: a warm start only)."""
    out = np.zeros((lay.steps, lay.rows_per_step))
    kept = np.flatnonzero(keep)
    for j in range(lay.steps):
        a = 0
        if lay.epigraph:
            out[j, kept] = lam["om"][:, j]
            a = lay.n_obj
        fov = np.zeros((lay.n, 5))
        fov[kept] = lam["mu"][j]
        out[j, a: a + 5 * lay.n] = fov.ravel()
        out[j, -2:] = lam["lam"][j]
    return out.ravel()


def _from_rows(lay: NLPLayout, lam_g: np.ndarray, keep: np.ndarray) -> dict:
    """:func:`_to_rows` inverted for this frame's kept targets."""
    rows = np.asarray(lam_g, float).reshape(lay.steps, lay.rows_per_step)
    kept = np.flatnonzero(keep)
    a = lay.n_obj if lay.epigraph else 0
    om = rows[:, kept].T.copy() if lay.epigraph else np.zeros((1 if lay.objective == "centroid" else len(kept), lay.steps))
    mu = rows[:, a: a + 5 * lay.n].reshape(lay.steps, lay.n, 5)[:, kept]
    return {"om": np.maximum(om, 0.0), "mu": np.minimum(mu, 0.0), "lam": np.maximum(rows[:, -2:], 0.0)}


__all__ = ["HorizonPlanner", "PoseOptions"]
