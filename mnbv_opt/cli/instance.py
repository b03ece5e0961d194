"""``mnbv demo``, ``mnbv solve`` and ``mnbv compare``: the model on one target, one instance, many instances."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np

from mnbv_opt.cli.app import EXIT_OK, CommandFailed
from mnbv_opt.errors import InputError
from mnbv_opt.geometry import fov_bounds, rotation_angle
from mnbv_opt.io import problem as problem_io
from mnbv_opt.io.instances import random_problem
from mnbv_opt.io.problem import Problem, bundled_problems
from mnbv_opt.io.problem import resolve_problem_path as io_resolve
from mnbv_opt.model.relative import DEFAULT_MAX_TRAVEL
from mnbv_opt.planners.base import FAILURE_STATUSES
from mnbv_opt.twostage import METHODS, finite_or_null, plan_instance, solve, solve_direct

#: a direct solve slower than this (s) says it compiled the NLP's C code (a compiled one takes milliseconds)
COMPILED_SECONDS = 3.0
#: ψ values a and b tie when ``|a - b| <= max(TIE_ATOL, TIE_RTOL * max(|a|, |b|))``
TIE_RTOL, TIE_ATOL = 1e-6, 1e-12


# ------------------------------------------------------------------------------------------ demo
def _cmd_demo(args) -> int:
    """The core model on one target: its stereo covariance and the relative next best view."""
    from mnbv_opt import next_best_view, paper_camera

    cam = paper_camera()
    p = np.array(args.position, dtype=float)
    if not np.all(np.isfinite(p)):
        raise InputError(f"--position must be three finite numbers (m), got {p.tolist()}")
    margin = float(cam.fov_margin(p))
    if not (cam.in_view(p) and margin > 0):
        hx, hy, zmin = (float(v) for v in fov_bounds(cam, p[2]))
        where = (f"at z = {p[2]:g} m the view spans |x| <= {hx:.4g} m, |y| <= {hy:.4g} m" if p[2] > zmin
                 else f"both cameras see only beyond z = {zmin:.4g} m")
        raise InputError(f"--position {p.tolist()} is outside the field of view of the paper's camera "
                         f"(signed margin {margin:.4g} m; {where})")
    travel = float(args.travel)
    if not (math.isfinite(travel) and 0 <= travel < p[2]):
        raise InputError(f"--travel must be >= 0 and shorter than the target's range z = {p[2]:g} m "
                         f"(the path of the next best view stays in front of the camera), got {args.travel:g}")
    S = cam.covariance(p)
    if not np.all(np.isfinite(S)):
        raise InputError(f"--position {p.tolist()} is too far for the model: its covariance overflows")
    prior = S * 4.0  # a prior four times as uncertain as one observation from here
    res = next_best_view(cam, prior, p, max_travel=travel)
    print(f"camera: b = {cam.baseline} m, w = {cam.width:g} px, fov = {cam.fov_deg:g} deg, f = {cam.focal:.2f} px")
    print(f"target at p = {p.tolist()} m: per-axis std {np.round(np.sqrt(np.diag(S)) * 1e3, 3).tolist()} mm")
    print(f"next best view within {travel:.4f} m: p_o = {np.round(res.position, 6).tolist()} m")
    print(f"tr Ξ: {res.value_before:.6e} -> {res.value_after:.6e} m² ({res.iterations} RK4 steps)")
    return 0


def add_demo_parser(sub) -> None:
    demo = sub.add_parser(
        "demo",
        help="stereo covariance and relative next best view of one target",
        description="The model on one target seen by the paper's camera (w = 1024 px, b = 0.10 m, 70 deg, "
        "sigma = 1 px): its stereo covariance (9) and, from a prior four times as uncertain, the relative "
        "next best view (11) within the travel budget.",
    )
    demo.add_argument("--position", type=float, nargs=3, default=[0.1, -0.05, 1.0], metavar=("X", "Y", "Z"),
                      help="the target's position in the camera frame (m; x along the baseline, z the range; "
                      "inside the field of view; default 0.1 -0.05 1.0)")
    demo.add_argument("--travel", type=float, default=DEFAULT_MAX_TRAVEL, metavar="L",
                      help="path-length budget of the next best view (m, >= 0 and below the range; default 1/30)")
    demo.set_defaults(func=_cmd_demo)


# ----------------------------------------------------------------------------------- problem files
def resolve_problem_path(arg: str | None) -> Path:
    """A PROBLEM argument: a file path, or the name of a bundled problem (``fov_binding``);
    None: the bundled Olympic instance."""
    if arg is None:
        path = problem_io.PROBLEMS_DIR / "olympic_instance.toml"
        if not path.is_file():
            raise InputError(
                f"the bundled problem {path} is missing (problems/ sits next to the mnbv_opt package in a "
                "source checkout); give a PROBLEM file"
            )
        return path
    path = io_resolve(arg)
    if path.is_file():
        return path
    if path.is_dir():
        raise InputError(f"{path}: is a directory, not a problem file")
    raise InputError(f"{path}: no such file")


def load_problem(arg: str | None) -> Problem:
    return Problem.from_toml(resolve_problem_path(arg))


# ------------------------------------------------------------------------------------ formatting
def _fmt_vec(v, digits=5) -> str:
    return "[" + " ".join(f"{x:+.{digits}f}" for x in v) + "]"


def _fmt_float(v, spec=".3e") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "inf" if v == math.inf else ("nan" if v is not None else "-")
    return format(v, spec)


def _angle_deg(R0, R) -> float:
    return math.degrees(rotation_angle(R0, R))


def _table(rows, header=None, indent="  ", gap="   ") -> list[str]:
    """Aligned text columns (first column left-aligned label, others left-aligned values)."""
    allrows = ([header] if header else []) + rows
    widths = [max(len(r[i]) for r in allrows) for i in range(len(allrows[0]))]
    out = []
    for r in allrows:
        out.append((indent + gap.join(c.ljust(w) for c, w in zip(r, widths, strict=True))).rstrip())
    return out


def _realization_rows(spec, results: dict, methods) -> list[list[str]]:
    rs = [results[m] for m in methods]
    rows = [["status"] + [r.status for r in rs]]
    rows.append(["stopped"] + [_why(r) for r in rs])
    rows.append(["position (m)"] + [_fmt_vec(r.position, 4) for r in rs])
    for k in range(3):
        rows.append([f"rotation row {k + 1}" if k == 0 else f"             {k + 1}"] + [_fmt_vec(r.rotation[k], 5) for r in rs])
    rows.append(["moved (m)"] + [f"{np.linalg.norm(r.position - spec.position):.4f}" for r in rs])
    rows.append(["turned (deg)"] + [f"{_angle_deg(spec.rotation, r.rotation):.3f}" for r in rs])
    rows.append(["psi (m^2)"] + [_fmt_float(r.psi) for r in rs])
    rows.append(["psi_hat"] + [_fmt_float(r.psi_hat) for r in rs])
    rows.append(["min FOV margin (m)"] + [_fmt_float(r.min_fov_margin, ".4g") for r in rs])
    rows.append(["iterations"] + [str(r.iterations) for r in rs])
    rows.append(["time (s)"] + [f"{r.seconds:.4f}" for r in rs])
    return rows


def _why(r) -> str:
    if r.method == "flow" and "stop" in r.extra:
        return str(r.extra["stop"])
    if r.method == "nlp" and r.extra.get("active_constraints"):
        return f"{r.extra['active_constraints']} target(s) on the FOV boundary"
    return "ok" if r.success else "FAILED"


def format_solve(problem, path, result) -> str:
    """The human-readable report of ``mnbv solve``."""
    nbv = result.nbv
    obj = problem.objective
    if result.objective_target is not None:
        obj += f" -> {problem.label(result.objective_target)}"
    lines = [
        f"problem {problem.name}" + (f"  ({path})" if path else ""),
        f"  {problem.n} target{'s' if problem.n != 1 else ''}, objective {obj}, criterion {problem.criterion}, "
        f"step budget {problem.max_travel:.4g} m, rho {problem.rho:g}, K {problem.gain:g}"
        + (f", margin {problem.margin:g} m" if problem.margin else ""),
        "",
        "relative next best view (objective in the camera frame)",
    ]
    change = (nbv.value_after - nbv.value_before) / nbv.value_before * 100 if nbv.value_before else 0.0
    rows = [
        ["start (m)", _fmt_vec(nbv.start)],
        ["next best view (m)", _fmt_vec(nbv.position)],
        ["step (m)", f"{np.linalg.norm(nbv.position - nbv.start):.5f}  (path length {nbv.path_length:.5f} of "
                     f"{problem.max_travel:.5f})"],
        [problem.criterion, f"{nbv.value_before:.6e} -> {nbv.value_after:.6e}  ({change:+.3f} %)"],
    ]
    lines += _table(rows)
    methods = [m for m in METHODS if m in result.results]
    lines += ["", "world-frame realization"]
    lines += _table(_realization_rows(result.spec, result.results, methods), header=[""] + methods)
    limits = {m: (problem.flow if m == "flow" else problem.nlp).max_travel for m in methods}
    said = ", ".join(f"{m} {'unlimited' if v is None else f'at most {v:.4g} m'}" for m, v in limits.items())
    lines.append(f"  camera travel of the realizations: {said} (the step budget limits the relative view only; "
                 "max_travel in [planner.flow] / [planner.nlp] limits a realization)")
    return "\n".join(lines)


def format_direct(problem, direct) -> str:
    """The direct planner's part of ``mnbv solve``: its pose and every target's posterior criterion
    at the current pose, the paper's realization(s) and the direct pose."""
    crit = direct.criterion
    lines = [f"direct planner (the next pose on every target's {crit} after the next image pair, "
             f"{direct.objective} over the targets; one NLP)"]
    if direct.ok:
        r, R = direct.poses["direct"]
        moved = float(np.linalg.norm(r - problem.position))
        rows = [["position (m)", _fmt_vec(r, 4)]]
        for k in range(3):
            rows.append([f"rotation row {k + 1}" if k == 0 else f"             {k + 1}", _fmt_vec(R[k], 5)])
        rows += [["moved (m)", f"{moved:.4f}  (step budget {direct.max_travel:.4f}; {direct.end})"],
                 ["turned (deg)", f"{_angle_deg(problem.rotation, R):.3f}"],
                 ["solve", f"{direct.status}, {direct.iterations} iterations, {direct.seconds:.3f} s"
                           + (" (with compiling the NLP's C code for this camera and number of targets; cached, "
                              "later runs take well under a second)" if direct.seconds > COMPILED_SECONDS else "")]]
        lines += _table(rows)
    else:
        lines.append(f"  direct planner failed: {direct.message}")
    names = list(direct.criteria)
    unit = {"trace": "m^2", "det": "m^6", "max_eig": "m^2"}.get(crit, "")
    lines += ["", f"posterior {crit} of each target after the next image pair ({unit}; Lemma 2.1 in numpy at each pose)"]
    rows = []
    hidden = False
    for i in range(problem.n):
        row = [problem.label(i)]
        for nm in names:
            v = _fmt_float(float(direct.criteria[nm][i]), ".4e")
            if not direct.in_view[nm][i]:
                v += "*"
                hidden = True
            row.append(v)
        rows.append(row)
    sup = {nm: direct.supremum(nm) for nm in names}
    rows.append(["supremum (max over targets)"] + [_fmt_float(sup[nm], ".4e") for nm in names])
    base = sup["current"]
    rows.append(["  vs current"] + [f"{(sup[nm] - base) / base * 100:+.3f} %" if base else "-" for nm in names])
    lines += _table(rows, header=["target"] + names)
    best = min(names, key=lambda nm: sup[nm])
    lines.append(f"  lowest supremum: {best}" + ("  (* outside the view at that pose: not observed, the prior's value)"
                                                  if hidden else ""))
    return "\n".join(lines)


