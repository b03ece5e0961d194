"""The benchmark suite: the package's hot paths against their peers, in one process, on the same
instances and to the same tolerances (``mnbv bench``, ``benchmarks/run_benchmarks.py``).

Every function returns a plain dict (times in seconds, JSON-ready); :func:`run` collects them under
the keys ``relative_nbv``, ``barrier_realization``, ``nlp_realization``, ``frame``, ``monte_carlo``,
``frame_scaling``, ``peers``, ``full_study`` and ``targets`` (the issue's targets, pass/fail), plus
``machine`` (load average, versions, compiler flags). :func:`format_report` renders the table.

Timings are medians with the 10th and 90th percentiles over repeated calls (``{"median", "p10",
"p90", "mean", "n"}``), each after a few warm-up calls, with the garbage collector paused; compiled
code is built (or loaded from the disk cache) before anything is timed. The instances:

- the relative next best view and the realizations: ``problems/olympic_instance.toml`` (the paper's
  camera, five Olympic-ring targets, the supremum objective, a travel budget of 1/30 m), the view
  computed from the current pose; the realizations run to the default stop rules;
- the frame, Monte Carlo and the whole-study estimate: the scenario ``problems/olympic_rings.toml``;
- the scaling: that scenario with n targets on rings of the same size at random centres in the
  Olympic formation's box (:func:`synthetic_scenario`).

The peers (:mod:`mnbv_opt.peers`, scipy, pymanopt) solve the same instance to the same
tolerance: the NumPy next best view takes the same RK4 steps to the same step-doubling tolerance;
the NumPy barrier flow takes the same controlled steps with the same stop rules (checked: the same
number of steps); SLSQP solves the realization NLP to ``ftol`` 1e-12 (ψ below 1e-15 m² like Ipopt);
pymanopt's steepest descent on ψ̂ runs until it reaches the barrier flow's final ψ̂.
"""

from __future__ import annotations

import gc
import math
import os
import platform
import sys
import time
from dataclasses import replace

import numpy as np

from mnbv_opt import simulation as sim
from mnbv_opt.filter import filter_bank, initialize, predict, update
from mnbv_opt.objectives import objective_prior
from mnbv_opt.realization import RealizationSpec
from mnbv_opt.relative import next_best_view, planner, relative_prior

#: the issue's targets: key -> (description, limit, unit of the limit, "max" | "min")
TARGETS = {
    "frame_5": ("full hybrid frame, 5 targets (simulate_run)", 200e-6, "s", "max"),
    "frame_vs_numpy": ("frame speed-up over the plain NumPy peer", 10.0, "x", "min"),
    "barrier_realization": ("barrier realization of one instance", 200e-6, "s", "max"),
    "relative_nbv": ("relative next best view (public call)", 50e-6, "s", "max"),
    "nlp_warm": ("NLP realization, warm-started (public call)", 2e-3, "s", "max"),
    "full_study": ("whole study, 2 objectives x 100 runs, 2 workers", 30.0, "s", "max"),
    "frame_500": ("frame with 500 targets (simulate_run)", 5e-3, "s", "max"),
    "linear_scaling": ("frame cost linear in n (line fit to the normalized frame: largest residual)", 0.25, "", "max"),
}

SCALING_N = (5, 20, 100, 500)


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
    from mnbv_opt.problem import PROBLEMS_DIR, Problem

    pb = Problem.from_toml(PROBLEMS_DIR / "olympic_instance.toml")
    prior = pb.prior()
    p0 = pb.rotation.T @ (prior.position - pb.position)
    nbv = next_best_view(pb.camera, prior.covariance, p0, pb.rotation, pb.max_travel, pb.criterion)
    spec = pb.realization_spec(nbv.position, prior.position)
    return pb, prior, p0, spec


def olympic_scenario():
    from mnbv_opt.scenarios import bundled_scenario

    return bundled_scenario("olympic_rings")


