"""mnbv-opt: the mobile Next-Best-View for active stereo localization of moving targets."""

from mnbv_opt.camera import StereoCamera, paper_camera
from mnbv_opt.errors import InputError, SolverError
from mnbv_opt.filter import MotionModel, TargetFilters, fused_covariance, initialize, predict, update
from mnbv_opt.objectives import ObjectivePrior, centroid, objective_prior, supremum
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
]
