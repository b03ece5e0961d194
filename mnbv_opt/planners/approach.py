"""A baseline planner: the camera flies toward the formation's predicted centroid until the closest
range at which every target stays in view with the margin, then holds.

Each frame the candidate positions lie on the line from the camera to the predicted centroid c,
``r_k + s u`` with ``u = (c - r_k)/|c - r_k|`` and s from the full travel L toward c down to L away
from it in ``2 · steps`` equal steps (nearest to c first); the first at which the camera, looking at
c, keeps every kept target in view with the safety margin is taken
(:mod:`mnbv_opt.planners.looking`). The camera closes in at full speed while the formation fits;
the first frame at which the current pose keeps the margin but the full step toward c would crowd
a target ends the approach (a start that does not yet keep the margin, while the filters'
first covariances are large, does not): from then
on it holds (s = 0), backing off (s < 0) only when holding would crowd a target, and never closes in
again — the approach, then the hold, of the rule.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mnbv_opt.checks import as_count
from mnbv_opt.planners.base import Frame, register
from mnbv_opt.planners.looking import LookingPlanner


@dataclass(frozen=True)
class ApproachOptions:
    """Options of the approach baseline.

    Parameters
    ----------
    steps : int
        The resolution of the line search: ``2 · steps + 1`` positions from L toward the centroid
        to L away from it (default 10: 3.3 mm apart at the paper's 1 m/s and 30 fps, below the
        5 mm margin floor).
    """

    steps: int = 10

    def __post_init__(self):
        as_count(self.steps, "steps")

    @classmethod
    def from_table(cls, t) -> ApproachOptions:
        kw = {}
        if t.has("steps"):
            kw["steps"] = t.number("steps", positive=True, integer=True)
        t.done()
        return cls(**kw)


@register
class ApproachPlanner(LookingPlanner):
    """The camera closes in on the predicted centroid as far as the margin allows."""

    name = "approach"
    Options = ApproachOptions

    def __init__(self, camera, options=None):
        super().__init__(camera, options)
        self._holding = False  # the approach has ended (a run's planner: one run)

    def proposals(self, frame: Frame, c: np.ndarray) -> np.ndarray:
        r = frame.position
        d = c - r
        nd = float(np.linalg.norm(d))
        if nd == 0:
            return r[None, :]
        s = np.linspace(frame.max_travel, -frame.max_travel, 2 * self.options.steps + 1)
        s = np.minimum(s, 0.5 * nd)  # never past half the way to the centroid in one frame
        if self._holding:
            s = s[s <= 0]
        return r + s[:, None] * (d / nd)

    def plan(self, frame: Frame):
        plan = super().plan(frame)
        keep = frame.kept_inside
        fits = keep.any() and float(frame.slack[keep].min()) >= frame.margin
        if not self._holding and fits and plan.end != "travel_limit":
            self._holding = True  # the formation fits here with the margin, one full step closer it does not
        return plan