def synthetic_scenario(n: int, seed: int = 0):
    """The Olympic scenario with ``n`` targets: rings of its radius and speed (0.25 m, 0.5 m/s) in its
    plane y = 0, centres uniform in the box of its five ring centres, random phases, alternating
    directions. Every start on its sphere sees them all (they stay within the formation's box)."""
    from mnbv_opt.scenarios import TargetPath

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
    public :func:`~mnbv_opt.relative.next_best_view` (input checks, world prior and rotation), the
    :class:`~mnbv_opt.relative.NBVPlanner` hot path (camera-frame prior, no checks), and the public
    call at the simulation's tolerance (:data:`mnbv_opt.simulation.NBV_TOL`, 1 µm)."""
    pb, prior, p0, _ = olympic_instance()
    cam, C, R, L = pb.camera, prior.covariance, pb.rotation, pb.max_travel
    A = relative_prior(C, R)
    P = planner(cam, pb.criterion)
    reps = 300 if quick else 3000
    pub, res = timed(lambda: next_best_view(cam, C, p0, R, L, pb.criterion), reps)
    hot, _ = timed(lambda: P.solve(p0, A, L), reps)
    sim_tol, res6 = timed(lambda: next_best_view(cam, C, p0, R, L, pb.criterion, tol=sim.NBV_TOL), reps)
    return {
        "instance": "problems/olympic_instance.toml",
        "tol_m": 1e-7,
        "public": pub,
        "planner": hot,
        "public_simulation_tol": sim_tol,
        "simulation_tol_m": sim.NBV_TOL,
        "rk4_steps": res.iterations,
        "rk4_steps_simulation_tol": res6.iterations,
        "error_estimate_m": res.error_estimate,
        "value_before": res.value_before,
        "value_after": res.value_after,
    }


# ------------------------------------------------------------------- 2. barrier realization
def bench_barrier(quick: bool = False) -> dict:
    """The barrier flow on the Olympic instance from the current pose to its default stop rules."""
    from mnbv_opt.realize_flow import realize_flow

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
    from mnbv_opt.realize_nlp import realize_nlp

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


# ------------------------------------------------------------------------------ 4. the frame
def _realization_spec(scn, r, R, Xp, Cp, x_o, view) -> RealizationSpec:
    """The frame's realization instance from public pieces: the predicted targets still in view, a
    safety margin of :func:`~mnbv_opt.simulation.safety_margin` (at most half the smallest slack)."""
    slack = scn.camera.fov_slacks((Xp - r) @ R).min(axis=1)
    keep = slack > 0
    m = min(sim.safety_margin(scn, Cp[keep]), 0.5 * float(slack[keep].min()))
    return RealizationSpec(scn.camera, r, R, Xp[keep], x_o, view, rho=scn.rho, gain=scn.gain, margin=m)


def _frame_states(scn, objective: str, frames: int, run: int = 0, peers_at=()):
    """Run the hybrid loop from public pieces (the flow branch of :func:`~mnbv_opt.simulation.simulate_run`)
    and time every stage of every frame. Returns ``(per-stage lists of seconds, saved states)``: the
    states (camera pose, predicted filters, flow Δt) at the frames in ``peers_at``, for the peer."""
    from mnbv_opt.realize_flow import DT0 as rf_DT0
    from mnbv_opt.realize_flow import realize_flow

    X = scn.truth(frames)
    n = X.shape[1]
    cam, model, L = scn.camera, scn.motion_model, scn.max_travel
    bank = filter_bank(model, n)
    rng = np.random.default_rng(np.random.SeedSequence(scn.seed, spawn_key=(int(run),)))
    r, R, _ = sim.sample_start(scn, rng, X[0])
    y, S, vis, _ = sim.observe(cam, r, R, X[0])
    pred = predict(initialize(y, S, scn.velocity_std, scn.acceleration_std), model)
    dt_flow = None
    names = ("observe", "filter", "objective", "nbv", "realize_setup", "flow")
    T = {k: [] for k in names}
    T["total"] = []
    steps = []
    saved = {}
    clock = time.perf_counter
    enabled = gc.isenabled()
    gc.disable()
    try:
        for k in range(1, frames - 1):
            if k in peers_at:
                saved[k] = (r.copy(), R.copy(), pred.copy(), dt_flow)
            t0 = clock()
            y, S, vis, _ = sim.observe(cam, r, R, X[k])
            t1 = clock()
            upd, pred = bank.step(pred, y, S, vis)
            t2 = clock()
            Xp, Cp = pred.x[:, :3], pred.P[:, :3, :3]
            prior = objective_prior(objective, Xp, Cp)
            p_start = R.T @ (prior.position - r)
            t3 = clock()
            view = next_best_view(cam, prior.covariance, p_start, R, L, scn.criterion, tol=sim.NBV_TOL).position
            t4 = clock()
            spec = _realization_spec(scn, r, R, Xp, Cp, prior.position, view)
            t5 = clock()
            res = realize_flow(spec, max_travel=L, dt0=None if dt_flow is None else max(dt_flow, rf_DT0), **sim.FLOW_KW)
            t6 = clock()
            if res.success:
                r, R, dt_flow = res.position, res.rotation, res.extra["dt"]
            for key, a, b in zip(names, (t0, t1, t2, t3, t4, t5), (t1, t2, t3, t4, t5, t6), strict=True):
                T[key].append(b - a)
            T["total"].append(t6 - t0)
            steps.append(res.iterations)
    finally:
        if enabled:
            gc.enable()
    T["flow_steps"] = steps
    return T, saved


