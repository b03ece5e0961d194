"""The hybrid system of the paper, frame after frame, and the Monte Carlo driver.

One frame k (time ``t_k = k / fps``), camera at ``(r_k, R_k)``:

1. **Observe.** Every true target ``x_i(t_k)`` is taken to the camera frame, ``p = R_kᵀ (x_i - r_k)``.
   A target outside the TRUE signed field of view (14) is not observed: that target-frame counts as
   a field-of-view violation and its filter only predicts. The others are projected into both
   images, rounded to whole pixels (:meth:`StereoCamera.quantize`) and triangulated (1); the
   observation is ``y = R_k p̂ + r_k`` with covariance ``Σ = R_k J Q Jᵀ R_kᵀ`` (9), J at the
   observed (rounded) pixels.
2. **Filter.** Frame 0 initializes the filters (:func:`~mnbv_opt.filter.initialize`, velocity and
   acceleration zero with the scenario's ``velocity_std``, ``acceleration_std``); later frames update
   them (3c)-(3e), only the observed targets. The updated estimates, errors ``‖x̂_{k|k} - x_k‖`` and
   covariance traces ``tr(H U_{k|k} Hᵀ)`` are recorded. Then all filters predict to frame k+1
   (3a)-(3b). Update and prediction of all targets are one compiled call,
   :func:`~mnbv_opt.filter.filter_bank` ``(model, n).step`` (Joseph form; numpy without a compiler);
   :func:`kf_update` and :func:`kf_predict` are the numpy reference the tests compare it with.
3. **Objective.** Supremum (5) or centroid (6) from the predicted states: prior A and ``x̂_o``.
4. **Relative next best view** (10)-(12) from ``p_start = R_kᵀ (x̂_o - r_k)`` along a path of length
   ``speed / fps`` (:func:`~mnbv_opt.relative.next_best_view`, A rotated by ``R_k``).
5. **Realization** of the view with every PREDICTED target kept in view with a safety margin
   ``m = margin_sigmas · max_i sqrt(λ_max(H U_{i,k+1|k} Hᵀ)) + margin_floor`` (see :func:`safety_margin`):
   the barrier flow with travel limit ``speed / fps`` until the view is realized or the travel is
   spent (default, :data:`FLOW_KW`), or the NLP (option) with the travel as a constraint (its pose
   clipped to the limit only against the solver's tolerance, :func:`clip_motion`). A failed
   realization keeps the pose and is counted. The pose reached is ``(r_{k+1}, R_{k+1})``; the targets move on.

   When the current pose already violates the margin for the new predictions (targets drift
   outward between frames): the flow, which must start inside its margin, gets
   ``min(m, s/2)`` with s the current smallest slack (its barrier then pushes the targets back in);
   the NLP keeps m as a hard constraint from the infeasible start, and its goal is the objective's
   current relative position instead of the next best view (restore the margin first, chase the
   view later); if that fails too, ``s/2``. Targets whose predictions are already outside the
   current view are left out of the realization (they are lost; their filters keep predicting).

The camera's start: a uniformly random point of the scenario's start sphere, oriented toward the
targets' centroid (:func:`~mnbv_opt.io.look_at_rotation`); a start that does not see every target
with ``start.min_slack`` to spare is resampled (the number of tries is recorded).

Randomness: only the start (the observations are deterministic roundings). Run ``i`` draws it from
``np.random.SeedSequence(seed, spawn_key=(i,))`` — the i-th child of ``SeedSequence(seed).spawn`` —
so results do not depend on how runs are spread over workers, and both objectives see the same
starts (common random numbers).
"""

from __future__ import annotations

import math
import os
import threading
import time
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from mnbv_opt.compiled import Buffered, compiled
from mnbv_opt.errors import InputError, SolverError
from mnbv_opt.filter import TargetFilters, filter_bank, initialize, predict
from mnbv_opt.io import look_at_rotation
from mnbv_opt.objectives import OBJECTIVES, objective_prior
from mnbv_opt.realization import RealizationSpec
from mnbv_opt.relative import next_best_view
from mnbv_opt.scenarios import REALIZE, Scenario
from mnbv_opt.symbolic import exp_so3

