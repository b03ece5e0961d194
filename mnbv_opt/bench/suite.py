"""The benchmark suite: the package's hot paths against their peers, in one process, on the same
instances and to the same tolerances (``mnbv bench``, ``benchmarks/run_benchmarks.py``).

Every function returns a plain dict (times in seconds, JSON-ready); :func:`mnbv_opt.bench.report.run`
collects them, with the frame benchmarks of :mod:`mnbv_opt.bench.frame`, under the keys ``relative_nbv``, ``flow_realization``, ``nlp_realization``, ``frame``, ``monte_carlo``,
``frame_scaling``, ``peers``, ``pose_planners`` (:mod:`mnbv_opt.bench.pose`), ``full_study`` and ``targets`` (the speed targets, pass/fail), plus
``machine`` (load average, versions, compiler flags). :func:`mnbv_opt.bench.report.format_report` renders the table.

Timings are medians with the 10th and 90th percentiles over repeated calls (``{"median", "p10",
"p90", "mean", "n"}``), each after a few warm-up calls, with the garbage collector paused; compiled
code is built (or loaded from the disk cache) before anything is timed. The instances:

- the relative next best view and the realizations: ``problems/olympic_instance.toml`` (the paper's
  camera, five Olympic-ring targets, the supremum objective, a travel budget of 1/30 m), the view
  computed from the current pose; the realizations run to the default stop rules;
- the frame, Monte Carlo and the whole-study estimate: the scenario ``problems/olympic_rings.toml``;
- the scaling: that scenario with n targets on rings of the same size at random centres in the
  Olympic formation's box (:func:`synthetic_scenario`).

The peers (:mod:`mnbv_opt.bench.peers`, scipy, pymanopt) solve the same instance to the same
tolerance: the NumPy next best view takes the same RK4 steps to the same step-doubling tolerance;
the NumPy barrier flow takes the same controlled steps with the same stop rules (checked: the same
number of steps); SLSQP solves the realization NLP to ``ftol`` 1e-12 (ψ below 1e-15 m² like Ipopt);
pymanopt's steepest descent on ψ̂ runs until it reaches the barrier flow's final ψ̂. The frame's Numba
peer (:mod:`mnbv_opt.bench.peers.numba_frame`, needs numba) runs the same frame from the same saved
states as the composed frame, with the same stages, step rules and stops (checked: the same flow steps).
"""

from __future__ import annotations

import gc
import sys
import time
from dataclasses import replace

import numpy as np

from mnbv_opt.model.relative import next_best_view, planner, relative_prior
from mnbv_opt.planners.mnbv import MNBVOptions
from mnbv_opt.sim.montecarlo import run_study

#: the speed targets: key -> (description, limit, unit of the limit, "max" | "min")
TARGETS = {
    "frame_5": ("full hybrid frame, 5 targets (simulate_run)", 200e-6, "s", "max"),
    "frame_vs_numpy": ("frame speed-up over the plain NumPy peer", 10.0, "x", "min"),
    "flow_realization": ("flow realization of one instance", 200e-6, "s", "max"),
    "relative_nbv": ("relative next best view (public call)", 50e-6, "s", "max"),
    "nlp_warm": ("NLP realization, warm-started (public call)", 2e-3, "s", "max"),
    "full_study": ("whole study, 2 objectives x 100 runs, 2 workers", 30.0, "s", "max"),
    "frame_500": ("frame with 500 targets (simulate_run)", 5e-3, "s", "max"),
    "linear_scaling": ("frame cost linear in n (line fit to the normalized frame: largest residual)", 0.25, "", "max"),
    "direct_warm": ("direct planner, warm, 5 targets, per frame", 1e-3, "s", "max"),
    "horizon_10_warm": ("horizon planner N = 10, warm, 5 targets, per frame", 10e-3, "s", "max"),
    "direct_build": ("direct planner: build + compile, fresh process, empty cache", 30.0, "s", "max"),
    "horizon_10_build": ("horizon N = 10: build + compile, fresh process, empty cache", 30.0, "s", "max"),
}
#: the targets a --quick run does not measure (no horizon N = 10, no build in a fresh process)
QUICK_SKIPS = ("horizon_10_warm", "direct_build", "horizon_10_build")

SCALING_N = (5, 20, 100, 500)

#: the paper's planner as the hybrid loop runs it (its relative-step tolerance and frame flow)
LOOP = MNBVOptions()


# ------------------------------------------------------------------------------------ timing
def stats(samples) -> dict:
    """``{"median", "p10", "p90", "mean", "n"}`` of a list of durations (s)."""
    a = np.asarray(samples, float)
    p10, med, p90 = np.percentile(a, [10, 50, 90])
    return {"median": float(med), "p10": float(p10), "p90": float(p90), "mean": float(a.mean()), "n": int(a.size)}


