"""The compiled kernels of the receding-horizon planner's SQP (:mod:`mnbv_opt.planners.horizon_sqp`)
and the numpy half of its derivatives.

:func:`build_chain_kernel` runs one target's Kalman chain along the N poses and returns the pieces of
its exact derivatives in closed form (the first-order sensitivities ψ, the coupling factors Ẽ and Z,
the observation covariances' pose derivatives); :func:`objective_hessian` assembles the Hessian from
them. The small kernels give each frame's local curvature (:func:`build_local_hessian_kernel`), the
field-of-view rows (:func:`build_fov_kernel`) and the limits between consecutive poses
(:func:`build_limit_kernel`), each with its exact derivatives at ξ = 0. All are compiled and cached
(:func:`kernels`). The maths: the module docstring of :mod:`mnbv_opt.planners.horizon_sqp` and
docs/planners.md.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import casadi as ca
import numpy as np

from mnbv_opt.compiled import NLP_CFLAGS, NLP_CFLAGS_QUICK, Buffered, compiled
from mnbv_opt.model.camera import StereoCamera
from mnbv_opt.model.filter import MotionModel
from mnbv_opt.model.posterior import sx_kalman_gain_update, sx_observation_covariance
from mnbv_opt.model.symbolic import sx_criterion, sx_fov_linear, sx_skew


def _local_rotation(R, w):
    """``R Exp(w)`` to second order in w (``I + K + K²/2``): the derivatives at w = 0 up to the
    second are those of the exact map, which is all the kernels evaluate."""
    K = sx_skew(w)
    return ca.mtimes(R, ca.SX.eye(3) + K + 0.5 * ca.mtimes(K, K))


def build_chain_kernel(cam: StereoCamera, criterion: str, model: MotionModel, steps: int) -> ca.Function:
    """One target's Kalman chain over the N frames of the horizon, with its closed-form derivatives.

    Inputs: ``z`` (9), ``U`` (81) the prediction ``ẑ_{k+1|k}``, ``U_{k+1|k}`` (column-major); ``r``
    (3 x N), ``R`` (9 x N) the poses; ``w`` (N) the weights ω_j of the criteria in the Lagrangian.

    With ``A_m = (I - K_m H) F`` and ``ψ_ml = A_m ⋯ A_{l+1} K_l`` (9x3; ψ_ll = K_l, forward recursion
    ``ψ_ml = A_m ψ_{m-1,l}``), everything the derivatives need is a piece of ψ (docs/planners.md):
    ``B_jl = H ψ_jl`` (the first-order sensitivities), ``Q_ml = ψ_ml`` and ``E_ml = F[:3] ψ_{m-1,l}``
    (the coupling's second-order term). Outputs: ``h`` (N) the criteria; ``Jh`` (N x 6N) their gradients
    in the pose perturbations ``ξ_l = (δr_l, δθ_l)``; ``W`` (9 x N) ``W_l = Σ_j ω_j M_jl``,
    ``M_jl = B_jlᵀ G_j B_jl``; ``x`` (3 x N) the predicted positions; ``psi`` (27 x N²) and ``Et``
    (9 x N²) ψ_ml and ``Ẽ_ml = E_mlᵀ L_m⁻ᵀ`` (``Ẽ_mm = -L_m⁻ᵀ``, ``L_m L_mᵀ = H U_m⁻ Hᵀ + S_m``) at
    column ``m N + l`` (zero for l > m); ``Z`` (81 x N) ``Z_m = Σ_{j>=m} ω_j Φ_jmᵀ Hᵀ G_j H Φ_jm``;
    ``dS`` (54 x N) the observation covariances' derivatives in ξ_l; ``Hh`` (81 x N) the criterion's
    Hessian in P_j (zero for the trace).
    """
    F, Wq = ca.sparsify(ca.DM(model.F)), ca.sparsify(ca.DM(model.W))  # (Kronecker products with I₃: mostly zeros)
    N = steps
    z0, Uv = ca.SX.sym("z", 9), ca.SX.sym("U", 81)
    r, Rv, w = ca.SX.sym("r", 3, N), ca.SX.sym("R", 9, N), ca.SX.sym("w", N)
    xi = ca.SX.sym("xi", 6)
    P = ca.SX.sym("P", 3, 3)
    hP = sx_criterion(P, criterion)
    HhP, gP = ca.hessian(hP, ca.vec(P))
    crit = ca.Function("crit", [P], [hP, ca.reshape(gP, 3, 3), HhP])
    xs, rs, Rs = ca.SX.sym("x", 3), ca.SX.sym("rs", 3), ca.SX.sym("Rs", 3, 3)
    Sxi = ca.vec(sx_observation_covariance(cam, xs, rs + xi[:3], _local_rotation(Rs, xi[3:])))
    obs = ca.Function("obs", [xs, rs, Rs, xi], [Sxi, ca.jacobian(Sxi, xi)])
    zero = ca.DM.zeros(6)
    z, U = z0, ca.reshape(Uv, 9, 9)
    K, A, G, Hh, dS, Lt, X, h = [], [], [], [], [], [], [], []
    for j in range(N):
        if j:
            z = ca.mtimes(F, z)
            U = ca.mtimes([F, U, F.T]) + Wq
        X.append(z[:3])
        Sv, dSj = obs(z[:3], r[:, j], ca.reshape(Rv[:, j], 3, 3), zero)
        S = ca.reshape(Sv, 3, 3)
        Nj = U[:3, :3] + S
        Lt.append(ca.inv(_chol3((Nj + Nj.T) / 2)).T)
        U, Kj = sx_kalman_gain_update(U, S)
        K.append(Kj)
        A.append(F - ca.mtimes(Kj, F[:3, :]))
        hj, Gj, Hj = crit(U[:3, :3])
        h.append(hj)
        G.append(Gj)
        Hh.append(Hj)
        dS.append(dSj)
    psi = {}
    for m in range(N):
        psi[m, m] = K[m]
        for l in range(m):
            psi[m, l] = ca.mtimes(A[m], psi[m - 1, l])
    Jh = ca.SX.zeros(N, 6 * N)
    Wl = [ca.SX.zeros(3, 3) for _ in range(N)]
    for j in range(N):
        for l in range(j + 1):
            B = psi[j, l][:3, :]
            M = ca.mtimes([B.T, G[j], B])
            Jh[j, 6 * l: 6 * l + 6] = ca.mtimes(ca.vec(M).T, dS[l])
            Wl[l] = Wl[l] + w[j] * M
    z27, z9 = ca.SX.zeros(27, 1), ca.SX.zeros(9, 1)
    psi_out, et_out = [], []
    for m in range(N):
        for l in range(N):
            if l > m:
                psi_out.append(z27)
                et_out.append(z9)
            else:
                psi_out.append(ca.vec(psi[m, l]))
                Et = -Lt[m] if l == m else ca.mtimes(ca.mtimes(F[:3, :], psi[m - 1, l]).T, Lt[m])
                et_out.append(ca.vec(Et))
    Z = [None] * N
    Hm = ca.horzcat(ca.SX.eye(3), ca.SX.zeros(3, 6))
    for m in range(N - 1, -1, -1):
        Z[m] = w[m] * ca.mtimes([Hm.T, G[m], Hm])
        if m < N - 1:
            Z[m] = Z[m] + ca.mtimes([A[m + 1].T, Z[m + 1], A[m + 1]])
    out = [ca.vertcat(*h), Jh, ca.horzcat(*[ca.vec(v) for v in Wl]), ca.horzcat(*X), ca.horzcat(*psi_out),
           ca.horzcat(*et_out), ca.horzcat(*[ca.vec(v) for v in Z]), ca.horzcat(*[ca.vec(v) for v in dS]),
           ca.horzcat(*[ca.vec(v) for v in Hh])]
    return ca.Function(f"horizon_chain_{criterion}_{N}", [z0, Uv, r, Rv, w], [ca.densify(e) for e in out],
                       ["z", "U", "r", "R", "w"], ["h", "Jh", "W", "x", "psi", "Et", "Z", "dS", "Hh"])


def build_chain_values_kernel(cam: StereoCamera, criterion: str, model: MotionModel, steps: int) -> ca.Function:
    """The criteria ``h`` (N) of one target's chain along the poses alone (:func:`build_chain_kernel`'s
    first output, same inputs but the weights): the line search's trial points need nothing else."""
    F, Wq = ca.sparsify(ca.DM(model.F)), ca.sparsify(ca.DM(model.W))
    z0, Uv = ca.SX.sym("z", 9), ca.SX.sym("U", 81)
    r, Rv = ca.SX.sym("r", 3, steps), ca.SX.sym("R", 9, steps)
    z, U, h = z0, ca.reshape(Uv, 9, 9), []
    for j in range(steps):
        if j:
            z = ca.mtimes(F, z)
            U = ca.mtimes([F, U, F.T]) + Wq
        S = sx_observation_covariance(cam, z[:3], r[:, j], ca.reshape(Rv[:, j], 3, 3))
        U = sx_kalman_gain_update(U, S)[0]
        h.append(sx_criterion(U[:3, :3], criterion))
    return ca.Function(f"horizon_chain_values_{criterion}_{steps}", [z0, Uv, r, Rv], [ca.densify(ca.vertcat(*h))],
                       ["z", "U", "r", "R"], ["h"])