def _summary(T: dict) -> dict:
    """Stats of every stage of :func:`_frame_states`, the flow's steps per frame and its cost per step."""
    out = {k: stats(v) for k, v in T.items() if k != "flow_steps"}
    s = np.asarray(T["flow_steps"], float)
    out["flow_steps"] = {"median": float(np.median(s)), "mean": float(s.mean()), "p10": float(np.percentile(s, 10)),
                         "p90": float(np.percentile(s, 90))}
    out["flow_per_step"] = stats(np.asarray(T["flow"]) / np.maximum(s, 1))
    return out


def _peer_frame(scn, objective: str, k: int, state, X) -> dict:
    """Frame k from a saved state with the NumPy peers: the numpy filter (:func:`~mnbv_opt.filter.update`,
    :func:`~mnbv_opt.filter.predict`), :func:`~mnbv_opt.peers.numpy_next_best_view` and
    :func:`~mnbv_opt.peers.numpy_realize_flow` (the same steps as the compiled flow). Per-stage seconds."""
    from mnbv_opt.peers import numpy_next_best_view, numpy_realize_flow
    from mnbv_opt.realize_flow import DT0 as rf_DT0

    r, R, pred, dt_flow = state
    cam, model, L = scn.camera, scn.motion_model, scn.max_travel
    clock = time.perf_counter
    t0 = clock()
    y, S, vis, _ = sim.observe(cam, r, R, X[k])
    t1 = clock()
    pred = predict(update(pred, y, S, vis), model)
    t2 = clock()
    Xp, Cp = pred.x[:, :3], pred.P[:, :3, :3]
    prior = objective_prior(objective, Xp, Cp)
    p_start = R.T @ (prior.position - r)
    t3 = clock()
    view = numpy_next_best_view(cam, R.T @ prior.covariance @ R, p_start, L, tol=sim.NBV_TOL).position
    t4 = clock()
    spec = _realization_spec(scn, r, R, Xp, Cp, prior.position, view)
    t5 = clock()
    res = numpy_realize_flow(spec, max_travel=L, dt0=None if dt_flow is None else max(dt_flow, rf_DT0), **sim.FLOW_KW)
    t6 = clock()
    return {"observe": t1 - t0, "filter": t2 - t1, "objective": t3 - t2, "nbv": t4 - t3, "realize_setup": t5 - t4,
            "flow": t6 - t5, "total": t6 - t0, "flow_steps": res.iterations}


def _simulate_frames(scn, objectives, runs: int, frames: int) -> dict:
    """Per-frame cost of :func:`~mnbv_opt.simulation.simulate_run` (run seconds / frames) over runs,
    and its per-stage profile (``RunResult.stage_seconds``, :data:`~mnbv_opt.simulation.STAGES`)."""
    per_frame, stages = [], []
    names = tuple(getattr(sim, "STAGES", ()))
    for o in objectives:
        for i in range(runs):
            out = sim.simulate_run(scn, o, i, frames=frames)
            per_frame.append(out.seconds / frames)
            st = getattr(out, "stage_seconds", None)
            if st is not None and len(st) == len(names):
                stages.append(np.asarray(st, float) / frames)
    res = {"per_frame": stats(per_frame), "frames_per_run": frames, "runs": runs * len(objectives),
           "spread_over": "runs (each value: one run's seconds / frames)"}
    if stages:
        med = np.median(np.array(stages), axis=0)
        res["stages"] = {k: float(v) for k, v in zip(names, med, strict=True)}
        res["stages_note"] = "median over runs of seconds per frame in each stage of simulate_run"
    return res