def timed(fn, reps: int, warmup: int = 3) -> tuple[dict, object]:
    """Call ``fn()`` ``warmup`` times, then ``reps`` times with the garbage collector paused;
    returns ``(stats of the reps, the last result)``."""
    out = None
    for _ in range(warmup):
        out = fn()
    ts = []
    clock = time.perf_counter
    enabled = gc.isenabled()
    gc.disable()
    try:
        for _ in range(reps):
            t0 = clock()
            out = fn()
            ts.append(clock() - t0)
    finally:
        if enabled:
            gc.enable()
    return stats(ts), out


def _ratio(a: dict | float, b: dict | float) -> float:
    """``a / b`` of two medians (dicts from :func:`stats`) or numbers."""
    a = a["median"] if isinstance(a, dict) else a
    b = b["median"] if isinstance(b, dict) else b
    return float(a / b) if b > 0 else float("inf")


def _say(progress, msg: str) -> None:
    if progress:
        print(f"[bench] {msg}", file=sys.stderr, flush=True)


# --------------------------------------------------------------------------------- instances
def olympic_instance():
    """``(problem, prior, p_start, spec)`` of ``problems/olympic_instance.toml``: the objective's prior,
    its current relative position and the realization spec of its next best view."""
    from mnbv_opt.io.problem import PROBLEMS_DIR, Problem

    pb = Problem.from_toml(PROBLEMS_DIR / "olympic_instance.toml")
    prior = pb.prior()
    p0 = pb.rotation.T @ (prior.position - pb.position)
    nbv = next_best_view(pb.camera, prior.covariance, p0, pb.rotation, pb.max_travel, pb.criterion)
    spec = pb.realization_spec(nbv.position, prior.position)
    return pb, prior, p0, spec


def olympic_scenario():
    from mnbv_opt.sim.scenarios import bundled_scenario

    return bundled_scenario("olympic_rings")


def synthetic_scenario(n: int, seed: int = 0):
    """The Olympic scenario with ``n`` targets: rings of its radius and speed (0.25 m, 0.5 m/s) in its
    plane y = 0, centres uniform in the box of its five ring centres, random phases, alternating
    directions. Every start on its sphere sees them all (they stay within the formation's box)."""
    from mnbv_opt.sim.scenarios import TargetPath

    base = olympic_scenario()
    rng = np.random.default_rng(seed)
    u, v = np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0])
    targets = tuple(
        TargetPath("circle", np.array([rng.uniform(-0.55, 0.55), 0.0, rng.uniform(-0.15, 0.10)]), radius=0.25,
                   speed=0.5, direction=1 if i % 2 == 0 else -1, phase=rng.uniform(0, 2 * np.pi), u=u, v=v)
        for i in range(int(n))
    )
    return replace(base, targets=targets, name=f"synthetic-{n}", source=f"synthetic({n})")


# --------------------------------------------------------------------------- 1. relative NBV
def bench_relative_nbv(quick: bool = False) -> dict:
    """The relative next best view on the Olympic instance at the default tolerance (0.1 µm): the
    public :func:`~mnbv_opt.model.relative.next_best_view` (input checks, world prior and rotation), the
    :class:`~mnbv_opt.model.relative.NBVPlanner` hot path (camera-frame prior, no checks), and the public
    call at the hybrid loop's tolerance (:attr:`MNBVOptions.nbv_tol <mnbv_opt.planners.mnbv.MNBVOptions>`, 1 µm)."""
    pb, prior, p0, _ = olympic_instance()
    cam, C, R, L = pb.camera, prior.covariance, pb.rotation, pb.max_travel
    A = relative_prior(C, R)
    P = planner(cam, pb.criterion)
    reps = 300 if quick else 3000
    pub, res = timed(lambda: next_best_view(cam, C, p0, R, L, pb.criterion), reps)
    hot, _ = timed(lambda: P.solve(p0, A, L), reps)
    sim_tol, res6 = timed(lambda: next_best_view(cam, C, p0, R, L, pb.criterion, tol=LOOP.nbv_tol), reps)
    return {
        "instance": "problems/olympic_instance.toml",
        "tol_m": 1e-7,
        "public": pub,
        "planner": hot,
        "public_simulation_tol": sim_tol,
        "simulation_tol_m": LOOP.nbv_tol,
        "rk4_steps": res.iterations,
        "rk4_steps_simulation_tol": res6.iterations,
        "error_estimate_m": res.error_estimate,
        "value_before": res.value_before,
        "value_after": res.value_after,
    }


