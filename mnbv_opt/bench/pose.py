"""Benchmark 7: the planners on the true objective (``direct``, ``horizon``) against the paper's planner,
per frame, side by side on the same recorded frames, and their build and compile in a fresh process.

The frames: one run of the Olympic scenario (``problems/olympic_rings.toml``, 5 targets) with the
rotation limit of the planner study (``angular_speed_factor`` of ``problems/studies/baselines.toml``:
the camera may turn at 2 v / d rad/s, v the camera speed, d the start sphere's radius), flown by the
paper's planner (barrier flow) through :func:`~mnbv_opt.sim.loop.simulate_run` with a recording
planner that keeps a copy of every :class:`~mnbv_opt.planners.base.Frame` it is given. Every planner
then plans these frames in order through its public interface
(``make_planner(kind, camera, options).plan(frame)``), one instance kept across the frames (its warm
start is its own previous plan, shifted, relative to the frame's pose); the first frame is excluded
(it builds the planner), the others are timed one call each with the garbage collector paused. A
planner's fallback solver (Ipopt, for direct and horizon) is built before the timed frames. A slow
planner is timed on the first frames only, until its time budget is used (``frames_timed`` says how
many).

Fallbacks: a frame counts when the planner needed more than one solve (``planner.last["tried"]`` has
one entry per solve attempt: SQP warm, SQP cold, Ipopt warm, Ipopt cold, then the shrunk margin).

The rockit peer: the same horizon problem written as a discrete-time optimal-control problem in rockit
(:mod:`mnbv_opt.bench.peers.rockit_horizon`, Ipopt with the exact Hessian), timed against the horizon
planner at N = :data:`~mnbv_opt.bench.pose_peer.PEER_STEPS` on the same recorded frames, frame by frame from the planner's own
warm start (:func:`~mnbv_opt.bench.pose_peer.time_rockit_peer`: medians, p10 - p90, the ratio of the medians and per frame, how
far apart the two answers are, the peer's build apart); skipped without ``rockit-meco``.

Closed loop: the horizon planner then flies one run of the same scenario itself
(:func:`closed_loop`, :data:`CLOSED_FRAMES` frames), each plan executed, so that its warm start is its
own plan shifted; the table gives its time per frame, SQP iterations and the frames that ended at the
iteration budget.
Build and compile: ``direct`` and ``horizon`` N = 10, each in a fresh interpreter with an empty
``MNBV_CACHE_DIR`` (the first plan of the recorded first frame: the NLP's graph, its compiled oracle,
one solve; then the fallback solver's build if the first plan did not need it), and again in a second
fresh interpreter with that cache filled (``cached_s``).

Run alone: ``python -m mnbv_opt.bench.pose [--quick] [--json] [--save PATH] [--load PATH]`` (the section of ``mnbv bench`` with the
machine's line; ``docs/bench_pose.txt`` is its output, embedded in ``docs/benchmarks.md``).
"""

from __future__ import annotations

import gc
import json
import math
import os
import pickle
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from mnbv_opt.bench.suite import _ratio, olympic_scenario, stats

#: the planner studies' rotation limit (their ``angular_speed_factor``, :func:`~mnbv_opt.sim.comparison.angular_speed_deg`)
ANGULAR_SPEED_FACTOR = 2.0
#: the horizons timed (quick: :data:`QUICK_STEPS`)
STEPS = (5, 10, 20)
QUICK_STEPS = (2,)
#: the horizon whose build is timed and judged
BUILD_STEPS = 10
#: the planners whose build and compile are timed in a fresh process
BUILD_LABELS = ("direct", f"horizon_{BUILD_STEPS}")
#: seconds of timed frames per planner before the rest of the frames are skipped (quick: the second)
BUDGET_S = (60.0, 10.0)
#: the recorded frames (quick: the second); the first is the warm-up
FRAMES = (61, 9)
#: the frames of the horizon's closed-loop run (quick: the second)
CLOSED_FRAMES = (61, 5)
#: the horizons flown in closed loop (N = 20 would take minutes; quick: :data:`QUICK_STEPS`)
CLOSED_STEPS = (5, 10)