def bench_frame(quick: bool = False) -> dict:
    """One frame of the hybrid loop on the Olympic scenario (5 targets), two ways:

    ``simulate_run``: the simulation loop itself (what a study pays; includes recording the results);
    ``composed``: the same frame from the public pieces, each stage timed per frame — observe
    (:func:`mnbv_opt.simulation.observe`), filter update and prediction of all targets (the compiled
    :class:`~mnbv_opt.filter.FilterBank`), objective, next best view (public call, the simulation's
    tolerance), realization set-up (margin, spec) and the barrier flow up to the frame's travel limit.
    ``numpy_peer``: the composed frame with the NumPy peers, at a few frames of the same run from the
    same saved states (same problems), with ``speedup`` = the peer's median over ours on those frames."""
    scn = olympic_scenario()
    frames = 40 if quick else scn.frames
    out = {"scenario": "problems/olympic_rings.toml", "targets": scn.n}
    sim.simulate_run(scn, "supremum", 0, frames=frames)  # builds everything once
    out["simulate_run"] = _simulate_frames(scn, ("supremum", "centroid"), 1 if quick else 3, frames)
    peer_frames = (10, 25) if quick else tuple(np.linspace(10, frames - 10, 8).astype(int).tolist())
    _frame_states(scn, "supremum", min(frames, 12))  # warm-up (the filter bank)
    T, saved = _frame_states(scn, "supremum", frames, peers_at=peer_frames)
    out["composed"] = {"frames": len(T["total"]), **_summary(T)}
    X = scn.truth(frames)
    peer = [_peer_frame(scn, "supremum", k, saved[k], X) for k in peer_frames]
    ours = [T["total"][k - 1] for k in peer_frames]
    theirs = [p["total"] for p in peer]
    out["numpy_peer"] = {
        "frames": list(peer_frames),
        **{k: stats([p[k] for p in peer]) for k in ("observe", "filter", "objective", "nbv", "realize_setup", "flow", "total")},
        "ours_on_these_frames": stats(ours),
        "speedup": float(np.median(np.array(theirs) / np.array(ours))),
        "flow_steps": [p["flow_steps"] for p in peer],
    }
    return out


# ------------------------------------------------------------------------------ 5. Monte Carlo
def bench_monte_carlo(quick: bool = False, full_study: bool = False) -> dict:
    """Frames per second of :func:`~mnbv_opt.simulation.run_study` on the Olympic scenario with 1 and
    2 worker processes (the pool's start-up and warm-up are outside the timed batches), and the whole
    study's wall time (2 objectives x ``scn.runs`` runs, 2 workers): extrapolated from the 2-worker
    throughput, or measured with ``full_study``."""
    scn = olympic_scenario()
    objectives = ("supremum",) if quick else ("supremum", "centroid")
    runs, frames = (2, 20) if quick else (10, scn.frames)
    out = {"scenario": "problems/olympic_rings.toml", "runs_per_objective": runs, "frames": frames,
           "objectives": list(objectives)}
    for w in (1, 2):
        st = sim.run_study(scn, objectives, runs=runs, workers=w, frames=frames, progress=False)
        wall = float(sum(st.wall_seconds.values()))
        total = runs * frames * len(objectives)
        out[f"workers_{w}"] = {"wall_s": wall, "frames": total, "frames_per_s": total / wall}
    fps2 = out["workers_2"]["frames_per_s"]
    study_frames = len(scn.objectives) * scn.runs * scn.frames
    full = {"objectives": len(scn.objectives), "runs": scn.runs, "frames_per_run": scn.frames, "workers": 2,
            "frames": study_frames, "wall_s": study_frames / fps2, "how": "extrapolated from the 2-worker throughput"}
    if full_study:
        st = sim.run_study(scn, runs=scn.runs, workers=2, progress=False)
        full.update(wall_s=float(sum(st.wall_seconds.values())), how="measured")
    out["full_study"] = full
    return out


# ---------------------------------------------------------------------------- 6. the scaling
def _linear_fit(ns, ts) -> dict:
    ns, ts = np.asarray(ns, float), np.asarray(ts, float)
    b, a = np.polyfit(ns, ts, 1, w=1 / ts)  # relative least squares: t ≈ a + b n
    fit = a + b * ns
    return {"intercept_s": float(a), "per_target_s": float(b), "max_rel_residual": float(np.max(np.abs(ts - fit) / ts))}


#: the flow's steps in the normalized frame of :func:`bench_scaling`
REFERENCE_STEPS = 30