def _dump(obj) -> str:
    return json.dumps(obj, allow_nan=False)


def _failure_line(results) -> str:
    parts = [f"{r.method} failed ({r.status}): {r.message or 'no message'}" for r in results]
    return "; ".join(p.replace("\n", " ") for p in parts)


# ------------------------------------------------------------------------------------------ solve
def _cmd_solve(args) -> int:
    path = resolve_problem_path(args.problem)
    problem = load_problem(str(path))
    if problem.planner != "mnbv":  # another registered planner: its plan for the instance
        return _solve_other(problem, path, args)
    result = solve(problem, method=args.realization)
    direct = None if args.no_direct else solve_direct(problem, result)
    if args.json:
        d = result.to_dict()
        if direct is not None:
            d["direct"] = direct.to_dict()
        print(_dump(d))
    else:
        text = format_solve(problem, path, result)
        if direct is not None:
            text += "\n\n" + format_direct(problem, direct)
        print(text)
    failed = result.failures()
    if failed:
        raise CommandFailed(_failure_line(failed))
    return EXIT_OK


def _solve_other(problem, path, args) -> int:
    plan = plan_instance(problem)
    d = {"problem": problem.name, "planner": problem.planner, "status": plan.status,
         "position": [float(v) for v in plan.position], "rotation": [[float(v) for v in row] for row in plan.rotation],
         "margin": float(plan.margin), "iterations": int(plan.iterations)}
    if args.json:
        print(_dump(finite_or_null(d)))
    else:
        print(f"problem {problem.name}  ({path})\n  planner {problem.planner}: {plan.status}, position "
              f"{_fmt_vec(plan.position, 4)}, moved {np.linalg.norm(plan.position - problem.position):.4f} m")
    if plan.status in FAILURE_STATUSES:
        raise CommandFailed(f"planner {problem.planner} failed ({plan.status})")
    return EXIT_OK


