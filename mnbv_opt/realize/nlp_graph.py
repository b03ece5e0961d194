"""The realization NLP as a CasADi graph and its cached Ipopt solvers (the engine of
:func:`mnbv_opt.realize.nlp.realize_nlp`; the formulation and its reasons are there)."""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from mnbv_opt.compiled import Buffered, BufferedSolver
from mnbv_opt.model.camera import StereoCamera
from mnbv_opt.model.symbolic import sx_fov_linear, sx_psi, sx_relative
from mnbv_opt.realize.options import IPOPT_DEFAULTS
from mnbv_opt.realize.spec import RealizationSpec

#: nlpsol (CasADi-level) option names; every other key of ``ipopt_options`` goes to Ipopt
_CASADI_OPTS = {
    "print_time",
    "expand",
    "jit",
    "compiler",
    "jit_options",
    "verbose",
    "record_time",
    "error_on_fail",
    "bound_consistency",
    "calc_lam_x",
    "calc_lam_p",
    "calc_f",
    "calc_g",
}

_IPOPT_WARM = {
    "warm_start_init_point": "yes",
    "mu_init": 1e-6,
    "warm_start_bound_push": 1e-9,
    "warm_start_bound_frac": 1e-9,
    "warm_start_slack_bound_push": 1e-9,
    "warm_start_slack_bound_frac": 1e-9,
    "warm_start_mult_bound_push": 1e-9,
}


# ------------------------------------------------------------------------------------ the program
@dataclass
class RealizationNLP:
    """The SX graph of the realization NLP for one (camera, n), and its Ipopt solvers per option set.

    ``nlp`` is the ``{x, p, f, g}`` dict given to ``nlpsol``; ``lbg``/``ubg`` the constraint bounds
    without motion limits (the margin is a parameter inside g; the travel's upper bound ``ubg[i_travel]``
    and the turn's lower bound ``lbg[i_turn]`` are set per solve); ``fparts(x, p) -> (ψ, motion)``
    evaluates the two parts of the objective; ``build_seconds`` the time spent building the graph.

    The turn row (the last of g) is in the solver only for a solve with a rotation limit
    (:meth:`solver` with ``turn=True``): a row with infinite bounds would still enter Ipopt's KKT
    systems and change its iterates at rounding level, so a solve without a limit uses the solver
    without the row, the NLP of earlier versions bit for bit. Either way the multipliers a caller sees
    (``lam_g`` of a warm start) have the full layout of :attr:`ng` entries, the row's 0 without a limit.
    """

    camera: StereoCamera
    n: int
    nlp: dict
    lbg: np.ndarray
    ubg: np.ndarray
    fparts: ca.Function
    build_seconds: float
    solvers: dict = field(default_factory=dict)
    solver_seconds: dict = field(default_factory=dict)
    buffers: dict = field(default_factory=dict)
    _report: object = None

    N_ORTH = 6  # the first six entries of g: RᵀR = I
    I_DET = 6  # g[6]: det R >= 0

    @property
    def nx(self) -> int:
        return 12

    @property
    def ng(self) -> int:
        return 9 + 5 * self.n

    @property
    def i_travel(self) -> int:
        """The index in g of the travel ``‖r - r0‖²`` (after the 7 rotation and 5n field-of-view entries)."""
        return 7 + 5 * self.n

    @property
    def i_turn(self) -> int:
        """The index in g of the turn ``tr(R0ᵀ R)`` (the last entry)."""
        return 8 + 5 * self.n

    def solver(self, opts_key: tuple, warm: bool, turn: bool = False) -> ca.Function:
        """The Ipopt solver for an option set (cached); built on first use. ``turn``: with the turn row
        (:attr:`ng` constraints), else without it (``ng - 1``, the rows before it)."""
        key = (opts_key, warm, turn)
        S = self.solvers.get(key)
        if S is None:
            t0 = time.perf_counter()
            casadi_opts, ipopt_opts = dict(opts_key[0]), dict(opts_key[1])
            ipopt = dict(IPOPT_DEFAULTS)
            if warm:
                ipopt.update(_IPOPT_WARM)
            ipopt.update(ipopt_opts)
            opts = {"print_time": False, "error_on_fail": False, **casadi_opts}
            opts["ipopt"] = ipopt
            nlp = self.nlp if turn else {**self.nlp, "g": self.nlp["g"][: self.i_turn]}
            S = ca.nlpsol(f"realize_nlp_{self.n}{'_turn' if turn else ''}{'_warm' if warm else ''}", "ipopt", nlp,
                          opts)
            self.solvers[key] = S
            self.solver_seconds[key] = time.perf_counter() - t0
        return S

    def report(self, spec: RealizationSpec, r, R) -> tuple:
        """``(ψ, ψ̂ formula, per-target smallest slack (n,), max|RᵀR - I|, det R)`` at (r, R) in one
        compiled call (:func:`mnbv_opt.realize.barrier.pose_report_graph`; the arrays are this object's
        buffers: copy what you keep)."""
        B = self._report
        if B is None:
            from mnbv_opt.compiled import compiled
            from mnbv_opt.realize.barrier import pose_report_graph

            B = self._report = Buffered(compiled(pose_report_graph(self.camera, self.n)))
            B.R = B.args[1].reshape(3, 3).T  # R, stored column-major
        a = B.args
        a[0][:] = r
        B.R[...] = R
        a[2][:] = spec.targets.ravel()
        a[3][:] = spec.view
        a[4][:] = spec.objective
        a[5][0] = spec.rho
        psi, psi_hat, slack, ortho, det = B()
        return psi[0], psi_hat[0], slack, ortho[0], det[0]

    def buffered(self, opts_key: tuple, warm: bool, turn: bool = False) -> BufferedSolver:
        """The solver of :meth:`solver` behind zero-copy buffers (cached per option set)."""
        key = (opts_key, warm, turn)
        B = self.buffers.get(key)
        if B is None:
            B = self.buffers[key] = BufferedSolver(self.solver(opts_key, warm, turn))
        return B


