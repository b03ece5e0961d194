"""A baseline planner: the camera circles the formation's predicted centroid at its start range.

Each frame the camera moves the full travel L = speed / fps along its image's horizontal axis
(the baseline direction ``x̂ = R_k e_1``, which stays perpendicular to the view while it looks at
the centroid), and is put back on the sphere of the start range d₀ around the predicted centroid
c: ``r_{k+1} = c + d₀ (r_k + s L x̂ - c) / |r_k + s L x̂ - c|`` with s = +1 (``direction = "ccw"``,
counter-clockwise seen from above the image) or -1, the move clipped to L; then it looks at c
(:mod:`mnbv_opt.planners.looking`). d₀ is the range to the centroid at the run's first plan. If the
orbit step would crowd a target past the margin, shorter steps along the same arc are tried (½, ¼
of L), then the camera only turns.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mnbv_opt.errors import InputError
from mnbv_opt.planners.base import Frame, register
from mnbv_opt.planners.looking import LookingPlanner

#: the fractions of the travel an orbit step tries, longest first (then the current position)
STEP_FRACTIONS = (1.0, 0.5, 0.25, 0.0)


@dataclass(frozen=True)
class OrbitOptions:
    """Options of the orbit baseline.

    Parameters
    ----------
    direction : {"ccw", "cw"}
        The sense of the orbit: ``"ccw"`` moves along +x̂ of the image (the camera's baseline axis).
    """

    direction: str = "ccw"

    def __post_init__(self):
        if self.direction not in ("ccw", "cw"):
            raise InputError(f"direction must be 'ccw' or 'cw', got {self.direction!r}")

    @classmethod
    def from_table(cls, t) -> OrbitOptions:
        kw = {}
        if t.has("direction"):
            kw["direction"] = t.string("direction", choices=("ccw", "cw"))
        t.done()
        return cls(**kw)


@register
class OrbitPlanner(LookingPlanner):
    """The camera circles the predicted centroid at the start range, looking at it."""

    name = "orbit"
    Options = OrbitOptions

    def __init__(self, camera, options=None):
        super().__init__(camera, options)
        self._range = None  # d₀, set at the first plan

    def proposals(self, frame: Frame, c: np.ndarray) -> np.ndarray:
        r = frame.position
        if self._range is None:
            self._range = float(np.linalg.norm(r - c))
        sense = 1.0 if self.options.direction == "ccw" else -1.0
        x_hat = frame.rotation[:, 0]
        out = []
        for f in STEP_FRACTIONS:
            if f == 0.0:
                out.append(r)
                continue
            q = r + sense * f * frame.max_travel * x_hat - c
            nq = math.sqrt(q @ q)
            out.append(c + self._range * q / nq if nq > 0 else r)
        return np.array(out)
