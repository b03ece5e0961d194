"""Benchmark 4: one frame of the hybrid loop, three ways — ``simulate_run`` itself, the same frame
composed from the public pieces with every stage timed, and the composed frame with the NumPy peers
from the same saved states (the same problems)."""

from __future__ import annotations

import gc
import time

import numpy as np

from mnbv_opt.bench.suite import LOOP, SCALING_N, olympic_scenario, stats, synthetic_scenario, timed
from mnbv_opt.geometry import fov_slack_min
from mnbv_opt.model.filter import filter_bank, initialize, predict, update
from mnbv_opt.model.objectives import objective_prior
from mnbv_opt.model.observe import observe
from mnbv_opt.model.relative import next_best_view
from mnbv_opt.realize.spec import RealizationSpec
from mnbv_opt.sim.loop import STAGES, safety_margin, sample_start, simulate_run


def _realization_spec(scn, r, R, Xp, Cp, x_o, view) -> RealizationSpec:
    """The frame's realization instance from public pieces: the predicted targets still in view, a
    safety margin of :func:`~mnbv_opt.sim.loop.safety_margin` (at most half the smallest slack)."""
    slack = fov_slack_min(scn.camera, (Xp - r) @ R)
    keep = slack > 0
    m = min(safety_margin(scn, Cp[keep]), 0.5 * float(slack[keep].min()))
    o = scn.planner_options
    return RealizationSpec(scn.camera, r, R, Xp[keep], x_o, view, rho=o.rho, gain=o.gain, margin=m)


def _frame_states(scn, objective: str, frames: int, run: int = 0, peers_at=()):
    """Run the hybrid loop from public pieces (the flow branch of :func:`~mnbv_opt.sim.loop.simulate_run`)
    and time every stage of every frame. Returns ``(per-stage lists of seconds, saved states)``: the
    states (camera pose, predicted filters, flow Δt) at the frames in ``peers_at``, for the peer."""
    from mnbv_opt.realize.flow import realize_flow

    X = scn.truth(frames)
    n = X.shape[1]
    cam, model, L = scn.camera, scn.motion_model, scn.max_travel
    bank = filter_bank(model, n)
    rng = np.random.default_rng(np.random.SeedSequence(scn.seed, spawn_key=(int(run),)))
    r, R, _ = sample_start(scn, rng, X[0])
    y, S, vis, _ = observe(cam, r, R, X[0])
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
            y, S, vis, _ = observe(cam, r, R, X[k])
            t1 = clock()
            upd, pred = bank.step(pred, y, S, vis)
            t2 = clock()
            Xp, Cp = pred.x[:, :3], pred.P[:, :3, :3]
            prior = objective_prior(objective, Xp, Cp)
            p_start = R.T @ (prior.position - r)
            t3 = clock()
            view = next_best_view(cam, prior.covariance, p_start, R, L, scn.planner_options.criterion,
                                 tol=LOOP.nbv_tol).position
            t4 = clock()
            spec = _realization_spec(scn, r, R, Xp, Cp, prior.position, view)
            t5 = clock()
            res = realize_flow(spec, LOOP.flow, max_travel=L, dt0=LOOP.flow.dt0 if dt_flow is None else max(dt_flow, LOOP.flow.dt0))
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


def ours_frame(scn, objective: str, state, X_true, flow=None):
    """The composed frame of :func:`_frame_states` (the same public calls, in the same order) once,
    from a saved state ``(r, R, predicted filters, flow Δt or None)`` with the true targets ``X_true``
    (n, 3) of that frame: the reference the peers are checked against. ``flow``: the flow's options
    (default ``LOOP.flow``). Returns ``(next state, the flow's Realization, the NBVResult)``; the next
    state is what :func:`_frame_states` carries to the next frame."""
    from mnbv_opt.realize.flow import realize_flow

    flow = LOOP.flow if flow is None else flow
    r, R, pred, dt_flow = state
    cam, L = scn.camera, scn.max_travel
    y, S, vis, _ = observe(cam, r, R, X_true)
    _, pred = filter_bank(scn.motion_model, pred.x.shape[0]).step(pred, y, S, vis)
    Xp, Cp = pred.x[:, :3], pred.P[:, :3, :3]
    prior = objective_prior(objective, Xp, Cp)
    p_start = R.T @ (prior.position - r)
    nbv = next_best_view(cam, prior.covariance, p_start, R, L, scn.planner_options.criterion, tol=LOOP.nbv_tol)
    spec = _realization_spec(scn, r, R, Xp, Cp, prior.position, nbv.position)
    res = realize_flow(spec, flow, max_travel=L, dt0=flow.dt0 if dt_flow is None else max(dt_flow, flow.dt0))
    if res.success:
        r, R, dt_flow = res.position, res.rotation, res.extra["dt"]
    return (r, R, pred, dt_flow), res, nbv