def bench_scaling(quick: bool = False, ns=SCALING_N) -> dict:
    """The frame's cost for n targets (:func:`synthetic_scenario`): ``simulate_run`` seconds per frame
    with its stage profile, the composed frame per stage, and the ``normalized`` frame: the composed
    frame's stages with the flow at :data:`REFERENCE_STEPS` steps (median cost per step times that),
    which takes out how many steps each scenario's flow happens to need; a line ``a + b n`` fitted
    to each (the linearity target uses the normalized frame)."""
    frames = 8 if quick else 60
    out = {"n": list(ns), "frames": frames, "simulate_run": {}, "composed": {}, "normalized": {},
           "reference_steps": REFERENCE_STEPS}
    for n in ns:
        scn = synthetic_scenario(n)
        sim.simulate_run(scn, "supremum", 0, frames=4)  # build the graphs of this n
        out["simulate_run"][str(n)] = _simulate_frames(scn, ("supremum",), 1, frames)
        _frame_states(scn, "supremum", 4)
        T, _ = _frame_states(scn, "supremum", frames)
        c = out["composed"][str(n)] = _summary(T)
        fixed = sum(c[k]["median"] for k in ("observe", "filter", "objective", "nbv", "realize_setup"))
        out["normalized"][str(n)] = fixed + REFERENCE_STEPS * c["flow_per_step"]["median"]
    out["fit_simulate_run"] = _linear_fit(ns, [out["simulate_run"][str(n)]["per_frame"]["median"] for n in ns])
    out["fit_composed"] = _linear_fit(ns, [out["composed"][str(n)]["total"]["median"] for n in ns])
    out["fit_normalized"] = _linear_fit(ns, [out["normalized"][str(n)] for n in ns])
    return out


# ------------------------------------------------------------------------------------- peers
def bench_peers(quick: bool = False, ours: dict | None = None) -> dict:
    """The peers on the Olympic instance, each to the same tolerance as the package's method:
    ``numpy_nbv`` (vs the planner and the public call), ``numpy_flow`` (whole realization and per
    step; in quick mode both flows are capped at the same number of steps), ``slsqp`` (vs the NLP
    cold and warm), ``pymanopt`` (steepest descent until ψ̂ <= the barrier flow's final ψ̂)."""
    from mnbv_opt.peers import numpy_next_best_view, numpy_realize_flow, pymanopt_realize
    from mnbv_opt.realize_flow import realize_flow
    from mnbv_opt.realize_nlp import slsqp_check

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
        "peer": "mnbv_opt.peers.numpy_next_best_view (Proposition 3.1 in numpy, the same RK4 step doubling)",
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
        "peer": "mnbv_opt.peers.numpy_realize_flow (analytic gradients (21)-(25), scipy.linalg.expm, same step control)",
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
        t_full = ours.get("barrier_realization", {}).get("time") or timed(lambda: realize_flow(spec), 200)[0]
        t_p, res_p = timed(lambda: pymanopt_realize(spec, max_iterations=5000, cost_target=flow.psi_hat),
                           1 if quick else 3, warmup=0 if quick else 1)
        out["pymanopt"] = {
            "peer": "pymanopt SteepestDescent on psi_hat over Product([Euclidean(3), SpecialOrthogonalGroup(3)])",
            "time": t_p, "ours": t_full, "ratio": _ratio(t_p, t_full),
            "target_psi_hat": flow.psi_hat, "psi_hat": res_p.psi_hat, "status": res_p.status,
            "cost_evaluations": res_p.extra.get("cost_evaluations"), "psi": [res_p.psi, flow.psi],
        }
    return out


# ------------------------------------------------------------------------------------ driver
def machine_info() -> dict:
    import casadi
    import scipy

    from mnbv_opt.compiled import compile_enabled, compile_flags

    try:
        load = list(os.getloadavg())
    except OSError:
        load = None
    return {
        "python": platform.python_version(), "numpy": np.__version__, "scipy": scipy.__version__,
        "casadi": casadi.__version__, "cpus": os.cpu_count(), "machine": platform.machine(),
        "processor": _cpu_name(), "load_average": load, "compiled": compile_enabled(),
        "cflags": " ".join(compile_flags()),
    }


def _cpu_name() -> str:
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def evaluate_targets(res: dict) -> list[dict]:
    """The issue's targets (:data:`TARGETS`) against a result of :func:`run`."""
    vals = {}
    fr = res.get("frame", {})
    if fr:
        vals["frame_5"] = fr["simulate_run"]["per_frame"]["median"]
        vals["frame_vs_numpy"] = fr["numpy_peer"]["speedup"]
    if "barrier_realization" in res:
        vals["barrier_realization"] = res["barrier_realization"]["time"]["median"]
    if "relative_nbv" in res:
        vals["relative_nbv"] = res["relative_nbv"]["public"]["median"]
    if "nlp_realization" in res:
        vals["nlp_warm"] = res["nlp_realization"]["warm"]["time"]["median"]
    if "full_study" in res:
        vals["full_study"] = res["full_study"]["wall_s"]
    sc = res.get("frame_scaling", {})
    if sc and "500" in sc.get("simulate_run", {}):
        vals["frame_500"] = sc["simulate_run"]["500"]["per_frame"]["median"]
    if sc:
        vals["linear_scaling"] = sc["fit_normalized"]["max_rel_residual"]
    out = []
    for key, (desc, limit, unit, kind) in TARGETS.items():
        if key not in vals:
            continue
        v = vals[key]
        ok = v <= limit if kind == "max" else v >= limit
        out.append({"key": key, "target": desc, "limit": limit, "unit": unit, "kind": kind, "value": v, "pass": bool(ok)})
    return out


