"""Facts of the simulation scenarios computed from the loaded files: the numbers of ``docs/scenarios.md``.

Pure functions of a loaded :class:`~mnbv_opt.sim.scenarios.Scenario`, and the Markdown tables of the
report kinds that write them into the docs (:func:`render`, called by
:func:`mnbv_opt.sim.report.render`; NAME is a bundled scenario or a scenario file, a path relative to
the repository's root):

``scenario-layout NAME ...``
    the targets' extent over the run, the path centre farthest from the others' and the closest
    pair over the run (:func:`layout_facts`).
``scenario-run NAME ...``
    the run's length, frames, warm-up and the camera's travel per frame (:func:`run_facts`).
``scenario-starts NAME ...``
    the start-radius rule: the worst slack from the start sphere and from one step closer in
    (:func:`worst_start_slack`, :func:`start_facts`), and the allowance's terms.
``scenario-noise NAME ...``
    the process noise q and the bounds on the targets' speed, acceleration and jerk
    (:func:`motion_bounds`).
``swarm-facts NAME``
    the statistics of a ``[swarm]``'s paths (:func:`swarm_facts`).
``crossing-facts NAME``
    two groups crossing each other: their shapes, meetings, the set's width (:func:`crossing_facts`).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from mnbv_opt.errors import InputError

#: the start-radius rule (ours): the start sphere's radius is the smallest multiple of
#: :data:`RADIUS_STEP` (m) from which every point of the sphere sees every target at t = 0 with at least
#: :data:`START_ALLOWANCE` (m) to spare
START_ALLOWANCE = 0.2
RADIUS_STEP = 0.5
#: the allowance's reason: this many standard deviations of the first range measurement of a target
#: straight ahead at the start radius (with the paper's pixel noise, :data:`PAPER_PIXEL_SIGMA`), plus
#: one frame of the fastest target's motion
ALLOWANCE_SIGMAS = 4.0
PAPER_PIXEL_SIGMA = 1.0
#: the worst slack's search: a Fibonacci lattice of this many points of the sphere, then Nelder-Mead
#: from the worst :data:`REFINE_FROM` of the lattice's local minima
SPHERE_POINTS = 200
REFINE_FROM = 3
#: two targets "come near" each other when closer than this (m) at some frame (:func:`swarm_facts`)
NEAR = 0.10


# ============================================================================================ helpers
def pair_distances(X: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(d, i, j)``: the distances ``d`` (F, P) between targets i < j at every frame of positions X
    (F, n, 3), P = n (n - 1) / 2 pairs, with the pairs' indices ``i``, ``j`` (P,)."""
    i, j = np.triu_indices(X.shape[1], 1)
    return np.linalg.norm(X[:, i] - X[:, j], axis=-1), i, j


def mean_speeds(scn, frames: int | None = None) -> np.ndarray:
    """Each target's mean speed over the run (m/s): its path length over the frames (the sum of the
    straight steps between them) divided by the time from the first frame to the last, (n,)."""
    X, t = scn.truth(frames), scn.times(frames)
    return np.linalg.norm(np.diff(X, axis=0), axis=-1).sum(axis=0) / (t[-1] - t[0])


def motion_bounds(scn) -> dict:
    """Per target the bounds on speed, acceleration and jerk (m/s, m/s², m/s³) of its path
    (:attr:`~mnbv_opt.sim.paths.TargetPath.max_speed`, ``max_acceleration``, ``max_jerk``),
    arrays (n,), and the path kinds present."""
    return {
        "speed": np.array([p.max_speed for p in scn.targets]),
        "acceleration": np.array([p.max_acceleration for p in scn.targets]),
        "jerk": np.array([p.max_jerk for p in scn.targets]),
        "kinds": tuple(dict.fromkeys(p.kind for p in scn.targets)),
    }


def slowest_periods(scn) -> np.ndarray:
    """Each target's period of its slowest moving axis, ``1 / min_j f_j`` over the axes with
    ``a_j f_j > 0`` (s; "sines" paths, inf for a target that does not move), (n,)."""
    out = []
    for p in scn.targets:
        if p.kind != "sines":
            raise InputError(f"{scn.name}: target kind {p.kind!r} has no axis frequencies (sines paths only)")
        f = p.frequency[(p.frequency > 0) & (p.amplitude > 0)]
        out.append(1.0 / f.min() if f.size else math.inf)
    return np.array(out)


