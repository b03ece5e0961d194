"""A baseline planner: a random feasible move of the full travel each frame, looking at the targets.

Each frame the camera draws directions uniformly on the unit sphere (from the run's own seeded
stream, :meth:`~mnbv_opt.planners.base.Planner.reset`) and proposes ``r_k + L u`` for each, L the
travel limit, looking at the kept targets' predicted centroid; the first draw that keeps every kept
target in view with the safety margin is taken (:mod:`mnbv_opt.planners.looking`), ``tries`` draws
at most (then the best of them if it is above the floor, else the camera holds). Seeded: the same
scenario seed and run give the same walk.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mnbv_opt.checks import as_count
from mnbv_opt.planners.base import Frame, register
from mnbv_opt.planners.looking import LookingPlanner


@dataclass(frozen=True)
class RandomOptions:
    """Options of the random baseline.

    Parameters
    ----------
    tries : int
        Random directions drawn per frame before giving up (default 32: with half the directions
        feasible, the chance that none of 32 is feasible is 2⁻³²).
    """

    tries: int = 32

    def __post_init__(self):
        as_count(self.tries, "tries")

    @classmethod
    def from_table(cls, t) -> RandomOptions:
        kw = {}
        if t.has("tries"):
            kw["tries"] = t.number("tries", positive=True, integer=True)
        t.done()
        return cls(**kw)


@register
class RandomPlanner(LookingPlanner):
    """A seeded random walk of full-travel steps that keeps the targets in view."""

    name = "random"
    Options = RandomOptions

    def __init__(self, camera, options=None):
        super().__init__(camera, options)
        self._rng = np.random.default_rng(np.random.SeedSequence(0))  # until the loop's reset

    def reset(self, seed: np.random.SeedSequence) -> None:
        self._rng = np.random.default_rng(seed)

    def proposals(self, frame: Frame, c: np.ndarray) -> np.ndarray:
        u = self._rng.normal(size=(self.options.tries, 3))
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        return frame.position + frame.max_travel * u
