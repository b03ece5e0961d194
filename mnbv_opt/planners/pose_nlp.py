"""The pose-sequence NLP of the planners on the true objective (:mod:`mnbv_opt.planners.direct`,
:mod:`mnbv_opt.planners.horizon`): its graph, cached solvers and the independent check of its answer.

For N frames ahead (N = 1: the direct planner) the decision variables are, frame by frame, a scaled
translation ``u_j`` and a scaled rotation vector ``v_j``::

    r_j = r_{j-1} + L u_j,        R_j = R_{j-1} Exp(Θ v_j),        ‖u_j‖² <= 1,  ‖v_j‖² <= 1

(L the travel limit per frame, Θ the rotation limit per frame, π without one), and for the supremum
an epigraph variable ``t_j`` per frame. The objective, over the "objective targets" (the kept targets
for the supremum and the mean, one virtual target for the centroid)::

    supremum:  Σ_j c_j t_j   with  s κ_i h(Ξ_ij) <= t_j  for every objective target i
    mean:      Σ_j c_j s Σ_i κ_i h(Ξ_ij) / Σ_i κ_i
    centroid:  Σ_j c_j s h(Ξ_j)

h the criterion (trace, det, max_eig), Ξ_ij target i's position covariance after the update of frame j
(:mod:`mnbv_opt.model.posterior`: Lemma 2.1 for N = 1, the Kalman chain for N > 1), κ_i ∈ {0, 1} the
keep mask, s = 1 / max_i κ_i h(prior_i) a scale that makes the objective of order one, c_j = 1 but
the last, c_N = the terminal weight. Constraints at every frame: every kept target's predicted
position (``H Φ^{j-1} ẑ``) inside the signed field of view (14) with the margin m (plus
:data:`MARGIN_PAD`, so that the solver's tolerance never leaves a target short of m); a lost
target's rows get the bounds ±inf.

Why these coordinates (docs/planners.md): a rotation as nine matrix entries needs six
equality constraints and turns a rotation limit into a trace row; exponential coordinates about the
previous frame's rotation have six unconstrained variables per frame, the rotation is exact by
construction (Rodrigues' formula, orthonormal to rounding), and the rotation limit is the ball
``‖v‖ <= 1``. Scaling u and v by the limits puts every variable in [-1, 1]; the warm start is the
previous frame's step (the camera keeps moving).

The solver: CasADi's ``sqpmethod`` with the dense active-set QP solver DAQP and the exact Hessian
(its negative eigenvalues clipped, ``convexify_strategy = eigen-clip``), its oracle compiled to C and
cached (:func:`~mnbv_opt.compiled.compiled_nlpsol`); Ipopt (same oracle) is the fallback of a failed
SQP solve. Built once per (camera, n, N, objective, criterion, motion model), cached in the process.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from mnbv_opt.compiled import BufferedSolver, compiled_nlpsol
from mnbv_opt.geometry import exp_so3, fov_slack_min
from mnbv_opt.model.camera import StereoCamera
from mnbv_opt.model.filter import MotionModel
from mnbv_opt.model.posterior import sx_fused_at_pose, sx_horizon_covariances
from mnbv_opt.model.symbolic import sx_criterion, sx_exp_so3, sx_fov_linear

#: what the planners on the true objective minimize over the targets (see the module docstring)
POSE_OBJECTIVES = ("supremum", "mean", "centroid")
#: the solvers: "sqp" (sqpmethod + DAQP, the default) and "ipopt" (the fallback, and a second method)
SOLVERS = ("sqp", "ipopt")
#: the field-of-view rows ask for this much more than the margin (m): the solvers' constraint
#: tolerance (1e-8, ``tol_pr`` and Ipopt's ``constr_viol_tol``) then never leaves a target short of the
#: margin at the returned pose (a tenth of a micrometre: far below a pixel's footprint)
MARGIN_PAD = 1e-7
#: the accepted pose's checks: orthonormality of R (max entry of RᵀR - I), and the travel and turn
#: over their limits by at most rounding (relative)
ORTHO_TOL = 1e-10
LIMIT_RTOL = 1e-12
#: a scaled translation or rotation vector the solver left outside its unit ball by at most this much
#: (relative; the constraint tolerance on ‖u‖² is 1e-8) is pulled back onto it before the check: the
#: pose moves by at most 1e-7 of a frame's travel and turn, nanometres, far inside :data:`MARGIN_PAD`
PULL_RTOL = 1e-7

#: above this many frames the solvers approximate the Hessian by L-BFGS. The exact Hessian of the
#: Kalman chain grows like N² in size (for five targets about 2.3 million SX instructions at N = 5 and
#: 10.7 million at N = 10: too large to compile, slow on the virtual machine), but the SQP with
#: L-BFGS did not converge within its iterations on the horizon problem (measured at N = 5): up to 5
#: frames the exact Hessian is used, on the virtual machine where its code is too large to compile
EXACT_HESSIAN_STEPS = 5

SQP_OPTIONS = {
    "qpsol": "daqp",
    "qpsol_options": {"error_on_fail": False},
    "convexify_strategy": "eigen-clip",
    "tol_pr": 1e-8,  # (1e-9 stalled at 2-7e-9 on horizon problems: the QP's own accuracy)
    "tol_du": 1e-7,
    "max_iter": 50,
    "print_iteration": False,
    "print_header": False,
    "print_status": False,
    "print_time": False,
    "error_on_fail": False,
    "show_eval_warnings": False,  # a trial step behind the camera gives a NaN: the solver steps back, the user needs no line
}
IPOPT_OPTIONS = {
    "ipopt": {"print_level": 0, "sb": "yes", "tol": 1e-9, "constr_viol_tol": 1e-8, "bound_relax_factor": 0.0, "mu_strategy": "adaptive",
              "mu_oracle": "loqo", "max_iter": 200, "warm_start_init_point": "yes", "mu_init": 1e-4,
              "warm_start_bound_push": 1e-6, "warm_start_mult_bound_push": 1e-6},
    "print_time": False,
    "error_on_fail": False,
    "show_eval_warnings": False,
}


@dataclass
class NLPLayout:
    """The layout of the pose NLP's variables and rows for n targets over N = ``steps`` frames (shared
    by :class:`PoseNLP` and the horizon planner's structured solver, whose warm starts use it):
    ``x = [u_1, v_1, ..., u_N, v_N, t_1..t_N]`` (the t only for the supremum); rows frame by frame:
    the epigraph rows (supremum), the 5 n field-of-view rows, ‖u‖², ‖v‖²."""

    n: int
    steps: int
    objective: str

    @property
    def n_obj(self) -> int:
        return 1 if self.objective == "centroid" else self.n

    @property
    def epigraph(self) -> bool:
        return self.objective == "supremum"

    @property
    def rows_per_step(self) -> int:
        return (self.n_obj if self.epigraph else 0) + 5 * self.n + 2

    @property
    def nx(self) -> int:
        return 6 * self.steps + (self.steps if self.epigraph else 0)

    @property
    def ng(self) -> int:
        return self.rows_per_step * self.steps


@dataclass
class PoseNLP(NLPLayout):
    """The NLP of N frames for one (camera, n, N, objective, criterion, motion model) (module docstring).

    Layout (:class:`NLPLayout`): ``x = [u_1, v_1, ..., u_N, v_N, t_1..t_N]``; ``p = [Z (d n),
    vec U (d² n), κ (n), Zo, vec Uo (the centroid's virtual target, else empty), r0, vec R0, m, s, L, Θ,
    c_N]`` (positions and position covariances, d = 3, in the "fused" form; full states, d = 9, in
    the "kalman" form); ``g`` frame by frame: the epigraph rows (supremum), the 5 n field-of-view rows, ‖u‖², ‖v‖².
    ``criteria(x, p)`` gives h(Ξ_ij) unscaled, objective targets × frames.
    """

    camera: StereoCamera = None
    criterion: str = "trace"
    model: MotionModel | None = None
    form: str = "kalman"
    nlp: dict = field(default_factory=dict)
    criteria: ca.Function | None = None
    build_seconds: float = 0.0
    solvers: dict = field(default_factory=dict)
    solver_seconds: dict = field(default_factory=dict)

    @property
    def dim(self) -> int:
        return 3 if self.form == "fused" else 9

    def solver(self, kind: str) -> BufferedSolver:
        """The buffered solver ``kind`` (:data:`SOLVERS`), built (and its oracle compiled) on first use."""
        B = self.solvers.get(kind)
        if B is None:
            t0 = time.perf_counter()
            plugin, opts = ("sqpmethod", SQP_OPTIONS) if kind == "sqp" else ("ipopt", IPOPT_OPTIONS)
            if self.steps > EXACT_HESSIAN_STEPS:
                opts = dict(opts)
                if kind == "sqp":
                    opts["hessian_approximation"] = "limited-memory"
                else:
                    opts["ipopt"] = {**opts["ipopt"], "hessian_approximation": "limited-memory"}
            name = f"pose_nlp_{self.objective}_{self.criterion}_{self.n}_{self.steps}_{kind}"
            # (Ipopt is the fallback: its oracle compiles with the quick flags, see compiled_nlpsol)
            B = self.solvers[kind] = BufferedSolver(compiled_nlpsol(name, plugin, self.nlp, opts, fast=kind == "sqp"))
            self.solver_seconds[kind] = time.perf_counter() - t0
        return B

    def bounds(self, keep: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(lbg, ubg)`` for a keep mask: the lost targets' field-of-view rows unbounded."""
        lo, hi = [], []
        k5 = np.repeat(np.asarray(keep, bool), 5)
        for _ in range(self.steps):
            if self.epigraph:
                lo.append(np.full(self.n_obj, -np.inf))
                hi.append(np.zeros(self.n_obj))
            lo.append(np.where(k5, 0.0, -np.inf))
            hi.append(np.full(5 * self.n, np.inf))
            lo.append(np.full(2, -np.inf))
            hi.append(np.ones(2))
        return np.concatenate(lo), np.concatenate(hi)


def _poses(steps, r0, R0, L, T, x):
    poses, r, R = [], r0, R0
    for j in range(steps):
        u, v = x[6 * j: 6 * j + 3], x[6 * j + 3: 6 * j + 6]
        r = r + L * u
        R = ca.mtimes(R, sx_exp_so3(T * v))
        poses.append((r, R, u, v))
    return poses


_CACHE: dict = {}
_LOCK = threading.Lock()


#: the two forms of the posterior: "fused" (Lemma 2.1 on the position block, one frame: the direct
#: planner) and "kalman" (the full state's Kalman update and prediction, any N: the horizon planner)
FORMS = ("fused", "kalman")


def build_pose_nlp(camera: StereoCamera, n: int, steps: int, objective: str, criterion: str,
                   model: MotionModel | None = None, form: str = "kalman") -> PoseNLP:
    """The cached :class:`PoseNLP`; ``form`` one of :data:`FORMS` ("fused" needs ``steps = 1``,
    "kalman" the ``model``, whose Φ and W are constants of the graph)."""
    if form not in FORMS or (form == "fused" and steps != 1) or (form == "kalman" and model is None):
        raise ValueError(f"bad pose NLP form {form!r} for {steps} steps (model given: {model is not None})")
    key = (camera, int(n), int(steps), objective, criterion, model if form == "kalman" else None, form)
    with _LOCK:
        prob = _CACHE.get(key)
        if prob is None:
            prob = _CACHE[key] = _build(*key)
        return prob


def _build(camera, n, steps, objective, criterion, model, form) -> PoseNLP:
    t0 = time.perf_counter()
    d = 3 if form == "fused" else 9
    n_obj = 1 if objective == "centroid" else n
    epi = objective == "supremum"
    x = ca.SX.sym("x", 6 * steps + (steps if epi else 0))
    Z = ca.SX.sym("Z", d, n)
    Uv = ca.SX.sym("U", d * d, n)
    kappa = ca.SX.sym("kappa", n)
    if objective == "centroid":  # one virtual target (mean state, mean covariance of the kept targets)
        Zo, Uvo = ca.SX.sym("Zo", d, 1), ca.SX.sym("Uo", d * d, 1)
        extra = [Zo, Uvo]
    else:  # the targets themselves
        Zo, Uvo, extra = Z, Uv, []
    r0, R0 = ca.SX.sym("r0", 3), ca.SX.sym("R0", 3, 3)
    m, s, L, T, cN = (ca.SX.sym(k) for k in ("m", "s", "L", "T", "cN"))
    p = ca.vertcat(ca.vec(Z), ca.vec(Uv), kappa, *[ca.vec(e) for e in extra], r0, ca.vec(R0), m, s, L, T, cN)
    poses = _poses(steps, r0, R0, L, T, x)

    if form == "fused":
        r1, R1 = poses[0][0], poses[0][1]
        crit = [[sx_criterion(sx_fused_at_pose(camera, ca.reshape(Uvo[:, i], 3, 3), Zo[:, i], r1, R1), criterion)]
                for i in range(n_obj)]
        fov_pos = [[Z[:, i]] for i in range(n)]
    else:
        F, W = ca.DM(model.F), ca.DM(model.W)
        crit = []
        for i in range(n_obj):
            Us = sx_horizon_covariances(camera, Zo[:, i], ca.reshape(Uvo[:, i], 9, 9), [(q[0], q[1]) for q in poses],
                                        F, W)
            crit.append([sx_criterion(U[:3, :3], criterion) for U in Us])
        fov_pos = []
        for i in range(n):
            z, col = Z[:, i], []
            for j in range(steps):
                if j:
                    z = ca.mtimes(F, z)
                col.append(z[:3])
            fov_pos.append(col)
    weights = [1.0] * (steps - 1) + [cN]
    g, f = [], 0
    wsum = ca.fmax(ca.sum1(kappa), 1.0)
    for j, (r, R, u, v) in enumerate(poses):
        # a lost target's terms are exactly 0 (if_else, not κ · h: a NaN of its h would poison the NLP)
        if epi:
            t = x[6 * steps + j]
            g += [s * ca.if_else(kappa[i] > 0, crit[i][j], 0) - t for i in range(n_obj)]
            f += weights[j] * t
        elif objective == "mean":
            f += weights[j] * s * sum(ca.if_else(kappa[i] > 0, crit[i][j], 0) for i in range(n)) / wsum
        else:
            f += weights[j] * s * crit[0][j]
        g += [sx_fov_linear(camera, ca.mtimes(R.T, fov_pos[i][j] - r)) - m - MARGIN_PAD for i in range(n)]
        g += [ca.sumsqr(u), ca.sumsqr(v)]
    nlp = {"x": x, "p": p, "f": f, "g": ca.vertcat(*g)}
    criteria = ca.Function("pose_nlp_criteria", [x, p], [ca.blockcat(crit) if n_obj * steps > 1 else crit[0][0]])
    return PoseNLP(camera=camera, n=n, steps=steps, objective=objective, criterion=criterion, model=model, form=form,
                   nlp=nlp,
                   criteria=criteria, build_seconds=time.perf_counter() - t0)


# ------------------------------------------------------------------------------------ evaluation
def pose_sequence(x: np.ndarray, steps: int, r0, R0, L: float, T: float) -> list[tuple[np.ndarray, np.ndarray]]:
    """The poses ``(r_j, R_j)`` of a solution ``x`` in numpy (the graph's formulas)."""
    out, r, R = [], np.asarray(r0, float), np.asarray(R0, float)
    for j in range(steps):
        u, v = x[6 * j: 6 * j + 3], x[6 * j + 3: 6 * j + 6]
        r = r + L * u
        R = R @ exp_so3(T * v)
        out.append((r, R))
    return out


def onto_ball(x: np.ndarray, steps: int) -> np.ndarray:
    """``x`` with every u_j and v_j pulled back onto the unit ball if the solver left it by at most
    :data:`PULL_RTOL` (beyond that, unchanged: the check then refuses the pose)."""
    x = np.array(x, float)
    for j in range(steps):
        for a in (6 * j, 6 * j + 3):
            nrm = math.sqrt(float(x[a: a + 3] @ x[a: a + 3]))
            if 1.0 < nrm <= 1.0 + PULL_RTOL:
                x[a: a + 3] /= nrm
    return x


def check_pose(camera: StereoCamera, r0, R0, r, R, X: np.ndarray, margin: float, max_travel: float,
               max_turn: float) -> list[str]:
    """The independent check of a planned pose (numpy only): R a rotation to :data:`ORTHO_TOL`, the
    travel and the turn within their limits, every target X (kept, predicted; (k, 3)) inside the
    signed view with the margin. Returns the problems found (empty: accepted)."""
    problems = []
    err = float(np.abs(R.T @ R - np.eye(3)).max())
    if not err <= ORTHO_TOL:
        problems.append(f"R is not a rotation (max |RᵀR - I| = {err:.2e})")
    if not np.linalg.det(R) > 0:
        problems.append("det R <= 0")
    moved = float(np.linalg.norm(np.asarray(r) - r0))
    if not moved <= max_travel * (1 + LIMIT_RTOL):
        problems.append(f"moved {moved:.6g} m > the travel limit {max_travel:.6g} m")
    if max_turn < math.pi:
        # the angle from ‖R - R0‖_F = 2√2 sin(θ/2): accurate for small angles, where acos of the
        # trace loses half the digits
        turned = 2.0 * math.asin(min(1.0, float(np.linalg.norm(np.asarray(R) - R0)) / (2.0 * math.sqrt(2.0))))
        if not turned <= max_turn * (1 + LIMIT_RTOL) + 1e-15:
            problems.append(f"turned {turned:.6g} rad > the rotation limit {max_turn:.6g} rad")
    if len(X):
        s = float(fov_slack_min(camera, (X - r) @ R).min())
        if not s >= margin:
            problems.append(f"a kept target's predicted slack {s:.3e} m is below the margin {margin:.3e} m")
    return problems


__all__ = ["NLPLayout", "PoseNLP", "build_pose_nlp", "pose_sequence", "onto_ball", "check_pose", "POSE_OBJECTIVES", "SOLVERS",
           "MARGIN_PAD"]
