"""Simulation scenarios: the targets' true trajectories and every setting of a Monte Carlo study.

A scenario file is TOML with a top-level ``[scenario]`` table (which tells the instance loader of
``mnbv solve`` to skip it) and the tables below; every key is checked on load and an unknown key, a
wrong type or a bad value is a one-line :class:`~mnbv_opt.errors.InputError` naming file and key::

    [scenario]   name, description, fps, duration_s, warmup_s, runs, seed, objectives
    [camera]     baseline (m), width (px), fov_deg, pixel_sigma (px), speed (m/s),
                 angular_speed (deg/s; optional, default none: the paper limits only the travel)
    [start]      center [3], radius (m), min_slack (m), max_tries
    [planner]    kind (a registered planner, default "mnbv"), margin_sigmas, margin_floor (m), and the
                 planner's own options: for "mnbv" (and its baselines "independent", "isotropic")
                 criterion, belief ("stereo" | "independent" | "isotropic"), rho, gain, nbv_tol, realization
                 ("flow" | "nlp"; alias key realize), frame_stop ("view_tol" | "floor" | "balance"),
                 [planner.flow] (alias [planner.barrier]), [planner.nlp] with [planner.nlp.ipopt]
    [filter]     process_noise ("jerk" | "wiener"), q, velocity_std (m/s), acceleration_std (m/s²)
    [[targets]]  path = "circle": center [3], radius (m), speed (m/s), direction ("ccw" | "cw"),
                                  phase_deg, axes [[3], [3]] (the plane: u, v; default x and z)
                 path = "static": position [3]
                 path = "line":   position [3], velocity [3] (m/s)
                 path = "sines":  center [3], amplitude [3] (m), frequency [3] (Hz), phase_deg [3]
                 and, for every kind, group (a label for figures and tests; the loop ignores it)
    [swarm]      count, seed, center [3], half_widths [3] (m), amplitude_fraction [lo, hi], speed (m/s),
                 frequency_ratio, min_separation (m), max_tries: ``count`` seeded random "sines"
                 paths, appended to the [[targets]] (see below)

``frame_stop`` says when a frame's barrier flow calls the view realized (it also stops at the
frame's travel limit; :data:`~mnbv_opt.realize.options.FRAME_STOPS`): ``"view_tol"`` (the default,
the rule of the studies so far) ψ below 1 mm²; ``"floor"`` ψ within 1.5 times the barrier's floor on ψ
at the current pose, ``|∇_r ψ̂ - ∇_r ψ|² / 4``, at a pose that keeps the safety margin (or ψ below
1 mm²); ``"balance"`` the single-instance balance stop. It sets the stop fields of the flow's
options; keys of ``[planner.flow]`` change them on top. It does not change the NLP, whose frame is
realized when Ipopt's optimum lies inside the travel limit.

Overrides (``mnbv simulate --set filter.q=0.4``, ``load_scenario(path, overrides=...)``) set dotted
keys of the parsed file before it is read, so every check above applies to them too.

Circles, lines, sines and swarms: :mod:`mnbv_opt.sim.paths`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mnbv_opt.errors import InputError
from mnbv_opt.io.tomlfile import Table, apply_overrides, bundled_dir, format_value, load_toml, normalize_overrides
from mnbv_opt.model.camera import StereoCamera
from mnbv_opt.model.filter import PROCESS_NOISE, MotionModel
from mnbv_opt.model.objectives import OBJECTIVES
from mnbv_opt.planners import planner_class
from mnbv_opt.sim.paths import PATH_KINDS, Swarm, TargetPath, read_swarm, read_target  # noqa: F401 (their earlier home)

#: the frame rates accepted (frames per second): from one frame in 1000 s to a million a second;
#: beyond, the motion model's powers of Δt (up to Δt⁵) overflow or vanish
FPS_RANGE = (1e-3, 1e6)


@dataclass(frozen=True)
class Scenario:
    """Everything a simulation needs; see :func:`load_scenario` for the file format."""

    name: str
    description: str
    source: str
    camera: StereoCamera
    camera_speed: float
    fps: float
    duration: float
    warmup: float
    runs: int
    seed: int
    objectives: tuple
    planner: str  # a registered planner's name
    planner_options: object  # its options (for "mnbv": MNBVOptions); each run's objective replaces theirs
    margin_sigmas: float
    margin_floor: float
    process_noise: str
    q: float
    velocity_std: float
    acceleration_std: float
    start_center: np.ndarray
    start_radius: float
    start_min_slack: float
    start_max_tries: int
    targets: tuple
    #: the overrides applied to the file before it was read, ``((dotted key, value), ...)``
    #: (:func:`load_scenario`); part of a study's fingerprint and of its summary.json
    overrides: tuple = ()
    #: the camera's angular speed limit (deg/s); inf: none (the paper's loop limits only the travel)
    camera_angular_speed: float = math.inf

    @property
    def n(self) -> int:
        return len(self.targets)

    @property
    def realization(self) -> str | None:
        """The paper's planner's realization ("flow" or "nlp"); None for planners without one."""
        return getattr(self.planner_options, "realization", None)

    def safety_margin(self, largest_eigenvalue: float) -> float:
        """The loop's field-of-view safety margin ``margin_sigmas · sqrt(λ) + margin_floor`` for the
        largest eigenvalue λ of the predicted position covariances of the kept targets (m)."""
        return float(self.margin_sigmas * math.sqrt(max(largest_eigenvalue, 0.0)) + self.margin_floor)

    @property
    def dt(self) -> float:
        return 1.0 / self.fps

    @property
    def frames(self) -> int:
        """Frames in a run: ``round(duration · fps)`` (at least 2)."""
        return max(2, int(round(self.duration * self.fps)))

    @property
    def warmup_frames(self) -> int:
        return int(round(self.warmup * self.fps))

    @property
    def max_travel(self) -> float:
        """The camera's travel limit per frame, ``speed / fps`` (m)."""
        return self.camera_speed / self.fps

    @property
    def max_turn(self) -> float:
        """The camera's rotation limit per frame, ``angular_speed / fps`` (rad; inf without a limit)."""
        return math.radians(self.camera_angular_speed) / self.fps

    @property
    def motion_model(self) -> MotionModel:
        return MotionModel(self.dt, self.process_noise, self.q)

    def times(self, frames: int | None = None) -> np.ndarray:
        F = self.frames if frames is None else int(frames)
        return np.arange(F) * self.dt

    def truth(self, frames: int | None = None) -> np.ndarray:
        """True world positions of all targets at every frame: (frames, n, 3)."""
        t = self.times(frames)
        return np.stack([p.positions(t) for p in self.targets], axis=1)

    def replace(self, **kw) -> Scenario:
        """A copy with some fields changed (e.g. ``duration``, ``runs``, ``realize``)."""
        from dataclasses import replace

        return replace(self, **kw)

    def with_frames(self, frames: int) -> Scenario:
        """A copy whose runs last ``frames`` frames."""
        if int(frames) < 2:
            raise InputError(f"a run needs at least 2 frames, got {frames}")
        return self.replace(duration=int(frames) / self.fps)


