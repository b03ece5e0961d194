"""Realization of the next best view by the paper's barrier gradient flow (19)-(25).

The barrier objective (19) is ``ψ̂(r, R) = ψ(r, R) + (ρ/n) Σᵢ Σⱼ 1/φᵢⱼ`` with ψ of (13) and the
squared field-of-view functions φ of (17). The flow (20) is ``ṙ = -K ∇_r ψ̂``, ``Ṙ = -R ∇_R ψ̂``
with the gradients (21)-(25), ``∇_R ψ̂ = skew(w)``. In local coordinates ``z = (δr, θ)`` of the pose
``(r + δr, R Exp(θ))`` it reads ``ż = -G``, ``G = (K ∇_r ψ̂, w)``.

**Integration.** The flow is stiff: ψ's part of G has two modes with rates ~2|p_o|² (the camera
turning to put the objective on the view; 3-25 on Olympic-like instances) while the barrier moves
the camera along ψ's minimizers at rates 10³ times slower, so explicit Euler needs Δt below the
fast modes' stability limit and hundreds of steps per frame. Each step here is a linearly implicit
(W-method) Euler step with ψ's Jacobian J_ψ (:func:`mnbv_opt.symbolic.sx_w_step`):

    δ = -Δt (I + Δt J_ψ)⁻¹ G,    r ← r + δr,    R ← R · Exp(δθ)        (Exp by Rodrigues' formula),

so R stays a rotation to rounding, ψ's fast modes are damped for any Δt, and for small Δt it is the
explicit step. Δt is chosen by the local error estimate ``½ Δt (I + Δt J_ψ)⁻¹ ΔG`` (ΔG the change of
G over the step; the usual filtered estimate for Rosenbrock-Euler), in metres of camera position
and of the view's lever ``|p_o| |θ|``, against ``step_tol``: the integrated path follows the flow
(20) itself (the tests compare the travel-limited endpoint with scipy's Radau), with tens of steps
per frame instead of hundreds.

**Step control.** A step is accepted only if it decreases ψ̂, keeps every target strictly inside the
signed field-of-view set (14) (all five linear slacks of every target above the safety margin) and
its error estimate is within ``step_tol``. The squared φ of (17) are positive again in the mirrored
region behind the camera, so ``φ > 0`` alone would let a large step jump there (MODEL.md). A
rejected step keeps the pose and shrinks Δt; an accepted one sets the next Δt from the error model.
With a travel limit a step's translation is capped (the same step, shortened) so that the camera
path never exceeds it.

**Stops.** Gradient norm, decrease of ψ̂ below ``psi_tol``, ``max_iter``, the travel limit, ψ below
``view_tol`` (the view realized), and two for "the view realized as closely as the barrier allows":
*balance* (default): for 20 accepted steps in a row the flow has changed ψ at less than
``balance_tol`` (5 %) of the rate ψ alone would, ψ̂'s translational gradient has been at most half
of ψ's (the barrier holds ψ) and ψ̂ has fallen at a relative rate below 1e-4 per unit of flow time
(:func:`_balance`; the window and the ψ̂ test keep transients and slow escapes from a binding
field of view from passing for the floor); *stall*: 50 accepted steps with ψ down by less than
0.1 % and ψ̂ falling at a rate below 1e-5 per unit of flow time. Why they are needed: ψ's floor is not 0. Where ∇_r ψ̂ = 0,
``2 (R p_o - x̂_o + r) = (ρ/n) R Σᵢ aᵢ`` (the barrier pushes the camera back), so ψ settles near
``((ρ/2n) |Σᵢ aᵢ|)²``: ~4e-7 m² on the bundled Olympic instance (targets 4.4-4.9 m away), 5e-5 to
1e-4 m² for targets 1.5-3 m away, both with ρ = 1e-2; it scales with ρ². The minimizer of ψ̂ along
ψ's family of minimizers is often metres away (10 m on the bundled Olympic instance), so after ψ has
settled the flow keeps drifting; without these stops it ends at ``max_iter`` or the travel limit.
The hybrid simulation turns them off (:data:`mnbv_opt.simulation.FLOW_KW`): a frame moves the camera
until the view is realized or the frame's travel is used up, as in the paper.

Speed: one complete controlled step (the W-step, Rodrigues, barrier value and gradients at the
candidate, error estimate, acceptance test, Δt adaptation, travel accounting, stopping tests) is
one CasADi graph, built once per ``(camera, n)``: SX for small n; for large n an MX graph around the
per-target kernel mapped over the targets (:func:`mnbv_opt.symbolic.barrier_graphs`), so its size
does not grow with n. A chunk of N steps is one Function — N/4 calls of 4 inlined steps compiled to
C by :mod:`mnbv_opt.compiled` (or, without a compiler, the N steps unrolled in SX for CasADi's
virtual machine) — called through ``Function.buffer()``; Python only tests the status between chunks.
All instance data (targets, ``p_o``, ``x̂_o``, ρ, K, margin, travel, tolerances) are inputs, so the
Functions are reused across instances. The state (one column of a chunk's output) is laid out as in
:data:`STATE`; a stopped state passes through the remaining steps of its chunk unchanged.
"""

from __future__ import annotations

import math
import os
import threading
import time
from functools import lru_cache

import casadi as ca
import numpy as np

from mnbv_opt.camera import StereoCamera
from mnbv_opt.compiled import compile_enabled, compiled
from mnbv_opt.errors import InputError
from mnbv_opt.realization import Realization, RealizationSpec
from mnbv_opt.symbolic import barrier_graphs, sx_exp_so3, sx_w_step

