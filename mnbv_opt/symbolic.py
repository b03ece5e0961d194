"""All CasADi graphs of the model, built here once and reused.

The SX builders (``sx_*``) are pure functions from SX expressions to SX expressions; the numeric
code never loops over symbols. :func:`camera_graphs` wraps them in compiled ``casadi.Function``
objects, cached per camera, that the relative next-best-view code and the measurement model call.
The realization stage (barrier flow, NLP) builds its Functions from the same ``sx_*`` builders.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import casadi as ca
import numpy as np

from mnbv_opt.camera import StereoCamera

CRITERIA = ("trace", "det", "max_eig")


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
    """The Jacobian of (1) at pixel coordinates px, in the closed form of MODEL.md."""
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
    w, b, f = cam.width, cam.baseline, cam.focal
    return ca.vertcat(
        ((w * p[2] - b * f) / (2 * f)) ** 2 - p[0] ** 2,
        (w * p[2] / (2 * f)) ** 2 - p[1] ** 2,
        p[2] ** 2 - (b * f / w) ** 2,
    )


def sx_fov_linear(cam: StereoCamera, p):
    """The signed set (14) as five smooth inequalities ``g >= 0`` in metres:
    ``(wz-bf)/(2f) ∓ x``, ``wz/(2f) ∓ y``, ``z - bf/w``. Their minimum is the signed margin."""
    w, b, f = cam.width, cam.baseline, cam.focal
    hx = (w * p[2] - b * f) / (2 * f)
    hy = w * p[2] / (2 * f)
    return ca.vertcat(hx - p[0], hx + p[0], hy - p[1], hy + p[1], p[2] - b * f / w)


def sx_psi(r, R, p_o, x_o):
    """Equation (13): ``‖R p_o - x̂_o + r‖²``."""
    e = ca.mtimes(R, p_o) - x_o + r
    return ca.dot(e, e)


def sx_barrier(cam: StereoCamera, r, R, X, rho):
    """The barrier term of (19), ``(ρ/n) Σᵢ Σⱼ 1/φᵢⱼ``, for world points X (3 x n SX)."""
    n = X.shape[1]
    total = 0
    for i in range(n):  # graph construction only: runs once per n when a Function is built
        phi = sx_fov_phi(cam, sx_relative(r, R, X[:, i]))
        total += ca.sum1(1 / phi)
    return rho / n * total


def sx_skew(w):
    return ca.vertcat(
        ca.horzcat(0, -w[2], w[1]),
        ca.horzcat(w[2], 0, -w[0]),
        ca.horzcat(-w[1], w[0], 0),
    )


def sx_exp_so3(w):
    """Rodrigues' formula ``Exp(w) = I + a K + c K²`` with K = skew(w).

    ``casadi.expm`` is unusable on SX (MODEL.md). ``if_else`` evaluates both branches, so the exact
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


def exp_so3(w) -> np.ndarray:
    """Numeric Rodrigues' formula (numpy), the same guarded form as :func:`sx_exp_so3`."""
    w = np.asarray(w, dtype=float)
    th2 = float(w @ w)
    K = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    if th2 < 1e-8:
        a = 1 - th2 / 6 + th2**2 / 120
        c = 0.5 - th2 / 24 + th2**2 / 720
    else:
        th = np.sqrt(th2)
        a = np.sin(th) / th
        c = (1 - np.cos(th)) / th2
    return np.eye(3) + a * K + c * (K @ K)


def sx_rint(v):
    """Round to the nearest integer, ties to even: ``numpy.rint`` as an SX expression.

    CasADi has no rounding operation and simplifies the usual ``(v + 1.5·2⁵²) - 1.5·2⁵²`` back to v,
    so: ``r = floor(v + ½)``, minus 1 where that overshot (``v + ½`` rounded up, e.g. at
    0.49999999999999994) or where v sits on a tie and r is odd. Exact for |v| < 2⁵²."""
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
    f, b, w = cam.focal, cam.baseline, cam.width
    q = ca.mtimes(R.T, x - r)
    qx, qy, qz = q[0], q[1], q[2]
    sx = (w * qz - b * f) / (2 * f) - ca.fabs(qx)
    sy = w * qz / (2 * f) - ca.fabs(qy)
    sz = qz - b * f / w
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
    w, b, f = cam.width, cam.baseline, cam.focal
    slack = ca.fmin(ca.fmin((w * q[2] - b * f) / (2 * f) - ca.fabs(q[0]), w * q[2] / (2 * f) - ca.fabs(q[1])),
                    q[2] - b * f / w)
    lam = sx_max_eig_sym3(ca.reshape(Cv, 3, 3), safe=True)
    kernel = ca.Function("guard_kernel", [r, R, x, Cv], [slack, lam], ["r", "R", "X", "C"], ["slack", "lam"])
    return _mapped_over_targets(f"guard_{int(n)}", kernel, n, 2)


