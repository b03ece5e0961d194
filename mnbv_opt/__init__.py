"""mnbv-opt: the mobile Next-Best-View for active stereo localization of moving targets.

The method of C. Freundlich, P. Mordohai and M. M. Zavlanos, "Hybrid control for mobile target
localization with stereo vision", IEEE Conference on Decision and Control (CDC), 2013; the model
with every equation and where it is computed is ``docs/model.md``.

Layers (each a subpackage):

- :mod:`mnbv_opt.model` — the stereo camera and its quantization covariance, the Kalman filters,
  the objectives, the relative next best view, the simulated observation;
- :mod:`mnbv_opt.realize` — the world-frame realization of a view: the paper's barrier flow and the
  Ipopt NLP, their options and the shared instance/result records;
- :mod:`mnbv_opt.planners` — the planner interface of the hybrid loop and its planners;
- :mod:`mnbv_opt.sim` — scenarios, the hybrid loop, Monte Carlo studies, saved results;
- :mod:`mnbv_opt.io` — problem files and random instances; :mod:`mnbv_opt.twostage` one instance;
- :mod:`mnbv_opt.viz`, :mod:`mnbv_opt.bench`, :mod:`mnbv_opt.cli` — figures, benchmarks, the command.
"""

from mnbv_opt.errors import InputError, SolverError
from mnbv_opt.geometry import exp_so3, log_so3, look_at_rotation
from mnbv_opt.io.instances import random_problem
from mnbv_opt.io.problem import Problem, bundled_problems
from mnbv_opt.model.camera import StereoCamera, paper_camera
from mnbv_opt.model.filter import MotionModel, TargetFilters, fused_covariance, initialize, predict, update
from mnbv_opt.model.objectives import ObjectivePrior, centroid, objective_prior, supremum
from mnbv_opt.model.relative import NBVResult, h_gradient_analytic, next_best_view, potential, potential_gradient
from mnbv_opt.planners import (
    PLANNERS,
    DirectOptions,
    Frame,
    MNBVOptions,
    MNBVPlanner,
    Plan,
    Planner,
    PoseOptions,
    make_planner,
    register,
)
from mnbv_opt.realize.flow import realize_flow
from mnbv_opt.realize.nlp import realize_nlp
from mnbv_opt.realize.options import FlowOptions, NLPOptions
from mnbv_opt.realize.spec import Realization, RealizationSpec, evaluate
from mnbv_opt.sim.loop import RunResult, simulate_run
from mnbv_opt.sim.montecarlo import StudyResult, run_study
from mnbv_opt.sim.results import load_study, save_study
from mnbv_opt.sim.scenarios import Scenario, bundled_scenario, load_scenario
from mnbv_opt.twostage import DirectResult, SolveResult, run_realization, solve, solve_direct

#: the hybrid loop's Monte Carlo study (an alias of :func:`run_study`)
simulate = run_study

__version__ = "0.1.0"

__all__ = [
    "StereoCamera", "paper_camera", "InputError", "SolverError",
    "exp_so3", "log_so3", "look_at_rotation",
    "MotionModel", "TargetFilters", "fused_covariance", "initialize", "predict", "update",
    "ObjectivePrior", "centroid", "supremum", "objective_prior",
    "NBVResult", "next_best_view", "potential", "potential_gradient", "h_gradient_analytic",
    "RealizationSpec", "Realization", "evaluate", "FlowOptions", "NLPOptions", "realize_flow", "realize_nlp",
    "Planner", "Frame", "Plan", "PLANNERS", "register", "make_planner", "MNBVPlanner", "MNBVOptions", "DirectOptions",
    "PoseOptions",
    "Problem", "bundled_problems", "random_problem", "SolveResult", "solve", "run_realization", "DirectResult",
    "solve_direct",
    "Scenario", "load_scenario", "bundled_scenario", "simulate_run", "RunResult", "run_study", "simulate",
    "StudyResult", "save_study", "load_study",
]