def add_solve_parser(sub) -> None:
    p = sub.add_parser(
        "solve",
        help="solve one mNBV instance: the relative next best view and its realization",
        description="Solve one problem file: the relative next best view, then its realization in the world "
        "frame by the paper's barrier gradient flow and/or the Ipopt NLP; next to them the direct planner's pose "
        "(the next pose optimized on every target's posterior criterion, one NLP) and each target's posterior "
        "criterion at the current pose, the paper's pose(s) and the direct pose.",
    )
    p.add_argument("problem", nargs="?", metavar="PROBLEM",
                   help="a problem file, or the name of a bundled one (default: olympic_instance)")
    p.add_argument("--realization", "--method", dest="realization", choices=("flow", "nlp", "both", "barrier"),
                   default="both", help="the realization: the paper's barrier flow ('flow'; 'barrier' is the same), "
                   "the Ipopt NLP, or both side by side (default)")
    p.add_argument("--no-direct", dest="no_direct", action="store_true",
                   help="skip the direct planner's pose and the table of posterior criteria (its first solve for a "
                   "camera and a number of targets compiles C code, ~20 s, cached; later ones take well under a second)")
    p.add_argument("--json", action="store_true", help="print one JSON object and nothing else on stdout")
    p.set_defaults(func=_cmd_solve)