#: per-frame realization codes stored in ``status`` (see :data:`STATUS_NAMES`)
ST_CONVERGED, ST_TRAVEL, ST_MAXITER, ST_CLIPPED, ST_FAILED, ST_NBV_FAILED, ST_NO_TARGET, ST_LAST = range(8)
STATUS_NAMES = {
    ST_CONVERGED: "converged",  # view realized (flow converged / NLP solved within the travel limit)
    ST_TRAVEL: "travel_limit",  # flow stopped at the travel limit
    ST_MAXITER: "max_iter",  # flow hit its iteration cap (the pose reached is used)
    ST_CLIPPED: "nlp_clipped",  # NLP solved, motion clipped to the travel limit
    ST_FAILED: "realization_failed",  # realization failed or infeasible: pose kept
    ST_NBV_FAILED: "nbv_failed",  # relative next best view failed (objective behind the camera, ...)
    ST_NO_TARGET: "no_target_in_view",  # no predicted target in the current view: pose kept
    ST_LAST: "last_frame",  # the last frame plans nothing
}
STAGES = ("observe", "filter", "plan", "realize")

#: accuracy of the relative next best view's endpoint (m): a micrometre, far below the pixel scale
#: (a pixel of disparity is centimetres of range at 1-2 m) and the realization's centimetre floor
NBV_TOL = 1e-6
#: the barrier flow stops as "realized" once ψ (13) < VIEW_TOL, i.e. the objective sits within 1 mm
#: of the next best view (the paper: "move until the view is realized or the maximum distance")
VIEW_TOL = 1e-6

#: how a frame runs the barrier flow: as the paper's hybrid system, "move until the view is realized
#: (ψ < VIEW_TOL) or the maximum distance is reached", so the single-instance stops that cut the
#: flow's drift along ψ's minimizers short (stall, balance) are off: the frame's travel is used to
#: keep lowering ψ̂ (docs/simulation.md)
FLOW_KW = {"view_tol": VIEW_TOL, "stall_steps": 0, "balance_tol": 0.0}
#: the loop calls the flow's compiled runner directly (False: through the checked realize_flow; the
#: tests compare the two)
_FAST_FLOW = True


# ------------------------------------------------------------------------------------ pieces
@lru_cache(maxsize=128)
def _native(graph: str, camera, n: int):
    """The compiled Function ``graph`` (``"observe"`` or ``"guard"``, see :mod:`mnbv_opt.symbolic`)
    of ``(camera, n)`` behind zero-copy buffers, with views for the pose inputs (``r``, ``R``); None
    without a compiler (the numpy code is then faster than CasADi's virtual machine)."""
    from mnbv_opt import symbolic

    F = getattr(symbolic, f"{graph}_graph")(camera, n)
    G = compiled(F)
    if G is F:
        return None
    call = Buffered(G)
    call.r = call.args[0]
    call.R = call.args[1].reshape(3, 3).T  # R, stored column-major
    return call


def observe(camera, r, R, X):
    """Stereo observation of world points X (n, 3) from pose (r, R).

    Returns ``(y (n, 3), Σ (n, 3, 3), observed (n,) bool, slack (n,))`` as :func:`observe_numpy`:
    one compiled call (:func:`mnbv_opt.symbolic.sx_observe` mapped over the targets) when a C
    compiler is available, else :func:`observe_numpy`. Both agree to rounding (tests).
    """
    n = X.shape[0]
    ob = _native("observe", camera, n)
    if ob is None:
        return observe_numpy(camera, r, R, X)
    ob.r[:] = r
    ob.R[...] = R
    ob.args[2][:] = X.ravel()
    Y, S, vis, slack = ob()
    return Y.reshape(n, 3).copy(), S.reshape(n, 3, 3).transpose(0, 2, 1).copy(), vis > 0, slack.copy()


