"""Realizing the next best view as a nonlinear program solved by Ipopt (through ``casadi.nlpsol``).

The NLP (the world-frame stage (13)-(19) of the paper, with the barrier replaced by hard constraints)::

    minimize over r ∈ R³, R ∈ R^{3x3}
        ψ(r, R) + μ_m (‖r - r0‖² + ‖R - R0‖_F²)                   ψ = ‖R p_o - x̂_o + r‖²   (13)
    subject to
        (RᵀR - I)_{jk} = 0,  1 <= j <= k <= 3                      (6 independent equalities)
        det R >= 0                                                 (rules out reflections)
        g(Rᵀ(x̂_i - r)) >= margin,  i = 1..n                        (14) via (15), 5 per target
        ‖r - r0‖² <= L²                                            (the travel limit, if any)
        tr(R0ᵀ R) >= 1 + 2 cos θ_max                               (the rotation limit, if any)

where ``g(p) = ((wz-bf)/(2f) - x, (wz-bf)/(2f) + x, wz/(2f) - y, wz/(2f) + y, z - bf/w)`` is the signed
field-of-view set (14) written as five smooth inequalities in metres (:func:`sx_fov_linear`). Unlike
the squared φ of (17) these are negative behind the camera, so the mirrored region is excluded.
The rotation limit is linear in the nine entries of R: for a rotation, ``tr(R0ᵀ R) = 1 + 2 cos θ``
with θ the angle of ``R0ᵀ R``, so the bound keeps θ <= θ_max (for θ_max < π; at or above π it is left
out). Without a limit the solver is built without that row (:class:`~mnbv_opt.realize.nlp_graph.RealizationNLP`:
the NLP of earlier versions, bit for bit), but the multipliers of a warm start keep the full layout
(the row's multiplier 0), so warm starts pass between solves with and without a limit.

Design choices
--------------
* **Rotation as nine entries.** The six upper-triangle entries of ``RᵀR = I`` are independent
  (their Jacobian has full rank 6 on O(3)); ``det R = 1`` as an extra *equality* makes the
  Jacobian rank-deficient and breaks LICQ (the gradient of det R is a combination of the
  orthogonality constraints' gradients on SO(3)), so orientation is fixed by ``det R >= 0``
  instead, which is inactive at every rotation (det R = 1) and only rules out reflections.
* **Motion term.** ψ = 0 on a whole family of poses (any R with ``r = x̂_o - R p_o``), so ψ alone
  has no isolated minimizer and Ipopt's Hessian is singular there. The term
  ``μ_m (‖r - r0‖² + ‖R - R0‖_F²)`` (``motion_weight`` μ_m, default 1e-6) picks, among the
  minimizers, the one closest to the current pose (r0, R0). Its effect on ψ is tiny but not zero:
  stationarity in r gives ``e = R p_o - x̂_o + r = -μ_m (r - r0) + (field-of-view multiplier terms)``,
  so in the realizable case ψ ≈ μ_m² ‖r - r0‖² (about 1e-15 m² for centimetre moves); when the
  least-motion pose lies on a field-of-view boundary the multipliers are of order μ_m ‖∇ motion‖ and
  ψ grows to ~1e-10 m² for metre-scale moves (``|e|`` ≈ 10 µm). In a field-of-view-binding instance ψ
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
import time

import numpy as np

from mnbv_opt.realize.nlp_graph import RealizationNLP, build_nlp, split_options, turn_bound
from mnbv_opt.realize.options import NLPOptions
from mnbv_opt.realize.spec import Realization, RealizationSpec

#: independent acceptance check of a returned pose
ORTHO_TOL = 1e-8
MARGIN_TOL = 1e-9
#: the rotation limit's check, on its row tr(R0ᵀ R) >= 1 + 2 cos θ_max (as MARGIN_TOL on the slacks: the
#: row holds to Ipopt's tolerance, which is up to ~tol / (2 sin θ_max) on the angle itself)
TURN_TRACE_TOL = 1e-9
#: the rotation limit counts as active at a solution that turns at least (1 - this) times the limit
#: (the hybrid loop's frame end turn_limit): an interior-point solution keeps an active row short of
#: its bound by ~μ/λ, a few 1e-7 of the angle in the tests, and the angle's tolerance grows as
#: tol / (2 sin θ_max) for small limits
TURN_ACTIVE = 1e-4
#: a target counts as on the field-of-view boundary when its slack is within this of the margin (m);
#: an interior-point solution keeps active slacks at about μ/λ, up to ~1e-5 m for tiny multipliers
ACTIVE_TOL = 1e-5
#: Ipopt return statuses that count as a solve
IPOPT_OK = ("Solve_Succeeded", "Solved_To_Acceptable_Level")

#: the guard of :func:`realize_nlp` re-solves when Ipopt's ψ exceeds the start's by more than this
#: (m², (10 µm)²): far above Ipopt's accuracy on ψ (~1e-13 m² at tol 1e-10) — with 1e-14 the loop,
#: whose start often has ψ = 0 (holding the objective while the margin is restored), re-solved
#: about half its frames for nothing — and far below the poor local answers it is for (ψ metres²)
GUARD_ABS_PSI = 1e-10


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
    """:func:`check_pose` and :func:`~mnbv_opt.realize.spec.evaluate` of a returned pose in one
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


