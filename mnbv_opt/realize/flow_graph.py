"""The compiled barrier flow: the state vector, one controlled step as a CasADi graph, chunks of
steps, and the runner that calls them through zero-copy buffers.

:func:`mnbv_opt.realize.flow.realize_flow` is the public call; this module is its engine (and the
hybrid loop's, through :meth:`FlowRunner.solve`). One complete controlled step (the W-step,
Rodrigues, barrier value and gradients at the candidate, error estimate, acceptance test, Δt
adaptation, travel and turn accounting, stopping tests) is one CasADi graph, built once per
``(camera, n)``: SX for small n; for large n an MX graph around the per-target kernel mapped over
the targets (:func:`mnbv_opt.realize.barrier.barrier_graphs`), so its size does not grow with n. A
chunk of N steps is one Function — N/4 calls of 4 inlined steps compiled to C by
:mod:`mnbv_opt.compiled` (or, without a compiler, the N steps unrolled in SX for CasADi's virtual
machine) — called through ``Function.buffer()``; Python only tests the status between chunks. All
instance data (targets, ``p_o``, ``x̂_o``, ρ, K, margin, travel, turn, the options' stop vector) are
inputs, so the Functions are reused across instances. The state (one column of a chunk's output) is
laid out as in :data:`STATE`; a stopped state passes through the remaining steps of its chunk
unchanged.

(Over 500 lines and kept whole on purpose: the state layout :data:`STATE`, the parameter layout
:data:`PAR`, the step graph that reads both by index and the runner that packs them are one
contract; split across files, a change to one layout would be read away from the code it breaks.)
"""

from __future__ import annotations

import math
import os
import threading
import time
from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np

from mnbv_opt.compiled import compile_enabled, compiled
from mnbv_opt.model.camera import StereoCamera
from mnbv_opt.model.symbolic import sx_exp_so3
from mnbv_opt.realize.barrier import barrier_graphs, sx_w_step
from mnbv_opt.realize.options import STOP_PARAMETERS, FlowOptions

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
    "balance": 30,  # accepted steps in a row at which the barrier held ψ (see :func:`balance_ratio`)
    "turn": 31,  # rotation angle Σ|δθ| over accepted steps, rad (the rotation's path, as "path" is the position's;
    #              capped by max_turn as "path" is by max_travel)
    "floor": 32,  # ψ's floor at the current pose, |∇_r ψ̂ - ∇_r ψ|² / 4 (see :func:`psi_floor`), m²
}
NX = 33
#: indices of the entries a caller of :meth:`FlowRunner.solve` reads off the final state
I_DT, I_PSI_HAT, I_MARGIN, I_ITER, I_STATUS = (STATE[k] for k in ("dt", "psi_hat", "margin", "iter", "status"))
_I_MARGIN, _I_STATUS, _I_ACC = I_MARGIN, I_STATUS, STATE["last_accepted"]

#: status codes of the state vector and their names in :class:`Realization`.
STATUS = {1: "converged", 2: "converged", 3: "travel_limit", 4: "max_iter", 5: "converged", 6: "converged",
          7: "converged", 8: "converged", 9: "turn_limit"}
STATUS_DETAIL = {
    1: "gradient norm below grad_tol",
    2: "change of the barrier objective below psi_tol",
    3: "camera path reached max_travel",
    4: "iteration cap reached",
    5: "psi below view_tol (view realized)",
    6: "stalled: neither psi nor psi_hat improving (view realized as closely as the barrier allows)",
    7: "balanced: the barrier holds psi at its floor (view realized as closely as the barrier allows)",
    8: "psi within floor_factor of its floor (view realized as closely as the barrier allows)",
    9: "camera rotation reached max_turn",
}
#: how a run of the flow ended, in the words of a frame's end (:data:`mnbv_opt.planners.base.FRAME_ENDS`):
#: the view reached (ψ below view_tol), ψ at the barrier's floor (the floor, balance or stall stop),
#: the flow at rest before either (gradient or ψ̂'s decrease below tolerance), the travel limit, max_iter,
#: the rotation limit
FRAME_END = {1: "at_rest", 2: "at_rest", 3: "travel_limit", 4: "max_iter", 5: "view_reached", 6: "at_floor",
             7: "at_floor", 8: "at_floor", 9: "turn_limit"}