def observe_numpy(camera, r, R, X):
    """Stereo observation of world points X (n, 3) from pose (r, R), in numpy.

    Returns ``(y (n, 3), Σ (n, 3, 3), observed (n,) bool, slack (n,))``: world observations and
    covariances (9) with J at the rounded pixels; ``observed`` is False for points outside the true
    signed field of view (14) (or with a rounded disparity <= 0), whose y and Σ are placeholders
    (zeros and the identity) that :func:`~mnbv_opt.filter.update` ignores; ``slack`` is the smallest
    signed slack of (14) of each point, metres.

    The same closed forms as :meth:`StereoCamera.project`, ``quantize``, ``triangulate``,
    ``jacobian`` (the tests compare them), written once for all targets without input checks.
    """
    f, b, w = camera.focal, camera.baseline, camera.width
    c = _obs_constants(f, b, w)
    P = (X - r) @ R
    # the three slacks of (14) as one (n, 3) expression; the multiplications by 1 and 0 and the
    # subtraction of 0 are exact, so these are the numbers of StereoCamera.fov_slacks
    s3 = (P[:, _ZZZ] * c[0] - c[1]) / c[2] - np.abs(P) * c[3]
    slack = s3.min(axis=1)
    z = P[:, 2]
    everyone = float(slack.min()) > 0  # every slack > 0: every target is in view
    if everyone:
        vis = np.ones(X.shape[0], bool)
        inv = f / z
    else:
        vis = (s3[:, 0] >= 0) & (s3[:, 1] >= 0) & (s3[:, 2] > 0)
        everyone = bool(vis.all())
        inv = f / (z if everyone else np.where(vis, z, 1.0))
    # quantize: rows (x + b/2, x - b/2, y) f/z rounded with np.rint (one gather, one add, one rint)
    px = np.rint((P[:, _PX_COLS] + c[4]) * inv[:, None])
    # the pixel quantities as one (n, 9) array: integer combinations of whole numbers are exact
    B = px @ _PIX_MIX + c[5]  # x_l, x_r, y, x_l + x_r, (x_l + x_r)/2, d = x_l - x_r, 2y, f, 2f
    d = B[:, 5]
    seen_all = everyone and float(d.min()) > 0
    if not seen_all:
        vis &= d > 0
        d = np.where(vis, d, 1.0)
    # triangulation (1) and J Q Jᵀ with J = (b/d²) [[-xr, xl, 0], [-y, y, d], [-f, f, 0]], Q = σ² I:
    # Jᵀ-free entries x_l² + x_r², y(x_l + x_r), f(x_l + x_r), 2y·y + d², 2f·y, 2f·f of the
    # symmetric 3x3, row-major, as two products of columns of B
    bd = b / d
    p_hat = B[:, _PHAT] * bd[:, None]  # (b/d) ((x_l + x_r)/2, y, f)
    M = (B[:, _M_A] * B[:, _M_B] + B[:, _M_C] * B[:, _M_D]).reshape(-1, 3, 3)
    c2 = camera.pixel_sigma**2 * (bd / d) ** 2
    S = (R @ M @ R.T) * c2[:, None, None]
    y = p_hat @ R.T + r
    if not (seen_all or vis.all()):
        hidden = ~vis
        y[hidden] = 0.0
        S[hidden] = np.eye(3)
    return y, S, vis, slack


@lru_cache(maxsize=64)
def _obs_constants(f: float, b: float, w: float) -> tuple:
    """Per-camera constant rows of :func:`observe`: (w, w, 1), (bf, 0, bf/w), (2f, 2f, 1), (1, 1, 0),
    (b/2, -b/2, 0) and the constant columns (f, 2f) of the pixel array B."""
    rows = (
        (w, w, 1.0),
        (b * f, 0.0, b * f / w),
        (2 * f, 2 * f, 1.0),
        (1.0, 1.0, 0.0),
        (b / 2, -b / 2, 0.0),
        (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, f, 2 * f, 0.0),
    )
    return tuple(np.array(v) for v in rows)


_ZZZ = np.array([2, 2, 2])
_PX_COLS = np.array([0, 0, 1])  # columns of p for (x_l, x_r, y) before the shifts ±b/2
#: B = px @ _PIX_MIX + (0, ..., f, 2f, 0): columns x_l, x_r, y, x_l + x_r, (x_l + x_r)/2, x_l - x_r, 2y,
#: f, 2f, 0 (px's columns are x_l, x_r, y)
_PIX_MIX = np.array(
    [
        [1.0, 0.0, 0.0, 1.0, 0.5, 1.0, 0.0, 0.0, 0.0, 0.0],
        [0.0, 1.0, 0.0, 1.0, 0.5, -1.0, 0.0, 0.0, 0.0, 0.0],
        [0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 2.0, 0.0, 0.0, 0.0],
    ]
)
_PHAT = np.array([4, 2, 7])  # (x_l + x_r)/2, y, f
# M (row-major) = B[:, A] B[:, B] + B[:, C] B[:, D]: 9 = the zero column
_M_A = np.array([0, 2, 7, 2, 6, 8, 7, 8, 8])
_M_B = np.array([0, 3, 3, 3, 2, 2, 3, 2, 7])
_M_C = np.array([1, 9, 9, 9, 5, 9, 9, 9, 9])
_M_D = np.array([1, 9, 9, 9, 5, 9, 9, 9, 9])


