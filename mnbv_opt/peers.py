"""Peers for the benchmarks: what a researcher would write by hand in NumPy/SciPy.

These are plain-Python implementations of the same formulas and the same step control as the
package's compiled hot path; :mod:`mnbv_opt.bench` times them side by side, and the tests check
that they reach the same answers (an independent computation of the same method).

- :func:`numpy_next_best_view`: Proposition 3.1's gradient with the closed-form ∂Σ/∂p, RK4 on the
  arclength flow with the same step doubling as :class:`mnbv_opt.relative.NBVPlanner`;
- :func:`numpy_realize_flow`: the paper's analytic gradients (21)-(25), ``scipy.linalg.expm`` for
  the rotation, and the integrator and step control of :func:`mnbv_opt.realize_flow.realize_flow`
  (linearly implicit Euler with ψ's Jacobian, local error control; accept iff ψ̂ decreases, every
  signed slack of (14) exceeds the margin and the step is accurate; travel cap; the same stops);
- :func:`pymanopt_realize`: pymanopt's steepest descent on ψ̂ over
  ``Product([Euclidean(3), SpecialOrthogonalGroup(3)])`` (optional: needs ``pymanopt``).
"""

from __future__ import annotations

import math
import time

import numpy as np
from scipy.linalg import expm

from mnbv_opt import realize_flow as rf
from mnbv_opt.camera import StereoCamera
from mnbv_opt.realization import Realization, RealizationSpec
from mnbv_opt.relative import GRAD_RTOL, NBVResult, sigma_and_derivatives


# ----------------------------------------------------------------------------- next best view
def _h_and_grad(camera: StereoCamera, A: np.ndarray, p: np.ndarray):
    S, dS = sigma_and_derivatives(camera, p)
    Si = np.linalg.inv(S)
    Xi = np.linalg.inv(np.linalg.inv(A) + Si)
    G = Si @ Xi @ Xi @ Si
    return float(np.trace(Xi)), np.array([np.sum(G * dSj.T) for dSj in dS])


def _rk4_path(camera, A, p0, L, steps, eps):
    def rhs(p):
        _, g = _h_and_grad(camera, A, p)
        gn = float(np.linalg.norm(g))
        return -g / (gn + eps), gn / (gn + eps)

    ds = L / steps
    p, length = p0.copy(), 0.0
    for _ in range(steps):
        k1, l1 = rhs(p)
        k2, l2 = rhs(p + ds / 2 * k1)
        k3, l3 = rhs(p + ds / 2 * k2)
        k4, l4 = rhs(p + ds * k3)
        p = p + ds / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        length += ds / 6 * (l1 + 2 * l2 + 2 * l3 + l4)
    return p, length


def numpy_next_best_view(camera: StereoCamera, A_rel, p0, L: float, tol: float = 1e-7, max_steps: int = 4096) -> NBVResult:
    """The trace criterion's next best view in NumPy (camera-frame prior ``A_rel``)."""
    A_rel = np.asarray(A_rel, float)
    p0 = np.asarray(p0, float)
    h0, g0 = _h_and_grad(camera, A_rel, p0)
    gn = float(np.linalg.norm(g0))
    eps = GRAD_RTOL * abs(h0)
    if gn <= eps or L == 0:
        return NBVResult(p0.copy(), p0.copy(), h0, h0, 0.0, 0, gn, 0.0, "trace")
    # the same step control as NBVPlanner.solve: N = 4 and 8, then the count the N⁻⁴ model asks for
    steps = 8
    prev, _ = _rk4_path(camera, A_rel, p0, L, 4, eps)
    cur, length = _rk4_path(camera, A_rel, p0, L, 8, eps)
    err = float(np.linalg.norm(cur - prev)) / 15.0
    while err > tol and steps < max_steps:
        want = steps * (err / tol) ** 0.25 * 1.2
        new = min(max_steps, max(2 * steps, 1 << math.ceil(math.log2(want))))
        nxt, length = _rk4_path(camera, A_rel, p0, L, new, eps)
        err = float(np.linalg.norm(nxt - cur)) / ((new / steps) ** 4 - 1.0)
        cur, steps = nxt, new
    h_end, _ = _h_and_grad(camera, A_rel, cur)
    return NBVResult(cur, p0.copy(), h0, h_end, min(length, L), steps, gn, err, "trace")


