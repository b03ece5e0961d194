"""The leaderboard of a planner comparison (:mod:`mnbv_opt.sim.comparison`): per scenario, one row
per planner with its errors and their intervals, and paired comparisons with the reference planner.

Per run i of a planner (frames after the warm-up, the scenario's ``warmup_s``):

- ``e_i``: the error ``‖x̂ - x‖`` averaged over targets and frames (the study's mean error);
- ``w_i``: the largest target error of each frame, averaged over frames (the worst target);
- ``t_i``: the trace ``tr(H U Hᵀ)`` averaged over targets and frames;
- the camera's distance to the true targets, averaged over targets and frames (the range).

A row gives their means over runs with 95 % Student-t intervals (:func:`~mnbv_opt.sim.results.mean_ci95`),
the field-of-view violations (target-frames out of the true view, and the runs that had any), the
camera's rotation and path per frame (mean and largest), and two times per frame: the planner's
(its plan and realize stages, over the frames that plan) and the whole frame's (observe, filter,
plan; a run's wall time in its worker over its frames). The times are measurements of the machine,
the only entries that differ between two runs of one study (:data:`TIMING_KEYS`; with one worker
the first run also pays for building the compiled graphs).

Paired comparison with the reference (the same runs: common random numbers): the differences
``d_i = e_i - e_i^ref`` (and of ``w_i``), their mean with its 95 % t-interval, the fraction of runs in
which the planner is better (``d_i < 0``), and the two-sided Wilcoxon signed-rank test of ``d`` (scipy,
zero differences dropped, exact or normal approximation as scipy chooses), its p-value and the
p-value adjusted by Holm's step-down method over the planners of the scenario (the family of the
scenario's comparisons with the reference; a planner whose differences are all zero has no test,
p None, and counts in the family with p = 1). The reference has no comparison (None). A planner with ``pair_with`` gets a second paired comparison, with that
planner (``vs_pair``; e.g. the same realization of the paper's planner), not Holm-adjusted (one
planned comparison each).
"""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path

import numpy as np

from mnbv_opt.sim import store
from mnbv_opt.sim.results import load_study, mean_ci95, portable_source, warmup_index

LEADERBOARD = "leaderboard.json"
#: the row entries that are measurements of the machine (left out when two leaderboards are compared)
TIMING_KEYS = ("plan_ms_per_frame", "frame_ms_per_frame")


def run_metrics(d: dict, warmup_frames: int) -> dict:
    """The per-run metrics of one cell's arrays (the saved ``<objective>.npz``): ``mean_error``,
    ``worst_error``, ``trace`` (R,) after the warm-up, ``violations`` (R,), ``turn_deg`` and
    ``path_m`` (R, F-1), ``seconds`` (R,: each run's wall time in its process), ``plan_seconds`` (R,: its
    planner's, the plan and realize stages) and the frames F."""
    err, tr = np.asarray(d["error"], float), np.asarray(d["trace"], float)
    R, F, _ = err.shape
    w = warmup_index(warmup_frames, F)
    return {
        "mean_error": err[:, w:, :].mean(axis=(1, 2)),
        "worst_error": err[:, w:, :].max(axis=2).mean(axis=1),
        "trace": tr[:, w:, :].mean(axis=(1, 2)),
        "violations": (~np.asarray(d["observed"], bool)).sum(axis=(1, 2)),
        "turn_deg": np.asarray(d["turn_deg"], float)[:, :-1],
        "path_m": np.asarray(d["path_length"], float)[:, :-1],
        "seconds": np.asarray(d["run_seconds"], float),
        "plan_seconds": np.asarray(d["stage_seconds"], float)[:, 2:].sum(axis=1),  # plan + realize stages
        "frames": F,
        "range": np.linalg.norm(np.asarray(d["truth"], float)[None, w:F] - np.asarray(d["camera_position"], float)[:, w:, None, :],
                                axis=3).mean(axis=(1, 2)),  # (R,) the camera's distance to the targets after the warm-up
        "error_curve": err.mean(axis=2),  # (R, F)
        "worst_curve": err.max(axis=2),  # (R, F)
        "time": np.asarray(d["time"], float),
    }


def holm(p_values) -> list:
    """Holm's step-down adjustment of p-values (None entries are skipped and stay None):
    ``p_(j) · (m - j + 1)`` for the j-th smallest of m, made monotone and capped at 1."""
    idx = [i for i, p in enumerate(p_values) if p is not None]
    m = len(idx)
    out = [None] * len(p_values)
    running = 0.0
    for rank, i in enumerate(sorted(idx, key=lambda i: (p_values[i], i))):
        running = max(running, min(1.0, (m - rank) * p_values[i]))
        out[i] = running
    return out