# parameter vector after the 3n target coordinates
#: (floor_margin: the smallest signed slack at which the floor stop may call the view realized, m; the
#: hybrid loop's safety margin, which its flow's acceptance margin may be below while it restores it;
#: max_turn: the cap on the rotation angle Σ|δθ| along the path, rad, as max_travel is on the path length)
PAR = ("p_o", "x_o", "rho", "gain", "margin", "max_travel", "max_turn", "floor_margin", *STOP_PARAMETERS)
NPAR = len(PAR) + 4  # p_o and x_o are 3-vectors
#: the index of each scalar of PAR in the scalar parameters (after the 3n targets and the n mask slots)
Q = {name: 6 + k for k, name in enumerate(PAR[2:])}
_Q_RHO, _Q_GAIN, _Q_MARGIN, _Q_TRAVEL, _Q_TURN, _Q_FLOOR = (Q[k] for k in ("rho", "gain", "margin", "max_travel",
                                                                          "max_turn", "floor_margin"))
_Q_STOPS = Q[STOP_PARAMETERS[0]]

#: largest chunk (steps per CasADi call); :func:`default_chunk` shortens it for many targets.
CHUNK = 32
NO_LIMIT = 1e300  # stands for "no travel limit" and "no turn limit" inside the graph
#: the balance stop (:attr:`FlowOptions.balance_tol <mnbv_opt.realize.options.FlowOptions>`) counts
#: a step only where ``|∇_r ψ̂| <= BALANCE_PULL |∇_r ψ|`` (the barrier holds ψ; see :func:`balance_ratio`) ...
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
_START_TOL = 1e-9  # m: below margin + this, the start is checked by RealizationSpec.check_start


# ------------------------------------------------------------------------------------- graphs
def balance_ratio(r, R, p_o, x_o, K, g_r, w):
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


def psi_floor(r, R, p_o, x_o, g_r):
    """ψ's floor at the pose (r, R) for the frame's view: ``|∇_r ψ̂ - ∇_r ψ|² / 4``, the ψ at which the
    barrier's translational push ``∇_r ψ̂ - ∇_r ψ`` (the barrier term of (25a)) balances ψ's pull
    ``∇_r ψ = 2 (R p_o - x̂_o + r)`` (21a): where ``∇_r ψ̂ = 0``, ``|R p_o - x̂_o + r| = |∇_r ψ̂ - ∇_r ψ| / 2``.
    It is the smallest ψ the flow can hold with the rotation R (the minimum over r of ψ̂ has ψ there
    to first order), ``((ρ/2n) |Σᵢ aᵢ|)²`` of :mod:`mnbv_opt.realize.flow`. SX or MX; ``g_r`` is ∇_r ψ̂."""
    b = g_r - 2 * (ca.mtimes(R, p_o) - x_o + r)
    return 0.25 * ca.dot(b, b)


def _scalars(q):
    """Name the scalar parameters (after the targets): ``p_o``, ``x_o`` and the entries of PAR."""
    out = {"p_o": q[0:3], "x_o": q[3:6]}
    for name, k in Q.items():
        out[name] = q[k]
    return out