def run(quick: bool = False, full_study: bool = False, progress: bool = False) -> dict:
    """The whole suite in this process; see the module docstring for the keys."""
    t0 = time.perf_counter()
    res = {"quick": bool(quick), "machine": machine_info()}
    load0 = res["machine"]["load_average"]
    steps = (
        ("relative_nbv", "relative next best view", lambda: bench_relative_nbv(quick)),
        ("barrier_realization", "barrier realization", lambda: bench_barrier(quick)),
        ("nlp_realization", "NLP realization", lambda: bench_nlp(quick)),
        ("frame", "one frame of the hybrid loop", lambda: bench_frame(quick)),
        ("monte_carlo", "Monte Carlo throughput", lambda: bench_monte_carlo(quick, full_study)),
        ("frame_scaling", "frame cost against n", lambda: bench_scaling(quick)),
        ("peers", "peers", lambda: bench_peers(quick, res)),
    )
    for key, label, fn in steps:
        _say(progress, f"{label} ...")
        t = time.perf_counter()
        res[key] = fn()
        _say(progress, f"{label}: {time.perf_counter() - t:.1f} s")
    res["full_study"] = res["monte_carlo"].pop("full_study")
    res["targets"] = evaluate_targets(res)
    try:
        res["machine"]["load_average_end"] = list(os.getloadavg())
    except OSError:
        res["machine"]["load_average_end"] = load0
    res["seconds"] = time.perf_counter() - t0
    return res


# -------------------------------------------------------------------------------- formatting
def fmt_time(s) -> str:
    """Seconds with a unit (ns, µs, ms, s)."""
    if s is None or not math.isfinite(s):
        return "-"
    for unit, f in (("s", 1.0), ("ms", 1e-3), ("us", 1e-6)):
        if abs(s) >= f:
            return f"{s / f:.3g} {unit}" if unit != "s" or s < 100 else f"{s:.0f} s"
    return f"{s * 1e9:.3g} ns"


def _ms(st: dict) -> tuple[str, str]:
    return fmt_time(st["median"]), f"{fmt_time(st['p10'])} - {fmt_time(st['p90'])}"


def _rows_table(rows, header) -> list[str]:
    allrows = [header] + rows
    widths = [max(len(str(r[i])) for r in allrows) for i in range(len(header))]
    lines = []
    for j, r in enumerate(allrows):
        lines.append("  " + "  ".join(str(c).ljust(w) for c, w in zip(r, widths, strict=True)).rstrip())
        if j == 0:
            lines.append("  " + "  ".join("-" * w for w in widths))
    return lines