_CACHE: dict = {}
_LOCK = threading.Lock()


def build_nlp(camera: StereoCamera, n: int) -> RealizationNLP:
    """The realization NLP for ``n`` targets seen by ``camera``, built once and cached.

    Variables ``x = [r, vec(R)]``; parameters ``p = [vec(X), p_o, x̂_o, r0, vec(R0), margin, μ_m]``;
    objective ψ (13) + μ_m (‖r - r0‖² + ‖R - R0‖_F²); constraints: six ``RᵀR = I`` entries, ``det R >= 0``,
    ``sx_fov_linear(Rᵀ(x̂_i - r)) - margin >= 0`` ((14) with (15)) for every target, the travel
    ``‖r - r0‖² <= L²`` (its upper bound set per solve: +inf without a travel limit) and the turn
    ``tr(R0ᵀ R) >= 1 + 2 cos θ_max`` last (linear in R; its lower bound set per solve by
    :func:`turn_bound`: -inf without a rotation limit). Both motion rows come after the rows of
    earlier versions, which keep their indices.
    """
    n = int(n)
    if n < 1:
        raise ValueError(f"need at least one target, got n = {n}")
    key = (camera, n)
    with _LOCK:
        prob = _CACHE.get(key)
        if prob is not None:
            return prob
        t0 = time.perf_counter()
        x = ca.SX.sym("x", 12)
        r = x[:3]
        R = ca.reshape(x[3:12], 3, 3)
        X = ca.SX.sym("X", 3, n)
        p_o = ca.SX.sym("p_o", 3)
        x_o = ca.SX.sym("x_o", 3)
        r0 = ca.SX.sym("r0", 3)
        R0 = ca.SX.sym("R0", 3, 3)
        margin = ca.SX.sym("margin")
        weight = ca.SX.sym("weight")
        p = ca.vertcat(ca.vec(X), p_o, x_o, r0, ca.vec(R0), margin, weight)

        psi = sx_psi(r, R, p_o, x_o)
        motion = ca.sumsqr(r - r0) + ca.sumsqr(R - R0)
        f = psi + weight * motion

        RtR = ca.mtimes(R.T, R)
        orth = [RtR[j, k] - (1.0 if j == k else 0.0) for j in range(3) for k in range(j, 3)]
        fov = [sx_fov_linear(camera, sx_relative(r, R, X[:, i])) - margin for i in range(n)]
        # tr(R0ᵀ R) = Σ R0 ∘ R: for rotations 1 + 2 cos θ with θ the angle of R0ᵀ R
        g = ca.vertcat(*orth, ca.det(R), *fov, ca.sumsqr(r - r0), ca.dot(ca.vec(R0), ca.vec(R)))

        lbg = np.zeros(9 + 5 * n)
        lbg[-2:] = -np.inf
        ubg = np.full(9 + 5 * n, np.inf)
        ubg[:6] = 0.0
        fparts = ca.Function("realize_nlp_parts", [x, p], [psi, motion])
        prob = RealizationNLP(
            camera=camera,
            n=n,
            nlp={"x": x, "p": p, "f": f, "g": g},
            lbg=lbg,
            ubg=ubg,
            fparts=fparts,
            build_seconds=time.perf_counter() - t0,
        )
        _CACHE[key] = prob
        return prob


def turn_bound(max_turn: float | None) -> float:
    """The lower bound of the turn row ``tr(R0ᵀ R)`` for a rotation limit (rad): ``1 + 2 cos(max_turn)``
    (the trace of a rotation by θ is ``1 + 2 cos θ``, decreasing on [0, π]); -inf (no constraint) for
    None, inf or a limit of at least π, which every rotation meets."""
    if max_turn is None or not max_turn < math.pi:
        return -math.inf
    return 1.0 + 2.0 * math.cos(max(float(max_turn), 0.0))


_DEFAULT_KEYS: dict = {}


def split_options(ipopt_options: dict | None, tol: float) -> tuple:
    """Split user options into (CasADi-level, Ipopt) and freeze them into a hashable cache key."""
    if not ipopt_options:  # the usual case: memoized per tolerance
        key = _DEFAULT_KEYS.get(tol)
        if key is None:
            key = _DEFAULT_KEYS[tol] = _split_items((), tol)
        return key
    return _split_items(ipopt_options.items(), tol)


def _split_items(items, tol: float) -> tuple:
    casadi_opts, ipopt_opts = {}, {"tol": float(tol)}
    for k, v in items:
        if k.startswith("ipopt."):
            ipopt_opts[k[6:]] = v
        elif k in _CASADI_OPTS:
            casadi_opts[k] = v
        else:
            ipopt_opts[k] = v

    def freeze(d):
        return tuple(sorted((k, repr(v) if isinstance(v, (dict, list)) else v) for k, v in d.items()))

    return freeze(casadi_opts), freeze(ipopt_opts)