# ------------------------------------------------------------------- 2. flow realization
def bench_flow(quick: bool = False) -> dict:
    """The barrier flow on the Olympic instance from the current pose to its default stop rules."""
    from mnbv_opt.realize.flow import realize_flow

    _, _, _, spec = olympic_instance()
    t, res = timed(lambda: realize_flow(spec), 200 if quick else 2000)
    steps = res.iterations
    return {
        "instance": "problems/olympic_instance.toml",
        "time": t,
        "status": res.status,
        "stop": res.extra.get("stop"),
        "steps": steps,
        "accepted": res.extra.get("accepted"),
        "per_step_s": t["median"] / max(steps, 1),
        "psi": res.psi,
        "psi_hat": res.psi_hat,
        "min_fov_margin": res.min_fov_margin,
    }


# ----------------------------------------------------------------------- 3. NLP realization
def bench_nlp(quick: bool = False) -> dict:
    """Ipopt on the realization NLP of the Olympic instance: cold (from the current pose) and warm.

    ``warm``: warm-started from the solution of the neighbouring instance whose view is the next best
    view for half the travel budget (one step earlier on the same path, as from the previous frame);
    ``warm_same``: from its own solution (the best case). ``solver`` is the Ipopt call alone
    (``Realization.seconds``), the rest of the public call is set-up and the independent checks."""
    from mnbv_opt.realize.nlp import realize_nlp

    pb, prior, p0, spec = olympic_instance()
    half = next_best_view(pb.camera, prior.covariance, p0, pb.rotation, pb.max_travel / 2, pb.criterion)
    prev = pb.realization_spec(half.position, prior.position)
    warm_prev = realize_nlp(prev).extra["warm"]
    cold_res = realize_nlp(spec)
    warm_same = cold_res.extra["warm"]
    out = {"instance": "problems/olympic_instance.toml", "tol": 1e-10}
    for name, warm, reps in (("cold", None, 20 if quick else 150), ("warm", warm_prev, 40 if quick else 400),
                             ("warm_same", warm_same, 40 if quick else 400)):
        solver_s = []

        def call(warm=warm, solver_s=solver_s):
            r = realize_nlp(spec, warm=warm)
            solver_s.append(r.seconds)
            return r

        t, r = timed(call, reps)
        out[name] = {"time": t, "solver": stats(solver_s[-reps:]), "iterations": r.iterations, "psi": r.psi,
                     "status": r.status, "success": r.success}
    return out


# ------------------------------------------------------------------------------ 5. Monte Carlo
def bench_monte_carlo(quick: bool = False, full_study: bool = False) -> dict:
    """Frames per second of :func:`~mnbv_opt.sim.montecarlo.run_study` on the Olympic scenario with 1 and
    2 worker processes (the pool's start-up and warm-up are outside the timed batches), and the whole
    study's wall time (2 objectives x ``scn.runs`` runs, 2 workers): extrapolated from the 2-worker
    throughput, or measured with ``full_study``."""
    scn = olympic_scenario()
    objectives = ("supremum",) if quick else ("supremum", "centroid")
    runs, frames = (2, 20) if quick else (10, scn.frames)
    out = {"scenario": "problems/olympic_rings.toml", "runs_per_objective": runs, "frames": frames,
           "objectives": list(objectives)}
    for w in (1, 2):
        st = run_study(scn, objectives, runs=runs, workers=w, frames=frames, progress=False)
        wall = float(sum(st.wall_seconds.values()))
        total = runs * frames * len(objectives)
        out[f"workers_{w}"] = {"wall_s": wall, "frames": total, "frames_per_s": total / wall}
    fps2 = out["workers_2"]["frames_per_s"]
    study_frames = len(scn.objectives) * scn.runs * scn.frames
    full = {"objectives": len(scn.objectives), "runs": scn.runs, "frames_per_run": scn.frames, "workers": 2,
            "frames": study_frames, "wall_s": study_frames / fps2, "how": "extrapolated from the 2-worker throughput"}
    if full_study:
        st = run_study(scn, runs=scn.runs, workers=2, progress=False)
        full.update(wall_s=float(sum(st.wall_seconds.values())), how="measured")
    out["full_study"] = full
    return out


