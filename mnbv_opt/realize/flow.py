"""Realization of the next best view by the paper's barrier gradient flow (19)-(25).

The barrier objective (19) is ``ψ̂(r, R) = ψ(r, R) + (ρ/n) Σᵢ Σⱼ 1/φᵢⱼ`` with ψ of (13) and the
squared field-of-view functions φ of (17). The flow (20) is ``ṙ = -K ∇_r ψ̂``, ``Ṙ = -R ∇_R ψ̂``
with the gradients (21)-(25), ``∇_R ψ̂ = skew(w)``. In local coordinates ``z = (δr, θ)`` of the pose
``(r + δr, R Exp(θ))`` it reads ``ż = -G``, ``G = (K ∇_r ψ̂, w)``.

**Integration.** The flow is stiff: ψ's part of G has two modes with rates ~2|p_o|² (the camera
turning to put the objective on the view; 3-25 on Olympic-like instances) while the barrier moves
the camera along ψ's minimizers at rates 10³ times slower, so explicit Euler needs Δt below the
fast modes' stability limit and hundreds of steps per frame. Each step here is a linearly implicit
(W-method) Euler step with ψ's Jacobian J_ψ (:func:`mnbv_opt.realize.barrier.sx_w_step`):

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
region behind the camera, so ``φ > 0`` alone would let a large step jump there (:mod:`mnbv_opt.geometry`). A
rejected step keeps the pose and shrinks Δt; an accepted one sets the next Δt from the error model.
With a travel limit a step's translation is capped (the same step, shortened) so that the camera
path never exceeds it; likewise with a rotation limit the step is shortened so that the rotation
angles of the accepted steps, summed, never exceed it (the step scaled by the smaller of the two
factors). The sum bounds the angle of ``R_startᵀ R_end`` (the triangle inequality of the geodesic
distance on SO(3)), so the end pose is within the limit however the path turns.

**Stops.** Gradient norm, decrease of ψ̂ below ``psi_tol``, ``max_iter``, the travel limit, the
rotation limit, ψ below
``view_tol`` (the view realized), and two for "the view realized as closely as the barrier allows":
*balance* (default): for 20 accepted steps in a row the flow has changed ψ at less than
``balance_tol`` (5 %) of the rate ψ alone would, ψ̂'s translational gradient has been at most half
of ψ's (the barrier holds ψ) and ψ̂ has fallen at a relative rate below 1e-4 per unit of flow time
(:func:`mnbv_opt.realize.flow_graph.balance_ratio`; the window and the ψ̂ test keep transients and slow escapes from a binding
field of view from passing for the floor); *stall*: 50 accepted steps with ψ down by less than
0.1 % and ψ̂ falling at a rate below 1e-5 per unit of flow time. Why they are needed: ψ's floor is not 0. Where ∇_r ψ̂ = 0,
``2 (R p_o - x̂_o + r) = (ρ/n) R Σᵢ aᵢ`` (the barrier pushes the camera back), so ψ settles near
``((ρ/2n) |Σᵢ aᵢ|)²``: ~4e-7 m² on the bundled Olympic instance (targets 4.4-4.9 m away), 5e-5 to
1e-4 m² for targets 1.5-3 m away, both with ρ = 1e-2; it scales with ρ². The minimizer of ψ̂ along
ψ's family of minimizers is often metres away (10 m on the bundled Olympic instance), so after ψ has
settled the flow keeps drifting; without these stops it ends at ``max_iter`` or the travel limit.
A third, the *floor* stop (``floor_factor``, off by default), tests ψ against that floor directly:
ψ at most ``floor_factor`` times ``|∇_r ψ̂ - ∇_r ψ|² / 4`` at the current pose (the ψ at which the
barrier's push balances ψ's pull, :func:`mnbv_opt.realize.flow_graph.psi_floor`), at a pose whose
smallest slack is at least ``floor_margin`` (the safety margin; :meth:`FlowRunner.solve
<mnbv_opt.realize.flow_graph.FlowRunner.solve>`). Where the barrier dominates (a binding field of
view: ψ far below its floor) it stops at once, which is why single realizations use the balance stop.
The hybrid loop turns balance and stall off (:meth:`FlowOptions.for_frames <mnbv_opt.realize.options.FlowOptions.for_frames>`):
a frame moves the camera until the view is realized or the frame's travel is used up, as in the
paper, with "realized" as the scenario's frame stop says (``[planner] frame_stop``,
:data:`~mnbv_opt.realize.options.FRAME_STOPS`): ψ below 1 mm² (``"view_tol"``, the default), or ψ
within 1.5 times its floor at a pose that keeps the loop's safety margin (``"floor"``).

The compiled engine (the state vector, the step graph, chunks and the runner) is
:mod:`mnbv_opt.realize.flow_graph`.
"""