def predicted_guard(camera, r, R, Xp, Cp) -> tuple[np.ndarray, np.ndarray]:
    """For predicted targets Xp (n, 3) with position covariances Cp (n, 3, 3): the smallest signed
    slack of (14) of each from pose (r, R) and the largest eigenvalue of each covariance — one
    compiled call (:func:`mnbv_opt.symbolic.guard_graph`), else numpy (the same numbers to rounding)."""
    n = Xp.shape[0]
    g = _native("guard", camera, n)
    if g is None:
        return fov_slack_min(camera, (Xp - r) @ R), np.linalg.eigvalsh(Cp)[:, -1]
    g.r[:] = r
    g.R[...] = R
    g.args[2][:] = Xp.ravel()
    g.args[3][:] = Cp.ravel()  # each Cp[i] is symmetric (to rounding): row-major = column-major
    slack, lam = g()
    return slack.copy(), lam.copy()


def fov_slack_min(camera, P) -> np.ndarray:
    """The smallest signed slack of (14) of each relative point P (n, 3), the formulas of
    :meth:`StereoCamera.fov_slacks` without its input checks (P is built by the loop)."""
    f, b, w = camera.focal, camera.baseline, camera.width
    x, yy, z = P.T
    return np.minimum(np.minimum((w * z - b * f) / (2 * f) - np.abs(x), w * z / (2 * f) - np.abs(yy)), z - b * f / w)


def kf_update(filters: TargetFilters, y, sigma, observed) -> TargetFilters:
    """Reference (the loop uses :func:`~mnbv_opt.filter.filter_bank`): the update (3c)-(3e) of
    :func:`mnbv_opt.filter.update` in its standard form
    ``U ← U - K S Kᵀ`` (symmetrized), using ``H = [I 0 0]`` to skip the 9x9 products of the Joseph
    form: the same numbers to rounding (the tests compare both), about five times faster."""
    x, P = filters.x, filters.P
    S = P[:, :3, :3] + sigma
    PHt = P[:, :, :3]
    K = np.swapaxes(np.linalg.solve(S, np.swapaxes(PHt, 1, 2)), 1, 2)  # (n, 9, 3)
    x_new = x + np.einsum("nij,nj->ni", K, y - x[:, :3])
    P_new = P - K @ np.swapaxes(PHt, 1, 2)
    P_new = 0.5 * (P_new + np.swapaxes(P_new, 1, 2))
    obs = np.asarray(observed, bool)
    if obs.all():
        return TargetFilters(x_new, P_new)
    return TargetFilters(np.where(obs[:, None], x_new, x), np.where(obs[:, None, None], P_new, P))


def kf_predict(filters: TargetFilters, F: np.ndarray, W: np.ndarray) -> TargetFilters:
    """(3a)-(3b) of :func:`mnbv_opt.filter.predict` with the model's F and W computed once per run."""
    return TargetFilters(filters.x @ F.T, F @ filters.P @ F.T + W)


def safety_margin(scn: Scenario, pos_cov: np.ndarray) -> float:
    """``margin_sigmas · max_i sqrt(λ_max(C_i)) + margin_floor`` for predicted position covariances C
    (the loop evaluates the same expression inline, next to the slacks)."""
    lam = np.linalg.eigvalsh(pos_cov)[:, -1]
    return float(scn.margin_sigmas * math.sqrt(max(float(lam.max()), 0.0)) + scn.margin_floor)


def sample_start(scn: Scenario, rng: np.random.Generator, X0: np.ndarray):
    """A start pose on the scenario's sphere, looking at the centroid of X0, seeing every target with
    ``start_min_slack`` to spare; returns ``(r, R, tries)``."""
    c = X0.mean(axis=0)
    for tries in range(1, scn.start_max_tries + 1):
        u = rng.normal(size=3)
        nu = np.linalg.norm(u)
        if nu == 0:
            continue
        r = scn.start_center + scn.start_radius * u / nu
        if np.linalg.norm(c - r) == 0:
            continue
        R = look_at_rotation(r, c)
        if float(scn.camera.fov_slacks((X0 - r) @ R).min()) >= scn.start_min_slack:
            return r, R, tries
    raise InputError(
        f"{scn.source}: no start on the sphere of radius {scn.start_radius} m sees every target with "
        f"{scn.start_min_slack} m to spare after {scn.start_max_tries} tries (enlarge [start] radius)"
    )