# ------------------------------------------------------------------------------------------ loading
def _is_problem_data(data: dict) -> bool:
    """Whether parsed TOML looks like a problem file (a camera pose or targets with covariances)."""
    cam = data.get("camera")
    targets = data.get("targets")
    posed = isinstance(cam, dict) and any(k in cam for k in ("position", "rotation", "look_at"))
    with_cov = isinstance(targets, list) and any(isinstance(t, dict) and "covariance" in t for t in targets)
    return posed or with_cov


def _check_stereo_range(path, camera: StereoCamera, center, radius: float, targets) -> None:
    """Every target at t = 0 closer than ``f·b`` to every point of the start sphere: there its
    disparity ``f b / z`` exceeds a pixel, so the rounded pixels of the first frame always
    triangulate it (the loop needs every target seen at the first frame). ``f·b`` is 73.1 m for the
    paper's camera."""
    reach = camera.focal * camera.baseline
    for i, t in enumerate(targets):
        far = float(np.linalg.norm(t.positions([0.0])[0] - center)) + radius
        if not far < reach:
            raise InputError(
                f"{path}: target {i} starts up to {far:.4g} m from the start sphere, beyond the stereo range "
                f"f·b = {reach:.4g} m of the camera (its disparity would be below a pixel, so it could not be "
                "triangulated at the first frame)"
            )