def build_local_hessian_kernel(cam: StereoCamera) -> ca.Function:
    """``(r, R, x, W) -> ∇²_ξ ⟨W, S(ξ)⟩`` (6x6) at ξ = 0, ``S(ξ)`` the observation covariance of x from
    the perturbed pose ``(r + δr, R Exp(δθ))``: the Hessian's part that is local to a frame."""
    xi = ca.SX.sym("xi", 6)
    r, Rv, x, W = ca.SX.sym("r", 3), ca.SX.sym("R", 9), ca.SX.sym("x", 3), ca.SX.sym("W", 3, 3)
    S = sx_observation_covariance(cam, x, r + xi[:3], _local_rotation(ca.reshape(Rv, 3, 3), xi[3:]))
    Hb = ca.substitute(ca.hessian(ca.dot(ca.vec(W), ca.vec(S)), xi)[0], xi, ca.DM.zeros(6))
    return ca.Function("horizon_local_hessian", [r, Rv, x, W], [ca.densify(Hb)], ["r", "R", "x", "W"], ["H"])


def _chol3(A):
    """The lower Cholesky factor of a 3x3 SPD SX matrix (closed form)."""
    l11 = ca.sqrt(A[0, 0])
    l21, l31 = A[1, 0] / l11, A[2, 0] / l11
    l22 = ca.sqrt(A[1, 1] - l21 * l21)
    l32 = (A[2, 1] - l31 * l21) / l22
    l33 = ca.sqrt(A[2, 2] - l31 * l31 - l32 * l32)
    z = 0
    return ca.vertcat(ca.horzcat(l11, z, z), ca.horzcat(l21, l22, z), ca.horzcat(l31, l32, l33))


