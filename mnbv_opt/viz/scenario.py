"""The targets' true trajectories of a scenario, the figures of ``docs/scenarios.md``.

:func:`fig_trajectories` draws one scenario's paths over a run: a 3-D view, the front (x-z, seen
from −y) and top (x-y) projections, and x against time, where a back-and-forth motion and two groups
crossing show as curves that swap order. ``python -m mnbv_opt.viz.scenario NAMES --out DIR`` (NAMES:
bundled scenarios or scenario files) writes ``DIR/<name>.png`` and ``.pdf`` for each (:func:`main`).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from mnbv_opt.viz.style import equal_axes_3d, new_figure, save_figure, target_color

#: colours of labelled target groups, in the order the groups first appear in the file
GROUP_COLORS = ("tab:blue", "tab:red", "tab:green", "tab:purple", "tab:brown")
#: at most this many targets get one legend entry each; more are told apart by colour only
LEGEND_TARGETS = 6


def _colors(scn) -> tuple[list, list]:
    """One colour per target and the legend's ``(colour, label)`` entries: by group when the file
    labels two or more groups, else the rings' colours for up to five targets and matplotlib's
    ``tab20`` map for more."""
    from matplotlib import colormaps

    groups = list(dict.fromkeys(p.group for p in scn.targets))
    if len(groups) >= 2:
        col = {g: GROUP_COLORS[i % len(GROUP_COLORS)] for i, g in enumerate(groups)}
        counts = {g: sum(p.group == g for p in scn.targets) for g in groups}
        entries = [(col[g], f"group {g or '(none)'} ({counts[g]} targets)") for g in groups]
        return [col[p.group] for p in scn.targets], entries
    if scn.n <= len(GROUP_COLORS):
        colors = [target_color(i) for i in range(scn.n)]
    else:
        cmap = colormaps["tab20"]
        colors = [cmap(i % 20) for i in range(scn.n)]
    entries = [(c, f"target {i}") for i, c in enumerate(colors)] if scn.n <= LEGEND_TARGETS else []
    return colors, entries


def first_crossing(scn, frames: int | None = None) -> int | None:
    """The first frame at which the x order of the centroids of the file's first two target groups
    has swapped since frame 0 (None without two groups or without a swap)."""
    groups = list(dict.fromkeys(p.group for p in scn.targets))
    if len(groups) < 2:
        return None
    X = scn.truth(frames)
    a, b = ([i for i, p in enumerate(scn.targets) if p.group == g] for g in groups[:2])
    side = np.sign(X[:, a, 0].mean(axis=1) - X[:, b, 0].mean(axis=1))
    k = np.flatnonzero(side != side[0])
    return int(k[0]) if k.size else None


def fig_trajectories(scn, path=None, frames: int | None = None, title: str | None = None, at: int | None = ...):
    """The true paths of every target of ``scn`` over ``frames`` frames (default the run's).

    Four panels: 3-D; the front view x-z (seen from −y); the top view x-y; x against time. Each path
    starts at a dot (t = 0) and ends at a square; colours by group when the file labels groups,
    else one per target (legend entries for up to :data:`LEGEND_TARGETS` targets). ``at``: a frame
    whose positions are marked ✕ (default: for two groups the :func:`first_crossing`, else none;
    None: none). Axes in metres and seconds, equal scales in the views. Saved by
    :func:`~mnbv_opt.viz.style.save_figure` when ``path`` is given; returns the figure.
    """
    from matplotlib.lines import Line2D
    from matplotlib.ticker import MaxNLocator

    t = scn.times(frames)
    X = scn.truth(frames)  # (F, n, 3)
    colors, entries = _colors(scn)
    if at is ...:
        at = first_crossing(scn, frames)
    fig = new_figure((10.0, 8.6))
    gs = fig.add_gridspec(2, 2)
    ax3 = fig.add_subplot(gs[0, 0], projection="3d")
    front, top, xt = fig.add_subplot(gs[0, 1]), fig.add_subplot(gs[1, 0]), fig.add_subplot(gs[1, 1])
    lw = 1.2 if scn.n <= 10 else 0.9
    for i in range(scn.n):
        c = colors[i]
        for ax, dims in ((ax3, (0, 1, 2)), (front, (0, 2)), (top, (0, 1))):
            ax.plot(*X[:, i, dims].T, color=c, lw=lw, alpha=0.9)
            ax.scatter(*X[0, i, dims], color=c, marker="o", s=44, edgecolor="k", lw=0.5, zorder=5)
            ax.scatter(*X[-1, i, dims], color=c, marker="s", s=12, edgecolor="k", lw=0.5, zorder=6)
            if at is not None:
                ax.scatter(*X[at, i, dims], color=c, marker="X", s=40, edgecolor="k", lw=0.5, zorder=6)
        xt.plot(t, X[:, i, 0], color=c, lw=lw, alpha=0.9)
        if at is not None:
            xt.scatter(t[at], X[at, i, 0], color=c, marker="X", s=40, edgecolor="k", lw=0.5, zorder=6)
    equal_axes_3d(ax3, X.reshape(-1, 3))
    for axis in (ax3.xaxis, ax3.yaxis, ax3.zaxis):
        axis.set_major_locator(MaxNLocator(5))
    ax3.set_xlabel("x (m)")
    ax3.set_ylabel("y (m)")
    ax3.set_zlabel("z (m)")
    ax3.set_title("3-D")
    for ax, (a, b), name in ((front, ("x", "z"), "front view (seen from −y)"), (top, ("x", "y"), "top view")):
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel(f"{a} (m)")
        ax.set_ylabel(f"{b} (m)")
        ax.set_title(name)
        ax.grid(alpha=0.3)
    xt.set_xlabel("time (s)")
    xt.set_ylabel("x (m)")
    xt.set_title("x against time")
    xt.grid(alpha=0.3)
    if scn.warmup > 0:
        xt.axvspan(0.0, scn.warmup, color="0.85", alpha=0.6, lw=0)
    handles = [Line2D([], [], color=c, lw=1.6, label=lab) for c, lab in entries]
    handles += [
        Line2D([], [], color="0.5", marker="o", ls="", markeredgecolor="k", label="start (t = 0)"),
        Line2D([], [], color="0.5", marker="s", ls="", markersize=4.5, markeredgecolor="k",
               label=f"end (t = {t[-1]:.2f} s)"),
    ]
    if at is not None:
        handles.append(Line2D([], [], color="0.5", marker="X", ls="", markeredgecolor="k",
                              label=f"at t = {t[at]:.2f} s" + (" (groups cross)" if at == first_crossing(scn, frames) else "")))
    if scn.warmup > 0:
        from matplotlib.patches import Patch

        handles.append(Patch(color="0.85", alpha=0.6, label=f"warm-up ({scn.warmup:.2f} s)"))
    if not entries:
        handles.insert(0, Line2D([], [], color="0.5", lw=1.2, label=f"{scn.n} targets, one colour each"))
    fig.legend(handles=handles, loc="outside lower center", ncol=min(len(handles), 4), fontsize=8.5, frameon=False)
    fig.suptitle(title or f"{scn.name}: {scn.n} targets, {len(t)} frames at {scn.fps:g} fps", fontsize=11)
    return save_figure(fig, path)


def main(argv=None) -> int:
    """The command ``python -m mnbv_opt.viz.scenario NAMES [--out DIR]``: one figure per scenario
    (NAMES: bundled scenario names or scenario files); returns the exit code (2 on bad input)."""
    from mnbv_opt.errors import InputError
    from mnbv_opt.sim.scenarios import resolve_scenario

    p = argparse.ArgumentParser(prog="python -m mnbv_opt.viz.scenario", description=__doc__.splitlines()[0])
    p.add_argument("scenarios", nargs="+", help="bundled scenario names or scenario files")
    p.add_argument("--out", default="docs/figures/scenarios", help="folder of the figures (default: %(default)s)")
    a = p.parse_args(argv)
    try:
        for name in a.scenarios:
            scn = resolve_scenario(name)
            out = Path(a.out) / f"{scn.name}.png"
            fig_trajectories(scn, out)
            print(out)
    except InputError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