def format_report(res: dict) -> str:
    """The human-readable table of a :func:`run` result."""
    m = res["machine"]
    load = m.get("load_average")
    lines = [
        f"mnbv bench{' --quick' if res.get('quick') else ''}: {m['processor']}, {m['cpus']} cpus, python {m['python']}, "
        f"casadi {m['casadi']}, compiled={m['compiled']} ({m['cflags']})",
        f"  load average at start {', '.join(f'{x:.2f}' for x in load) if load else '-'}; at end "
        f"{', '.join(f'{x:.2f}' for x in m.get('load_average_end') or []) or '-'}; wall {res.get('seconds', 0):.1f} s",
        "",
        "Timings (median, p10 - p90)",
    ]
    rows = []
    nb = res.get("relative_nbv")
    if nb:
        rows.append(["relative NBV, public call", *_ms(nb["public"]), f"{nb['rk4_steps']} RK4 steps, tol 0.1 um"])
        rows.append(["relative NBV, NBVPlanner hot path", *_ms(nb["planner"]), "camera-frame prior, no checks"])
        rows.append(["relative NBV, simulation tol", *_ms(nb["public_simulation_tol"]),
                     f"{nb['rk4_steps_simulation_tol']} RK4 steps, tol 1 um"])
    br = res.get("barrier_realization")
    if br:
        rows.append(["barrier realization", *_ms(br["time"]),
                     f"{br['steps']} steps ({fmt_time(br['per_step_s'])}/step), {br['status']}, psi {br['psi']:.2e}"])
    nl = res.get("nlp_realization")
    if nl:
        for k, label in (("cold", "NLP realization, cold"), ("warm", "NLP, warm (neighbour)"),
                         ("warm_same", "NLP, warm (own solution)")):
            d = nl[k]
            rows.append([label, *_ms(d["time"]), f"{d['iterations']} Ipopt its, Ipopt call {fmt_time(d['solver']['median'])}"])
    fr = res.get("frame")
    if fr:
        s = fr["simulate_run"]
        rows.append(["frame, 5 targets (simulate_run)", *_ms(s["per_frame"]), f"spread over {s['runs']} runs"])
        c = fr["composed"]
        rows.append(["frame, 5 targets (composed)", *_ms(c["total"]), f"{c['frames']} frames, per frame"])
        p = fr["numpy_peer"]
        rows.append(["frame, NumPy peer", *_ms(p["total"]), f"{len(p['frames'])} frames, {p['speedup']:.0f}x slower"])
    mc = res.get("monte_carlo")
    if mc:
        for w in (1, 2):
            d = mc[f"workers_{w}"]
            rows.append([f"Monte Carlo, {w} worker{'s' if w > 1 else ''}", f"{d['frames_per_s']:.0f} frames/s", "",
                         f"{d['frames']} frames in {d['wall_s']:.2f} s"])
    fs = res.get("full_study")
    if fs:
        rows.append(["whole study (2 x 100 runs), 2 workers", fmt_time(fs["wall_s"]), "", f"{fs['frames']} frames, {fs['how']}"])
    lines += _rows_table(rows, ["item", "median", "p10 - p90", "notes"])

    if fr:
        lines += ["", "Where the time goes in a frame (5 targets)"]
        s = fr["simulate_run"].get("stages")
        if s:
            tot = fr["simulate_run"]["per_frame"]["median"]
            lines.append("  simulate_run stages: " + ", ".join(f"{k} {fmt_time(v)} ({100 * v / tot:.0f}%)" for k, v in s.items()))
        c = fr["composed"]
        tot = c["total"]["median"]
        parts = ("observe", "filter", "objective", "nbv", "realize_setup", "flow")
        lines.append("  composed, medians:   " + ", ".join(f"{k} {fmt_time(c[k]['median'])} ({100 * c[k]['median'] / tot:.0f}%)" for k in parts))
        if "flow_steps" in c:
            fs_ = c["flow_steps"]
            lines.append(f"  flow steps per frame: median {fs_['median']:.0f}, mean {fs_['mean']:.0f}, p10-p90 "
                         f"{fs_['p10']:.0f}-{fs_['p90']:.0f}; {fmt_time(c['flow_per_step']['median'])} per step")
        p = fr["numpy_peer"]
        lines.append("  NumPy peer, medians: " + ", ".join(f"{k} {fmt_time(p[k]['median'])}" for k in parts))

    sc = res.get("frame_scaling")
    if sc:
        lines += ["", f"Frame cost against the number of targets ({sc['frames']} frames each)"]
        rows = []
        for n in sc["n"]:
            s = sc["simulate_run"][str(n)]
            c = sc["composed"][str(n)]
            st = s.get("stages", {})
            steps = c.get("flow_steps", {}).get("median", float("nan"))
            rows.append([str(n), fmt_time(s["per_frame"]["median"]), fmt_time(c["total"]["median"]),
                         fmt_time(sc["normalized"][str(n)]),
                         ", ".join(f"{k} {fmt_time(v)}" for k, v in st.items()),
                         f"observe {fmt_time(c['observe']['median'])}, filter {fmt_time(c['filter']['median'])}, "
                         f"flow {fmt_time(c['flow']['median'])} ({steps:.0f} steps x {fmt_time(c['flow_per_step']['median'])})"])
        lines += _rows_table(rows, ["n", "simulate_run", "composed", f"normalized ({sc['reference_steps']} steps)",
                                    "simulate_run stages", "composed stages"])
        for key in ("simulate_run", "composed", "normalized"):
            f = sc[f"fit_{key}"]
            lines.append(f"  fit {key}: {fmt_time(f['intercept_s'])} + n x {fmt_time(f['per_target_s'])}, "
                         f"largest relative residual {100 * f['max_rel_residual']:.0f}%")

    pe = res.get("peers")
    if pe:
        lines += ["", "Peers (same instance, same tolerance)"]
        rows = []
        d = pe["numpy_nbv"]
        rows.append(["NumPy next best view", fmt_time(d["time"]["median"]), f"planner {fmt_time(d['ours_planner']['median'])}",
                     f"{d['ratio_vs_planner']:.0f}x ({d['ratio_vs_public']:.0f}x vs public)",
                     f"steps {d['rk4_steps'][0]}/{d['rk4_steps'][1]}, |dp| {d['max_position_difference_m']:.1e} m"])
        d = pe["numpy_flow"]
        rows.append(["NumPy barrier flow", fmt_time(d["time"]["median"]), f"flow {fmt_time(d['ours']['median'])}", f"{d['ratio']:.0f}x",
                     f"steps {d['steps'][0]}/{d['steps'][1]}, per step {fmt_time(d['per_step_s'][0])}/{fmt_time(d['per_step_s'][1])}"
                     + (f", capped at {d['max_iter']}" if res.get("quick") else "")])
        d = pe["slsqp"]
        rows.append(["scipy SLSQP (NLP)", fmt_time(d["time"]["median"]),
                     f"Ipopt cold {fmt_time(d['ours_cold']['median'])} / warm {fmt_time(d['ours_warm']['median'])}",
                     f"{d['ratio_vs_cold']:.1f}x / {d['ratio_vs_warm']:.1f}x", f"psi {d['psi'][0]:.1e} / {d['psi'][1]:.1e}"])
        d = pe["pymanopt"]
        if "skipped" in d:
            rows.append(["pymanopt steepest descent", "skipped", "", "", d["skipped"]])
        else:
            rows.append(["pymanopt steepest descent", fmt_time(d["time"]["median"]), f"flow {fmt_time(d['ours']['median'])}",
                         f"{d['ratio']:.0f}x", f"to psi_hat <= {d['target_psi_hat']:.6g} ({d['cost_evaluations']} cost evals)"])
        if fr:
            p = fr["numpy_peer"]
            rows.append(["NumPy frame", fmt_time(p["total"]["median"]), f"frame {fmt_time(p['ours_on_these_frames']['median'])}",
                         f"{p['speedup']:.0f}x", f"same {len(p['frames'])} frames and states"])
        lines += _rows_table(rows, ["peer", "peer time", "ours", "ratio", "agreement"])

    tg = res.get("targets")
    if tg:
        lines += ["", "Targets" + (" (a --quick run: tiny samples, indicative only)" if res.get("quick") else "")]
        rows = []
        for t in tg:
            v = fmt_time(t["value"]) if t["unit"] == "s" else (f"{t['value']:.1f}x" if t["unit"] == "x" else f"{100 * t['value']:.0f}%")
            lim = fmt_time(t["limit"]) if t["unit"] == "s" else (f"{t['limit']:.0f}x" if t["unit"] == "x" else f"{100 * t['limit']:.0f}%")
            rows.append([t["target"], ("<= " if t["kind"] == "max" else ">= ") + lim, v, "PASS" if t["pass"] else "FAIL"])
        lines += _rows_table(rows, ["target", "limit", "measured", ""])
    return "\n".join(lines)


