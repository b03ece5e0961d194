"""rockit peer of the receding-horizon planner's NLP: one frame's
:class:`~mnbv_opt.planners.horizon_sqp.HorizonProblem` written as a control engineer would write it in
an optimal-control toolkit (rockit, https://gitlab.kuleuven.be/meco-software/rockit, on CasADi), solved
by Ipopt with the exact Hessian; the peer of :func:`mnbv_opt.planners.horizon_sqp.solve` (needs the
``rockit-meco`` package: ``pip install mnbv-opt[bench]``).

**The optimal-control problem.** A discrete-time system with one stage per frame (rockit's
``set_next``, ``MultipleShooting(N=N)``, one unit of time per frame), N stages, nodes 0..N (node 0 the
current frame, node j frame k + j):

- states: the camera's position ``r`` (3) and rotation ``R`` (its 9 entries, column-major); for every
  objective target its predicted state ``z`` (9) and predicted covariance ``U`` (the 45 entries of its
  lower triangle, normalized by the prediction's standard deviations: :func:`_target_step`), the
  Kalman filter in its one-step-prediction form (node j holds ``ẑ_{k+j+1|k+j}``, ``U_{k+j+1|k+j}``);
- controls: the scaled step ``a`` (translation, ``r⁺ = r + L a``) and ``w`` (rotation vector,
  ``R⁺ = R Exp(Θ w)``, Rodrigues' formula), and for the supremum the epigraph variable ``t``
  (the frame's worst scaled criterion, a control: one per stage);
- dynamics: the pose step, and per target the Kalman update at the new pose (observation covariance
  ``R Σ(Rᵀ(x - r)) Rᵀ`` of the predicted position, :func:`~mnbv_opt.model.posterior.sx_observation_covariance`,
  :func:`~mnbv_opt.model.posterior.sx_kalman_gain_update`) followed by the prediction ``F · F ᵀ + W``;
- stage cost of stage j (frame k + j + 1): the criterion of the updated position covariance at the
  new pose, ``h_ij = criterion(U⁺[:3, :3])``; the supremum as an epigraph ``s h_ij <= t_j``, cost
  ``Σ_j c_j t_j``; the mean ``Σ_j c_j s mean_i h_ij`` (the centroid: one virtual target);
- path constraints: ``‖a‖² <= 1`` and ``‖w‖² <= 1`` on every stage (the travel limit L and the rotation
  limit Θ: ``angle(R_{j-1}ᵀ R_j) = Θ ‖w_j‖``, the rotation row of the SQP in another monotone form);
  every kept target's predicted position ``X_j`` (a per-node parameter) inside the view with
  ``margin + MARGIN_PAD`` at nodes 1..N (:func:`~mnbv_opt.model.symbolic.sx_fov_linear`);
- initial state: node 0 = the current pose and the targets' predictions ``Zo``, ``Uo``.

**Why these coordinates.** Rotation-matrix entries as states, advanced by ``R Exp(Θ w)``: node 0 is
orthonormal (a parameter) and the dynamics multiply it by exact rotations, so every node is a rotation
to the defect constraints' tolerance without an orthogonality constraint (``RᵀR = I`` on top of the
dynamics would be redundant and break Ipopt's constraint qualification); the rotation limit is then a
plain bound on the control's norm, as the travel limit is. The returned poses are recomputed from the
controls (exact rotations, :func:`~mnbv_opt.planners.pose_nlp.pose_sequence`), as a controller
executes them. The covariances as states (multiple shooting) keep every stage's derivatives local:
the Lagrangian's Hessian is block-sparse, where single shooting through the Kalman chain grows like
N² (:mod:`mnbv_opt.planners.pose_nlp`).

**Built once, solved many times.** :func:`rockit_horizon` builds and caches one rockit ``Ocp`` per
(camera, objective targets k, kept targets n, N, objective, criterion, motion model); every frame's
numbers enter as rockit parameters (``ocp.parameter``: current pose, predictions, per-node target
positions, margin, scale, limits, weights) and the start as the initial guess, through
``ocp.to_function`` (rockit's recommended form for repeated solves: one CasADi Function, no rebuild).
``expand=True``: the MX graph expanded to SX (faster evaluation; the oracle runs in CasADi's virtual
machine, not compiled).

What differs from the package's solver: Ipopt (interior point) rather than an active-set SQP; the
start is primal only (rockit's ``to_function`` takes no multipliers); the Kalman chain is carried as
states (45 + 9 per target per node) rather than eliminated; the rotation limit is ``‖w‖² <= 1`` on the
step's rotation vector (as in :mod:`~mnbv_opt.planners.pose_nlp`) rather than the SQP's chordal trace
row (the same set). The problem has several local minima: from the current pose (a cold start) the
SQP and Ipopt can reach different ones, and Ipopt may not converge at all on a tight margin (measured:
200 iterations on a test case whose margin binds at every frame, with the monotone and the adaptive
barrier alike, where the SQP converges in 16); near a solution, the receding horizon's warm start,
both reach the same point (tests/bench/test_rockit_horizon.py).
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from mnbv_opt.model.camera import StereoCamera
from mnbv_opt.model.filter import MotionModel
from mnbv_opt.model.posterior import sx_kalman_gain_update, sx_observation_covariance
from mnbv_opt.model.symbolic import sx_criterion, sx_exp_so3, sx_fov_linear
from mnbv_opt.planners.pose_nlp import MARGIN_PAD, pose_sequence

#: Ipopt's options: the tolerances of the single-shooting reference NLP (:data:`~mnbv_opt.planners.pose_nlp.IPOPT_OPTIONS`:
#: tol 1e-9, constraints 1e-8, no bound relaxation), the adaptive barrier with a small first value (a
#: start near the solution), without that NLP's LOQO oracle (here it drove μ to 1e-11 within five
#: iterations and then crawled: 46 iterations from the current pose at N = 5 against 30 with the default
#: oracle, and from starts near the solution it spent its 200 iterations on both cases of the test,
#: measured) and without its dual warm start (rockit's Function takes a primal start only)
IPOPT_OPTIONS = {"print_level": 0, "sb": "yes", "tol": 1e-9, "constr_viol_tol": 1e-8, "bound_relax_factor": 0.0,
                 "mu_strategy": "adaptive", "mu_init": 1e-4, "max_iter": 200}
#: Ipopt's statuses taken as solved
SOLVED = ("Solve_Succeeded", "Solved_To_Acceptable_Level")


def available() -> bool:
    """rockit importable."""
    try:
        import rockit  # noqa: F401
    except ImportError:
        return False
    return True


#: the lower triangle of a 9 x 9 matrix, column by column (the covariance states' 45 entries)
TRIL = np.array([(a, b) for b in range(9) for a in range(b, 9)])


def _sym(v):
    """The symmetric 9 x 9 SX matrix of its lower triangle ``v`` (45, :data:`TRIL`'s order)."""
    M = ca.SX.zeros(9, 9)
    for e, (a, b) in enumerate(TRIL):
        M[a, b] = v[e]
        M[b, a] = v[e]
    return M


def tril(U: np.ndarray) -> np.ndarray:
    """The lower triangle (45) of a symmetric 9 x 9 array, :data:`TRIL`'s order."""
    return np.asarray(U, float)[TRIL[:, 0], TRIL[:, 1]]


def _target_step(cam: StereoCamera, model: MotionModel, criterion: str) -> ca.Function:
    """One target, one stage: ``(z, Ũ, d, r⁺, vec R⁺) -> (z⁺, Ũ⁺, h)``: the Kalman update at the new
    pose (h the criterion of its position covariance), then the prediction to the next frame. The
    covariance is carried as the 45 entries of its lower triangle (:data:`TRIL`), normalized:
    ``U = D Ũ D`` with ``D = diag(d)``, d the square roots of the prediction's diagonal at node 0 (a
    parameter). The entries of U span four orders of magnitude (position variances ~1e-4 m², the
    accelerations' ~1), Ũ's are of order one, so that Ipopt's absolute constraint tolerance means the
    same on each (without it Ipopt did not converge from the current pose on a recorded frame, measured)."""
    F, W = ca.DM(model.F), ca.DM(model.W)
    z, Uv, d = ca.SX.sym("z", 9), ca.SX.sym("U", 45), ca.SX.sym("d", 9)
    r, Rv = ca.SX.sym("r", 3), ca.SX.sym("R", 9)
    D, Di = ca.diag(d), ca.diag(1 / d)
    R = ca.reshape(Rv, 3, 3)
    S = sx_observation_covariance(cam, z[:3], r, R)
    Up = sx_kalman_gain_update(ca.mtimes([D, _sym(Uv), D]), S)[0]
    h = sx_criterion(Up[:3, :3], criterion)
    Un = ca.mtimes([Di, F, Up, F.T, Di]) + ca.mtimes([Di, W, Di])
    Un = (Un + Un.T) / 2
    return ca.Function("kalman_stage", [z, Uv, d, r, Rv],
                       [ca.mtimes(F, z), ca.vertcat(*[Un[a, b] for a, b in TRIL]), h])


def _pose_step() -> ca.Function:
    """``(r, vec R, a, w, L, Θ) -> (r + L a, vec(R Exp(Θ w)))``."""
    r, Rv, a, w, L, T = ca.SX.sym("r", 3), ca.SX.sym("R", 9), ca.SX.sym("a", 3), ca.SX.sym("w", 3), ca.SX.sym("L"), \
        ca.SX.sym("T")
    return ca.Function("pose_stage", [r, Rv, a, w, L, T],
                       [r + L * a, ca.vec(ca.mtimes(ca.reshape(Rv, 3, 3), sx_exp_so3(T * w)))])


def _fov_rows(cam: StereoCamera) -> ca.Function:
    """``(r, vec R, x) -> g (5)``: the signed field-of-view rows of the world point x from the pose."""
    r, Rv, x = ca.SX.sym("r", 3), ca.SX.sym("R", 9), ca.SX.sym("x", 3)
    return ca.Function("fov_rows", [r, Rv, x], [sx_fov_linear(cam, ca.mtimes(ca.reshape(Rv, 3, 3).T, x - r))])


@dataclass
class RockitHorizon:
    """The rockit problem for one (camera, k, n, N, objective, criterion, motion model) and its
    solve Function (module docstring); :meth:`solve` runs one frame."""

    camera: StereoCamera
    model: MotionModel
    criterion: str
    objective: str
    k: int
    n: int
    steps: int
    function: ca.Function = None
    build_seconds: float = 0.0
    first_call_seconds: float = 0.0
    stage_fns: dict = field(default_factory=dict)
    _calls: int = 0

    @property
    def epigraph(self) -> bool:
        return self.objective == "supremum"

    def build(self, ipopt_options: dict | None = None) -> RockitHorizon:
        from rockit import MultipleShooting, Ocp

        t0 = time.perf_counter()
        N, k, n = self.steps, self.k, self.n
        ocp = Ocp(t0=0, T=float(N))  # (one unit of time per frame; the time plays no part)
        r, Rv = ocp.state(3), ocp.state(9)
        zs = [ocp.state(9) for _ in range(k)]
        Us = [ocp.state(45) for _ in range(k)]
        a, w = ocp.control(3), ocp.control(3)
        t = ocp.control() if self.epigraph else None
        L, T, s, m = ocp.parameter(), ocp.parameter(), ocp.parameter(), ocp.parameter()
        r0, R0v = ocp.parameter(3), ocp.parameter(9)
        Z0, U0 = ocp.parameter(9 * k), ocp.parameter(45 * k)  # (rockit takes column parameters)
        Dn = ocp.parameter(9 * k)  # the covariances' normalization (_target_step)
        c = ocp.parameter(grid="control")  # the weights c_j of the stages
        X = ocp.parameter(3 * n, grid="control", include_last=True)  # the kept targets' positions per node
        pose, stage, fov = _pose_step(), _target_step(self.camera, self.model, self.criterion), _fov_rows(self.camera)
        self.stage_fns = {"pose": pose, "stage": stage, "fov": fov}
        r1, R1v = pose(r, Rv, a, w, L, T)
        ocp.set_next(r, r1)
        ocp.set_next(Rv, R1v)
        h = []
        for i in range(k):
            zn, Un, hi = stage(zs[i], Us[i], Dn[9 * i: 9 * i + 9], r1, R1v)
            ocp.set_next(zs[i], zn)
            ocp.set_next(Us[i], Un)
            h.append(hi)
        if self.epigraph:
            for hi in h:
                ocp.subject_to(s * hi - t <= 0, include_last=False)
            ocp.add_objective(ocp.sum(c * t))
        else:
            ocp.add_objective(ocp.sum(c * s * sum(h) / k))
        ocp.subject_to(ca.sumsqr(a) <= 1, include_last=False)
        ocp.subject_to(ca.sumsqr(w) <= 1, include_last=False)
        for i in range(n):
            ocp.subject_to(fov(r, Rv, X[3 * i: 3 * i + 3]) - m - MARGIN_PAD >= 0, include_first=False)
        ocp.subject_to(ocp.at_t0(r) == r0)
        ocp.subject_to(ocp.at_t0(Rv) == R0v)
        for i in range(k):
            ocp.subject_to(ocp.at_t0(zs[i]) == Z0[9 * i: 9 * i + 9])
            ocp.subject_to(ocp.at_t0(Us[i]) == U0[45 * i: 45 * i + 45])
        # (placeholder values: rockit wants one for every parameter before it transcribes; each solve
        # passes its own through the Function's inputs)
        for p, v in ((L, 1.0), (T, 1.0), (s, 1.0), (m, 0.0), (r0, np.zeros(3)), (R0v, np.eye(3).ravel()),
                     (Z0, np.zeros(9 * k)), (Dn, np.ones(9 * k)), (U0, np.tile(tril(np.eye(9)), k)), (c, np.ones(N)),
                     (X, np.zeros((3 * n, N + 1)))):
            ocp.set_value(p, v)
        opts = {"expand": True, "print_time": False, "error_on_fail": False,
                "ipopt": {**IPOPT_OPTIONS, **(ipopt_options or {})}}
        ocp.solver("ipopt", opts)
        ocp.method(MultipleShooting(N=N))
        states = [r, Rv, *zs, *Us]
        controls = [a, w] + ([t] if self.epigraph else [])
        ins = [ocp.value(L), ocp.value(T), ocp.value(s), ocp.value(m), ocp.value(r0), ocp.value(R0v), ocp.value(Z0),
               ocp.value(U0), ocp.value(Dn), ocp.sample(c, grid="control-")[1], ocp.sample(X, grid="control")[1]]
        ins += [ocp.sample(x, grid="control")[1] for x in states]
        ins += [ocp.sample(u, grid="control-")[1] for u in controls]
        outs = [ocp.sample(u, grid="control-")[1] for u in controls] + [ocp.sample(r, grid="control")[1],
                                                                        ocp.sample(Rv, grid="control")[1]]
        outs += [ocp.sample(ca.vertcat(*h), grid="control-")[1]]
        self.function = ocp.to_function(f"rockit_horizon_{self.objective}_{self.criterion}_{k}_{n}_{N}", ins, outs)
        self.ocp = ocp
        self.build_seconds = time.perf_counter() - t0
        return self

    # --------------------------------------------------------------------------------- one frame
    def start(self, prob, r: np.ndarray, R: np.ndarray) -> dict:
        """The initial guess from the poses r (N, 3), R (N, 3, 3): the steps as controls, the states
        simulated through the dynamics (the chain along the start poses), t at the supremum."""
        from mnbv_opt.geometry import log_so3_small

        N = self.steps
        rp, Rp = np.asarray(prob.r0, float), np.asarray(prob.R0, float)
        A, Wc = np.zeros((3, N)), np.zeros((3, N))
        for j in range(N):
            A[:, j] = (r[j] - rp) / prob.travel
            Wc[:, j] = log_so3_small(Rp.T @ R[j]) / prob.turn
            rp, Rp = r[j], R[j]
        return self.simulate(prob, A, Wc)

    def simulate(self, prob, A: np.ndarray, Wc: np.ndarray) -> dict:
        """The states along the controls ``A``, ``Wc`` (3, N) (the dynamics, numerically) and the
        criteria ``h`` (k, N)."""
        N, k = self.steps, self.k
        pose, stage = self.stage_fns["pose"], self.stage_fns["stage"]
        r = np.zeros((3, N + 1))
        Rv = np.zeros((9, N + 1))
        Z = np.zeros((k, 9, N + 1))
        U = np.zeros((k, 45, N + 1))
        h = np.zeros((k, N))
        r[:, 0] = prob.r0
        Rv[:, 0] = np.asarray(prob.R0, float).ravel(order="F")
        d = normalization(prob)
        for i in range(k):
            Z[i, :, 0] = prob.Zo[i]
            U[i, :, 0] = tril(np.asarray(prob.Uo[i], float) / np.outer(d[i], d[i]))
        for j in range(N):
            r1, R1 = (np.array(v).ravel() for v in pose(r[:, j], Rv[:, j], A[:, j], Wc[:, j], prob.travel, prob.turn))
            r[:, j + 1], Rv[:, j + 1] = r1, R1
            for i in range(k):
                zn, Un, hi = stage(Z[i, :, j], U[i, :, j], d[i], r1, R1)
                Z[i, :, j + 1], U[i, :, j + 1], h[i, j] = np.array(zn).ravel(), np.array(Un).ravel(), float(hi)
        return {"a": A, "w": Wc, "r": r, "R": Rv, "Z": Z, "U": U, "h": h}

    def solve(self, prob, r: np.ndarray, R: np.ndarray) -> dict:
        """One frame's problem ``prob`` (a :class:`~mnbv_opt.planners.horizon_sqp.HorizonProblem` with this
        shape) from the poses r (N, 3), R (N, 3, 3). Returns ``status``, ``iterations``, ``r``, ``R``
        (N poses from the controls), ``h`` (k, N), ``f`` (the objective), ``seconds`` (the solve
        Function's call alone) and ``defect`` (the largest gap between the states' poses and the
        controls' poses)."""
        N, k, n = self.steps, self.k, self.n
        if prob.X.shape[1] != n or prob.Zo.shape[0] != k or prob.steps != N:
            raise ValueError(f"problem of shape (k={prob.Zo.shape[0]}, n={prob.X.shape[1]}, N={prob.steps}); "
                             f"this peer is built for (k={k}, n={n}, N={N})")
        x0 = self.start(prob, r, R)
        sh = prob.scale * x0["h"]
        # (node j: frame k + j, its targets' positions stacked; node 0's rows are not imposed)
        Xn = np.stack([np.asarray(prob.X[max(j - 1, 0)], float).ravel() for j in range(N + 1)], 1)
        args = [prob.travel, prob.turn, prob.scale, prob.margin, prob.r0, np.asarray(prob.R0, float).ravel(order="F"),
                np.asarray(prob.Zo, float).ravel(), x0["U"][:, :, 0].ravel(), normalization(prob).ravel(),
                np.asarray(prob.weights, float)[None, :], Xn, x0["r"], x0["R"]]
        args += [x0["Z"][i] for i in range(k)] + [x0["U"][i] for i in range(k)]
        args += [x0["a"], x0["w"]] + ([(sh.max(0) if sh.size else np.zeros(N))[None, :]] if self.epigraph else [])
        t0 = time.perf_counter()
        out = self.function(*args)
        seconds = time.perf_counter() - t0
        if not self._calls:
            self.first_call_seconds = seconds
        self._calls += 1
        st = self._stats()
        A, Wc = np.array(out[0]), np.array(out[1])
        poses = pose_sequence(np.concatenate([np.r_[A[:, j], Wc[:, j]] for j in range(N)]), N, prob.r0, prob.R0,
                              prob.travel, prob.turn)
        rs = np.array([p[0] for p in poses])
        Rs = np.array([p[1] for p in poses])
        nres = 3 if self.epigraph else 2
        r_st, R_st = np.array(out[nres]), np.array(out[nres + 1])
        defect = max(float(np.abs(r_st[:, 1:].T - rs).max()),
                     float(np.abs(R_st[:, 1:].T - np.stack([q.ravel(order="F") for q in Rs])).max()))
        h = np.array(out[nres + 2]).reshape(k, N)
        return {"status": st.get("return_status", "unknown"), "iterations": int(st.get("iter_count", -1)),
                "r": rs, "R": Rs, "h": h, "f": objective_value(prob, h), "seconds": seconds, "defect": defect,
                "controls": (A, Wc)}

    def _stats(self) -> dict:
        """Ipopt's statistics of the last call (the solver inside rockit's Function keeps them in the
        memory the call checked out: the first that has them)."""
        S = self.function.find_function("solver")
        for mem in range(4):
            try:
                return dict(S.stats(mem))
            except RuntimeError:
                continue
        return {}


def single_threaded_blas() -> int | None:
    """Set the OpenBLAS that CasADi's Ipopt (MUMPS) links to one thread (threadpoolctl does not see that
    library); returns the previous count, None if not found. On a loaded machine its threads spin
    against the other processes (measured: a third of the solve's time, in system time)."""
    import ctypes
    import glob
    import os

    for path in glob.glob(os.path.join(os.path.dirname(ca.__file__), "libcasadi-tp-openblas.so*")):
        try:
            lib = ctypes.CDLL(path)
            before = int(lib.openblas_get_num_threads())
            lib.openblas_set_num_threads(1)
            return before
        except (OSError, AttributeError):
            continue
    return None


def normalization(prob) -> np.ndarray:
    """(k, 9): the square roots of the diagonals of the objective targets' predicted covariances (the
    normalization ``U = D Ũ D`` of the covariance states)."""
    return np.sqrt(np.einsum("kii->ki", np.asarray(prob.Uo, float)))


def objective_value(prob, h: np.ndarray) -> float:
    """``Σ_j c_j s · (max or mean over the objective targets of h_ij)`` (h (k, N), unscaled)."""
    sh = prob.scale * np.asarray(h, float)
    per = sh.max(0) if prob.objective == "supremum" else sh.mean(0)
    return float(np.asarray(prob.weights, float) @ per)


_CACHE: dict = {}
_LOCK = threading.Lock()


def rockit_horizon(prob, ipopt_options: dict | None = None) -> RockitHorizon:
    """The cached :class:`RockitHorizon` for ``prob``'s shape (built on first use: ``build_seconds``)."""
    key = (prob.camera, prob.model, prob.criterion, prob.objective, int(prob.Zo.shape[0]), int(prob.X.shape[1]),
           prob.steps, tuple(sorted((ipopt_options or {}).items())))
    with _LOCK:
        peer = _CACHE.get(key)
        if peer is None:
            peer = _CACHE[key] = RockitHorizon(prob.camera, prob.model, prob.criterion, prob.objective, key[4], key[5],
                                               key[6]).build(ipopt_options)
        return peer


def solve(prob, r: np.ndarray, R: np.ndarray, ipopt_options: dict | None = None) -> dict:
    """``prob`` solved by the rockit peer from the poses r, R (:meth:`RockitHorizon.solve`)."""
    return rockit_horizon(prob, ipopt_options).solve(prob, r, R)


__all__ = ["RockitHorizon", "rockit_horizon", "solve", "objective_value", "available", "single_threaded_blas", "IPOPT_OPTIONS", "SOLVED"]
