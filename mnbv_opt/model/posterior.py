"""The covariances a pose sequence will leave the filters with: the SX graphs of the planners that
optimize the camera pose on the true objective (:mod:`mnbv_opt.planners.direct`,
:mod:`mnbv_opt.planners.horizon`; docs/planners.md).

Given the poses, the filters' covariances are deterministic (the Kalman gain does not depend on the
measurement), so the uncertainty after the next image pairs is a smooth function of where the camera
will be. Two forms, one for each planner:

- **One frame** (:func:`sx_fused_at_pose`): a target predicted at ``x̂`` with position covariance A,
  seen from the pose (r, R), is fused by Lemma 2.1 with the observation's covariance
  ``R Σ(p) Rᵀ``, ``p = Rᵀ (x̂ - r)`` its relative position (15) and ``Σ(p) = J Q Jᵀ`` (7)-(9). In the
  camera frame: ``Ξ = Ã - Ã (Ã + Σ(p))⁻¹ Ã`` with ``Ã = Rᵀ A R``; the criteria (trace, determinant,
  largest eigenvalue) are invariant under the rotation, so Ξ has the world-frame criteria.
- **N frames** (:func:`sx_kalman_update`, :func:`sx_horizon_covariances`): the full 9 x 9 covariance
  U of the constant-acceleration state through the Kalman update (3c)-(3e) with ``S = R Σ(p) Rᵀ``
  and the prediction (3a)-(3b), ``U ← Φ U Φᵀ + W``, frame after frame; the targets' predicted means
  follow ``ẑ ← Φ ẑ`` (the expected measurement equals the prediction). For one frame the position
  block of the update is the one-frame form (the tests check it); the two are written separately on
  purpose, so that each checks the other.

The update is written ``U⁺ = U - C (A + S)⁻¹ Cᵀ`` with ``C = U Hᵀ`` (the first three columns) and
``A = H U Hᵀ``: symmetric by construction, and the same matrix as the Joseph form of the filter
(:mod:`mnbv_opt.model.filter`) in exact arithmetic.
"""

from __future__ import annotations

import casadi as ca

from mnbv_opt.model.camera import StereoCamera
from mnbv_opt.model.symbolic import sx_fused, sx_sigma_belief


def sx_fused_at_pose(cam: StereoCamera, A, x, r, R, belief: str = "stereo"):
    """The camera-frame fused covariance Ξ (3x3 SX) of a target predicted at world ``x`` with prior
    position covariance A (world frame), observed from the pose (r, R) (module docstring)."""
    p = ca.mtimes(R.T, x - r)
    At = ca.mtimes([R.T, A, R])
    return sx_fused(At, sx_sigma_belief(cam, p, belief))


def sx_observation_covariance(cam: StereoCamera, x, r, R):
    """The world-frame covariance ``S = R Σ(Rᵀ(x - r)) Rᵀ`` of an observation of the world position
    ``x`` from the pose (r, R) (7)-(9), (15)."""
    p = ca.mtimes(R.T, x - r)
    return ca.mtimes([R, sx_sigma_belief(cam, p), R.T])


def sx_kalman_gain_update(U, S):
    """The Kalman update (3c)-(3e) of a full covariance U (9x9 SX) by a position observation of
    covariance S (3x3): ``(U - K Cᵀ, K)`` with ``C = U[:, :3]``, ``K = C (A + S)⁻¹`` the gain,
    ``A = U[:3, :3]``."""
    C = U[:, :3]
    N = U[:3, :3] + S
    N = (N + N.T) / 2
    K = ca.mtimes(C, ca.inv(N))
    return U - ca.mtimes(K, C.T), K


def sx_kalman_update(cam: StereoCamera, U, x, r, R):
    """The Kalman update (3c)-(3e) of a full covariance U (9x9 SX) for an observation of the predicted
    world position ``x`` from the pose (r, R): ``U - C (A + S)⁻¹ Cᵀ``, ``C = U[:, :3]``,
    ``A = U[:3, :3]``, ``S = R Σ(Rᵀ(x - r)) Rᵀ``."""
    return sx_kalman_gain_update(U, sx_observation_covariance(cam, x, r, R))[0]


def sx_horizon_covariances(cam: StereoCamera, z, U, poses, F, W):
    """The updated covariances ``U_{k+j|k+j}`` (j = 1..N) of one target along a pose sequence.

    ``z`` (9) and ``U`` (9x9) are the target's prediction ``ẑ_{k+1|k}``, ``U_{k+1|k}``; ``poses`` a
    list of N ``(r_j, R_j)``; F, W the motion model's (9x9, constants or SX). Returns the list of N
    updated covariances (9x9 SX); between frames the mean and covariance are predicted with F, W.
    """
    out = []
    for j, (r, R) in enumerate(poses):
        if j:
            z = ca.mtimes(F, z)
            U = ca.mtimes([F, U, F.T]) + W
        U = sx_kalman_update(cam, U, z[:3], r, R)
        out.append(U)
    return out


__all__ = ["sx_fused_at_pose", "sx_observation_covariance", "sx_kalman_gain_update", "sx_kalman_update",
           "sx_horizon_covariances"]