def pose_scenario():
    """The Olympic scenario with the study's rotation limit (:data:`ANGULAR_SPEED_FACTOR`)."""
    from mnbv_opt.sim.comparison import angular_speed_deg

    scn = olympic_scenario()
    return replace(scn, camera_angular_speed=angular_speed_deg(scn, ANGULAR_SPEED_FACTOR))


def record_frames(scn, frames: int, objective: str = "supremum", run: int = 0) -> list:
    """``frames`` :class:`~mnbv_opt.planners.base.Frame` copies of one run of ``scn`` flown by its own
    planner (the paper's, flow), recorded by a planner subclass that copies every frame it is given."""
    from mnbv_opt.planners.base import planner_class, vary
    from mnbv_opt.sim.loop import simulate_run

    base = planner_class(scn.planner)
    options = vary(scn.planner, scn.planner_options, objective if base.objectives else None)
    recorded = []

    class Recording(base):
        name = f"recording-{base.name}"

        def plan(self, frame):
            recorded.append(replace(frame, position=frame.position.copy(), rotation=frame.rotation.copy(),
                                    predicted=frame.predicted.copy(), slack=frame.slack.copy(), keep=frame.keep.copy()))
            return super().plan(frame)

    simulate_run(scn, objective, run, frames=frames + 1, planner=(Recording, options))
    return recorded[:frames]


def planner_specs(scn, steps=STEPS, objective: str = "supremum") -> dict:
    """``label -> (kind, options, description)`` of the planners timed: the paper's (flow, NLP
    realization), direct, horizon with each N of ``steps``; all on ``objective`` and the trace."""
    from mnbv_opt.planners import DirectOptions, PoseOptions
    from mnbv_opt.planners.base import vary

    o = vary("mnbv", scn.planner_options, objective)
    specs = {
        "mnbv_flow": ("mnbv", vary("mnbv", o, realization="flow"), "the paper's planner, barrier flow"),
        "mnbv_nlp": ("mnbv", vary("mnbv", o, realization="nlp"), "the paper's planner, NLP realization"),
        "direct": ("direct", DirectOptions(objective=objective), "direct, one frame ahead"),
    }
    for n in steps:
        specs[f"horizon_{n}"] = ("horizon", PoseOptions(objective=objective, steps=n), f"horizon, N = {n}")
    return specs


def _solvers_tried(planner) -> list:
    last = getattr(planner, "last", None)
    return [t[0] for t in last["tried"]] if last and "tried" in last else []


def _warm_up(kind, camera, options, frame):
    """A planner instance that has planned ``frame`` (untimed), with its fallback solver built: when
    its first plan did not try Ipopt, an Ipopt-first instance plans the frame too (it builds the same
    NLP's other solver). Returns ``(planner, seconds of the first plan, seconds of the fallback's)``."""
    from mnbv_opt.planners import make_planner

    pl = make_planner(kind, camera, options)
    t0 = time.perf_counter()
    pl.plan(frame)
    t1 = time.perf_counter()
    extra = 0.0
    order = pl.solver_order() if hasattr(pl, "solver_order") else []
    if "ipopt" in order and "ipopt" not in _solvers_tried(pl):
        make_planner(kind, camera, replace(options, solver="ipopt")).plan(frame)
        extra = time.perf_counter() - t1
    return pl, t1 - t0, extra