# ------------------------------------------------------------------------------ barrier flow
def _barrier_state(spec: RealizationSpec, r, R):
    """ψ̂, ψ, the smallest signed slack and the analytic gradients at (r, R)."""
    e = R @ spec.view - spec.objective + r
    psi = float(e @ e)
    Q = (spec.targets - r) @ R
    margin = float(spec.camera.fov_slacks(Q).min())
    phi = spec.camera.fov_margins(Q)
    psi_hat = psi + spec.rho / spec.n * float(np.sum(1.0 / phi))
    g_r, g_R = rf.barrier_gradient_analytic(spec, r, R)
    return psi_hat, psi, margin, g_r, g_R


def _skew(w) -> np.ndarray:
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def _vee(S) -> np.ndarray:
    return np.array([S[2, 1], S[0, 2], S[1, 0]])


def _psi_field(spec: RealizationSpec, r, R):
    """ψ's gradients (21) at (r, R): ``(∇_r ψ, w_ψ)`` with ``∇_R ψ = skew(w_ψ)``, and ``u``."""
    d = r - spec.objective
    u = R.T @ d
    return 2 * (R @ spec.view + d), np.cross(spec.view, u), u


def _w_solve(spec: RealizationSpec, r, R, h, G):
    """``-h (I + h J_ψ)⁻¹ G`` with the 6x6 Jacobian of ψ's field written out (21) and a generic
    dense solve (the compiled flow reduces it to a Sherman-Morrison formula)."""
    K, p = spec.gain, spec.view
    _, _, u = _psi_field(spec, r, R)
    P = _skew(p)
    J = np.block([[2 * K * np.eye(3), -2 * K * R @ P], [P @ R.T, P @ _skew(u)]])
    return np.linalg.solve(np.eye(6) + h * J, -h * G)


def _balance(spec: RealizationSpec, r, R, g_r, w) -> float:
    g_psi, w_psi, _ = _psi_field(spec, r, R)
    K = spec.gain
    den = K * (g_psi @ g_psi) + 2 * (w_psi @ w_psi)
    if not (den > 0 and g_r @ g_r <= rf.BALANCE_PULL**2 * (g_psi @ g_psi)):
        return math.inf
    return abs(K * (g_psi @ g_r) + 2 * (w_psi @ w)) / den


