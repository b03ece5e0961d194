"""``"direct"``: the camera's next pose chosen on the true one-frame objective, in one NLP.

Where the paper splits a frame into a relative next best view for one (virtual) target and a
realization that only keeps the others in view, this planner optimizes the next pose (r, R) itself
on the criterion of every kept target's covariance after fusing the next observation, each with
its own measurement covariance ``R J Q Jᵀ Rᵀ`` at its predicted position relative to the new pose
(Lemma 2.1, :func:`~mnbv_opt.model.posterior.sx_fused_at_pose`), under the field of view with the
loop's margin and the frame's travel and rotation limits. Objectives: the supremum (an epigraph),
the mean over the kept targets, or the paper's centroid virtual target
(:class:`~mnbv_opt.planners.true_objective.PoseOptions`; ``steps`` is 1 and cannot be changed).

The NLP, its coordinates and solver: :mod:`mnbv_opt.planners.pose_nlp`; the frame's logic (warm
start, fallbacks, the independent check): :mod:`mnbv_opt.planners.true_objective`.
"""

from __future__ import annotations

from dataclasses import dataclass

from mnbv_opt.errors import InputError
from mnbv_opt.planners.base import register
from mnbv_opt.planners.true_objective import PoseOptions, PosePlanner


@dataclass(frozen=True)
class DirectOptions(PoseOptions):
    """:class:`~mnbv_opt.planners.true_objective.PoseOptions` with ``steps = 1`` (the only value accepted)."""

    steps: int = 1

    def __post_init__(self):
        super().__post_init__()
        if self.steps != 1:
            raise InputError(f"planner 'direct' plans one frame ahead, got steps = {self.steps} "
                             "(several frames: kind = \"horizon\")")


@register
class DirectPlanner(PosePlanner):
    """The next pose on the true one-frame objective (module docstring)."""

    name = "direct"
    Options = DirectOptions
    form = "fused"


__all__ = ["DirectPlanner", "DirectOptions"]