@lru_cache(maxsize=64)
def pose_report_graph(cam: StereoCamera, n: int) -> ca.Function:
    """``pose_report_n(r, R, X (3 x n), p_o, x_o, rho) -> (psi, psi_hat, slack (1 x n), ortho, det)``
    at a pose (r, R): ψ (13), the formula (19) of ψ̂ (meaningful only where every slack is > 0), each
    target's smallest signed slack of (14), ``max|RᵀR - I|`` and ``det R`` — what the NLP's
    independent check of Ipopt's answer needs, in one call (the same formulas as
    :func:`mnbv_opt.realization.evaluate` and :func:`mnbv_opt.realize_nlp.check_pose`)."""
    n = int(n)
    r, R, X = ca.SX.sym("r", 3), ca.SX.sym("R", 3, 3), ca.SX.sym("X", 3, n)
    p_o, x_o, rho = ca.SX.sym("p_o", 3), ca.SX.sym("x_o", 3), ca.SX.sym("rho")
    psi = sx_psi(r, R, p_o, x_o)
    Q = sx_relative_batch(r, R, X)
    slacks = sx_fov_linear_batch(cam, Q)
    per_target = ca.fmin(ca.fmin(ca.fmin(slacks[0, :], slacks[1, :]), ca.fmin(slacks[2, :], slacks[3, :])),
                         slacks[4, :])
    psi_hat = psi + sx_barrier_batch(cam, r, R, X, rho)
    ortho = ca.mmax(ca.fabs(ca.mtimes(R.T, R) - ca.SX.eye(3)))
    return ca.Function(f"pose_report_{n}", [r, R, X, p_o, x_o, rho], [psi, psi_hat, per_target, ortho, ca.det(R)],
                       ["r", "R", "X", "p_o", "x_o", "rho"], ["psi", "psi_hat", "slack", "ortho", "det"])


# ------------------------------------------------------------------------------- camera Functions
@dataclass
class CameraGraphs:
    """Compiled Functions of one camera (built by :func:`camera_graphs`, cached per camera).

    ``covariance(p, R) -> Σ`` (world frame, (9)); for each criterion ``h[c](p, A) -> h`` and
    ``h_grad[c](p, A) -> (h, ∇h)`` (automatic differentiation) where A is the prior covariance in
    the camera frame; ``nbv_rk4(c, N)`` is the arclength-parametrized gradient flow (11) over N RK4
    steps in one call.
    """

    camera: StereoCamera
    covariance: ca.Function
    h: dict
    h_grad: dict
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
        hexpr = sx_criterion(sx_fused(A, sx_sigma_rel(self.camera, p)), criterion)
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
        key = ("rk4", criterion, steps)
        F = self._rk4.get(key)
        if F is None:
            args, _, integrate = self._flow_expr(criterion)
            F = ca.Function(f"nbv_rk4_{criterion}_{steps}", list(args), list(integrate(steps)))
            self._rk4[key] = F
        return F

    def nbv_rk4_chunk(self, criterion: str, steps: int) -> ca.Function:
        """``steps`` RK4 steps of the arclength flow on the augmented state ``y = (p, length)``:
        ``chunk(y (4), A, ds, eps) -> y_next``, the step ``ds`` given (small: compile it once and
        call it repeatedly for long integrations)."""
        key = ("chunk", criterion, steps)
        F = self._rk4.get(key)
        if F is None:
            (p, A, L, eps), _, integrate = self._flow_expr(criterion)
            ell = ca.SX.sym("ell")
            p1, l1, _ = integrate(steps)
            ds = ca.SX.sym("ds")
            outs = ca.substitute([ca.vertcat(p1, ell + l1)], [L], [ds * steps])
            F = ca.Function(f"nbv_rk4_chunk_{criterion}_{steps}", [ca.vertcat(p, ell), A, ds, eps], outs)
            self._rk4[key] = F
        return F

    def nbv_pair(self, criterion: str, steps: int) -> ca.Function:
        """One call for the usual case: ``F(p0, A, L, rtol) -> (h0, ‖∇h(p0)‖, p_N, len_N, p_2N, len_2N, h_2N)``,
        the flow integrated with N and with 2N RK4 steps (the step-doubling pair), with the speed
        regularization ``eps = rtol · |h(p0)|``."""
        key = ("pair", criterion, steps)
        F = self._rk4.get(key)
        if F is None:
            (p, A, L, eps), (h0, gn0), integrate = self._flow_expr(criterion)
            rtol = ca.SX.sym("rtol")
            pa, la, _ = integrate(steps)
            pb, lb, hb = integrate(2 * steps)
            outs = ca.substitute([h0, gn0, pa, la, pb, lb, hb], [eps], [rtol * ca.fabs(h0)])
            F = ca.Function(f"nbv_pair_{criterion}_{steps}", [p, A, L, rtol], outs)
            self._rk4[key] = F
        return F