# ------------------------------------------------------------------------------------- peers
def bench_peers(quick: bool = False, ours: dict | None = None) -> dict:
    """The peers on the Olympic instance, each to the same tolerance as the package's method:
    ``numpy_nbv`` (vs the planner and the public call), ``numpy_flow`` (whole realization and per
    step; in quick mode both flows are capped at the same number of steps), ``slsqp`` (vs the NLP
    cold and warm), ``pymanopt`` (steepest descent until ψ̂ <= the barrier flow's final ψ̂)."""
    from mnbv_opt.bench.peers import numpy_next_best_view, numpy_realize_flow, pymanopt_realize, slsqp_check
    from mnbv_opt.realize.flow import realize_flow

    ours = ours or {}
    pb, prior, p0, spec = olympic_instance()
    cam, L = pb.camera, pb.max_travel
    A = relative_prior(prior.covariance, pb.rotation)
    out = {}

    # the NumPy next best view: same RK4 steps, same step-doubling tolerance
    t_np, res_np = timed(lambda: numpy_next_best_view(cam, A, p0, L), 3 if quick else 20, warmup=1)
    t_pl, res_pl = timed(lambda: planner(cam).solve(p0, A, L), 300 if quick else 3000)
    pub = ours.get("relative_nbv", {}).get("public") or timed(
        lambda: next_best_view(cam, prior.covariance, p0, pb.rotation, L), 300)[0]
    out["numpy_nbv"] = {
        "peer": "mnbv_opt.bench.peers.numpy_next_best_view (Proposition 3.1 in numpy, the same RK4 step doubling)",
        "time": t_np, "ours_planner": t_pl, "ours_public": pub,
        "ratio_vs_planner": _ratio(t_np, t_pl), "ratio_vs_public": _ratio(t_np, pub),
        "rk4_steps": [res_np.iterations, res_pl.iterations],
        "max_position_difference_m": float(np.max(np.abs(res_np.position - res_pl.position))),
    }

    # the NumPy barrier flow: same controlled steps, same stop rules
    cap = 60 if quick else 20000
    t_f, res_f = timed(lambda: realize_flow(spec, max_iter=cap), 100 if quick else 2000)
    t_nf, res_nf = timed(lambda: numpy_realize_flow(spec, max_iter=cap), 1 if quick else 3, warmup=0 if quick else 1)
    out["numpy_flow"] = {
        "peer": "mnbv_opt.bench.peers.numpy_realize_flow (analytic gradients (21)-(25), scipy.linalg.expm, same step control)",
        "max_iter": cap, "time": t_nf, "ours": t_f, "ratio": _ratio(t_nf, t_f),
        "steps": [res_nf.iterations, res_f.iterations],
        "per_step_s": [t_nf["median"] / max(res_nf.iterations, 1), t_f["median"] / max(res_f.iterations, 1)],
        "status": [res_nf.status, res_f.status],
        "max_position_difference_m": float(np.max(np.abs(res_nf.position - res_f.position))),
        "note": "capped at the same number of steps in --quick" if quick else "both to the default stop rules",
    }

    # scipy SLSQP on the realization NLP vs Ipopt
    t_s, res_s = timed(lambda: slsqp_check(spec, starts=1), 5 if quick else 30, warmup=1)
    nlp = ours.get("nlp_realization") or bench_nlp(quick=True)
    out["slsqp"] = {
        "peer": "scipy.optimize.minimize(method='SLSQP') on the realization NLP (slsqp_check, starts=1, ftol 1e-12)",
        "time": t_s, "ours_cold": nlp["cold"]["time"], "ours_warm": nlp["warm"]["time"],
        "ratio_vs_cold": _ratio(t_s, nlp["cold"]["time"]), "ratio_vs_warm": _ratio(t_s, nlp["warm"]["time"]),
        "iterations": res_s.iterations, "psi": [res_s.psi, nlp["cold"]["psi"]], "success": res_s.success,
    }

    # pymanopt steepest descent on psi_hat until it reaches the barrier flow's final psi_hat
    flow = realize_flow(spec)
    probe = pymanopt_realize(spec, max_iterations=1)
    if probe is None:
        out["pymanopt"] = {"skipped": "pymanopt is not importable (pip install pymanopt)"}
    else:
        t_full = ours.get("flow_realization", {}).get("time") or timed(lambda: realize_flow(spec), 200)[0]
        t_p, res_p = timed(lambda: pymanopt_realize(spec, max_iterations=5000, cost_target=flow.psi_hat),
                           1 if quick else 3, warmup=0 if quick else 1)
        out["pymanopt"] = {
            "peer": "pymanopt SteepestDescent on psi_hat over Product([Euclidean(3), SpecialOrthogonalGroup(3)])",
            "time": t_p, "ours": t_full, "ratio": _ratio(t_p, t_full),
            "target_psi_hat": flow.psi_hat, "psi_hat": res_p.psi_hat, "status": res_p.status,
            "cost_evaluations": res_p.extra.get("cost_evaluations"), "psi": [res_p.psi, flow.psi],
        }
    return out