def _build_pieces() -> tuple[ca.Function, ca.Function]:
    """The two target-independent SX halves of one controlled step (see :func:`_build_step`):

    ``propose(s, q) -> (r_c, vec R_c, dt_eff, capped, attempt, turn)`` (``capped``: 0, or 1 for a step shortened
    to the travel left, 2 to the turn left; ``turn``: the step's rotation angle) and
    ``decide(s, q, dt_eff, capped, attempt, turn, r_c, vec R_c, psi_hat_c, psi_c, margin_c, g_c, w_c) -> s_next``,
    where ``q`` are the :data:`NPAR` scalar parameters and the ``*_c`` values come from the barrier core at the
    candidate pose.
    """
    s = ca.SX.sym("s", NX)
    q = ca.SX.sym("q", NPAR)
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
    at_floor = ca.logic_and(ca.logic_and(P["floor_factor"] > 0, s[STATE["psi"]] <= P["floor_factor"] * s[STATE["floor"]]),
                            s[STATE["margin"]] >= P["floor_margin"])
    stalled = ca.logic_and(P["stall_steps"] > 0, s[STATE["stall"]] >= P["stall_steps"])
    balanced = ca.logic_and(P["balance_tol"] > 0, s[STATE["balance"]] >= BALANCE_STEPS)
    hit_iter = it >= P["max_iter"]
    remaining = P["max_travel"] - path
    no_travel = remaining <= 0
    turn_left = P["max_turn"] - s[STATE["turn"]]
    no_turn = turn_left <= 0
    stop_now = ca.logic_or(ca.logic_or(ca.logic_or(conv_g, realized), ca.logic_or(stalled, balanced)),
                           ca.logic_or(ca.logic_or(hit_iter, ca.logic_or(no_travel, no_turn)), at_floor))
    attempt = ca.logic_and(running, ca.logic_not(stop_now))
    # 2.-3. the linearly implicit step of the flow (20) and the travel and turn caps (the same step,
    # shortened: scale = min(travel's scale, turn's scale)). Without a turn limit (NO_LIMIT) the turn
    # never caps and the scale is the travel's own value, so the step is bit for bit the travel-only one.
    d_r, d_t = sx_w_step(r, R, P["p_o"], P["x_o"], K, dt, K * g_r, w)
    len_r = ca.norm_2(d_r)
    capped_r = len_r > remaining
    scale_r = ca.if_else(capped_r, remaining / ca.fmax(len_r, 1e-300), 1.0)
    len_t = ca.norm_2(d_t)  # the step's rotation angle (|Log Exp(d_t)| = |d_t| below π)
    capped_t = len_t > turn_left
    scale_t = ca.if_else(capped_t, turn_left / ca.fmax(len_t, 1e-300), 1.0)
    by_turn = ca.logic_and(capped_t, scale_t < scale_r)
    scale = ca.if_else(by_turn, scale_t, scale_r)
    capped = ca.if_else(by_turn, 2, capped_r)
    dt_eff = scale * dt  # the step's flow time, to first order
    r_c = r + scale * d_r
    R_c = ca.mtimes(R, sx_exp_so3(scale * d_t))
    propose = ca.Function(
        "flow_propose", [s, q], [r_c, ca.vec(R_c), dt_eff, capped, attempt, scale * len_t],
        ["s", "q"], ["r_c", "R_c", "dt_eff", "capped", "attempt", "turn"],
    )

    dt_eff, capped, attempt, turn_c = ca.SX.sym("dt_eff"), ca.SX.sym("capped"), ca.SX.sym("attempt"), ca.SX.sym("turn")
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
        ca.if_else(capped, ca.if_else(capped == 2, 9, 3), ca.if_else(dec < P["psi_tol"], 2, 0)),
        ca.if_else(pred_next < P["psi_tol"], 2, 0),
    )
    st_new = ca.if_else(
        ca.logic_not(running), status,
        ca.if_else(conv_g, 1, ca.if_else(realized, 5, ca.if_else(at_floor, 8, ca.if_else(balanced, 7, ca.if_else(
            stalled, 6, ca.if_else(hit_iter, 4, ca.if_else(no_travel, 3, ca.if_else(no_turn, 9, st_attempt)))))))),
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
        pick(ca.if_else(ca.logic_and(balance_ratio(r_c, ca.reshape(vR_c, 3, 3), P["p_o"], P["x_o"], K, g_c, w_c)
                                     < P["balance_tol"], hat_settled),
                        s[STATE["balance"]] + 1, 0), s[STATE["balance"]]),
        pick(s[STATE["turn"]] + turn_c, s[STATE["turn"]]),
        pick(psi_floor(r_c, ca.reshape(vR_c, 3, 3), P["p_o"], P["x_o"], g_c), s[STATE["floor"]]),
    )
    decide = ca.Function(
        "flow_decide", [s, q, dt_eff, capped, attempt, turn_c, r_c, vR_c, f_c, psi_c, m_c, g_c, w_c], [s_new]
    )
    return propose, decide