def load_scenario(path, overrides=None) -> Scenario:
    """Read and validate a scenario file (see the module docstring).

    Parameters
    ----------
    path : str or path-like
        A scenario file, or the name of a bundled one (``"olympic_rings"``), as
        :meth:`mnbv_opt.io.problem.Problem.from_toml` takes.
    overrides : mapping, iterable or None
        Dotted TOML keys of the file set to new values before it is read (``mnbv simulate --set``):
        ``{"filter.q": 0.4, "planner.realization": "nlp"}``, or ``["filter.q=0.4", ...]`` with the
        values as TOML text (:func:`mnbv_opt.io.tomlfile.normalize_overrides`). Every check of the
        file applies to them; a table the file lacks (``planner.flow.max_iter``) is created.

    Returns
    -------
    Scenario
        With ``overrides`` recorded (in their canonical spelling).

    Raises
    ------
    InputError
        One line naming the file, the table and the key (and the overrides, when there are any);
        also for a problem file given instead of a scenario.
    """
    path = _scenario_path(path)
    data = load_toml(path)
    ovr = normalize_overrides(overrides)
    if not ovr:
        return _scenario_from(path, data)
    data = apply_overrides(data, ovr)
    try:
        return _scenario_from(path, data).replace(overrides=ovr)
    except InputError as e:
        raise InputError(f"{e} (overrides: {format_overrides(ovr)})") from None


def format_overrides(overrides) -> str:
    """``"filter.q=0.4, planner.realization=\"nlp\""``: overrides as ``--set`` takes them."""
    return ", ".join(f"{k}={format_value(v)}" for k, v in normalize_overrides(overrides))


def _scenario_from(path: Path, data: dict) -> Scenario:
    """The :class:`Scenario` of parsed TOML ``data`` read from ``path`` (every key checked)."""
    top = Table(data, str(path))
    if not top.has("scenario"):
        if _is_problem_data(data):
            raise InputError(f"{path}: is a problem file (one instance, no [scenario] table), not a simulation "
                             "scenario; solve it with 'mnbv solve', or give a scenario such as olympic_rings")
        raise InputError(f"{path}: missing table [scenario]; a scenario file needs one")
    s = top.table("scenario")
    name = s.string("name", path.stem)
    description = s.string("description", "")
    fps = s.number("fps", positive=True)
    if not FPS_RANGE[0] <= fps <= FPS_RANGE[1]:
        raise InputError(f"{s.where}: 'fps' must be between {FPS_RANGE[0]:g} and {FPS_RANGE[1]:g} frames per second, "
                         f"got {fps:g}")
    duration = s.number("duration_s", positive=True)
    warmup = s.number("warmup_s", 0.0, nonnegative=True)
    if warmup >= duration:
        raise InputError(f"{s.where}: 'warmup_s' ({warmup}) must be shorter than 'duration_s' ({duration})")
    runs = s.number("runs", 100, positive=True, integer=True)
    seed = s.number("seed", 0, nonnegative=True, integer=True)
    objs = s.raw("objectives", list(OBJECTIVES))
    if not isinstance(objs, list) or not objs or any(o not in OBJECTIVES for o in objs) or len(set(objs)) != len(objs):
        raise InputError(f"{s.where}: 'objectives' must be a list of distinct names from {', '.join(OBJECTIVES)}")
    s.done()

    c = top.table("camera")
    kw = dict(
        baseline=c.number("baseline", positive=True),
        width=c.number("width", positive=True),
        fov_deg=c.number("fov_deg", positive=True),
        pixel_sigma=c.number("pixel_sigma", 1.0, positive=True),
    )
    try:
        camera = StereoCamera(**kw)
    except InputError as e:
        raise InputError(f"{c.where}: {e}") from None
    speed = c.number("speed", positive=True)
    angular_speed = c.number("angular_speed", None, positive=True)
    angular_speed = math.inf if angular_speed is None else angular_speed
    c.done()

    st = top.table("start")
    center = st.array("center", (3,), default=[0.0, 0.0, 0.0])
    radius = st.number("radius", positive=True)
    min_slack = st.number("min_slack", 0.0, nonnegative=True)
    max_tries = st.number("max_tries", 1000, positive=True, integer=True)
    st.done()

    pl = top.table("planner", None)
    kind = pl.string("kind", "mnbv")
    try:
        cls = planner_class(kind)
    except InputError as e:
        raise InputError(f"{pl.where}: {e}") from None
    margin_sigmas = pl.number("margin_sigmas", 3.0, nonnegative=True)
    margin_floor = pl.number("margin_floor", 0.0, nonnegative=True)
    planner_options = cls.Options.from_table(pl)
    pl.done()

    fl = top.table("filter")
    process_noise = fl.string("process_noise", "jerk", choices=PROCESS_NOISE)
    q = fl.number("q", nonnegative=True)
    vstd = fl.number("velocity_std", positive=True)
    astd = fl.number("acceleration_std", positive=True)
    fl.done()

    targets = tuple(read_target(t, fps) for t in top.tables("targets"))
    if top.has("swarm"):
        targets += read_swarm(top.table("swarm"), fps)
    if not targets:
        raise InputError(f"{path}: no [[targets]] and no [swarm]")
    top.done()
    _check_stereo_range(path, camera, center, radius, targets)
    return Scenario(
        name=name,
        description=description,
        source=str(path),
        camera=camera,
        camera_speed=speed,
        camera_angular_speed=angular_speed,
        fps=fps,
        duration=duration,
        warmup=warmup,
        runs=runs,
        seed=seed,
        objectives=tuple(objs),
        planner=kind,
        planner_options=planner_options,
        margin_sigmas=margin_sigmas,
        margin_floor=margin_floor,
        process_noise=process_noise,
        q=q,
        velocity_std=vstd,
        acceleration_std=astd,
        start_center=center,
        start_radius=radius,
        start_min_slack=min_slack,
        start_max_tries=max_tries,
        targets=targets,
    )


