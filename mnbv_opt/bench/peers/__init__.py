"""Peers for the benchmarks: what a researcher would write by hand, one method per file.

Plain-Python implementations of the same formulas and the same step control as the package's
compiled hot path; :mod:`mnbv_opt.bench.suite` times them side by side, and the tests check that
they reach the same answers (an independent computation of the same method).

- :func:`numpy_next_best_view` (:mod:`.numpy_nbv`): Proposition 3.1's gradient, RK4 on the arclength flow;
- :func:`numpy_realize_flow` (:mod:`.numpy_flow`): the barrier flow with the analytic gradients (21)-(25);
- :func:`pymanopt_realize` (:mod:`.pymanopt_flow`): steepest descent on ψ̂ over R³ × SO(3) (needs pymanopt);
- :func:`slsqp_check` (:mod:`.slsqp`): SciPy's SLSQP on the realization NLP, an independent check of Ipopt's answer;
- :mod:`.numba_frame`: the whole frame (observe, filter, objective, next best view, margin, barrier flow) as
  ``@numba.njit`` kernels with the package's step rules (needs numba; not imported here, so that importing
  the peers does not import numba: ``from mnbv_opt.bench.peers.numba_frame import NumbaFrame``);
- :mod:`.rockit_horizon`: the receding-horizon planner's NLP as a discrete-time optimal-control problem in rockit
  (Ipopt), the peer of the structured SQP (needs rockit-meco; imported on use, not here).
"""

from mnbv_opt.bench.peers.numpy_flow import numpy_realize_flow
from mnbv_opt.bench.peers.numpy_nbv import numpy_next_best_view
from mnbv_opt.bench.peers.pymanopt_flow import pymanopt_realize
from mnbv_opt.bench.peers.slsqp import NumpyNLP, slsqp_check

__all__ = ["numpy_next_best_view", "numpy_realize_flow", "pymanopt_realize", "slsqp_check", "NumpyNLP"]