def _build_step(cam: StereoCamera, n: int, masked: bool = False) -> tuple[ca.Function, ca.Function]:
    """The Functions ``init(pose (12), dt0, par) -> state`` and ``step(state, par) -> state``.

    ``par`` is ``[vec X (3n); mask (n); p_o; x_o; rho, K, margin, max_travel, max_turn, floor_margin,
    *STOP_PARAMETERS]`` (:data:`PAR`). One ``step`` is one controlled step of the discretized flow (20):
      1. stop tests at the current pose: gradient norm < grad_tol, ψ < view_tol, ψ within
         floor_factor of its floor (:func:`psi_floor`), the balance and stall counters, steps ≥
         max_iter, no travel left, no turn left;
      2. the step (δr, δθ) of Δt scaled by ``min(1, travel left / |δr|, turn left / |δθ|)`` (the
         travel and turn caps; the direction is kept);
      3. candidate ``r - Δt_eff K ∇_r ψ̂``, ``R Exp(-Δt_eff w)`` with ``∇_R ψ̂ = skew(w)`` (Rodrigues);
      4. ψ̂, ψ, margin and the gradients at the candidate (the barrier core of
         :func:`mnbv_opt.realize.barrier.barrier_graphs`: the closed forms (21)-(25), checked against AD in
         the tests), stored in the state so the next step does not recompute them;
      5. accept iff ψ̂ decreases and every signed slack of (14) exceeds the margin; accept → the
         candidate becomes the state, ``Δt ← min(grow Δt, Δt_max)`` (unchanged after a capped step);
         reject → the state is kept, ``Δt ← shrink Δt``;
      6. status: travel_limit (turn_limit) after an accepted step capped by the travel (the turn);
         converged when the accepted decrease
         or, after a rejection, the first-order decrease ``Δt (K|∇_r ψ̂|² + ‖∇_R ψ̂‖_F²)`` of the next
         try is below psi_tol.
    A stopped state (status ≠ 0) passes through unchanged, so a chunk may overrun the stop.
    SX for small n (everything inlined), MX around the mapped per-target kernel for large n.
    """
    core = barrier_graphs(cam, n).core
    propose, decide = _build_pieces()
    sym = ca.SX.sym if core.is_a("SXFunction") else ca.MX.sym
    s = sym("s", NX)
    par = sym("par", 4 * n + NPAR)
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
    bal0 = ca.if_else(balance_ratio(pose[:3], ca.reshape(pose[3:], 3, 3), p_o, x_o, Q["gain"], g0, w0) < Q["balance_tol"], 1, 0)
    z = ca.DM.zeros(1)
    init = ca.Function(
        f"flow_init_{n}", [pose, dt0, par],
        [ca.vertcat(pose, dt0, z, f0, psi0, m0, g0, w0, gn0, z, z, z, z, psi0, z, bal0, z,
                    psi_floor(pose[:3], ca.reshape(pose[3:], 3, 3), p_o, x_o, g0))], ["pose", "dt0", "par"], ["s"],
    )

    r_c, vR_c, dt_eff, capped, attempt, turn_c = propose(s, q)
    f_c, psi_c, m_c, g_c, w_c = core(r_c, ca.reshape(vR_c, 3, 3), X, p_o, x_o, rho, mask)
    s_new = decide(s, q, dt_eff, capped, attempt, turn_c, r_c, vR_c, f_c, psi_c, m_c, g_c, w_c)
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


