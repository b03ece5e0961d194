"""A baseline planner: the camera stays where it started and only turns to keep the targets centred.

Each frame the camera keeps its position ``r_k`` and turns its optical axis toward the centroid of
the kept targets' predictions, ``R_{k+1} = look_at(r_k, mean_i x̂_i)`` with the image's up direction
kept from ``R_k`` (no roll jumps) and the turn limited to the frame's rotation limit. If that
rotation would bring a kept target closer to the edge of the view than the margin the planner may
fall back to (the frame's safety margin, or half the current smallest slack when the pose already
violates it), the rotation is not taken and the camera holds its pose
(:mod:`mnbv_opt.planners.looking`). It plans with no model of the measurement noise: what it
shows is what the paper's planning adds over a camera that only looks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mnbv_opt.planners.base import Frame, Plan, register
from mnbv_opt.planners.looking import LookingPlanner


@dataclass(frozen=True)
class StaticOptions:
    """The static planner has no options; the class exists for the planner interface (``[planner]``
    tables with ``kind = "static"`` accept no further key)."""

    @classmethod
    def from_table(cls, t) -> StaticOptions:
        t.done()
        return cls()


@register
class StaticPlanner(LookingPlanner):
    """The camera keeps its position and looks at the kept targets' predicted centroid."""

    name = "static"
    Options = StaticOptions

    def proposals(self, frame: Frame, c: np.ndarray) -> np.ndarray:
        return frame.position[None, :]

    def plan(self, frame: Frame) -> Plan:
        plan = super().plan(frame)
        plan.path_length = 0.0
        return plan
