"""``"horizon"``: the camera's poses over the next N frames on the true objective, receding horizon.

Each frame the planner optimizes the poses of frames k+1 .. k+N (default N = 10, a third of a
second at 30 fps) on the sum over the horizon of the criterion of the kept targets' covariances
(supremum, mean or centroid, as :mod:`mnbv_opt.planners.direct`), optionally with a terminal weight
on the last frame. The targets are predicted by the filters' motion model and their covariances
propagated through the Kalman update with each frame's pose-dependent measurement covariance and the
prediction (:func:`~mnbv_opt.model.posterior.sx_horizon_covariances`): given the poses they are
deterministic, so no measurement is needed to plan. Every frame of the horizon keeps the kept
targets' predictions in the view with the margin and moves within the travel and rotation limits.
The first pose is executed; the solution, shifted by one frame, is the next frame's warm start.

With N = 1 the planner solves the direct planner's problem through the Kalman form instead of Lemma
2.1 (the tests compare the two). Built once per (camera, n, N, objective, criterion, motion model),
its oracle compiled and cached (:mod:`mnbv_opt.planners.pose_nlp`).
"""

from __future__ import annotations

from mnbv_opt.planners.base import register
from mnbv_opt.planners.true_objective import PoseOptions, PosePlanner


@register
class HorizonPlanner(PosePlanner):
    """The receding-horizon planner on the true objective (module docstring)."""

    name = "horizon"
    Options = PoseOptions
    form = "kalman"


__all__ = ["HorizonPlanner", "PoseOptions"]
