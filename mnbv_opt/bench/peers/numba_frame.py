"""Numba peer of one frame of the hybrid loop: the frame of :mod:`mnbv_opt.bench.frame` written by hand
as ``@numba.njit`` functions, from a saved state (camera pose, predicted filters, the flow's last Δt).

What a skilled user would write instead of composing the package's compiled pieces: plain scalar loops
over the targets, closed forms for the small matrices, no allocation in the inner loops, and one call
from Python per frame (:func:`_frame`, which calls the stage kernels below). The stages and their rules
are the package's, so the peer takes the same steps and reaches the same pose:

1. observe (:func:`_observe` mirrors :func:`mnbv_opt.model.observe.observe_numpy` and
   :func:`mnbv_opt.model.symbolic.sx_observe`): pixels rounded half to even (``np.rint``), triangulation
   (1) and the covariance (9) at the rounded pixels; deterministic, so no noise draw is needed;
2. filter (:func:`_filter_step` mirrors :class:`mnbv_opt.model.filter.FilterBank`): the update (3c)-(3e) in
   the Joseph form of :func:`mnbv_opt.model.filter.update` with the adjugate 3x3 inverse of the compiled
   kernel, then the prediction (3a)-(3b), written with the Kronecker structure ``F = F₁ ⊗ I₃``;
3. objective (:func:`mnbv_opt.model.objectives.supremum` / ``centroid``) and the objective's relative
   position ``p = Rᵀ (x̂_o - r)``;
4. next best view (:func:`_next_best_view` mirrors :meth:`mnbv_opt.model.relative.NBVPlanner.solve_world`):
   the trace criterion's closed-form gradient (:func:`mnbv_opt.model.relative.sx_trace_h_grad`), RK4 on
   the arclength flow (11), the same step doubling (4 and 8 steps, then the count the N⁻⁴ model asks
   for, powers of two up to :data:`~mnbv_opt.model.relative.MAX_STEPS`) to the loop's tolerance;
5. realization set-up (``_realization_spec`` of :mod:`mnbv_opt.bench.frame`): the predicted targets
   still in view, the safety margin ``margin_sigmas · sqrt(λ_max) + margin_floor`` over them
   (λ_max by the trigonometric closed form of :func:`mnbv_opt.model.symbolic.sx_max_eig_sym3`, as the
   loop's guard computes it), at most half the smallest slack;
6. barrier flow (:func:`_flow` mirrors one controlled step of :func:`mnbv_opt.realize.flow_graph._build_step`
   repeated to its stop, i.e. :func:`mnbv_opt.realize.flow.realize_flow`): the linearly implicit Euler
   step with ψ's Jacobian reduced to Sherman-Morrison (:func:`mnbv_opt.realize.barrier.sx_w_step`),
   Rodrigues' formula, the barrier terms (21)-(25) at the candidate, the local error estimate, the
   acceptance test, the Δt control, the travel and turn caps and every stop of
   :class:`~mnbv_opt.realize.options.FlowOptions` (gradient, ψ̂'s decrease, view_tol, floor,
   balance, stall, max_iter), with the stop parameters in the package's own layout
   (:meth:`FlowOptions.stop_vector <mnbv_opt.realize.options.FlowOptions.stop_vector>`).

Only the trace criterion with the stereo belief (the paper's, the loop's default) is written out.

numba is optional (the ``bench`` and ``dev`` extras): this module imports it when it is imported, and
the package imports this module only where the peer is used. Without numba :func:`numba_available` is
False and :func:`numba_frame` raises ``ImportError``; :data:`SKIP_REASON` is what the benchmark reports.
The kernels are compiled on first use (``cache=True``: later processes load them from numba's cache).

(Over 500 lines, most of them docstrings, and kept as one file: it is one peer, read stage by stage
against the package's frame, and its kernels call each other, so they compile and cache together.)
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from mnbv_opt.model.relative import GRAD_RTOL, MAX_STEPS, PAIR_STEPS
from mnbv_opt.realize.flow_graph import BALANCE_HAT_RTOL, BALANCE_PULL, BALANCE_STEPS, NO_LIMIT, STATUS
from mnbv_opt.realize.options import STOP_PARAMETERS, FlowOptions

try:
    import numba
except ImportError:  # the peer reports itself skipped (numba_available() is False)
    numba = None

#: what the benchmark reports in place of the peer's numbers without numba
SKIP_REASON = "skipped: numba not installed"


def numba_available() -> bool:
    """Whether numba could be imported (the peer can run)."""
    return numba is not None


def _njit(fn):
    """``numba.njit(cache=True)`` when numba is there; else the plain function (never called: the
    entry points refuse to run without numba)."""
    return fn if numba is None else numba.njit(cache=True)(fn)


# indices of the stop vector (FlowOptions.stop_vector, the layout of STOP_PARAMETERS)
_S = {name: k for k, name in enumerate(STOP_PARAMETERS)}
_GRAD_TOL, _PSI_TOL, _MAX_ITER, _GROW, _SHRINK, _DT_MAX = (_S[k] for k in ("grad_tol", "psi_tol", "max_iter", "grow",
                                                                         "shrink", "dt_max"))
_VIEW_TOL, _STALL_RTOL, _STALL_STEPS, _STALL_HAT_RTOL = (_S[k] for k in ("view_tol", "stall_rtol", "stall_steps",
                                                                        "stall_hat_rtol"))
_BALANCE_TOL, _STEP_TOL, _FLOOR_FACTOR = (_S[k] for k in ("balance_tol", "step_tol", "floor_factor"))

# the frame kernel's status codes besides the flow's (STATUS of flow_graph, 1-9)
_NBV_FAILED = -100  # the next best view's integration failed (the package raises SolverError)
_NO_TARGET = -101  # no predicted target in view at the current pose (the composed frame cannot build a spec)


# ------------------------------------------------------------------------------------ small algebra
@_njit
def _rt(R, a0, a1, a2):
    """``Rᵀ a`` for a 3-vector given by its entries (the relative position (15) when a = x - r)."""
    return (R[0, 0] * a0 + R[1, 0] * a1 + R[2, 0] * a2,
            R[0, 1] * a0 + R[1, 1] * a1 + R[2, 1] * a2,
            R[0, 2] * a0 + R[1, 2] * a1 + R[2, 2] * a2)


@_njit
def _rv(R, a0, a1, a2):
    """``R a``."""
    return (R[0, 0] * a0 + R[0, 1] * a1 + R[0, 2] * a2,
            R[1, 0] * a0 + R[1, 1] * a1 + R[1, 2] * a2,
            R[2, 0] * a0 + R[2, 1] * a1 + R[2, 2] * a2)


@_njit
def _cross(a0, a1, a2, b0, b1, b2):
    return a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0


@_njit
def _exp_so3(R, t0, t1, t2, out):
    """``out = R · Exp(θ)``: Rodrigues' formula with the Taylor branch below θ² = 1e-8, as
    :func:`mnbv_opt.model.symbolic.sx_exp_so3` (and :func:`mnbv_opt.geometry.exp_so3`)."""
    th2 = t0 * t0 + t1 * t1 + t2 * t2
    if th2 < 1e-8:
        a = 1 - th2 / 6 + th2**2 / 120
        c = 0.5 - th2 / 24 + th2**2 / 720
    else:
        th = math.sqrt(th2)
        a = math.sin(th) / th
        c = (1 - math.cos(th)) / th2
    K = ((0.0, -t2, t1), (t2, 0.0, -t0), (-t1, t0, 0.0))
    for j in range(3):  # column j of Exp(θ) = I + a K + c K², then column j of R Exp(θ)
        e0 = (1.0 if j == 0 else 0.0) + a * K[0][j] + c * (K[0][0] * K[0][j] + K[0][1] * K[1][j] + K[0][2] * K[2][j])
        e1 = (1.0 if j == 1 else 0.0) + a * K[1][j] + c * (K[1][0] * K[0][j] + K[1][1] * K[1][j] + K[1][2] * K[2][j])
        e2 = (1.0 if j == 2 else 0.0) + a * K[2][j] + c * (K[2][0] * K[0][j] + K[2][1] * K[1][j] + K[2][2] * K[2][j])
        for i in range(3):
            out[i, j] = R[i, 0] * e0 + R[i, 1] * e1 + R[i, 2] * e2


@_njit
def _max_eig_sym3(C):
    """Largest eigenvalue of a symmetric 3x3 matrix, the trigonometric closed form of
    :func:`mnbv_opt.model.symbolic.sx_max_eig_sym3` (``safe``: the mean of the diagonal for a multiple
    of the identity)."""
    q = (C[0, 0] + C[1, 1] + C[2, 2]) / 3
    p1 = C[0, 1] ** 2 + C[0, 2] ** 2 + C[1, 2] ** 2
    p2 = (C[0, 0] - q) ** 2 + (C[1, 1] - q) ** 2 + (C[2, 2] - q) ** 2 + 2 * p1
    if p2 <= 0:
        return q
    pp = math.sqrt(p2 / 6)
    b00, b11, b22 = (C[0, 0] - q) / pp, (C[1, 1] - q) / pp, (C[2, 2] - q) / pp
    b01, b02, b12 = C[0, 1] / pp, C[0, 2] / pp, C[1, 2] / pp
    det = b00 * (b11 * b22 - b12 * b12) - b01 * (b01 * b22 - b12 * b02) + b02 * (b01 * b12 - b11 * b02)
    r = min(max(det / 2, -1.0), 1.0)
    return q + 2 * pp * math.cos(math.acos(r) / 3)


# ------------------------------------------------------------------------------------ 1. observe
@_njit
def _observe(cam, r, R, X, y, S, vis, slack):
    """Stereo observation of the true targets; mirrors :func:`mnbv_opt.model.observe.observe_numpy` and
    the compiled :func:`mnbv_opt.model.symbolic.sx_observe` (what :func:`~mnbv_opt.model.observe.observe` calls).

    Parameters
    ----------
    cam : tuple
        ``(focal px, baseline m, width px, pixel sigma px)``.
    r, R : ndarray
        The camera pose, (3,) and (3, 3).
    X : ndarray
        (n, 3) true world positions.
    y, S, vis, slack : ndarray
        Outputs, written in place: observations (n, 3), covariances (9) (n, 3, 3), observed (n,) bool,
        smallest signed slack of (14) (n,); an unobserved target gets the placeholders 0 and I.
    """
    f, b, w, sigma = cam
    for i in range(X.shape[0]):
        qx, qy, qz = _rt(R, X[i, 0] - r[0], X[i, 1] - r[1], X[i, 2] - r[2])
        hx, hy, zmin = (w * qz - b * f) / (2 * f), w * qz / (2 * f), b * f / w  # fov_bounds
        sx, sy, sz = hx - abs(qx), hy - abs(qy), qz - zmin
        slack[i] = min(min(sx, sy), sz)
        seen = sx >= 0 and sy >= 0 and sz > 0
        inv = f / (qz if seen else 1.0)
        xl, xr, yp = np.rint((qx + b / 2) * inv), np.rint((qx - b / 2) * inv), np.rint(qy * inv)
        d = xl - xr
        seen = seen and d > 0
        vis[i] = seen
        if not seen:
            for a in range(3):
                y[i, a] = 0.0
                for c in range(3):
                    S[i, a, c] = 1.0 if a == c else 0.0
            continue
        bd = b / d
        ph0, ph1, ph2 = (xl + xr) / 2 * bd, yp * bd, f * bd
        sxy = xl + xr
        M = ((xl * xl + xr * xr, yp * sxy, f * sxy),
             (yp * sxy, 2 * yp * yp + d * d, 2 * f * yp),
             (f * sxy, 2 * f * yp, 2 * f * f))
        c2 = sigma**2 * (bd / d) ** 2
        RM = np.empty((3, 3))
        for a in range(3):
            for c in range(3):
                RM[a, c] = R[a, 0] * M[0][c] + R[a, 1] * M[1][c] + R[a, 2] * M[2][c]
        for a in range(3):
            for c in range(3):
                S[i, a, c] = (RM[a, 0] * R[c, 0] + RM[a, 1] * R[c, 1] + RM[a, 2] * R[c, 2]) * c2
        y0, y1, y2 = _rv(R, ph0, ph1, ph2)
        y[i, 0], y[i, 1], y[i, 2] = y0 + r[0], y1 + r[1], y2 + r[2]


# ------------------------------------------------------------------------------------- 2. filter
@_njit
def _filter_step(x, P, y, S, vis, F1, W, xu, Pu, xp, Pp):
    """Update (3c)-(3e) of the observed targets and prediction (3a)-(3b) of all; mirrors
    :meth:`mnbv_opt.model.filter.FilterBank.step` (its kernel ``_sx_update``: the Joseph form of
    :func:`~mnbv_opt.model.filter.update` with the adjugate inverse of the symmetrized ``H U Hᵀ + Σ``;
    then ``_sx_predict``).

    Parameters
    ----------
    x, P : ndarray
        The predicted filters, (n, 9) and (n, 9, 9).
    y, S, vis : ndarray
        The observations of :func:`_observe`.
    F1 : ndarray
        (3, 3) per-axis transition block: ``F = F₁ ⊗ I₃`` (state ``[x, ẋ, ẍ]`` per axis block), so
        ``(F A)[3a+c, j] = Σ_b F₁[a, b] A[3b+c, j]`` (three products instead of nine).
    W : ndarray
        (9, 9) process noise.
    xu, Pu, xp, Pp : ndarray
        Outputs, written in place: the updated and the predicted filters.
    """
    K = np.empty((9, 3))
    Y = np.empty((9, 9))
    T = np.empty((9, 9))
    for i in range(x.shape[0]):
        Pi = P[i]
        if vis[i]:
            a = Pi[0, 0] + S[i, 0, 0]
            b = 0.5 * ((Pi[0, 1] + S[i, 0, 1]) + (Pi[1, 0] + S[i, 1, 0]))
            c = 0.5 * ((Pi[0, 2] + S[i, 0, 2]) + (Pi[2, 0] + S[i, 2, 0]))
            d = Pi[1, 1] + S[i, 1, 1]
            e = 0.5 * ((Pi[1, 2] + S[i, 1, 2]) + (Pi[2, 1] + S[i, 2, 1]))
            g = Pi[2, 2] + S[i, 2, 2]
            c00, c01, c02 = d * g - e * e, c * e - b * g, b * e - c * d
            c11, c12, c22 = a * g - c * c, b * c - a * e, a * d - b * b
            det = a * c00 + b * c01 + c * c02
            Ni = ((c00 / det, c01 / det, c02 / det), (c01 / det, c11 / det, c12 / det), (c02 / det, c12 / det, c22 / det))
            for j in range(9):  # K = (N⁻¹ H U)ᵀ, (9, 3)
                for m in range(3):
                    K[j, m] = Ni[m][0] * Pi[0, j] + Ni[m][1] * Pi[1, j] + Ni[m][2] * Pi[2, j]
            i0, i1, i2 = y[i, 0] - x[i, 0], y[i, 1] - x[i, 1], y[i, 2] - x[i, 2]
            for j in range(9):
                xu[i, j] = x[i, j] + (K[j, 0] * i0 + K[j, 1] * i1 + K[j, 2] * i2)
            for j in range(9):  # Y = U - K (H U)
                for m in range(9):
                    Y[j, m] = Pi[j, m] - (K[j, 0] * Pi[0, m] + K[j, 1] * Pi[1, m] + K[j, 2] * Pi[2, m])
            for j in range(9):  # K Σ, in the first three columns of T
                for m in range(3):
                    T[j, m] = K[j, 0] * S[i, 0, m] + K[j, 1] * S[i, 1, m] + K[j, 2] * S[i, 2, m]
            for j in range(9):  # Y - Y[:, :3] Kᵀ + (K Σ) Kᵀ
                for m in range(9):
                    Pu[i, j, m] = (Y[j, m] - (Y[j, 0] * K[m, 0] + Y[j, 1] * K[m, 1] + Y[j, 2] * K[m, 2])
                                   + (T[j, 0] * K[m, 0] + T[j, 1] * K[m, 1] + T[j, 2] * K[m, 2]))
            for j in range(9):
                for m in range(j + 1, 9):
                    s = (Pu[i, j, m] + Pu[i, m, j]) / 2
                    Pu[i, j, m] = s
                    Pu[i, m, j] = s
        else:
            for j in range(9):
                xu[i, j] = x[i, j]
                for m in range(9):
                    Pu[i, j, m] = Pi[j, m]
        # predict: x ← F x, U ← F U Fᵀ + W
        for blk in range(3):
            for c in range(3):
                xp[i, 3 * blk + c] = F1[blk, 0] * xu[i, c] + F1[blk, 1] * xu[i, 3 + c] + F1[blk, 2] * xu[i, 6 + c]
        for blk in range(3):  # T = F U
            for c in range(3):
                for m in range(9):
                    T[3 * blk + c, m] = (F1[blk, 0] * Pu[i, c, m] + F1[blk, 1] * Pu[i, 3 + c, m]
                                         + F1[blk, 2] * Pu[i, 6 + c, m])
        for j in range(9):  # (F U) Fᵀ + W
            for blk in range(3):
                for c in range(3):
                    Pp[i, j, 3 * blk + c] = (T[j, c] * F1[blk, 0] + T[j, 3 + c] * F1[blk, 1]
                                             + T[j, 6 + c] * F1[blk, 2]) + W[j, 3 * blk + c]


# ----------------------------------------------------------------------------- 4. next best view
@_njit
def _trace_h_grad(cam, A, x, y, z):
    """``h(p) = tr Ξ(p)`` and ``∇h(p)``: :func:`mnbv_opt.model.relative.sx_trace_h_grad` (the adjugate of
    ``N = A + Σ(p)``, ``Σ = k z² (2 p pᵀ + diag(b²/2, b², 0))``, ``∇h = 4 k z² G p + 2 k z (2 pᵀGp + tr GD) e₃``)."""
    f, b, _, sig = cam
    k = sig * sig / (f * b) ** 2
    kz2 = k * z * z
    t = 2 * kz2
    a00, a11, a22 = A[0, 0], A[1, 1], A[2, 2]
    a01, a02, a12 = (A[0, 1] + A[1, 0]) / 2, (A[0, 2] + A[2, 0]) / 2, (A[1, 2] + A[2, 1]) / 2
    n00, n01, n02 = a00 + kz2 * (2 * x * x + b * b / 2), a01 + t * x * y, a02 + t * x * z
    n11, n12, n22 = a11 + kz2 * (2 * y * y + b * b), a12 + t * y * z, a22 + t * z * z
    c00, c01, c02 = n11 * n22 - n12 * n12, n02 * n12 - n01 * n22, n01 * n12 - n02 * n11
    c11, c12, c22 = n00 * n22 - n02 * n02, n01 * n02 - n00 * n12, n00 * n11 - n01 * n01
    det = n00 * c00 + n01 * c01 + n02 * c02
    # det·B = adj(N) A, row by row
    B00, B01, B02 = c00 * a00 + c01 * a01 + c02 * a02, c00 * a01 + c01 * a11 + c02 * a12, c00 * a02 + c01 * a12 + c02 * a22
    B10, B11, B12 = c01 * a00 + c11 * a01 + c12 * a02, c01 * a01 + c11 * a11 + c12 * a12, c01 * a02 + c11 * a12 + c12 * a22
    B20, B21, B22 = c02 * a00 + c12 * a01 + c22 * a02, c02 * a01 + c12 * a11 + c22 * a12, c02 * a02 + c12 * a12 + c22 * a22
    v0, v1, v2 = B00 * x + B10 * y + B20 * z, B01 * x + B11 * y + B21 * z, B02 * x + B12 * y + B22 * z  # det·Bᵀp
    G0, G1, G2 = B00 * v0 + B01 * v1 + B02 * v2, B10 * v0 + B11 * v1 + B12 * v2, B20 * v0 + B21 * v1 + B22 * v2
    vv = v0 * v0 + v1 * v1 + v2 * v2
    r0 = B00 * B00 + B01 * B01 + B02 * B02
    r1 = B10 * B10 + B11 * B11 + B12 * B12
    idet = 1 / det
    s = idet * idet
    c = 4 * kz2 * s
    g0, g1, g2 = c * G0, c * G1, c * G2 + 2 * k * z * s * (2 * vv + b * b / 2 * r0 + b * b * r1)
    trAB = (a00 * B00 + a01 * B10 + a02 * B20) + (a01 * B01 + a11 * B11 + a12 * B21) + (a02 * B02 + a12 * B12 + a22 * B22)
    return a00 + a11 + a22 - trAB * idet, g0, g1, g2


@_njit
def _arclength_rhs(cam, A, eps, y):
    """The augmented arclength flow (11), ``(-∇h/(‖∇h‖+ε), ‖∇h‖/(‖∇h‖+ε))`` (``_flow_pieces``' rhs) at
    ``y = (p, length)`` (a 4-tuple)."""
    _, g0, g1, g2 = _trace_h_grad(cam, A, y[0], y[1], y[2])
    gn = math.sqrt(g0 * g0 + g1 * g1 + g2 * g2)
    inv = 1 / (gn + eps)
    return -g0 * inv, -g1 * inv, -g2 * inv, gn * inv


@_njit
def _axpy4(s, a, b):
    """``b + s a`` of 4-tuples."""
    return b[0] + s * a[0], b[1] + s * a[1], b[2] + s * a[2], b[3] + s * a[3]


@_njit
def _rk4_path(cam, A, p0, L, steps, eps):
    """``steps`` RK4 steps of size L/steps from p0 (:func:`mnbv_opt.model.relative.rk4_step`: ``y + h/6
    (k1 + 2 k2 + 2 k3 + k4)``); returns the endpoint (3,) and the path length."""
    ds = L / steps
    y = (p0[0], p0[1], p0[2], 0.0)
    for _ in range(steps):
        k1 = _arclength_rhs(cam, A, eps, y)
        k2 = _arclength_rhs(cam, A, eps, _axpy4(ds / 2, k1, y))
        k3 = _arclength_rhs(cam, A, eps, _axpy4(ds / 2, k2, y))
        k4 = _arclength_rhs(cam, A, eps, _axpy4(ds, k3, y))
        y = _axpy4(ds / 6, (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0], k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1],
                            k1[2] + 2 * k2[2] + 2 * k3[2] + k4[2], k1[3] + 2 * k2[3] + 2 * k3[3] + k4[3]), y)
    return np.array([y[0], y[1], y[2]]), y[3]


@_njit
def _next_best_view(cam, Aw, R, p0, L, tol, max_steps):
    """The relative next best view of the trace criterion; mirrors :meth:`NBVPlanner.solve_world
    <mnbv_opt.model.relative.NBVPlanner.solve_world>` (what :func:`~mnbv_opt.model.relative.next_best_view`
    calls): the camera-frame prior ``Rᵀ A R``, the pair of 4 and 8 RK4 steps with the Richardson
    estimate ``|p_8 - p_4| / 15``, then the step count the N⁻⁴ error model asks for (a power of two,
    at least twice the last) until the estimate is below ``tol``.

    Parameters
    ----------
    cam : tuple
        As for :func:`_observe`.
    Aw : ndarray
        (3, 3) world prior covariance of the objective.
    R : ndarray
        (3, 3) camera rotation.
    p0 : ndarray
        (3,) the objective's current relative position, z > 0.
    L : float
        The path-length budget (m).
    tol : float
        Accuracy of the endpoint (m).
    max_steps : int
        Cap on the RK4 steps.

    Returns
    -------
    p_o : ndarray
        (3,) the view.
    steps : int
        RK4 steps of the accepted solution (``NBVResult.iterations``).
    ok : bool
        False where the package raises ``SolverError`` (not finite, behind the camera, h increased).
    """
    T = np.empty((3, 3))
    A = np.empty((3, 3))
    for i in range(3):  # Rᵀ A, then (Rᵀ A) R
        for j in range(3):
            T[i, j] = R[0, i] * Aw[0, j] + R[1, i] * Aw[1, j] + R[2, i] * Aw[2, j]
    for i in range(3):
        for j in range(3):
            A[i, j] = T[i, 0] * R[0, j] + T[i, 1] * R[1, j] + T[i, 2] * R[2, j]
    h0, g0, g1, g2 = _trace_h_grad(cam, A, p0[0], p0[1], p0[2])
    gnorm = math.sqrt(g0 * g0 + g1 * g1 + g2 * g2)
    if not (math.isfinite(h0) and math.isfinite(gnorm)):
        return p0.copy(), 0, False
    if gnorm <= GRAD_RTOL * abs(h0) or L == 0:
        return p0.copy(), 0, True
    eps = GRAD_RTOL * abs(h0)
    pa, _ = _rk4_path(cam, A, p0, L, PAIR_STEPS, eps)
    p_end, _ = _rk4_path(cam, A, p0, L, 2 * PAIR_STEPS, eps)
    steps = 2 * PAIR_STEPS
    err = math.sqrt(((p_end - pa) ** 2).sum()) / 15.0
    while err > tol and steps < max_steps:
        want = steps * (err / tol) ** 0.25 * 1.2
        new = min(max_steps, max(2 * steps, 1 << int(math.ceil(math.log2(want)))))
        p_new, _ = _rk4_path(cam, A, p0, L, new, eps)
        err = math.sqrt(((p_new - p_end) ** 2).sum()) / ((new / steps) ** 4 - 1.0)
        p_end, steps = p_new, new
    h_end = _trace_h_grad(cam, A, p_end[0], p_end[1], p_end[2])[0]
    ok = math.isfinite(p_end[0]) and math.isfinite(p_end[1]) and math.isfinite(p_end[2]) and p_end[2] > 0 and h_end <= h0
    return p_end, steps, ok


# -------------------------------------------------------------------------------- 6. barrier flow
# 3-vectors of the flow are tuples (no allocation inside the step loop); the sums are written in the
# order numpy and the package's graphs use (so the peer's rounding is theirs as far as possible)
@_njit
def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@_njit
def _axpy(s, a, b):
    """``b + s a``."""
    return b[0] + s * a[0], b[1] + s * a[1], b[2] + s * a[2]


@_njit
def _barrier_core(cam, r, R, X, p_o, x_o, rho):
    """ψ̂ (19), ψ (13), the smallest signed slack of (14) and the gradients (21)-(25) at (r, R); mirrors
    :func:`mnbv_opt.realize.barrier.sx_barrier_terms` with ``_core_outputs`` (the ``core`` Function of
    :func:`~mnbv_opt.realize.barrier.barrier_graphs`, the flow's per-pose evaluation).

    Parameters
    ----------
    cam : tuple
        As for :func:`_observe`.
    r : tuple
        The camera position (3 floats).
    R : ndarray
        (3, 3) camera rotation.
    X : ndarray
        (m, 3) predicted targets that count.
    p_o, x_o : ndarray
        The view and the objective's world position, (3,).
    rho : float
        ρ of (19).

    Returns
    -------
    tuple
        ``(psi_hat, psi, margin, g_r, w)``, ``g_r = ∇_r ψ̂`` and ``∇_R ψ̂ = skew(w)`` as 3-tuples.
    """
    f, b, w, _ = cam
    n = X.shape[0]
    B = 0.0
    A0 = A1 = A2 = 0.0
    C0 = C1 = C2 = 0.0
    margin = np.inf
    zmin = b * f / w
    for i in range(n):
        x, y, z = _rt(R, X[i, 0] - r[0], X[i, 1] - r[1], X[i, 2] - r[2])
        hx, hy = (w * z - b * f) / (2 * f), w * z / (2 * f)
        i1 = 1 / (hx * hx - x * x)
        i2 = 1 / (hy * hy - y * y)
        i3 = 1 / (z * z - zmin**2)
        s1, s2, s3 = i1 * i1, i2 * i2, i3 * i3
        ax, ay = 2 * x * s1, 2 * y * s2
        az = -(w / f) * (hx * s1 + hy * s2) - 2 * z * s3
        margin = min(margin, hx - x, hx + x, hy - y, hy + y, z - zmin)
        B += i1 + i2 + i3
        A0 += ax
        A1 += ay
        A2 += az
        C0 += ay * z - az * y
        C1 += az * x - ax * z
        C2 += ax * y - ay * x
    d0, d1, d2 = r[0] - x_o[0], r[1] - x_o[1], r[2] - x_o[2]
    e0, e1, e2 = _rv(R, p_o[0], p_o[1], p_o[2])
    e0, e1, e2 = e0 + d0, e1 + d1, e2 + d2
    u0, u1, u2 = _rt(R, d0, d1, d2)
    wp0, wp1, wp2 = _cross(p_o[0], p_o[1], p_o[2], u0, u1, u2)
    psi = e0 * e0 + e1 * e1 + e2 * e2
    c = rho / n
    RA0, RA1, RA2 = _rv(R, A0, A1, A2)
    g = (2 * e0 - c * RA0, 2 * e1 - c * RA1, 2 * e2 - c * RA2)
    wv = (wp0 + (c / 2) * C0, wp1 + (c / 2) * C1, wp2 + (c / 2) * C2)
    return psi + c * B, psi, margin, g, wv


@_njit
def _w_step(r, R, p_o, x_o, K, h, G_r, G_t):
    """``δ = -h (I + h J_ψ)⁻¹ G``, the linearly implicit Euler step; mirrors
    :func:`mnbv_opt.realize.barrier.sx_w_step` (the 3x3 Schur complement ``α I + v pᵀ`` solved by
    Sherman-Morrison).

    Parameters
    ----------
    r, R, p_o, x_o : tuple or ndarray
        The pose, the view and the objective (J_ψ's point).
    K, h : float
        The gain of (20a) and the step Δt.
    G_r, G_t : tuple
        The field ``G = (K ∇_r ψ̂, w)`` (or its change over a step, for the error estimate).

    Returns
    -------
    tuple
        ``(δr, δθ)``, two 3-tuples.
    """
    u0, u1, u2 = _rt(R, r[0] - x_o[0], r[1] - x_o[1], r[2] - x_o[2])
    p0, p1, p2 = p_o[0], p_o[1], p_o[2]
    a = 1 + 2 * K * h
    c = 2 * K * h * h / a
    br0, br1, br2 = -h * G_r[0], -h * G_r[1], -h * G_r[2]
    v0, v1, v2 = h * u0 + c * p0, h * u1 + c * p1, h * u2 + c * p2
    alpha = 1 - h * (p0 * u0 + p1 * u1 + p2 * u2) - c * (p0 * p0 + p1 * p1 + p2 * p2)
    q0, q1, q2 = _rt(R, br0, br1, br2)
    x0, x1, x2 = _cross(p0, p1, p2, q0, q1, q2)
    s0, s1, s2 = -h * G_t[0] - (h / a) * x0, -h * G_t[1] - (h / a) * x1, -h * G_t[2] - (h / a) * x2
    k = (p0 * s0 + p1 * s1 + p2 * s2) / (alpha + (p0 * v0 + p1 * v1 + p2 * v2))
    t0, t1, t2 = (s0 - v0 * k) / alpha, (s1 - v1 * k) / alpha, (s2 - v2 * k) / alpha
    y0, y1, y2 = _cross(p0, p1, p2, t0, t1, t2)
    z0, z1, z2 = _rv(R, y0, y1, y2)
    return ((br0 + 2 * K * h * z0) / a, (br1 + 2 * K * h * z1) / a, (br2 + 2 * K * h * z2) / a), (t0, t1, t2)


@_njit
def _balance_ratio(r, R, p_o, x_o, K, g_r, w):
    """:func:`mnbv_opt.realize.flow_graph.balance_ratio`: ``|⟨∇ψ, ∇ψ̂⟩| / ⟨∇ψ, ∇ψ⟩`` in the flow's
    metric, +inf unless the barrier holds ψ (``|∇_r ψ̂| <= BALANCE_PULL |∇_r ψ|``)."""
    d0, d1, d2 = r[0] - x_o[0], r[1] - x_o[1], r[2] - x_o[2]
    e0, e1, e2 = _rv(R, p_o[0], p_o[1], p_o[2])
    gp = (2 * (e0 + d0), 2 * (e1 + d1), 2 * (e2 + d2))
    u0, u1, u2 = _rt(R, d0, d1, d2)
    wp = _cross(p_o[0], p_o[1], p_o[2], u0, u1, u2)
    num = K * _dot(gp, g_r) + 2 * _dot(wp, w)
    gg = _dot(gp, gp)
    den = K * gg + 2 * _dot(wp, wp)
    if den > 0 and _dot(g_r, g_r) <= BALANCE_PULL**2 * gg:
        return abs(num) / den
    return np.inf


@_njit
def _psi_floor(r, R, p_o, x_o, g_r):
    """:func:`mnbv_opt.realize.flow_graph.psi_floor`: ``|∇_r ψ̂ - ∇_r ψ|² / 4``."""
    e0, e1, e2 = _rv(R, p_o[0], p_o[1], p_o[2])
    b = (g_r[0] - 2 * (e0 - x_o[0] + r[0]), g_r[1] - 2 * (e1 - x_o[1] + r[1]), g_r[2] - 2 * (e2 - x_o[2] + r[2]))
    return 0.25 * _dot(b, b)


@_njit
def _flow(cam, X, p_o, x_o, r0, R0, rho, K, margin, floor_margin, travel, turn_max, stops, dt0):
    """The barrier flow (20) from (r0, R0) to its stop; mirrors :func:`mnbv_opt.realize.flow.realize_flow`,
    i.e. the compiled step of :func:`mnbv_opt.realize.flow_graph._build_step` repeated until its status
    is set: the stop tests (in the graph's order of precedence), the W-step with the travel and turn
    caps, Rodrigues, the barrier core at the candidate, the local error estimate, the acceptance test,
    the Δt control and the stall / balance / floor bookkeeping.

    Parameters
    ----------
    cam : tuple
        As for :func:`_observe`.
    X : ndarray
        (m, 3) predicted targets that must stay in view.
    p_o, x_o : ndarray
        The view and the objective's world position, (3,).
    r0, R0 : ndarray
        The start pose, (3,) and (3, 3).
    rho, K : float
        ρ of (19), K of (20a).
    margin, floor_margin : float
        The safety margin every accepted step keeps (m), and the floor stop's (m).
    travel, turn_max : float
        Caps on the path length (m) and the summed rotation angle (rad); ``NO_LIMIT`` for none.
    stops : ndarray
        :meth:`FlowOptions.stop_vector <mnbv_opt.realize.options.FlowOptions.stop_vector>`.
    dt0 : float
        The first trial Δt.

    Returns
    -------
    tuple
        ``(r, R, code, iterations, accepted, dt, psi, psi_hat, margin, path)``: the end pose, the
        status code (a key of :data:`~mnbv_opt.realize.flow_graph.STATUS`), the steps attempted and
        accepted, the last Δt, ψ, ψ̂ and the smallest slack there, the camera's path length.
    """
    grad_tol, psi_tol, max_iter = stops[_GRAD_TOL], stops[_PSI_TOL], stops[_MAX_ITER]
    grow, shrink, dt_max = stops[_GROW], stops[_SHRINK], stops[_DT_MAX]
    view_tol, stall_rtol, stall_steps = stops[_VIEW_TOL], stops[_STALL_RTOL], stops[_STALL_STEPS]
    stall_hat_rtol, balance_tol = stops[_STALL_HAT_RTOL], stops[_BALANCE_TOL]
    tol, floor_factor = stops[_STEP_TOL], stops[_FLOOR_FACTOR]
    pp = p_o[0] * p_o[0] + p_o[1] * p_o[1] + p_o[2] * p_o[2]

    r = (r0[0], r0[1], r0[2])
    R, R_c = R0.copy(), np.empty((3, 3))
    f, psi, m, g, w = _barrier_core(cam, r, R, X, p_o, x_o, rho)
    gn = math.sqrt(_dot(g, g) + 2 * _dot(w, w))
    dt, path, turn = dt0, 0.0, 0.0
    it, acc, code = 0, 0, 0
    psi_ref, stall = psi, 0
    balance = 1 if _balance_ratio(r, R, p_o, x_o, K, g, w) < balance_tol else 0
    floor = _psi_floor(r, R, p_o, x_o, g)
    while code == 0:
        # 1. stop tests at the current pose (in the package's order of precedence)
        remaining = travel - path
        turn_left = turn_max - turn
        if gn < grad_tol:
            code = 1
        elif psi < view_tol:
            code = 5
        elif floor_factor > 0 and psi <= floor_factor * floor and m >= floor_margin:
            code = 8
        elif balance_tol > 0 and balance >= BALANCE_STEPS:
            code = 7
        elif stall_steps > 0 and stall >= stall_steps:
            code = 6
        elif it >= max_iter:
            code = 4
        elif remaining <= 0:
            code = 3
        elif turn_left <= 0:
            code = 9
        if code != 0:
            break
        # 2.-3. the step, shortened to the travel and turn left (the direction kept)
        d_r, d_t = _w_step(r, R, p_o, x_o, K, dt, (K * g[0], K * g[1], K * g[2]), w)
        len_r = math.sqrt(_dot(d_r, d_r))
        capped_r = len_r > remaining
        scale_r = remaining / max(len_r, 1e-300) if capped_r else 1.0
        len_t = math.sqrt(_dot(d_t, d_t))
        capped_t = len_t > turn_left
        scale_t = turn_left / max(len_t, 1e-300) if capped_t else 1.0
        by_turn = capped_t and scale_t < scale_r
        scale = scale_t if by_turn else scale_r
        capped = 2 if by_turn else (1 if capped_r else 0)
        dt_eff = scale * dt
        r_c = _axpy(scale, d_r, r)
        _exp_so3(R, scale * d_t[0], scale * d_t[1], scale * d_t[2], R_c)
        # 4. the barrier core at the candidate and the local error of the step (W as in the step)
        f_c, psi_c, m_c, g_c, w_c = _barrier_core(cam, r_c, R_c, X, p_o, x_o, rho)
        e_r, e_t = _w_step(r, R, p_o, x_o, K, dt, (K * (g_c[0] - g[0]), K * (g_c[1] - g[1]), K * (g_c[2] - g[2])),
                           (w_c[0] - w[0], w_c[1] - w[1], w_c[2] - w[2]))
        err = 0.5 * math.sqrt(_dot(e_r, e_r) + pp * _dot(e_t, e_t))
        ok_err = tol <= 0 or err <= tol
        fac = grow if tol <= 0 else min(grow, max(shrink, 0.9 * math.sqrt(tol / max(err, 1e-300))))
        # 5. acceptance: ψ̂ decreases, every slack above the margin, the step accurate
        dec = f - f_c
        it += 1
        if m_c > margin and dec > 0 and ok_err:
            acc += 1
            if capped:  # the frame's travel (turn) used up; Δt kept for the next frame
                code = 9 if capped == 2 else 3
            else:
                dt = min(fac * dt, dt_max)
                if dec < psi_tol:
                    code = 2
            progress = psi_c < psi_ref * (1 - stall_rtol) or dec > stall_hat_rtol * abs(f) * dt_eff
            hat_settled = dec <= BALANCE_HAT_RTOL * abs(f) * dt_eff
            if progress:
                psi_ref, stall = psi_c, 0
            else:
                stall += 1
            held = _balance_ratio(r_c, R_c, p_o, x_o, K, g_c, w_c) < balance_tol and hat_settled
            balance = balance + 1 if held else 0
            floor = _psi_floor(r_c, R_c, p_o, x_o, g_c)
            s = (r_c[0] - r[0], r_c[1] - r[1], r_c[2] - r[2])
            path += math.sqrt(_dot(s, s))
            turn += scale * len_t
            r = r_c
            R, R_c = R_c, R  # the candidate's rotation becomes the pose's (its buffer the next candidate's)
            f, psi, m, g, w = f_c, psi_c, m_c, g_c, w_c
            gn = math.sqrt(_dot(g, g) + 2 * _dot(w, w))
        else:
            pred_next = shrink * dt_eff * (K * _dot(g, g) + 2 * _dot(w, w))
            dt = (shrink if ok_err else min(fac, 0.9)) * dt
            if pred_next < psi_tol:
                code = 2
    return np.array(r), R, code, it, acc, dt, psi, f, m, path


# ------------------------------------------------------------------------------------- the frame
@_njit
def _frame(cam, r, R, x, P, X_true, F1, W, supremum, L, nbv_tol, max_steps, margin_sigmas, margin_floor,
           rho, K, turn_max, stops, dt0):
    """One frame from a saved state: observe, filter, objective, next best view, realization set-up and
    barrier flow; mirrors the body of the loop of :func:`mnbv_opt.bench.frame._frame_states` (and
    :func:`mnbv_opt.bench.frame.ours_frame`), each stage by the kernel above.

    Parameters
    ----------
    cam : tuple
        As for :func:`_observe`.
    r, R : ndarray
        The camera pose of the saved state.
    x, P : ndarray
        The saved predicted filters, (n, 9) and (n, 9, 9).
    X_true : ndarray
        (n, 3) the true targets of the frame (the observation is their deterministic rounding).
    F1, W : ndarray
        The motion model, as for :func:`_filter_step`.
    supremum : bool
        The supremum objective (5), else the centroid (6).
    L, nbv_tol, max_steps :
        The frame's travel limit (m), the next best view's tolerance (m) and RK4 step cap.
    margin_sigmas, margin_floor : float
        The scenario's safety margin rule, ``margin_sigmas sqrt(λ_max) + margin_floor``.
    rho, K, turn_max, stops, dt0 :
        The flow's, as for :func:`_flow` (``dt0``: the caller's warm-start rule already applied).

    Returns
    -------
    tuple
        ``(x_pred, P_pred, view, nbv_steps, margin, code, flow)``: the filters predicted to the next
        frame, the view and its RK4 steps, the realization's margin, the frame's code and the tuple
        of :func:`_flow`. ``code`` is the flow's status code when the flow succeeded (as
        ``Realization.success``: a feasible end reached by a normal stop), minus it when not, and
        ``_NBV_FAILED`` or ``_NO_TARGET`` for a frame that did not reach the flow.
    """
    n = X_true.shape[0]
    y = np.empty((n, 3))
    S = np.empty((n, 3, 3))
    vis = np.empty(n, np.bool_)
    slack = np.empty(n)
    _observe(cam, r, R, X_true, y, S, vis, slack)
    xu, Pu = np.empty_like(x), np.empty_like(P)
    xp, Pp = np.empty_like(x), np.empty_like(P)
    _filter_step(x, P, y, S, vis, F1, W, xu, Pu, xp, Pp)

    # 3. the objective: the supremum (5), the largest predicted trace, or the centroid (6)
    x_o = np.zeros(3)
    Aw = np.zeros((3, 3))
    if supremum:
        s, best = 0, -np.inf
        for i in range(n):
            tr = Pp[i, 0, 0] + Pp[i, 1, 1] + Pp[i, 2, 2]
            if tr > best:
                s, best = i, tr
        x_o[:] = xp[s, :3]
        Aw[:, :] = Pp[s, :3, :3]
    else:
        for i in range(n):
            x_o += xp[i, :3]
            Aw += Pp[i, :3, :3]
        x_o /= n
        Aw /= n
    p_start = np.array(_rt(R, x_o[0] - r[0], x_o[1] - r[1], x_o[2] - r[2]))

    # 4. the next best view (the world prior seen through R)
    none = (r.copy(), R.copy(), 0, 0, 0, dt0, np.nan, np.nan, np.nan, 0.0)  # a frame without a flow
    if not p_start[2] > 0:  # the objective behind the camera: the package's input check refuses it
        return xp, Pp, p_start, 0, np.nan, _NBV_FAILED, none
    view, nbv_steps, ok = _next_best_view(cam, Aw, R, p_start, L, nbv_tol, max_steps)
    if not ok:
        return xp, Pp, view, nbv_steps, np.nan, _NBV_FAILED, none

    # 5. the realization set-up: predicted targets in view at the current pose, the safety margin
    keep = np.empty(n, np.bool_)
    s_min, lam = np.inf, -np.inf
    f, b, w, _ = cam
    for i in range(n):
        qx, qy, qz = _rt(R, xp[i, 0] - r[0], xp[i, 1] - r[1], xp[i, 2] - r[2])
        sl = min(min((w * qz - b * f) / (2 * f) - abs(qx), w * qz / (2 * f) - abs(qy)), qz - b * f / w)
        keep[i] = sl > 0
        if keep[i]:
            s_min = min(s_min, sl)
            lam = max(lam, _max_eig_sym3(Pp[i, :3, :3]))
    if not keep.any():
        return xp, Pp, view, nbv_steps, np.nan, _NO_TARGET, none
    margin = min(margin_sigmas * math.sqrt(max(lam, 0.0)) + margin_floor, 0.5 * s_min)
    Xk = np.empty((keep.sum(), 3))
    j = 0
    for i in range(n):
        if keep[i]:
            Xk[j, :] = xp[i, :3]
            j += 1

    # 6. the barrier flow up to the frame's travel limit
    res = _flow(cam, Xk, view, x_o, r, R, rho, K, margin, margin, L, turn_max, stops, dt0)
    # success as Realization.success: a feasible end (FlowEnd.feasible) reached by a normal stop
    r1, R1, code, psi_hat, m_end = res[0], res[1], res[2], res[7], res[8]
    finite = math.isfinite(psi_hat) and np.isfinite(r1).all() and np.isfinite(R1).all()
    success = m_end > margin and finite and code != 4
    return xp, Pp, view, nbv_steps, margin, code if success else -code, res


# --------------------------------------------------------------------------------- Python side
@dataclass
class NumbaFrameResult:
    """One frame of :func:`numba_frame`: the next state and what the stages found.

    ``position``, ``rotation``, ``dt``: the camera pose and the flow's Δt for the next frame (the
    saved state's own when the flow did not succeed, as in the loop); ``predicted``: the filters
    ``(x (n, 9), P (n, 9, 9))`` predicted to the next frame; ``view``: the relative next best view;
    ``nbv_steps``: its RK4 steps; ``margin``: the realization's safety margin (m); ``status``: the
    flow's (``Realization.status`` words) or ``"nbv_failed"``, ``"no_target_in_view"``; ``success``:
    as ``Realization.success``; ``iterations``, ``accepted``: the flow's steps; ``psi``, ``psi_hat``,
    ``min_fov_margin``, ``path_length``: at the flow's end; ``seconds``: the kernel call."""

    position: np.ndarray
    rotation: np.ndarray
    dt: float | None
    predicted: tuple
    view: np.ndarray
    nbv_steps: int
    margin: float
    status: str
    success: bool
    iterations: int
    accepted: int
    psi: float
    psi_hat: float
    min_fov_margin: float
    path_length: float
    seconds: float


class NumbaFrame:
    """The constants of a scenario's frame, packed once for the kernel: camera, motion model, the
    planner's ρ, K, criterion and margin rule, the flow's stop vector and the NBV tolerance.

    Parameters
    ----------
    scn : Scenario
        The scenario (camera, motion model, travel and turn limits, ``planner_options``).
    objective : {"supremum", "centroid"}
    flow : FlowOptions
        The frame's flow options (the bench's ``LOOP.flow``).
    nbv_tol : float
        The relative next best view's tolerance (the bench's ``LOOP.nbv_tol``).
    """

    def __init__(self, scn, objective: str, flow: FlowOptions, nbv_tol: float):
        if numba is None:
            raise ImportError("the Numba frame peer needs numba (pip install numba)")
        o = scn.planner_options
        if getattr(o, "criterion", "trace") != "trace" or getattr(o, "belief", "stereo") != "stereo":
            raise NotImplementedError("the Numba peer writes out the trace criterion with the stereo belief only")
        if objective not in ("supremum", "centroid"):
            raise ValueError(f"unknown objective {objective!r}")
        cam, model = scn.camera, scn.motion_model
        self.cam = (float(cam.focal), float(cam.baseline), float(cam.width), float(cam.pixel_sigma))
        self.F1 = np.ascontiguousarray(model.F[::3, ::3])  # F = F₁ ⊗ I₃
        self.W = np.ascontiguousarray(model.W)
        self.supremum = objective == "supremum"
        self.L = float(scn.max_travel)
        # the composed frame calls realize_flow(spec, flow, max_travel=L): the turn cap is the options'
        turn = flow.max_turn
        self.turn = NO_LIMIT if (turn is None or not turn < NO_LIMIT) else float(turn)
        self.nbv_tol = float(nbv_tol)
        self.margin_sigmas, self.margin_floor = float(scn.margin_sigmas), float(scn.margin_floor)
        self.rho, self.gain = float(o.rho), float(o.gain)
        self.flow = flow
        self.stops = np.array(flow.stop_vector(), float)

    def __call__(self, state, X_true) -> NumbaFrameResult:
        """One frame from a saved state.

        Parameters
        ----------
        state : tuple
            ``(r, R, predicted filters, flow Δt or None)``, as saved by :func:`mnbv_opt.bench.frame._frame_states`.
        X_true : ndarray
            (n, 3) the true targets of that frame.

        Returns
        -------
        NumbaFrameResult
            Its ``(position, rotation, predicted, dt)`` is the next frame's state.
        """
        r, R, pred, dt_flow = state
        dt0 = self.flow.dt0 if dt_flow is None else max(dt_flow, self.flow.dt0)
        args = (self.cam, np.ascontiguousarray(r, float), np.ascontiguousarray(R, float),
                np.ascontiguousarray(pred.x), np.ascontiguousarray(pred.P), np.ascontiguousarray(X_true, float),
                self.F1, self.W, self.supremum, self.L, self.nbv_tol, MAX_STEPS, self.margin_sigmas,
                self.margin_floor, self.rho, self.gain, self.turn, self.stops, dt0)
        t0 = time.perf_counter()
        xp, Pp, view, nbv_steps, margin, code, flow = _frame(*args)
        seconds = time.perf_counter() - t0
        r1, R1, fcode, its, acc, dt, psi, psi_hat, m_end, path = flow
        success = code > 0
        if code == _NBV_FAILED or code == _NO_TARGET:
            status = "nbv_failed" if code == _NBV_FAILED else "no_target_in_view"
        else:
            status = STATUS[int(fcode)]
        if success:
            pos, rot, dt_next = r1, R1, float(dt)
        else:  # the loop keeps the pose and the last Δt
            pos, rot, dt_next = np.array(r, float), np.array(R, float), dt_flow
        return NumbaFrameResult(position=pos, rotation=rot, dt=dt_next, predicted=(xp, Pp), view=view,
                                nbv_steps=int(nbv_steps), margin=float(margin), status=status, success=success,
                                iterations=int(its), accepted=int(acc), psi=float(psi), psi_hat=float(psi_hat),
                                min_fov_margin=float(m_end), path_length=float(path), seconds=seconds)


def numba_realize_flow(spec, options: FlowOptions | None = None, **overrides) -> dict:
    """The barrier flow of one instance by the flow kernel alone; mirrors
    :func:`mnbv_opt.realize.flow.realize_flow` (for checking the kernel on single instances).

    Parameters
    ----------
    spec : RealizationSpec
        The instance (a start inside its margin).
    options : FlowOptions, optional
        Default :data:`mnbv_opt.realize.flow.DEFAULT_OPTIONS` (the balance and stall stops on).
    **overrides
        Fields of :class:`~mnbv_opt.realize.options.FlowOptions` changed for this call.

    Returns
    -------
    dict
        ``position``, ``rotation``, ``status`` (``Realization.status``'s words), ``iterations``,
        ``accepted``, ``dt``, ``psi``, ``psi_hat``, ``min_fov_margin``, ``path_length``.
    """
    if numba is None:
        raise ImportError("the Numba frame peer needs numba (pip install numba)")
    from mnbv_opt.realize.flow import DEFAULT_OPTIONS

    o = (DEFAULT_OPTIONS if options is None else options).with_(**overrides)
    cam = spec.camera
    c = (float(cam.focal), float(cam.baseline), float(cam.width), float(cam.pixel_sigma))
    travel = NO_LIMIT if o.max_travel is None else float(o.max_travel)
    turn = NO_LIMIT if o.max_turn is None else float(o.max_turn)
    spec.check_start()
    r, R, code, its, acc, dt, psi, psi_hat, m, path = _flow(
        c, np.ascontiguousarray(spec.targets), spec.view, spec.objective, spec.position,
        np.ascontiguousarray(spec.rotation), spec.rho, spec.gain, spec.margin, spec.margin, travel, turn,
        np.array(o.stop_vector(), float), float(o.dt0))
    return {"position": r, "rotation": R, "status": STATUS[int(code)], "iterations": int(its), "accepted": int(acc),
            "dt": float(dt), "psi": float(psi), "psi_hat": float(psi_hat), "min_fov_margin": float(m),
            "path_length": float(path)}


def numba_frame(scn, objective: str, state, X_true, flow: FlowOptions | None = None,
                nbv_tol: float | None = None) -> NumbaFrameResult:
    """One frame of the hybrid loop from a saved state in Numba (see the module docstring).

    Parameters
    ----------
    scn : Scenario
        The scenario.
    objective : {"supremum", "centroid"}
    state : tuple
        ``(r, R, predicted filters, flow Δt or None)``, as saved by :func:`mnbv_opt.bench.frame._frame_states`.
    X_true : ndarray
        (n, 3) the true targets of that frame.
    flow : FlowOptions, optional
        Default the frame bench's, ``mnbv_opt.bench.suite.LOOP.flow``.
    nbv_tol : float, optional
        Default ``LOOP.nbv_tol``.

    Returns
    -------
    NumbaFrameResult

    Raises
    ------
    ImportError
        Without numba. For repeated calls build a :class:`NumbaFrame` once.
    """
    from mnbv_opt.bench.suite import LOOP

    return NumbaFrame(scn, objective, LOOP.flow if flow is None else flow,
                      LOOP.nbv_tol if nbv_tol is None else nbv_tol)(state, X_true)


__all__ = ["numba_frame", "numba_realize_flow", "NumbaFrame", "NumbaFrameResult", "numba_available", "SKIP_REASON"]
