"""Figures of a planner comparison (:mod:`mnbv_opt.sim.comparison`), drawn from its leaderboard
(:func:`mnbv_opt.sim.leaderboard.load_leaderboard`) alone, so a notebook redraws them from the
saved files:

- :func:`fig_error_time`: per scenario, the run-averaged mean error over time of every planner with
  its 95 % band (left) and the worst target's (right);
- :func:`fig_bars`: per scenario, the mean and worst-target error of every planner after the
  warm-up with their 95 % intervals, sorted as the leaderboard; planners that lost targets marked.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mnbv_opt.viz.style import new_figure, plain_log_axis, save_figure, written

#: the paper's planner in the study's colours: its realizations as elsewhere (flow orange, NLP purple)
KIND_COLORS = {"static": "0.45", "orbit": "tab:green", "approach": "darkgoldenrod", "random": "tab:pink",
               "independent": "tab:cyan", "isotropic": "tab:olive", "direct": "tab:red", "horizon": "tab:blue"}
#: the paper's planner: its realization's colour (:mod:`mnbv_opt.viz.style`), darker for the centroid objective
MNBV_COLORS = {("flow", "supremum"): "tab:orange", ("flow", "centroid"): "#b35400",
               ("nlp", "supremum"): "tab:purple", ("nlp", "centroid"): "#4b1f73"}
PALETTE = ("tab:orange", "tab:purple", "tab:red", "tab:blue", "tab:gray", "gold", "navy", "teal", "maroon")


def planner_colors(board: dict) -> dict:
    """A colour per planner label, stable across scenarios and figures: the paper's planner in the
    palette's order, a baseline by its kind (a second one of a kind gets the next palette colour)."""
    out, used, k = {}, set(), 0
    for p in board["planners"]:
        t = p.get("table") or {}
        col = KIND_COLORS.get(p["kind"]) if p["kind"] != "mnbv" else \
            MNBV_COLORS.get((t.get("realization", "flow"), t.get("objective", "supremum")))
        while col is None or col in used:  # the next palette colour no planner has yet (any, once all are)
            col = PALETTE[k % len(PALETTE)]
            k += 1
            if k > len(PALETTE) and col in used:
                break
        used.add(col)
        out[p["label"]] = col
    return out


def _styles(board: dict) -> dict:
    """A line style per label: solid for the paper's planner, dashed for baselines."""
    return {p["label"]: ("-" if p["kind"] == "mnbv" else "--") for p in board["planners"]}


def fig_error_time(board: dict, scenario: str, path=None):
    """(a) run-averaged mean target error and (b) worst-target error over time of every planner in
    one scenario, (a) with the 95 % t-band over runs; the warm-up shaded; logarithmic errors (a
    baseline that loses targets is orders of magnitude off)."""
    cur = board["curves"][scenario]
    t = np.asarray(cur["time_s"])
    s = board["scenarios"][scenario]
    colors, styles = planner_colors(board), _styles(board)
    fig = new_figure((11.5, 4.4))
    ax1, ax2 = fig.subplots(1, 2, sharex=True)
    order = [r["planner"] for r in s["rows"]]
    for lab in order:
        c = cur["planners"][lab]
        col, ls = colors[lab], styles[lab]
        ax1.plot(t, 100 * np.asarray(c["mean_m"]), color=col, ls=ls, lw=1.4, label=lab)
        mean = 100 * np.asarray(c["mean_m"])
        # (a log axis: a band reaching below a tenth of the mean, a few runs' spread, is drawn to there)
        ax1.fill_between(t, np.maximum(100 * np.asarray(c["low_m"]), 0.1 * mean), 100 * np.asarray(c["high_m"]),
                         color=col, alpha=0.15, lw=0)
        ax2.plot(t, 100 * np.asarray(c["worst_m"]), color=col, ls=ls, lw=1.4, label=lab)
    for ax, what in ((ax1, "mean target error (cm)"), (ax2, "worst-target error (cm)")):
        ax.axvspan(0, s["warmup_s"], color="0.9", zorder=0, label="warm-up")
        ax.set_xlabel("time (s)")
        ax.set_ylabel(what)
        ax.set_yscale("log")
        plain_log_axis(ax)
        ax.grid(alpha=0.3, which="both")
        ax.set_xlim(t[0], t[-1])
    ax1.set_title("(a) mean over targets, 95 % band over runs", fontsize=10)
    ax2.set_title("(b) worst target per frame, mean over runs", fontsize=10)
    ax2.legend(fontsize=7.5, loc="upper right", ncol=2)
    fig.suptitle(f"{board['study']}: {scenario} ({s['targets']} targets, {s['rows'][0]['runs']} runs)", fontsize=11)
    return save_figure(fig, path)


