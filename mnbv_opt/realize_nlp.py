"""Realizing the next best view as a nonlinear program solved by Ipopt (through ``casadi.nlpsol``).

The NLP (the world-frame stage (13)-(19) of the paper, with the barrier replaced by hard constraints)::

    minimize over r ∈ R³, R ∈ R^{3x3}
        ψ(r, R) + μ_m (‖r - r0‖² + ‖R - R0‖_F²)                   ψ = ‖R p_o - x̂_o + r‖²   (13)
    subject to
        (RᵀR - I)_{jk} = 0,  1 <= j <= k <= 3                      (6 independent equalities)
        det R >= 0                                                 (rules out reflections)
        g(Rᵀ(x̂_i - r)) >= margin,  i = 1..n                        (14) via (15), 5 per target

where ``g(p) = ((wz-bf)/(2f) - x, (wz-bf)/(2f) + x, wz/(2f) - y, wz/(2f) + y, z - bf/w)`` is the signed
field-of-view set (14) written as five smooth inequalities in metres (:func:`sx_fov_linear`). Unlike
the squared φ of (17) these are negative behind the camera, so the mirrored region is excluded.

Design choices
--------------
* **Rotation as nine entries.** The six upper-triangle entries of ``RᵀR = I`` are independent
  (their Jacobian has full rank 6 on O(3)); ``det R = 1`` as an extra *equality* makes the
  Jacobian rank-deficient and breaks LICQ (MODEL.md), so orientation is fixed by ``det R >= 0``
  instead, which is inactive at every rotation (det R = 1) and only rules out reflections.
* **Motion term.** ψ = 0 on a whole family of poses (any R with ``r = x̂_o - R p_o``), so ψ alone
  has no isolated minimizer and Ipopt's Hessian is singular there. The term
  ``μ_m (‖r - r0‖² + ‖R - R0‖_F²)`` (``motion_weight`` μ_m, default 1e-6) picks, among the
  minimizers, the one closest to the current pose (r0, R0). Its effect on ψ is tiny but not zero:
  stationarity in r gives ``e = R p_o - x̂_o + r = -μ_m (r - r0) + (field-of-view multiplier terms)``,
  so in the realizable case ψ ≈ μ_m² ‖r - r0‖² (about 1e-15 m² for centimetre moves); when the
  least-motion pose lies on a field-of-view boundary the multipliers are of order μ_m ‖∇ motion‖ and
  ψ grows to ~1e-10 m² for metre-scale moves (|e| ≈ 10 µm). In a field-of-view-binding instance ψ
  exceeds its constrained minimum by a similarly small amount (≈ 1e-11 relative in the tests). The
  reported ``psi`` is ψ (13) at the returned pose, never the regularized objective (that one is
  ``extra["objective"]``).
* **A local method.** The feasible set is not convex (rolling about the optical axis fits a wide
  target set along the image diagonal; viewing from another side changes the apparent spread), so
  a binding instance can have several local minima of ψ. The NLP returns the one reached from the
  current pose (cold) or the warm point, which is what a camera that moves continuously needs;
  it is not a global optimizer.
* **Hard constraints and exact feasibility.** ``bound_relax_factor = 0`` so Ipopt does not relax
  ``g >= margin`` by its default 1e-8; together with ``tol`` the returned pose satisfies every
  constraint to about ``tol``. The result is then checked independently (numpy): ``‖RᵀR - I‖ <=
  1e-8`` (max entry), ``det R > 0`` and every signed slack ``>= margin - 1e-9``.
* **Built once, solved many times.** The SX graph and the Ipopt solver are built once per
  (camera, n) (and per option set) and cached; targets, p_o, x̂_o, r0, R0, margin and μ_m are NLP
  parameters ``p``. Layout: ``p = [vec(X) (3n, target by target), p_o, x̂_o, r0, vec(R0), margin,
  μ_m]``; ``x = [r, vec(R)]`` with vec column-major (R's columns, the camera axes, one after another).
* **Barrier update.** ``mu_strategy = adaptive``: on random instances it took about 40 % fewer
  iterations than the monotone default, cold and warm; with LOQO's μ oracle (``mu_oracle = loqo``)
  instead of the quality function, a warm start from the neighbouring instance needs 2 iterations
  instead of 3 and a binding instance that sent the quality-function oracle to a poor basin (see
  the guard in :func:`realize_nlp`) is solved directly. ``fast_step_computation = yes`` skips the
  residual check of the KKT solves (~8 % per solve; these systems are tiny and well scaled).
  Ipopt's own per-solve set-up (options, MUMPS's analysis, allocations) is most of a warm solve's
  ~1.2-1.8 ms.
* **Warm starts.** A second solver with ``warm_start_init_point = yes``, a small ``mu_init`` and
  tiny bound pushes takes the primal point and both multiplier vectors of a previous solve
  (``Realization.extra["warm"]``).

:func:`slsqp_check` solves the same NLP independently: scipy's SLSQP on the same twelve variables,
with objective, constraints and Jacobians written out in numpy (no CasADi), from several starts. By
default it minimizes ψ itself (``motion_weight = 0``): SLSQP's quasi-Newton steps cannot resolve the
1e-6-weighted, nearly flat motion directions (it stalls at its iteration cap), while without them it
converges in ~20 iterations; its ψ is then the reference the NLP's ψ is compared with.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from mnbv_opt.camera import StereoCamera
from mnbv_opt.compiled import Buffered
from mnbv_opt.errors import InputError
from mnbv_opt.realization import Realization, RealizationSpec, evaluate
from mnbv_opt.symbolic import exp_so3, sx_fov_linear, sx_psi, sx_relative

#: independent acceptance check of a returned pose
ORTHO_TOL = 1e-8
MARGIN_TOL = 1e-9
#: a target counts as on the field-of-view boundary when its slack is within this of the margin (m);
#: an interior-point solution keeps active slacks at about μ/λ, up to ~1e-5 m for tiny multipliers
ACTIVE_TOL = 1e-5
#: Ipopt return statuses that count as a solve
IPOPT_OK = ("Solve_Succeeded", "Solved_To_Acceptable_Level")

#: nlpsol (CasADi-level) option names; every other key of ``ipopt_options`` goes to Ipopt
_CASADI_OPTS = {
    "print_time",
    "expand",
    "jit",
    "compiler",
    "jit_options",
    "verbose",
    "record_time",
    "error_on_fail",
    "bound_consistency",
    "calc_lam_x",
    "calc_lam_p",
    "calc_f",
    "calc_g",
}

#: Ipopt defaults of this module (overridable through ``ipopt_options``)
_IPOPT_BASE = {
    "print_level": 0,
    "sb": "yes",
    "linear_solver": "mumps",
    "bound_relax_factor": 0.0,
    "mu_strategy": "adaptive",
    "mu_oracle": "loqo",  # the adaptive μ by LOQO's rule: fewer linear solves per iteration than the quality function
    "fast_step_computation": "yes",  # no residual check of the (tiny, well-scaled) KKT solves: ~8 % per solve
    "max_iter": 500,
}
_IPOPT_WARM = {
    "warm_start_init_point": "yes",
    "mu_init": 1e-6,
    "warm_start_bound_push": 1e-9,
    "warm_start_bound_frac": 1e-9,
    "warm_start_slack_bound_push": 1e-9,
    "warm_start_slack_bound_frac": 1e-9,
    "warm_start_mult_bound_push": 1e-9,
}


# ------------------------------------------------------------------------------------ the program
@dataclass
class RealizationNLP:
    """The SX graph of the realization NLP for one (camera, n), and its Ipopt solvers per option set.

    ``nlp`` is the ``{x, p, f, g}`` dict given to ``nlpsol``; ``lbg``/``ubg`` the constant constraint
    bounds (the margin is a parameter inside g); ``fparts(x, p) -> (ψ, motion)`` evaluates the two
    parts of the objective; ``build_seconds`` the time spent building the graph.
    """

    camera: StereoCamera
    n: int
    nlp: dict
    lbg: np.ndarray
    ubg: np.ndarray
    fparts: ca.Function
    build_seconds: float
    solvers: dict = field(default_factory=dict)
    solver_seconds: dict = field(default_factory=dict)
    buffers: dict = field(default_factory=dict)
    _report: object = None

    N_ORTH = 6  # the first six entries of g: RᵀR = I
    I_DET = 6  # g[6]: det R >= 0

    @property
    def nx(self) -> int:
        return 12

    @property
    def ng(self) -> int:
        return 8 + 5 * self.n

    def solver(self, opts_key: tuple, warm: bool) -> ca.Function:
        """The Ipopt solver for an option set (cached); built on first use."""
        key = (opts_key, warm)
        S = self.solvers.get(key)
        if S is None:
            t0 = time.perf_counter()
            casadi_opts, ipopt_opts = dict(opts_key[0]), dict(opts_key[1])
            ipopt = dict(_IPOPT_BASE)
            if warm:
                ipopt.update(_IPOPT_WARM)
            ipopt.update(ipopt_opts)
            opts = {"print_time": False, "error_on_fail": False, **casadi_opts}
            opts["ipopt"] = ipopt
            S = ca.nlpsol(f"realize_nlp_{self.n}{'_warm' if warm else ''}", "ipopt", self.nlp, opts)
            self.solvers[key] = S
            self.solver_seconds[key] = time.perf_counter() - t0
        return S

    def report(self, spec: RealizationSpec, r, R) -> tuple:
        """``(ψ, ψ̂ formula, per-target smallest slack (n,), max|RᵀR - I|, det R)`` at (r, R) in one
        compiled call (:func:`mnbv_opt.symbolic.pose_report_graph`; the arrays are this object's
        buffers: copy what you keep)."""
        B = self._report
        if B is None:
            from mnbv_opt.compiled import compiled
            from mnbv_opt.symbolic import pose_report_graph

            B = self._report = Buffered(compiled(pose_report_graph(self.camera, self.n)))
            B.R = B.args[1].reshape(3, 3).T  # R, stored column-major
        a = B.args
        a[0][:] = r
        B.R[...] = R
        a[2][:] = spec.targets.ravel()
        a[3][:] = spec.view
        a[4][:] = spec.objective
        a[5][0] = spec.rho
        psi, psi_hat, slack, ortho, det = B()
        return psi[0], psi_hat[0], slack, ortho[0], det[0]

    def buffered(self, opts_key: tuple, warm: bool) -> _BufferedSolver:
        """The solver of :meth:`solver` behind zero-copy buffers (cached per option set)."""
        key = (opts_key, warm)
        B = self.buffers.get(key)
        if B is None:
            B = self.buffers[key] = _BufferedSolver(self.solver(opts_key, warm))
        return B


class _BufferedSolver(Buffered):
    """An nlpsol Function called through ``Function.buffer()`` (about 0.3 ms less per call than the
    dict call here), its inputs and outputs also by name: ``ins[name]`` / ``outs[name]`` (the inputs
    start at the solver's defaults, e.g. ±inf variable bounds); ``stats()`` those of the last call.
    Not re-entrant (callers hold the NLP cache's lock or one thread per process)."""

    def __init__(self, S: ca.Function):
        super().__init__(S)
        self.ins = dict(zip(S.name_in(), self.args, strict=True))
        self.outs = dict(zip(S.name_out(), self.res, strict=True))


_CACHE: dict = {}
_LOCK = threading.Lock()


def build_nlp(camera: StereoCamera, n: int) -> RealizationNLP:
    """The realization NLP for ``n`` targets seen by ``camera``, built once and cached.

    Variables ``x = [r, vec(R)]``; parameters ``p = [vec(X), p_o, x̂_o, r0, vec(R0), margin, μ_m]``;
    objective ψ (13) + μ_m (‖r - r0‖² + ‖R - R0‖_F²); constraints: six ``RᵀR = I`` entries, ``det R >= 0``,
    ``sx_fov_linear(Rᵀ(x̂_i - r)) - margin >= 0`` ((14) with (15)) for every target, and the travel
    ``‖r - r0‖² <= L²`` last (its upper bound set per solve: +inf without a travel limit).
    """
    n = int(n)
    if n < 1:
        raise ValueError(f"need at least one target, got n = {n}")
    key = (camera, n)
    with _LOCK:
        prob = _CACHE.get(key)
        if prob is not None:
            return prob
        t0 = time.perf_counter()
        x = ca.SX.sym("x", 12)
        r = x[:3]
        R = ca.reshape(x[3:12], 3, 3)
        X = ca.SX.sym("X", 3, n)
        p_o = ca.SX.sym("p_o", 3)
        x_o = ca.SX.sym("x_o", 3)
        r0 = ca.SX.sym("r0", 3)
        R0 = ca.SX.sym("R0", 3, 3)
        margin = ca.SX.sym("margin")
        weight = ca.SX.sym("weight")
        p = ca.vertcat(ca.vec(X), p_o, x_o, r0, ca.vec(R0), margin, weight)

        psi = sx_psi(r, R, p_o, x_o)
        motion = ca.sumsqr(r - r0) + ca.sumsqr(R - R0)
        f = psi + weight * motion

        RtR = ca.mtimes(R.T, R)
        orth = [RtR[j, k] - (1.0 if j == k else 0.0) for j in range(3) for k in range(j, 3)]
        fov = [sx_fov_linear(camera, sx_relative(r, R, X[:, i])) - margin for i in range(n)]
        g = ca.vertcat(*orth, ca.det(R), *fov, ca.sumsqr(r - r0))

        lbg = np.zeros(8 + 5 * n)
        lbg[-1] = -np.inf
        ubg = np.full(8 + 5 * n, np.inf)
        ubg[:6] = 0.0
        fparts = ca.Function("realize_nlp_parts", [x, p], [psi, motion])
        prob = RealizationNLP(
            camera=camera,
            n=n,
            nlp={"x": x, "p": p, "f": f, "g": g},
            lbg=lbg,
            ubg=ubg,
            fparts=fparts,
            build_seconds=time.perf_counter() - t0,
        )
        _CACHE[key] = prob
        return prob


#: the guard of :func:`realize_nlp` re-solves when Ipopt's ψ exceeds the start's by more than this
#: (m², (10 µm)²): far above Ipopt's accuracy on ψ (~1e-13 m² at tol 1e-10) — with 1e-14 the loop,
#: whose start often has ψ = 0 (holding the objective while the margin is restored), re-solved
#: about half its frames for nothing — and far below the poor local answers it is for (ψ metres²)
GUARD_ABS_PSI = 1e-10

_DEFAULT_KEYS: dict = {}


def _split_options(ipopt_options: dict | None, tol: float) -> tuple:
    """Split user options into (CasADi-level, Ipopt) and freeze them into a hashable cache key."""
    if not ipopt_options:  # the usual case: memoized per tolerance
        key = _DEFAULT_KEYS.get(tol)
        if key is None:
            key = _DEFAULT_KEYS[tol] = _split_items((), tol)
        return key
    return _split_items(ipopt_options.items(), tol)


def _split_items(items, tol: float) -> tuple:
    casadi_opts, ipopt_opts = {}, {"tol": float(tol)}
    for k, v in items:
        if k.startswith("ipopt."):
            ipopt_opts[k[6:]] = v
        elif k in _CASADI_OPTS:
            casadi_opts[k] = v
        else:
            ipopt_opts[k] = v

    def freeze(d):
        return tuple(sorted((k, repr(v) if isinstance(v, (dict, list)) else v) for k, v in d.items()))

    return freeze(casadi_opts), freeze(ipopt_opts)


def _parameters(spec: RealizationSpec, motion_weight: float) -> np.ndarray:
    return np.concatenate(
        [
            spec.targets.reshape(-1),  # target by target = vec of the 3 x n matrix
            spec.view,
            spec.objective,
            spec.position,
            spec.rotation.reshape(-1, order="F"),
            [spec.margin, motion_weight],
        ]
    )


def _pose(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    x = np.asarray(x, float).reshape(-1)
    return x[:3].copy(), x[3:12].reshape(3, 3, order="F").copy()


def _pose_report(prob: RealizationNLP, spec: RealizationSpec, r, R) -> tuple:
    """:func:`check_pose` and :func:`~mnbv_opt.realization.evaluate` of a returned pose in one
    compiled call (:meth:`RealizationNLP.report`, the same formulas; they agree to rounding):
    ``(ok, problems, numbers, ψ, ψ̂, margin, active)`` with ``active`` the number of targets whose
    smallest slack is within ACTIVE_TOL of the margin."""
    if not np.isfinite(R).all() or not np.isfinite(r).all():
        ok, problems, nums = check_pose(spec, r, R)
        return ok, problems, nums, math.nan, math.nan, math.nan, 0
    psi, psi_hat, per_target, ortho, det = prob.report(spec, r, R)
    margin = float(per_target.min())
    psi_hat = float(psi_hat) if margin > 0 else math.inf
    problems = _pose_problems(spec, ortho, det, margin)
    active = int(np.count_nonzero(per_target <= spec.margin + ACTIVE_TOL))
    return not problems, problems, {"orthogonality_error": ortho, "det": det, "min_slack": margin}, float(psi), \
        psi_hat, margin, active


_EYE = np.eye(3)


def _pose_problems(spec: RealizationSpec, ortho: float, det: float, slack: float) -> list[str]:
    problems = []
    if ortho > ORTHO_TOL:
        problems.append(f"R is not orthogonal (max|RᵀR - I| = {ortho:.2e} > {ORTHO_TOL:g})")
    if not det > 0:
        problems.append(f"det R = {det:.6g} is not positive")
    if slack < spec.margin - MARGIN_TOL:
        problems.append(
            f"a target leaves the field of view (smallest signed slack {slack:.3e} m < margin {spec.margin:g} m)"
        )
    return problems


def check_pose(spec: RealizationSpec, r, R) -> tuple[bool, list[str], dict]:
    """Independent (numpy) check of a returned pose: ``max|RᵀR - I| <= 1e-8``, ``det R > 0`` and every
    signed slack of (14) ``>= spec.margin - 1e-9``. Returns ``(ok, problems, numbers)``."""
    r = np.asarray(r, float)
    R = np.asarray(R, float)
    problems = []
    if not (np.all(np.isfinite(r)) and np.all(np.isfinite(R))):
        return False, ["the pose has a non-finite entry"], {"orthogonality_error": np.inf, "det": np.nan}
    ortho = float(np.max(np.abs(R.T @ R - np.eye(3))))
    det = float(np.linalg.det(R))
    slack = float(spec.camera.fov_slacks(spec.relative_targets(r, R)).min())
    problems = _pose_problems(spec, ortho, det, slack)
    return not problems, problems, {"orthogonality_error": ortho, "det": det, "min_slack": slack}


def _warm_arrays(warm, prob: RealizationNLP):
    """(x0, lam_g0, lam_x0) from a warm dict, or None when it does not fit this NLP."""
    if not warm:
        return None
    try:
        x0 = np.asarray(warm["x"], float).reshape(-1)
        lg = np.asarray(warm["lam_g"], float).reshape(-1)
        lx = np.asarray(warm.get("lam_x", np.zeros(prob.nx)), float).reshape(-1)
    except (KeyError, TypeError, ValueError):
        return None
    if x0.size != prob.nx or lg.size != prob.ng or lx.size != prob.nx:
        return None
    if not (np.all(np.isfinite(x0)) and np.all(np.isfinite(lg)) and np.all(np.isfinite(lx))):
        return None
    return x0, lg, lx


def realize_nlp(
    spec: RealizationSpec,
    *,
    warm: dict | None = None,
    motion_weight: float = 1e-6,
    ipopt_options: dict | None = None,
    tol: float = 1e-10,
    max_travel: float | None = None,
) -> Realization:
    """Realize the view ``p_o`` of the objective ``x̂_o`` by solving the NLP of this module with Ipopt.

    Minimizes ψ (13) + ``motion_weight`` (‖r - r0‖² + ‖R - R0‖_F²) over the camera position r and the
    nine entries of R, subject to the six ``RᵀR = I`` equalities, ``det R >= 0`` and every target in
    the signed field of view (14) with slack ``>= spec.margin`` (five linear-in-p inequalities per
    target, p from (15)). Starts at the current pose (cold) or at ``warm`` (a previous result's
    ``extra["warm"]``: ``x``, ``lam_g``, ``lam_x``; ignored — ``extra["warm_started"] = False`` —
    if its sizes do not fit, e.g. after n changed).

    ``ipopt_options``: Ipopt options by name (``"max_iter"`` or ``"ipopt.max_iter"``); the nlpsol-level
    names (``print_time``, ``jit``, ...) go to CasADi. Defaults: silent (``print_level 0``,
    ``sb yes``, ``print_time`` false), MUMPS, ``tol`` (argument), ``bound_relax_factor = 0``,
    ``mu_strategy = adaptive`` with ``mu_oracle = loqo``, ``fast_step_computation = yes``,
    ``max_iter = 500``; warm: ``warm_start_init_point = yes``,
    ``mu_init = 1e-6``, bound pushes 1e-9. Each option set gets its own cached solver.

    Returns a :class:`Realization` with ``method = "nlp"``, ``status`` = Ipopt's return status,
    ``success`` = Ipopt succeeded *and* the pose passes :func:`check_pose`; ψ, ψ̂ (19, with
    ``spec.rho``; +inf if a constraint is active at margin 0, where the barrier is undefined) and the
    signed margin from :func:`~mnbv_opt.realization.evaluate`; ``iterations`` = Ipopt iterations;
    ``seconds`` = wall time of the solver call. ``extra``: ``warm`` (for the next solve),
    ``ipopt_iterations``, ``warm_started``, ``objective`` (the regularized value), ``motion``
    (‖r - r0‖² + ‖R - R0‖_F²), ``motion_weight``, ``orthogonality_error``, ``det``, ``min_slack``,
    ``active_constraints`` (targets whose smallest slack is within ``ACTIVE_TOL`` = 1e-5 m of the
    margin), ``build_seconds`` (graph construction, once per (camera, n)), ``return_status``.

    ``max_travel`` (m): the camera position may move at most this far (the constraint
    ``‖r - r0‖² <= max_travel²``; the rotation is free, as in the flow) — what the hybrid loop uses
    so that the NLP's pose is reachable within one frame. None: no limit.

    Guard: when the start pose is feasible, a solution with a larger ψ than the start's is a poor
    local answer (seen with ``mu_strategy = adaptive`` on binding instances, after a long excursion).
    Then the NLP is solved once more cold from the current pose with ``mu_strategy = monotone`` and
    the better valid answer is returned (``extra["retried"] = True``; ``iterations`` and ``seconds``
    add up both solves).

    Raises :class:`~mnbv_opt.errors.InputError` if a target is outside the view at the start
    (``spec.check_start()``). A failed solve is returned with ``success = False``, never raised.
    """
    prob = build_nlp(spec.camera, spec.n)
    psi_start, _, slack0, _, _ = prob.report(spec, spec.position, spec.rotation)
    start_feasible = bool(slack0.min() >= spec.margin)
    if not slack0.min() > spec.margin + 1e-12:  # at or near the margin: the check that names the target
        spec.check_start()
    if max_travel is not None and not (np.isfinite(max_travel) and max_travel >= 0):
        raise InputError(f"max_travel must be a finite number >= 0 m, got {max_travel}")
    psi_start = float(psi_start)  # ψ (13) at the start
    res = _solve_once(spec, warm, motion_weight, ipopt_options, tol, max_travel)
    # (the guard's premise needs a feasible start; a caller that lets an infeasible start through, as
    # the hybrid loop does while it restores the margin, gets an answer whose ψ must exceed the start's)
    if start_feasible and res.success and res.psi > psi_start * (1 + 1e-9) + GUARD_ABS_PSI:
        opts = dict(ipopt_options or {})
        opts["mu_strategy"] = "monotone"
        opts.pop("ipopt.mu_strategy", None)
        alt = _solve_once(spec, None, motion_weight, opts, tol, max_travel)
        better = alt if (alt.success and alt.psi < res.psi) else res
        better.iterations = res.iterations + alt.iterations
        better.seconds = res.seconds + alt.seconds
        better.extra["retried"] = True
        better.message += f" (retried cold with mu_strategy=monotone: ψ {res.psi:.3e} -> {alt.psi:.3e})"
        return better
    res.extra["retried"] = False
    return res


def _solve_once(spec, warm, motion_weight, ipopt_options, tol, max_travel=None) -> Realization:
    """One Ipopt solve of the realization NLP (see :func:`realize_nlp`)."""
    motion_weight = float(motion_weight)
    if not (np.isfinite(motion_weight) and motion_weight >= 0):
        raise InputError(f"motion_weight must be >= 0, got {motion_weight}")
    tol = float(tol)
    if not (np.isfinite(tol) and tol > 0):
        raise InputError(f"tol must be positive, got {tol}")
    prob = build_nlp(spec.camera, spec.n)
    opts_key = _split_options(ipopt_options, tol)
    wa = _warm_arrays(warm, prob)
    B = prob.buffered(opts_key, warm=wa is not None)
    ins = B.ins
    ins["p"][:] = _parameters(spec, motion_weight)
    ins["lbg"][:] = prob.lbg
    ins["ubg"][:] = prob.ubg
    if max_travel is not None:
        ins["ubg"][-1] = float(max_travel) ** 2
    if wa is None:
        ins["x0"][:3] = spec.position
        ins["x0"][3:] = spec.rotation.reshape(-1, order="F")
        ins["lam_g0"][:] = 0.0
        ins["lam_x0"][:] = 0.0
    else:
        ins["x0"][:], ins["lam_g0"][:], ins["lam_x0"][:] = wa

    t0 = time.perf_counter()
    error = None
    try:
        B()
    except RuntimeError as exc:  # evaluation errors etc.: report, never raise
        error = str(exc).strip().splitlines()[-1] if str(exc).strip() else repr(exc)
    seconds = time.perf_counter() - t0

    stats = B.stats()
    status = str(stats.get("return_status", "Exception" if error else "unknown"))
    if error is not None:
        status = f"Exception: {status}" if status not in ("unknown", "Exception") else "Exception"
    iters = int(stats.get("iter_count", 0))
    ipopt_ok = status in IPOPT_OK and error is None

    if error is None:
        out = B.outs
        xs = out["x"].copy()
        warm_out = {"x": xs.copy(), "lam_g": out["lam_g"].copy(), "lam_x": out["lam_x"].copy()}
        objective = float(out["f"][0])
    else:
        xs = ins["x0"].copy()
        warm_out = None
        objective = float("nan")
    r, R = _pose(xs)
    ok, problems, nums, psi, psi_hat, margin, active = _pose_report(prob, spec, r, R)
    if max_travel is not None:
        moved = float(np.linalg.norm(r - spec.position))
        if moved > float(max_travel) + 1e-9:
            ok = False
            problems = [*problems, f"the camera moved {moved:.6g} m > max_travel {float(max_travel):.6g} m"]
    motion = float(np.sum((r - spec.position) ** 2) + np.sum((R - spec.rotation) ** 2)) if math.isfinite(psi) else math.nan
    success = ipopt_ok and ok

    if success:
        message = f"Ipopt: {status} after {iters} iterations; ψ = {psi:.3e}, min margin {margin:.4g} m"
        if active:
            message += f" ({active} target(s) on the field-of-view boundary)"
    elif error is not None:
        message = f"Ipopt failed with an exception after {iters} iterations: {error}"
    elif not ipopt_ok:
        message = f"Ipopt did not solve the realization NLP: {status} after {iters} iterations"
        if problems:
            message += "; the returned pose is not valid: " + "; ".join(problems)
    else:
        message = f"Ipopt reported {status} but the returned pose fails the check: " + "; ".join(problems)

    return Realization(
        method="nlp",
        status=status,
        success=success,
        position=r,
        rotation=R,
        psi=psi,
        psi_hat=psi_hat,
        min_fov_margin=margin,
        iterations=iters,
        seconds=seconds,
        message=message,
        extra={
            "warm": warm_out,
            "ipopt_iterations": iters,
            "warm_started": wa is not None,
            "return_status": status,
            "objective": objective,
            "motion": motion,
            "motion_weight": motion_weight,
            "active_constraints": active,
            "build_seconds": prob.build_seconds,
            **nums,
        },
    )


# ------------------------------------------------------------------------- independent SLSQP check
class _NumpyNLP:
    """The same NLP in numpy, with hand-written Jacobians (independent of CasADi)."""

    def __init__(self, spec: RealizationSpec, motion_weight: float):
        cam = spec.camera
        self.spec = spec
        self.mw = motion_weight
        a = cam.width / (2 * cam.focal)  # (wz - bf)/(2f) = a z - b/2 ; wz/(2f) = a z
        # g(p) = A p + c - margin, the five rows of sx_fov_linear
        self.A = np.array([[-1, 0, a], [1, 0, a], [0, -1, a], [0, 1, a], [0, 0, 1.0]])
        self.c = np.array([-cam.baseline / 2, -cam.baseline / 2, 0, 0, -cam.min_range]) - spec.margin
        self.iu = [(j, k) for j in range(3) for k in range(j, 3)]

    @staticmethod
    def split(z):
        return z[:3], z[3:12].reshape(3, 3, order="F")

    def f(self, z):
        r, R = self.split(z)
        s = self.spec
        e = R @ s.view - s.objective + r
        return float(e @ e + self.mw * (np.sum((r - s.position) ** 2) + np.sum((R - s.rotation) ** 2)))

    def df(self, z):
        r, R = self.split(z)
        s = self.spec
        e = R @ s.view - s.objective + r
        gr = 2 * e + 2 * self.mw * (r - s.position)
        gR = 2 * np.outer(e, s.view) + 2 * self.mw * (R - s.rotation)
        return np.concatenate([gr, gR.reshape(-1, order="F")])

    def ceq(self, z):
        _, R = self.split(z)
        M = R.T @ R - np.eye(3)
        return np.array([M[j, k] for j, k in self.iu])

    def dceq(self, z):
        _, R = self.split(z)
        J = np.zeros((6, 12))
        for row, (j, k) in enumerate(self.iu):
            J[row, 3 + 3 * j : 6 + 3 * j] += R[:, k]
            J[row, 3 + 3 * k : 6 + 3 * k] += R[:, j]
        return J

    def cin(self, z):
        r, R = self.split(z)
        P = (self.spec.targets - r) @ R  # (n, 3), (15)
        return np.concatenate([[np.linalg.det(R)], (P @ self.A.T + self.c).reshape(-1)])

    def dcin(self, z):
        r, R = self.split(z)
        D = self.spec.targets - r  # (n, 3)
        n = D.shape[0]
        a, b, c = R[:, 0], R[:, 1], R[:, 2]
        Jdet = np.concatenate([np.zeros(3), np.cross(b, c), np.cross(c, a), np.cross(a, b)])
        # ∂p_i/∂r = -Rᵀ ; ∂p_ik/∂R[:, k] = d_i
        dP = np.zeros((n, 3, 12))
        dP[:, :, :3] = -R.T
        for k in range(3):
            dP[:, k, 3 + 3 * k : 6 + 3 * k] = D
        Jg = np.einsum("ab,nbj->naj", self.A, dP).reshape(5 * n, 12)
        return np.vstack([Jdet, Jg])


def _default_starts(spec: RealizationSpec, count: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """Deterministic starts. For the rolls θ = 0, +π/4, -π/4, π/2 of the current rotation about the
    camera's optical axis (``R = R0 Exp(θ e3)``; a square image is widest along its diagonals, so
    rolling is how a wide target set fits — a source of distinct local minima) two starts each: the
    current position, and the ψ = 0 position ``r = x̂_o - R p_o`` (possibly infeasible). Beyond these
    eight, the current pose rotated by ~0.15 rad and moved by ~0.15 m at random (fixed seed)."""
    starts = []
    for th in (0.0, np.pi / 4, -np.pi / 4, np.pi / 2):
        R = spec.rotation @ exp_so3([0.0, 0.0, th])
        starts += [(spec.position.copy(), R), (spec.objective - R @ spec.view, R.copy())]
    rng = np.random.default_rng(20260413)
    while len(starts) < count:
        w = rng.normal(scale=0.15, size=3)
        dr = rng.normal(scale=0.15, size=3)
        starts.append((spec.position + dr, spec.rotation @ exp_so3(w)))
    return starts[:count]


def slsqp_check(
    spec: RealizationSpec,
    *,
    starts=8,
    motion_weight: float = 0.0,
    maxiter: int = 500,
    ftol: float = 1e-12,
) -> Realization:
    """An independent solution of the realization NLP with ``scipy.optimize.minimize(method="SLSQP")``.

    Same variables (r and the nine entries of R), constraints (the six ``RᵀR = I`` entries,
    ``det R >= 0``, the five signed field-of-view inequalities (14) per target with the margin) and
    objective ψ (13) + ``motion_weight`` (‖r - r0‖² + ‖R - R0‖_F²) — by default ``motion_weight = 0``,
    i.e. ψ alone (see the module notes) — but the functions and their Jacobians are written out in
    numpy (no CasADi). ``starts`` is a number of deterministic starts (:func:`_default_starts`) or a
    sequence of ``(r, R)`` poses; the starts need not be feasible. Like the NLP this is a local method:
    the best of its runs is a reference, not a certified global minimum.

    Returns the best run (lowest regularized objective among the runs whose pose passes
    :func:`check_pose`; if none passes, the run with the smallest constraint violation) as a
    :class:`Realization` with ``method = "slsqp"``, ``status`` = SLSQP's message, ``success`` = SLSQP
    converged and the check passed, ``iterations`` = SLSQP iterations of that run, ``seconds`` = wall
    time of all runs. ``extra["runs"]``: per start ``psi``, ``objective``, ``success``, ``status``,
    ``nit``, ``min_fov_margin``, ``valid``; ``extra["best_start"]``: index of the returned run.
    """
    from scipy.optimize import minimize

    spec.check_start()
    if isinstance(starts, (int, np.integer)):
        if starts < 1:
            raise ValueError("starts must be >= 1")
        start_list = _default_starts(spec, int(starts))
    else:
        start_list = [(np.asarray(r, float), np.asarray(R, float)) for r, R in starts]
    prob = _NumpyNLP(spec, float(motion_weight))
    cons = [
        {"type": "eq", "fun": prob.ceq, "jac": prob.dceq},
        {"type": "ineq", "fun": prob.cin, "jac": prob.dcin},
    ]
    runs = []
    t0 = time.perf_counter()
    for r_s, R_s in start_list:
        z0 = np.concatenate([r_s, R_s.reshape(-1, order="F")])
        res = minimize(
            prob.f, z0, jac=prob.df, method="SLSQP", constraints=cons, options={"maxiter": maxiter, "ftol": ftol}
        )
        r, R = prob.split(np.asarray(res.x, float))
        ok, problems, nums = check_pose(spec, r, R)
        viol = max(nums.get("orthogonality_error", np.inf), max(0.0, spec.margin - nums.get("min_slack", -np.inf)))
        psi, psi_hat, margin = evaluate(spec, r, R) if np.all(np.isfinite(res.x)) else (np.nan,) * 3
        runs.append(
            {
                "r": r.copy(),
                "R": R.copy(),
                "psi": psi,
                "psi_hat": psi_hat,
                "min_fov_margin": margin,
                "objective": float(res.fun),
                "success": bool(res.success),
                "status": str(res.message),
                "nit": int(res.nit),
                "valid": ok,
                "problems": problems,
                "violation": float(viol),
            }
        )
    seconds = time.perf_counter() - t0
    valid = [i for i, u in enumerate(runs) if u["valid"] and u["success"]]
    if valid:
        best = min(valid, key=lambda i: runs[i]["objective"])
    else:
        best = min(range(len(runs)), key=lambda i: runs[i]["violation"])
    b = runs[best]
    success = b["valid"] and b["success"]
    if success:
        message = f"SLSQP: best of {len(runs)} starts (start {best}, {len(valid)} valid); ψ = {b['psi']:.3e}"
    else:
        message = f"SLSQP found no valid pose from {len(runs)} starts: {b['status']}; " + "; ".join(b["problems"])
    public_runs = [{k: v for k, v in u.items() if k not in ("r", "R")} for u in runs]
    return Realization(
        method="slsqp",
        status=b["status"],
        success=success,
        position=b["r"],
        rotation=b["R"],
        psi=b["psi"],
        psi_hat=b["psi_hat"],
        min_fov_margin=b["min_fov_margin"],
        iterations=b["nit"],
        seconds=seconds,
        message=message,
        extra={"runs": public_runs, "best_start": best, "objective": b["objective"]},
    )