@lru_cache(maxsize=64)
def camera_graphs(cam: StereoCamera) -> CameraGraphs:
    """Build (once per camera) the covariance and uncertainty-potential Functions."""
    p = ca.SX.sym("p", 3)
    R = ca.SX.sym("R", 3, 3)
    A = ca.SX.sym("A", 3, 3)
    S_rel = sx_sigma_rel(cam, p)
    cov = ca.Function("covariance", [p, R], [ca.mtimes([R, S_rel, R.T])], ["p", "R"], ["S"])
    Xi = sx_fused(A, S_rel)
    h, h_grad = {}, {}
    for c in CRITERIA:
        hc = sx_criterion(Xi, c)
        h[c] = ca.Function(f"h_{c}", [p, A], [hc], ["p", "A"], ["h"])
        h_grad[c] = ca.Function(f"h_grad_{c}", [p, A], [hc, ca.gradient(hc, p)], ["p", "A"], ["h", "g"])
    return CameraGraphs(camera=cam, covariance=cov, h=h, h_grad=h_grad)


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
    w, b, f = cam.width, cam.baseline, cam.focal
    x, y, z = P[0, :], P[1, :], P[2, :]
    return ca.vertcat(
        ((w * z - b * f) / (2 * f)) ** 2 - x**2,
        (w * z / (2 * f)) ** 2 - y**2,
        z**2 - (b * f / w) ** 2,
    )


def sx_fov_linear_batch(cam: StereoCamera, P):
    """The five signed slacks of (14) (as in :func:`sx_fov_linear`) for every column of P: 5 x n."""
    w, b, f = cam.width, cam.baseline, cam.focal
    x, y, z = P[0, :], P[1, :], P[2, :]
    hx = (w * z - b * f) / (2 * f)
    hy = w * z / (2 * f)
    return ca.vertcat(hx - x, hx + x, hy - y, hy + y, z - b * f / w)


def sx_barrier_batch(cam: StereoCamera, r, R, X, rho):
    """The barrier term of (19), ``(ρ/n) Σᵢ Σⱼ 1/φᵢⱼ``: the same value as :func:`sx_barrier`,
    built with matrix operations instead of a Python loop over the targets."""
    n = X.shape[1]
    phi = sx_fov_phi_batch(cam, sx_relative_batch(r, R, X))
    return rho / n * ca.sum2(ca.sum1(1 / phi))


def sx_psi_hat(cam: StereoCamera, r, R, X, p_o, x_o, rho):
    """The barrier objective (19): ``ψ̂ = ψ + (ρ/n) Σᵢ Σⱼ 1/φᵢⱼ`` with ψ of (13)."""
    return sx_psi(r, R, p_o, x_o) + sx_barrier_batch(cam, r, R, X, rho)


def sx_vee(S):
    """The vector ``w`` of a skew matrix ``S = skew(w)`` (the inverse of :func:`sx_skew`)."""
    return ca.vertcat(S[2, 1], S[0, 2], S[1, 0])


def sx_rotation_gradient(R, G):
    """Riemannian gradient on SO(3) from the Euclidean gradient ``G = ∂f/∂R`` (3x3).

    Along ``R·Exp(εΩ)`` (Ω skew) the derivative is ``tr(Gᵀ R Ω) = tr((RᵀG)ᵀ Ω)``, so the skew part
    ``(RᵀG - GᵀR)/2`` is the gradient in the sense of (21)-(25): ``d/dε f(R Exp(εΩ)) = tr(∇_Rᵀ Ω)``.
    """
    M = ca.mtimes(R.T, G)
    return (M - M.T) / 2