# ------------------------------------------------------------------------------ state and statuses
#: index of each entry of the flow state vector (R is stored column-major).
STATE = {
    "r": slice(0, 3),
    "R": slice(3, 12),
    "dt": 12,  # the current trial step Δt of the flow (20)
    "path": 13,  # path length Σ|Δr| over accepted steps, metres
    "psi_hat": 14,  # ψ̂ (19) at the current pose
    "psi": 15,  # ψ (13) at the current pose
    "margin": 16,  # smallest signed slack of (14) over all targets, metres
    "g_r": slice(17, 20),  # ∇_r ψ̂ at the current pose
    "w": slice(20, 23),  # ∇_R ψ̂ = skew(w) at the current pose
    "grad_norm": 23,  # sqrt(|∇_r ψ̂|² + ‖∇_R ψ̂‖_F²)
    "iter": 24,  # steps attempted (accepted + rejected)
    "accepted": 25,  # steps accepted
    "status": 26,  # STATUS code, 0 while running
    "last_accepted": 27,  # 1 if the step that produced this column was accepted
    "psi_ref": 28,  # ψ at the last accepted step that decreased it by more than stall_rtol
    "stall": 29,  # accepted steps since then
    "balance": 30,  # accepted steps in a row at which the barrier held ψ (see :func:`_balance`)
}
NX = 31
_I_MARGIN, _I_STATUS, _I_ACC = STATE["margin"], STATE["status"], STATE["last_accepted"]

#: status codes of the state vector and their names in :class:`Realization`.
STATUS = {1: "converged", 2: "converged", 3: "travel_limit", 4: "max_iter", 5: "converged", 6: "converged",
          7: "converged"}
_STATUS_DETAIL = {
    1: "gradient norm below grad_tol",
    2: "change of the barrier objective below psi_tol",
    3: "camera path reached max_travel",
    4: "iteration cap reached",
    5: "psi below view_tol (view realized)",
    6: "stalled: neither psi nor psi_hat improving (view realized as closely as the barrier allows)",
    7: "balanced: the barrier holds psi at its floor (view realized as closely as the barrier allows)",
}

# parameter vector after the 3n target coordinates
_PAR = ("p_o", "x_o", "rho", "gain", "margin", "max_travel", "grad_tol", "psi_tol", "max_iter",
        "grow", "shrink", "dt_max", "view_tol", "stall_rtol", "stall_steps", "stall_hat_rtol", "balance_tol", "step_tol")
_NPAR = 22

#: default step control: initial Δt, largest growth factor after an accepted step (the error model
#: sets it, within [SHRINK, GROW]), shrink factor after a step rejected for ψ̂ or the field of view,
#: Δt cap (a guard: the error control keeps Δt far below it)
DT0 = 0.2
GROW = 2.0
SHRINK = 0.2
DT_MAX = 1e3
#: largest chunk (steps per CasADi call); :func:`default_chunk` shortens it for many targets.
CHUNK = 32
_BIG = 1e300  # stands for "no travel limit" inside the graph
#: stall stop: "view realized as closely as the barrier allows" once STALL_STEPS accepted steps in a
#: row have neither lowered ψ by a relative STALL_RTOL (since the last step that did) nor lowered ψ̂
#: at a rate above STALL_HAT_RTOL (relative, per unit of flow time, in that step); 0 steps: off.
STALL_STEPS = 50
STALL_RTOL = 1e-3
STALL_HAT_RTOL = 1e-5
#: default balance stop: "view realized as closely as the barrier allows" once the flow changes ψ at
#: less than 5 % of the rate ψ alone would (:func:`_balance`; 0: off) ...
BALANCE_TOL = 5e-2
#: ... counted only where |∇_r ψ̂| <= BALANCE_PULL |∇_r ψ| (the barrier holds ψ; see :func:`_balance`)
BALANCE_PULL = 0.5
#: ... with ψ̂ falling at a relative rate below BALANCE_HAT_RTOL per unit of flow time, and only after
#: this many accepted steps in a row satisfied all three (a transient passes through; a slow escape
#: from a binding field of view still lowers ψ̂). 1e-4: on 40 easy + 40 binding random instances
#: (notebook 02's kinds) the stops come after a median of 69 / ~1700 steps, at most 0.26 m of camera
#: path on those easy ones (1e-5: up to 2.3 m; notebook 02's 100 easy instances still have one that
#: drifts 2.35 m); on 300 adversarial binding instances 8 % stop with ψ more than twice what the
#: flow reaches later (1e-5: 1 %, 1e-3: 22 %)
BALANCE_STEPS = 20
BALANCE_HAT_RTOL = 1e-4
#: default local error per step of the flow's integration (m; :func:`_build_pieces`, step 4b)
STEP_TOL = 1e-4
_START_TOL = 1e-9  # m: below margin + this, the start is checked by RealizationSpec.check_start


# ------------------------------------------------------------------------------------- graphs
def _balance(r, R, p_o, x_o, K, g_r, w):
    """How much the flow still changes ψ: ``|⟨∇ψ, ∇ψ̂⟩| / ⟨∇ψ, ∇ψ⟩`` in the flow's metric
    (``⟨a, b⟩ = K a_r·b_r + 2 a_w·b_w``, the ``2`` from ``‖skew(w)‖_F² = 2|w|²``), i.e. ``|dψ/dt|``
    along the flow (20) over its rate under ψ alone (1 far from the view, 0 where the barrier balances
    ψ's pull) — and +inf unless the barrier really holds ψ: ψ̂'s translational gradient at most
    :data:`BALANCE_PULL` times ψ's (where ∇_r ψ̂ = 0 the barrier's push equals ψ's pull; far from
    the view ψ's pull dominates and ∇_r ψ̂ ≈ ∇_r ψ). Without that second test the ratio also passes
    through 0 in transients, where the flow turns from raising ψ (the barrier winning) to lowering it.
    Where it is small the barrier holds ψ at its floor and what is left of the flow is a drift along
    ψ's minimizers; unlike a stall test on ψ̂'s decrease per step it does not depend on the step
    size. SX or MX; +inf where ∇ψ = 0."""
    d = r - x_o
    g_psi = 2 * (ca.mtimes(R, p_o) + d)
    w_psi = ca.cross(p_o, ca.mtimes(R.T, d))
    num = K * ca.dot(g_psi, g_r) + 2 * ca.dot(w_psi, w)
    den = K * ca.dot(g_psi, g_psi) + 2 * ca.dot(w_psi, w_psi)
    held = ca.dot(g_r, g_r) <= BALANCE_PULL**2 * ca.dot(g_psi, g_psi)
    return ca.if_else(ca.logic_and(den > 0, held), ca.fabs(num) / ca.if_else(den > 0, den, 1.0), ca.inf)