def build_fov_kernel(cam: StereoCamera) -> ca.Function:
    """One target at one frame: ``(r, R, x, mu, m) -> (g (5), J (5x6), H (6x6))``, g the five
    field-of-view rows minus m at the perturbed pose, J and ``H = ∇²(muᵀ g)`` at ξ = 0."""
    xi = ca.SX.sym("xi", 6)
    r, R, x, mu, m = ca.SX.sym("r", 3), ca.SX.sym("R", 3, 3), ca.SX.sym("x", 3), ca.SX.sym("mu", 5), ca.SX.sym("m")
    p = ca.mtimes(_local_rotation(R, xi[3:]).T, x - r - xi[:3])
    g = sx_fov_linear(cam, p) - m
    F = ca.Function("fov", [xi, r, R, x, mu, m], [g, ca.jacobian(g, xi), ca.hessian(ca.dot(mu, g), xi)[0]])
    out = F(ca.DM.zeros(6), r, R, x, mu, m)
    return ca.Function("horizon_fov", [r, R, x, mu, m], [ca.densify(e) for e in out])


def build_limit_kernel() -> ca.Function:
    """Consecutive poses: ``(r0, R0, r, R, lam, a, b) -> (g (2), J (2x12), H (12x12))`` with
    ``g = (a ‖r - r0‖², b (3 - tr(R0ᵀ R)))`` at the perturbed poses (ξ0 first, then ξ), J and
    ``H = ∇²(lamᵀ g)`` at ξ = 0."""
    xi = ca.SX.sym("xi", 12)
    r0, R0, r, R = ca.SX.sym("r0", 3), ca.SX.sym("R0", 3, 3), ca.SX.sym("r", 3), ca.SX.sym("R", 3, 3)
    lam, a, b = ca.SX.sym("lam", 2), ca.SX.sym("a"), ca.SX.sym("b")
    d = r + xi[6:9] - r0 - xi[:3]
    Q = ca.mtimes(_local_rotation(R0, xi[3:6]).T, _local_rotation(R, xi[9:]))
    g = ca.vertcat(a * ca.dot(d, d), b * (3 - ca.trace(Q)))
    F = ca.Function("lim", [xi, r0, R0, r, R, lam, a, b], [g, ca.jacobian(g, xi), ca.hessian(ca.dot(lam, g), xi)[0]])
    out = F(ca.DM.zeros(12), r0, R0, r, R, lam, a, b)
    return ca.Function("horizon_limits", [r0, R0, r, R, lam, a, b], [ca.densify(e) for e in out])