def time_planner(kind, options, frames, budget_s: float) -> dict:
    """One planner on ``frames`` in order: the first untimed (:func:`_warm_up`), then one timed call per
    frame, the garbage collector paused, until ``budget_s`` of timed calls is used."""
    pl, first_s, fallback_build_s = _warm_up(kind, frames[0].camera, options, frames[0])
    ts, statuses, fallbacks, solves, spent = [], {}, 0, 0, 0
    clock = time.perf_counter
    prev = getattr(pl, "last", None)
    enabled = gc.isenabled()
    gc.disable()
    try:
        for f in frames[1:]:
            t0 = clock()
            plan = pl.plan(f)
            ts.append(clock() - t0)
            statuses[plan.status] = statuses.get(plan.status, 0) + 1
            last = getattr(pl, "last", None)
            if last is not prev and last is not None and "tried" in last:  # a solve happened this frame
                solves += 1
                fallbacks += len(last["tried"]) > 1
                spent += last.get("status") == "Iteration_Budget_Spent"
            prev = last
            if sum(ts) > budget_s:
                break
    finally:
        if enabled:
            gc.enable()
    has_tried = prev is not None and isinstance(prev, dict) and "tried" in prev
    return {"time": stats(ts), "frames_timed": len(ts), "frames_recorded": len(frames) - 1,
            "first_plan_s": first_s, "fallback_build_s": fallback_build_s, "statuses": statuses,
            "fallback_frames": fallbacks if has_tried else None, "solved_frames": solves if has_tried else None,
            "budget_frames": spent if has_tried else None,
            "budget_s": budget_s}


def closed_loop(scn, steps: int, frames: int, objective: str = "supremum", run: int = 0) -> dict:
    """The horizon planner with N = ``steps`` flying one run of ``scn`` itself (``frames`` frames,
    :func:`~mnbv_opt.sim.loop.simulate_run`), each plan timed (the first excluded): its warm start is
    then its own executed plan, shifted."""
    from mnbv_opt.planners import PoseOptions
    from mnbv_opt.planners.horizon import HorizonPlanner
    from mnbv_opt.sim.loop import simulate_run

    times, its, spent, fallbacks = [], [], 0, 0

    class Timed(HorizonPlanner):
        name = "timed-horizon"

        def plan(self, frame):
            nonlocal spent, fallbacks
            t0 = time.perf_counter()
            p = super().plan(frame)
            times.append(time.perf_counter() - t0)
            last = self.last or {}
            its.append(int(last.get("iterations", 0)))
            spent += last.get("status") == "Iteration_Budget_Spent"
            fallbacks += len(last.get("tried", ())) > 1
            return p

    enabled = gc.isenabled()
    gc.disable()
    try:
        simulate_run(scn, objective, run, frames=frames, planner=(Timed, PoseOptions(objective=objective, steps=steps)))
    finally:
        if enabled:
            gc.enable()
    return {"planner": f"horizon, N = {steps}", "time": stats(times[1:]), "frames": len(times) - 1,  # (plans timed)
            "iterations_median": float(np.median(its[1:])) if len(its) > 1 else float("nan"),
            "budget_frames": spent, "fallback_frames": fallbacks}


# ------------------------------------------------------------------------------ build, fresh
_CHILD = """
import json, pickle, sys, time
from mnbv_opt.bench.pose import _warm_up
spec = pickle.loads(open(sys.argv[1], "rb").read())
frame = spec["frame"]
import casadi  # noqa: the interpreter's start-up and imports are not the build
from mnbv_opt.planners import make_planner  # noqa
t0 = time.perf_counter()
pl, first, extra = _warm_up(spec["kind"], frame.camera, spec["options"], frame)
print(json.dumps({"first_plan_s": first, "fallback_build_s": extra, "total_s": time.perf_counter() - t0}))
"""


def _child_run(spec_file: Path, cache: Path) -> dict:
    import mnbv_opt

    root = str(Path(mnbv_opt.__file__).resolve().parents[1])
    env = {**os.environ, "MNBV_CACHE_DIR": str(cache),
           "PYTHONPATH": os.pathsep.join([root, os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep)}
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", _CHILD, str(spec_file)], env=env, capture_output=True, text=True,
                          timeout=1800)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        return {"error": (proc.stderr.strip().splitlines() or [f"exit {proc.returncode}"])[-1], "process_s": wall}
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    out["process_s"] = wall
    return out