def _scalars(q):
    """Name the 22 scalar parameters (after the targets): ``p_o``, ``x_o`` and the entries of _PAR."""
    out = {"p_o": q[0:3], "x_o": q[3:6]}
    for k, name in enumerate(_PAR[2:]):
        out[name] = q[6 + k]
    return out


def _build_pieces() -> tuple[ca.Function, ca.Function]:
    """The two target-independent SX halves of one controlled step (see :func:`_build_step`):

    ``propose(s, q) -> (r_c, vec R_c, dt_eff, capped, attempt)`` and
    ``decide(s, q, dt_eff, capped, attempt, r_c, vec R_c, psi_hat_c, psi_c, margin_c, g_c, w_c) -> s_next``,
    where ``q`` are the 20 scalar parameters and the ``*_c`` values come from the barrier core at the
    candidate pose.
    """
    s = ca.SX.sym("s", NX)
    q = ca.SX.sym("q", _NPAR)
    P = _scalars(q)
    r = s[STATE["r"]]
    R = ca.reshape(s[STATE["R"]], 3, 3)
    dt, path, f, g_r, w, gn = (s[STATE[k]] for k in ("dt", "path", "psi_hat", "g_r", "w", "grad_norm"))
    it, acc, status = s[STATE["iter"]], s[STATE["accepted"]], s[STATE["status"]]
    K = P["gain"]

    # 1. stop tests at the current pose
    running = status == 0
    conv_g = gn < P["grad_tol"]
    realized = s[STATE["psi"]] < P["view_tol"]
    stalled = ca.logic_and(P["stall_steps"] > 0, s[STATE["stall"]] >= P["stall_steps"])
    balanced = ca.logic_and(P["balance_tol"] > 0, s[STATE["balance"]] >= BALANCE_STEPS)
    hit_iter = it >= P["max_iter"]
    remaining = P["max_travel"] - path
    no_travel = remaining <= 0
    stop_now = ca.logic_or(ca.logic_or(ca.logic_or(conv_g, realized), ca.logic_or(stalled, balanced)),
                           ca.logic_or(hit_iter, no_travel))
    attempt = ca.logic_and(running, ca.logic_not(stop_now))
    # 2.-3. the linearly implicit step of the flow (20) and the travel cap (the same step, shortened)
    d_r, d_t = sx_w_step(r, R, P["p_o"], P["x_o"], K, dt, K * g_r, w)
    len_r = ca.norm_2(d_r)
    capped = len_r > remaining
    scale = ca.if_else(capped, remaining / ca.fmax(len_r, 1e-300), 1.0)
    dt_eff = scale * dt  # the step's flow time, to first order
    r_c = r + scale * d_r
    R_c = ca.mtimes(R, sx_exp_so3(scale * d_t))
    propose = ca.Function(
        "flow_propose", [s, q], [r_c, ca.vec(R_c), dt_eff, capped, attempt],
        ["s", "q"], ["r_c", "R_c", "dt_eff", "capped", "attempt"],
    )

    dt_eff, capped, attempt = ca.SX.sym("dt_eff"), ca.SX.sym("capped"), ca.SX.sym("attempt")
    r_c, vR_c = ca.SX.sym("r_c", 3), ca.SX.sym("R_c", 9)
    f_c, psi_c, m_c = ca.SX.sym("psi_hat_c"), ca.SX.sym("psi_c"), ca.SX.sym("margin_c")
    g_c, w_c = ca.SX.sym("g_c", 3), ca.SX.sym("w_c", 3)
    # 4b. local error of the step: half the W-filtered change of the field over the step (for
    # Rosenbrock-Euler the standard estimate; stiff modes of ψ are damped by the filter, the rest is
    # the O(h²) error of Euler), in metres of camera position and of the view's lever |p_o| θ
    e_r, e_t = sx_w_step(r, R, P["p_o"], P["x_o"], K, dt, K * (g_c - g_r), w_c - w)  # W as in the step
    err = 0.5 * ca.sqrt(ca.dot(e_r, e_r) + ca.dot(P["p_o"], P["p_o"]) * ca.dot(e_t, e_t))
    tol = P["step_tol"]
    ok_err = ca.logic_or(tol <= 0, err <= tol)
    # next step from the error model (err ∝ h²), limited to [shrink, grow]
    fac = ca.if_else(tol <= 0, P["grow"], ca.fmin(P["grow"], ca.fmax(P["shrink"], 0.9 * ca.sqrt(tol / ca.fmax(err, 1e-300)))))
    # 5. acceptance: ψ̂ decreases, the candidate is strictly inside the signed set (14), the step is accurate
    dec = f - f_c
    accept = ca.logic_and(attempt, ca.logic_and(ca.logic_and(m_c > P["margin"], dec > 0), ok_err))
    gn_c = ca.sqrt(ca.dot(g_c, g_c) + 2 * ca.dot(w_c, w_c))
    step_len = ca.norm_2(r_c - r)
    shrink = P["shrink"]
    pred_next = shrink * dt_eff * (K * ca.dot(g_r, g_r) + 2 * ca.dot(w, w))  # first-order decrease
    dt_new = ca.if_else(
        accept,
        ca.if_else(capped, dt, ca.fmin(fac * dt, P["dt_max"])),
        ca.if_else(attempt, ca.if_else(ok_err, shrink, ca.fmin(fac, 0.9)) * dt, dt),
    )
    # 6. status
    st_attempt = ca.if_else(
        accept,
        ca.if_else(capped, 3, ca.if_else(dec < P["psi_tol"], 2, 0)),
        ca.if_else(pred_next < P["psi_tol"], 2, 0),
    )
    st_new = ca.if_else(
        ca.logic_not(running), status,
        ca.if_else(conv_g, 1, ca.if_else(realized, 5, ca.if_else(balanced, 7, ca.if_else(stalled, 6, ca.if_else(
            hit_iter, 4, ca.if_else(no_travel, 3, st_attempt)))))),
    )

    def pick(new, old):
        return ca.if_else(accept, new, old)

    # stall bookkeeping: an accepted step makes progress if it lowers ψ by more than stall_rtol
    # (relative to the last such step) or ψ̂ by more than stall_hat_rtol (relative, this step)
    psi_ref, stall = s[STATE["psi_ref"]], s[STATE["stall"]]
    progress = ca.logic_or(psi_c < psi_ref * (1 - P["stall_rtol"]), dec > P["stall_hat_rtol"] * ca.fabs(f) * dt_eff)
    hat_settled = dec <= BALANCE_HAT_RTOL * ca.fabs(f) * dt_eff  # ψ̂ falls at a relative rate below it

    s_new = ca.vertcat(
        pick(r_c, r), pick(vR_c, s[STATE["R"]]), dt_new, pick(path + step_len, path),
        pick(f_c, f), pick(psi_c, s[STATE["psi"]]), pick(m_c, s[STATE["margin"]]),
        pick(g_c, g_r), pick(w_c, w), pick(gn_c, gn),
        it + attempt, acc + accept, st_new, accept,
        pick(ca.if_else(progress, psi_c, psi_ref), psi_ref), pick(ca.if_else(progress, 0, stall + 1), stall),
        pick(ca.if_else(ca.logic_and(_balance(r_c, ca.reshape(vR_c, 3, 3), P["p_o"], P["x_o"], K, g_c, w_c)
                                     < P["balance_tol"], hat_settled),
                        s[STATE["balance"]] + 1, 0), s[STATE["balance"]]),
    )
    decide = ca.Function(
        "flow_decide", [s, q, dt_eff, capped, attempt, r_c, vR_c, f_c, psi_c, m_c, g_c, w_c], [s_new]
    )
    return propose, decide


