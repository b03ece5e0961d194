"""The CasADi graphs of the measurement model, built here once and reused.

The SX builders (``sx_*``) are pure functions from SX expressions to SX expressions: projection,
triangulation (1), its Jacobian, the covariance (7)-(9), the fused covariance of Lemma 2.1 and its
criteria, relative coordinates (15), the field of view (14)/(17) (from the one definition in
:mod:`mnbv_opt.geometry`), ψ (13), Rodrigues' formula and the quantized observation.
:func:`camera_graphs` wraps them in compiled ``casadi.Function`` objects, cached per camera and per
belief of the planner about the measurement noise (:data:`BELIEFS`), that the relative next-best-view
code and the measurement model call. The realization stage builds its own graphs from these builders
(:mod:`mnbv_opt.realize.barrier`, :mod:`mnbv_opt.realize.nlp`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import casadi as ca
import numpy as np

from mnbv_opt.geometry import fov_affine, fov_phi, fov_signed
from mnbv_opt.model.camera import StereoCamera

CRITERIA = ("trace", "det", "max_eig")
#: what the planner's relative next best view believes the measurement covariance to be (docs/model.md,
#: "Beyond the paper"): the true stereo ``J Q Jᵀ``, its diagonal, or an isotropic range-dependent ``σ_z(z)² I``
BELIEFS = ("stereo", "independent", "isotropic")


# ---------------------------------------------------------------------------------------- builders
def sx_project(cam: StereoCamera, p):
    """Pixel coordinates (xL, xR, y) of a relative position p (3x1 SX)."""
    f, b = cam.focal, cam.baseline
    return ca.vertcat(f * (p[0] + b / 2) / p[2], f * (p[0] - b / 2) / p[2], f * p[1] / p[2])


def sx_triangulate(cam: StereoCamera, px):
    """Equation (1) on SX pixel coordinates."""
    b, f = cam.baseline, cam.focal
    d = px[0] - px[1]
    return ca.vertcat(b * (px[0] + px[1]) / (2 * d), b * px[2] / d, b * f / d)


def sx_jacobian(cam: StereoCamera, px):
    """The Jacobian of (1) at pixel coordinates px, in closed form (docs/model.md, (7))."""
    b, f = cam.baseline, cam.focal
    xl, xr, y = px[0], px[1], px[2]
    d = xl - xr
    d2 = d * d
    J = ca.SX.zeros(3, 3)
    J[0, 0] = -b * xr / d2
    J[0, 1] = b * xl / d2
    J[1, 0] = -b * y / d2
    J[1, 1] = b * y / d2
    J[1, 2] = b / d
    J[2, 0] = -b * f / d2
    J[2, 1] = b * f / d2
    return J


def sx_sigma_rel(cam: StereoCamera, p):
    """Relative-frame measurement covariance ``J Q Jᵀ`` with J taken at ``project(p)``."""
    J = sx_jacobian(cam, sx_project(cam, p))
    return cam.pixel_sigma**2 * ca.mtimes(J, J.T)


def sx_sigma_independent(cam: StereoCamera, p):
    """The belief ``"independent"``: the stereo covariance with its correlations dropped,
    ``diag(J Q Jᵀ)`` (the same J, camera frame).

    Multiplied out (``k = σ²/(f b)²``): ``k z² diag(2x² + b²/2, 2y² + b², 2z²)``; the dropped terms are
    ``2 k z² (x y, x z, y z)``, zero only on the optical axis.
    """
    return ca.diag(ca.diag(sx_sigma_rel(cam, p)))


def sx_sigma_isotropic(cam: StereoCamera, p):
    """The belief ``"isotropic"``: ``σ_z(z)² I₃`` with ``σ_z(z) = σ z²/(f b)``, the deviation of the stereo
    depth ``z = f b / d`` for a deviation σ of the disparity d (``|∂z/∂d| = z²/(f b)``); z the depth."""
    s = cam.pixel_sigma * p[2] * p[2] / (cam.focal * cam.baseline)
    return (s * s) * ca.SX.eye(3)


def sx_sigma_belief(cam: StereoCamera, p, belief: str = "stereo"):
    """The camera-frame measurement covariance the planner believes in, one of :data:`BELIEFS`:
    :func:`sx_sigma_rel` (``"stereo"``, the true model), :func:`sx_sigma_independent` or
    :func:`sx_sigma_isotropic`."""
    if belief == "stereo":
        return sx_sigma_rel(cam, p)
    if belief == "independent":
        return sx_sigma_independent(cam, p)
    if belief == "isotropic":
        return sx_sigma_isotropic(cam, p)
    raise ValueError(f"unknown belief {belief!r}; expected one of {', '.join(BELIEFS)}")


def belief_tag(belief: str) -> str:
    """The suffix of a Function name built with ``belief``: empty for ``"stereo"`` (the names, and the
    compile cache's libraries, of the true model stay what they were), ``"_<belief>"`` otherwise."""
    if belief not in BELIEFS:
        raise ValueError(f"unknown belief {belief!r}; expected one of {', '.join(BELIEFS)}")
    return "" if belief == "stereo" else f"_{belief}"


def sx_fused(A, S):
    """Lemma 2.1, ``(A⁻¹ + S⁻¹)⁻¹``, written as ``A - A (A + S)⁻¹ A`` (symmetric, one inverse)."""
    return A - ca.mtimes([A, ca.inv(A + S), A])


def sx_max_eig_sym3(X, safe: bool = False):
    """Largest eigenvalue of a symmetric 3x3 SX matrix (trigonometric closed form).

    Smooth where the largest eigenvalue is simple; its derivative is unbounded where it is repeated.
    ``safe``: also defined for a multiple of the identity (where the closed form divides by zero):
    the mean of the diagonal there.
    """
    q = ca.trace(X) / 3
    p1 = X[0, 1] ** 2 + X[0, 2] ** 2 + X[1, 2] ** 2
    p2 = (X[0, 0] - q) ** 2 + (X[1, 1] - q) ** 2 + (X[2, 2] - q) ** 2 + 2 * p1
    pp = ca.sqrt(p2 / 6)
    iso = p2 <= 0 if safe else None
    pp_d = ca.if_else(iso, 1.0, pp) if safe else pp
    B = (X - q * ca.SX.eye(3)) / pp_d
    r = ca.fmin(ca.fmax(ca.det(B) / 2, -1), 1)
    lam = q + 2 * pp * ca.cos(ca.acos(r) / 3)
    return ca.if_else(iso, q, lam) if safe else lam


def sx_criterion(X, criterion: str):
    """Scalar uncertainty measure of a covariance: ``trace`` (the paper's), ``det`` or ``max_eig``."""
    if criterion == "trace":
        return ca.trace(X)
    if criterion == "det":
        return ca.det(X)
    if criterion == "max_eig":
        return sx_max_eig_sym3(X)
    raise ValueError(f"unknown criterion {criterion!r}; expected one of {', '.join(CRITERIA)}")


def sx_relative(r, R, xw):
    """Relative coordinates (15) of a world point: ``Rᵀ (x̂ - r)``."""
    return ca.mtimes(R.T, xw - r)


def sx_fov_phi(cam: StereoCamera, p):
    """The three squared field-of-view functions φ of (17) at relative position p."""
    return ca.vertcat(*fov_phi(cam, p[0], p[1], p[2]))


def sx_fov_linear(cam: StereoCamera, p):
    """The signed set (14) as five smooth inequalities ``g >= 0`` in metres:
    ``(wz-bf)/(2f) ∓ x``, ``wz/(2f) ∓ y``, ``z - bf/w``. Their minimum is the signed margin."""
    return ca.vertcat(*fov_affine(cam, p[0], p[1], p[2]))


def sx_psi(r, R, p_o, x_o):
    """Equation (13): ``‖R p_o - x̂_o + r‖²``."""
    e = ca.mtimes(R, p_o) - x_o + r
    return ca.dot(e, e)


def sx_skew(w):
    return ca.vertcat(
        ca.horzcat(0, -w[2], w[1]),
        ca.horzcat(w[2], 0, -w[0]),
        ca.horzcat(-w[1], w[0], 0),
    )


def sx_exp_so3(w):
    """Rodrigues' formula ``Exp(w) = I + a K + c K²`` with K = skew(w).

    ``casadi.expm`` does not work on SX expressions (CasADi 3.6-3.8). ``if_else`` evaluates both branches, so the exact
    branch gets a safe θ² (never zero) and the Taylor branch covers small angles; derivatives stay
    finite at the identity.
    """
    th2 = ca.dot(w, w)
    small = th2 < 1e-8
    th2s = ca.if_else(small, 1.0, th2)
    ths = ca.sqrt(th2s)
    a = ca.if_else(small, 1 - th2 / 6 + th2**2 / 120, ca.sin(ths) / ths)
    c = ca.if_else(small, 0.5 - th2 / 24 + th2**2 / 720, (1 - ca.cos(ths)) / th2s)
    K = sx_skew(w)
    return ca.SX.eye(3) + a * K + c * ca.mtimes(K, K)


def sx_rint(v):
    """Round to the nearest integer, ties to even: ``numpy.rint`` as an SX expression.

    CasADi has no rounding operation and simplifies the usual ``(v + 1.5·2⁵²) - 1.5·2⁵²`` back to v,
    so: ``r = floor(v + ½)``, minus 1 where that overshot (``v + ½`` rounded up, e.g. at
    0.49999999999999994) or where v sits on a tie and r is odd. Exact for ``|v| < 2⁵²``."""
    r = ca.floor(v + 0.5)
    d = r - v  # exact (Sterbenz) for |v| >= 1, and for |v| < 1 r ∈ {-1, 0, 1}
    odd_tie = ca.logic_and(d == 0.5, ca.fmod(r, 2) != 0)
    return ca.if_else(ca.logic_or(d > 0.5, odd_tie), r - 1, r)


def sx_observe(cam: StereoCamera, r, R, x):
    """One stereo observation (the measurement model of the simulation) of world point x from pose
    (r, R): ``(y (3), vec Σ (9), observed, slack)``.

    The same closed forms as :meth:`StereoCamera.project`, ``quantize``, ``triangulate`` and
    ``jacobian`` (the tests compare them): relative position ``q = Rᵀ (x - r)``; its smallest signed
    slack of (14); pixels ``rint(f (x ± b/2)/z)``, ``rint(f y/z)``; triangulation (1) at the rounded
    pixels, ``Σ = σ² R J Jᵀ Rᵀ`` (9) with ``J = (b/d²) [[-x_r, x_l, 0], [-y, y, d], [-f, f, 0]]``,
    ``d = x_l - x_r``. ``observed`` is 0 outside the signed field of view (or for a rounded
    disparity <= 0); then y and Σ are the placeholders 0 and I (no NaN for any input)."""
    f, b = cam.focal, cam.baseline
    q = ca.mtimes(R.T, x - r)
    qx, qy, qz = q[0], q[1], q[2]
    sx, sy, sz = fov_signed(cam, qx, qy, qz, ca.fabs)
    slack = ca.fmin(ca.fmin(sx, sy), sz)
    vis = ca.logic_and(ca.logic_and(sx >= 0, sy >= 0), sz > 0)
    inv = f / ca.if_else(vis, qz, 1.0)
    xl = sx_rint((qx + b / 2) * inv)
    xr = sx_rint((qx - b / 2) * inv)
    yp = sx_rint(qy * inv)
    d = xl - xr
    vis = ca.logic_and(vis, d > 0)
    d = ca.if_else(vis, d, 1.0)
    bd = b / d
    p_hat = ca.vertcat((xl + xr) / 2 * bd, yp * bd, f * bd)
    sxy = xl + xr
    M = ca.vertcat(
        ca.horzcat(xl * xl + xr * xr, yp * sxy, f * sxy),
        ca.horzcat(yp * sxy, 2 * yp * yp + d * d, 2 * f * yp),
        ca.horzcat(f * sxy, 2 * f * yp, 2 * f * f),
    )
    c2 = cam.pixel_sigma**2 * (bd / d) ** 2
    S = ca.mtimes(ca.mtimes(R, M), R.T) * c2
    y = ca.mtimes(R, p_hat) + r
    return (
        ca.if_else(vis, y, ca.DM.zeros(3)),
        ca.if_else(vis, ca.vec(S), ca.vec(ca.DM.eye(3))),
        vis,
        slack,
    )


def _mapped_over_targets(name: str, kernel: ca.Function, n: int, shared: int) -> ca.Function:
    """``kernel`` (first ``shared`` inputs common to all targets, the others one column per target)
    mapped serially over n targets as one Function: the generated C code is a loop whatever n is."""
    n = int(n)
    mapped = kernel.map(n, "serial")
    ins = [ca.MX.sym(kernel.name_in(i), kernel.sparsity_in(i).size1(), kernel.sparsity_in(i).size2() * (1 if i < shared else n))
           for i in range(kernel.n_in())]
    args = [ca.repmat(a, 1, n) if i < shared else a for i, a in enumerate(ins)]
    return ca.Function(name, ins, mapped(*args), kernel.name_in(), kernel.name_out())


@lru_cache(maxsize=64)
def observe_graph(cam: StereoCamera, n: int) -> ca.Function:
    """``observe_n(r, R, X (3 x n)) -> (Y (3 x n), S (9 x n), observed (1 x n), slack (1 x n))``:
    :func:`sx_observe` of every column of X; column i of S is Σᵢ column-major."""
    r, R, x = ca.SX.sym("r", 3), ca.SX.sym("R", 3, 3), ca.SX.sym("X", 3)
    kernel = ca.Function("observe_kernel", [r, R, x], list(sx_observe(cam, r, R, x)),
                         ["r", "R", "X"], ["Y", "S", "observed", "slack"])
    return _mapped_over_targets(f"observe_{int(n)}", kernel, n, 2)


@lru_cache(maxsize=64)
def guard_graph(cam: StereoCamera, n: int) -> ca.Function:
    """``guard_n(r, R, X (3 x n), C (9 x n)) -> (slack (1 x n), lam (1 x n))``: for predicted
    targets X with position covariances C (column-major per target), the smallest signed slack of
    (14) of each from pose (r, R) and the largest eigenvalue of each C (the realization's safety
    margin needs both)."""
    r, R, x, Cv = ca.SX.sym("r", 3), ca.SX.sym("R", 3, 3), ca.SX.sym("X", 3), ca.SX.sym("C", 9)
    q = ca.mtimes(R.T, x - r)
    sx, sy, sz = fov_signed(cam, q[0], q[1], q[2], ca.fabs)
    slack = ca.fmin(ca.fmin(sx, sy), sz)
    lam = sx_max_eig_sym3(ca.reshape(Cv, 3, 3), safe=True)
    kernel = ca.Function("guard_kernel", [r, R, x, Cv], [slack, lam], ["r", "R", "X", "C"], ["slack", "lam"])
    return _mapped_over_targets(f"guard_{int(n)}", kernel, n, 2)


# ------------------------------------------------------------------------------- camera Functions
@dataclass
class CameraGraphs:
    """Compiled Functions of one camera and belief (built by :func:`camera_graphs`, cached per camera
    and belief).

    ``covariance(p, R) -> Σ`` (world frame, (9)); for each criterion ``h[c](p, A) -> h`` and
    ``h_grad[c](p, A) -> (h, ∇h)`` (automatic differentiation) where A is the prior covariance in
    the camera frame; ``nbv_rk4(c, N)`` is the arclength-parametrized gradient flow (11) over N RK4
    steps in one call. All of them use the camera-frame covariance of ``belief``
    (:func:`sx_sigma_belief`; ``"stereo"``, the true ``J Q Jᵀ``, unless a planner's belief asks otherwise).
    """

    camera: StereoCamera
    covariance: ca.Function
    h: dict
    h_grad: dict
    belief: str = "stereo"
    _maps: dict = field(default_factory=dict)
    _rk4: dict = field(default_factory=dict)

    def covariance_batch(self, pts: np.ndarray, R: np.ndarray) -> np.ndarray:
        """Σ for n relative positions (n, 3) and one rotation: (n, 3, 3)."""
        n = pts.shape[0]
        if n == 1:
            return np.array(self.covariance(pts[0], R))[None]
        fm = self._maps.get(n)
        if fm is None:
            fm = self._maps[n] = self.covariance.map(n)
        out = np.array(fm(pts.T, R))  # 3 x 3n, blocks side by side
        return out.reshape(3, n, 3).transpose(1, 0, 2)

    def _flow_expr(self, criterion: str):
        """Symbols ``(p, A, L, eps)`` and a builder ``integrate(steps) -> (p_end, length, h_end)``
        for the arclength flow ``dp/dτ = -∇h / (‖∇h‖ + eps)``, ``τ ∈ [0, L]``, by RK4."""
        p = ca.SX.sym("p", 3)
        A = ca.SX.sym("A", 3, 3)
        L = ca.SX.sym("L")
        eps = ca.SX.sym("eps")
        hexpr = sx_criterion(sx_fused(A, sx_sigma_belief(self.camera, p, self.belief)), criterion)
        g = ca.gradient(hexpr, p)
        gn = ca.norm_2(g)
        rhs = ca.Function("rhs", [p, A, eps], [ca.vertcat(-g / (gn + eps), gn / (gn + eps))])
        hfun = ca.Function("h", [p, A], [hexpr])

        def integrate(steps):
            ds = L / steps
            y = ca.vertcat(p, 0)
            for _ in range(steps):  # unrolled once, at graph construction
                k1 = rhs(y[:3], A, eps)
                k2 = rhs(y[:3] + ds / 2 * k1[:3], A, eps)
                k3 = rhs(y[:3] + ds / 2 * k2[:3], A, eps)
                k4 = rhs(y[:3] + ds * k3[:3], A, eps)
                y = y + ds / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            return y[:3], y[3], hfun(y[:3], A)

        return (p, A, L, eps), (hexpr, gn), integrate

    def nbv_rk4(self, criterion: str, steps: int) -> ca.Function:
        """``F(p0, A, L, eps) -> (p_end, path_length, h_end)``: ``steps`` RK4 steps of
        ``dp/dτ = -∇h / (‖∇h‖ + eps)`` over ``τ ∈ [0, L]``, with the path length integrated alongside.

        With ``eps`` far below ‖∇h‖ this is the gradient flow (11) parametrized by arclength; where
        the gradient vanishes the speed drops to zero and the path stops. The steps are unrolled in
        one SX graph: meant for a few steps (the reference path of the tests); the planner's
        refinement repeats the compiled :meth:`nbv_rk4_chunk` instead.
        """
        key = ("rk4", self.belief, criterion, steps)
        F = self._rk4.get(key)
        if F is None:
            args, _, integrate = self._flow_expr(criterion)
            F = ca.Function(f"nbv_rk4_{criterion}{belief_tag(self.belief)}_{steps}", list(args), list(integrate(steps)))
            self._rk4[key] = F
        return F

    def nbv_rk4_chunk(self, criterion: str, steps: int) -> ca.Function:
        """``steps`` RK4 steps of the arclength flow on the augmented state ``y = (p, length)``:
        ``chunk(y (4), A, ds, eps) -> y_next``, the step ``ds`` given (small: compile it once and
        call it repeatedly for long integrations)."""
        key = ("chunk", self.belief, criterion, steps)
        F = self._rk4.get(key)
        if F is None:
            (p, A, L, eps), _, integrate = self._flow_expr(criterion)
            ell = ca.SX.sym("ell")
            p1, l1, _ = integrate(steps)
            ds = ca.SX.sym("ds")
            outs = ca.substitute([ca.vertcat(p1, ell + l1)], [L], [ds * steps])
            F = ca.Function(f"nbv_rk4_chunk_{criterion}{belief_tag(self.belief)}_{steps}",
                            [ca.vertcat(p, ell), A, ds, eps], outs)
            self._rk4[key] = F
        return F

    def nbv_pair(self, criterion: str, steps: int) -> ca.Function:
        """One call for the usual case: ``F(p0, A, L, rtol) -> (h0, ‖∇h(p0)‖, p_N, len_N, p_2N, len_2N, h_2N)``,
        the flow integrated with N and with 2N RK4 steps (the step-doubling pair), with the speed
        regularization ``eps = rtol · |h(p0)|``."""
        key = ("pair", self.belief, criterion, steps)
        F = self._rk4.get(key)
        if F is None:
            (p, A, L, eps), (h0, gn0), integrate = self._flow_expr(criterion)
            rtol = ca.SX.sym("rtol")
            pa, la, _ = integrate(steps)
            pb, lb, hb = integrate(2 * steps)
            outs = ca.substitute([h0, gn0, pa, la, pb, lb, hb], [eps], [rtol * ca.fabs(h0)])
            F = ca.Function(f"nbv_pair_{criterion}{belief_tag(self.belief)}_{steps}", [p, A, L, rtol], outs)
            self._rk4[key] = F
        return F


def camera_graphs(cam: StereoCamera, belief: str = "stereo") -> CameraGraphs:
    """The covariance and uncertainty-potential Functions of a camera under a belief of
    :data:`BELIEFS` (default the true model), built once per (camera, belief)."""
    belief_tag(belief)  # an unknown belief: ValueError
    return _camera_graphs(cam, belief)


@lru_cache(maxsize=64)
def _camera_graphs(cam: StereoCamera, belief: str) -> CameraGraphs:
    tag = belief_tag(belief)
    p = ca.SX.sym("p", 3)
    R = ca.SX.sym("R", 3, 3)
    A = ca.SX.sym("A", 3, 3)
    S_rel = sx_sigma_belief(cam, p, belief)
    cov = ca.Function(f"covariance{tag}", [p, R], [ca.mtimes([R, S_rel, R.T])], ["p", "R"], ["S"])
    Xi = sx_fused(A, S_rel)
    h, h_grad = {}, {}
    for c in CRITERIA:
        hc = sx_criterion(Xi, c)
        h[c] = ca.Function(f"h_{c}{tag}", [p, A], [hc], ["p", "A"], ["h"])
        h_grad[c] = ca.Function(f"h_grad_{c}{tag}", [p, A], [hc, ca.gradient(hc, p)], ["p", "A"], ["h", "g"])
    return CameraGraphs(camera=cam, covariance=cov, h=h, h_grad=h_grad, belief=belief)


# ---------------------------------------------------------------------- barrier objective (19)
def sx_relative_batch(r, R, X):
    """(15) for every column of X (3 x n): ``Rᵀ (X - r 1ᵀ)``, a 3 x n expression.

    Built with matrix operations, so constructing the graph costs a few Python calls whatever n is.
    """
    return ca.mtimes(R.T, X - ca.repmat(r, 1, X.shape[1]))


def sx_fov_phi_batch(cam: StereoCamera, P):
    """The φ of (17) for every column of P (3 x n relative positions): a 3 x n expression.

    Column i is :func:`sx_fov_phi` of ``P[:, i]``.
    """
    return ca.vertcat(*fov_phi(cam, P[0, :], P[1, :], P[2, :]))


def sx_fov_linear_batch(cam: StereoCamera, P):
    """The five signed slacks of (14) (as in :func:`sx_fov_linear`) for every column of P: 5 x n."""
    return ca.vertcat(*fov_affine(cam, P[0, :], P[1, :], P[2, :]))


def sx_vee(S):
    """The vector ``w`` of a skew matrix ``S = skew(w)`` (the inverse of :func:`sx_skew`)."""
    return ca.vertcat(S[2, 1], S[0, 2], S[1, 0])