def _peer_frame(scn, objective: str, k: int, state, X) -> dict:
    """Frame k from a saved state with the NumPy peers: the numpy filter (:func:`~mnbv_opt.model.filter.update`,
    :func:`~mnbv_opt.model.filter.predict`), :func:`~mnbv_opt.bench.peers.numpy_next_best_view` and
    :func:`~mnbv_opt.bench.peers.numpy_realize_flow` (the same steps as the compiled flow). Per-stage seconds."""
    from mnbv_opt.bench.peers import numpy_next_best_view, numpy_realize_flow

    r, R, pred, dt_flow = state
    cam, model, L = scn.camera, scn.motion_model, scn.max_travel
    clock = time.perf_counter
    t0 = clock()
    y, S, vis, _ = observe(cam, r, R, X[k])
    t1 = clock()
    pred = predict(update(pred, y, S, vis), model)
    t2 = clock()
    Xp, Cp = pred.x[:, :3], pred.P[:, :3, :3]
    prior = objective_prior(objective, Xp, Cp)
    p_start = R.T @ (prior.position - r)
    t3 = clock()
    view = numpy_next_best_view(cam, R.T @ prior.covariance @ R, p_start, L, tol=LOOP.nbv_tol).position
    t4 = clock()
    spec = _realization_spec(scn, r, R, Xp, Cp, prior.position, view)
    t5 = clock()
    res = numpy_realize_flow(spec, LOOP.flow, max_travel=L,
                             dt0=LOOP.flow.dt0 if dt_flow is None else max(dt_flow, LOOP.flow.dt0))
    t6 = clock()
    return {"observe": t1 - t0, "filter": t2 - t1, "objective": t3 - t2, "nbv": t4 - t3, "realize_setup": t5 - t4,
            "flow": t6 - t5, "total": t6 - t0, "flow_steps": res.iterations}


def _numba_peer(scn, objective: str, saved: dict, X, T: dict, reps: int) -> dict:
    """The Numba peer (:mod:`mnbv_opt.bench.peers.numba_frame`) against the composed frame, both from the
    same saved states (the frames of ``saved``) and each call timed ``reps`` times after a warm-up:
    ``numba`` the peer's call from Python, ``numba_kernel`` its ``@njit`` call alone, ``ours`` the composed
    frame from the state (:func:`ours_frame`), ``ours_in_loop`` the composed frame's own time at those
    frames (``T``); stats over the frames of each frame's median. ``ratio``: the median over the frames of
    the peer's time over ours (below 1: the peer is faster). The answers are compared on every frame:
    the largest differences of the camera position (m) and rotation entries, and whether the flow took
    the same steps. ``{"skipped": ...}`` without numba."""
    from mnbv_opt.bench.peers.numba_frame import SKIP_REASON, NumbaFrame, numba_available

    if not numba_available():
        return {"skipped": SKIP_REASON}
    peer = NumbaFrame(scn, objective, LOOP.flow, LOOP.nbv_tol)
    ks = sorted(saved)
    t0 = time.perf_counter()
    peer(saved[ks[0]], X[ks[0]])  # compiles the kernels (or loads them from numba's cache)
    first = time.perf_counter() - t0
    theirs, kernel, ours, dr, dR, same = [], [], [], 0.0, 0.0, True
    for k in ks:
        state = saved[k]
        kern = []

        def call(state=state, k=k, kern=kern):
            out = peer(state, X[k])
            kern.append(out.seconds)
            return out

        t_peer, out = timed(call, reps, warmup=1)
        t_ours, (nxt, res, _) = timed(lambda state=state, k=k: ours_frame(scn, objective, state, X[k]), reps, warmup=1)
        theirs.append(t_peer["median"])
        kernel.append(float(np.median(kern[-reps:])))
        ours.append(t_ours["median"])
        dr = max(dr, float(np.max(np.abs(out.position - nxt[0]))))
        dR = max(dR, float(np.max(np.abs(out.rotation - nxt[1]))))
        same = same and (out.iterations, out.accepted, out.status) == (res.iterations, res.extra["accepted"], res.status)
    return {
        "peer": "mnbv_opt.bench.peers.numba_frame (the frame in @numba.njit: same stages, step rules and stops)",
        "frames": ks, "reps_per_frame": reps, "first_call_s": first,
        "numba": stats(theirs), "numba_kernel": stats(kernel), "ours": stats(ours),
        "ours_in_loop": stats([T["total"][k - 1] for k in ks]),
        "ratio": float(np.median(np.array(theirs) / np.array(ours))),
        "max_position_difference_m": dr, "max_rotation_difference": dR, "same_flow_steps": bool(same),
    }