def bench_build(frame, specs: dict, labels=BUILD_LABELS) -> dict:
    """Build and compile of each planner of ``labels`` in a fresh interpreter with an empty cache
    directory, then in another with that cache (``cached_s``); ``oracles_compiled``: the shared
    libraries the first wrote (0: its oracles run in CasADi's virtual machine)."""
    out = {}
    for label in labels:
        kind, options, desc = specs[label]
        with tempfile.TemporaryDirectory(prefix="mnbv-bench-build-") as tmp:
            tmp = Path(tmp)
            cache = tmp / "cache"
            cache.mkdir()
            spec_file = tmp / "spec.pkl"
            spec_file.write_bytes(pickle.dumps({"kind": kind, "options": options, "frame": frame}))
            fresh = _child_run(spec_file, cache)
            libs = sorted(p.name for p in cache.glob("*.so") if p.name.startswith(("pose_nlp", "horizon_")))
            cached = _child_run(spec_file, cache)
        out[label] = {"planner": desc, **fresh, "cached_s": cached.get("total_s"),
                      "oracles_compiled": len(libs), "libraries": libs}
    return out


# ------------------------------------------------------------------------------------ the bench
def bench_pose_planners(quick: bool = False, frames: int | None = None, steps=None, budget_s: float | None = None,
                        build: bool | None = None, progress: bool = False, peer: bool = True) -> dict:
    """The pose planners against the paper's on the same recorded frames (module docstring), and the
    rockit peer of the horizon planner (:func:`~mnbv_opt.bench.pose_peer.bench_rockit_peer`, ``peer``); quick: :data:`FRAMES`\\[1]
    frames, N = :data:`QUICK_STEPS`, no build in a fresh process."""
    from mnbv_opt.bench.suite import _say

    scn = pose_scenario()
    frames = FRAMES[quick] if frames is None else int(frames)
    steps = (QUICK_STEPS if quick else STEPS) if steps is None else tuple(steps)
    budget_s = BUDGET_S[quick] if budget_s is None else float(budget_s)
    build = (not quick) if build is None else bool(build)
    recorded = record_frames(scn, frames)
    specs = planner_specs(scn, steps)
    out = {"scenario": "problems/olympic_rings.toml", "targets": scn.n, "objective": "supremum",
           "criterion": "trace", "angular_speed_factor": ANGULAR_SPEED_FACTOR, "max_turn_rad": scn.max_turn,
           "max_travel_m": scn.max_travel, "recorded_by": f"{scn.planner} ({scn.planner_options.realization})",
           "frames": len(recorded), "steps": list(steps), "planners": {}}
    for label, (kind, options, desc) in specs.items():
        t = time.perf_counter()
        out["planners"][label] = {"planner": desc, **time_planner(kind, options, recorded, budget_s)}
        _say(progress, f"  {desc}: {time.perf_counter() - t:.1f} s")
    P = out["planners"]
    for d in P.values():
        d["ratio_vs_nlp"] = _ratio(d["time"], P["mnbv_nlp"]["time"])
        d["ratio_vs_flow"] = _ratio(d["time"], P["mnbv_flow"]["time"])
    from mnbv_opt.bench.pose_peer import PEER_STEPS, bench_rockit_peer

    out["rockit_peer"] = (bench_rockit_peer(recorded, QUICK_STEPS if quick else PEER_STEPS, budget_s, progress)
                          if peer else {"skipped": "not asked for"})
    out["closed_loop"] = {}
    for n in [n for n in steps if n in CLOSED_STEPS] if not quick else steps:
        t = time.perf_counter()
        out["closed_loop"][f"horizon_{n}"] = closed_loop(scn, n, CLOSED_FRAMES[quick], objective="supremum")
        _say(progress, f"  horizon N = {n}, closed loop: {time.perf_counter() - t:.1f} s")
    if build:
        out["build"] = bench_build(recorded[0], planner_specs(scn, (BUILD_STEPS,)))
        for d in out["build"].values():
            _say(progress, f"  build, fresh process: {d['planner']}: {d.get('total_s', float('nan')):.1f} s")
    else:
        out["build"] = {"skipped": "--quick: no build in a fresh process"}
    return out


