"""Two baselines of the paper's planner that differ from it only in what they believe the measurement
noise to be: ``"independent"`` and ``"isotropic"``.

Each frame they run the paper's planner (:mod:`mnbv_opt.planners.mnbv`) unchanged except for its
second stage: the relative next best view (10)-(12) descends the criterion of the fused covariance
``(A⁻¹ + Σ_b(p)⁻¹)⁻¹`` with a *believed* camera-frame covariance Σ_b(p) in place of the stereo one
``Σ(p) = J Q Jᵀ`` (:data:`~mnbv_opt.model.symbolic.BELIEFS`):

- ``independent``: ``Σ_b = diag(J Q Jᵀ)``, the same J. The stereo errors in range and bearing are
  correlated off the optical axis (the terms ``2 k z² (x y, x z, y z)`` with ``k = σ²/(f b)²``); this
  planner believes them independent. The paper's conclusion credits the method's precision to
  taking that correlation into account: this baseline tests the claim.
- ``isotropic``: ``Σ_b = σ_z(z)² I₃`` with ``σ_z(z) = σ z²/(f b)``, the stereo depth deviation for a
  disparity deviation σ (z the depth, f the focal length in pixels). The fused covariance then
  depends on the depth alone, and the view is always a step straight along the optical axis.

The objective (which target is worst), the loop's safety margin, the realization (the barrier flow
or the NLP, with every kept target in view and the same travel limit) and the filters keep the true
model; the observations the filters fuse are the loop's, made with the true model. The options are
the paper's planner's (:class:`~mnbv_opt.planners.mnbv.MNBVOptions`: objective, criterion,
realization, rho, frame_stop, ...) with the belief fixed: another ``belief`` is refused.

Both live in this one file because they are one construction with a different word: an options class
whose ``belief`` is fixed, and a registered subclass of the paper's planner that takes it.
"""

from __future__ import annotations

from dataclasses import dataclass

from mnbv_opt.errors import InputError
from mnbv_opt.planners.base import register
from mnbv_opt.planners.mnbv import MNBVOptions, MNBVPlanner


def _fixed_belief(options: MNBVOptions, kind: str) -> None:
    """The validation of a fixed-belief planner's options: the paper's, and ``belief`` is ``kind``."""
    if options.belief != kind:
        raise InputError(f"planner {kind!r} plans with the belief {kind!r} only, got belief = {options.belief!r} "
                         f"(another belief: kind = \"mnbv\" with belief = {options.belief!r})")


@dataclass(frozen=True)
class IndependentOptions(MNBVOptions):
    """:class:`~mnbv_opt.planners.mnbv.MNBVOptions` with ``belief = "independent"`` (the only one accepted)."""

    belief: str = "independent"

    def __post_init__(self):
        super().__post_init__()
        _fixed_belief(self, "independent")


@dataclass(frozen=True)
class IsotropicOptions(MNBVOptions):
    """:class:`~mnbv_opt.planners.mnbv.MNBVOptions` with ``belief = "isotropic"`` (the only one accepted)."""

    belief: str = "isotropic"

    def __post_init__(self):
        super().__post_init__()
        _fixed_belief(self, "isotropic")


@register
class IndependentPlanner(MNBVPlanner):
    """The paper's planner believing range and bearing errors independent: ``Σ_b = diag(J Q Jᵀ)``."""

    name = "independent"
    Options = IndependentOptions


@register
class IsotropicPlanner(MNBVPlanner):
    """The paper's planner believing isotropic, range-dependent noise: ``Σ_b = (σ z²/(f b))² I₃``."""

    name = "isotropic"
    Options = IsotropicOptions


__all__ = ["IndependentPlanner", "IndependentOptions", "IsotropicPlanner", "IsotropicOptions"]