def with_planner(scn: Scenario, kind: str, table: dict | None = None, where: str | None = None) -> Scenario:
    """``scn`` with planner ``kind``, its options read from ``table`` (the keys of a ``[planner]``
    table of that kind; none: its defaults) on top of a base taken from the scenario:

    - the scenario's own options when it already uses that kind (its tuned ``frame_stop``, ρ, ...);
    - else the planner's defaults with every field it shares with the scenario's options copied over,
      where the copy is valid for it (a subclass of the paper's planner keeps the scenario's frame
      stop and ρ but its own fixed belief);
    - else the planner's defaults.

    ``where`` names the table in error messages."""
    import inspect

    cls = planner_class(kind)
    t = Table(dict(table or {}), where or f"{scn.source} [planner] kind = {kind!r}")
    base = _shared_options(cls, scn.planner_options)
    try:
        if base is not None and "base" in inspect.signature(cls.Options.from_table).parameters:
            options = cls.Options.from_table(t, base)
        elif base is not None and not table:
            options = base
        else:
            options = cls.Options.from_table(t)
        t.done()
    except InputError as e:
        msg = str(e)
        raise InputError(msg if t.where in msg else f"{t.where}: {msg}") from None
    return scn.replace(planner=kind, planner_options=options)


def _shared_options(cls, so):
    """The options a planner of class ``cls`` starts from next to options ``so`` (:func:`with_planner`)."""
    from dataclasses import fields

    if type(so) is cls.Options:
        return so
    try:
        mine = {f.name for f in fields(cls.Options) if f.init}
        shared = {f.name: getattr(so, f.name) for f in fields(so) if f.name in mine}
    except TypeError:
        return None
    if not shared:
        return None
    default = cls.Options()
    theirs = _init_fields(so)
    keep = {}
    for k, v in shared.items():  # one by one: a field either class fixes (or refuses) keeps the default
        try:
            cls.Options(**{**_init_fields(default), **keep, k: v})
            # the source class fixes k when it refuses the target's default (a belief planner's belief)
            type(so)(**{**theirs, k: getattr(default, k)})
        except (InputError, TypeError, ValueError):
            continue
        keep[k] = v
    return cls.Options(**{**_init_fields(default), **keep})


def _init_fields(options) -> dict:
    from dataclasses import fields

    return {f.name: getattr(options, f.name) for f in fields(options) if f.init}


def problems_dir() -> Path:
    """The bundled ``problems/`` directory (:func:`mnbv_opt.io.tomlfile.bundled_dir`)."""
    d = bundled_dir()
    if not d.is_dir():
        raise InputError(f"cannot find the bundled problems/ directory (looked at {d})")
    return d


def bundled_scenario(name: str = "olympic_rings", overrides=None) -> Scenario:
    """Load ``problems/<name>.toml`` (with ``overrides`` as :func:`load_scenario` takes them)."""
    return load_scenario(problems_dir() / f"{name}.toml", overrides)


def _scenario_path(arg) -> Path:
    """A path to a scenario file, or the stem of a bundled one (``olympic_rings``); a missing one,
    or a directory, is an :class:`InputError`."""
    p = Path(arg)
    if p.is_file():
        return p
    if p.is_dir():
        raise InputError(f"{arg}: is a directory, not a scenario file")
    if p.suffix == "" and not p.parent.parts and str(arg):
        try:
            cand = problems_dir() / f"{arg}.toml"
        except InputError:
            cand = None
        if cand is not None and cand.is_file():
            return cand
    raise InputError(f"{arg}: no such scenario file")


def resolve_scenario(arg: str, overrides=None) -> Scenario:
    """A path to a scenario file, or the stem of a bundled one (``olympic_rings``), with
    ``overrides`` as :func:`load_scenario` takes them."""
    return load_scenario(arg, overrides)
