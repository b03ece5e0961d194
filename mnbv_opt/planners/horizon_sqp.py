"""A structure-exploiting SQP for the receding-horizon planner's NLP (:mod:`mnbv_opt.planners.horizon`).

The horizon NLP of :mod:`mnbv_opt.planners.pose_nlp` written as one SX graph has derivatives that
grow like N² (single shooting through every target's 9 x 9 Kalman chain: 2.7 million Jacobian and
10.7 million Hessian instructions at N = 10, five targets), too large to compile. This solver
solves the same problem from compiled kernels, closed forms and a little dense linear algebra
(docs/planners.md, "The horizon's solver"):

**Coordinates.** The iterate is the pose sequence itself, ``(r_j, R_j)`` for j = 1..N; a step is a
local perturbation of every pose, ``r_j + δr_j`` and ``R_j Exp(δθ_j)`` (body frame), scaled by the
limits: ``y_j = (δr_j / L, δθ_j / Θ)``. The rotations stay exact (Rodrigues' formula) and each
field-of-view row depends on one frame's perturbation only.

**The constraints.** Every kept target's predicted position inside the view at every frame, with the
margin (plus :data:`~mnbv_opt.planners.pose_nlp.MARGIN_PAD`); the travel ``‖r_j - r_{j-1}‖² / L² <= 1``;
the rotation ``(3 - tr(R_{j-1}ᵀ R_j)) / (2 - 2 cos Θ) <= 1`` (the chordal form of
``angle(R_{j-1}ᵀ R_j) <= Θ``, smooth at the identity); r_0, R_0 the current pose. These are the
constraints of the single-shooting NLP (the rotation row is a monotone function of its ‖v_j‖²), so
the two solve the same problem; the tests compare them.

**The objective's derivatives, exact.** One compiled kernel per (camera, criterion, motion model, N)
runs a target's Kalman chain along the poses (:func:`~mnbv_opt.planners.horizon_kernels.build_chain_kernel`, mapped over the targets).
With the optimal gain the update's first variation is ``(I - K H) dU (I - K H)ᵀ + K dS Kᵀ``, so with
``A_m = (I - K_m H) F`` and ``ψ_ml = A_m ⋯ A_{l+1} K_l`` a change of frame l's observation covariance
reaches frame j's position covariance as ``B_jl dS_l B_jlᵀ``, ``B_jl = H ψ_jl``: the gradients are
O(N²) products of 9 x 3 matrices instead of AD through the chain. The update is also a minimum over
gains of a function linear in (U, S), so its second-order term is ``-dK N dKᵀ`` (dK the gain's first
variation, N the innovation covariance); carried along the chain this gives the Hessian's coupling
part ``-2 Σ_m Σ_d Y_m[:, d]ᵀ Z_m Y_m[:, d]`` with ``Y_m = Σ_l ψ_ml dS_l Ẽ_ml`` linear in the
perturbations and ``Z_m`` a backward recursion (:func:`~mnbv_opt.planners.horizon_kernels.objective_hessian`); the frames' local parts
(the observation covariance's own curvature in its pose) come from a small kernel, and the
determinant's and largest eigenvalue's own curvature in P is added. The tests check all of it
against finite differences. The field-of-view, travel and rotation rows have small kernels with
their exact Hessians.

**The iteration.** A dense QP (DAQP through ``casadi.conic``; qpOASES when DAQP fails) in y, the
epigraph steps δt_j (supremum) and an elastic slack per frame on its field-of-view rows (penalty ν,
raised while the QP keeps a violation it could remove), on the rows that can bind within the trust
box (:func:`~mnbv_opt.planners.horizon_qp.may_bind`). The Lagrangian's Hessian is made positive definite without changing it on
the tangent space of the active rows (:func:`~mnbv_opt.planners.horizon_qp.convexified`), so the local convergence stays
quadratic. Globalization: an ℓ∞ trust box, a backtracking line search on the exact penalty merit
``f + ν · violation`` with a second-order correction of the field-of-view rows (their curvature in
the rotation causes the Maratos effect) and a filter-like acceptance of feasible points that decrease
f; after every step the limits are projected exactly (:func:`_onto_limits`) and the epigraph
variables reset to the current supremum. Converged when the step is below :data:`STEP_TOL` (scaled)
and the constraints hold to :data:`FEAS_TOL`; when :data:`MAX_ITER` is spent, the best feasible
iterate seen is returned (the last one may lie nanometres outside a row), and the planner may still
use it (:class:`~mnbv_opt.planners.horizon.HorizonPlanner`).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from mnbv_opt.geometry import exp_so3_many
from mnbv_opt.model.camera import StereoCamera
from mnbv_opt.model.filter import MotionModel
from mnbv_opt.planners.horizon_kernels import Kernels, chain, chain_values, kernels, mapped, objective_hessian
from mnbv_opt.planners.horizon_qp import active_rows, convexified, fov_rows, may_bind, solve_qp
from mnbv_opt.planners.pose_nlp import MARGIN_PAD

#: converged when the QP's scaled step is below this (max norm) and the constraints hold to FEAS_TOL
STEP_TOL = 1e-7
#: field-of-view rows in metres (below MARGIN_PAD: a converged target never falls short of the margin),
#: travel and rotation rows relative
FEAS_TOL = 5e-8
#: converged when the merit's predicted decrease is below this, relative to the objective
DECREASE_TOL = 1e-12
#: a feasible point where the line search finds no better one is accepted when the objective's
#: predicted decrease is below this (relative)
ACCEPT_DECREASE = 1e-8
#: the band of the objective per frame at the start (planner's scale) left as it is; outside, the
#: objective is rescaled to one per frame (rescaling the trace's too cost iterations in closed loop, measured)
RESCALE_BAND = (1e-2, 1e2)
#: converged to an acceptable level when feasible and the objective fell by less than STALL_RTOL
#: (relative) over the last STALL_STEPS accepted steps: the posterior traces then differ by less than
#: 0.01 %, far below what the filters' estimates can tell apart, while the steps may still crawl along
#: a nearly flat direction (a roll of a later frame) on curved field-of-view rows
STALL_STEPS = 3
STALL_RTOL = 1e-4
#: iterations per solve
MAX_ITER = 40
#: the first penalty of the merit and of the QP's elastic slacks (objective of order one per frame,
#: field-of-view rows in metres); raised to 1.1 times the multipliers when they exceed it, and tenfold
#: (once per iteration) when the QP keeps a slack, up to NU_MAX (a violation of 0.1 mm then costs one
#: frame's objective; larger values made both QP solvers fail on the ill-conditioned QPs, measured)
NU0 = 1.0
NU_MAX = 1e4
#: the QP's curvature on the epigraph steps and the elastic slacks (it only damps them: their optimal
#: values are set by the rows); 1e-2 keeps DAQP's dual well conditioned (1e-6 made it return points
#: off its rows, measured)
TAU = 1e-2
#: the QP's box on the scaled step (each pose moves by at most this many frames' limits per iteration)
TRUST = 1.0
TRUST_MIN = 1e-4


@dataclass(frozen=True)
class HorizonProblem:
    """One frame's horizon problem (what :func:`solve` needs; :class:`~mnbv_opt.planners.horizon.HorizonPlanner`
    fills it).

    ``Zo`` (k, 9), ``Uo`` (k, 9, 9): the objective targets' predictions ``ẑ_{k+1|k}``, ``U_{k+1|k}``
    (the kept targets, or the centroid's virtual target); ``X`` (N, n, 3) the kept targets' predicted
    positions at the N frames (in view with the margin m at every frame); ``r0``, ``R0`` the current
    pose; ``scale`` s; ``travel`` L and ``turn`` Θ the limits per frame (π: none); ``weights`` (N) the
    c_j; ``objective`` "supremum", "mean" or "centroid".
    """

    camera: StereoCamera
    model: MotionModel
    criterion: str
    objective: str
    Zo: np.ndarray
    Uo: np.ndarray
    X: np.ndarray
    r0: np.ndarray
    R0: np.ndarray
    margin: float
    scale: float
    travel: float
    turn: float
    weights: np.ndarray

    @property
    def steps(self) -> int:
        return int(self.X.shape[0])


class _Eval:
    """Everything at one iterate (the kernels' outputs, assembled)."""

    __slots__ = ("h", "Jh", "chain", "om", "fg", "fJ", "fH", "lg", "lJ", "lH", "f", "t", "viol", "ok", "r", "Rv")


def _evaluate(prob: HorizonProblem, K: Kernels, r: np.ndarray, R: np.ndarray, om: np.ndarray | None = None,
              mu: np.ndarray | None = None, lam: np.ndarray | None = None) -> _Eval:
    """The kernels at poses r (N, 3), R (N, 3, 3), with the Lagrangian's weights om (k, N) of the
    criteria, mu (N, n, 5) of the field-of-view rows and lam (N, 2) of the limit rows (for the Hessians).
    Without weights (a trial point of the line search): the values alone (``h``, ``fg``, ``lg``, ``f``,
    ``t``, ``viol``, ``ok``), from the chain's values kernel."""
    N, n = prob.steps, prob.X.shape[1]
    full = om is not None
    e = _Eval()
    e.r = r
    e.om = om
    e.Rv = Rv = np.ascontiguousarray(R.transpose(0, 2, 1)).reshape(N, 9)  # column-major vec per pose
    if full:
        e.chain = ch = chain(prob, K, r, Rv, om)
        e.h, e.Jh = ch["h"], ch["Jh"]
    else:
        e.h = chain_values(prob, K, r, Rv)
    V = mapped(K.fov, N * n)
    V.args[0][:] = np.repeat(r, n, axis=0).ravel()
    V.args[1][:] = np.repeat(Rv, n, axis=0).ravel()
    V.args[2][:] = prob.X.reshape(N * n, 3).ravel()
    V.args[3][:] = 0.0 if mu is None else mu.reshape(N * n, 5).ravel()
    V.args[4][:] = prob.margin + MARGIN_PAD
    V()
    # (copies: the buffers are overwritten by the next call, e.g. the line search's)
    e.fg = V.res[0].reshape(N, n, 5).copy()
    if full:
        e.fJ = V.res[1].reshape(N, n, 6, 5).transpose(0, 1, 3, 2).copy()
        e.fH = V.res[2].reshape(N, n, 6, 6).copy()
    Lk = mapped(K.limits, N)
    rp = np.vstack([prob.r0[None], r[:-1]])
    Rp = np.vstack([np.asarray(prob.R0).T.reshape(1, 9), Rv[:-1]])
    Lk.args[0][:] = rp.ravel()
    Lk.args[1][:] = Rp.ravel()
    Lk.args[2][:] = r.ravel()
    Lk.args[3][:] = Rv.ravel()
    Lk.args[4][:] = 0.0 if lam is None else lam.ravel()
    Lk.args[5][:] = 1.0 / prob.travel**2
    Lk.args[6][:] = 1.0 / (4.0 * math.sin(0.5 * prob.turn) ** 2) if prob.turn < math.pi else 0.0  # (2 - 2 cos Θ)
    Lk()
    e.lg = Lk.res[0].reshape(N, 2).copy()
    if full:
        e.lJ = Lk.res[1].reshape(N, 12, 2).transpose(0, 2, 1).copy()
        e.lH = Lk.res[2].reshape(N, 12, 12).copy()
    e.ok = bool(np.all(np.isfinite(e.h)) and np.all(np.isfinite(e.fg)) and (not full or np.all(np.isfinite(e.Jh))))
    sh = prob.scale * e.h
    c = prob.weights
    if prob.objective == "supremum":
        e.t = sh.max(0)
        e.f = float(c @ e.t)
    else:
        e.t = None
        e.f = float(c @ sh.mean(0))
    # violations: per frame, the worst field-of-view row (an l-infinity group), and each limit row
    # (measured against half the pad: the QP asks for the whole pad, the merit forgives what the rows'
    # curvature costs within the other half, so that steps are not refused for a few nanometres that
    # leave every target beyond the margin itself; Maratos, measured on the receding horizon)
    fv = (-e.fg).reshape(N, -1).max(1) - 0.25 * MARGIN_PAD
    lv = e.lg - 1.0
    if prob.turn >= math.pi:
        lv[:, 1] = -np.inf
    e.viol = np.concatenate([np.maximum(fv, 0.0), np.maximum(lv, 0.0).ravel()])
    return e


class _Rows:
    """The QP's rows and where each block of the iterate goes: the epigraph rows ``s (h_ij + Jh_ij y) -
    (t_j + δt_j) <= 0`` (frame-major, target i of frame j at row ``j k + i``; supremum only), then per
    frame the field-of-view rows ``fov + J y + e_j >= 0`` (5 per kept target, with frame j's elastic
    slack e_j), then per frame the travel and rotation rows ``limits + J y <= 1`` (frame j's row on
    y_{j-1} and y_j; the rotation row is void without a rotation limit)."""

    def __init__(self, N: int, n: int, k_epi: int, has_turn: bool):
        self.N, self.n, self.k_epi, self.has_turn = N, n, k_epi, has_turn
        ny, nt = 6 * N, N if k_epi else 0
        self.n_epi, self.nfov = k_epi * N, 5 * n * N
        f0, l0 = self.n_epi, self.n_epi + self.nfov
        j = np.arange(N)
        # field-of-view block of frame j: rows f0 + 5 n j + (0..5n), columns 6 j + (0..6)
        self.fov_r = (f0 + 5 * n * j[:, None, None] + np.arange(5 * n)[None, :, None]) + 0 * np.arange(6)
        self.fov_c = (6 * j[:, None, None] + np.arange(6)[None, None, :]) + 0 * np.arange(5 * n)[None, :, None]
        self.slack_r, self.slack_c = f0 + np.arange(self.nfov), ny + nt + np.arange(self.nfov) // (5 * n)
        # limit rows of frame j: rows l0 + 2 j + (0, 1), columns 6 (j - 1) + (0..12) (frame 0: its own 6)
        self.lim_r = (l0 + 2 * j[:, None, None] + np.arange(2)[None, :, None]) + 0 * np.arange(12)
        self.lim_c = 6 * (j[:, None, None] - 1) + np.arange(12)[None, None, :] + 0 * np.arange(2)[None, :, None]
        self.lim_ok = self.lim_c >= 0
        self.epi_c = ny + np.repeat(j, k_epi)

    def fill(self, A: np.ndarray, lba: np.ndarray, uba: np.ndarray, e: _Eval, scale: float, D: np.ndarray) -> None:
        """The rows at the iterate ``e``, scaled variables ``ξ = D y``."""
        N, ny = self.N, 6 * self.N
        f0, l0 = self.n_epi, self.n_epi + self.nfov
        A[:] = 0.0
        if self.k_epi:
            ke = self.n_epi
            A[:ke, :ny] = scale * e.Jh.transpose(1, 0, 2).reshape(ke, ny) * D
            A[np.arange(ke), self.epi_c] = -1.0
            lba[:ke] = -np.inf
            uba[:ke] = np.repeat(e.t, self.k_epi) - scale * e.h.T.ravel()
        A[self.fov_r, self.fov_c] = e.fJ.reshape(N, -1, 6) * D.reshape(N, 1, 6)
        A[self.slack_r, self.slack_c] = 1.0
        lba[f0:l0] = -e.fg.ravel()
        uba[f0:l0] = np.inf
        Dl = np.concatenate([np.zeros(6), D]).reshape(N + 1, 6)
        Dl = np.concatenate([Dl[:-1], Dl[1:]], axis=1)  # (the 12 columns' scales of frame j's rows)
        blk = e.lJ * Dl[:, None, :]
        A[self.lim_r[self.lim_ok], self.lim_c[self.lim_ok]] = blk[self.lim_ok]
        lba[l0:] = -np.inf
        uba[l0:] = (1.0 - e.lg).ravel()
        if not self.has_turn:
            A[l0 + 1::2] = 0.0
            uba[l0 + 1::2] = np.inf

    def multipliers(self, lam_a: np.ndarray, k: int, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The QP's row multipliers as ``om`` (k, N), ``mu`` (N, n, 5) and ``lam`` (N, 2)."""
        N, f0, l0 = self.N, self.n_epi, self.n_epi + self.nfov
        om = np.zeros((k, N))
        if self.k_epi:
            om[:] = np.maximum(lam_a[:f0], 0.0).reshape(N, k).T
        return om, np.minimum(lam_a[f0:l0], 0.0).reshape(N, n, 5), np.maximum(lam_a[l0:l0 + 2 * N], 0.0).reshape(N, 2)


def _onto_limits(prob: HorizonProblem, r: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The poses with every step pulled back onto its travel and rotation limits, frame by frame (the
    second-order correction of a trial step: the limit rows are the curved ones, and their projection
    is exact and cheap). A rotation ``Q = R_{j-1}ᵀ R_j`` by more than Θ (and less than π) becomes
    ``Exp(Θ u)``, u the axis ``vee(Q - Qᵀ) / |vee(Q - Qᵀ)|`` (:func:`~mnbv_opt.geometry.log_so3_small`'s
    direction), by Rodrigues' formula."""
    rp, Rp = prob.r0, prob.R0
    L, turn = prob.travel, prob.turn
    capped = turn < math.pi
    if capped:
        tr_min = 1.0 + 2.0 * math.cos(turn)
        st, ct = math.sin(turn), 1.0 - math.cos(turn)
    for j in range(len(r)):
        d = r[j] - rp
        nd = math.sqrt(float(d @ d))
        if nd > L:
            r[j] = rp + d * (L / nd)
        if capped:
            Q = Rp.T @ R[j]
            if Q[0, 0] + Q[1, 1] + Q[2, 2] < tr_min:
                u = np.array([Q[2, 1] - Q[1, 2], Q[0, 2] - Q[2, 0], Q[1, 0] - Q[0, 1]])
                u /= math.sqrt(float(u @ u))
                Ku = np.array([[0.0, -u[2], u[1]], [u[2], 0.0, -u[0]], [-u[1], u[0], 0.0]])
                R[j] = Rp @ (np.eye(3) + st * Ku + ct * (Ku @ Ku))
        rp, Rp = r[j], R[j]
    return r, R


def solve(prob: HorizonProblem, r: np.ndarray, R: np.ndarray, lam0: dict | None = None,
          max_iter: int = MAX_ITER, stall_rtol: float = STALL_RTOL) -> dict:
    """Solve the horizon NLP from the poses r (N, 3), R (N, 3, 3) (module docstring).

    ``lam0``: multipliers of an earlier solve (``om``, ``mu``, ``lam``) or None; ``stall_rtol``: the
    acceptable-level stop (:data:`STALL_RTOL`; 0: none, converge to :data:`STEP_TOL`). Returns a dict with
    ``status`` ("Solve_Succeeded", "Solved_To_Acceptable_Level" (no step helps the merit, the predicted
    decrease below :data:`ACCEPT_DECREASE`), "Maximum_Iterations_Exceeded", "Search_Direction_Becomes_Too_Small",
    "Infeasible_Problem_Detected", "Invalid_Number_Detected", "QP_Failed"), ``iterations``, ``r``, ``R`` (the poses), ``h`` (k, N) the
    criteria at them, ``lam`` (the multipliers, for a warm start), ``viol`` (the largest violation),
    ``history`` (per accepted step: objective, scaled step, violation, step length), ``last_step``
    (the last QP's scaled step), ``f`` and ``f_start`` (the objective at the end and at the start, in
    the solver's normalized scale) and ``viol_start``.
    """
    K = kernels(prob.camera, prob.criterion, prob.model, prob.steps)
    N, n, k = prob.steps, prob.X.shape[1], prob.Zo.shape[0]
    sup = prob.objective == "supremum"
    r, R = np.array(r, float), np.array(R, float)
    c = np.asarray(prob.weights, float)
    if lam0 is None:
        om = np.zeros((k, N))
        if sup:
            om[0, :] = c  # (a feasible dual start: Σ_i ω_ij = c_j)
        mu, lam = np.zeros((N, n, 5)), np.zeros((N, 2))
    else:
        om, mu, lam = (np.array(lam0[key], float) for key in ("om", "mu", "lam"))
    def weights(om):
        return prob.scale * (om if sup else np.repeat(c[None, :] / k, k, axis=0))

    D = np.tile(np.r_[np.full(3, prob.travel), np.full(3, prob.turn)], N)  # ξ = D y
    ny = 6 * N
    nt = N if sup else 0
    nv = ny + nt + N  # y, δt, the elastic slacks
    rows = _Rows(N, n, k if sup else 0, prob.turn < math.pi)
    rows_epi = [(i, j) for j in range(N) for i in range(k)] if sup else []  # (the epigraph rows' (i, j))
    n_epi, nfov = rows.n_epi, rows.nfov
    nc = n_epi + nfov + 2 * N
    A = np.zeros((nc, nv))
    Hq = np.zeros((nv, nv))
    lba, uba = np.zeros(nc), np.zeros(nc)
    lbx = np.r_[np.full(ny, -TRUST), np.full(nt, -np.inf), np.zeros(N)]
    ubx = np.r_[np.full(ny, TRUST), np.full(nt, np.inf), np.full(N, np.inf)]
    nu = NU0
    delta = TRUST  # the trust radius (scaled, max norm): shrunk after short steps, regrown after full ones
    status, its = "Maximum_Iterations_Exceeded", 0
    history = []  # per accepted step: (objective, scaled step, violation, step length)
    last_step = math.inf
    e = _evaluate(prob, K, r, R, weights(om), mu, lam)
    if not e.ok:
        return {"status": "Invalid_Number_Detected", "iterations": 0}
    # the objective rescaled to N at the start when it is far from order one per frame (RESCALE_BAND): the
    # tolerances and the Hessian's floor assume that order, which s = 1 / max h(prior) gives the trace
    # but not the determinant (its posterior values are orders of magnitude below the prior's);
    # multipliers in and out in the caller's scale
    gain = 1.0
    if math.isfinite(e.f) and e.f > 0 and not RESCALE_BAND[0] <= e.f / N <= RESCALE_BAND[1]:
        gain = N / e.f
    if gain != 1.0:
        prob = dataclasses.replace(prob, scale=prob.scale * gain)
        mu, lam = mu * gain, lam * gain
        e = _evaluate(prob, K, r, R, weights(om), mu, lam)
    f_start, viol_start = e.f, float(e.viol.max(initial=0.0))
    best = (r.copy(), R.copy(), om, mu, lam, e) if viol_start <= FEAS_TOL else None  # (the best feasible iterate)
    for its in range(1, max_iter + 1):  # noqa: B007 (the count is returned)
        # ---- the QP at the iterate: its constraint rows (layout: :class:`_Rows`)
        rows.fill(A, lba, uba, e, prob.scale, D)
        # its Hessian: the Lagrangian's, exact, in the scaled variables (y, δt)
        Hf = objective_hessian(prob, K, e)
        for l in range(N):
            b = slice(6 * l, 6 * l + 6)
            Hf[b, b] += e.fH[l].sum(0)
            lo = slice(6 * (l - 1), 6 * l + 6) if l else b
            Hf[lo, lo] += e.lH[l] if l else e.lH[l][6:, 6:]
        Hq[:] = 0.0
        Hq[:ny, :ny] = D[:, None] * Hf * D[None, :]
        Hq[ny:, ny:] = np.eye(nt + N) * TAU
        if not np.all(np.isfinite(Hq)):
            status = "Invalid_Number_Detected"
            break
        Hq[:ny + nt, :ny + nt] = convexified(Hq[:ny + nt, :ny + nt], A[:, :ny + nt],
                                              active_rows(rows_epi, om, mu, lam, prob.turn < math.pi))
        grad = np.zeros(nv)
        if sup:
            grad[ny:ny + nt] = c
        else:
            grad[:ny] = (weights(om)[:, :, None] * e.Jh).sum((0, 1)) * D
        grad[ny + nt:] = nu
        lbx[:ny], ubx[:ny] = -delta, delta
        keep = may_bind(A, lba, uba, delta, ny, nt, n_epi, N)
        for _ in range(2):  # (ν raised once, up to NU_MAX, when the QP keeps an elastic slack: a violation)
            grad[ny + nt:] = nu
            ok, d, lam_a = solve_qp(Hq, grad, A, lba, uba, lbx, ubx, keep)
            if not ok or d[ny + nt:].max(initial=0.0) <= 1e-12 or nu >= NU_MAX:
                break
            nu *= 10.0
        if not ok:
            status = "QP_Failed"
            break
        y = d[:ny]
        # the QP's multipliers, in the problem's layout (CasADi's sign: lam_a > 0 at an upper bound)
        om_q, mu_q, lam_q = rows.multipliers(lam_a, k, n)
        # ---- the merit and the line search
        # (exact for the grouped l1 merit: ν above every frame's Σ|μ| and every limit row's λ)
        nu = max(nu, 1.1 * float(np.abs(mu_q).reshape(N, -1).sum(1).max(initial=0.0)),
                 1.1 * float(lam_q.max(initial=0.0)))
        viol_lin = np.r_[d[ny + nt:], np.zeros(2 * N)]
        phi0 = e.f + nu * e.viol.sum()
        # (f's linear model for the supremum: Σ c_j (t_j + δt_j), t_j the current supremum)
        fder = float(c @ d[ny:ny + nt]) if sup else float(grad[:ny] @ y)
        dirder = fder - nu * (e.viol.sum() - viol_lin.sum())
        last_step = float(np.abs(y).max(initial=0.0))
        if last_step <= STEP_TOL and e.viol.max(initial=0.0) <= FEAS_TOL:
            om, mu, lam = om_q, mu_q, lam_q
            status = "Solve_Succeeded"
            break
        if (-dirder <= DECREASE_TOL * max(1.0, abs(e.f)) and e.viol.max(initial=0.0) <= FEAS_TOL
                and float(np.abs(y).max(initial=0.0)) <= 100 * STEP_TOL):
            om, mu, lam = om_q, mu_q, lam_q
            status = "Solve_Succeeded"
            break
        alpha, accepted = 1.0, None
        for _ in range(30):
            xi = (alpha * y * D).reshape(N, 6)
            r1, R1 = _onto_limits(prob, r + xi[:, :3], R @ exp_so3_many(xi[:, 3:]))
            om1, mu1, lam1 = om + alpha * (om_q - om), mu + alpha * (mu_q - mu), lam + alpha * (lam_q - lam)
            e1 = _evaluate(prob, K, r1, R1)
            # the merit's Armijo test, or (a filter's second door: the Maratos effect of the curved
            # rows near a solution) a feasible point with the objective's own sufficient decrease
            if e1.ok and (e1.f + nu * e1.viol.sum() <= phi0 + 1e-4 * alpha * min(dirder, 0.0) + 1e-14 * abs(phi0) or
                          (e1.viol.max(initial=0.0) <= FEAS_TOL and
                           e1.f <= e.f + 1e-4 * alpha * min(fder, 0.0) + 1e-14 * abs(e.f))):
                accepted = (r1, R1, om1, mu1, lam1, e1)
                break
            if alpha == 1.0 and e1.ok and e1.viol.sum() > e.viol.sum():
                # a second-order correction (the Maratos effect of the field-of-view rows' curvature in the
                # rotation): the same QP with those rows shifted by their nonlinear residual at the trial point
                res_fov = (e1.fg - e.fg - np.einsum("jiab,jb->jia", e.fJ, xi)).ravel()
                lba_c = lba.copy()
                lba_c[n_epi: n_epi + nfov] -= res_fov
                okc, dc, _ = solve_qp(Hq, grad, A, lba_c, uba, lbx, ubx, keep | fov_rows(nc, n_epi, nfov))
                if okc:
                    xc = (dc[:ny] * D).reshape(N, 6)
                    r2, R2 = _onto_limits(prob, r + xc[:, :3], R @ exp_so3_many(xc[:, 3:]))
                    e2 = _evaluate(prob, K, r2, R2)
                    if e2.ok and e2.f + nu * e2.viol.sum() <= phi0 + 1e-4 * min(dirder, 0.0) + 1e-14 * abs(phi0):
                        accepted = (r2, R2, om_q, mu_q, lam_q, e2)
                        break
            alpha *= 0.5
        if accepted is None:
            if e.viol.max(initial=0.0) > FEAS_TOL:
                status = "Infeasible_Problem_Detected"
            elif -fder <= ACCEPT_DECREASE * max(1.0, abs(e.f)):  # (no step helps the merit, and none would help much)
                status = "Solved_To_Acceptable_Level"
            else:
                status = "Search_Direction_Becomes_Too_Small"
            break
        r, R, om, mu, lam, _ = accepted
        e = _evaluate(prob, K, r, R, weights(om), mu, lam)  # (the derivatives at the accepted point)
        if not e.ok:
            status = "Invalid_Number_Detected"
            break
        ymax = float(np.abs(y).max(initial=0.0))
        if alpha < 1.0:  # (shrunk to a little more than the step taken)
            delta = max(min(4.0 * alpha, 1.0) * ymax, TRUST_MIN)
        elif ymax >= 0.99 * delta:
            delta = min(2.0 * delta, TRUST)
        history.append((e.f, ymax, float(e.viol.max(initial=0.0)), alpha))
        if history[-1][2] <= FEAS_TOL and (best is None or e.f < best[-1].f):
            best = (r.copy(), R.copy(), om, mu, lam, e)
        if (len(history) > STALL_STEPS and history[-1][2] <= FEAS_TOL
                and history[-1 - STALL_STEPS][0] - e.f <= stall_rtol * abs(e.f)):
            status = "Solved_To_Acceptable_Level"  # (feasible, and the objective has stopped moving)
            break
    if (status == "Maximum_Iterations_Exceeded" and best is not None
            and (e.viol.max(initial=0.0) > FEAS_TOL or best[-1].f < e.f)):
        # the budget ran out at a point that is infeasible (or worse than one seen): the best feasible
        # iterate instead (the planner then uses it if it improves on the start; riding the constraints
        # over many frames, the iterates may alternate between feasible and a few nanometres outside)
        r, R, om, mu, lam, e = best
    return {"status": status, "iterations": its, "r": r, "R": R, "h": e.h, "viol": float(e.viol.max(initial=0.0)),
            "lam": {"om": om, "mu": mu / gain, "lam": lam / gain}, "history": history, "last_step": last_step,
            "f": e.f, "f_start": f_start, "viol_start": viol_start}


__all__ = ["HorizonProblem", "solve", "STEP_TOL", "FEAS_TOL", "MAX_ITER", "STALL_RTOL"]