# ---------------------------------------------------------------------------------------- compare
def lower_psi(res: dict) -> str:
    """Which method reached the lower ψ: "flow", "nlp", "tie", or "none" (both failed);
    a failed method never wins."""
    b, n = res.get("flow"), res.get("nlp")
    ok_b = b is not None and b.success and math.isfinite(b.psi)
    ok_n = n is not None and n.success and math.isfinite(n.psi)
    if not ok_b and not ok_n:
        return "none"
    if ok_b != ok_n:
        return "flow" if ok_b else "nlp"
    if abs(b.psi - n.psi) <= max(TIE_ATOL, TIE_RTOL * max(abs(b.psi), abs(n.psi))):
        return "tie"
    return "flow" if b.psi < n.psi else "nlp"


def _stats(values) -> dict:
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], float)
    if v.size == 0:
        return {"median": None, "min": None, "max": None}
    return {"median": float(np.median(v)), "min": float(v.min()), "max": float(v.max())}


def _instances(args):
    """(label, source, Problem) for the files and the random instances, files checked up front."""
    if args.seed < 0:  # flags first, before any file is read
        raise InputError(f"--seed must be >= 0, got {args.seed}")
    if args.random is not None and args.random < 0:
        raise InputError(f"--random must be >= 0, got {args.random}")
    items = []
    files = list(args.problems)
    if not files and not args.random:
        found = bundled_problems()
        if not found:
            raise InputError(f"no problem files in {problem_io.PROBLEMS_DIR}; give PROBLEM files or --random N")
        files = [str(f) for f in found]
    for f in files:
        path = resolve_problem_path(f)
        items.append((path.stem, str(path), Problem.from_toml(path)))
    if args.random:
        rng = np.random.default_rng(args.seed)
        for i in range(args.random):
            kind = "easy" if i % 2 == 0 else "binding"
            name = f"random-{i:03d}-{kind}"
            items.append((name, f"random (seed {args.seed}, #{i}, {kind})", random_problem(rng, kind=kind, name=name)))
    return items