def sx_barrier_terms(cam: StereoCamera, r, R, X, mask=None):
    """The per-target sums of the barrier (19) and of its gradient by the paper's (22)-(24).

    For target i with relative position ``q = Rᵀ (x̂_i - r) = (x, y, z)`` (15) and φ of (17):
    ``a = ∂/∂q Σⱼ 1/φⱼ = (2x/φ1², 2y/φ2², -(w hx/f)/φ1² - (w hy/f)/φ2² - 2z/φ3²)`` (chain rule (22),
    ``hx = (wz - bf)/(2f)``, ``hy = wz/(2f)``). With (23)-(24), ``∇_r q_k = -R e_k`` and
    ``∇_R q_k = ½[q e_kᵀ - e_k qᵀ]``, target i contributes ``-R a`` to ∇_r and ``½(q aᵀ - a qᵀ)
    = skew(½ a × q)`` to ∇_R.

    Returns ``(B, A, C, margin)``: ``B = Σᵢ Σⱼ 1/φᵢⱼ``, ``A = Σᵢ aᵢ``, ``C = Σᵢ aᵢ × qᵢ`` and the
    smallest of the 5n signed slacks of (14). X is 3 x n (SX or MX symbols' SX, built with matrix ops).
    ``mask`` (1 x n, entries 0 or 1; None: all 1): targets with 0 contribute nothing and do not
    enter the margin (so one graph per n serves any subset of the targets).
    """
    w, b, f = cam.width, cam.baseline, cam.focal
    Q = sx_relative_batch(r, R, X)
    x, y, z = Q[0, :], Q[1, :], Q[2, :]
    hx = (w * z - b * f) / (2 * f)
    hy = w * z / (2 * f)
    i1 = 1 / (hx * hx - x * x)
    i2 = 1 / (hy * hy - y * y)
    i3 = 1 / (z * z - (b * f / w) ** 2)
    s1, s2, s3 = i1 * i1, i2 * i2, i3 * i3
    ax, ay = 2 * x * s1, 2 * y * s2
    az = -(w / f) * (hx * s1 + hy * s2) - 2 * z * s3
    slacks = ca.vertcat(hx - x, hx + x, hy - y, hy + y, z - b * f / w)
    Bi = i1 + i2 + i3
    if mask is not None:  # if_else, not a product: a masked target's terms may be inf or NaN
        on = mask > 0
        Bi, ax, ay, az = (ca.if_else(on, v, 0) for v in (Bi, ax, ay, az))
        slacks = ca.if_else(ca.repmat(on, 5, 1), slacks, ca.inf)
    B = ca.sum2(Bi)
    A = ca.vertcat(ca.sum2(ax), ca.sum2(ay), ca.sum2(az))
    C = ca.vertcat(ca.sum2(ay * z - az * y), ca.sum2(az * x - ax * z), ca.sum2(ax * y - ay * x))
    margin = ca.mmin(slacks)
    return B, A, C, margin


def sx_psi_gradient(r, R, p_o, x_o):
    """(13) and its gradients (21): ``ψ``, ``∇_r ψ = 2 (R p_o - x̂_o + r)`` and the vector ``p_o × u``
    of ``∇_R ψ = u p_oᵀ - p_o uᵀ = skew(p_o × u)``, ``u = Rᵀ (r - x̂_o)``."""
    d = r - x_o
    e = ca.mtimes(R, p_o) + d
    u = ca.mtimes(R.T, d)
    return ca.dot(e, e), 2 * e, ca.cross(p_o, u)


def sx_psi_field_jacobian(r, R, p_o, x_o, K):
    """The 6x6 Jacobian of ψ's part ``G_ψ = (K ∇_r ψ, w_ψ)`` of the flow field (20) (``ż = -G``) with
    respect to ``(δr, θ)`` at the pose ``(r + δr, R Exp(θ))``, at 0. From (21),
    ``J = [[2K I, -2K R [p_o]×], [[p_o]× Rᵀ, [p_o]× [u]×]]`` with ``u = Rᵀ (r - x̂_o)`` (the tests
    check it against finite differences of (21)). ψ's part is what makes the flow stiff (its fast
    modes have rates ~2|p_o|² while the barrier's drift is slower by 10³); see
    :func:`sx_w_step`."""
    P = sx_skew(p_o)
    u = ca.mtimes(R.T, r - x_o)
    return ca.vertcat(
        ca.horzcat(2 * K * ca.SX.eye(3), -2 * K * ca.mtimes(R, P)),
        ca.horzcat(ca.mtimes(P, R.T), ca.mtimes(P, sx_skew(u))),
    )