def _build_step(cam: StereoCamera, n: int, masked: bool = False) -> tuple[ca.Function, ca.Function]:
    """The Functions ``init(pose (12), dt0, par) -> state`` and ``step(state, par) -> state``.

    ``par`` is ``[vec X (3n); p_o; x_o; rho, K, margin, max_travel, grad_tol, psi_tol, max_iter,
    grow, shrink, dt_max, view_tol]``. One ``step`` is one controlled step of the discretized flow (20):
      1. stop tests at the current pose: gradient norm < grad_tol, ψ < view_tol, steps ≥ max_iter,
         no travel left;
      2. ``Δt_eff = min(Δt, remaining travel / (K |∇_r ψ̂|))`` (the travel cap; the direction is kept);
      3. candidate ``r - Δt_eff K ∇_r ψ̂``, ``R Exp(-Δt_eff w)`` with ``∇_R ψ̂ = skew(w)`` (Rodrigues);
      4. ψ̂, ψ, margin and the gradients at the candidate (the barrier core of
         :func:`mnbv_opt.symbolic.barrier_graphs`: the closed forms (21)-(25), checked against AD in
         the tests), stored in the state so the next step does not recompute them;
      5. accept iff ψ̂ decreases and every signed slack of (14) exceeds the margin; accept → the
         candidate becomes the state, ``Δt ← min(grow Δt, Δt_max)`` (unchanged after a capped step);
         reject → the state is kept, ``Δt ← shrink Δt``;
      6. status: travel_limit after an accepted capped step; converged when the accepted decrease
         or, after a rejection, the first-order decrease ``Δt (K|∇_r ψ̂|² + ‖∇_R ψ̂‖_F²)`` of the next
         try is below psi_tol.
    A stopped state (status ≠ 0) passes through unchanged, so a chunk may overrun the stop.
    SX for small n (everything inlined), MX around the mapped per-target kernel for large n.
    """
    core = barrier_graphs(cam, n).core
    propose, decide = _build_pieces()
    sym = ca.SX.sym if core.is_a("SXFunction") else ca.MX.sym
    s = sym("s", NX)
    par = sym("par", 4 * n + _NPAR)
    X = ca.reshape(par[: 3 * n], 3, n)
    # masked: the n mask slots of par select the targets; else every target counts (the constant
    # mask folds away in the SX graph, so the common case pays nothing for it)
    mask = par[3 * n : 4 * n].T if masked else ca.DM.ones(1, n)
    q = par[4 * n :]
    p_o, x_o, rho = q[0:3], q[3:6], q[6]

    pose = sym("pose", 12)
    dt0 = sym("dt0")
    f0, psi0, m0, g0, w0 = core(pose[:3], ca.reshape(pose[3:], 3, 3), X, p_o, x_o, rho, mask)
    gn0 = ca.sqrt(ca.dot(g0, g0) + 2 * ca.dot(w0, w0))
    Q = _scalars(q)
    bal0 = ca.if_else(_balance(pose[:3], ca.reshape(pose[3:], 3, 3), p_o, x_o, Q["gain"], g0, w0) < Q["balance_tol"], 1, 0)
    z = ca.DM.zeros(1)
    init = ca.Function(
        f"flow_init_{n}", [pose, dt0, par],
        [ca.vertcat(pose, dt0, z, f0, psi0, m0, g0, w0, gn0, z, z, z, z, psi0, z, bal0)], ["pose", "dt0", "par"], ["s"],
    )

    r_c, vR_c, dt_eff, capped, attempt = propose(s, q)
    f_c, psi_c, m_c, g_c, w_c = core(r_c, ca.reshape(vR_c, 3, 3), X, p_o, x_o, rho, mask)
    s_new = decide(s, q, dt_eff, capped, attempt, r_c, vR_c, f_c, psi_c, m_c, g_c, w_c)
    if sym is ca.SX.sym:  # merge what the pieces compute twice (ψ's gradient, the W-solve's matrix)
        s_new = ca.cse(s_new)
    step = ca.Function(f"flow_step_{n}", [s, par], [s_new], ["s", "par"], ["s_next"])
    return init, step