def hodges_lehmann(d) -> float:
    """The Hodges–Lehmann estimate of the centre of paired differences d: the median of the Walsh
    averages ``(d_i + d_j)/2``, i ≤ j — the location the signed-rank test is about (its sign gives
    the direction of a significant Wilcoxon test; the mean can point the other way when a few runs
    are far off)."""
    d = np.asarray(d, float).reshape(-1)
    i, j = np.triu_indices(d.size)
    return float(np.median(0.5 * (d[i] + d[j])))


def paired(x: np.ndarray, ref: np.ndarray) -> dict:
    """The paired comparison of per-run values x with the reference's (module docstring)."""
    d = np.asarray(x, float) - np.asarray(ref, float)
    out = {"mean_difference": float(d.mean()), "mean_difference_ci95": mean_ci95(d),
           "hodges_lehmann": hodges_lehmann(d), "better_fraction": float((d < 0).mean()), "wilcoxon_p": None}
    if np.any(d != 0) and d.size >= 2:
        from scipy.stats import wilcoxon

        out["wilcoxon_p"] = float(wilcoxon(d, zero_method="wilcox", alternative="two-sided").pvalue)
    return out


def _row(label: str, kind: str, objective, m: dict, ref: dict | None) -> dict:
    R = m["mean_error"].size
    row = {
        "planner": label,
        "kind": kind,
        "objective": objective,
        "runs": int(R),
        "mean_error_m": float(m["mean_error"].mean()),
        "mean_error_ci95_m": mean_ci95(m["mean_error"]),
        "worst_error_m": float(m["worst_error"].mean()),
        "worst_error_ci95_m": mean_ci95(m["worst_error"]),
        "mean_trace_m2": float(m["trace"].mean()),
        "mean_range_m": float(m["range"].mean()),
        "fov_violations": int(m["violations"].sum()),
        "runs_with_violations": int((m["violations"] > 0).sum()),
        "mean_turn_per_frame_deg": float(m["turn_deg"].mean()),
        "max_turn_per_frame_deg": float(m["turn_deg"].max()),
        "mean_path_per_frame_m": float(m["path_m"].mean()),
        "max_path_per_frame_m": float(m["path_m"].max()),
        "plan_ms_per_frame": float(1e3 * m["plan_seconds"].sum() / (R * (m["frames"] - 1))),
        "frame_ms_per_frame": float(1e3 * m["seconds"].sum() / (R * m["frames"])),
    }
    if ref is not None:
        if ref["mean_error"].size != R:
            raise ValueError(f"{label}: {R} runs, the reference {ref['mean_error'].size}: not paired")
        row["vs_reference"] = {"mean_error": paired(m["mean_error"], ref["mean_error"]),
                               "worst_error": paired(m["worst_error"], ref["worst_error"])}
    else:
        row["vs_reference"] = None
    return row