#: the default options of a single realization (see :class:`~mnbv_opt.realize.options.NLPOptions`)
DEFAULT_OPTIONS = NLPOptions()


def realize_nlp(spec: RealizationSpec, options: NLPOptions | None = None, *, warm: dict | None = None,
                **overrides) -> Realization:
    """Realize the view ``p_o`` of the objective ``x̂_o`` by solving the NLP of this module with Ipopt.

    Minimizes ψ (13) + ``motion_weight`` (‖r - r0‖² + ‖R - R0‖_F²) over the camera position r and the
    nine entries of R, subject to the six ``RᵀR = I`` equalities, ``det R >= 0`` and every target in
    the signed field of view (14) with slack ``>= spec.margin`` (five linear-in-p inequalities per
    target, p from (15)). Starts at the current pose (cold) or at ``warm`` (a previous result's
    ``extra["warm"]``: ``x``, ``lam_g``, ``lam_x``; ignored — ``extra["warm_started"] = False`` —
    if its sizes do not fit, e.g. after n changed).

    ``options`` (:class:`~mnbv_opt.realize.options.NLPOptions`, default :data:`DEFAULT_OPTIONS`;
    ``overrides`` change its fields for this call, e.g. ``max_travel=1/30``, ``max_turn=0.01`` or
    ``ipopt={"max_iter": 50}``): ``motion_weight``, Ipopt's ``tol``, the travel and rotation limits
    and Ipopt options by name (``"max_iter"`` or
    ``"ipopt.max_iter"``; the nlpsol-level names ``print_time``, ``jit``, ... go to CasADi) over
    :data:`~mnbv_opt.realize.options.IPOPT_DEFAULTS`: silent, MUMPS, ``bound_relax_factor = 0``,
    ``mu_strategy = adaptive`` with ``mu_oracle = loqo``, ``fast_step_computation = yes``,
    ``max_iter = 500``; warm: ``warm_start_init_point = yes``, ``mu_init = 1e-6``, bound pushes
    1e-9. Each option set gets its own cached solver.

    Returns a :class:`Realization` with ``method = "nlp"``, ``status`` = Ipopt's return status,
    ``success`` = Ipopt succeeded *and* the pose passes :func:`check_pose`; ψ, ψ̂ (19, with
    ``spec.rho``; +inf if a constraint is active at margin 0, where the barrier is undefined) and the
    signed margin from :func:`~mnbv_opt.realize.spec.evaluate`; ``iterations`` = Ipopt iterations;
    ``seconds`` = wall time of the solver call. ``extra``: ``warm`` (for the next solve),
    ``ipopt_iterations``, ``warm_started``, ``objective`` (the regularized value), ``motion``
    (‖r - r0‖² + ‖R - R0‖_F²), ``motion_weight``, ``turn`` (the angle of ``R0ᵀ R``, rad),
    ``orthogonality_error``, ``det``, ``min_slack``,
    ``active_constraints`` (targets whose smallest slack is within ``ACTIVE_TOL`` = 1e-5 m of the
    margin), ``build_seconds`` (graph construction, once per (camera, n)), ``return_status``.

    ``max_travel`` (m): the camera position may move at most this far (the constraint
    ``‖r - r0‖² <= max_travel²``; the rotation costs no travel, as in the flow) — what the hybrid loop
    uses so that the NLP's pose is reachable within one frame. None: no limit. ``max_turn`` (rad): the
    rotation may turn at most this far (the constraint ``tr(R0ᵀ R) >= 1 + 2 cos(max_turn)``, which
    holds to Ipopt's tolerance: the pose fails the check if the row is short of its bound by more
    than ``TURN_TRACE_TOL``; :func:`~mnbv_opt.realize.spec.clip_motion` makes it exact). None: no limit.

    Guard: when the start pose is feasible, a solution with a larger ψ than the start's is a poor
    local answer (seen with ``mu_strategy = adaptive`` on binding instances, after a long excursion).
    Then the NLP is solved once more cold from the current pose with ``mu_strategy = monotone`` and
    the better valid answer is returned (``extra["retried"] = True``; ``iterations`` and ``seconds``
    add up both solves).

    Raises :class:`~mnbv_opt.errors.InputError` if a target is outside the view at the start
    (``spec.check_start()``). A failed solve is returned with ``success = False``, never raised.
    """
    if "ipopt_options" in overrides:  # the spelling of earlier versions
        overrides["ipopt"] = overrides.pop("ipopt_options") or ()
    opts = (DEFAULT_OPTIONS if options is None else options).with_(**overrides)
    motion_weight, tol, max_travel, max_turn = opts.motion_weight, opts.tol, opts.max_travel, opts.max_turn
    ipopt_options = opts.ipopt_options
    prob = build_nlp(spec.camera, spec.n)
    psi_start, _, slack0, _, _ = prob.report(spec, spec.position, spec.rotation)
    start_feasible = bool(slack0.min() >= spec.margin)
    if not slack0.min() > spec.margin + 1e-12:  # at or near the margin: the check that names the target
        spec.check_start()
    psi_start = float(psi_start)  # ψ (13) at the start
    res = _solve_once(spec, warm, motion_weight, ipopt_options, tol, max_travel, max_turn)
    # (the guard's premise needs a feasible start; a caller that lets an infeasible start through, as
    # the hybrid loop does while it restores the margin, gets an answer whose ψ must exceed the start's)
    if start_feasible and res.success and res.psi > psi_start * (1 + 1e-9) + GUARD_ABS_PSI:
        opts = dict(ipopt_options or {})
        opts["mu_strategy"] = "monotone"
        opts.pop("ipopt.mu_strategy", None)
        alt = _solve_once(spec, None, motion_weight, opts, tol, max_travel, max_turn)
        better = alt if (alt.success and alt.psi < res.psi) else res
        better.iterations = res.iterations + alt.iterations
        better.seconds = res.seconds + alt.seconds
        better.extra["retried"] = True
        better.message += f" (retried cold with mu_strategy=monotone: ψ {res.psi:.3e} -> {alt.psi:.3e})"
        return better
    res.extra["retried"] = False
    return res


