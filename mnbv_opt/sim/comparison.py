"""Planner comparison studies: planners × scenarios × runs from one study file, with common random
numbers, into one folder per (scenario, planner) and a leaderboard.

A study file is TOML::

    [study]
    name = "baselines"
    description = "..."
    runs = 100                    # per (scenario, planner); default each scenario's
    reference = "paper (flow)"    # the planner every other is compared with, pairwise per run
    angular_speed_factor = 2.0    # optional: every scenario's camera.angular_speed = factor · speed / start radius
    frames = 50                   # optional: shorter runs (tests, trials)

    [[scenarios]]
    name = "olympic_rings"        # a bundled scenario or a file (relative to the study file)
    set = { "filter.q" = 0.4 }    # optional overrides, as --set takes them

    [[planners]]
    label = "paper (flow)"        # unique; the folder is its label with unsafe characters replaced
    kind = "mnbv"                 # a registered planner (default "mnbv")
    objective = "supremum"        # and any other key of that planner's [planner] table
    pair_with = "..."             # optional: a second paired comparison, with this planner

A planner of the scenario's own kind starts from the scenario's planner options (its tuned
``frame_stop``, ρ, ...) and changes the keys its table gives; another kind starts from its defaults
(a planner whose options share fields with the scenario's, e.g. one subclassing the paper's, inherits
those). Every planner of a scenario runs with the scenario's seed, so run i of every planner has the
same true trajectories and start pose (common random numbers, :mod:`mnbv_opt.sim.loop`; the pixel
rounding is the same deterministic rule, applied at each planner's own poses); the loop's safety margin and motion limits are the scenario's, the same
for all. Each (scenario, planner) is a Monte Carlo study (:func:`~mnbv_opt.sim.montecarlo.run_study`)
written to ``OUT/<scenario>/<planner folder>/`` as ``mnbv simulate --out`` writes one, so resume,
force, interrupts and Dask work as they do there; then the leaderboard
(:mod:`mnbv_opt.sim.leaderboard`) and its figures (:mod:`mnbv_opt.viz.comparison`).

``angular_speed_factor``: with it, the camera may turn at ``factor · v / d`` rad/s (v the camera
speed, d the start sphere's radius): a camera orbiting the formation at full speed on the start
sphere needs ``v / d`` to keep looking at its centre, so the factor says how much faster than that
it may turn.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from mnbv_opt.errors import InputError
from mnbv_opt.io.tomlfile import Table, load_toml, normalize_overrides
from mnbv_opt.planners.base import planner_class
from mnbv_opt.sim import store
from mnbv_opt.sim.montecarlo import StudyAborted, StudyInterrupted, check_workers, run_study, study_fingerprint
from mnbv_opt.sim.results import portable_source, save_study
from mnbv_opt.sim.scenarios import Scenario, _scenario_path, load_scenario, problems_dir, with_planner
from mnbv_opt.sim.sweep_points import UNSAFE_CHARS

#: where the bundled study files live, under problems/
STUDIES_DIR = "studies"


@dataclass(frozen=True)
class ScenarioEntry:
    """One scenario of a study: its file and overrides (``set``)."""

    source: str
    overrides: tuple = ()


@dataclass(frozen=True)
class PlannerEntry:
    """One planner of a study: its label, registered kind and its TOML table (the keys of a
    ``[planner]`` table of that kind; read per scenario, :func:`planner_scenario`)."""

    label: str
    kind: str
    table: dict
    pair_with: str | None = None

    @property
    def folder(self) -> str:
        return folder_name(self.label)


@dataclass(frozen=True)
class StudySpec:
    """A parsed study file (module docstring)."""

    name: str
    description: str
    source: str
    scenarios: tuple
    planners: tuple
    reference: str
    runs: int | None = None
    frames: int | None = None
    angular_speed_factor: float | None = None

    def planner(self, label: str) -> PlannerEntry:
        for p in self.planners:
            if p.label == label:
                return p
        raise KeyError(label)


def folder_name(label: str) -> str:
    """A label as a folder name: characters other than letters, digits and ``._=,+-[]`` as ``_``."""
    return UNSAFE_CHARS.sub("_", label.strip())


def bundled_studies() -> list[str]:
    """The names of the bundled study files (``problems/studies/*.toml``)."""
    return sorted(q.stem for q in (problems_dir() / STUDIES_DIR).glob("*.toml"))


def study_path(arg) -> Path:
    """A study file, or the name of a bundled one (``problems/studies/<name>.toml``)."""
    p = Path(arg)
    if p.is_file():
        return p
    if p.suffix == "" and not p.parent.parts and str(arg):
        cand = problems_dir() / STUDIES_DIR / f"{arg}.toml"
        if cand.is_file():
            return cand
    raise InputError(f"{arg}: no such study file (nor a bundled study: {', '.join(bundled_studies())})")


def load_study_file(arg, runs: int | None = None, frames: int | None = None) -> StudySpec:
    """Parse and check a study file (every scenario and every planner table, before any work);
    ``runs`` and ``frames`` replace the file's."""
    path = study_path(arg)
    data = load_toml(path)
    top = Table(data, str(path))
    s = top.table("study") if top.has("study") else None
    if s is None:
        raise InputError(f"{path}: missing table [study]; a study file needs one")
    name = s.string("name", path.stem)
    description = s.string("description", "")
    reference = s.string("reference")
    f_runs = s.number("runs", None, positive=True, integer=True)
    f_frames = s.number("frames", None, positive=True, integer=True)
    factor = s.number("angular_speed_factor", None, positive=True)
    s.done()
    runs = f_runs if runs is None else int(runs)
    frames = f_frames if frames is None else int(frames)
    if runs is not None and runs < 2:
        raise InputError(f"{path}: a comparison needs at least 2 runs per planner (paired tests), got {runs}")
    if frames is not None and frames < 2:
        raise InputError(f"{path}: frames must be >= 2, got {frames}")

    scenarios = []
    for t in top.tables("scenarios"):
        src = t.string("name")
        rel = path.parent / src
        source = str(rel) if rel.is_file() else str(_scenario_path(src))
        over = t.raw("set", {})
        if not isinstance(over, dict):
            raise InputError(f"{t.where}: 'set' must be a table of dotted keys and values")
        overrides = normalize_overrides(_flatten(over))
        if factor is not None and any(k == "camera.angular_speed" for k, _ in overrides):
            raise InputError(f"{t.where}: sets camera.angular_speed and the study gives angular_speed_factor; "
                             "give one of them")
        t.done()
        scenarios.append(ScenarioEntry(source, overrides))
    if not scenarios:
        raise InputError(f"{path}: no [[scenarios]]")
    planners = []
    for t in top.tables("planners"):
        label = t.string("label")
        if not label.strip() or not folder_name(label).strip("_"):
            raise InputError(f"{t.where}: 'label' must name the planner, got {label!r}")
        kind = t.string("kind", "mnbv")
        try:
            planner_class(kind)
        except InputError as e:
            raise InputError(f"{t.where}: {e}") from None
        pair = t.string("pair_with", None) if t.has("pair_with") else None
        table = {k: v for k, v in t.data.items() if k not in ("label", "kind", "pair_with")}
        planners.append(PlannerEntry(label, kind, table, pair))
    top.done()
    if not planners:
        raise InputError(f"{path}: no [[planners]]")
    labels = [p.label for p in planners]
    folders = [p.folder for p in planners]
    for i, lab in enumerate(labels):
        if lab in labels[:i] or folders[i] in folders[:i]:
            raise InputError(f"{path}: two planners have the label {lab!r} (or the same folder {folders[i]!r})")
    if reference not in labels:
        raise InputError(f"{path}: [study] reference {reference!r} is not a planner label ({', '.join(labels)})")
    for p in planners:
        if p.pair_with is not None and (p.pair_with not in labels or p.pair_with == p.label):
            raise InputError(f"{path}: planner {p.label!r}: pair_with {p.pair_with!r} is not another planner's label")
    spec = StudySpec(name, description, str(path), tuple(scenarios), tuple(planners), reference, runs, frames, factor)
    # every scenario and every (scenario, planner) checked now, before any work
    names = []
    for e in spec.scenarios:
        scn = entry_scenario(spec, e)
        if scn.name in names:
            raise InputError(f"{path}: the scenario {scn.name!r} is listed twice")
        names.append(scn.name)
        for p in spec.planners:
            planner_scenario(scn, p)
    study_cells(spec, ".")  # the runs and frames each scenario gets
    return spec


def _flatten(d: dict, prefix: str = "") -> list:
    """``{"a": {"b": 1}, "c.d": 2}`` → ``[("a.b", 1), ("c.d", 2)]`` (a TOML inline table of overrides)."""
    out = []
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out += _flatten(v, key + ".")
        else:
            out.append((key, v))
    return out


def angular_speed_deg(scn: Scenario, factor: float) -> float:
    """The angular speed (deg/s) of the study rule ``angular_speed_factor``: ``factor · v / d`` rad/s,
    v the camera speed and d the start sphere's radius."""
    return math.degrees(factor * scn.camera_speed / scn.start_radius)


def entry_scenario(spec: StudySpec, entry: ScenarioEntry) -> Scenario:
    """The scenario of a study entry: its file with the entry's overrides and, with the study's
    ``angular_speed_factor``, ``camera.angular_speed = degrees(factor · speed / start radius)``."""
    scn = load_scenario(entry.source, entry.overrides)
    if spec.angular_speed_factor is not None and math.isfinite(scn.camera_angular_speed):
        raise InputError(f"{portable_source(scn.source)}: the scenario sets camera.angular_speed and the study gives "
                         "angular_speed_factor; give one of them")
    if spec.angular_speed_factor is not None:
        omega = angular_speed_deg(scn, spec.angular_speed_factor)
        scn = load_scenario(entry.source, entry.overrides + (("camera.angular_speed", omega),))
    return scn


def planner_scenario(scn: Scenario, entry: PlannerEntry) -> Scenario:
    """``scn`` with the entry's planner (:func:`~mnbv_opt.sim.scenarios.with_planner`: options read
    from the entry's table on top of the scenario's, or of the fields they share)."""
    return with_planner(scn, entry.kind, entry.table, where=f"{portable_source(scn.source)} [[planners]] {entry.label!r}")


def study_objective(scn: Scenario) -> tuple | None:
    """The objectives run for a planner scenario: its options' objective (a planner with
    objectives) or None (a planner without; run under its name)."""
    if not planner_class(scn.planner).objectives:
        return None
    return (scn.planner_options.objective,)


# ------------------------------------------------------------------------------------------ running
@dataclass(frozen=True)
class Cell:
    """One (scenario, planner) of a study: the scenario as run, the planner's entry and its folder."""

    scenario: Scenario
    planner: PlannerEntry
    folder: Path
    objectives: tuple | None
    fingerprint: dict


def study_cells(spec: StudySpec, out_dir) -> list[Cell]:
    """The (scenario, planner) studies of ``spec`` in order, each with its folder under ``out_dir``."""
    out = Path(out_dir)
    cells = []
    for e in spec.scenarios:
        scn0 = entry_scenario(spec, e)
        runs = scn0.runs if spec.runs is None else spec.runs
        if runs < 2:
            raise InputError(f"{portable_source(scn0.source)}: a comparison needs at least 2 runs per planner "
                             f"(paired tests), the scenario gives {runs}; set [study] runs")
        frames = scn0.frames if spec.frames is None else spec.frames
        if frames <= scn0.warmup_frames:
            raise InputError(f"{portable_source(scn0.source)}: {frames} frames per run leave nothing after the "
                             f"warm-up ({scn0.warmup_frames} frames); give more frames or a shorter "
                             "scenario.warmup_s")
        for p in spec.planners:
            scn = planner_scenario(scn0, p)
            objs = study_objective(scn)
            fp = study_fingerprint(scn, objs, runs=spec.runs, frames=spec.frames)
            cells.append(Cell(scn, p, out / folder_name(scn0.name) / p.folder, objs, fp))
    return cells


def run_comparison(study, *, out_dir, runs: int | None = None, frames: int | None = None, workers: int | None = None,
                   scheduler: str | None = None, worker_timeout: float = 60.0, resume: bool = False,
                   force: bool = False, progress: bool = True, figures: bool = True):
    """Run every (scenario, planner) of a study file and write its leaderboard.

    Parameters
    ----------
    study : str, path-like or StudySpec
        A study file, the name of a bundled one, or a parsed :class:`StudySpec`.
    out_dir : path-like
        ``OUT/<scenario>/<planner>/`` per cell (as ``mnbv simulate --out``), then the leaderboard
        files and figures (:func:`mnbv_opt.sim.leaderboard.write_leaderboard`).
    runs, frames
        Replace the study file's (which default to each scenario's).
    workers, scheduler, worker_timeout
        As :func:`~mnbv_opt.sim.montecarlo.run_study` takes them: the leaderboard is the same for
        any number of workers and on Dask.
    resume : bool
        A cell whose folder holds its finished study is read, not run; one with some runs is resumed.
    force : bool
        Replace the cells' studies.
    progress : bool
        A line per cell on stderr and the progress bars of the runs.
    figures : bool
        Write the figures of :mod:`mnbv_opt.viz.comparison`.

    Returns
    -------
    dict
        The leaderboard (:func:`mnbv_opt.sim.leaderboard.leaderboard`).
    """
    from mnbv_opt.sim.leaderboard import leaderboard, write_leaderboard

    t0 = time.perf_counter()
    if resume and force:
        raise InputError("give --resume or --force, not both")
    check_workers(workers, worker_timeout)
    spec = study if isinstance(study, StudySpec) else load_study_file(study, runs, frames)
    if isinstance(study, StudySpec) and (runs is not None or frames is not None):
        from dataclasses import replace

        spec = replace(spec, runs=spec.runs if runs is None else int(runs),
                       frames=spec.frames if frames is None else int(frames))
    out = store.check_writable(out_dir)
    cells = study_cells(spec, out)
    for c in cells:  # every folder checked before any work
        store.check_folder(c.folder, c.fingerprint, resume=resume and (c.folder / store.MANIFEST).is_file(),
                           force=force)
    summaries = []
    for i, c in enumerate(cells, 1):
        where = f"cell {i} of {len(cells)} ({c.scenario.name} / {c.planner.label})"
        done = store.completed(c.folder, c.fingerprint) if resume else None
        if done is not None:
            _say(progress, f"{where}: finished before, read from {c.folder}")
            summaries.append(done)
            continue
        _say(progress, where)
        try:
            res = run_study(c.scenario, c.objectives, runs=spec.runs, frames=spec.frames, workers=workers,
                            scheduler=scheduler, worker_timeout=worker_timeout, progress=progress, out_dir=c.folder,
                            resume=resume and (c.folder / store.MANIFEST).is_file(), force=force)
        except StudyInterrupted as e:
            raise StudyInterrupted(f"{where}: {e}; {i - 1} of {len(cells)} cells finished (continue with --resume)") \
                from None
        except StudyAborted as e:
            raise StudyAborted(f"{where}: {e}") from None
        summaries.append(save_study(res, c.folder, figures=False))
    board = leaderboard(spec, cells, wall_seconds=time.perf_counter() - t0)
    write_leaderboard(board, out, figures=figures)
    return board


def _say(enabled: bool, line: str) -> None:
    if enabled:
        print(line, file=sys.stderr, flush=True)


__all__ = ["StudySpec", "ScenarioEntry", "PlannerEntry", "Cell", "load_study_file", "study_path", "entry_scenario",
           "planner_scenario", "study_cells", "run_comparison", "folder_name"]
