"""The world-frame realization of a next best view (13)-(19): the shared problem and result records.

A :class:`RealizationSpec` says where the camera is, where the targets are predicted to be, which
world point ``x̂_o`` is the objective and where it should appear in the camera frame (``p_o``).
Both solution methods — the paper's barrier gradient flow (:mod:`mnbv_opt.realize.flow`) and the
Ipopt NLP (:mod:`mnbv_opt.realize.nlp`) — take a spec and return a :class:`Realization`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from mnbv_opt.checks import as_points, as_rotation
from mnbv_opt.errors import InputError
from mnbv_opt.geometry import exp_so3, fov_bounds, fov_slack_min, log_so3
from mnbv_opt.model.camera import StereoCamera
from mnbv_opt.realize.options import GAIN, RHO


@dataclass(frozen=True)
class RealizationSpec:
    """One mNBV realization instance.

    Attributes
    ----------
    camera
        The stereo camera.
    position
        The camera position r of the current pose ``(r, R)``.
    rotation
        The camera rotation R of the current pose; R's columns are the camera axes in the world.
    targets
        (n, 3) predicted world positions ``x̂_i`` of every target that must stay in view.
    objective
        (3,) world point ``x̂_o`` of the objective (a target or the centroid).
    view
        (3,) desired relative position ``p_o`` of the objective (the relative next best view).
    rho
        Barrier weight ρ of (19).
    gain
        K of (20a) (defaults of both: the paper's, :data:`RHO`, :data:`GAIN`).
    margin
        Safety margin (m) on the signed field-of-view slacks of (14) (0: the set itself).
    restoring
        The start may violate the margin, and a target may lie outside the view to a side (every
        target still in front of the stereo pair): the NLP's hard constraints then restore the
        margin from the infeasible start (the hybrid loop's recovery when targets drift outward
        between frames). The flow needs a start
        inside its margin and refuses such a spec.
    """

    camera: StereoCamera
    position: np.ndarray
    rotation: np.ndarray
    targets: np.ndarray
    objective: np.ndarray
    view: np.ndarray
    rho: float = RHO
    gain: float = GAIN
    margin: float = 0.0
    restoring: bool = False

    def __post_init__(self):
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731
        set_("position", _vec(self.position, "camera position"))
        set_("rotation", as_rotation(self.rotation, "camera rotation"))
        X, _ = as_points(self.targets, "target positions")
        set_("targets", X)
        set_("objective", _vec(self.objective, "objective position"))
        set_("view", _vec(self.view, "desired view"))
        if not self.view[2] > 0:
            raise InputError(f"desired view {self.view.tolist()} is behind the camera (z <= 0)")
        for k in ("rho", "gain"):
            v = float(getattr(self, k))
            if not (np.isfinite(v) and v > 0):
                raise InputError(f"{k} must be positive, got {v}")
            set_(k, v)
        m = float(self.margin)
        if not (np.isfinite(m) and m >= 0):
            raise InputError(f"margin must be >= 0 m, got {m}")
        set_("margin", m)

    @property
    def n(self) -> int:
        return self.targets.shape[0]

    def relative_targets(self, r=None, R=None) -> np.ndarray:
        """(15): ``Rᵀ (x̂_i - r)`` for every target, (n, 3), at the given pose (default: the start)."""
        r = self.position if r is None else r
        R = self.rotation if R is None else R
        return (self.targets - r) @ R

    def check_start(self) -> None:
        """Raise :class:`InputError` if a target is outside the (margin-shrunk) signed field of view
        (with ``restoring``: not in front of the stereo pair, ``z <= b f / w``)."""
        P = self.relative_targets()
        if self.restoring:  # only in front of the stereo pair: a target to the side can be turned toward
            slack = P[:, 2] - fov_bounds(self.camera, P[:, 2])[2]
            need = 0.0
        else:
            slack = fov_slack_min(self.camera, P)
            need = self.margin
        bad = np.flatnonzero(slack <= need)
        if bad.size:
            i = int(bad[0])
            raise InputError(
                f"target {i} at {self.targets[i].tolist()} is outside the field of view at the start "
                f"(signed margin {slack[i]:.4g} m{'' if need == 0 else f' <= safety margin {self.margin} m'})"
            )


def _vec(v, name) -> np.ndarray:
    pts, single = as_points(v, name)
    if not single:
        raise InputError(f"{name} must have shape (3,), got {np.shape(v)}")
    return pts[0].copy()


@dataclass
class Realization:
    """A realized pose and how it was reached.

    status : the method's own word ("converged", "travel_limit", "turn_limit", "max_iter", Ipopt's return status, ...).
    success : whether the pose is a valid answer (feasible, method terminated normally).
    psi, psi_hat : (13) and (19) at the returned pose; min_fov_margin : smallest signed slack of (14)
    over all targets, metres (> 0: all in view). iterations, seconds : the method's effort.
    """

    method: str
    status: str
    success: bool
    position: np.ndarray
    rotation: np.ndarray
    psi: float
    psi_hat: float
    min_fov_margin: float
    iterations: int
    seconds: float
    message: str = ""
    extra: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        """The JSON RESULT record of ``mnbv solve --json``."""
        return {
            "status": self.status,
            "position": [float(v) for v in self.position],
            "rotation": [[float(v) for v in row] for row in self.rotation],
            "psi": float(self.psi),
            "psi_hat": float(self.psi_hat),
            "min_fov_margin": float(self.min_fov_margin),
            "iterations": int(self.iterations),
            "seconds": float(self.seconds),
        }


def evaluate(spec: RealizationSpec, r, R) -> tuple[float, float, float]:
    """Reference numpy evaluation at pose (r, R): ``(ψ, ψ̂, min signed field-of-view margin)``.

    ψ̂ is +inf when a target leaves the signed set (the barrier is only meaningful inside it).
    """
    r = np.asarray(r, float)
    R = np.asarray(R, float)
    e = R @ spec.view - spec.objective + r
    psi = float(e @ e)
    P = spec.relative_targets(r, R)
    margin = float(fov_slack_min(spec.camera, P).min())
    if margin <= 0:
        return psi, float("inf"), margin
    phi = spec.camera.fov_margins(P)
    psi_hat = psi + spec.rho / spec.n * float(np.sum(1.0 / phi))
    return psi, psi_hat, margin


def clip_motion(spec: RealizationSpec, r1, R1, max_travel: float, halvings: int = 12, required: float | None = None,
                max_turn: float = math.inf):
    """Move from the spec's pose toward ``(r1, R1)`` with the translation limited to ``max_travel`` and
    the rotation to ``max_turn``.

    The camera position moves on the straight line, ``r(t) = r0 + t (r1 - r0)`` with
    ``t = min(1, max_travel / ‖r1 - r0‖)``; the rotation on the geodesic, ``R(s) = R0 Exp(s w)`` with
    ``w = Log(R0ᵀ R1)``, and never further than ``s = max_turn / |w|`` (the angle of ``R0ᵀ R(s)`` is
    ``s |w|``; as :func:`~mnbv_opt.geometry.limit_rotation`). Rotation costs no travel (as in the
    barrier flow, whose travel is the camera's path Σ|Δr|), so ``s = 1`` is tried first, then
    ``s = t``. The interpolated pose need not keep every target in view (the field of view is not
    convex in the pose), so t (and s) are halved until every target is inside the view with
    ``required`` (default: the spec's margin) to spare. Returns ``(r, R, t)``: t = 0 means the pose
    is kept; when neither limit binds, ``(r1, R1)`` itself (copies) with t = 1 (not checked); a
    rotation cut to ``max_turn`` is a new matrix, also with t = 1 when the translation is not cut.
    """
    r0, R0 = spec.position, spec.rotation
    r1, R1 = np.asarray(r1, float), np.asarray(R1, float)
    need = spec.margin if required is None else float(required)
    d = float(np.linalg.norm(r1 - r0))
    t = 1.0 if d <= max_travel else max_travel / d
    limited = max_turn < math.inf
    if t >= 1.0 and not limited:
        return r1.copy(), R1.copy(), 1.0
    w = log_so3(R0.T @ R1)
    th = float(np.linalg.norm(w))
    cap = max(float(max_turn), 0.0) / th if limited and th > max_turn else 1.0  # the largest s allowed
    if t >= 1.0 and cap >= 1.0:
        return r1.copy(), R1.copy(), 1.0

    def ok(r, R):
        return float(fov_slack_min(spec.camera, (spec.targets - r) @ R).min()) >= need

    for _ in range(halvings):
        r = r1.copy() if t >= 1.0 else r0 + t * (r1 - r0)
        for s_ in (1.0,) if t >= 1.0 else (1.0, t):
            s_ = min(s_, cap)
            R = R1 if s_ == 1.0 else R0 @ exp_so3(s_ * w)
            if ok(r, R):
                return r, R.copy(), t
        t *= 0.5
    return r0.copy(), R0.copy(), 0.0