def sx_w_step(r, R, p_o, x_o, K, h, G_r, G_t):
    """The linearly implicit (W-method) Euler step of the flow ``ż = -G`` with ψ's Jacobian:
    ``δ`` solving ``(I + h J_ψ) δ = -h G`` (J_ψ of :func:`sx_psi_field_jacobian`, G the whole field
    of ψ̂, ``G_r = K ∇_r ψ̂``, ``G_t = w``). Returns ``(δr, δθ)``; for small h, ``δ = -h G + O(h²)``
    (explicit Euler).

    J_ψ's translation block is ``2K I``, so with ``a = 1 + 2Kh`` the 6x6 system reduces to the 3x3
    Schur complement ``S = I + h [p]×[u]× + (2Kh²/a) [p]×²`` (p = p_o, ``u = Rᵀ (r - x̂_o)``). By
    ``[p]×[u]× = u pᵀ - (p·u) I`` and ``[p]×² = p pᵀ - |p|² I`` it is ``S = α I + v pᵀ`` with
    ``v = h u + (2Kh²/a) p``, ``α = 1 - h p·u - (2Kh²/a)|p|²``: a rank-one update of a multiple of
    the identity, solved by Sherman-Morrison, ``S⁻¹ x = (x - v (p·x)/(α + p·v)) / α``."""
    u = ca.mtimes(R.T, r - x_o)
    a = 1 + 2 * K * h
    c = 2 * K * h * h / a
    b_r, b_t = -h * G_r, -h * G_t
    v = h * u + c * p_o
    alpha = 1 - h * ca.dot(p_o, u) - c * ca.dot(p_o, p_o)
    rhs = b_t - (h / a) * ca.cross(p_o, ca.mtimes(R.T, b_r))
    d_t = (rhs - v * (ca.dot(p_o, rhs) / (alpha + ca.dot(p_o, v)))) / alpha
    d_r = (b_r + 2 * K * h * ca.mtimes(R, ca.cross(p_o, d_t))) / a
    return d_r, d_t


@lru_cache(maxsize=64)
def barrier_kernel(cam: StereoCamera) -> ca.Function:
    """Per-target Function ``(r, R, x, mask) -> (B, A (3), C (3), m)``: :func:`sx_barrier_terms` of
    one target. ``kernel.map(n, ...)`` with the sums reduced gives them for n targets with a graph
    whose size does not grow with n (used by :func:`barrier_graphs` for large n)."""
    r = ca.SX.sym("r", 3)
    R = ca.SX.sym("R", 3, 3)
    x = ca.SX.sym("x", 3)
    mask = ca.SX.sym("mask")
    return ca.Function(
        "barrier_kernel", [r, R, x, mask], list(sx_barrier_terms(cam, r, R, x, mask)), ["r", "R", "x", "mask"],
        ["B", "A", "C", "m"],
    )


#: above this many targets :func:`barrier_graphs` builds ``core`` by mapping :func:`barrier_kernel`
#: (an MX graph of constant size) instead of inlining every target in one SX graph.
BARRIER_INLINE_MAX_N = 24


def _core_outputs(r, R, p_o, x_o, rho, n, B, A, C, margin):
    """``(psi_hat, psi, margin, g_r, w)`` of (19), (21)-(25) from the sums of :func:`sx_barrier_terms`:
    ``∇_r ψ̂ = 2e - (ρ/n) R A``, ``∇_R ψ̂ = skew(w)``, ``w = p_o × u + (ρ/2n) C``."""
    psi, g_psi, w_psi = sx_psi_gradient(r, R, p_o, x_o)
    c = rho / n
    return psi + c * B, psi, margin, g_psi - c * ca.mtimes(R, A), w_psi + (c / 2) * C