#: steps inlined per call inside a compiled chunk (an SX Function of INNER steps, called N / INNER
#: times): fewer calls and state copies between steps, ~20 % less time per step for small n
INNER = 4


def _build_chunk(step: ca.Function, N: int, unroll: bool) -> ca.Function:
    """``chunk(s, par) -> S`` (NX x N): N consecutive steps, column k the state after step k+1.

    ``unroll``: one SX graph with the N steps inlined (fastest in CasADi's virtual machine, for
    small n); otherwise an MX graph of calls (small C code when compiled): of an SX Function of
    :data:`INNER` inlined steps when ``step`` is SX and N is a multiple of it, else of ``step``."""
    sym = ca.SX.sym if unroll else ca.MX.sym
    inner = INNER if (not unroll and step.is_a("SXFunction") and N % INNER == 0) else 1
    if inner > 1:
        s1, p1 = ca.SX.sym("s", NX), ca.SX.sym("par", step.size1_in(1))
        x, states = s1, []
        for _ in range(inner):  # graph construction only
            x = step(x, p1)
            states.append(x)
        multi = ca.Function(f"flow_steps_{step.size1_in(1)}_{inner}", [s1, p1], [ca.horzcat(*states)])
    s0 = sym("s", NX)
    par = sym("par", step.size1_in(1))
    s, cols = s0, []
    for _ in range(N // inner):  # graph construction only
        if inner > 1:
            block = multi(s, par)
            cols.append(block)
            s = block[:, -1]
        else:
            s = step(s, par)
            cols.append(s)
    return ca.Function(f"flow_chunk_{step.size1_in(1)}_{N}", [s0, par], [ca.horzcat(*cols)], ["s", "par"], ["S"])


class _Runner:
    """The compiled chunk of one ``(camera, n, chunk)`` with its numpy arrays and CasADi buffers.

    Calls go through ``Function.buffer()`` (well under a microsecond instead of ~15 µs, MODEL.md).
    ``native``: C code compiled by :func:`mnbv_opt.compiled.compiled` (disk cache; it falls back to
    CasADi's virtual machine without a compiler or with ``MNBV_COMPILE=0``). Not re-entrant: one
    realization at a time per runner (``lock`` serializes callers from several threads).
    """

    def __init__(self, cam: StereoCamera, n: int, N: int, native: bool, masked: bool = False):
        t0 = time.perf_counter()
        self.n, self.N = n, N
        self.masked = masked
        init, step = _build_step(cam, n, masked)
        if native:
            self.init_f = compiled(init)
            self.chunk_f = compiled(_build_chunk(step, N, unroll=False))
        else:
            self.init_f = init
            self.chunk_f = _build_chunk(step, N, unroll=step.is_a("SXFunction"))
        self.native = not (self.chunk_f.is_a("SXFunction") or self.chunk_f.is_a("MXFunction"))
        self.pose = np.zeros(12)
        self.dt0 = np.zeros(1)
        self.par = np.zeros(4 * n + _NPAR)
        self.s = np.zeros(NX)
        self.S = np.zeros(NX * N)
        self._ib, self._itrig = self.init_f.buffer()
        self._ib.set_arg(0, memoryview(self.pose))
        self._ib.set_arg(1, memoryview(self.dt0))
        self._ib.set_arg(2, memoryview(self.par))
        self._ib.set_res(0, memoryview(self.s))
        self._cb, self._ctrig = self.chunk_f.buffer()
        self._cb.set_arg(0, memoryview(self.s))
        self._cb.set_arg(1, memoryview(self.par))
        self._cb.set_res(0, memoryview(self.S))
        self.S2 = self.S.reshape(N, NX)  # row k: the state after step k+1 of a chunk
        self.targets_view = self.par[: 3 * n].reshape(n, 3)  # row i: target i (= vec of X, 3 x n)
        self.rotation_view = self.pose[3:].reshape(3, 3).T  # R, stored column-major
        self.mask = self.par[3 * n : 4 * n]  # 1: the target counts, 0: ignored (see solve)
        self.mask[:] = 1.0
        self._all_on = True
        self.scalars = self.par[4 * n :]  # p_o, x_o and the scalars of _PAR
        self._consts = None  # the scalars after max_travel, as last written
        self.build_seconds = time.perf_counter() - t0
        self.calls = 0
        self.lock = threading.Lock()

    def solve(self, targets, view, objective, position, rotation, rho, gain, margin, travel, consts, dt0,
              record=False, checked=False, mask=None):
        """Run the flow from ``(position, rotation)`` to its stop; the caller holds :attr:`lock`.

        ``consts``: the scalars of :data:`_PAR` after ``max_travel`` (grad_tol ... step_tol), a tuple
        (rewritten only when it changes). Returns ``(s, traces)``: the final state (a copy) and, with
        ``record``, the list of the accepted states' rows; ``(None, None)`` when the start's smallest
        signed slack is not clearly above the margin and not ``checked`` (the caller checks the start).
        ``mask`` (n bools; None: all; only for a ``masked`` runner): only these targets enter the
        barrier and the field-of-view test, with ρ/n of (19) taken over them, so one compiled graph
        serves every subset of n targets."""
        self.calls += 1
        np.copyto(self.targets_view, targets)
        if mask is None:
            if not self._all_on:
                self.mask[:] = 1.0
                self._all_on = True
        else:
            if not self.masked:
                raise ValueError("this flow runner takes no mask: use flow_runner(..., masked=True)")
            self.mask[:] = mask
            self._all_on = False
            rho = rho * self.n / float(self.mask.sum())  # the graph's ρ/n over the n slots
        q = self.scalars
        q[0:3] = view
        q[3:6] = objective
        q[6], q[7], q[8], q[9] = rho, gain, margin, travel
        if consts != self._consts:
            q[10:] = consts
            self._consts = consts
        self.pose[:3] = position
        self.rotation_view[...] = rotation
        self.dt0[0] = dt0
        self._itrig()
        s, S, trig = self.s, self.S2, self._ctrig
        if not (checked or s[_I_MARGIN] > margin + _START_TOL):
            return None, None
        traces = [s.copy()[None, :]] if record else None
        while s[_I_STATUS] == 0:
            trig()
            if record:
                traces.append(S[S[:, _I_ACC] == 1].copy())
            s[:] = S[-1]
        return s.copy(), traces


def default_chunk(n: int) -> int:
    """Steps per call: 32 for up to 25 targets, fewer above (``800 // n``, at least 2), so that the
    steps run past a stop (at most chunk - 1) stay cheap when a step is expensive."""
    return max(2, min(CHUNK, 800 // max(int(n), 1)))


def flow_runner(cam: StereoCamera, n: int, chunk: int | None = None, native: bool | None = None,
                masked: bool = False) -> _Runner:
    """The compiled flow of one camera and target count (built once, cached). ``chunk=None``:
    :func:`default_chunk`; ``native=None``: compile to C when :func:`mnbv_opt.compiled.compile_enabled`
    (a C compiler, ``MNBV_COMPILE`` not 0); ``masked``: the variant whose :meth:`_Runner.solve` takes
    a mask of the targets that count (a separate graph: the unmasked one skips the mask's work)."""
    if chunk is None and native is None:
        last = _LAST[masked]
        if last is not None and last[0] is cam and last[1] == n:  # the usual case: same as last time
            return last[2]
    n = int(n)
    run = _runner(cam, n, default_chunk(n) if chunk is None else int(chunk),
                  _native_default() if native is None else bool(native), bool(masked))
    if chunk is None and native is None:
        _LAST[masked] = (cam, n, run)
    return run


_LAST: list = [None, None]  # (camera, n, runner) of the last default request, unmasked and masked


_NATIVE: dict = {}


def _native_default() -> bool:
    """:func:`mnbv_opt.compiled.compile_enabled`, memoized per value of the environment variables
    it reads (it searches PATH for a compiler, ~1 ms, too slow to repeat per realization)."""
    key = (os.environ.get("MNBV_COMPILE", "1"), os.environ.get("CC"))
    v = _NATIVE.get(key)
    if v is None:
        v = _NATIVE[key] = compile_enabled()
    return v


@lru_cache(maxsize=64)
def _runner(cam: StereoCamera, n: int, chunk: int, native: bool, masked: bool = False) -> _Runner:
    return _Runner(cam, n, chunk, native, masked)


# ---------------------------------------------------------------------------------- the flow
#: default stops of :func:`realize_flow` (and :func:`flow_consts`): gradient norm, decrease of ψ̂, steps
GRAD_TOL = 1e-10
PSI_TOL = 1e-14
MAX_ITER = 20000


def flow_consts(*, grad_tol=GRAD_TOL, psi_tol=PSI_TOL, max_iter=MAX_ITER, view_tol=0.0, stall_rtol=STALL_RTOL,
                stall_steps=STALL_STEPS, stall_hat_rtol=STALL_HAT_RTOL, balance_tol=BALANCE_TOL,
                step_tol=STEP_TOL) -> tuple:
    """The flow's scalar options (the keywords of :func:`realize_flow`, same defaults) as the tuple
    :meth:`_Runner.solve` takes; not validated (:func:`realize_flow` validates them)."""
    return (float(grad_tol), float(psi_tol), float(max_iter), GROW, SHRINK, DT_MAX, float(view_tol), float(stall_rtol),
            float(stall_steps), float(stall_hat_rtol), float(balance_tol), float(step_tol))


def realize_flow(
    spec: RealizationSpec,
    *,
    max_travel: float | None = None,
    max_iter: int = MAX_ITER,
    grad_tol: float = GRAD_TOL,
    psi_tol: float = PSI_TOL,
    record: bool = False,
    view_tol: float = 0.0,
    stall_steps: int = STALL_STEPS,
    stall_rtol: float = STALL_RTOL,
    stall_hat_rtol: float = STALL_HAT_RTOL,
    balance_tol: float = BALANCE_TOL,
    step_tol: float = STEP_TOL,
    dt0: float | None = None,
    chunk: int | None = None,
    native: bool | None = None,
) -> Realization:
    """Realize the view ``spec.view`` of ``spec.objective`` by the barrier gradient flow (19)-(20).

    Parameters
    ----------
    spec : the instance; ``spec.rho`` is ρ of (19), ``spec.gain`` K of (20a), ``spec.margin`` the
        safety margin (m) every signed slack of (14) must exceed at every accepted step.
    max_travel : cap on the camera's path length Σ|Δr| (m); None: no cap. Used by the simulation
        (the camera moves at most speed/fps per frame).
    max_iter : cap on the steps attempted (accepted + rejected).
    grad_tol : stop when ``sqrt(|∇_r ψ̂|² + ‖∇_R ψ̂‖_F²)`` falls below it.
    psi_tol : stop when an accepted step decreases ψ̂ by less, or when after a rejection the
        first-order decrease of the next (shrunk) step is below it.
    record : also return the traces along the path (see ``extra``).
    view_tol : stop ("converged") once ψ (13) is below this (m²): the view is realized, as in
        the paper's "move until it is realized or the maximum distance is reached". 0 (default):
        off.
    stall_steps, stall_rtol, stall_hat_rtol : stop ("converged") once ``stall_steps`` accepted steps
        in a row have neither lowered ψ by a relative ``stall_rtol`` nor ψ̂ at a relative rate above
        ``stall_hat_rtol`` per unit of flow time (defaults 50, 1e-3, 1e-5). ``stall_steps=0``: off.
    balance_tol : stop ("converged") once, for BALANCE_STEPS (20) accepted steps in a row, the flow
        has changed ψ at less than this fraction of the rate ψ alone would (default 5e-2), with ψ̂'s
        translational gradient at most BALANCE_PULL (½) of ψ's and ψ̂ falling at a relative rate
        below BALANCE_HAT_RTOL (1e-4): the barrier holds ψ at its floor and the view is realized as
        closely as ρ allows; 0: off. With both this and the stall stop off the flow keeps
        descending ψ̂ after ψ has settled, drifting along ψ's family of minimizers, until
        max_travel, max_iter or ψ̂'s minimizer (see the module notes).
    step_tol : local error per step of the integration of (20) (m of camera position and of the
        view's lever, default 1e-4); smaller follows the continuous flow more closely with more
        steps; 0: no error control (steps limited only by ψ̂ and the field of view).
    dt0 : initial flow step Δt (default :data:`DT0`); ``extra["dt"]`` is the last one, a good
        ``dt0`` for a warm start in the next frame.
    chunk : steps per CasADi call (default :func:`default_chunk`; the Functions are built once
        per ``(camera, n, chunk, native)``); it does not change the result.
    native : run compiled C code (default: when a C compiler is available, see
        :mod:`mnbv_opt.compiled`) or CasADi's virtual machine (False); the results agree to rounding.

    Returns
    -------
    :class:`Realization` with ``method="barrier"`` and status ``"converged"``, ``"travel_limit"``
    or ``"max_iter"``; ``success`` is True when the pose is feasible (always, by construction:
    the start is checked and every accepted step keeps every target in view). ``extra`` holds
    ``path_length``, ``grad_norm``, ``dt``, ``accepted``, ``rejected``, ``stop`` (why it stopped),
    ``build_seconds`` (0 when the graphs were cached) and, with ``record=True``, per accepted step
    (index 0 is the start) ``trace_psi_hat``, ``trace_psi``, ``trace_margin``, ``trace_path``
    (k+1,), ``trace_position`` (k+1, 3) and ``trace_rotation`` (k+1, 3, 3).

    Raises
    ------
    InputError : a target outside the field of view at the start (the error of
        ``spec.check_start()``, which names the target), or a bad option.
    """
    t_start = time.perf_counter()
    if max_travel is None:
        travel = _BIG
    else:
        travel = float(max_travel)
        if not (travel >= 0 and math.isfinite(travel)):
            raise InputError(f"max_travel must be a finite number >= 0 m, got {max_travel}")
    try:
        ok_iter = int(max_iter) == max_iter and max_iter >= 0
    except (TypeError, ValueError, OverflowError):
        ok_iter = False
    if not ok_iter:
        raise InputError(f"max_iter must be a non-negative integer, got {max_iter}")
    if not (float(stall_steps).is_integer() and stall_steps >= 0):
        raise InputError(f"stall_steps must be a non-negative integer, got {stall_steps}")
    for name, v in (("grad_tol", grad_tol), ("psi_tol", psi_tol), ("view_tol", view_tol), ("stall_rtol", stall_rtol),
                    ("stall_hat_rtol", stall_hat_rtol), ("balance_tol", balance_tol),
                    ("step_tol", step_tol)):
        if not (v >= 0 and math.isfinite(v)):
            raise InputError(f"{name} must be a finite number >= 0, got {v}")
    dt_init = DT0 if dt0 is None else float(dt0)
    if not (dt_init > 0 and math.isfinite(dt_init)):
        raise InputError(f"dt0 must be positive, got {dt0}")

    n = spec.n
    if chunk is not None and (int(chunk) != chunk or chunk < 1):
        raise InputError(f"chunk must be a positive integer, got {chunk}")
    run = flow_runner(spec.camera, n, None if chunk is None else int(chunk), native)
    consts = flow_consts(grad_tol=grad_tol, psi_tol=psi_tol, max_iter=max_iter, view_tol=view_tol, stall_rtol=stall_rtol,
                         stall_steps=stall_steps, stall_hat_rtol=stall_hat_rtol, balance_tol=balance_tol,
                         step_tol=step_tol)
    args = (spec.targets, spec.view, spec.objective, spec.position, spec.rotation, spec.rho, spec.gain, spec.margin,
            travel, consts, dt_init, record)
    with run.lock:
        built = run.calls == 0
        s, traces = run.solve(*args)
        if s is None:
            # The start test of (14). The init graph has just computed the smallest signed slack at the
            # start; spec.check_start() (numpy, ~40 µs) is consulted whenever that is not clearly above
            # the safety margin, so its InputError naming the target is raised exactly when it would be.
            spec.check_start()
            s, traces = run.solve(*args, checked=True)
    code = int(s[_I_STATUS])
    # the one-off construction of the compiled Functions (first use of this camera and n in the
    # process) is reported in extra["build_seconds"], not in the realization's time
    seconds = time.perf_counter() - t_start - (run.build_seconds if built else 0.0)

    R = s[STATE["R"]].reshape(3, 3, order="F").copy()
    psi, psi_hat, margin = float(s[STATE["psi"]]), float(s[STATE["psi_hat"]]), float(s[STATE["margin"]])
    feasible = bool(margin > spec.margin and math.isfinite(psi_hat))
    accepted, iters = int(s[STATE["accepted"]]), int(s[STATE["iter"]])
    extra = {
        "path_length": float(s[STATE["path"]]),
        "grad_norm": float(s[STATE["grad_norm"]]),
        "dt": float(s[STATE["dt"]]),
        "accepted": accepted,
        "rejected": iters - accepted,
        "stop": _STATUS_DETAIL[code],
        "build_seconds": run.build_seconds if built else 0.0,
    }
    if record:
        T = np.vstack(traces)
        extra.update(
            trace_psi_hat=T[:, STATE["psi_hat"]].copy(),
            trace_psi=T[:, STATE["psi"]].copy(),
            trace_margin=T[:, STATE["margin"]].copy(),
            trace_path=T[:, STATE["path"]].copy(),
            trace_position=T[:, STATE["r"]].copy(),
            trace_rotation=T[:, STATE["R"]].reshape(-1, 3, 3).transpose(0, 2, 1).copy(),
        )
    return Realization(
        method="barrier",
        status=STATUS[code],
        success=feasible,
        position=s[STATE["r"]].copy(),
        rotation=R,
        psi=psi,
        psi_hat=psi_hat,
        min_fov_margin=margin,
        iterations=iters,
        seconds=seconds,
        message=f"barrier flow: {_STATUS_DETAIL[code]} after {iters} steps ({accepted} accepted)"
        + ("" if feasible else "; the pose is NOT feasible"),
        extra=extra,
    )


# ------------------------------------------------------------------------------ the gradients
def barrier_gradient_analytic(spec: RealizationSpec, r, R) -> tuple[np.ndarray, np.ndarray]:
    """The gradients of ψ̂ (19) at pose (r, R) by the paper's closed forms (21)-(25), in numpy.

    (21): ``∇_r ψ = 2 (R p_o - x̂_o + r)``, ``∇_R ψ = u p_oᵀ - p_o uᵀ`` with ``u = Rᵀ (r - x̂_o)``.
    (23)-(24): for target i with relative position ``q = Rᵀ (x̂_i - r)`` = (x, y, z),
    ``∇_r q_k = -R e_k`` and ``∇_R q_k = ½ [q e_kᵀ - e_k qᵀ]``.
    (22), the chain rule for ``1/φ``: ``∂(1/φ)/∂q = -∂φ/∂q / φ²`` with φ of (17), so
    ``a = ∂/∂q Σⱼ 1/φⱼ = (2x/φ1², 2y/φ2², -(w hx/f)/φ1² - (w hy/f)/φ2² - 2z/φ3²)``,
    ``hx = (wz - bf)/(2f)``, ``hy = wz/(2f)``; then ``∇_r = -R a`` and ``∇_R = ½ (q aᵀ - a qᵀ)``.
    Summed with weight ρ/n (19). Returns ``(∇_r ψ̂ (3,), ∇_R ψ̂ (3x3 skew))`` with
    ``d/dε ψ̂(r, R Exp(εΩ)) = tr(∇_R ψ̂ᵀ Ω)``. Only meaningful inside the field of view.
    """
    r = np.asarray(r, float)
    R = np.asarray(R, float)
    cam = spec.camera
    w, b, f = cam.width, cam.baseline, cam.focal
    p_o, x_o = spec.view, spec.objective
    e = R @ p_o - x_o + r
    u = R.T @ (r - x_o)
    g_r = 2 * e
    g_R = np.outer(u, p_o) - np.outer(p_o, u)
    Q = (spec.targets - r) @ R  # rows q_i = Rᵀ (x̂_i - r)
    x, y, z = Q.T
    hx = (w * z - b * f) / (2 * f)
    hy = w * z / (2 * f)
    phi1, phi2, phi3 = hx**2 - x**2, hy**2 - y**2, z**2 - (b * f / w) ** 2
    A = np.column_stack([
        2 * x / phi1**2,
        2 * y / phi2**2,
        -(w * hx / f) / phi1**2 - (w * hy / f) / phi2**2 - 2 * z / phi3**2,
    ])
    c = spec.rho / spec.n
    g_r = g_r - c * (R @ A.sum(axis=0))
    M = Q.T @ A  # Σ q aᵀ
    g_R = g_R + c * 0.5 * (M - M.T)
    return g_r, g_R


def barrier_gradient_ad(spec: RealizationSpec, r, R) -> tuple[np.ndarray, np.ndarray]:
    """The same gradients as :func:`barrier_gradient_analytic`, by automatic differentiation of
    the CasADi graph of (19) (:func:`mnbv_opt.symbolic.barrier_graphs`): the Euclidean gradient
    ``G = ∂ψ̂/∂R`` projected to ``(RᵀG - GᵀR)/2``."""
    g = barrier_graphs(spec.camera, spec.n)
    _, g_r, g_R = g.gradient(r, R, spec.targets.T, spec.view, spec.objective, spec.rho)
    return np.array(g_r).ravel(), np.array(g_R)


def barrier_value(spec: RealizationSpec, r, R) -> tuple[float, float, float]:
    """``(ψ, ψ̂, margin)`` at pose (r, R) from the CasADi graph (margin: smallest signed slack of (14),
    metres; ψ̂ is the formula (19) even where margin ≤ 0, unlike :func:`mnbv_opt.realization.evaluate`)."""
    g = barrier_graphs(spec.camera, spec.n)
    psi, psi_hat, m = g.value(r, R, spec.targets.T, spec.view, spec.objective, spec.rho)
    return float(psi), float(psi_hat), float(m)


__all__ = [
    "realize_flow",
    "flow_consts",
    "barrier_gradient_analytic",
    "barrier_gradient_ad",
    "barrier_value",
    "flow_runner",
    "default_chunk",
    "STATE",
]