@dataclass
class Kernels:
    chain: ca.Function
    values: ca.Function
    local: ca.Function
    fov: ca.Function
    limits: ca.Function


_CACHE: dict = {}
_MAPPED: dict = {}
_LOCK = threading.Lock()
#: the chain kernel above this many instructions compiles at -O0 (gcc's time at -O1 grows fast: 13 s for
#: the 88 thousand instructions, 2 MB of C, of N = 10, measured; about 24 bytes of C per instruction, so
#: this is the 3 MB of code the limit was first written in), and its C code is not compiled above
#: CHAIN_MAX_BYTES
CHAIN_QUICK_INSTRUCTIONS = 125_000
CHAIN_MAX_BYTES = 12_000_000


def _compiled_chain(F: ca.Function) -> ca.Function:
    quick = F.n_instructions() > CHAIN_QUICK_INSTRUCTIONS  # (known without generating the code twice)
    return compiled(F, NLP_CFLAGS_QUICK if quick else NLP_CFLAGS, max_bytes=CHAIN_MAX_BYTES)


def kernels(cam: StereoCamera, criterion: str, model: MotionModel, steps: int) -> Kernels:
    """The compiled kernels, cached in the process (and their libraries on disk): the chain per
    (camera, criterion, motion model, N), the others per camera."""
    key = (cam, criterion, model, int(steps))
    with _LOCK:
        k = _CACHE.get(key)
    if k is None:
        parts = _CACHE.get(cam)
        if parts is None:
            parts = (compiled(build_local_hessian_kernel(cam)), compiled(build_fov_kernel(cam)),
                     compiled(build_limit_kernel()))
        k = Kernels(_compiled_chain(build_chain_kernel(cam, criterion, model, steps)),
                    compiled(build_chain_values_kernel(cam, criterion, model, steps), NLP_CFLAGS), *parts)
        with _LOCK:
            _CACHE[cam] = parts
            k = _CACHE.setdefault(key, k)
    return k


def mapped(F: ca.Function, k: int) -> Buffered:
    """``F`` mapped over ``k`` instances (serial), buffered, cached."""
    key = (F, k)
    with _LOCK:
        B = _MAPPED.get(key)
        if B is None:
            B = _MAPPED[key] = Buffered(F.map(k, "serial") if k > 1 else F)
        return B


def _chain_inputs(C: Buffered, prob, r: np.ndarray, Rv: np.ndarray) -> Buffered:
    """``C`` (a chain kernel mapped over the objective targets) with its first four inputs filled: the
    targets' predictions and the poses (a mapped Function's inputs are the instances' side by side, each
    column-major)."""
    k = prob.Zo.shape[0]
    a = C.args
    a[0][:] = prob.Zo.ravel()
    a[1][:] = np.transpose(prob.Uo, (0, 2, 1)).ravel()
    a[2][:] = np.tile(r.ravel(), k)
    a[3][:] = np.tile(Rv.ravel(), k)
    return C


def chain(prob, K: Kernels, r: np.ndarray, Rv: np.ndarray, om: np.ndarray) -> dict:
    """The objective targets' chains along the poses (:func:`build_chain_kernel`, mapped over the
    targets), unpacked into row-major arrays (target first); ``prob`` a
    :class:`~mnbv_opt.planners.horizon_sqp.HorizonProblem`."""
    k, N = prob.Zo.shape[0], prob.steps
    C = _chain_inputs(mapped(K.chain, k), prob, r, Rv)
    C.args[4][:] = om.ravel()
    res = C()

    def cm(i, shape):  # output i, per target, as row-major matrices of ``shape`` (column-major in the buffer)
        return np.swapaxes(res[i].reshape((k, -1) + shape[::-1]), -1, -2).copy()

    return {"h": res[0].reshape(k, N).copy(), "Jh": res[1].reshape(k, 6 * N, N).transpose(0, 2, 1).copy(),
            "W": cm(2, (3, 3)), "x": res[3].reshape(k, N, 3).copy(), "psi": cm(4, (9, 3)).reshape(k, N, N, 9, 3),
            "Et": cm(5, (3, 3)).reshape(k, N, N, 3, 3), "Z": cm(6, (9, 9)), "dS": cm(7, (9, 6)), "Hh": cm(8, (9, 9))}


