"""Input checks shared by the package: each raises :class:`InputError` naming the problem."""

from __future__ import annotations

import numpy as np

from mnbv_opt.errors import InputError


def as_points(p, name: str = "point") -> tuple[np.ndarray, bool]:
    """Return ``(points (n, 3) float array, was_single)``; raise on a bad shape or a non-finite entry."""
    arr = np.asarray(p, dtype=float)
    single = arr.ndim == 1
    if single:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise InputError(f"{name} must have shape (3,) or (n, 3), got {np.shape(p)}")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{name} has a non-finite entry")
    return arr, single


def _out(arr: np.ndarray, single: bool):
    return arr[0] if single else arr


def as_rotation(R, name: str = "rotation", tol: float = 1e-6) -> np.ndarray:
    """Return R as a (3, 3) array; raise unless it is a proper rotation (RᵀR = I, det R = 1)."""
    R = np.asarray(R, dtype=float)
    if R.shape != (3, 3):
        raise InputError(f"{name} must be a 3x3 matrix, got shape {R.shape}")
    if not np.all(np.isfinite(R)):
        raise InputError(f"{name} has a non-finite entry")
    err = np.linalg.norm(R.T @ R - np.eye(3))
    if err > tol or np.linalg.det(R) <= 0:
        raise InputError(
            f"{name} is not a rotation (|RᵀR - I| = {err:.2e}, det = {np.linalg.det(R):.6f})"
        )
    return R


def as_spd(A, name: str = "covariance", rtol: float = 1e-9) -> np.ndarray:
    """Return A (3x3 or (n, 3, 3)) as float; raise unless every matrix is symmetric positive definite."""
    A = np.asarray(A, dtype=float)
    if A.ndim < 2 or A.shape[-2:] != (3, 3):
        raise InputError(f"{name} must be 3x3, got shape {A.shape}")
    if not np.all(np.isfinite(A)):
        raise InputError(f"{name} has a non-finite entry")
    scale = np.max(np.abs(A), axis=(-2, -1), keepdims=True)
    asym = np.max(np.abs(A - np.swapaxes(A, -1, -2)) / np.where(scale > 0, scale, 1.0))
    if asym > rtol * 1e3:
        raise InputError(f"{name} is not symmetric (relative asymmetry {asym:.2e})")
    eig = np.linalg.eigvalsh(0.5 * (A + np.swapaxes(A, -1, -2)))
    if np.any(eig <= 0):
        raise InputError(f"{name} is not positive definite (smallest eigenvalue {eig.min():.3e})")
    return A