def pose_values(res: dict) -> dict:
    """The speed targets' values of a :func:`bench_pose_planners` result (for
    :func:`~mnbv_opt.bench.report.evaluate_targets`)."""
    vals = {}
    P = res.get("planners", {})
    if "direct" in P:
        vals["direct_warm"] = P["direct"]["time"]["median"]
    if f"horizon_{BUILD_STEPS}" in P:
        vals["horizon_10_warm"] = P[f"horizon_{BUILD_STEPS}"]["time"]["median"]
    b = res.get("build", {})
    for label, key in (("direct", "direct_build"), (f"horizon_{BUILD_STEPS}", "horizon_10_build")):
        if isinstance(b.get(label), dict) and b[label].get("total_s") is not None:
            vals[key] = b[label]["total_s"]
            # "once, cached": a build whose oracle could not be compiled is paid again by every process
            vals[key + "_cached"] = b[label].get("oracles_compiled", 0) > 0
    return vals


def format_pose(res: dict) -> list[str]:
    """The report's lines of a :func:`bench_pose_planners` result."""
    from mnbv_opt.bench.report import _rows_table, fmt_time

    lines = [f"Pose planners on the same {res['frames']} recorded frames ({res['scenario']}, {res['targets']} targets, "
             f"rotation limit {math.degrees(res['max_turn_rad']):.2f} deg/frame, flown by {res['recorded_by']}; "
             f"warm, per frame, first frame excluded)"]
    rows = []
    for d in res["planners"].values():
        t = d["time"]
        fb = "-" if d["fallback_frames"] is None else f"{d['fallback_frames']}/{d['solved_frames']}"
        if d.get("budget_frames"):
            fb += f" ({d['budget_frames']} at the budget)"
        st = ", ".join(f"{k} {v}" for k, v in sorted(d["statuses"].items(), key=lambda kv: -kv[1]))
        rows.append([d["planner"], fmt_time(t["median"]), f"{fmt_time(t['p10'])} - {fmt_time(t['p90'])}",
                     f"{d['ratio_vs_nlp']:.3g}x", f"{d['ratio_vs_flow']:.3g}x",
                     f"{d['frames_timed']}/{d['frames_recorded']}", fb, fmt_time(d["first_plan_s"] + d["fallback_build_s"]),
                     st])
    lines += _rows_table(rows, ["planner", "median", "p10 - p90", "vs NLP", "vs flow", "frames timed", "fallbacks",
                                "first frame", "statuses"])
    short = [d["planner"] for d in res["planners"].values() if d["frames_timed"] < d["frames_recorded"]]
    if short:
        lines.append(f"  timed on the first frames only ({fmt_time(res['planners'][next(iter(res['planners']))]['budget_s'])} "
                     f"budget per planner): {', '.join(short)}")
    lines.append("  fallbacks: frames that needed more than one solve / frames solved (at the budget: the horizon's "
                 "SQP spent its iterations at a feasible point and that plan was used); first frame: its plan and "
                 "the fallback solver's build (the process's cache)")
    lines.append("  the frames were flown by the paper's planner: a pose planner's warm start (its own plan, shifted) "
                 "starts from a pose it did not fly to; its own closed loop follows")
    if "rockit_peer" in res:
        from mnbv_opt.bench.pose_peer import format_rockit_peer

        lines += ["", *format_rockit_peer(res["rockit_peer"])]
    cl = res.get("closed_loop", {})
    if cl:
        lines += ["", f"In its own closed loop (one run of the same scenario, {next(iter(cl.values()))['frames']} frames, "
                      "each plan executed; per frame, first frame excluded)"]
        rows = []
        for d in cl.values():
            t = d["time"]
            rows.append([d["planner"], fmt_time(t["median"]), f"{fmt_time(t['p10'])} - {fmt_time(t['p90'])}",
                         f"{d['iterations_median']:g}", f"{d['budget_frames']}/{d['frames']}",
                         f"{d['fallback_frames']}/{d['frames']}"])
        lines += _rows_table(rows, ["planner", "median", "p10 - p90", "SQP iterations (median)", "at the budget",
                                    "fallbacks"])
    b = res.get("build", {})
    if "skipped" in b:
        lines.append(f"  build + compile in a fresh process: skipped ({b['skipped']})")
    else:
        lines += ["", "Build + compile once per (camera, n, N), a fresh process with an empty cache"]
        rows = []
        for d in b.values():
            if "error" in d:
                rows.append([d["planner"], "error", "", "", "", d["error"]])
                continue
            fb = fmt_time(d["fallback_build_s"]) if d["fallback_build_s"] > 0 else "in the first plan"
            rows.append([d["planner"], fmt_time(d["total_s"]), fmt_time(d["first_plan_s"]), fb,
                         fmt_time(d["cached_s"]),
                         f"{d['oracles_compiled']} oracle(s) compiled" + (" (none: CasADi's virtual machine)"
                                                                            if d["oracles_compiled"] == 0 else "")])
        lines += _rows_table(rows, ["planner", "total", "first plan", "fallback build", "cached (new process)", "notes"])
    return lines