def main(argv=None) -> int:
    """``benchmarks/run_benchmarks.py`` and ``python -m mnbv_opt.bench``: the same as ``mnbv bench``."""
    import argparse

    p = argparse.ArgumentParser(prog="run_benchmarks", description=__doc__.split("\n\n")[0])
    add_arguments(p)
    return command(p.parse_args(argv))


def command(args) -> int:
    """Run the suite for parsed options (``quick``, ``json``, ``full_study``) and print it; 0."""
    import json

    res = run(quick=args.quick, full_study=args.full_study, progress=not args.json)
    print(json.dumps(finite_or_null(res), allow_nan=False) if args.json else format_report(res))
    return 0


def finite_or_null(obj):
    """The result with every non-finite float replaced by None (strict JSON)."""
    if isinstance(obj, dict):
        return {k: finite_or_null(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [finite_or_null(v) for v in obj]
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


def add_arguments(p) -> None:
    """The options of ``mnbv bench`` (shared by the CLI and the script)."""
    p.add_argument("--quick", action="store_true", help="few repetitions and tiny runs (well under a minute)")
    p.add_argument("--json", action="store_true", help="print one JSON object (times in seconds) and nothing else")
    p.add_argument("--full-study", action="store_true",
                   help="measure the whole study (2 objectives x 100 runs, 2 workers) instead of extrapolating it")


if __name__ == "__main__":
    sys.exit(main())
