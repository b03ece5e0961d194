"""The relative-frame next best view (10)-(12).

``h(p) = crit Ξ(p)`` with ``Ξ(p) = [A⁻¹ + Σ(p)⁻¹]⁻¹`` (Lemma 2.1) and ``Σ(p)`` the stereo covariance at
relative position p. :func:`next_best_view` integrates the gradient flow (11) from the objective's
current relative position along its path until the path length reaches the travel limit (or the
gradient vanishes). The path is parametrized by arclength, ``dp/ds = -∇h/‖∇h‖`` — the same curve as
``ṗ = -∇h`` traversed at unit speed — and integrated by RK4 with N and 2N steps in one compiled
CasADi Function; where the Richardson estimate of the endpoint's error exceeds ``tol`` the step
count grows (to what the N⁻⁴ error model asks for) until it does not. Where the prior is long and
thin (a range-elongated covariance) the path bends sharply at first and needs a few hundred steps.

:func:`h_gradient_analytic` is Proposition 3.1 written out in numpy with the closed-form derivative
of Σ(p); it is independent of CasADi's automatic differentiation and the tests compare the two.

**Beliefs.** Σ(p) is the planner's *belief* of the measurement covariance, one of
:data:`~mnbv_opt.model.symbolic.BELIEFS` (``belief=`` of :func:`potential`, :func:`potential_gradient`,
:func:`next_best_view`, :func:`planner`): ``"stereo"``, the true ``J Q Jᵀ`` (the default, and the only
one the closed forms :func:`sigma_and_derivatives`, :func:`h_gradient_analytic` and
:func:`sx_trace_h_grad` are written for), ``"independent"`` (its diagonal) or ``"isotropic"``
(``σ_z(z)² I``); the other beliefs' gradients are CasADi's automatic differentiation. Only the relative
stage uses a belief: the objective, the realization and the filter keep the true model.

(Just over 500 lines and kept as one file: the relative next best view's flow, its step control and
the closed-form gradient it is tested against are one formula's home; split, each half would import
the other's internals.)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from mnbv_opt.checks import as_points, as_rotation, as_spd
from mnbv_opt.compiled import Buffered, compiled
from mnbv_opt.errors import InputError, SolverError
from mnbv_opt.model.camera import StereoCamera
from mnbv_opt.model.symbolic import BELIEFS, CRITERIA, belief_tag, camera_graphs

#: relative "gradient vanished" threshold: the path stops where ‖∇h‖ · 1 m <= GRAD_RTOL · h(p_start);
#: the same number (times h) regularizes the speed of the arclength flow.
GRAD_RTOL = 1e-10

#: the default path-length budget of one planning step: the paper's camera speed 1 m/s at 30 fps
DEFAULT_MAX_TRAVEL = 1.0 / 30.0
#: default accuracy of the next best view's endpoint (m) and cap on the RK4 steps of its path
DEFAULT_TOL = 1e-7
MAX_STEPS = 4096


@dataclass(frozen=True)
class NBVResult:
    """The relative next best view: ``position`` p_o, the criterion at the start and at p_o, the
    length of the integrated path, the number of RK4 steps of the accepted solution, the gradient
    norm at the start, the step-doubling error estimate of the endpoint (metres), the criterion and
    the belief of the measurement noise it was planned with (the values are the belief's)."""

    position: np.ndarray
    start: np.ndarray
    value_before: float
    value_after: float
    path_length: float
    iterations: int
    gradient_norm: float
    error_estimate: float
    criterion: str
    belief: str = "stereo"


def _check_criterion(criterion: str):
    if criterion not in CRITERIA:
        raise InputError(f"unknown criterion {criterion!r}; expected one of {', '.join(CRITERIA)}")


def _check_belief(belief: str):
    if belief not in BELIEFS:
        raise InputError(f"unknown belief {belief!r}; expected one of {', '.join(BELIEFS)}")


def _start_point(camera: StereoCamera, p_start) -> np.ndarray:
    pts, single = as_points(p_start, "start position")
    if not single:
        raise InputError(f"start position must have shape (3,), got {np.shape(p_start)}")
    p = pts[0]
    if p[2] <= 0:
        raise InputError(f"start position {p.tolist()} is behind the camera (z = {p[2]} <= 0)")
    return p


def relative_prior(prior, R=None) -> np.ndarray:
    """The prior covariance in the camera frame, ``Rᵀ A R`` (criteria are rotation invariant)."""
    A = as_spd(prior, "prior covariance")
    if A.shape != (3, 3):
        raise InputError(f"prior covariance must be 3x3, got shape {A.shape}")
    if R is None:
        return A
    R = as_rotation(R)
    return R.T @ A @ R


def potential(camera: StereoCamera, prior, p, R=None, criterion: str = "trace", belief: str = "stereo") -> float:
    """``h(p)``: the criterion of the fused covariance at relative position p (Σ(p) of ``belief``)."""
    _check_criterion(criterion)
    _check_belief(belief)
    A = relative_prior(prior, R)
    p = _start_point(camera, p)
    return float(camera_graphs(camera, belief).h[criterion](p, A))


def potential_gradient(camera: StereoCamera, prior, p, R=None, criterion: str = "trace", belief: str = "stereo"):
    """``(h(p), ∇h(p))`` by CasADi's automatic differentiation (Σ(p) of ``belief``)."""
    _check_criterion(criterion)
    _check_belief(belief)
    A = relative_prior(prior, R)
    p = _start_point(camera, p)
    hv, g = camera_graphs(camera, belief).h_grad[criterion](p, A)
    return float(hv), np.array(g).ravel()


def sigma_and_derivatives(camera: StereoCamera, p: np.ndarray):
    """Closed-form ``Σ(p)`` (camera frame) and ``∂Σ/∂p_j``, j = x, y, z.

    With ``d = f b / z`` the Jacobian of (1) at ``project(p)`` is ``J = c M`` with ``c = z/(f b)`` and
    ``M = [[-(x - b/2), x + b/2, 0], [-y, y, b], [-z, z, 0]]``, so ``Σ = c² M Q Mᵀ``.
    """
    b, f = camera.baseline, camera.focal
    Q = camera.Q
    x, y, z = p
    c = z / (f * b)
    M = np.array([[-(x - b / 2), x + b / 2, 0.0], [-y, y, b], [-z, z, 0.0]])
    MQM = M @ Q @ M.T
    S = c * c * MQM
    dS = []
    for j in range(3):
        Mj = np.zeros((3, 3))
        Mj[j, 0], Mj[j, 1] = -1.0, 1.0
        cj = 1.0 / (f * b) if j == 2 else 0.0
        dS.append(2 * c * cj * MQM + c * c * (Mj @ Q @ M.T + M @ Q @ Mj.T))
    return S, dS


def h_gradient_analytic(camera: StereoCamera, prior, p, R=None) -> tuple[float, np.ndarray]:
    """Proposition 3.1 for the trace: ``[∇h]_j = tr(Σ⁻¹ Ξ² Σ⁻¹ ∂Σ/∂p_j)``; returns ``(h, ∇h)``."""
    A = relative_prior(prior, R)
    p = _start_point(camera, p)
    S, dS = sigma_and_derivatives(camera, p)
    Si = np.linalg.inv(S)
    Xi = np.linalg.inv(np.linalg.inv(A) + Si)
    G = Si @ Xi @ Xi @ Si
    return float(np.trace(Xi)), np.array([np.trace(G @ dSj) for dSj in dS])


def next_best_view(
    camera: StereoCamera,
    prior,
    p_start,
    R=None,
    max_travel: float = DEFAULT_MAX_TRAVEL,
    criterion: str = "trace",
    tol: float = DEFAULT_TOL,
    max_steps: int = MAX_STEPS,
    belief: str = "stereo",
) -> NBVResult:
    """Integrate the gradient flow (11) of h from ``p_start`` along a path of length ``max_travel``.

    Parameters
    ----------
    camera : the stereo camera.
    prior : the objective's predicted (prior) covariance ``H U Hᵀ``, world frame, 3x3 SPD.
    p_start : the objective's current relative position (camera frame), z > 0.
    R : the camera rotation at the last observation (Σ is rotated by it); identity if None.
    max_travel : the path-length budget (m), e.g. camera speed / frame rate.
    criterion : ``"trace"`` (the paper's), ``"det"`` or ``"max_eig"``.
    tol : accuracy of the endpoint (m, default 0.1 µm), by the Richardson error estimate of RK4
        with a growing number of steps.
    max_steps : cap on the RK4 steps of the path.
    belief : the measurement covariance Σ(p) the view is planned with, one of
        :data:`~mnbv_opt.model.symbolic.BELIEFS`: ``"stereo"`` (the true ``J Q Jᵀ``), ``"independent"``
        (its diagonal), ``"isotropic"`` (``σ_z(z)² I``, ``σ_z = σ z²/(f b)``).

    The path stops early where the gradient vanishes (``‖∇h‖ <= GRAD_RTOL · h(p_start)`` per metre), so
    ``‖p_o - p_start‖ <= path_length <= max_travel`` and ``value_after <= value_before``.
    """
    _check_criterion(criterion)
    _check_belief(belief)
    P = planner(camera, criterion, belief)
    if _plain(p_start, (3,)) and _plain(prior, (3, 3)) and (R is None or _plain(R, (3, 3))):
        # fast path: the compiled call checks the inputs too; max_travel is checked after it, as below
        try:
            L = float(max_travel)
        except (TypeError, ValueError):
            L = math.nan
        travel_ok = math.isfinite(L) and L >= 0
        res = P.solve_world(p_start, prior, R, L if travel_ok else 0.0, tol, max_steps)
        if res is not None:
            if not travel_ok:
                raise InputError(f"max_travel must be a non-negative number of metres, got {max_travel}")
            return res
    A = relative_prior(prior, R)
    p0 = _start_point(camera, p_start)
    if not (math.isfinite(max_travel) and max_travel >= 0):
        raise InputError(f"max_travel must be a non-negative number of metres, got {max_travel}")
    return P.solve(p0, A, float(max_travel), tol, max_steps)


def _plain(a, shape) -> bool:
    """A float64 numpy array of this shape (what the fast path of :func:`next_best_view` copies as is)."""
    return type(a) is np.ndarray and a.shape == shape and a.dtype == np.float64


#: RK4 steps of the first, fused step-doubling pair (N and 2N in one call)
PAIR_STEPS = 4
#: RK4 steps per call of the refinement (step counts beyond the pair are multiples of it)
CHUNK_STEPS = 16
#: the long refinement call: this many chunks of CHUNK_STEPS in one call (64 steps)
LONG_CHUNK = 4
#: the compiled input checks of the hot path are stricter than the Python checks by this factor, so
#: an input they pass always passes :func:`relative_prior` and :func:`_start_point` too
_CHECK_SAFETY = 0.5
_FINITE = 1e300  # |v| below this counts as finite in the compiled checks (NaN fails every comparison)


def sx_trace_h_grad(camera: StereoCamera, p, A):
    """``h(p) = tr Ξ(p)`` and ``∇h(p)`` in closed form (SX), cheaper than automatic differentiation.

    With ``k = σ²/(f b)²`` the stereo covariance is ``Σ(p) = k z² (2 p pᵀ + D)``, ``D = diag(b²/2, b², 0)``
    (``J Q Jᵀ`` of :func:`sigma_and_derivatives` multiplied out). With ``N = A + Σ``, ``M = N⁻¹`` and
    ``B = M A``: ``h = tr A - tr(A B)`` (Lemma 2.1 as ``A - A N⁻¹ A``) and, since ``dΞ = A M dΣ M A``,
    ``∂h/∂p_j = tr(G ∂Σ/∂p_j)`` with ``G = B Bᵀ`` (Proposition 3.1 in this form), i.e.
    ``∇h = 4 k z² G p + 2 k z (2 pᵀ G p + tr(G D)) e₃``. M is the adjugate of the symmetric N over its
    determinant; A enters through its symmetric part. Agrees with the AD graph to rounding (tests).
    """
    b, f, sig = camera.baseline, camera.focal, camera.pixel_sigma
    k = sig * sig / (f * b) ** 2
    x, y, z = p[0], p[1], p[2]
    kz2 = k * z * z
    t = 2 * kz2
    a00, a11, a22 = A[0, 0], A[1, 1], A[2, 2]
    a01, a02, a12 = (A[0, 1] + A[1, 0]) / 2, (A[0, 2] + A[2, 0]) / 2, (A[1, 2] + A[2, 1]) / 2
    n00, n01, n02 = a00 + kz2 * (2 * x * x + b * b / 2), a01 + t * x * y, a02 + t * x * z
    n11, n12, n22 = a11 + kz2 * (2 * y * y + b * b), a12 + t * y * z, a22 + t * z * z
    c00, c01, c02 = n11 * n22 - n12 * n12, n02 * n12 - n01 * n22, n01 * n12 - n02 * n11
    c11, c12, c22 = n00 * n22 - n02 * n02, n01 * n02 - n00 * n12, n00 * n11 - n01 * n01
    det = n00 * c00 + n01 * c01 + n02 * c02
    C = ((c00, c01, c02), (c01, c11, c12), (c02, c12, c22))
    Am = ((a00, a01, a02), (a01, a11, a12), (a02, a12, a22))
    Bp = [[C[i][0] * Am[0][j] + C[i][1] * Am[1][j] + C[i][2] * Am[2][j] for j in range(3)] for i in range(3)]  # det·B
    v = [Bp[0][j] * x + Bp[1][j] * y + Bp[2][j] * z for j in range(3)]  # det·Bᵀp
    Gp = [Bp[i][0] * v[0] + Bp[i][1] * v[1] + Bp[i][2] * v[2] for i in range(3)]  # det²·G p
    vv = v[0] * v[0] + v[1] * v[1] + v[2] * v[2]  # det²·pᵀGp
    r0 = Bp[0][0] * Bp[0][0] + Bp[0][1] * Bp[0][1] + Bp[0][2] * Bp[0][2]  # det²·G₀₀
    r1 = Bp[1][0] * Bp[1][0] + Bp[1][1] * Bp[1][1] + Bp[1][2] * Bp[1][2]  # det²·G₁₁
    idet = 1 / det
    s = idet * idet
    c = 4 * kz2 * s
    g = ca.vertcat(c * Gp[0], c * Gp[1], c * Gp[2] + 2 * k * z * s * (2 * vv + b * b / 2 * r0 + b * b * r1))
    trAB = sum(Am[i][j] * Bp[j][i] for i in range(3) for j in range(3))
    h = a00 + a11 + a22 - trAB * idet
    return h, g


def _sx_input_ok(p, A, R):
    """1 when p, the world prior A and R pass the checks of :func:`relative_prior` and
    :func:`_start_point` with room to spare (finite, z > 0, A symmetric with positive leading minors,
    R orthonormal with det > 0), else 0 (then the Python checks decide and name the problem)."""
    conds = [ca.fabs(v) < _FINITE for v in ca.vertsplit(ca.vertcat(p, ca.vec(A), ca.vec(R)))]
    conds.append(p[2] > 0)
    rtol = _CHECK_SAFETY * 1e-6  # as_spd's rtol and as_rotation's tol, tightened
    scale = ca.mmax(ca.fabs(ca.vec(A)))
    asym = ca.fmax(ca.fmax(ca.fabs(A[0, 1] - A[1, 0]), ca.fabs(A[0, 2] - A[2, 0])), ca.fabs(A[1, 2] - A[2, 1]))
    conds += [scale > 0, asym <= rtol * scale]
    a, b, c, d, e, f = A[0, 0], A[0, 1], A[0, 2], A[1, 1], A[1, 2], A[2, 2]
    m2 = a * d - b * b
    det = a * (d * f - e * e) - b * (b * f - e * c) + c * (b * e - d * c)
    tiny = 1e-12
    conds += [a > tiny * scale, m2 > tiny * scale * scale, det > tiny * scale * scale * scale]
    c0, c1, c2 = R[:, 0], R[:, 1], R[:, 2]
    for u, w, one in ((c0, c0, 1), (c1, c1, 1), (c2, c2, 1), (c0, c1, 0), (c0, c2, 0), (c1, c2, 0)):
        conds.append(ca.fabs(ca.dot(u, w) - one) <= rtol)
    conds.append(ca.dot(ca.cross(c0, c1), c2) > 0.5)
    ok = conds[0]
    for cnd in conds[1:]:
        ok = ca.logic_and(ok, cnd)
    return ok


def _flow_pieces(camera: StereoCamera, criterion: str, belief: str = "stereo"):
    """``rhs(p, A, eps) -> (-∇h/(‖∇h‖+eps), ‖∇h‖/(‖∇h‖+eps))``, ``hfun(p, A) -> h`` and
    ``hg(p, A) -> (h, ‖∇h‖)`` of the arclength flow (11); the trace criterion of the true model
    (``belief = "stereo"``) in the closed form of :func:`sx_trace_h_grad`, the other criteria and
    beliefs by automatic differentiation (:func:`camera_graphs`)."""
    p = ca.SX.sym("p", 3)
    A = ca.SX.sym("A", 3, 3)
    eps = ca.SX.sym("eps")
    if criterion == "trace" and belief == "stereo":
        hexpr, g = sx_trace_h_grad(camera, p, A)
    else:
        hexpr, g = camera_graphs(camera, belief).h_grad[criterion](p, A)
    gn = ca.norm_2(g)
    inv = 1 / (gn + eps)  # one division instead of four
    rhs = ca.Function("rhs", [p, A, eps], [ca.vertcat(-g * inv, gn * inv)])
    hfun = ca.Function("h", [p, A], [hexpr])
    hg = ca.Function("hg", [p, A], [hexpr, gn])
    return rhs, hfun, hg


def rk4_step(rhs, y, h):
    """One classical Runge-Kutta step of ``y' = rhs(y)`` with step h: plain arithmetic, so the same
    code serves numpy arrays and CasADi expressions (the package's one RK4)."""
    k1 = rhs(y)
    k2 = rhs(y + h / 2 * k1)
    k3 = rhs(y + h / 2 * k2)
    k4 = rhs(y + h * k3)
    return y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def _rk4(rhs, p, A, eps, ds, steps: int):
    """``steps`` RK4 steps of size ds of the augmented flow ``y = (p, length)`` (unrolled in SX; the
    field depends on p only)."""
    y = ca.vertcat(p, 0)
    for _ in range(steps):  # graph construction only
        y = rk4_step(lambda v: rhs(v[:3], A, eps), y, ds)
    return y


def planner_pair(camera: StereoCamera, criterion: str, steps: int = PAIR_STEPS, belief: str = "stereo") -> ca.Function:
    """The hot path's first call: ``F(p0, A_world, R, L, rtol) -> (h0, ‖∇h(p0)‖, p_N, p_2N, len_2N,
    h(p_2N), err, A_rel, ok)``: the camera-frame prior ``A_rel = Rᵀ A_world R``, the flow integrated with
    N and with 2N RK4 steps of ``L/N``, ``L/2N`` (speed regularization ``eps = rtol |h0|``), the
    Richardson estimate ``err = ‖p_2N - p_N‖/15`` of the 2N endpoint's error, and ``ok`` =
    :func:`_sx_input_ok`. The same flow as :meth:`CameraGraphs.nbv_pair` (tests compare them). ``belief``:
    the Σ(p) of :func:`_flow_pieces` (its name is part of the Function's, except for ``"stereo"``)."""
    rhs, hfun, hg = _flow_pieces(camera, criterion, belief)
    p = ca.SX.sym("p0", 3)
    Aw = ca.SX.sym("A", 3, 3)
    R = ca.SX.sym("R", 3, 3)
    L = ca.SX.sym("L")
    rtol = ca.SX.sym("rtol")
    A = ca.mtimes([R.T, Aw, R])
    h0, gn0 = hg(p, A)
    eps = rtol * ca.fabs(h0)
    ya = _rk4(rhs, p, A, eps, L / steps, steps)
    yb = _rk4(rhs, p, A, eps, L / (2 * steps), 2 * steps)
    pa, pb = ya[:3], yb[:3]
    err = ca.norm_2(pb - pa) / 15.0
    outs = [h0, gn0, pa, pb, yb[3], hfun(pb, A), err, ca.vec(A), _sx_input_ok(p, Aw, R)]
    names = ["h0", "gn0", "p_N", "p_2N", "len_2N", "h_2N", "err", "A_rel", "ok"]
    outs = ca.cse(outs)  # merge repeated subexpressions (bitwise the same values, ~8% fewer operations)
    return ca.Function(f"nbv_plan_{criterion}{belief_tag(belief)}_{steps}", [p, Aw, R, L, rtol], outs,
                       ["p0", "A", "R", "L", "rtol"], names)


def planner_chunk(camera: StereoCamera, criterion: str, steps: int = CHUNK_STEPS,
                  belief: str = "stereo") -> ca.Function:
    """``chunk(y (4), A_rel, ds, eps) -> (y_next, h(y_next[:3]))``: ``steps`` RK4 steps of size ds of
    the augmented flow ``y = (p, length)``, and the criterion at the new point (Σ(p) of ``belief``)."""
    rhs, hfun, _ = _flow_pieces(camera, criterion, belief)
    y0 = ca.SX.sym("y", 4)
    A = ca.SX.sym("A", 3, 3)
    ds = ca.SX.sym("ds")
    eps = ca.SX.sym("eps")
    y = _rk4(rhs, y0[:3], A, eps, ds, steps)
    y1 = ca.vertcat(y[:3], y0[3] + y[3])
    return ca.Function(f"nbv_step_{criterion}{belief_tag(belief)}_{steps}", [y0, A, ds, eps],
                       ca.cse([y1, hfun(y1[:3], A)]), ["y", "A", "ds", "eps"], ["y_next", "h"])


def _repeat(F: ca.Function, times: int) -> ca.Function:
    """An MX Function of ``times`` consecutive calls of a chunk ``F(y, A, ds, eps) -> (y_next, h)``:
    one call from Python for ``times`` chunks (small C code: the calls are not inlined)."""
    y = ca.MX.sym("y", 4)
    A = ca.MX.sym("A", 3, 3)
    ds = ca.MX.sym("ds")
    eps = ca.MX.sym("eps")
    yk, hk = y, None
    for _ in range(times):
        yk, hk = F(yk, A, ds, eps)
    return ca.Function(f"{F.name()}_x{times}", [y, A, ds, eps], [yk, hk], ["y", "A", "ds", "eps"], ["y_next", "h"])


class NBVPlanner:
    """The relative next best view of one camera, criterion and belief, on the hot path: the step-doubling
    pair, the rotation of the prior into the camera frame and the input checks are one natively
    compiled Function (:func:`planner_pair`) called through a zero-copy buffer; refinement, rarely
    needed, repeats a compiled chunk of RK4 steps (:func:`planner_chunk`). :meth:`solve` takes the
    camera-frame prior and does not validate (p0 (3,) with z > 0, A (3, 3) SPD, L >= 0);
    :func:`next_best_view` goes through :meth:`solve_world`, which validates in the compiled call
    and falls back to the Python checks (and their error messages) when that check fails."""

    def __init__(self, camera: StereoCamera, criterion: str = "trace", belief: str = "stereo"):
        _check_criterion(criterion)
        _check_belief(belief)
        self.camera = camera
        self.criterion = criterion
        self.belief = belief
        self.graphs = camera_graphs(camera, belief)
        b = self._pair = Buffered(compiled(planner_pair(camera, criterion, PAIR_STEPS, belief)))
        self._p0 = b.args[0]
        self._A = b.args[1].reshape(3, 3, order="F")  # views of the input buffers
        self._R = b.args[2].reshape(3, 3, order="F")
        self._L = b.args[3]
        b.args[4][0] = GRAD_RTOL
        self._trig = b.trigger
        self._eye = np.eye(3)
        self._chunk = None

    def _build_chunks(self):
        """The compiled refinement chunks (CHUNK_STEPS and LONG_CHUNK x CHUNK_STEPS RK4 steps). Both read
        one shared set of input arrays; their prior is the pair's ``A_rel`` output itself (zero-copy)."""
        F = planner_chunk(self.camera, self.criterion, CHUNK_STEPS, self.belief)
        short, long_ = Buffered(compiled(F)), Buffered(compiled(_repeat(F, LONG_CHUNK)))
        self._y0 = short.args[0]
        self._ds_eps = np.zeros(2)
        for b in (short, long_):
            b.bind_arg(0, self._y0)
            b.bind_arg(1, self._pair.res[7])
            b.bind_arg(2, self._ds_eps[:1])
            b.bind_arg(3, self._ds_eps[1:])
        self._chunk, self._long = short, long_

    def _integrate(self, p0, L, eps, steps):
        """``steps`` RK4 steps (a multiple of :data:`CHUNK_STEPS`) from p0 with the prior of the last
        pair call, by calls of the compiled chunks; returns ``(p_end (3,), length, h(p_end))``."""
        if self._chunk is None:
            self._build_chunks()
        y0, de = self._y0, self._ds_eps
        y0[:3] = p0
        y0[3] = 0.0
        de[0] = L / steps
        de[1] = eps
        n_long, rest = divmod(steps, CHUNK_STEPS * LONG_CHUNK)
        y = None
        for b, calls in ((self._long, n_long), (self._chunk, rest // CHUNK_STEPS)):
            for _ in range(calls):
                if y is not None:
                    y0[:] = y
                b.trigger()
                y, hv = b.res
        return y[:3].copy(), y[3].item(), hv[0].item()

    def solve(self, p0: np.ndarray, A: np.ndarray, L: float, tol: float = DEFAULT_TOL, max_steps: int = MAX_STEPS) -> NBVResult:
        """The next best view from p0 with the camera-frame prior A (not validated)."""
        self._p0[:] = p0
        self._A[...] = A
        self._R[...] = self._eye
        return self._run(float(L), tol, max_steps, False)

    def solve_world(self, p0, A, R, L: float, tol: float = DEFAULT_TOL, max_steps: int = MAX_STEPS) -> NBVResult | None:
        """The next best view with the world prior A seen through R (None: identity), the inputs
        checked in the compiled call; None when that check fails (the caller runs the Python checks)."""
        self._p0[:] = p0
        self._A[...] = A
        self._R[...] = self._eye if R is None else R
        return self._run(float(L), tol, max_steps, True)

    def _run(self, L: float, tol: float, max_steps: int, checked: bool) -> NBVResult | None:
        self._L[0] = L
        self._trig()
        h0, gn, _, pb, lb, hb, er, _, ok = self._pair.res
        if checked and not ok[0]:
            return None
        h0, gnorm = h0.item(), gn.item()
        p0 = self._p0.copy()
        if not (math.isfinite(h0) and math.isfinite(gnorm)):
            raise SolverError(f"uncertainty potential is not finite at {p0.tolist()}")
        if gnorm <= GRAD_RTOL * abs(h0) or L == 0:
            return _result(p0, p0.copy(), h0, h0, 0.0, 0, gnorm, 0.0, self.criterion, self.belief)
        steps = 2 * PAIR_STEPS
        # Richardson estimate of the error of the 2N-step endpoint (RK4: error ∝ N⁻⁴), from the pair
        err = er.item()
        p_end, length, h_end = pb.copy(), lb.item(), hb.item()
        while err > tol and steps < max_steps:
            # jump to the step count the error model asks for (a power of two, at least 2x)
            want = steps * (err / tol) ** 0.25 * 1.2
            new = min(max_steps, max(2 * steps, 1 << math.ceil(math.log2(want))))
            p_new, length, h_end = self._integrate(p0, L, GRAD_RTOL * abs(h0), new)
            err = math.dist(p_new.tolist(), p_end.tolist()) / ((new / steps) ** 4 - 1.0)
            p_end, steps = p_new, new
        length = min(length, L)
        x, y, z = p_end.tolist()
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z) and z > 0 and h_end <= h0):
            raise SolverError(
                f"next best view integration failed from {p0.tolist()} (end {p_end.tolist()}, h {h0:.3e} -> {h_end:.3e})"
            )
        return _result(p_end, p0, h0, h_end, length, steps, gnorm, err, self.criterion, self.belief)


_NBV_FIELDS = tuple(NBVResult.__dataclass_fields__)


def _result(*values) -> NBVResult:
    """An :class:`NBVResult` without the frozen dataclass's per-field ``__setattr__`` (~2 µs less)."""
    r = object.__new__(NBVResult)
    r.__dict__.update(zip(_NBV_FIELDS, values, strict=True))
    return r


_PLANNERS: dict[tuple, NBVPlanner] = {}
_LAST_PLANNER: list = [None]  # (camera, criterion, belief, planner) of the last request


def planner(camera: StereoCamera, criterion: str = "trace", belief: str = "stereo") -> NBVPlanner:
    """The cached :class:`NBVPlanner` of a camera, criterion and belief (built and compiled once per process)."""
    last = _LAST_PLANNER[0]
    if last is not None and last[0] is camera and last[1] == criterion and last[2] == belief:
        return last[3]
    key = (camera, criterion, belief)
    P = _PLANNERS.get(key)
    if P is None:
        P = _PLANNERS[key] = NBVPlanner(camera, criterion, belief)
    _LAST_PLANNER[0] = (camera, criterion, belief, P)
    return P