def main(argv=None) -> int:
    """``python -m mnbv_opt.bench.pose [--quick] [--json]``: this section alone, with the machine's line
    and its targets."""
    import argparse

    from mnbv_opt.bench.report import machine_info
    from mnbv_opt.twostage import finite_or_null

    p = argparse.ArgumentParser(prog="python -m mnbv_opt.bench.pose", description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="few frames, N = 2 only, no build in a fresh process")
    p.add_argument("--json", action="store_true", help="print one JSON object (times in seconds)")
    p.add_argument("--save", metavar="PATH", help="also write the JSON object to PATH")
    p.add_argument("--load", metavar="PATH", help="print a result saved by --save instead of running")
    a = p.parse_args(argv)
    if a.load:
        print(render(json.loads(Path(a.load).read_text())))
        return 0
    from mnbv_opt.bench.report import evaluate_targets

    t0 = time.perf_counter()
    res = {"quick": a.quick, "machine": machine_info()}
    res["pose_planners"] = bench_pose_planners(a.quick, progress=not a.json)
    res["targets"] = evaluate_targets(res)
    try:
        res["machine"]["load_average_end"] = list(os.getloadavg())
    except OSError:
        pass
    res["seconds"] = time.perf_counter() - t0
    if a.save:
        Path(a.save).write_text(json.dumps(finite_or_null(res), allow_nan=False, indent=1) + "\n")
    if a.json:
        print(json.dumps(finite_or_null(res), allow_nan=False))
        return 0
    print(render(res))
    return 0


def render(res: dict) -> str:
    """The text of :func:`main` for its result (the section, the machine's line, the targets)."""
    from mnbv_opt.bench.report import format_targets

    m = res["machine"]
    load = m.get("load_average") or []
    return "\n".join([
        f"python -m mnbv_opt.bench.pose{' --quick' if res.get('quick') else ''}: {m['processor']}, {m['cpus']} cpus, "
        f"python {m['python']}, casadi {m['casadi']}, compiled={m['compiled']}",
        f"  load average at start {', '.join(f'{x:.2f}' for x in load) or '-'}; at end "
        f"{', '.join(f'{x:.2f}' for x in m.get('load_average_end') or []) or '-'}; wall {res['seconds']:.0f} s",
        "", *format_pose(res["pose_planners"]), "", *format_targets(res)])


if __name__ == "__main__":
    sys.exit(main())
