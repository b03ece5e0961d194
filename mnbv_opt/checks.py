"""Input checks shared by the package: each raises :class:`InputError` naming the problem."""

from __future__ import annotations

import math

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


#: a matrix R with ``max|RᵀR - I| <= ROTATION_TOL`` (and det R > 0) is taken for a rotation; beyond, refused
ROTATION_TOL = 1e-6
#: rotations within this of orthonormal are used as given: the rounding of products of rotations
#: (~1e-15) and what Ipopt's RᵀR = I constraints leave at the NLP's tol = 1e-10 (up to ~1e-10
#: measured over the hybrid loop); between this and :data:`ROTATION_TOL` the nearest rotation is used
ROTATION_EXACT = 1e-9


def as_rotation(R, name: str = "rotation", tol: float = ROTATION_TOL) -> np.ndarray:
    """Return R as a (3, 3) proper rotation; raise unless it is one to within ``tol``.

    The rule: with ``e = max|RᵀR - I|`` (entrywise) and det R > 0, R is returned as given when
    ``e <= ROTATION_EXACT`` (1e-9), replaced by the nearest rotation (the orthogonal polar factor
    ``U Vᵀ`` of ``R = U Σ Vᵀ``, nearest in the Frobenius norm) when ``e <= tol`` (default
    :data:`ROTATION_TOL`, 1e-6; e.g. a rotation written with 7 digits), and refused beyond, or
    when det R <= 0 (a reflection).
    """
    R = np.asarray(R, dtype=float)
    if R.shape == (3, 3) and _rotation_fast(R, ROTATION_EXACT):
        return R
    if R.shape != (3, 3):
        raise InputError(f"{name} must be a 3x3 matrix, got shape {R.shape}")
    if not np.isfinite(R).all():
        raise InputError(f"{name} has a non-finite entry")
    with np.errstate(over="ignore", invalid="ignore"):
        err = float(np.abs(R.T @ R - np.eye(3)).max())
        det = float(np.linalg.det(R))
    if not (err <= tol and det > 0):
        raise InputError(
            f"{name} is not a rotation (max |RᵀR - I| = {err:.2e}, det = {det:.6g}; "
            f"accepted: max |RᵀR - I| <= {tol:g} and det > 0)"
        )
    U, _, Vt = np.linalg.svd(R)
    return U @ Vt


def as_spd(A, name: str = "covariance", rtol: float = 1e-6, floor: float | None = None,
           floor_reason: str = "") -> np.ndarray:
    """Return A (3x3 or (n, 3, 3)) as float; raise unless every matrix is symmetric positive definite.

    Symmetric: ``|A - Aᵀ| <= rtol · max|A|`` entrywise; positive definite: a Cholesky factor exists;
    with ``floor`` (m²): also every eigenvalue ``>= floor`` (``floor_reason`` says where the floor
    comes from in the message; see :func:`covariance_floor`).
    """
    A = np.asarray(A, dtype=float)
    if A.shape == (3, 3) and _spd3_fast(A, rtol) and floor is None:
        return A
    if A.ndim < 2 or A.shape[-2:] != (3, 3):
        raise InputError(f"{name} must be 3x3, got shape {A.shape}")
    if not np.isfinite(A).all():
        raise InputError(f"{name} has a non-finite entry")
    At = np.swapaxes(A, -1, -2)
    scale = np.abs(A).max()
    if scale == 0:
        raise InputError(f"{name} is not positive definite (it is zero)")
    asym = np.abs(A - At).max() / scale
    if asym > rtol:
        raise InputError(f"{name} is not symmetric (relative asymmetry {asym:.2e})")
    try:
        np.linalg.cholesky(A)
    except np.linalg.LinAlgError:
        eig = np.linalg.eigvalsh(0.5 * (A + At))
        raise InputError(f"{name} is not positive definite (smallest eigenvalue {eig.min():.3e})") from None
    if floor is not None:
        low = float(np.linalg.eigvalsh(0.5 * (A + At)).min())
        if not low >= floor:
            raise InputError(
                f"{name} is numerically singular: smallest eigenvalue {low:.3g} m² below the floor "
                f"{floor:.3g} m²{f' ({floor_reason})' if floor_reason else ''}"
            )
    return A


#: the covariance floor relative to the scene: a standard deviation of at least this fraction of the
#: scene's size (see :func:`covariance_floor`)
COVARIANCE_FLOOR_REL = 1e-9


def as_count(v, name: str) -> int:
    """``v`` as a whole number >= 1 (an int, not a bool or a float); an :class:`InputError` naming
    ``name`` otherwise."""
    if isinstance(v, bool) or not isinstance(v, int) or v < 1:
        raise InputError(f"{name} must be a whole number >= 1, got {v!r}")
    return v


def as_positive(v, name: str) -> float:
    """``v`` as a finite float > 0; an :class:`InputError` naming ``name`` otherwise (not a number, or
    not positive)."""
    try:
        f = float(v)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a number, got {v!r}") from None
    if not (math.isfinite(f) and f > 0):
        raise InputError(f"{name} must be positive, got {f}")
    return f


def covariance_floor(scene_size: float) -> float:
    """The smallest eigenvalue a target's position covariance may have, m²:
    ``(COVARIANCE_FLOOR_REL · L)²`` = ``(1e-9 L)²`` for a scene of size L (m; problems take the
    largest camera-to-target distance). A standard deviation of a nanometre per metre of scene is
    below any measurement (a stereo pixel at 1 m is millimetres) and, next to the observations'
    covariances, makes the Kalman and next-best-view algebra singular in double precision."""
    return float((COVARIANCE_FLOOR_REL * scene_size) ** 2)


def _spd3_fast(A: np.ndarray, rtol: float) -> bool:
    """True when a 3x3 matrix is finite, symmetric and passes Sylvester's criterion (plain floats:
    a few µs cheaper than numpy's linalg on the hot path). False means: take the detailed checks."""
    (a, b, c), (b2, d, e), (c2, e2, f) = A.tolist()
    scale = max(abs(a), abs(b), abs(c), abs(d), abs(e), abs(f), abs(b2), abs(c2), abs(e2))
    if not (0 < scale < float("inf")):
        return False
    if max(abs(b - b2), abs(c - c2), abs(e - e2)) > rtol * scale:
        return False
    m2 = a * d - b * b
    det = a * (d * f - e * e) - b * (b * f - e * c) + c * (b * e - d * c)
    return a > 0 and m2 > 0 and det > 0 and det == det


def _rotation_fast(R: np.ndarray, tol: float) -> bool:
    """True when a 3x3 matrix is finite with orthonormal columns and a positive determinant."""
    c0, c1, c2 = R.T.tolist()
    dot = lambda u, v: u[0] * v[0] + u[1] * v[1] + u[2] * v[2]  # noqa: E731
    err = max(
        abs(dot(c0, c0) - 1), abs(dot(c1, c1) - 1), abs(dot(c2, c2) - 1),
        abs(dot(c0, c1)), abs(dot(c0, c2)), abs(dot(c1, c2)),
    )
    cross = (c0[1] * c1[2] - c0[2] * c1[1], c0[2] * c1[0] - c0[0] * c1[2], c0[0] * c1[1] - c0[1] * c1[0])
    return err <= tol and dot(cross, c2) > 0
