"""The rockit peer of the receding-horizon planner in the pose planners' benchmark
(:mod:`mnbv_opt.bench.pose`): the same horizon problem as a discrete-time optimal-control problem in
rockit (:mod:`mnbv_opt.bench.peers.rockit_horizon`), timed against the planner on the same recorded
frames from the planner's own warm start (split from :mod:`mnbv_opt.bench.pose` to keep that file
under 500 lines)."""

from __future__ import annotations

import gc
import time

import numpy as np

from mnbv_opt.bench.pose import BUDGET_S
from mnbv_opt.bench.suite import _ratio, stats

#: the horizons the rockit peer is timed at (quick: :data:`QUICK_STEPS`)
PEER_STEPS = (5, 10)


def time_rockit_peer(frames, steps: int, budget_s: float, objective: str = "supremum") -> dict:
    """The rockit peer (:mod:`mnbv_opt.bench.peers.rockit_horizon`) against the horizon planner with N =
    ``steps`` on ``frames`` in order, paired frame by frame: the planner plans every frame as in
    :func:`time_planner` (its warm start its own plan, shifted; the first frame untimed), and each
    frame's first solve (the SQP from that warm start) is timed; the peer then solves the same frame's
    problem from the same start poses (its Function's call timed; primal start only), until
    ``budget_s`` of the peer's solves is used. Both answers are evaluated by the SQP's kernels: the
    objective's relative difference and the first poses' (of the limits). The peer's build (the rockit
    problem, its transcription and the solve Function, once per shape) and first call are reported
    apart. CasADi's OpenBLAS is set to one thread first (:func:`~mnbv_opt.bench.peers.rockit_horizon.single_threaded_blas`)."""
    from mnbv_opt.bench.peers import rockit_horizon as rh
    from mnbv_opt.planners import PoseOptions
    from mnbv_opt.planners import horizon_sqp as hs
    from mnbv_opt.planners.horizon import HorizonPlanner
    from mnbv_opt.planners.pose_nlp import NLPLayout, pose_sequence

    blas_threads = rh.single_threaded_blas()
    clock, cpu = time.perf_counter, time.process_time
    calls = []

    class Capturing(HorizonPlanner):
        name = "capturing-horizon"

        def solve(self, frame, keep, margin, warm, solver):
            x0, _ = self._start(NLPLayout(frame.n, self.options.steps, self.options.objective), warm)
            t0, c0 = clock(), cpu()
            res = super().solve(frame, keep, margin, warm, solver)
            calls.append({"frame": frame, "keep": keep.copy(), "margin": margin, "x0": x0, "solver": solver,
                          "seconds": clock() - t0, "cpu": cpu() - c0, "res": res})
            return res

    pl = Capturing(frames[0].camera, PoseOptions(objective=objective, steps=steps))
    ours, peer, ratios, its_ours, its_peer, df, dpose, statuses = [], [], [], [], [], [], [], {}
    ours_cpu, peer_cpu = [], []
    build_s = first_call_s = None
    spent = 0.0
    enabled = gc.isenabled()
    for i, f in enumerate(frames):
        del calls[:]
        pl.plan(f)
        c = calls[0] if calls else None
        if c is None or c["solver"] != "sqp":
            continue
        prob = pl.horizon_problem(f, c["keep"], c["margin"])
        poses = pose_sequence(c["x0"], steps, prob.r0, prob.R0, prob.travel, prob.turn)
        r0 = np.array([q[0] for q in poses])
        R0 = np.array([q[1] for q in poses])
        peer_prob = rh.rockit_horizon(prob)
        if build_s is None:
            build_s = peer_prob.build_seconds
        gc.disable()
        try:
            c0 = cpu()
            out = peer_prob.solve(prob, r0, R0)
            out_cpu = cpu() - c0  # (with the start's simulation: a few ms)
        finally:
            if enabled:
                gc.enable()
        if first_call_s is None:
            first_call_s = out["seconds"]
        if i == 0:  # (the planner's first frame builds it: untimed, as in time_planner)
            continue
        statuses[out["status"]] = statuses.get(out["status"], 0) + 1
        ours.append(c["seconds"])
        peer.append(out["seconds"])
        ratios.append(out["seconds"] / c["seconds"])
        ours_cpu.append(c["cpu"])
        peer_cpu.append(out_cpu)
        its_ours.append(c["res"].get("iterations", 0))
        its_peer.append(out["iterations"])
        if c["res"].get("ok"):
            K = hs.kernels(prob.camera, prob.criterion, prob.model, steps)
            r1 = np.array([q[0] for q in c["res"]["poses"]])
            R1 = np.array([q[1] for q in c["res"]["poses"]])
            fo = hs._evaluate(prob, K, r1, R1).f
            fp = hs._evaluate(prob, K, out["r"].copy(), out["R"].copy()).f
            df.append((fp - fo) / abs(fo))
            dpose.append(max(float(np.abs(out["r"][0] - r1[0]).max()) / prob.travel,
                             float(np.abs(out["R"][0] - R1[0]).max()) / prob.turn))
        spent += out["seconds"]
        if spent > budget_s:
            break
    if not peer:
        return {"error": "no frame solved by the SQP first", "steps": steps}
    rs = np.asarray(ratios)
    p10, med, p90 = np.percentile(rs, [10, 50, 90])
    adf = np.abs(df) if df else np.array([np.nan])
    return {"planner": f"horizon, N = {steps}", "steps": steps, "frames_timed": len(peer),
            "frames_recorded": len(frames) - 1, "ours": stats(ours), "peer": stats(peer),
            "ratio_of_medians": _ratio(stats(peer), stats(ours)),
            "ours_cpu": stats(ours_cpu), "peer_cpu": stats(peer_cpu),
            "ratio_of_cpu_medians": _ratio(stats(peer_cpu), stats(ours_cpu)),
            "ratio_per_frame": {"median": float(med), "p10": float(p10), "p90": float(p90)},
            "iterations_ours_median": float(np.median(its_ours)), "iterations_peer_median": float(np.median(its_peer)),
            "peer_statuses": statuses, "peer_build_s": build_s, "peer_first_call_s": first_call_s,
            "objective_rel_diff_median": float(np.median(adf)), "objective_rel_diff_max": float(adf.max()),
            "objective_peer_lower_frames": int(sum(d < -1e-9 for d in df)),
            "first_pose_diff_max": float(max(dpose)) if dpose else float("nan"),
            "blas_threads_before": blas_threads, "budget_s": budget_s, "ipopt": dict(rh.IPOPT_OPTIONS)}


