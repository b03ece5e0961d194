"""Planners of the hybrid loop behind one interface (:mod:`mnbv_opt.planners.base`).

Registered planners (``[planner] kind = ...`` in files, ``--planner`` on the command line):

- ``"mnbv"`` — :class:`~mnbv_opt.planners.mnbv.MNBVPlanner`, the paper's method: objective →
  relative next best view → realization by the barrier flow or the Ipopt NLP;
- baselines that move by a rule and look at the kept targets' predicted centroid
  (:mod:`mnbv_opt.planners.looking`): ``"static"`` (keeps its start position and only turns),
  ``"orbit"`` (circles the centroid at the start range), ``"approach"`` (closes in as far as the
  margin allows, then holds), ``"random"`` (a seeded random move of the full travel);
- ``"independent"`` — :class:`~mnbv_opt.planners.beliefs.IndependentPlanner`, a baseline: the paper's
  planner believing range and bearing errors independent (the diagonal of ``J Q Jᵀ``) in its relative
  next best view;
- ``"isotropic"`` — :class:`~mnbv_opt.planners.beliefs.IsotropicPlanner`, a baseline: the paper's
  planner believing isotropic noise ``σ_z(z)² I``, ``σ_z = σ z²/(f b)``, in its relative next best view.

- ``"direct"`` — :class:`~mnbv_opt.planners.direct.DirectPlanner`, beyond the paper: the next pose
  optimized on every kept target's covariance after the next observation, in one NLP;
- ``"horizon"`` — :class:`~mnbv_opt.planners.horizon.HorizonPlanner`, beyond the paper: the poses of
  the next N frames on the Kalman-propagated covariances, receding horizon.

To add one: a new file here with a :class:`~mnbv_opt.planners.base.Planner` subclass decorated with
:func:`~mnbv_opt.planners.base.register`, and its module imported below.
"""

from mnbv_opt.planners.approach import ApproachOptions, ApproachPlanner
from mnbv_opt.planners.base import (
    FRAME_ENDS,
    PLAN_STATUSES,
    PLANNERS,
    Frame,
    Plan,
    Planner,
    make_planner,
    planner_class,
    register,
)
from mnbv_opt.planners.beliefs import IndependentOptions, IndependentPlanner, IsotropicOptions, IsotropicPlanner
from mnbv_opt.planners.direct import DirectOptions, DirectPlanner
from mnbv_opt.planners.horizon import HorizonPlanner
from mnbv_opt.planners.mnbv import MNBVOptions, MNBVPlanner
from mnbv_opt.planners.orbit import OrbitOptions, OrbitPlanner
from mnbv_opt.planners.random_walk import RandomOptions, RandomPlanner
from mnbv_opt.planners.static import StaticOptions, StaticPlanner
from mnbv_opt.planners.true_objective import PoseOptions

__all__ = ["Frame", "Plan", "Planner", "PLANNERS", "PLAN_STATUSES", "FRAME_ENDS", "register", "planner_class",
           "make_planner", "MNBVPlanner", "MNBVOptions", "StaticPlanner", "StaticOptions",
           "OrbitPlanner", "OrbitOptions", "ApproachPlanner", "ApproachOptions", "RandomPlanner", "RandomOptions",
           "IndependentPlanner", "IndependentOptions", "IsotropicPlanner", "IsotropicOptions", "DirectPlanner",
           "DirectOptions", "HorizonPlanner", "PoseOptions"]