def numpy_realize_flow(
    spec: RealizationSpec,
    *,
    max_travel: float | None = None,
    max_iter: int = rf.MAX_ITER,
    grad_tol: float = rf.GRAD_TOL,
    psi_tol: float = rf.PSI_TOL,
    view_tol: float = 0.0,
    stall_steps: int = rf.STALL_STEPS,
    stall_rtol: float = rf.STALL_RTOL,
    stall_hat_rtol: float = rf.STALL_HAT_RTOL,
    balance_tol: float = rf.BALANCE_TOL,
    step_tol: float = rf.STEP_TOL,
    dt0: float | None = None,
) -> Realization:
    """The barrier flow (20) step by step in NumPy/SciPy with the step control of the compiled flow:
    the linearly implicit Euler step with ψ's Jacobian (6x6 ``numpy.linalg.solve``), its local error
    estimate, ``scipy.linalg.expm`` for the rotation, the same acceptance, Δt control and stops."""
    t0 = time.perf_counter()
    spec.check_start()
    K, p_len2 = spec.gain, float(spec.view @ spec.view)
    travel = math.inf if max_travel is None else float(max_travel)
    r, R = spec.position.copy(), spec.rotation.copy()
    dt = rf.DT0 if dt0 is None else float(dt0)
    f, psi, margin, g_r, g_R = _barrier_state(spec, r, R)
    path, it, acc, status = 0.0, 0, 0, ""
    psi_ref, stall = psi, 0
    held = int(_balance(spec, r, R, g_r, _vee(g_R)) < balance_tol)  # accepted steps in a row with the barrier holding ψ
    while True:
        gn = math.sqrt(g_r @ g_r + np.sum(g_R * g_R))
        if (gn < grad_tol or psi < view_tol or (balance_tol > 0 and held >= rf.BALANCE_STEPS)
                or (stall_steps > 0 and stall >= stall_steps)):
            status = "converged"
            break
        if it >= max_iter:
            status = "max_iter"
            break
        remaining = travel - path
        if remaining <= 0:
            status = "travel_limit"
            break
        w = _vee(g_R)
        G = np.concatenate([K * g_r, w])
        d = _w_solve(spec, r, R, dt, G)
        len_r = float(np.linalg.norm(d[:3]))
        capped = len_r > remaining
        scale = remaining / max(len_r, 1e-300) if capped else 1.0
        dt_eff = scale * dt
        r_c = r + scale * d[:3]
        R_c = R @ expm(_skew(scale * d[3:]))
        it += 1
        f_c, psi_c, m_c, g_rc, g_Rc = _barrier_state(spec, r_c, R_c)
        w_c = _vee(g_Rc)
        e = _w_solve(spec, r, R, dt, np.concatenate([K * g_rc, w_c]) - G)
        err = 0.5 * math.sqrt(e[:3] @ e[:3] + p_len2 * (e[3:] @ e[3:]))
        ok_err = step_tol <= 0 or err <= step_tol
        fac = rf.GROW if step_tol <= 0 else min(rf.GROW, max(rf.SHRINK, 0.9 * math.sqrt(step_tol / max(err, 1e-300))))
        dec = f - f_c
        if m_c > spec.margin and dec > 0 and ok_err:
            acc += 1
            path += float(np.linalg.norm(r_c - r))
            # as the compiled step: progress (ψ down by stall_rtol or ψ̂ at a rate above stall_hat_rtol)
            hat_settled = dec <= rf.BALANCE_HAT_RTOL * abs(f) * dt_eff
            if psi_c < psi_ref * (1 - stall_rtol) or dec > stall_hat_rtol * abs(f) * dt_eff:
                psi_ref, stall = psi_c, 0
            else:
                stall += 1
            r, R, f, psi, margin, g_r, g_R = r_c, R_c, f_c, psi_c, m_c, g_rc, g_Rc
            held = held + 1 if (_balance(spec, r, R, g_r, w_c) < balance_tol and hat_settled) else 0
            if capped:
                status = "travel_limit"
                break
            dt = min(fac * dt, rf.DT_MAX)
            if dec < psi_tol:
                status = "converged"
                break
        else:
            pred_next = rf.SHRINK * dt_eff * (K * float(g_r @ g_r) + float(np.sum(g_R * g_R)))
            dt = (rf.SHRINK if ok_err else min(fac, 0.9)) * dt
            if pred_next < psi_tol:
                status = "converged"
                break
    return Realization(
        method="numpy-flow", status=status, success=margin > spec.margin, position=r, rotation=R,
        psi=psi, psi_hat=f, min_fov_margin=margin, iterations=it, seconds=time.perf_counter() - t0,
        extra={"path_length": path, "accepted": acc},
    )


# ------------------------------------------------------------------------------------ pymanopt
class _CostReached(Exception):
    pass