def bench_rockit_peer(recorded, steps=PEER_STEPS, budget_s: float = BUDGET_S[0], progress: bool = False) -> dict:
    """:func:`time_rockit_peer` at each N of ``steps``, or ``{"skipped": reason}`` without rockit."""
    from mnbv_opt.bench.peers import rockit_horizon as rh
    from mnbv_opt.bench.suite import _say

    if not rh.available():
        return {"skipped": "rockit-meco is not installed (pip install mnbv-opt[bench])"}
    out = {}
    for n in steps:
        t = time.perf_counter()
        out[f"horizon_{n}"] = time_rockit_peer(recorded, n, budget_s)
        _say(progress, f"  rockit peer, N = {n}: {time.perf_counter() - t:.1f} s")
    return out


def format_rockit_peer(peer: dict) -> list[str]:
    """The report's lines of :func:`bench_rockit_peer`."""
    from mnbv_opt.bench.report import _rows_table, fmt_time

    if "skipped" in peer:
        return [f"  rockit peer: skipped ({peer['skipped']})"]
    lines = ["The same horizon problem in rockit (discrete-time OCP, multiple shooting, Ipopt with the exact Hessian; "
             "mnbv_opt/bench/peers/rockit_horizon.py) on the same recorded frames, each from the planner's own "
             "warm start (peer: primal only); per solve"]
    rows = []
    for d in peer.values():
        if "error" in d:
            rows.append([f"horizon, N = {d['steps']}", "error", d["error"]] + [""] * 10)
            continue
        o, p, q = d["ours"], d["peer"], d["ratio_per_frame"]
        st = ", ".join(f"{k} {v}" for k, v in sorted(d["peer_statuses"].items(), key=lambda kv: -kv[1]))
        rows.append([d["planner"], fmt_time(o["median"]), f"{fmt_time(o['p10'])} - {fmt_time(o['p90'])}",
                     fmt_time(p["median"]), f"{fmt_time(p['p10'])} - {fmt_time(p['p90'])}",
                     f"{d['ratio_of_medians']:.3g}x", f"{q['median']:.3g}x ({q['p10']:.3g} - {q['p90']:.3g})",
                     f"{fmt_time(d['ours_cpu']['median'])} / {fmt_time(d['peer_cpu']['median'])} "
                     f"({d['ratio_of_cpu_medians']:.3g}x)",
                     f"{d['iterations_ours_median']:g} / {d['iterations_peer_median']:g}",
                     f"{d['objective_rel_diff_median']:.1e} / {d['objective_rel_diff_max']:.1e}",
                     f"{d['frames_timed']}/{d['frames_recorded']}",
                     f"{fmt_time(d['peer_build_s'])} + {fmt_time(d['peer_first_call_s'])}", st])
    lines += _rows_table(rows, ["planner", "ours (SQP)", "p10 - p90", "rockit", "p10 - p90", "ratio of medians",
                                "ratio per frame (p10 - p90)", "CPU medians ours / rockit (ratio)", "iterations ours / rockit",
                                "objective rel. diff median / max", "frames", "rockit build + first call",
                                "rockit statuses"])
    lines.append("  ratio: rockit / ours (wall clock; CPU: the process's CPU time, which a loaded machine inflates less); the SQP stops at its acceptable level (objective still by less than 1e-4 over "
                 "3 steps) with the planner's warm multipliers, Ipopt at tol 1e-9 from the primal start: the objective "
                 "columns say how far apart the two answers are (both evaluated by the SQP's kernels)")
    return lines