def log_so3(R: np.ndarray) -> np.ndarray:
    """The rotation vector w with ``exp_so3(w) = R`` (angle in [0, π])."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(R).as_rotvec()


def clip_motion(spec: RealizationSpec, r1, R1, max_travel: float, halvings: int = 12, required: float | None = None):
    """Move from the spec's pose toward ``(r1, R1)`` with the translation limited to ``max_travel``.

    The camera position moves on the straight line, ``r(t) = r0 + t (r1 - r0)`` with
    ``t = min(1, max_travel / ‖r1 - r0‖)``; the rotation on the geodesic, ``R(s) = R0 Exp(s Log(R0ᵀ R1))``.
    Rotation costs no travel (as in the barrier flow, whose travel is the camera's path Σ|Δr|), so
    ``s = 1`` is tried first, then ``s = t``. The interpolated pose need not keep every target in view
    (the field of view is not convex in the pose), so t (and s) are halved until every predicted
    target is inside the view with ``required`` (default: the spec's margin) to spare. Returns
    ``(r, R, t)``; t = 0 means the pose is kept.
    """
    r0, R0 = spec.position, spec.rotation
    r1, R1 = np.asarray(r1, float), np.asarray(R1, float)
    need = spec.margin if required is None else float(required)
    d = float(np.linalg.norm(r1 - r0))
    t = 1.0 if d <= max_travel else max_travel / d
    if t >= 1.0:
        return r1.copy(), R1.copy(), 1.0
    w = log_so3(R0.T @ R1)

    def ok(r, R):
        return float(spec.camera.fov_slacks((spec.targets - r) @ R).min()) >= need

    for _ in range(halvings):
        r = r0 + t * (r1 - r0)
        for s_ in (1.0, t):
            R = R1 if s_ == 1.0 else R0 @ exp_so3(s_ * w)
            if ok(r, R):
                return r, R.copy(), t
        t *= 0.5
    return r0.copy(), R0.copy(), 0.0


class _RestoreMarginSpec(RealizationSpec):
    """A spec whose start may violate the safety margin (targets still inside the signed view):
    the NLP's hard constraints then restore the margin from the infeasible start."""

    def check_start(self) -> None:
        slack = self.camera.fov_slacks(self.relative_targets()).min(axis=1)
        if np.any(slack <= 0):
            i = int(np.argmin(slack))
            raise InputError(f"target {i} is outside the field of view at the start (signed margin {slack[i]:.4g} m)")


def _realize_nlp_step(realize_nlp, cam, r, R, Xp, x_o, view, scn, m, s_min, travel_limit, warm):
    """One NLP realization within the travel limit (a constraint of the NLP; the clip afterwards only
    guards against the solver's tolerance): ``(r, R, code, warm)``."""
    cls = RealizationSpec if s_min > m else _RestoreMarginSpec
    spec = cls(cam, r, R, Xp, x_o, view, rho=scn.rho, gain=scn.gain, margin=m)
    if warm is not None:
        warm = dict(warm)
        warm["x"] = np.concatenate([r, R.ravel(order="F")])  # primal start: the current pose
    res = realize_nlp(spec, warm=warm, max_travel=travel_limit)  # the frame's travel is a constraint
    if not (res.success and np.all(np.isfinite(res.position))):
        return r, R, ST_FAILED, None
    r1, R1, t = clip_motion(spec, res.position, res.rotation, travel_limit, required=min(m, s_min))
    code = ST_CONVERGED if t >= 1.0 else (ST_CLIPPED if t > 0 else ST_FAILED)
    return r1, R1, code, res.extra.get("warm")


# ------------------------------------------------------------------------------------- one run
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
    margin: np.ndarray  # (F,) safety margin used when planning frame k -> k+1, m
    status: np.ndarray  # (F,) realization code (STATUS_NAMES)
    travel: np.ndarray  # (F,) ‖r_{k+1} - r_k‖, m
    start_tries: int
    seconds: float
    stage_seconds: np.ndarray = field(default_factory=lambda: np.zeros(len(STAGES)))

    @property
    def fov_violations(self) -> int:
        return int((~self.observed).sum())


def simulate_run(
    scn: Scenario,
    objective: str,
    run: int,
    *,
    seed: int | None = None,
    realize: str | None = None,
    frames: int | None = None,
    truth: np.ndarray | None = None,
) -> RunResult:
    """Simulate run number ``run`` of ``scn`` with ``objective``; see the module docstring.

    ``seed`` (default ``scn.seed``), ``realize`` (``"flow"`` | ``"nlp"``, default ``scn.realize``) and
    ``frames`` (default ``scn.frames``) override the scenario; ``truth`` (frames, n, 3) replaces the
    scenario's trajectories (used by tests to force a target out of view).
    """
    if objective not in OBJECTIVES:
        raise InputError(f"unknown objective {objective!r}; expected one of {', '.join(OBJECTIVES)}")
    realize = scn.realize if realize is None else realize
    if realize not in REALIZE:
        raise InputError(f"unknown realization {realize!r}; expected one of {', '.join(REALIZE)}")
    seed = scn.seed if seed is None else int(seed)
    X = scn.truth(frames) if truth is None else np.asarray(truth, float)
    F, n = X.shape[0], X.shape[1]
    cam, model = scn.camera, scn.motion_model
    bank = filter_bank(model, n)
    rho_f, gain_f = float(scn.rho), float(scn.gain)
    travel_limit = scn.max_travel
    if realize == "flow":
        from mnbv_opt.realize_flow import DT0, STATE, flow_consts, flow_runner, realize_flow
        from mnbv_opt.realize_flow import STATUS as FLOW_STATUS

        consts_f = flow_consts(**FLOW_KW)
        _F_MARGIN, _F_PSI_HAT, _F_STATUS = STATE["margin"], STATE["psi_hat"], STATE["status"]
    else:
        from mnbv_opt.realize_nlp import realize_nlp

    t_run = time.perf_counter()
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(int(run),)))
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
        status=np.full(F, ST_LAST, np.int8),
        travel=np.zeros(F),
        start_tries=tries,
        seconds=0.0,
    )
    st = out.stage_seconds
    filt = None
    dt_flow = None
    warm = None
    clock = time.perf_counter
    for k in range(F):
        t0 = clock()
        out.camera_position[k] = r
        out.camera_rotation[k] = R
        y, S, vis, slack = observe(cam, r, R, X[k])
        out.observed[k] = vis
        out.fov_slack[k] = slack
        t1 = clock()
        if filt is None:
            if not vis.all():  # cannot happen after sample_start; guard for custom truths
                raise SolverError(f"run {run}: targets {np.flatnonzero(~vis).tolist()} not seen at the first frame")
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
        Xp = filt.x[:, :3]
        Cp = filt.P[:, :3, :3]
        t2 = clock()

        # plan: objective and relative next best view
        prior = objective_prior(objective, Xp, Cp)
        p_start = R.T @ (prior.position - r)
        code = ST_CONVERGED
        view = None
        if p_start[2] > 0:
            try:
                view = next_best_view(
                    cam, prior.covariance, p_start, R, travel_limit, scn.criterion, tol=NBV_TOL
                ).position
            except (InputError, SolverError):
                view = None
        if view is None:
            code = ST_NBV_FAILED
        t3 = clock()

        # realize it, keeping every predicted target in view with a safety margin
        r_new, R_new = r, R
        if view is not None:
            slack_now, lam_all = predicted_guard(cam, r, R, Xp, Cp)
            keep = slack_now > 0
            every = bool(keep.all())
            if not (every or keep.any()):
                code = ST_NO_TARGET
            else:
                Xk = Xp if every else Xp[keep]
                lam = float(lam_all.max() if every else lam_all[keep].max())  # safety_margin, inline
                m_want = float(scn.margin_sigmas * math.sqrt(max(lam, 0.0)) + scn.margin_floor)
                s_min = float(slack_now.min() if every else slack_now[keep].min())
                try:
                    if realize == "flow":
                        # the flow needs a start inside the margin; its barrier then pushes the
                        # targets back inward, so a shrunk margin recovers by itself
                        m = min(m_want, 0.5 * s_min)
                        if not view[2] > 0:  # what RealizationSpec would reject
                            raise InputError("desired view is behind the camera")
                        # every input is built (and checked) by this loop: the runner directly, on
                        # all n targets with the lost ones masked out (one compiled graph per n)
                        run_f = flow_runner(cam, n, masked=not every)
                        # warm start: the last frame's Δt, but not below the default start (a frame
                        # that ended on rejected steps leaves a tiny Δt that would freeze the next)
                        dt0 = DT0 if dt_flow is None else max(dt_flow, DT0)
                        with run_f.lock:
                            s_f, _ = (None, None) if not _FAST_FLOW else run_f.solve(Xp, view, prior.position, r, R, rho_f, gain_f, m, travel_limit,
                                                 consts_f, dt0, mask=None if every else keep)
                        if s_f is None:  # the start is not clearly inside the margin: the checked call
                            spec = RealizationSpec._trusted(
                                cam, r, R, np.ascontiguousarray(Xk), np.asarray(prior.position, float),
                                np.asarray(view, float), rho_f, gain_f, m,
                            )
                            res = realize_flow(spec, max_travel=travel_limit, dt0=dt0, **FLOW_KW)
                            s_f = np.concatenate([res.position, res.rotation.ravel(order="F"), [res.extra["dt"]]])
                            ok, status = res.success, res.status
                        else:
                            ok = s_f[_F_MARGIN] > m and math.isfinite(s_f[_F_PSI_HAT])
                            status = FLOW_STATUS[int(s_f[_F_STATUS])]
                        if ok and all(map(math.isfinite, s_f[:12].tolist())):
                            r_new, R_new = s_f[:3], s_f[3:12].reshape(3, 3, order="F")
                            code = {"converged": ST_CONVERGED, "travel_limit": ST_TRAVEL}.get(status, ST_MAXITER)
                            dt_flow = float(s_f[12])
                        else:
                            code = ST_FAILED
                    else:
                        m = m_want
                        # safety first: while the margin is violated, hold the objective's current
                        # relative position (ψ = 0 here) and let the NLP only restore the margin
                        goal = view if s_min > m_want else p_start
                        r_new, R_new, code, warm = _realize_nlp_step(
                            realize_nlp, cam, r, R, Xk, prior.position, goal, scn, m, s_min, travel_limit, warm
                        )
                        if code == ST_FAILED and s_min <= m_want:
                            m = 0.5 * s_min  # the margin cannot be restored: keep what is left
                            r_new, R_new, code, warm = _realize_nlp_step(
                                realize_nlp, cam, r, R, Xk, prior.position, view, scn, m, s_min, travel_limit, None
                            )
                    out.margin[k] = m
                except (InputError, SolverError, RuntimeError):
                    code = ST_FAILED
                    r_new, R_new = r, R
        out.status[k] = code
        dr = r_new - r
        out.travel[k] = math.sqrt(dr @ dr)  # = np.linalg.norm(dr), without its dispatch
        r, R = np.asarray(r_new, float).copy(), np.asarray(R_new, float).copy()
        t4 = clock()
        st += (t1 - t0, t2 - t1, t3 - t2, t4 - t3)
    E = out.estimate - X[:F]
    out.error[:] = np.sqrt(np.einsum("kij,kij->ki", E, E))
    out.seconds = time.perf_counter() - t_run
    return out