# ============================================================================================= starts
def start_slack(scn, u, radius: float | None = None, X0: np.ndarray | None = None) -> float:
    """The start rule's slack (m) from the point ``start_center + radius u / |u|`` of the start sphere
    (default radius: the file's): the smallest signed slack of (14) of the targets at t = 0 seen from
    there, looking at their centroid (:func:`mnbv_opt.sim.loop.start_view`, the loop's own rule)."""
    from mnbv_opt.sim.loop import start_view

    X0 = scn.truth(1)[0] if X0 is None else X0
    radius = scn.start_radius if radius is None else radius
    u = np.asarray(u, float)
    return start_view(scn, scn.start_center + radius * u / np.linalg.norm(u), X0)[1]


def worst_start_slack(scn, radius: float | None = None, points: int = SPHERE_POINTS,
                      refine: int = REFINE_FROM) -> tuple[float, np.ndarray]:
    """The smallest :func:`start_slack` over the start sphere of ``radius`` (default the file's) and a
    camera position where it is attained, ``(slack, r)``.

    The slack is evaluated on a Fibonacci lattice of ``points`` directions
    (:func:`~mnbv_opt.geometry.fibonacci_sphere`); from each of the ``refine`` worst lattice points that
    are no worse than their six nearest neighbours, Nelder-Mead (scipy) minimizes it over the sphere
    in a tangent chart, to 1e-6 rad. The slack is the minimum of smooth functions of the direction, so
    its local minima are smooth ones and the refined value is the basin's minimum; the lattice's
    spacing, about ``sqrt(4π / points)`` rad (0.25 for 200 points), is below the width of the bundled
    scenarios' basins (100 points already give the same minima to 1e-7 m).
    """
    from scipy.optimize import minimize

    from mnbv_opt.geometry import fibonacci_sphere

    X0 = scn.truth(1)[0]
    radius = scn.start_radius if radius is None else float(radius)
    U = fibonacci_sphere(int(points))
    v = np.array([start_slack(scn, u, radius, X0) for u in U])
    near = np.argsort(-(U @ U.T), axis=1)[:, 1:7]
    local = np.flatnonzero(v <= v[near].min(axis=1))
    step = math.sqrt(4.0 * math.pi / len(U))
    best, where = math.inf, None
    for k in local[np.argsort(v[local])][: max(int(refine), 1)]:
        u0 = U[k]
        e1 = np.cross(u0, [1.0, 0.0, 0.0] if abs(u0[0]) < 0.9 else [0.0, 1.0, 0.0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(u0, e1)

        def chart(ab, u0=u0, e1=e1, e2=e2):
            u = u0 + ab[0] * e1 + ab[1] * e2
            return u / np.linalg.norm(u)

        res = minimize(lambda ab, chart=chart: start_slack(scn, chart(ab), radius, X0), np.zeros(2),
                       method="Nelder-Mead",
                       options={"xatol": 1e-6, "fatol": 1e-9, "initial_simplex": [[0, 0], [step, 0], [0, step]]})
        for u in (chart(res.x), u0):
            s = start_slack(scn, u, radius, X0)
            if s < best:
                best, where = s, scn.start_center + radius * u
    return float(best), where


def range_sigma(camera, distance: float, pixel_sigma: float | None = None) -> float:
    """The standard deviation (m) of the range of a target straight ahead at ``distance`` from the
    camera, by the observation covariance (9) (:meth:`~mnbv_opt.model.camera.StereoCamera.covariance`),
    with the camera's pixel noise or ``pixel_sigma``."""
    import dataclasses

    cam = camera if pixel_sigma is None else dataclasses.replace(camera, pixel_sigma=float(pixel_sigma))
    return float(math.sqrt(cam.covariance(np.array([0.0, 0.0, float(distance)]))[2, 2]))


def start_facts(scn) -> dict:
    """The start-radius rule on ``scn``: the worst slack at the file's radius (and where, ``r``) and one
    :data:`RADIUS_STEP` closer in, whether the radius is the rule's, and the allowance's terms
    (:data:`ALLOWANCE_SIGMAS` standard deviations of the range at the radius, :func:`range_sigma`, with
    the paper's pixel noise and with the file's, and one frame of the fastest target's motion)."""
    here, where = worst_start_slack(scn)
    closer_radius = scn.start_radius - RADIUS_STEP
    closer = worst_start_slack(scn, closer_radius)[0] if closer_radius > 0 else None
    frame = float(motion_bounds(scn)["speed"].max()) / scn.fps
    return {
        "radius": scn.start_radius,
        "worst": here,
        "where": where,
        "closer_radius": closer_radius,
        "worst_closer": closer,
        "rule_holds": here >= START_ALLOWANCE and (closer is None or closer < START_ALLOWANCE),
        "frame_motion": frame,
        "allowance_paper": ALLOWANCE_SIGMAS * range_sigma(scn.camera, scn.start_radius, PAPER_PIXEL_SIGMA) + frame,
        "allowance_file": ALLOWANCE_SIGMAS * range_sigma(scn.camera, scn.start_radius) + frame,
    }


# ============================================================================================= layout
def layout_facts(scn) -> dict:
    """The targets' extent over the run's frames (x, y, z widths, m), the path centre farthest from
    the mean of the other paths' centres (its index and distance, m; None for one target) and the
    closest pair over the run's frames (m; None for one target)."""
    X = scn.truth()
    pts = X.reshape(-1, 3)
    C = np.array([p.center for p in scn.targets])
    out = {"targets": scn.n, "extent": pts.max(axis=0) - pts.min(axis=0), "farthest": None, "farthest_distance": None,
           "closest": None}
    if scn.n >= 2:
        others = (C.sum(axis=0) - C) / (scn.n - 1)
        d = np.linalg.norm(C - others, axis=1)
        out["farthest"], out["farthest_distance"] = int(np.argmax(d)), float(d.max())
        out["closest"] = float(pair_distances(X)[0].min())
    return out


def run_facts(scn) -> dict:
    """The run: its length and warm-up (s), frames and warm-up frames, the camera's travel per frame (m)."""
    return {"duration": scn.duration, "frames": scn.frames, "warmup": scn.warmup, "warmup_frames": scn.warmup_frames,
            "travel": scn.max_travel}


# ============================================================================================== swarm
def swarm_table_of(scn) -> dict:
    """The ``[swarm]`` table of the file ``scn`` was loaded from, with its overrides applied (the keys
    were checked when the scenario was loaded)."""
    from mnbv_opt.io.tomlfile import apply_overrides, load_toml

    data = load_toml(scn.source)
    if scn.overrides:
        data = apply_overrides(data, scn.overrides)
    if "swarm" not in data:
        raise InputError(f"{scn.source}: no [swarm] table")
    return data["swarm"]


def swarm_facts(scn, near: float = NEAR) -> dict:
    """The statistics of the swarm's paths (the targets of group ``"swarm"``, which a ``[swarm]``
    table expands into): per target (arrays (n,)) the amplitudes per axis, the frequencies (n, 3), the
    slowest axis' period and the periods it completes per run, the bounds on speed, acceleration and
    jerk, the mean speed over the run (:func:`mean_speeds`); of the pairs the closest at t = 0 and over
    the run's frames, and how many come within ``near`` (m) at some frame; of the box, the mean
    spacing ``(volume / count)^(1/3)`` (m) next to the table's ``min_separation``."""
    idx = [i for i, p in enumerate(scn.targets) if p.group == "swarm"]
    if not idx:
        raise InputError(f"{scn.name}: no swarm targets (a [swarm] table's, group \"swarm\")")
    paths = [scn.targets[i] for i in idx]
    X = scn.truth()[:, idx]
    d, _, _ = pair_distances(X)
    b = motion_bounds(scn)
    table = swarm_table_of(scn)
    h = np.asarray(table["half_widths"], float)
    count = int(table["count"])
    periods = slowest_periods(scn)[idx]
    return {
        "count": len(idx),
        "amplitude": np.array([p.amplitude for p in paths]),
        "frequency": np.array([p.frequency for p in paths]),
        "slowest_period": periods,
        "periods_per_run": scn.duration / periods,
        "speed": b["speed"][idx],
        "mean_speed": mean_speeds(scn)[idx],
        "acceleration": b["acceleration"][idx],
        "jerk": b["jerk"][idx],
        "closest_start": float(d[0].min()) if d.size else None,
        "closest": float(d.min()) if d.size else None,
        "near": float(near),
        "near_pairs": int(np.count_nonzero(d.min(axis=0) < near)) if d.size else 0,
        "pairs": d.shape[1],
        "spacing": float((np.prod(2.0 * h) / count) ** (1.0 / 3.0)),
        "min_separation": float(table["min_separation"]),
    }


# =========================================================================================== crossing
def _groups(scn) -> tuple[list, list, tuple]:
    names = list(dict.fromkeys(p.group for p in scn.targets if p.group))
    if len(names) < 2:
        raise InputError(f"{scn.name}: needs two labelled target groups, has {len(names)}")
    a, b = ([i for i, p in enumerate(scn.targets) if p.group == g] for g in names[:2])
    return a, b, tuple(names[:2])


def meeting_times(scn) -> np.ndarray:
    """The times (s) within the run at which the first two groups' centroids have the same x: the
    sign changes of their difference between frames, each refined by Brent's method on the paths."""
    from scipy.optimize import brentq

    a, b, _ = _groups(scn)

    def gap(t):
        x = np.array([p.positions([t])[0, 0] for p in scn.targets])
        return float(x[a].mean() - x[b].mean())

    t = scn.times()
    g = np.array([gap(tk) for tk in t])
    out = []
    for k in range(len(t) - 1):
        if g[k] == 0.0:
            out.append(t[k])
        elif g[k] * g[k + 1] < 0:
            out.append(brentq(gap, t[k], t[k + 1], xtol=1e-12))
    if g[-1] == 0.0:
        out.append(t[-1])
    return np.array(out)


def crossing_facts(scn) -> dict:
    """Two groups crossing each other (the file's first two group labels): each group's width in x,
    height in z and plane (mean y) at t = 0 (m); the gap between the groups in x at t = 0 (m); the
    meetings (:func:`meeting_times`); the set's width in x at t = 0 and its largest and smallest over the
    run's frames and the meetings (m); the largest distance of all targets' centroid from the start centre (m); the
    periods of the slowest axis per run; the largest speed, acceleration and jerk; the closest pair
    in 3-D over the frames and the meetings (m)."""
    a, b, names = _groups(scn)
    meet = meeting_times(scn)
    t = np.concatenate([scn.times(), meet])
    X = np.stack([p.positions(t) for p in scn.targets], axis=1)  # (T, n, 3)
    X0 = X[0]
    width = X[:, :, 0].max(axis=1) - X[:, :, 0].min(axis=1)
    shape = {g: {"width": float(np.ptp(X0[idx, 0])), "height": float(np.ptp(X0[idx, 2])),
                 "plane": float(X0[idx, 1].mean())} for g, idx in zip(names, (a, b), strict=True)}
    bnd = motion_bounds(scn)
    return {
        "groups": names,
        "sizes": (len(a), len(b)),
        "shape": shape,
        "start_gap": float(max(X0[a, 0].min() - X0[b, 0].max(), X0[b, 0].min() - X0[a, 0].max())),
        "meetings": meet,
        "width_start": float(width[0]),
        "width_max": float(width.max()),
        "width_min": float(width.min()),
        "centroid_drift": float(np.linalg.norm(X.mean(axis=1) - scn.start_center, axis=1).max()),
        "periods_per_run": scn.duration / slowest_periods(scn),
        "speed": float(bnd["speed"].max()),
        "acceleration": float(bnd["acceleration"].max()),
        "jerk": float(bnd["jerk"].max()),
        "closest": float(pair_distances(X)[0].min()),
    }


# ========================================================================================== Markdown
def _f(v, nd=2) -> str:
    return "–" if v is None else f"{v:.{nd}f}"


def _span(v, nd=2) -> str:
    """``lo–hi`` of an array (one value when they agree at ``nd`` decimals)."""
    lo, hi = _f(float(np.min(v)), nd), _f(float(np.max(v)), nd)
    return lo if lo == hi else f"{lo}–{hi}"


def _table(head, rows) -> str:
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


def layout_table(scns) -> str:
    """The ``scenario-layout`` block."""
    rows = []
    for s in scns:
        f = layout_facts(s)
        far = "–" if f["farthest"] is None else f"{f['farthest_distance']:.2f} (target {f['farthest']})"
        extent = " × ".join(f"{v:.2f}" for v in f["extent"])
        rows.append([f"`{s.name}`", f["targets"], extent, far, _f(f["closest"], 3)])
    return _table(["scenario", "targets", "extent over the run, x × y × z (m)",
                   "path centre farthest from the others' mean (m)", "closest pair over the run (m)"], rows)


def run_table(scns) -> str:
    """The ``scenario-run`` block."""
    rows = []
    for s in scns:
        f = run_facts(s)
        rows.append([f"`{s.name}`", f"{f['duration']:.3f}", f["frames"], f"{f['warmup']:.3f}", f["warmup_frames"],
                     f"{100 * f['travel']:.2f}"])
    return _table(["scenario", "run (s)", "frames", "warm-up (s)", "warm-up frames", "camera travel per frame (cm)"],
                  rows)


def starts_table(scns) -> str:
    """The ``scenario-starts`` block."""
    rows = []
    for s in scns:
        f = start_facts(s)
        c = f["worst_closer"]
        note = ("" if c is None else " (a target outside the view)" if c < 0
                else f" (inside, but less than {START_ALLOWANCE:g} m)" if c < START_ALLOWANCE
                else " (enough: not the rule's radius)")
        rows.append([f"`{s.name}`", f"{f['radius']:g} m", f"{f['worst']:.3f} m",
                     "–" if c is None else f"{c:.3f} m{note}", "✓" if f["rule_holds"] else "✗",
                     f"{f['allowance_paper']:.3f} / {f['allowance_file']:.3f} m"])
    px = scns[0].camera.pixel_sigma if scns else 0.0
    text = _table(["scenario", "radius", "worst slack there", f"worst slack {RADIUS_STEP:g} m closer in",
                   "the rule's radius", f"{ALLOWANCE_SIGMAS:g} σ of the range at the radius + one frame of motion "
                   f"(σ {PAPER_PIXEL_SIGMA:g} px / the file's)"], rows)
    return text + (f"\n\nWorst slack: the smallest over a Fibonacci lattice of {SPHERE_POINTS} points of the sphere, "
                   f"refined by Nelder-Mead from the worst {REFINE_FROM} of its local minima. The rule's radius: the "
                   f"worst slack there is at least {START_ALLOWANCE:g} m and {RADIUS_STEP:g} m closer in it is not. "
                   f"Last column: {ALLOWANCE_SIGMAS:g} standard deviations of the first range measurement of a target "
                   f"straight ahead at the radius, with the paper's pixel noise ({PAPER_PIXEL_SIGMA:g} px) and with "
                   f"the file's ({px:.4f} px), plus the fastest target's motion in one frame.")


def noise_table(scns) -> str:
    """The ``scenario-noise`` block."""
    formula = {"circle": "v³/r² (circles)", "sines": "‖(a_j ω_j³)_j‖ (sines)", "line": "0 (lines)",
               "static": "0 (static)"}
    rows = []
    for s in scns:
        b = motion_bounds(s)
        rows.append([f"`{s.name}`", f"{s.q:.3g}", f"{b['speed'].max():.2f}", f"{b['acceleration'].max():.2f}",
                     f"{b['jerk'].max():.2f}", f"{float(np.median(b['jerk'])):.2f}", s.n,
                     ", ".join(formula[k] for k in b["kinds"])])
    return _table(["scenario", "q (m²/s⁵)", "largest speed (m/s)", "largest acceleration (m/s²)",
                   "largest jerk (m/s³)", "median jerk (m/s³)", "targets", "the bound"], rows)


def swarm_table(scn) -> str:
    """The ``swarm-facts`` block."""
    f = swarm_facts(scn)
    n = f["count"]

    def row(label, v, nd=2):
        v = np.asarray(v, float).reshape(-1)
        return [label, _f(v.min(), nd), _f(float(np.median(v)), nd), _f(v.mean(), nd), _f(v.max(), nd)]

    a = f["amplitude"]
    rows = [row("amplitude along x (m)", a[:, 0]), row("amplitude along y (m)", a[:, 1]),
            row("amplitude along z (m)", a[:, 2]), row("frequency, all axes (Hz)", f["frequency"], 3),
            row("period of the slowest axis (s)", f["slowest_period"], 1),
            row("its periods per run", f["periods_per_run"], 2), row("peak speed (m/s)", f["speed"]),
            row("mean speed over the run (m/s)", f["mean_speed"]), row("peak acceleration (m/s²)", f["acceleration"]),
            row("peak jerk (m/s³)", f["jerk"])]
    text = _table([f"over the {n} targets", "smallest", "median", "mean", "largest"], rows)
    pairs = [["closest pair at t = 0 (m)", _f(f["closest_start"], 3)],
             ["closest pair over the run's frames (m)", _f(f["closest"], 3)],
             [f"pairs within {100 * f['near']:g} cm at some frame", f"{f['near_pairs']} of {f['pairs']}"],
             ["the box's mean spacing (volume / count)^(1/3) (m)", _f(f["spacing"], 3)],
             ["min_separation: half of it, rounded up to 5 cm (m)",
              f"{math.ceil(round(f['spacing'] / 2 / 0.05, 9)) * 0.05:.2f} (the file: {f['min_separation']:g})"]]
    return text + "\n\n" + _table(["pairs and spacing", "value"], pairs)


def crossing_table(scn) -> str:
    """The ``crossing-facts`` block."""
    f = crossing_facts(scn)
    ga, gb = f["groups"]
    sa, sb = f["shape"][ga], f["shape"][gb]
    rows = [
        ["targets per group", f"{ga}: {f['sizes'][0]}, {gb}: {f['sizes'][1]}"],
        ["each group's width in x × height in z at t = 0 (m)",
         f"{ga}: {sa['width']:.2f} × {sa['height']:.2f}, {gb}: {sb['width']:.2f} × {sb['height']:.2f}"],
        ["each group's plane, y (m)", f"{ga}: {sa['plane']:+.2f}, {gb}: {sb['plane']:+.2f}"],
        ["gap between the groups in x at t = 0 (m)", f"{f['start_gap']:.2f}"],
        ["the groups meet (centroids at equal x) at (s)", ", ".join(f"{t:.2f}" for t in f["meetings"]) or "never"],
        ["meetings per run", len(f["meetings"])],
        ["periods per run", _span(f["periods_per_run"])],
        ["the set's width in x at t = 0 / largest / smallest over the run (m)",
         f"{f['width_start']:.2f} / {f['width_max']:.2f} / {f['width_min']:.2f}"],
        ["all targets' centroid, largest distance from the start centre (m)", f"{f['centroid_drift']:.1e}"],
        ["peak speed / acceleration / jerk (m/s, m/s², m/s³)",
         f"{f['speed']:.2f} / {f['acceleration']:.2f} / {f['jerk']:.2f}"],
        ["closest pair in 3-D over the run (m)", f"{f['closest']:.3f}"],
    ]
    return _table(["", "value"], rows)


#: the report kinds of this module: ``kind -> (renderer, takes several scenarios)``
KINDS = {
    "scenario-layout": (layout_table, True),
    "scenario-run": (run_table, True),
    "scenario-starts": (starts_table, True),
    "scenario-noise": (noise_table, True),
    "swarm-facts": (swarm_table, False),
    "crossing-facts": (crossing_table, False),
}


def _scenario(arg: str, root: Path):
    from mnbv_opt.sim.scenarios import resolve_scenario

    p = Path(root) / arg
    return resolve_scenario(str(p) if p.is_file() else arg)


def render(kind: str, args, root: Path = Path(".")) -> str:
    """The generated text of a block of one of :data:`KINDS` with scenario arguments ``args`` (bundled
    names, or files relative to ``root``)."""
    fn, several = KINDS[kind]
    if not args or (not several and len(args) != 1):
        raise InputError(f"report block {kind}: give {'one or more scenarios' if several else 'one scenario'}, "
                         f"got {len(args)}")
    scns = [_scenario(a, root) for a in args]
    return fn(scns) if several else fn(scns[0])