def leaderboard(spec, cells, wall_seconds: float | None = None) -> dict:
    """The leaderboard of a finished study (its cells' folders hold their studies): a dict with the
    study's settings, per scenario the rows sorted by mean error (the reference marked), and the
    run-averaged error curves with their 95 % bands (``curves``)."""
    by_scn: dict = {}
    for c in cells:
        by_scn.setdefault(c.scenario.name, []).append(c)
    scenarios, curves = {}, {}
    for name, cs in by_scn.items():
        metrics = {}
        for c in cs:
            summary, arrays = load_study(c.folder)
            (objective, d), = arrays.items()
            metrics[c.planner.label] = (c, objective, run_metrics(d, c.scenario.warmup_frames))
        ref = metrics[spec.reference][2]
        rows = [_row(lab, c.planner.kind, obj if c.objectives else None, m, None if lab == spec.reference else ref)
                for lab, (c, obj, m) in metrics.items()]
        for r, (c, _, m) in zip(rows, metrics.values(), strict=True):
            other = c.planner.pair_with
            r["vs_pair"] = None if other is None else {
                "planner": other, "mean_error": paired(m["mean_error"], metrics[other][2]["mean_error"]),
                "worst_error": paired(m["worst_error"], metrics[other][2]["worst_error"])}
        for key in ("mean_error", "worst_error"):
            # a planner with no difference from the reference at all is in the family with p = 1
            adj = holm([None if r["vs_reference"] is None else
                        (1.0 if r["vs_reference"][key]["wilcoxon_p"] is None else r["vs_reference"][key]["wilcoxon_p"])
                        for r in rows])
            for r, a in zip(rows, adj, strict=True):
                if r["vs_reference"] is not None:
                    r["vs_reference"][key]["wilcoxon_p_holm"] = a
        rows.sort(key=lambda r: (r["mean_error_m"], r["planner"]))
        for rank, r in enumerate(rows, 1):
            r["rank"] = rank
            r["reference"] = r["planner"] == spec.reference
        scn = cs[0].scenario
        scenarios[name] = {
            "source": portable_source(scn.source),
            "overrides": {k: v for k, v in scn.overrides},
            "targets": scn.n,
            "frames": int(next(iter(metrics.values()))[2]["frames"]),
            "warmup_s": scn.warmup,
            "seed": scn.seed,
            "max_travel_m": scn.max_travel,
            "max_turn_deg": None if not math.isfinite(scn.max_turn) else math.degrees(scn.max_turn),
            "rows": rows,
        }
        curves[name] = {"time_s": next(iter(metrics.values()))[2]["time"].tolist(),
                        "planners": {lab: _curve(m) for lab, (_, _, m) in metrics.items()}}
    return {
        "study": spec.name,
        "description": spec.description,
        "source": portable_source(spec.source),
        "reference": spec.reference,
        "runs": spec.runs,
        "frames": spec.frames,
        "angular_speed_factor": spec.angular_speed_factor,
        "planners": [{"label": p.label, "kind": p.kind, "table": p.table, "pair_with": p.pair_with}
                     for p in spec.planners],
        "scenarios": scenarios,
        "curves": curves,
        "wall_seconds": wall_seconds,
    }


def _curve(m: dict) -> dict:
    """The run-averaged mean-error and worst-target curves and the 95 % t-band of the mean one."""
    from scipy.special import stdtrit

    E = m["error_curve"]
    R = E.shape[0]
    mean = E.mean(axis=0)
    half = stdtrit(R - 1, 0.975) * E.std(axis=0, ddof=1) / math.sqrt(R) if R > 1 else np.zeros_like(mean)
    return {"mean_m": _rounded(mean), "low_m": _rounded(mean - half), "high_m": _rounded(mean + half),
            "worst_m": _rounded(m["worst_curve"].mean(axis=0))}


def _rounded(a) -> list:
    """Curves to 0.1 µm (far below the errors' millimetres): the JSON stays small."""
    return [round(float(v), 7) for v in a]


def deterministic_part(board: dict) -> dict:
    """The leaderboard without what measures the machine (time per frame, wall time): two runs of
    one study file and seed give equal values for any number of workers and on Dask."""
    b = json.loads(json.dumps(board))
    b.pop("wall_seconds", None)
    b.pop("files", None)
    for s in b["scenarios"].values():
        for r in s["rows"]:
            for k in TIMING_KEYS:
                r.pop(k, None)
    return b


# ------------------------------------------------------------------------------------------ tables
def _cm(v) -> str:
    return "–" if v is None else f"{100 * v:.2f}"


def _ci(ci) -> str:
    return "–" if ci is None else f"{100 * ci[0]:.2f} – {100 * ci[1]:.2f}"


def format_p(p) -> str:
    """A p-value for a table: three decimals, or two significant digits below 0.001 ("–" for none)."""
    if p is None:
        return "–"
    return f"{p:.1e}" if p < 1e-3 else f"{p:.3f}"