# ------------------------------------------------------------------------------- Monte Carlo
_RUN_LOCK = threading.Lock()  # the compiled Functions' buffers are per process, not re-entrant


def _task(args) -> RunResult:
    scn, objective, run, seed, realize, frames = args
    with _RUN_LOCK:
        return simulate_run(scn, objective, run, seed=seed, realize=realize, frames=frames)


@dataclass
class StudyResult:
    """Runs of one scenario: ``runs[objective]`` is the list of RunResult ordered by run index;
    ``wall_seconds[objective]`` the wall time of that objective's batch."""

    scenario: Scenario
    seed: int
    realize: str
    frames: int
    workers: int
    runs: dict
    wall_seconds: dict
    scheduler: str | None = None


def _progress(total, desc, enabled):
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="run", disable=not enabled, file=None, leave=True, dynamic_ncols=True)


def run_study(
    scn: Scenario,
    objectives=None,
    *,
    runs: int | None = None,
    seed: int | None = None,
    workers: int | None = None,
    realize: str | None = None,
    frames: int | None = None,
    scheduler: str | None = None,
    progress: bool = True,
) -> StudyResult:
    """Run ``runs`` simulations of each objective, in parallel across ``workers`` processes
    (default ``os.cpu_count()``; 1 runs in this process) or on a Dask cluster (``scheduler``: the
    address of a ``dask.distributed`` scheduler, or ``"local"`` for a LocalCluster with ``workers``
    processes). The results are identical for any worker count or scheduler."""
    objectives = tuple(scn.objectives if objectives is None else objectives)
    for o in objectives:
        if o not in OBJECTIVES:
            raise InputError(f"unknown objective {o!r}; expected one of {', '.join(OBJECTIVES)}")
    runs = scn.runs if runs is None else int(runs)
    if runs < 1:
        raise InputError(f"runs must be >= 1, got {runs}")
    seed = scn.seed if seed is None else int(seed)
    if seed < 0:
        raise InputError(f"seed must be >= 0, got {seed}")
    realize = scn.realize if realize is None else realize
    if realize not in REALIZE:
        raise InputError(f"unknown realization {realize!r}; expected one of {', '.join(REALIZE)}")
    frames = scn.frames if frames is None else int(frames)
    if frames < 2:
        raise InputError(f"frames must be >= 2, got {frames}")
    workers = (os.cpu_count() or 1) if workers is None else int(workers)
    if workers < 1:
        raise InputError(f"workers must be >= 1, got {workers}")

    results: dict = {}
    walls: dict = {}
    if scheduler is not None:
        _run_dask(scn, objectives, runs, seed, realize, frames, workers, scheduler, progress, results, walls)
    elif workers == 1 or runs == 1:
        for o in objectives:
            t0 = time.perf_counter()
            with _progress(runs, o, progress) as bar:
                out = []
                for i in range(runs):
                    out.append(_task((scn, o, i, seed, realize, frames)))
                    bar.update(1)
            results[o] = out
            walls[o] = time.perf_counter() - t0
    else:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor, as_completed

        ctx = mp.get_context(_start_method())
        with ProcessPoolExecutor(max_workers=min(workers, runs), mp_context=ctx) as pool:
            # warm the workers (imports and compiled Functions) outside the timed batches
            list(pool.map(_warm, [(scn, realize)] * min(workers, runs)))
            for o in objectives:
                t0 = time.perf_counter()
                futs = {pool.submit(_task, (scn, o, i, seed, realize, frames)): i for i in range(runs)}
                out = [None] * runs
                with _progress(runs, o, progress) as bar:
                    for f in as_completed(futs):
                        out[futs[f]] = f.result()
                        bar.update(1)
                results[o] = out
                walls[o] = time.perf_counter() - t0
    return StudyResult(scn, seed, realize, frames, workers, results, walls, scheduler)


