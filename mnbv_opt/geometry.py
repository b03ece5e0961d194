"""Geometry shared by every layer: SO(3) helpers and the stereo field of view (14), (17).

One home per formula. The field-of-view functions are plain arithmetic on ``(x, y, z)`` and work
unchanged on floats, numpy arrays and CasADi SX/MX expressions (pass ``fabs=casadi.fabs`` where an
absolute value is needed), so the symbolic graphs of :mod:`mnbv_opt.model.symbolic` and the numpy
code evaluate one and the same expression.

Field of view (14) of a rectified stereo pair with square images (width w px, focal length f px,
baseline b m), at relative position ``p = (x, y, z)``: a point is seen by both cameras when::

    |x| <= h_x(z) = (w z - b f) / (2 f),    |y| <= h_y(z) = w z / (2 f),    z >= b f / w.

The *signed* slacks ``h_x - |x|``, ``h_y - |y|``, ``z - b f / w`` (metres) are all positive exactly
inside; the squared φ of (17), ``h_x² - x²``, ``h_y² - y²``, ``z² - (b f / w)²``, are positive there
but also in the mirrored region behind the camera, which is why every acceptance test of the
package uses the signed form.
"""

from __future__ import annotations

import math

import numpy as np

from mnbv_opt.errors import InputError


# ------------------------------------------------------------------------------- field of view
def fov_bounds(camera, z):
    """``(h_x(z), h_y(z), z_min)`` of (14): the half-widths of the common view at range z and the
    range ``b f / w`` where the two view pyramids start to overlap."""
    w, b, f = camera.width, camera.baseline, camera.focal
    return (w * z - b * f) / (2 * f), w * z / (2 * f), b * f / w


def fov_affine(camera, x, y, z, bounds=None):
    """The signed set (14) as five affine functions, all ``>= 0`` inside:
    ``(h_x - x, h_x + x, h_y - y, h_y + y, z - z_min)`` (metres; the NLP's constraints).
    ``bounds``: :func:`fov_bounds` at z when the caller has it already."""
    hx, hy, zmin = fov_bounds(camera, z) if bounds is None else bounds
    return hx - x, hx + x, hy - y, hy + y, z - zmin


def fov_signed(camera, x, y, z, fabs=np.abs):
    """The three signed slacks of (14), ``(h_x - |x|, h_y - |y|, z - z_min)`` (metres)."""
    hx, hy, zmin = fov_bounds(camera, z)
    return hx - fabs(x), hy - fabs(y), z - zmin


def fov_phi(camera, x, y, z):
    """The three squared field-of-view functions φ of (17): ``(h_x² - x², h_y² - y², z² - z_min²)``."""
    hx, hy, zmin = fov_bounds(camera, z)
    return hx**2 - x**2, hy**2 - y**2, z**2 - zmin**2


def fov_slacks(camera, P) -> np.ndarray:
    """Signed slacks (n, 3) of relative points P (n, 3) (no input checks: callers build P)."""
    return np.stack(fov_signed(camera, P[:, 0], P[:, 1], P[:, 2]), axis=1)


def fov_slack_min(camera, P) -> np.ndarray:
    """The smallest signed slack of (14) of each relative point P (n, 3), metres (> 0: in view)."""
    sx, sy, sz = fov_signed(camera, P[:, 0], P[:, 1], P[:, 2])
    return np.minimum(np.minimum(sx, sy), sz)


# ------------------------------------------------------------------------------------- SO(3)
def skew(w) -> np.ndarray:
    """``skew(w) v = w × v``."""
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def vee(S) -> np.ndarray:
    """The inverse of :func:`skew` on the skew-symmetric part of S."""
    return np.array([S[2, 1] - S[1, 2], S[0, 2] - S[2, 0], S[1, 0] - S[0, 1]]) / 2


def exp_so3(w) -> np.ndarray:
    """Rodrigues' formula ``Exp(w) = I + a K + c K²``, K = skew(w), with a Taylor branch for small
    angles (the same guarded form as :func:`mnbv_opt.model.symbolic.sx_exp_so3`)."""
    w = np.asarray(w, dtype=float)
    th2 = float(w @ w)
    K = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
    if th2 < 1e-8:
        a = 1 - th2 / 6 + th2**2 / 120
        c = 0.5 - th2 / 24 + th2**2 / 720
    else:
        th = np.sqrt(th2)
        a = np.sin(th) / th
        c = (1 - np.cos(th)) / th2
    return np.eye(3) + a * K + c * (K @ K)


