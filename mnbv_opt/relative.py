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
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mnbv_opt.camera import StereoCamera
from mnbv_opt.checks import as_points, as_rotation, as_spd
from mnbv_opt.compiled import Buffered, compiled
from mnbv_opt.errors import InputError, SolverError
from mnbv_opt.symbolic import CRITERIA, camera_graphs

#: relative "gradient vanished" threshold: the path stops where ‖∇h‖ · 1 m <= GRAD_RTOL · h(p_start);
#: the same number (times h) regularizes the speed of the arclength flow.
GRAD_RTOL = 1e-10


@dataclass(frozen=True)
class NBVResult:
    """The relative next best view: ``position`` p_o, the criterion at the start and at p_o, the
    length of the integrated path, the number of RK4 steps of the accepted solution, the gradient
    norm at the start, and the step-doubling error estimate of the endpoint (metres)."""

    position: np.ndarray
    start: np.ndarray
    value_before: float
    value_after: float
    path_length: float
    iterations: int
    gradient_norm: float
    error_estimate: float
    criterion: str


def _check_criterion(criterion: str):
    if criterion not in CRITERIA:
        raise InputError(f"unknown criterion {criterion!r}; expected one of {', '.join(CRITERIA)}")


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


def potential(camera: StereoCamera, prior, p, R=None, criterion: str = "trace") -> float:
    """``h(p)``: the criterion of the fused covariance at relative position p."""
    _check_criterion(criterion)
    A = relative_prior(prior, R)
    p = _start_point(camera, p)
    return float(camera_graphs(camera).h[criterion](p, A))


def potential_gradient(camera: StereoCamera, prior, p, R=None, criterion: str = "trace"):
    """``(h(p), ∇h(p))`` by CasADi's automatic differentiation."""
    _check_criterion(criterion)
    A = relative_prior(prior, R)
    p = _start_point(camera, p)
    hv, g = camera_graphs(camera).h_grad[criterion](p, A)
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
    max_travel: float = 1.0 / 30.0,
    criterion: str = "trace",
    tol: float = 1e-7,
    max_steps: int = 4096,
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

    The path stops early where the gradient vanishes (``‖∇h‖ <= GRAD_RTOL · h(p_start)`` per metre), so
    ``‖p_o - p_start‖ <= path_length <= max_travel`` and ``value_after <= value_before``.
    """
    _check_criterion(criterion)
    A = relative_prior(prior, R)
    p0 = _start_point(camera, p_start)
    if not (math.isfinite(max_travel) and max_travel >= 0):
        raise InputError(f"max_travel must be a non-negative number of metres, got {max_travel}")
    return planner(camera, criterion).solve(p0, A, float(max_travel), tol, max_steps)


#: RK4 steps of the first, fused step-doubling pair (N and 2N in one call)
PAIR_STEPS = 4
#: RK4 steps per call of the refinement (step counts beyond the pair are multiples of it)
CHUNK_STEPS = 16


class NBVPlanner:
    """The relative next best view of one camera and criterion, on the hot path: the step-doubling
    pair is one natively compiled Function called through a zero-copy buffer; refinement, rarely
    needed, doubles the steps with further Functions. Inputs are not validated here (see
    :func:`next_best_view`): p0 (3,) with z > 0, A the camera-frame prior (3, 3) SPD, L >= 0."""

    def __init__(self, camera: StereoCamera, criterion: str = "trace"):
        _check_criterion(criterion)
        self.camera = camera
        self.criterion = criterion
        self.graphs = camera_graphs(camera)
        self._pair = Buffered(compiled(self.graphs.nbv_pair(criterion, PAIR_STEPS)))
        self._chunk = None

    def _integrate(self, p0, A, L, eps, steps):
        """``steps`` RK4 steps (a multiple of :data:`CHUNK_STEPS`) by repeated calls of the compiled chunk."""
        if self._chunk is None:
            self._chunk = Buffered(compiled(self.graphs.nbv_rk4_chunk(self.criterion, CHUNK_STEPS)))
        b = self._chunk
        y, args = b.res[0], b.args
        args[0][:3] = p0
        args[0][3] = 0.0
        args[1][:] = A.ravel(order="F")
        args[2][0] = L / steps
        args[3][0] = eps
        for _ in range(steps // CHUNK_STEPS):
            b()
            args[0][:] = y
        return y[:3].copy(), float(y[3])

    def solve(self, p0: np.ndarray, A: np.ndarray, L: float, tol: float = 1e-7, max_steps: int = 4096) -> NBVResult:
        args = self._pair.args
        args[0][:] = p0
        args[1][:] = A.ravel(order="F")
        args[2][0] = L
        args[3][0] = GRAD_RTOL
        h0, gn, pa, _, pb, lb, hb = self._pair()
        h0, gnorm = float(h0[0]), float(gn[0])
        if not (math.isfinite(h0) and math.isfinite(gnorm)):
            raise SolverError(f"uncertainty potential is not finite at {p0.tolist()}")
        if gnorm <= GRAD_RTOL * abs(h0) or L == 0:
            return NBVResult(p0.copy(), p0.copy(), h0, h0, 0.0, 0, gnorm, 0.0, self.criterion)
        steps = 2 * PAIR_STEPS
        # Richardson estimate of the error of the 2N-step endpoint (RK4: error ∝ N⁻⁴)
        err = float(np.linalg.norm(pb - pa)) / 15.0
        p_end, length = pb.copy(), float(lb[0])
        h_end = float(hb[0])
        while err > tol and steps < max_steps:
            # jump to the step count the error model asks for (a power of two, at least 2x)
            want = steps * (err / tol) ** 0.25 * 1.2
            new = min(max_steps, max(2 * steps, 1 << math.ceil(math.log2(want))))
            p_new, length = self._integrate(p0, A, L, GRAD_RTOL * abs(h0), new)
            err = float(np.linalg.norm(p_new - p_end)) / ((new / steps) ** 4 - 1.0)
            p_end, steps = p_new, new
            h_end = None
        if h_end is None:
            h_end = float(self.graphs.h[self.criterion](p_end, A))
        length = min(length, L)
        if not (np.all(np.isfinite(p_end)) and p_end[2] > 0 and h_end <= h0):
            raise SolverError(
                f"next best view integration failed from {p0.tolist()} (end {p_end.tolist()}, h {h0:.3e} -> {h_end:.3e})"
            )
        return NBVResult(p_end, p0.copy(), h0, h_end, length, steps, gnorm, err, self.criterion)


_PLANNERS: dict[tuple, NBVPlanner] = {}


def planner(camera: StereoCamera, criterion: str = "trace") -> NBVPlanner:
    """The cached :class:`NBVPlanner` of a camera and criterion (built and compiled once per process)."""
    key = (camera, criterion)
    P = _PLANNERS.get(key)
    if P is None:
        P = _PLANNERS[key] = NBVPlanner(camera, criterion)
    return P