def pymanopt_realize(spec: RealizationSpec, *, max_iterations: int = 2000, min_gradient_norm: float = 1e-10,
                     cost_target: float | None = None):
    """Steepest descent on ψ̂ (19) over R³ × SO(3) with pymanopt (None when pymanopt is missing).

    The cost is +inf outside the signed field-of-view set (14), which pymanopt's backtracking line
    search treats as a failed trial; the Euclidean gradient of ψ̂ w.r.t. the entries of R is
    ``2 e p_oᵀ + (ρ/n) Σᵢ (x̂ᵢ - r) aᵢᵀ`` with ``aᵢ = ∂(Σⱼ 1/φᵢⱼ)/∂qᵢ`` (the chain rule (22)).

    ``cost_target``: stop at the first evaluated pose with ``ψ̂ <= cost_target`` (status
    ``"cost_target reached"``; the benchmarks give it the barrier flow's final ψ̂, so both reach the
    same value); ``extra["cost_evaluations"]`` counts the cost evaluations either way."""
    try:
        import pymanopt
        from pymanopt.manifolds import Euclidean, Product, SpecialOrthogonalGroup
        from pymanopt.optimizers import SteepestDescent
    except ImportError:
        return None
    cam = spec.camera
    w, b, f = cam.width, cam.baseline, cam.focal
    manifold = Product([Euclidean(3), SpecialOrthogonalGroup(3)])
    c = spec.rho / spec.n

    def parts(r, R):
        e = R @ spec.view - spec.objective + r
        Q = (spec.targets - r) @ R
        x, y, z = Q.T
        hx, hy = (w * z - b * f) / (2 * f), w * z / (2 * f)
        phi1, phi2, phi3 = hx**2 - x**2, hy**2 - y**2, z**2 - (b * f / w) ** 2
        return e, Q, x, y, z, hx, hy, phi1, phi2, phi3

    evaluations = [0]
    reached: list = []

    @pymanopt.function.numpy(manifold)
    def cost(r, R):
        evaluations[0] += 1
        e, Q, *_ = parts(r, R)
        if cam.fov_slacks(Q).min() <= spec.margin:
            return np.inf
        phi = cam.fov_margins(Q)
        value = float(e @ e) + c * float(np.sum(1.0 / phi))
        if cost_target is not None and value <= cost_target:
            reached.append((np.array(r), np.array(R), value))
            raise _CostReached
        return value

    @pymanopt.function.numpy(manifold)
    def egrad(r, R):
        e, Q, x, y, z, hx, hy, phi1, phi2, phi3 = parts(r, R)
        A = np.column_stack([
            2 * x / phi1**2,
            2 * y / phi2**2,
            -(w * hx / f) / phi1**2 - (w * hy / f) / phi2**2 - 2 * z / phi3**2,
        ])
        g_r = 2 * e - c * (R @ A.sum(axis=0))
        g_R = 2 * np.outer(e, spec.view) + c * (spec.targets - r).T @ A
        return g_r, g_R

    t0 = time.perf_counter()
    spec.check_start()
    problem = pymanopt.Problem(manifold, cost, euclidean_gradient=egrad)
    opt = SteepestDescent(max_iterations=max_iterations, min_gradient_norm=min_gradient_norm, verbosity=0)
    try:
        res = opt.run(problem, initial_point=[spec.position.copy(), spec.rotation.copy()])
        r, R = res.point
        status, psi_hat, iterations = str(res.stopping_criterion), float(res.cost), int(res.iterations)
    except _CostReached:
        r, R, psi_hat = reached[0]
        status, iterations = "cost_target reached", -1  # pymanopt does not report iterations mid-run
    seconds = time.perf_counter() - t0
    _, Q, *_ = parts(r, R)
    e = R @ spec.view - spec.objective + r
    margin = float(cam.fov_slacks(Q).min())
    return Realization(
        method="pymanopt", status=status, success=margin > spec.margin,
        position=np.asarray(r), rotation=np.asarray(R), psi=float(e @ e), psi_hat=psi_hat,
        min_fov_margin=margin, iterations=iterations, seconds=seconds,
        extra={"cost_evaluations": evaluations[0]},
    )
