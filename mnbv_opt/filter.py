"""One Kalman filter per target, all targets at once (2)-(4), constant-acceleration model.

State per target ``z = [x, y, z, ẋ, ẏ, ż, ẍ, ÿ, z̈]`` (the paper's ``[xᵀ ẋᵀ ẍᵀ]ᵀ``), ``H = [I₃ 0 0]``.
Arrays are batched over targets: states ``(n, 9)``, covariances ``(n, 9, 9)``; every operation is a
vectorized numpy expression (no Python loop over targets).

Process noise (the paper cites Li & Jilkov, "Survey of maneuvering target tracking, Part I",
IEEE TAES 39(4), 2003, without numbers; the two standard blocks of that survey, Sec. 4):

- ``"jerk"``: white-noise jerk with spectral density q (m²/s⁵),
  ``q [[T⁵/20, T⁴/8, T³/6], [T⁴/8, T³/3, T²/2], [T³/6, T²/2, T]]`` per axis;
- ``"wiener"``: Wiener-sequence acceleration with variance q = σ² ((m/s²)² per step),
  ``σ² [[T⁴/4, T³/2, T²/2], [T³/2, T², T], [T²/2, T, 1]]`` per axis.

Initialization (:func:`initialize`): from the first observation ``(y, Σ)``, the position block is
``y`` with covariance ``Σ``; velocity and acceleration start at zero with isotropic standard
deviations ``velocity_std`` (m/s) and ``acceleration_std`` (m/s²) — a single-point initialization in
the spirit of the survey's "simple initialization", with the speeds a user expects of the targets.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mnbv_opt.checks import as_spd
from mnbv_opt.errors import InputError

PROCESS_NOISE = ("jerk", "wiener")


def _axis_blocks(dt: float, kind: str, q: float) -> tuple[np.ndarray, np.ndarray]:
    F1 = np.array([[1.0, dt, dt * dt / 2], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
    if kind == "jerk":
        W1 = q * np.array(
            [
                [dt**5 / 20, dt**4 / 8, dt**3 / 6],
                [dt**4 / 8, dt**3 / 3, dt**2 / 2],
                [dt**3 / 6, dt**2 / 2, dt],
            ]
        )
    elif kind == "wiener":
        W1 = q * np.array(
            [
                [dt**4 / 4, dt**3 / 2, dt**2 / 2],
                [dt**3 / 2, dt**2, dt],
                [dt**2 / 2, dt, 1.0],
            ]
        )
    else:
        raise InputError(f"unknown process noise {kind!r}; expected one of {', '.join(PROCESS_NOISE)}")
    return F1, W1


@dataclass(frozen=True)
class MotionModel:
    """Constant-acceleration model: time step ``dt`` (s), process noise form and its intensity ``q``."""

    dt: float
    process_noise: str = "jerk"
    q: float = 1.0

    def __post_init__(self):
        if not (np.isfinite(self.dt) and self.dt > 0):
            raise InputError(f"motion model dt must be positive, got {self.dt}")
        if not (np.isfinite(self.q) and self.q >= 0):
            raise InputError(f"motion model process noise intensity q must be >= 0, got {self.q}")
        if self.process_noise not in PROCESS_NOISE:
            raise InputError(
                f"unknown process noise {self.process_noise!r}; expected one of {', '.join(PROCESS_NOISE)}"
            )

    @property
    def F(self) -> np.ndarray:
        """State transition (9x9): the per-axis block ``[[1, T, T²/2], [0, 1, T], [0, 0, 1]]`` ⊗ I₃."""
        return np.kron(_axis_blocks(self.dt, self.process_noise, self.q)[0], np.eye(3))

    @property
    def W(self) -> np.ndarray:
        """Process noise covariance (9x9), the per-axis block ⊗ I₃."""
        return np.kron(_axis_blocks(self.dt, self.process_noise, self.q)[1], np.eye(3))


@dataclass
class TargetFilters:
    """Kalman filters of n targets: ``x`` (n, 9) estimates and ``P`` (n, 9, 9) covariances."""

    x: np.ndarray
    P: np.ndarray

    @property
    def n(self) -> int:
        return self.x.shape[0]

    @property
    def positions(self) -> np.ndarray:
        """``H ẑ``, (n, 3)."""
        return self.x[:, :3]

    @property
    def position_covariances(self) -> np.ndarray:
        """``H U Hᵀ``, (n, 3, 3)."""
        return self.P[:, :3, :3]

    def copy(self) -> TargetFilters:
        return TargetFilters(self.x.copy(), self.P.copy())


def initialize(y, sigma, velocity_std: float = 1.0, acceleration_std: float = 1.0) -> TargetFilters:
    """Filters from the first observation: position ``y`` (n, 3) with covariance ``sigma`` (n, 3, 3);
    zero velocity and acceleration with standard deviations ``velocity_std``, ``acceleration_std``."""
    y = np.atleast_2d(np.asarray(y, dtype=float))
    sigma = as_spd(np.asarray(sigma, dtype=float).reshape(-1, 3, 3), "observation covariance")
    n = y.shape[0]
    if y.shape != (n, 3) or sigma.shape[0] != n:
        raise InputError(f"observations {y.shape} and covariances {sigma.shape} do not match")
    x = np.zeros((n, 9))
    x[:, :3] = y
    P = np.zeros((n, 9, 9))
    P[:, :3, :3] = sigma
    P[:, 3:6, 3:6] = velocity_std**2 * np.eye(3)
    P[:, 6:9, 6:9] = acceleration_std**2 * np.eye(3)
    return TargetFilters(x, P)


def predict(filters: TargetFilters, model: MotionModel) -> TargetFilters:
    """(3a)-(3b): ``ẑ ← Φ ẑ``, ``U ← Φ U Φᵀ + W`` for all targets."""
    F, W = model.F, model.W
    x = filters.x @ F.T
    P = F @ filters.P @ F.T + W
    return TargetFilters(x, P)


def update(filters: TargetFilters, y, sigma, observed=None) -> TargetFilters:
    """(3c)-(3e) with measurement covariances ``sigma`` (n, 3, 3); targets with ``observed`` False
    keep their predicted state. The covariance update is written in Joseph form, algebraically
    equal to (3e) and symmetric positive definite by construction."""
    y = np.asarray(y, dtype=float).reshape(-1, 3)
    sigma = np.asarray(sigma, dtype=float).reshape(-1, 3, 3)
    x, P = filters.x, filters.P
    n = x.shape[0]
    if y.shape[0] != n or sigma.shape[0] != n:
        raise InputError(f"update needs {n} observations and covariances, got {y.shape[0]} and {sigma.shape[0]}")
    obs = np.ones(n, bool) if observed is None else np.asarray(observed, bool)
    S = P[:, :3, :3] + sigma
    PHt = P[:, :, :3]  # U Hᵀ, (n, 9, 3)
    K = np.linalg.solve(S, np.swapaxes(PHt, 1, 2))  # (n, 3, 9) = S⁻¹ H U
    K = np.swapaxes(K, 1, 2)  # (n, 9, 3)
    innov = y - x[:, :3]
    x_new = x + np.einsum("nij,nj->ni", K, innov)
    IKH = np.broadcast_to(np.eye(9), P.shape).copy()
    IKH[:, :, :3] -= K
    P_new = IKH @ P @ np.swapaxes(IKH, 1, 2) + K @ sigma @ np.swapaxes(K, 1, 2)
    P_new = 0.5 * (P_new + np.swapaxes(P_new, 1, 2))
    x_out = np.where(obs[:, None], x_new, x)
    P_out = np.where(obs[:, None, None], P_new, P)
    return TargetFilters(x_out, P_out)


def fused_covariance(prior, sigma) -> np.ndarray:
    """Lemma 2.1: ``Ξ = [prior⁻¹ + Σ⁻¹]⁻¹`` for one (3, 3) pair or batches (n, 3, 3).

    Computed as ``prior - prior (prior + Σ)⁻¹ prior``; both inputs must be symmetric positive definite.
    """
    A = as_spd(prior, "prior covariance")
    S = as_spd(sigma, "measurement covariance")
    X = A - A @ np.linalg.solve(A + S, A)
    return 0.5 * (X + np.swapaxes(X, -1, -2))