from __future__ import annotations

import time

import numpy as np

from mnbv_opt.errors import InputError
from mnbv_opt.geometry import fov_bounds, fov_phi
from mnbv_opt.realize.barrier import barrier_graphs
from mnbv_opt.realize.flow_graph import NO_LIMIT, STATE, flow_end, flow_runner
from mnbv_opt.realize.options import FlowOptions
from mnbv_opt.realize.spec import Realization, RealizationSpec

# ---------------------------------------------------------------------------------- the flow
#: the default options of a single realization (see :class:`~mnbv_opt.realize.options.FlowOptions`)
DEFAULT_OPTIONS = FlowOptions()


def realize_flow(spec: RealizationSpec, options: FlowOptions | None = None, *, record: bool = False,
                 **overrides) -> Realization:
    """Realize the view ``spec.view`` of ``spec.objective`` by the barrier gradient flow (19)-(20).

    Parameters
    ----------
    spec : RealizationSpec
        The instance; ``spec.rho`` is ρ of (19), ``spec.gain`` K of (20a), ``spec.margin`` the
        safety margin (m) every signed slack of (14) must exceed at every accepted step.
    options : FlowOptions, optional
        Stops, step control and execution (default :data:`DEFAULT_OPTIONS`, the single-instance
        stops with the balance stop on).
    record : bool
        Also return the traces along the path (see ``extra``).
    **overrides
        Fields of :class:`~mnbv_opt.realize.options.FlowOptions` to change for this call, e.g.
        ``max_travel=1/30``, ``max_turn=math.radians(1)`` or ``balance_tol=0`` (validated like the options).

    Returns
    -------
    Realization
        ``method = "flow"``, status ``"converged"``, ``"travel_limit"``, ``"turn_limit"`` or ``"max_iter"``;
        ``success`` is True when the flow stopped normally (not at ``max_iter``) at a feasible
        pose (feasible always, by construction: the start is checked and every accepted step keeps
        every target in view). ``extra`` holds
        ``path_length``, ``turn`` (the rotation angle summed over the accepted steps, rad),
        ``psi_floor`` (ψ's floor at the pose, :func:`~mnbv_opt.realize.flow_graph.psi_floor`, m²),
        ``grad_norm``, ``dt`` (the last Δt, a good ``dt0`` for a warm start),
        ``accepted``, ``rejected``, ``stop`` (why it stopped), ``build_seconds`` (0 when the graphs
        were cached) and, with ``record=True``, per accepted step (index 0 is the start)
        ``trace_psi_hat``, ``trace_psi``, ``trace_margin``, ``trace_path``, ``trace_turn`` (k+1,),
        ``trace_position`` (k+1, 3) and ``trace_rotation`` (k+1, 3, 3).

    Raises
    ------
    InputError
        A target outside the field of view at the start (the error of ``spec.check_start()``,
        which names the target), or a bad option.
    """
    t_start = time.perf_counter()
    if spec.restoring:
        raise InputError("the barrier flow needs a start inside its safety margin (spec.restoring is set)")
    opts = (DEFAULT_OPTIONS if options is None else options).with_(**overrides)
    travel = NO_LIMIT if opts.max_travel is None else opts.max_travel
    turn = NO_LIMIT if opts.max_turn is None else opts.max_turn
    run = flow_runner(spec.camera, spec.n, opts.chunk, opts.native)
    kw = dict(view=spec.view, objective=spec.objective, position=spec.position, rotation=spec.rotation,
              rho=spec.rho, gain=spec.gain, margin=spec.margin, travel=travel, turn=turn, options=opts,
              dt0=opts.dt0, record=record)
    with run.lock:
        built = run.calls == 0
        s, traces = run.solve(spec.targets, **kw)
        if s is None:
            # The start test of (14). The init graph has just computed the smallest signed slack at the
            # start; spec.check_start() (numpy, ~40 µs) is consulted whenever that is not clearly above
            # the safety margin, so its InputError naming the target is raised exactly when it would be.
            spec.check_start()
            s, traces = run.solve(spec.targets, checked=True, **kw)
    end = flow_end(s)
    # the one-off construction of the compiled Functions (first use of this camera and n in the
    # process) is reported in extra["build_seconds"], not in the realization's time
    seconds = time.perf_counter() - t_start - (run.build_seconds if built else 0.0)
    feasible = end.feasible(spec.margin)
    # success: a feasible pose reached by a normal stop; a run cut off by max_iter is not a success
    success = feasible and end.status != "max_iter"
    extra = {
        "path_length": end.path_length,
        "turn": end.turn,
        "psi_floor": end.floor,
        "grad_norm": end.grad_norm,
        "dt": end.dt,
        "accepted": end.accepted,
        "rejected": end.iterations - end.accepted,
        "stop": end.detail,
        "build_seconds": run.build_seconds if built else 0.0,
    }
    if record:
        T = np.vstack(traces)
        extra.update(
            trace_psi_hat=T[:, STATE["psi_hat"]].copy(),
            trace_psi=T[:, STATE["psi"]].copy(),
            trace_margin=T[:, STATE["margin"]].copy(),
            trace_path=T[:, STATE["path"]].copy(),
            trace_turn=T[:, STATE["turn"]].copy(),
            trace_position=T[:, STATE["r"]].copy(),
            trace_rotation=T[:, STATE["R"]].reshape(-1, 3, 3).transpose(0, 2, 1).copy(),
        )
    return Realization(
        method="flow",
        status=end.status,
        success=success,
        position=end.position.copy(),
        rotation=end.rotation.copy(),
        psi=end.psi,
        psi_hat=end.psi_hat,
        min_fov_margin=end.margin,
        iterations=end.iterations,
        seconds=seconds,
        message=f"barrier flow: {end.detail} after {end.iterations} steps ({end.accepted} accepted)"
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
    w, f = cam.width, cam.focal
    p_o, x_o = spec.view, spec.objective
    e = R @ p_o - x_o + r
    u = R.T @ (r - x_o)
    g_r = 2 * e
    g_R = np.outer(u, p_o) - np.outer(p_o, u)
    Q = (spec.targets - r) @ R  # rows q_i = Rᵀ (x̂_i - r)
    x, y, z = Q.T
    hx, hy, zmin = fov_bounds(cam, z)
    phi1, phi2, phi3 = fov_phi(cam, x, y, z)  # (17)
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
    the CasADi graph of (19) (:func:`mnbv_opt.realize.barrier.barrier_graphs`): the Euclidean gradient
    ``G = ∂ψ̂/∂R`` projected to ``(RᵀG - GᵀR)/2``."""
    g = barrier_graphs(spec.camera, spec.n)
    _, g_r, g_R = g.gradient(r, R, spec.targets.T, spec.view, spec.objective, spec.rho)
    return np.array(g_r).ravel(), np.array(g_R)


def barrier_value(spec: RealizationSpec, r, R) -> tuple[float, float, float]:
    """``(ψ, ψ̂, margin)`` at pose (r, R) from the CasADi graph (margin: smallest signed slack of (14),
    metres; ψ̂ is the formula (19) even where margin ≤ 0, unlike :func:`mnbv_opt.realize.spec.evaluate`)."""
    g = barrier_graphs(spec.camera, spec.n)
    psi, psi_hat, m = g.value(r, R, spec.targets.T, spec.view, spec.objective, spec.rho)
    return float(psi), float(psi_hat), float(m)


__all__ = [
    "realize_flow",
    "DEFAULT_OPTIONS",
    "barrier_gradient_analytic",
    "barrier_gradient_ad",
    "barrier_value",
]