@dataclass
class BarrierGraphs:
    """Compiled Functions of the barrier objective (19) for one camera and n targets
    (built by :func:`barrier_graphs`, cached per ``(camera, n)``).

    Inputs everywhere are ``(r (3), R (3x3), X (3 x n world targets), p_o (3), x_o (3), rho)``.

    ``value -> (psi, psi_hat, margin)``: (13), (19) and the smallest of the 5n signed slacks of (14)
    (metres; ψ̂ is only meaningful where margin > 0: the squared φ are positive behind the camera too).
    ``gradient -> (psi_hat, g_r (3), g_R (3x3 skew))``: the gradients of (19) by automatic
    differentiation of the SX graph of (19), g_R the skew part of ``Rᵀ ∂ψ̂/∂R``, i.e. in the sense
    ``d/dε ψ̂(r, R Exp(εΩ)) = tr(g_Rᵀ Ω)`` of (21)-(25).
    ``core``, with a 7th input ``mask`` (1 x n: 1 for the targets that count, 0 for those to ignore,
    :func:`sx_barrier_terms`), ``-> (psi_hat, psi, margin, g_r, w)`` with ``g_R = skew(w)``: everything one step of the
    barrier flow needs at a pose, with the gradients in the paper's closed forms (21)-(25)
    (:func:`sx_barrier_terms`; cheaper than the AD graph). For ``n <= BARRIER_INLINE_MAX_N`` it is
    one SX graph; above, an MX graph that maps :func:`barrier_kernel` over the targets (constant
    size, builds in milliseconds for n = 500). ``core`` can also be called with MX inputs.
    """

    camera: StereoCamera
    n: int
    value: ca.Function
    gradient: ca.Function
    core: ca.Function


@lru_cache(maxsize=64)
def barrier_graphs(cam: StereoCamera, n: int) -> BarrierGraphs:
    """Build (once per camera and target count) the Functions of the barrier objective (19)."""
    n = int(n)
    if n < 1:
        raise ValueError(f"need at least one target, got n = {n}")
    r = ca.SX.sym("r", 3)
    R = ca.SX.sym("R", 3, 3)
    X = ca.SX.sym("X", 3, n)
    p_o = ca.SX.sym("p_o", 3)
    x_o = ca.SX.sym("x_o", 3)
    rho = ca.SX.sym("rho")
    args, names = [r, R, X, p_o, x_o, rho], ["r", "R", "X", "p_o", "x_o", "rho"]
    psi = sx_psi(r, R, p_o, x_o)
    psi_hat = psi + sx_barrier_batch(cam, r, R, X, rho)
    margin = ca.mmin(sx_fov_linear_batch(cam, sx_relative_batch(r, R, X)))
    g = ca.gradient(psi_hat, ca.vertcat(r, ca.vec(R)))  # one reverse sweep for both blocks
    g_r = g[:3]
    g_R = sx_rotation_gradient(R, ca.reshape(g[3:], 3, 3))
    value = ca.Function(f"barrier_value_{n}", args, [psi, psi_hat, margin], names, ["psi", "psi_hat", "margin"])
    gradient = ca.Function(f"barrier_gradient_{n}", args, [psi_hat, g_r, g_R], names, ["psi_hat", "g_r", "g_R"])
    out_names = ["psi_hat", "psi", "margin", "g_r", "w"]
    mask = ca.SX.sym("mask", 1, n)
    args, names = [*args, mask], [*names, "mask"]
    if n <= BARRIER_INLINE_MAX_N:
        outs = _core_outputs(r, R, p_o, x_o, rho, n, *sx_barrier_terms(cam, r, R, X, mask))
        core = ca.Function(f"barrier_core_{n}", args, list(outs), names, out_names)
    else:
        # small SX pieces around one mapped kernel call: the graph size does not depend on n
        kmap = barrier_kernel(cam).map(f"barrier_kernel_map_{n}", "serial", n, [0, 1], [0, 1, 2])
        B, A, C, m = ca.SX.sym("B"), ca.SX.sym("A", 3), ca.SX.sym("C", 3), ca.SX.sym("m", 1, n)
        assemble = ca.Function(
            "barrier_assemble", [r, R, p_o, x_o, rho, B, A, C, m],
            list(_core_outputs(r, R, p_o, x_o, rho, n, B, A, C, ca.mmin(m))),
        )
        mx = [ca.MX.sym(nm, a.sparsity()) for nm, a in zip(names, args, strict=True)]
        rm, Rm, Xm, pm, xm, rhom, maskm = mx
        core = ca.Function(
            f"barrier_core_{n}", mx, assemble(rm, Rm, pm, xm, rhom, *kmap(rm, Rm, Xm, maskm)), names, out_names
        )
    return BarrierGraphs(camera=cam, n=n, value=value, gradient=gradient, core=core)