def fig_bars(board: dict, path=None):
    """Mean (solid) and worst-target (hatched) error after the warm-up per planner and scenario, with
    95 % intervals; the reference's mean as a dotted line; a planner with field-of-view violations
    carries their count."""
    colors = planner_colors(board)
    names = list(board["scenarios"])
    cols = min(len(names), 2)
    nrows = -(-len(names) // cols)
    fig = new_figure((5.4 * cols + 0.6, 4.2 * nrows + 0.5))
    axes = fig.subplots(nrows, cols, squeeze=False).ravel()
    for ax in axes[len(names):]:
        ax.set_visible(False)
    for ax, name in zip(axes, names, strict=False):
        rows = board["scenarios"][name]["rows"]
        y = np.arange(len(rows))
        for i, r in enumerate(rows):
            col = colors[r["planner"]]
            for off, key, hatch in ((-0.19, "mean_error", None), (0.19, "worst_error", "///")):
                v, ci = r[f"{key}_m"], r[f"{key}_ci95_m"]
                err = None if ci is None else [[100 * (v - ci[0])], [100 * (ci[1] - v)]]
                ax.barh(i + off, 100 * v, height=0.36, color=col, alpha=0.85 if hatch is None else 0.35,
                        hatch=hatch, edgecolor=col, xerr=err, capsize=2, error_kw={"lw": 0.8})
            if r["fov_violations"]:
                right = max(r["worst_error_m"], (r["worst_error_ci95_m"] or [0, 0])[1])
                ax.text(100 * right, i + 0.19, f"  {r['fov_violations']} FOV viol.", va="center", fontsize=7,
                        color="tab:red")
            if r["reference"]:
                ax.axvline(100 * r["mean_error_m"], color="k", ls=":", lw=0.9)
        ax.set_yticks(y, [r["planner"] + (" (ref.)" if r["reference"] else "") for r in rows], fontsize=8)
        ax.invert_yaxis()
        ax.set_xscale("log")
        plain_log_axis(ax, "x")
        ax.set_xlabel("error after the warm-up (cm)")
        ax.grid(alpha=0.3, axis="x", which="both")
        ax.set_title(f"{name} ({board['scenarios'][name]['targets']} targets)", fontsize=10)
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    handles = [Patch(facecolor="0.4", alpha=0.85, label="mean over targets"),
               Patch(facecolor="0.4", alpha=0.35, hatch="///", label="worst target"),
               Line2D([], [], color="k", ls=":", label="reference's mean")]
    fig.legend(handles=handles, loc="lower center", ncol=3, fontsize=8, bbox_to_anchor=(0.5, -0.01))
    fig.suptitle(f"{board['study']}: error after the warm-up, means over runs with 95 % intervals", fontsize=11)
    fig.get_layout_engine().set(rect=(0, 0.05, 1, 0.95))
    return save_figure(fig, path)


def write_comparison_figures(board: dict, out_dir) -> list[Path]:
    """``fig_bars.png`` and ``fig_error_time_<scenario>.png`` (each with a PDF) into ``out_dir``."""
    out = Path(out_dir)
    fig_bars(board, out / "fig_bars.png")
    paths = written(out / "fig_bars.png")
    from mnbv_opt.sim.comparison import folder_name

    for name in board["scenarios"]:
        fig_error_time(board, name, out / f"fig_error_time_{folder_name(name)}.png")
        paths += written(out / f"fig_error_time_{folder_name(name)}.png")
    return paths


__all__ = ["fig_error_time", "fig_bars", "write_comparison_figures", "planner_colors"]