def chain_values(prob, K: Kernels, r: np.ndarray, Rv: np.ndarray) -> np.ndarray:
    """The criteria (k, N) of the objective targets' chains along the poses (:func:`build_chain_values_kernel`)."""
    k, N = prob.Zo.shape[0], prob.steps
    return _chain_inputs(mapped(K.values, k), prob, r, Rv)()[0].reshape(k, N).copy()


def objective_hessian(prob, K: Kernels, e) -> np.ndarray:
    """``∇²_ξ Σ_ij ω_ij h_ij`` (6N x 6N) at the iterate ``e`` (the solver's evaluation: its chain, poses
    and weights), for the weights ω the chain was evaluated with: the frames' local parts (the observation covariances' own curvature) plus the coupling
    through the chain (module docstring), and for the determinant and the largest eigenvalue the
    criterion's own curvature in P."""
    ch = e.chain
    k, N = prob.Zo.shape[0], prob.steps
    dSm = np.swapaxes(ch["dS"].reshape(k, N, 3, 3, 6), 2, 3)  # dSm[t, l, a, b, c] = ∂S_ab/∂ξ_c
    Hx = np.zeros((6 * N, 6 * N))
    # the local parts: ∇²⟨W_l, S_l⟩ at each frame
    loc = mapped(K.local, k * N)
    loc.args[0][:] = np.tile(e.r.ravel(), k)
    loc.args[1][:] = np.tile(e.Rv.ravel(), k)
    loc.args[2][:] = ch["x"].ravel()
    loc.args[3][:] = np.swapaxes(ch["W"], -1, -2).ravel()
    Hb = loc()[0].reshape(k, N, 6, 6).sum(0)
    for l in range(N):
        Hx[6 * l: 6 * l + 6, 6 * l: 6 * l + 6] = Hb[l]
    # the coupling: -2 Σ_m Σ_d Y_m[:, d]ᵀ Z_m Y_m[:, d], Y_m = Σ_{l<=m} ψ_ml dS_l Ẽ_ml (9x3, linear in ξ);
    # T[t, m, l] = ψ_ml dS_l Ẽ_ml (as [d, i, c]) on the pairs l <= m only (the others are zero), and
    # frame m's term touches the first m + 1 frames' block only
    im, il = np.tril_indices(N)  # (the pairs (m, l), l <= m, m-major)
    P1 = ch["psi"][:, im, il] @ dSm[:, il].reshape(k, -1, 3, 18)  # [t, p, i, (b, c)]
    Tp = np.swapaxes(P1.reshape(k, -1, 9, 3, 6), -1, -2) @ ch["Et"][:, im, il][:, :, None]  # [t, p, i, c, d]
    T = np.zeros((k, N, N, 3, 9, 6))
    T[:, im, il] = Tp.transpose(0, 1, 4, 2, 3)
    for m in range(N):
        c = 6 * (m + 1)
        Tm = T[:, m, : m + 1].transpose(0, 2, 3, 1, 4).reshape(k, 3, 9, c)  # [t, d, i, (l, c)]
        ZT = ch["Z"][:, m, None] @ Tm
        Hx[:c, :c] -= 2.0 * Tm.reshape(-1, c).T @ ZT.reshape(-1, c)
    if prob.criterion != "trace":  # Σ_j ω_j ∇²h(P_j)[δP_j, δP_j], δP_j = Σ_l B_jl dS_l B_jlᵀ
        B = ch["psi"][..., :3, :]
        D = np.einsum("tjlab,tlbdc,tjled->tjealc", B, dSm, B, optimize=True).reshape(k, N, 9, 6 * N)  # (vec P: a + 3 e)
        Hx += np.einsum("tj,tjqa,tjqp,tjpb->ab", e.om, D, ch["Hh"], D, optimize=True)
    return 0.5 * (Hx + Hx.T)


__all__ = ["Kernels", "kernels", "mapped", "chain", "chain_values", "objective_hessian", "build_chain_kernel",
           "build_chain_values_kernel",
           "build_local_hessian_kernel", "build_fov_kernel", "build_limit_kernel"]