def to_markdown(board: dict, level: int = 1) -> str:
    """The leaderboard in Markdown: per scenario, one table sorted by mean error; the title is a
    heading of ``level``, each scenario one level below."""
    h = "#" * level
    lines = [f"{h} Planner comparison: {board['study']}", ""]
    if board["description"]:
        lines += [board["description"], ""]
    lines += [f"Study file {board['source']}; reference: **{board['reference']}**; "
              f"{_runs_text(board)}.", ""]
    head = ["rank", "planner", "mean error (cm)", "95 % CI", "worst target (cm)", "95 % CI", "trace (cm²)", "range (m)",
            "FOV viol. (runs)", "turn/frame mean / max (°)", "path/frame (mm)", "plan / frame ms",
            "Δ mean vs ref. (cm), 95 % CI", "better in", "Wilcoxon p (Holm)", "Δ worst vs ref. (cm)",
            "Wilcoxon p (Holm)"]
    for name, s in board["scenarios"].items():
        limit = "none" if s["max_turn_deg"] is None else f"{s['max_turn_deg']:.2f}°"
        lines += [f"{h}# {name}", "", f"{s['targets']} targets, {s['frames']} frames, warm-up {s['warmup_s']:.2f} s, "
                  f"seed {s['seed']}; per frame at most {1000 * s['max_travel_m']:.1f} mm of travel and {limit} of "
                  f"rotation ({s['source']}"
                  + (f", overrides {', '.join(f'{k}={v:g}' if isinstance(v, float) else f'{k}={v}' for k, v in s['overrides'].items())}"
                     if s["overrides"] else "") + ").", "",
                  "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for r in s["rows"]:
            v = r["vs_reference"]
            name_cell = f"**{r['planner']}** (ref.)" if r["reference"] else r["planner"]
            if v is None:
                cmp_cells = ["–", "–", "–", "–", "–"]
            else:
                me, we = v["mean_error"], v["worst_error"]
                cmp_cells = [f"{100 * me['mean_difference']:+.2f} ({_ci(me['mean_difference_ci95'])})",
                             f"{100 * me['better_fraction']:.0f} %",
                             f"{format_p(me['wilcoxon_p'])} ({format_p(me.get('wilcoxon_p_holm'))})",
                             f"{100 * we['mean_difference']:+.2f}",
                             f"{format_p(we['wilcoxon_p'])} ({format_p(we.get('wilcoxon_p_holm'))})"]
            cells = [str(r["rank"]), name_cell, _cm(r["mean_error_m"]), _ci(r["mean_error_ci95_m"]),
                     _cm(r["worst_error_m"]), _ci(r["worst_error_ci95_m"]), f"{1e4 * r['mean_trace_m2']:.3f}",
                     f"{r['mean_range_m']:.2f}",
                     f"{r['fov_violations']} ({r['runs_with_violations']})",
                     f"{r['mean_turn_per_frame_deg']:.2f} / {r['max_turn_per_frame_deg']:.2f}",
                     f"{1000 * r['mean_path_per_frame_m']:.1f}",
                     f"{r['plan_ms_per_frame']:.2f} / {r['frame_ms_per_frame']:.2f}", *cmp_cells]
            lines.append("| " + " | ".join(cells) + " |")
        pairs = [r for r in s["rows"] if r.get("vs_pair")]
        if pairs:
            lines += ["", "Paired with another planner (the study file's pair_with):", "",
                      "| planner | paired with | Δ mean (cm), 95 % CI | better in | Wilcoxon p | Δ worst (cm), 95 % CI "
                      "| better in | Wilcoxon p |", "|---|---|---|---|---|---|---|---|"]
            for r in pairs:
                v = r["vs_pair"]
                me, we = v["mean_error"], v["worst_error"]
                lines.append(f"| {r['planner']} | {v['planner']} | {100 * me['mean_difference']:+.3f} "
                             f"({_ci(me['mean_difference_ci95'])}) | {100 * me['better_fraction']:.0f} % | "
                             f"{format_p(me['wilcoxon_p'])} | {100 * we['mean_difference']:+.3f} "
                             f"({_ci(we['mean_difference_ci95'])}) | {100 * we['better_fraction']:.0f} % | "
                             f"{format_p(we['wilcoxon_p'])} |")
        lines.append("")
    lines += ["Errors over the frames after the warm-up: mean over targets, and the worst target per frame; averaged "
              "over runs with 95 % Student-t intervals over the per-run values. Trace and range (the camera's distance "
              "to the targets) over the same frames. FOV viol.: target-frames outside the "
              "true field of view (runs with any). Δ vs ref.: the paired per-run difference from the reference planner "
              "(same truths and starts), negative = better; better in: the runs in which the planner's "
              "mean error is lower; Wilcoxon: two-sided signed-rank test of the differences, Holm-adjusted over the "
              "scenario's planners in brackets. plan / frame ms: the planner's time per frame (plan and realize) and "
              "the whole frame's (observe, filter, plan), measurements of this machine: the only entries that differ "
              "between two runs of the study.", ""]
    return "\n".join(lines)


def _runs_text(board: dict) -> str:
    runs = board["runs"]
    text = f"{runs} runs per planner" if runs else "each scenario's runs per planner"
    if board["frames"]:
        text += f", {board['frames']} frames per run"
    if board["angular_speed_factor"]:
        text += (f"; rotation limit {board['angular_speed_factor']:g} × camera speed / start radius "
                 "(rad/s) in every scenario")
    return text


CSV_HEAD = ("scenario", "rank", "planner", "kind", "objective", "reference", "runs", "mean_error_m",
            "mean_error_ci95_low_m", "mean_error_ci95_high_m", "worst_error_m", "worst_error_ci95_low_m",
            "worst_error_ci95_high_m", "mean_trace_m2", "mean_range_m", "fov_violations", "runs_with_violations",
            "mean_turn_per_frame_deg", "max_turn_per_frame_deg", "mean_path_per_frame_m", "max_path_per_frame_m",
            "plan_ms_per_frame", "frame_ms_per_frame", *[f"{k}_{c}" for k in ("mean_error", "worst_error") for c in
                                                         ("difference_m", "difference_ci95_low_m", "difference_ci95_high_m",
                                                          "hodges_lehmann_m", "better_fraction", "wilcoxon_p",
                                                          "wilcoxon_p_holm")],
            "pair_with", *[f"pair_{k}_{c}" for k in ("mean_error", "worst_error") for c in
                           ("difference_m", "difference_ci95_low_m", "difference_ci95_high_m", "hodges_lehmann_m",
                            "better_fraction", "wilcoxon_p")])


def to_csv(board: dict) -> str:
    """One line per (scenario, planner), SI units."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CSV_HEAD)

    def c(v):
        return "" if v is None else (repr(v) if isinstance(v, float) else v)

    def cmp(v, holm_too=True):
        v = v or {}
        ci = v.get("mean_difference_ci95") or (None, None)
        out = [c(v.get("mean_difference")), c(ci[0]), c(ci[1]), c(v.get("hodges_lehmann")), c(v.get("better_fraction")),
               c(v.get("wilcoxon_p"))]
        return out + ([c(v.get("wilcoxon_p_holm"))] if holm_too else [])

    for name, s in board["scenarios"].items():
        for r in s["rows"]:
            v = r["vs_reference"] or {}
            pv = r.get("vs_pair") or {}
            ci, wci = r["mean_error_ci95_m"] or (None, None), r["worst_error_ci95_m"] or (None, None)
            w.writerow([name, r["rank"], r["planner"], r["kind"], c(r["objective"]), r["reference"], r["runs"],
                        c(r["mean_error_m"]), c(ci[0]), c(ci[1]), c(r["worst_error_m"]), c(wci[0]), c(wci[1]),
                        c(r["mean_trace_m2"]), c(r["mean_range_m"]), r["fov_violations"], r["runs_with_violations"],
                        c(r["mean_turn_per_frame_deg"]), c(r["max_turn_per_frame_deg"]), c(r["mean_path_per_frame_m"]),
                        c(r["max_path_per_frame_m"]), c(r["plan_ms_per_frame"]), c(r["frame_ms_per_frame"]),
                        *cmp(v.get("mean_error")), *cmp(v.get("worst_error")), c(pv.get("planner")),
                        *cmp(pv.get("mean_error"), False), *cmp(pv.get("worst_error"), False)])
    return buf.getvalue()


def write_leaderboard(board: dict, out_dir, figures: bool = True) -> list[Path]:
    """``leaderboard.json`` (the curves in ``curves.json``), ``leaderboard.csv``, ``leaderboard.md``
    and, with ``figures``, :func:`mnbv_opt.viz.comparison.write_comparison_figures`, atomically."""
    out = Path(out_dir)
    paths = []
    if figures:
        from mnbv_opt.viz.comparison import write_comparison_figures

        paths += write_comparison_figures(board, out)
    table = {k: v for k, v in board.items() if k != "curves"}
    paths.append(store.atomic_text(out / "curves.json", json.dumps(board["curves"]) + "\n"))
    paths.append(store.atomic_text(out / "leaderboard.csv", to_csv(board)))
    paths.append(store.atomic_text(out / "leaderboard.md", to_markdown(board)))
    table["files"] = sorted(p.name for p in paths) + [LEADERBOARD]
    paths.append(store.atomic_text(out / LEADERBOARD, json.dumps(table, indent=2) + "\n"))
    return paths


def load_leaderboard(out_dir) -> dict:
    """A written leaderboard with its curves (``leaderboard.json`` and ``curves.json``)."""
    out = Path(out_dir)
    board = json.loads((out / LEADERBOARD).read_text())
    board["curves"] = json.loads((out / "curves.json").read_text())
    return board


__all__ = ["leaderboard", "run_metrics", "paired", "holm", "deterministic_part", "to_markdown", "to_csv",
           "write_leaderboard", "load_leaderboard", "format_p", "LEADERBOARD"]