def _cmd_compare(args) -> int:
    items = _instances(args)
    records = []
    bar = None
    if len(items) > 3:
        from tqdm import tqdm

        bar = tqdm(total=len(items), desc="mnbv compare", unit="instance", file=sys.stderr,
                   disable=None, leave=False)
    try:
        for label, source, problem in items:
            if bar is not None:
                bar.set_postfix_str(label)
            res = solve(problem, method="both")
            records.append((label, source, problem, res, lower_psi(res.results)))
            if bar is not None:
                bar.update()
    finally:
        if bar is not None:
            bar.close()

    summary = _summary(records)
    if args.json:
        out = {
            "instances": [
                {**res.to_dict(), "source": source, "n": problem.n, "lower_psi": win}
                for label, source, problem, res, win in records
            ],
            "summary": summary,
        }
        print(_dump(finite_or_null(out)))
    else:
        print(format_compare(records, summary))
    nfail = sum(len(res.failures()) for _, _, _, res, _ in records)
    if nfail:
        first = next(f for _, _, _, res, _ in records for f in res.failures())
        raise CommandFailed(
            f"{nfail} of {2 * len(records)} solves failed; first: {first.method} on "
            f"{next(label for label, _, _, res, _ in records if first in res.failures())} ({first.status})"
        )
    return EXIT_OK


def _summary(records) -> dict:
    s = {"instances": len(records), "tie_rtol": TIE_RTOL, "tie_atol": TIE_ATOL}
    for m in METHODS:
        rs = [res.results[m] for _, _, _, res, _ in records]
        s[m] = {
            "succeeded": sum(r.success for r in rs),
            "lower_psi": sum(win == m for *_, win in records),
            "psi": _stats(r.psi for r in rs),
            "min_fov_margin": _stats(r.min_fov_margin for r in rs),
            "iterations": _stats(r.iterations for r in rs),
            "seconds": _stats(r.seconds for r in rs),
        }
    s["ties"] = sum(win == "tie" for *_, win in records)
    s["neither"] = sum(win == "none" for *_, win in records)
    return s


def format_compare(records, summary) -> str:
    header = ["instance", "n", "method", "status", "psi (m^2)", "margin (m)", "iter", "time (s)", "lower psi"]
    rows = []
    for label, _source, problem, res, win in records:
        for k, m in enumerate(METHODS):
            r = res.results[m]
            rows.append([
                label if k == 0 else "",
                str(problem.n) if k == 0 else "",
                m,
                r.status + ("" if r.success else " (FAILED)"),
                _fmt_float(r.psi),
                _fmt_float(r.min_fov_margin, ".4g"),
                str(r.iterations),
                f"{r.seconds:.4f}",
                win if k == 0 else "",
            ])
    lines = _table(rows, header=header, indent="", gap="  ")
    n = summary["instances"]
    b, p = summary["flow"], summary["nlp"]

    def mm(st, spec=".3e", lo=False):
        key = "min" if lo else "max"
        return f"{_fmt_float(st['median'], spec)} / {_fmt_float(st[key], spec)}"

    srows = [
        ["succeeded", f"{b['succeeded']}/{n}", f"{p['succeeded']}/{n}"],
        ["psi (m^2), median / max", mm(b["psi"]), mm(p["psi"])],
        ["min FOV margin (m), median / min", mm(b["min_fov_margin"], ".4g", lo=True), mm(p["min_fov_margin"], ".4g", lo=True)],
        ["iterations, median / max", mm(b["iterations"], ".0f"), mm(p["iterations"], ".0f")],
        ["time (s), median / max", mm(b["seconds"], ".4f"), mm(p["seconds"], ".4f")],
        ["reaches the lower psi", f"{b['lower_psi']}/{n}", f"{p['lower_psi']}/{n}"],
    ]
    lines += ["", f"summary over {n} instance{'s' if n != 1 else ''}"]
    lines += _table(srows, header=["", *METHODS])
    lines.append(
        f"  ties: {summary['ties']}/{n} (|difference| <= max({TIE_ATOL:g}, {TIE_RTOL:g} x the larger psi))"
        + (f"; both failed: {summary['neither']}" if summary["neither"] else "")
    )
    return "\n".join(lines)


def add_compare_parser(sub) -> None:
    p = sub.add_parser(
        "compare",
        help="both realization methods over problem files and/or random instances",
        description="Run the barrier flow and the Ipopt NLP on each instance and compare psi, field-of-view "
        "margin, iterations and time. With no arguments: every problem file in problems/ (scenario files skipped).",
    )
    p.add_argument("problems", nargs="*", metavar="PROBLEM", help="problem files or names of bundled problems")
    p.add_argument("--random", type=int, default=None, metavar="N",
                   help="also N random feasible instances (half easy, half field-of-view binding; default none)")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="seed of the random instances, >= 0 (default 0)")
    p.add_argument("--json", action="store_true", help="print one JSON object and nothing else on stdout")
    p.set_defaults(func=_cmd_compare)