def _solve_once(spec, warm, motion_weight, ipopt_options, tol, max_travel=None, max_turn=None) -> Realization:
    """One Ipopt solve of the realization NLP (see :func:`realize_nlp`; options already checked)."""
    prob = build_nlp(spec.camera, spec.n)
    opts_key = split_options(ipopt_options, tol)
    wa = _warm_arrays(warm, prob)
    trace_min = turn_bound(max_turn)
    turn = trace_min > -math.inf  # the turn row only with a limit (see RealizationNLP)
    ng = prob.ng if turn else prob.i_turn
    B = prob.buffered(opts_key, warm=wa is not None, turn=turn)
    ins = B.ins
    ins["p"][:] = _parameters(spec, motion_weight)
    ins["lbg"][:] = prob.lbg[:ng]
    ins["ubg"][:] = prob.ubg[:ng]
    if max_travel is not None:
        ins["ubg"][prob.i_travel] = float(max_travel) ** 2
    if turn:
        ins["lbg"][prob.i_turn] = trace_min
    if wa is None:
        ins["x0"][:3] = spec.position
        ins["x0"][3:] = spec.rotation.reshape(-1, order="F")
        ins["lam_g0"][:] = 0.0
        ins["lam_x0"][:] = 0.0
    else:
        ins["x0"][:], ins["lam_g0"][:], ins["lam_x0"][:] = wa[0], wa[1][:ng], wa[2]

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
        lam_g = np.zeros(prob.ng)  # the full layout (without the turn row its multiplier is 0)
        lam_g[:ng] = out["lam_g"]
        warm_out = {"x": xs.copy(), "lam_g": lam_g, "lam_x": out["lam_x"].copy()}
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
    trace = float(np.vdot(spec.rotation, R))  # tr(R0ᵀ R), the turn row
    # the angle of R0ᵀ R (as geometry.rotation_angle, in a tenth of its time: this is every solve)
    turned = math.acos(min(1.0, max(-1.0, 0.5 * (trace - 1.0)))) if math.isfinite(psi) else math.nan
    if trace_min > -math.inf and not trace >= trace_min - TURN_TRACE_TOL:
        ok = False
        problems = [*problems, f"the camera turned {turned:.6g} rad > max_turn {float(max_turn):.6g} rad"]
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
            "turn": turned,
            "active_constraints": active,
            "build_seconds": prob.build_seconds,
            **nums,
        },
    )