def _simulate_frames(scn, objectives, runs: int, frames: int) -> dict:
    """Per-frame cost of :func:`~mnbv_opt.sim.loop.simulate_run` (run seconds / frames) over runs,
    and its per-stage profile (``RunResult.stage_seconds``, :data:`~mnbv_opt.sim.loop.STAGES`)."""
    per_frame, stages = [], []
    names = STAGES
    for o in objectives:
        for i in range(runs):
            out = simulate_run(scn, o, i, frames=frames)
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
    (:func:`mnbv_opt.model.observe.observe`), filter update and prediction of all targets (the compiled
    :class:`~mnbv_opt.model.filter.FilterBank`), objective, next best view (public call, the simulation's
    tolerance), realization set-up (margin, spec) and the barrier flow up to the frame's travel limit.
    ``numpy_peer``: the composed frame with the NumPy peers, at a few frames of the same run from the
    same saved states (same problems), with ``speedup`` = the peer's median over ours on those frames;
    ``numba_peer``: the frame written by hand in Numba from the same states (:func:`_numba_peer`)."""
    scn = olympic_scenario()
    frames = 40 if quick else scn.frames
    out = {"scenario": "problems/olympic_rings.toml", "targets": scn.n}
    simulate_run(scn, "supremum", 0, frames=frames)  # builds everything once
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
    out["numba_peer"] = _numba_peer(scn, "supremum", saved, X, T, 3 if quick else 20)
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
    to each (the linearity target uses the normalized frame); ``numba_peer``: the Numba frame against
    the composed frame from the same saved states, per n (:func:`_numba_peer`)."""
    frames = 8 if quick else 60
    out = {"n": list(ns), "frames": frames, "simulate_run": {}, "composed": {}, "normalized": {},
           "reference_steps": REFERENCE_STEPS, "numba_peer": {}}
    peers_at = (3, 5) if quick else tuple(np.linspace(5, frames - 5, 6).astype(int).tolist())
    for n in ns:
        scn = synthetic_scenario(n)
        simulate_run(scn, "supremum", 0, frames=4)  # build the graphs of this n
        out["simulate_run"][str(n)] = _simulate_frames(scn, ("supremum",), 1, frames)
        _frame_states(scn, "supremum", 4)
        T, saved = _frame_states(scn, "supremum", frames, peers_at=peers_at)
        c = out["composed"][str(n)] = _summary(T)
        out["numba_peer"][str(n)] = _numba_peer(scn, "supremum", saved, scn.truth(frames), T, 3 if quick else 10)
        fixed = sum(c[k]["median"] for k in ("observe", "filter", "objective", "nbv", "realize_setup"))
        out["normalized"][str(n)] = fixed + REFERENCE_STEPS * c["flow_per_step"]["median"]
    out["fit_simulate_run"] = _linear_fit(ns, [out["simulate_run"][str(n)]["per_frame"]["median"] for n in ns])
    out["fit_composed"] = _linear_fit(ns, [out["composed"][str(n)]["total"]["median"] for n in ns])
    out["fit_normalized"] = _linear_fit(ns, [out["normalized"][str(n)] for n in ns])
    return out
