"""The shared base of the baselines that only look: each frame a rule proposes camera positions,
the camera turns toward the kept targets' predicted centroid, and the first proposal that keeps
every target in view with the safety margin is taken.

A baseline is one method, :meth:`LookingPlanner.proposals`: the candidate next positions, best
first (each within the frame's travel limit). For each, the rotation looks at the centroid ``c`` of
the kept targets' predictions with the current image's up kept (no roll jumps), limited to the
frame's rotation limit (:func:`~mnbv_opt.geometry.limit_rotation`):

1. the first proposal whose smallest predicted slack (14) over the kept targets is at least the
   frame's safety margin m is taken;
2. else the proposal with the largest slack, if that slack exceeds the floor ``min(m, s/2)``
   (s: the smallest slack at the current pose): the best a rule can do to restore the margin;
3. else the camera holds its pose.

The kept targets here are those predicted inside the current view
(:attr:`~mnbv_opt.planners.base.Frame.kept_inside`): a baseline has no restore step for a target
whose prediction has left the view, so such a target is lost the frame after (and counted as a
field-of-view violation while it is out). None of these planners uses the measurement model: what
they show is what the paper's planning adds over a camera that only moves by a rule and looks.
"""

from __future__ import annotations

import math
from abc import abstractmethod

import numpy as np

from mnbv_opt.errors import InputError
from mnbv_opt.geometry import fov_slack_min, limit_rotation, look_at_rotation
from mnbv_opt.planners.base import Frame, Plan, Planner

#: a move of at least (1 - this) times the travel limit ends the frame at the travel limit
TRAVEL_USED = 1e-9


def slack_of(camera, X: np.ndarray, r: np.ndarray, R: np.ndarray) -> float:
    """The smallest signed slack (14) of world points X (n, 3) seen from the pose (r, R), metres."""
    return float(fov_slack_min(camera, (X - r) @ R).min())


def look(frame: Frame, r: np.ndarray, c: np.ndarray) -> np.ndarray:
    """The rotation at position r that looks at c with the current image's up, turned at most the
    frame's rotation limit from the current rotation (the current one if c is at r)."""
    R = frame.rotation
    try:
        R_look = look_at_rotation(r, c, up=-R[:, 1])
    except InputError:
        return R
    return limit_rotation(R, R_look, frame.max_turn)


class LookingPlanner(Planner):
    """A baseline that moves by a rule and looks at the kept targets' centroid (module docstring);
    subclasses implement :meth:`proposals`."""

    @abstractmethod
    def proposals(self, frame: Frame, c: np.ndarray) -> np.ndarray:
        """Candidate next positions (m, 3), best first, each within ``frame.max_travel`` of the
        current position; ``c`` is the kept targets' predicted centroid."""

    def plan(self, frame: Frame) -> Plan:
        keep = frame.kept_inside
        if not keep.any():
            return self.hold(frame, "no_target_in_view")
        X = frame.positions[keep]
        c = X.mean(axis=0)
        r0 = frame.position
        s_now = float(frame.slack[keep].min())
        floor = min(frame.margin, 0.5 * s_now)
        best = None
        for r in np.atleast_2d(self.proposals(frame, c)):
            step = r - r0
            d = math.sqrt(step @ step)
            if d > frame.max_travel:  # a rule's rounding: back onto the travel limit
                r = r0 + step * (frame.max_travel / d)
            R = look(frame, r, c)
            s = slack_of(frame.camera, X, r, R)
            if s >= frame.margin:
                best = (r, R, s)
                break
            if best is None or s > best[2]:
                best = (r, R, s)
        if best is None or not best[2] > floor:
            return Plan(position=r0.copy(), rotation=frame.rotation.copy(), status="converged",
                        margin=frame.margin if s_now >= frame.margin else floor, end="at_rest")
        r, R, s = best
        moved = float(np.linalg.norm(r - r0))
        end = "travel_limit" if moved >= frame.max_travel * (1 - TRAVEL_USED) else "at_rest"
        return Plan(position=np.array(r, float), rotation=R, status="converged",
                    margin=frame.margin if s >= frame.margin else floor, end=end)


__all__ = ["LookingPlanner", "look", "slack_of"]