def _start_method() -> str:
    """``fork`` on Linux (fast, and scripts need no ``if __name__ == "__main__"`` guard; the pool is
    created before any progress-bar thread), ``spawn`` elsewhere; ``MNBV_MP_START`` overrides."""
    import multiprocessing as mp
    import sys

    env = os.environ.get("MNBV_MP_START")
    if env:
        if env not in mp.get_all_start_methods():
            raise InputError(f"MNBV_MP_START={env!r} is not a start method here ({', '.join(mp.get_all_start_methods())})")
        return env
    return "fork" if sys.platform.startswith("linux") else "spawn"


def _warm(args) -> int:
    """Build (or load) the compiled Functions of this worker once, with a 2-frame run."""
    scn, realize = args
    with _RUN_LOCK:
        simulate_run(scn, scn.objectives[0], 0, realize=realize, frames=2)
    return os.getpid()


def _run_dask(scn, objectives, runs, seed, realize, frames, workers, scheduler, progress, results, walls):
    try:
        from dask.distributed import Client, LocalCluster, as_completed
    except ImportError:
        raise InputError(
            "--scheduler needs dask.distributed: pip install 'dask[distributed]' (or the mnbv-opt[dask] extra)"
        ) from None
    cluster = None
    if scheduler == "local":
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None)
        client = Client(cluster)
    else:
        try:
            client = Client(scheduler, timeout="20s")
        except (OSError, TimeoutError) as e:
            raise InputError(f"cannot connect to the Dask scheduler at {scheduler}: {e}") from None
    try:
        client.run(_warm, (scn, realize))  # build the compiled Functions on every worker once
        for o in objectives:
            t0 = time.perf_counter()
            futs = client.map(_task, [(scn, o, i, seed, realize, frames) for i in range(runs)], pure=False)
            index = {f.key: i for i, f in enumerate(futs)}
            out = [None] * runs
            with _progress(runs, o, progress) as bar:
                for f in as_completed(futs):
                    out[index[f.key]] = f.result()
                    bar.update(1)
            results[o] = out
            walls[o] = time.perf_counter() - t0
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
