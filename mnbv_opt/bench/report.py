"""The benchmark driver: run the whole suite, judge the targets, print the report (``mnbv bench``,
``benchmarks/run_benchmarks.py``)."""

from __future__ import annotations

import math
import os
import platform
import sys
import time

import numpy as np

from mnbv_opt.bench.frame import bench_frame, bench_scaling
from mnbv_opt.bench.pose import bench_pose_planners, format_pose, pose_values
from mnbv_opt.bench.suite import (
    TARGETS,
    _say,
    bench_flow,
    bench_monte_carlo,
    bench_nlp,
    bench_peers,
    bench_relative_nbv,
)
from mnbv_opt.twostage import finite_or_null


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
    """The speed targets (:data:`~mnbv_opt.bench.suite.TARGETS`) against a result of :func:`run`."""
    vals = {}
    fr = res.get("frame", {})
    if fr:
        vals["frame_5"] = fr["simulate_run"]["per_frame"]["median"]
        vals["frame_vs_numpy"] = fr["numpy_peer"]["speedup"]
    if "flow_realization" in res:
        vals["flow_realization"] = res["flow_realization"]["time"]["median"]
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
    if "pose_planners" in res:
        vals.update(pose_values(res["pose_planners"]))
    out = []
    for key, (desc, limit, unit, kind) in TARGETS.items():
        if key not in vals:
            continue
        v = vals[key]
        ok = v <= limit if kind == "max" else v >= limit
        if vals.get(key + "_cached") is False:  # a build target: met only when the result is cached
            ok = False
            desc = f"{desc} (nothing cached: every process builds it again)"
        out.append({"key": key, "target": desc, "limit": limit, "unit": unit, "kind": kind, "value": v, "pass": bool(ok)})
    return out


def run(quick: bool = False, full_study: bool = False, progress: bool = False) -> dict:
    """The whole suite in this process; see the module docstring for the keys."""
    t0 = time.perf_counter()
    res = {"quick": bool(quick), "machine": machine_info()}
    load0 = res["machine"]["load_average"]
    steps = (
        ("relative_nbv", "relative next best view", lambda: bench_relative_nbv(quick)),
        ("flow_realization", "flow realization", lambda: bench_flow(quick)),
        ("nlp_realization", "NLP realization", lambda: bench_nlp(quick)),
        ("frame", "one frame of the hybrid loop", lambda: bench_frame(quick)),
        ("monte_carlo", "Monte Carlo throughput", lambda: bench_monte_carlo(quick, full_study)),
        ("frame_scaling", "frame cost against n", lambda: bench_scaling(quick)),
        ("peers", "peers", lambda: bench_peers(quick, res)),
        ("pose_planners", "pose planners (direct, horizon) against the paper's", lambda: bench_pose_planners(quick, progress=progress)),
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
    br = res.get("flow_realization")
    if br:
        rows.append(["flow realization", *_ms(br["time"]),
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
        nb = fr.get("numba_peer")
        if nb and "skipped" in nb:
            rows.append(["frame, Numba peer", "skipped", "", nb["skipped"]])
        elif nb:
            rows.append(["frame, Numba peer", *_ms(nb["numba"]), f"{len(nb['frames'])} frames from the same states, "
                         f"{nb['ratio']:.2f}x ours ({fmt_time(nb['ours']['median'])})"])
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
        nbs = sc.get("numba_peer") or {}
        if nbs:
            lines += ["", "The frame written by hand in Numba (same saved states; median, p10 - p90 over the frames)"]
            rows = []
            for n in sc["n"]:
                d = nbs.get(str(n))
                if d is None:
                    continue
                if "skipped" in d:
                    rows.append([str(n), "skipped", "", "", "", d["skipped"]])
                    continue
                rows.append([str(n), *_ms(d["numba"]), fmt_time(d["ours"]["median"]), f"{d['ratio']:.2f}x",
                             f"{len(d['frames'])} frames, |dr| {d['max_position_difference_m']:.0e} m, "
                             f"|dR| {d['max_rotation_difference']:.0e}, same steps: {d['same_flow_steps']}"])
            lines += _rows_table(rows, ["n", "Numba frame", "p10 - p90", "ours (same states)", "ratio", "agreement"])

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
            nb = fr.get("numba_peer")
            if nb and "skipped" in nb:
                rows.append(["Numba frame", "skipped", "", "", nb["skipped"]])
            elif nb:
                rows.append(["Numba frame", fmt_time(nb["numba"]["median"]), f"frame {fmt_time(nb['ours']['median'])}",
                             f"{nb['ratio']:.2f}x", f"same {len(nb['frames'])} frames and states, |dr| "
                             f"{nb['max_position_difference_m']:.0e} m, same steps: {nb['same_flow_steps']}"])
        lines += _rows_table(rows, ["peer", "peer time", "ours", "ratio", "agreement"])

    po = res.get("pose_planners")
    if po:
        lines += ["", *format_pose(po)]

    if res.get("targets"):
        lines += ["", *format_targets(res)]
    return "\n".join(lines)


def format_targets(res: dict) -> list[str]:
    """The targets' table of a result (its ``targets``: met, PASS, or missed, FAIL, with the measured value)."""
    lines = ["Targets" + (" (a --quick run: tiny samples, indicative only)" if res.get("quick") else "")]
    rows = []
    for t in res["targets"]:
        v = fmt_time(t["value"]) if t["unit"] == "s" else (f"{t['value']:.1f}x" if t["unit"] == "x" else f"{100 * t['value']:.0f}%")
        lim = fmt_time(t["limit"]) if t["unit"] == "s" else (f"{t['limit']:.0f}x" if t["unit"] == "x" else f"{100 * t['limit']:.0f}%")
        rows.append([t["target"], ("<= " if t["kind"] == "max" else ">= ") + lim, v, "PASS" if t["pass"] else "FAIL"])
    return lines + _rows_table(rows, ["target", "limit", "measured", ""])


def main(argv=None) -> int:
    """``benchmarks/run_benchmarks.py`` and ``python -m mnbv_opt.bench.report``: the same as ``mnbv bench``."""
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


def add_arguments(p) -> None:
    """The options of ``mnbv bench`` (shared by the CLI and the script)."""
    p.add_argument("--quick", action="store_true", help="few repetitions and tiny runs (well under a minute)")
    p.add_argument("--json", action="store_true", help="print one JSON object (times in seconds) and nothing else")
    p.add_argument("--full-study", action="store_true",
                   help="measure the whole study (2 objectives x 100 runs, 2 workers) instead of extrapolating it")


if __name__ == "__main__":
    sys.exit(main())
