"""mnbv-opt: the mobile Next-Best-View for active stereo localization of moving targets.

Core model (camera, filter, objectives, relative next best view) and the two world-frame
realizations, problem files and ``solve``. The realization methods live in their modules
(``from mnbv_opt.realize_flow import realize_flow``, ``from mnbv_opt.realize_nlp import realize_nlp``);
``mnbv_opt.realize(spec, "barrier" | "nlp")`` dispatches to them.
"""

from mnbv_opt.camera import StereoCamera, paper_camera
from mnbv_opt.errors import InputError, SolverError
from mnbv_opt.filter import MotionModel, TargetFilters, fused_covariance, initialize, predict, update
from mnbv_opt.objectives import ObjectivePrior, centroid, objective_prior, supremum
from mnbv_opt.problem import Problem, SolveResult, bundled_problems, random_problem, realize, solve
from mnbv_opt.realization import Realization, RealizationSpec, evaluate
from mnbv_opt.relative import NBVResult, h_gradient_analytic, next_best_view, potential, potential_gradient

__version__ = "0.1.0"

__all__ = [
    "StereoCamera",
    "paper_camera",
    "InputError",
    "SolverError",
    "MotionModel",
    "TargetFilters",
    "fused_covariance",
    "initialize",
    "predict",
    "update",
    "ObjectivePrior",
    "centroid",
    "supremum",
    "objective_prior",
    "NBVResult",
    "next_best_view",
    "potential",
    "potential_gradient",
    "h_gradient_analytic",
    "Problem",
    "SolveResult",
    "solve",
    "random_problem",
    "bundled_problems",
    "Realization",
    "RealizationSpec",
    "evaluate",
    "realize",
]