class FlowRunner:
    """The compiled chunk of one ``(camera, n, chunk)`` with its numpy arrays and CasADi buffers.

    Calls go through ``Function.buffer()`` (well under a microsecond instead of ~15 µs for a plain call).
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
        self.par = np.zeros(4 * n + NPAR)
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
        self.scalars = self.par[4 * n :]  # p_o, x_o and the scalars of PAR
        self._options = None  # the FlowOptions whose stop vector is in the scalars
        self.build_seconds = time.perf_counter() - t0
        self.calls = 0
        self.lock = threading.Lock()

    def solve(self, targets, *, view, objective, position, rotation, rho, gain, margin, travel,
              options: FlowOptions, dt0, record=False, checked=False, mask=None, floor_margin=None,
              turn=NO_LIMIT):
        """Run the flow from ``(position, rotation)`` to its stop; the caller holds :attr:`lock`.

        ``options``: the stops and step control (:meth:`FlowOptions.stop_vector`, rewritten only when
        another options object comes in); ``travel``: the path-length cap (m; :data:`NO_LIMIT` for none);
        ``turn``: the cap on the rotation angle summed along the path (rad; :data:`NO_LIMIT`, or
        anything not below it, inf included, for none). Returns ``(s, traces)``: the final state (a copy) and, with
        ``record``, the list of the accepted states' rows; ``(None, None)`` when the start's smallest
        signed slack is not clearly above the margin and not ``checked`` (the caller checks the start).
        ``mask`` (n bools; None: all; only for a ``masked`` runner): only these targets enter the
        barrier and the field-of-view test, with ρ/n of (19) taken over them, so one compiled graph
        serves every subset of n targets. ``floor_margin`` (m; None: ``margin``): the floor stop
        (:attr:`FlowOptions.floor_factor <mnbv_opt.realize.options.FlowOptions>`) calls the view
        realized only at a pose whose smallest signed slack is at least this."""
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
        q[_Q_RHO], q[_Q_GAIN], q[_Q_MARGIN], q[_Q_TRAVEL] = rho, gain, margin, travel
        q[_Q_TURN] = turn if turn < NO_LIMIT else NO_LIMIT
        q[_Q_FLOOR] = margin if floor_margin is None else floor_margin
        if options is not self._options:
            q[_Q_STOPS:] = options.stop_vector()
            self._options = options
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
                masked: bool = False) -> FlowRunner:
    """The compiled flow of one camera and target count (built once, cached). ``chunk=None``:
    :func:`default_chunk`; ``native=None``: compile to C when :func:`mnbv_opt.compiled.compile_enabled`
    (a C compiler, ``MNBV_COMPILE`` not 0); ``masked``: the variant whose :meth:`FlowRunner.solve` takes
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
def _runner(cam: StereoCamera, n: int, chunk: int, native: bool, masked: bool = False) -> FlowRunner:
    return FlowRunner(cam, n, chunk, native, masked)




@dataclass(eq=False, slots=True)
class FlowEnd:
    """Where a run of the flow stopped, read off its final state vector (:func:`flow_end`);
    ``position`` and ``rotation`` are views of that vector."""

    position: np.ndarray
    rotation: np.ndarray
    dt: float  # the last trial step: a good ``dt0`` for a warm start
    psi: float
    psi_hat: float
    margin: float  # smallest signed slack of (14) over the targets that count, metres
    code: int  # STATUS code
    iterations: int
    accepted: int
    path_length: float
    grad_norm: float
    turn: float  # rotation angle Σ|δθ| over the accepted steps, rad
    floor: float  # ψ's floor at the pose (:func:`psi_floor`), m²

    @property
    def status(self) -> str:
        return STATUS[self.code]

    @property
    def frame_end(self) -> str:
        """How the run ended in the words of a frame's end (:data:`FRAME_END`)."""
        return FRAME_END[self.code]

    @property
    def detail(self) -> str:
        return STATUS_DETAIL[self.code]

    def feasible(self, margin: float) -> bool:
        """Whether the pose is an answer: every counted target's signed slack above ``margin``, a
        finite barrier value and a finite pose."""
        return (self.margin > margin and math.isfinite(self.psi_hat)
                and all(map(math.isfinite, self.position.tolist() + self.rotation.ravel().tolist())))


def flow_end(s: np.ndarray) -> FlowEnd:
    """The :class:`FlowEnd` of a final state vector ``s`` (laid out as :data:`STATE`)."""
    v = s.tolist()
    return FlowEnd(s[0:3], s[3:12].reshape(3, 3, order="F"), v[I_DT], v[STATE["psi"]], v[I_PSI_HAT], v[I_MARGIN],
                   int(v[I_STATUS]), int(v[I_ITER]), int(v[STATE["accepted"]]), v[STATE["path"]], v[STATE["grad_norm"]],
                   v[STATE["turn"]], v[STATE["floor"]])