def log_so3(R) -> np.ndarray:
    """The rotation vector w with ``exp_so3(w) = R`` (angle in [0, π])."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(np.asarray(R, float)).as_rotvec()


def log_so3_small(R) -> np.ndarray:
    """:func:`log_so3` in closed form for rotations by less than 3 rad (the per-frame steps of the
    planners; much faster than the quaternion route): ``w = θ / (2 sin θ) vee(R - Rᵀ)`` with
    ``θ = atan2(|vee(R - Rᵀ)| / 2, (tr R - 1) / 2)``, its series below 1e-6 rad; larger angles go to
    :func:`log_so3`."""
    R = np.asarray(R, float)
    v = 0.5 * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    s = math.sqrt(float(v @ v))
    c = 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0)
    th = math.atan2(s, c)
    if th > 3.0:
        return log_so3(R)
    return v * (th / s if th > 1e-6 else 1.0 + th * th / 6.0)


def exp_so3_many(W) -> np.ndarray:
    """:func:`exp_so3` of many rotation vectors W (m, 3) at once: (m, 3, 3)."""
    W = np.asarray(W, float)
    th2 = np.einsum("ij,ij->i", W, W)
    small = th2 < 1e-8
    th = np.sqrt(np.where(small, 1.0, th2))
    a = np.where(small, 1 - th2 / 6 + th2**2 / 120, np.sin(th) / th)
    c = np.where(small, 0.5 - th2 / 24 + th2**2 / 720, (1 - np.cos(th)) / np.where(small, 1.0, th2))
    K = np.zeros((len(W), 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -W[:, 2], W[:, 1], -W[:, 0]
    K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = W[:, 2], -W[:, 1], W[:, 0]
    return np.eye(3) + a[:, None, None] * K + c[:, None, None] * (K @ K)


def rotation_angle(R0, R1) -> float:
    """The angle (rad) of the rotation ``R0ᵀ R1`` between two orientations."""
    c = (float(np.trace(np.asarray(R0, float).T @ np.asarray(R1, float))) - 1.0) / 2.0
    return float(np.arccos(min(1.0, max(-1.0, c))))


def limit_rotation(R0, R1, max_angle: float) -> np.ndarray:
    """``R1`` if its rotation from ``R0`` is at most ``max_angle`` (rad), else the rotation that
    far along the geodesic from ``R0`` toward ``R1``: ``R0 Exp(t w)`` with ``w = Log(R0ᵀ R1)`` and
    ``t = max_angle / |w|`` (the per-frame angular limit of the planners; ``inf`` leaves R1)."""
    R0 = np.asarray(R0, float)
    R1 = np.asarray(R1, float)
    if not max_angle < math.inf:
        return R1
    w = log_so3(R0.T @ R1)
    th = float(np.linalg.norm(w))
    if th <= max_angle:
        return R1
    return R0 @ exp_so3(w * (max(max_angle, 0.0) / th))


#: look_at: a view direction within this angle of ``up`` (degrees) leaves the roll undefined
#: (``|ẑ · up| >= cos`` of it, i.e. 0.999)
UP_PARALLEL_DEG = math.degrees(math.acos(0.999))


def look_at_rotation(position, target, up=(0.0, 0.0, 1.0), strict: bool = False) -> np.ndarray:
    """Rotation whose third column (the camera's +z, range) points from ``position`` to ``target``.

    Columns are the camera axes in the world: x along the baseline (horizontal when possible),
    y = z × x (image down when ``up`` is the world's up), z toward the target.

    When the view is within :data:`UP_PARALLEL_DEG` (2.56°) of ``up`` (or of its opposite) the roll
    about the view is undefined: with ``strict`` (what problem files use) that is an
    :class:`~mnbv_opt.errors.InputError`; otherwise (programmatic callers) the world x axis
    stands in for ``up``, which gives some valid rotation looking at the target.
    """
    position = np.asarray(position, float)
    with np.errstate(over="ignore", invalid="ignore"):
        z = np.asarray(target, float) - position
        nz = np.linalg.norm(z)
    if nz == 0:
        raise InputError("look_at point coincides with the camera position")
    if not np.isfinite(nz):
        raise InputError("look_at direction is not finite")
    z = z / nz
    up = np.asarray(up, float)
    with np.errstate(over="ignore", invalid="ignore"):
        nu = np.linalg.norm(up)
    if nu == 0 or not np.isfinite(nu):
        raise InputError(f"'up' must be a non-zero finite vector, got {up.tolist()}")
    if abs(z @ up) < 0.999 * nu:
        x = np.cross(z, up)
    elif strict:
        ang = math.degrees(math.acos(min(1.0, abs(float(z @ up)) / nu)))
        raise InputError(
            f"up {up.tolist()} is parallel to the view direction {np.round(z, 6).tolist()} (within {ang:.3g} degrees; "
            f"at most {UP_PARALLEL_DEG:.3g} leaves the camera's roll undefined): give another 'up' or a 'rotation'"
        )
    else:
        x = np.cross(z, [1.0, 0.0, 0.0])
        if np.linalg.norm(x) < 1e-6:  # looking along the world x axis too
            x = np.cross(z, [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.column_stack([x, y, z])


# ----------------------------------------------------------------------------------- spheres
def fibonacci_sphere(n: int) -> np.ndarray:
    """``n`` unit vectors (n, 3) spread evenly over the sphere: the Fibonacci lattice, point i at
    ``z = 1 - 2 (i + 1/2) / n`` and azimuth ``π (1 + √5) i`` (the golden angle times i)."""
    i = np.arange(n) + 0.5
    phi = np.arccos(1 - 2 * i / n)
    th = np.pi * (1 + 5**0.5) * i
    return np.column_stack([np.cos(th) * np.sin(phi), np.sin(th) * np.sin(phi), np.cos(phi)])


__all__ = [
    "fov_bounds", "fov_affine", "fov_signed", "fov_phi", "fov_slacks", "fov_slack_min",
    "skew", "vee", "exp_so3", "exp_so3_many", "log_so3", "log_so3_small", "rotation_angle", "look_at_rotation", "UP_PARALLEL_DEG",
    "fibonacci_sphere",
]
