"""mNBV problem instances: the TOML problem files, random instances, and :func:`solve`.

A problem file describes one instance of the next-best-view problem — a stereo camera at a pose and
the targets' predicted positions and covariances (what the Kalman filters would hand the planner)::

    name = "..."
    [camera]      # baseline (m), width (px), fov_deg, pixel_sigma (px), position [3],
                  # and rotation [[3]x3] (columns = camera axes in the world) or look_at [3] (+ up [3])
    [[targets]]   # position [3] (predicted world position), covariance [[3]x3] (predicted world
                  # covariance, m²), optional name
    [planner]     # objective = "supremum"|"centroid", criterion = "trace"|"det"|"max_eig",
                  # max_travel (m), rho, gain, margin (m)
    [planner.barrier]      # options of realize_flow: max_iter, grad_tol, psi_tol, max_travel, view_tol, dt0
    [planner.nlp]          # options of realize_nlp: motion_weight, tol
    [planner.nlp.ipopt]    # Ipopt options by name, passed through (max_iter, print_level, ...)

Every key is checked on load: an unknown key, a wrong shape, a covariance that is not symmetric
positive definite, a rotation that is not a rotation, both or neither of ``rotation``/``look_at``, or a
target outside the (margin-shrunk) signed field of view (14) at the start raises
:class:`~mnbv_opt.errors.InputError` with one line naming the file, the table and the key.

:func:`solve` runs the two stages of the paper on a problem: the objective's prior (5)/(6), the
relative next best view (10)-(12) from the objective's current relative position, and the world-frame
realization (13)-(25) by the barrier gradient flow and/or the Ipopt NLP.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mnbv_opt.camera import StereoCamera, paper_camera
from mnbv_opt.checks import as_rotation, as_spd
from mnbv_opt.errors import InputError, SolverError
from mnbv_opt.io import Table, bundled_dir, load_toml, look_at_rotation
from mnbv_opt.objectives import OBJECTIVES, ObjectivePrior, objective_prior
from mnbv_opt.realization import Realization, RealizationSpec, evaluate
from mnbv_opt.relative import NBVResult, next_best_view
from mnbv_opt.symbolic import CRITERIA

METHODS = ("barrier", "nlp")

#: default planning step: the paper's camera speed 1 m/s at 30 fps
DEFAULT_MAX_TRAVEL = 1.0 / 30.0

#: the problems/ directory bundled next to the package (repository root)
PROBLEMS_DIR = bundled_dir()  # the bundled problems/ folder (see mnbv_opt.io.bundled_dir)

# option tables: key -> kind ("int" | "nonneg" | "posfloat")
_BARRIER_KEYS = {"max_iter": "int", "grad_tol": "nonneg", "psi_tol": "nonneg", "max_travel": "nonneg",
                 "view_tol": "nonneg", "dt0": "posfloat"}
_NLP_KEYS = {"motion_weight": "nonneg", "tol": "posfloat"}


# ------------------------------------------------------------------------------------- the problem
@dataclass(frozen=True, eq=False)
class Problem:
    """One mNBV instance (frozen; arrays are copied and validated on construction).

    name : a label (the file's ``name``, or its stem; files may also carry a free-text ``description``).
    camera : the stereo camera; position (3,), rotation (3, 3): the current pose (r, R), R's columns
        the camera axes in the world.
    targets : (n, 3) predicted world positions; covariances : (n, 3, 3) their predicted world
        covariances (m², SPD); target_names : n labels ("" for unnamed targets).
    objective : "supremum" (5) or "centroid" (6); criterion : "trace" (the paper's), "det", "max_eig".
    max_travel : path-length budget of the relative next best view (m).
    rho, gain : ρ and K of (19)-(20); margin : safety margin (m) on the signed field-of-view slacks.
    barrier_options, nlp_options : keyword arguments for ``realize_flow`` and ``realize_nlp``
        (``nlp_options["ipopt_options"]`` holds the Ipopt options).
    """

    name: str
    camera: StereoCamera
    position: np.ndarray
    rotation: np.ndarray
    targets: np.ndarray
    covariances: np.ndarray
    objective: str = "supremum"
    criterion: str = "trace"
    max_travel: float = DEFAULT_MAX_TRAVEL
    rho: float = 1e-2
    gain: float = 0.1
    margin: float = 0.0
    barrier_options: dict = field(default_factory=dict)
    nlp_options: dict = field(default_factory=dict)
    target_names: tuple = ()

    def __post_init__(self):
        _validate(self, str(self.name))

    # ---------------------------------------------------------------- loading
    @classmethod
    def from_toml(cls, path) -> Problem:
        """Load and validate a problem file (raises InputError naming the file and key)."""
        path = Path(path)
        data = load_toml(path)
        return cls.from_dict(data, where=str(path), default_name=path.stem)

    @classmethod
    def from_dict(cls, data: dict, where: str = "problem", default_name: str | None = None) -> Problem:
        """Build a problem from a parsed problem file; ``where`` prefixes every error message."""
        top = Table(data, where)
        if top.has("scenario"):
            raise InputError(f"{where}: is a simulation scenario file (it has a [scenario] table), not a problem file")
        name = top.string("name", default_name if default_name is not None else "problem")
        if not name.strip():
            raise InputError(f"{where}: 'name' must not be empty")
        top.raw("description", "")  # free text, optional
        if top.has("description") and not isinstance(data["description"], str):
            raise InputError(f"{where}: 'description' must be a string")

        # camera
        if not top.has("camera"):
            raise InputError(f"{where}: missing table [camera]")
        ct = top.table("camera")
        camera = _camera(ct)
        position = ct.array("position", (3,))
        has_rot, has_look = ct.has("rotation"), ct.has("look_at")
        if has_rot == has_look:
            raise InputError(
                f"{ct.where}: give exactly one of 'rotation' and 'look_at' (got {'both' if has_rot else 'neither'})"
            )
        if has_rot:
            if ct.has("up"):
                raise InputError(f"{ct.where}: 'up' only goes with 'look_at', not with 'rotation'")
            rotation = as_rotation(ct.array("rotation", (3, 3)), f"{ct.where}: 'rotation'")
        else:
            look = ct.array("look_at", (3,))
            up = ct.array("up", (3,), default=np.array([0.0, 0.0, 1.0]))
            if np.linalg.norm(up) == 0:
                raise InputError(f"{ct.where}: 'up' must not be the zero vector")
            try:
                rotation = look_at_rotation(position, look, up)
            except InputError as e:
                raise InputError(f"{ct.where}: 'look_at': {e}") from None
        ct.done()

        # targets
        tts = top.tables("targets")
        if not tts:
            raise InputError(f"{where}: no [[targets]]; a problem needs at least one target")
        X, C, names = [], [], []
        for tt in tts:
            X.append(tt.array("position", (3,)))
            C.append(as_spd(tt.array("covariance", (3, 3)), f"{tt.where}: 'covariance'"))
            names.append(tt.string("name", ""))
            tt.done()
        X, C = np.array(X), np.array(C)

        # planner
        pt = top.table("planner", None)
        objective = pt.string("objective", "supremum", choices=OBJECTIVES)
        criterion = pt.string("criterion", "trace", choices=CRITERIA)
        max_travel = pt.number("max_travel", DEFAULT_MAX_TRAVEL, positive=True)
        rho = pt.number("rho", 1e-2, positive=True)
        gain = pt.number("gain", 0.1, positive=True)
        margin = pt.number("margin", 0.0, nonnegative=True)
        barrier = _options(pt.table("barrier", None), _BARRIER_KEYS)
        nt = pt.table("nlp", None)
        nlp = _options(nt, _NLP_KEYS, extra=("ipopt",))
        if nt.has("ipopt"):
            nlp["ipopt_options"] = _ipopt_options(nt.table("ipopt"))
        pt.done()
        top.done()

        _check_start(camera, position, rotation, X, margin, names, where)
        return cls(
            name=name,
            camera=camera,
            position=position,
            rotation=rotation,
            targets=X,
            covariances=C,
            objective=objective,
            criterion=criterion,
            max_travel=max_travel,
            rho=rho,
            gain=gain,
            margin=margin,
            barrier_options=barrier,
            nlp_options=nlp,
            target_names=tuple(names),
        )

    # ---------------------------------------------------------------- derived quantities
    @property
    def n(self) -> int:
        return int(self.targets.shape[0])

    def label(self, i: int) -> str:
        """``"target 3"`` or ``"target 3 ('ring 4')"`` (0-based index, as in ``objective_target``)."""
        nm = self.target_names[i] if i < len(self.target_names) else ""
        return f"target {i}" + (f" ({nm!r})" if nm else "")

    def prior(self) -> ObjectivePrior:
        """The objective's prior covariance and world position, (5) or (6)."""
        return objective_prior(self.objective, self.targets, self.covariances)

    def relative_targets(self) -> np.ndarray:
        """(15) at the start pose: ``Rᵀ(x̂_i − r)``, (n, 3)."""
        return (self.targets - self.position) @ self.rotation

    def start_margins(self) -> np.ndarray:
        """Each target's smallest signed field-of-view slack at the start pose (m)."""
        return self.camera.fov_slacks(self.relative_targets()).min(axis=1)

    def realization_spec(self, view, objective_position) -> RealizationSpec:
        """The world-frame instance: realize relative view ``view`` of the world point ``objective_position``."""
        return RealizationSpec(
            camera=self.camera,
            position=self.position,
            rotation=self.rotation,
            targets=self.targets,
            objective=objective_position,
            view=view,
            rho=self.rho,
            gain=self.gain,
            margin=self.margin,
        )

    # ---------------------------------------------------------------- writing
    def to_toml(self, header: str = "") -> str:
        """The problem as a problem file (``header``: comment lines put on top, '# ' added)."""
        lines = [f"# {ln}".rstrip() if ln else "#" for ln in header.splitlines()]
        if lines:
            lines.append("")
        lines.append(f"name = {_tv(self.name)}")
        lines += ["", "[camera]"]
        for k in ("baseline", "width", "fov_deg", "pixel_sigma"):
            lines.append(f"{k} = {_tv(getattr(self.camera, k))}")
        lines.append(f"position = {_tv(self.position)}")
        lines.append(f"rotation = {_tv(self.rotation)}")
        lines += ["", "[planner]"]
        for k in ("objective", "criterion", "max_travel", "rho", "gain", "margin"):
            lines.append(f"{k} = {_tv(getattr(self, k))}")
        if self.barrier_options:
            lines += ["", "[planner.barrier]"] + [f"{k} = {_tv(v)}" for k, v in self.barrier_options.items()]
        nlp = dict(self.nlp_options)
        ipopt = nlp.pop("ipopt_options", None)
        if nlp or ipopt:
            lines += ["", "[planner.nlp]"] + [f"{k} = {_tv(v)}" for k, v in nlp.items()]
        if ipopt:
            lines += ["", "[planner.nlp.ipopt]"] + [f"{k} = {_tv(v)}" for k, v in ipopt.items()]
        for i in range(self.n):
            lines += ["", "[[targets]]"]
            if self.target_names and self.target_names[i]:
                lines.append(f"name = {_tv(self.target_names[i])}")
            lines.append(f"position = {_tv(self.targets[i])}")
            lines.append(f"covariance = {_tv(self.covariances[i])}")
        return "\n".join(lines) + "\n"


def _tv(v) -> str:
    """A TOML value."""
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return repr(float(v))
    arr = np.asarray(v)
    if arr.ndim == 1:
        return "[" + ", ".join(_tv(float(x)) for x in arr) + "]"
    return "[" + ", ".join(_tv(row) for row in arr) + "]"


def _camera(ct: Table) -> StereoCamera:
    kw = {
        "baseline": ct.number("baseline", positive=True),
        "width": ct.number("width", positive=True),
        "fov_deg": ct.number("fov_deg", positive=True),
        "pixel_sigma": ct.number("pixel_sigma", 1.0, positive=True),
    }
    try:
        return StereoCamera(**kw)
    except InputError as e:
        raise InputError(f"{ct.where}: {e}") from None


def _options(t: Table, keys: dict, extra=()) -> dict:
    out = {}
    for k, kind in keys.items():
        if not t.has(k):
            continue
        if kind == "int":
            v = t.number(k, integer=True, positive=True)
        elif kind == "nonneg":
            v = t.number(k, nonnegative=True)
        else:
            v = t.number(k, positive=True)
        out[k] = v
    for k in extra:
        t.raw(k, None)
    t.done()
    return out


def _ipopt_options(t: Table) -> dict:
    out = {}
    for k, v in t.data.items():
        t.raw(k)
        if isinstance(v, bool) or not isinstance(v, (int, float, str)):
            raise InputError(f"{t.where}: Ipopt option '{k}' must be a number or a string, got {v!r}")
        out[k] = v
    return out


def _check_start(camera, position, rotation, X, margin, names, where):
    slack = camera.fov_slacks((X - position) @ rotation).min(axis=1)
    bad = np.flatnonzero(slack <= margin)
    if bad.size:
        i = int(bad[0])
        nm = names[i] if i < len(names) and names[i] else ""
        label = f"target {i}" + (f" ({nm!r})" if nm else "")
        extra = f" <= safety margin {margin:g} m" if margin > 0 else ""
        more = f" ({bad.size - 1} more)" if bad.size > 1 else ""
        raise InputError(
            f"{where}: {label} at {np.round(X[i], 6).tolist()} is outside the field of view at the start "
            f"(signed margin {slack[i]:.4g} m{extra}){more}"
        )


def _validate(p: Problem, where: str):
    """Checks for programmatic construction (files are checked key by key in from_dict)."""
    set_ = lambda k, v: object.__setattr__(p, k, v)  # noqa: E731
    if not isinstance(p.camera, StereoCamera):
        raise InputError(f"{where}: camera must be a StereoCamera")
    r = np.asarray(p.position, float)
    if r.shape != (3,) or not np.all(np.isfinite(r)):
        raise InputError(f"{where}: camera position must be 3 finite numbers, got shape {r.shape}")
    set_("position", r.copy())
    set_("rotation", as_rotation(p.rotation, f"{where}: camera rotation").copy())
    X = np.asarray(p.targets, float)
    if X.ndim != 2 or X.shape[1] != 3 or X.shape[0] == 0 or not np.all(np.isfinite(X)):
        raise InputError(f"{where}: targets must be a finite (n, 3) array with n >= 1, got shape {X.shape}")
    C = np.asarray(p.covariances, float)
    if C.shape != (X.shape[0], 3, 3):
        raise InputError(f"{where}: covariances must have shape ({X.shape[0]}, 3, 3), got {C.shape}")
    for i in range(C.shape[0]):
        as_spd(C[i], f"{where}: covariance of target {i}")
    set_("targets", X.copy())
    set_("covariances", C.copy())
    if p.objective not in OBJECTIVES:
        raise InputError(f"{where}: unknown objective {p.objective!r}; expected one of {', '.join(OBJECTIVES)}")
    if p.criterion not in CRITERIA:
        raise InputError(f"{where}: unknown criterion {p.criterion!r}; expected one of {', '.join(CRITERIA)}")
    for k, positive in (("max_travel", True), ("rho", True), ("gain", True), ("margin", False)):
        v = float(getattr(p, k))
        if not math.isfinite(v) or v < 0 or (positive and v == 0):
            raise InputError(f"{where}: {k} must be {'positive' if positive else '>= 0'}, got {v}")
        set_(k, v)
    names = tuple(str(s) for s in p.target_names) if p.target_names else ("",) * X.shape[0]
    if len(names) != X.shape[0]:
        raise InputError(f"{where}: {len(names)} target names for {X.shape[0]} targets")
    set_("target_names", names)
    set_("barrier_options", dict(p.barrier_options))
    set_("nlp_options", dict(p.nlp_options))
    _check_start(p.camera, r, p.rotation, X, p.margin, names, where)


def bundled_problems(directory=None) -> list[Path]:
    """The problem files in ``problems/`` (sorted), skipping simulation scenario files."""
    d = PROBLEMS_DIR if directory is None else Path(directory)
    return [f for f in sorted(d.glob("*.toml")) if not is_scenario_file(f)]


def is_scenario_file(path) -> bool:
    """Whether a TOML file is a simulation scenario (a top-level ``scenario`` key/table)."""
    try:
        return "scenario" in load_toml(path)
    except InputError:
        return False


# ------------------------------------------------------------------------------- random instances
def random_spd(rng, std_min: float, std_max: float) -> np.ndarray:
    """A random SPD 3x3 covariance with standard deviations log-uniform in [std_min, std_max] (m)."""
    Q, Rm = np.linalg.qr(rng.normal(size=(3, 3)))
    Q = Q @ np.diag(np.sign(np.diag(Rm)))
    s = np.exp(rng.uniform(np.log(std_min), np.log(std_max), 3))
    C = Q @ np.diag(s**2) @ Q.T
    return 0.5 * (C + C.T)


def random_problem(rng, n: int | None = None, kind: str = "easy", camera: StereoCamera | None = None,
                   name: str | None = None, max_tries: int = 1000) -> Problem:
    """A random feasible instance: the camera 3-5 m from the targets' centroid and looking at it.

    ``kind = "easy"``: targets well inside the view (x, y within 40 % of the half-widths of the view
    at their depth), a random objective, the paper's travel budget of 1/30 m: the view is realizable
    with a wide margin. Covariances: random orientations, standard deviations 3 mm - 2 cm.

    ``kind = "binding"`` (n >= 3), built like ``problems/fov_binding.toml``: an even number of
    well-localized targets near the edges of the view, in pairs on opposite sides (the first two
    pairs at opposite corners, any others on an edge), with 2-6 cm of signed slack, and one or two
    targets near the centre, the first poorly localized (4-6 cm in every direction) so that the
    supremum objective picks it; a step of max_travel = 0.1 m (1 m/s at 10 fps). Closing in on the
    objective by up to 0.1 m shrinks the view by up to ~0.07 m on every side, so the field of view
    usually binds (not always: the next best view may also move sideways).

    In both, every target starts inside the signed field of view with at least 2 cm of slack and the
    targets' centroid is on the optical axis. ``n`` defaults to 3-8.
    """
    if kind not in ("easy", "binding"):
        raise InputError(f"unknown random problem kind {kind!r}; expected 'easy' or 'binding'")
    camera = paper_camera() if camera is None else camera
    if n is None:
        n = int(rng.integers(3, 9))
    n = int(n)
    if n < 1 or (kind == "binding" and n < 3):
        raise InputError(f"random {kind} problem needs n >= {3 if kind == 'binding' else 1}, got {n}")
    a = camera.width / (2 * camera.focal)  # half-width of the view per metre of depth
    b2 = camera.baseline / 2
    for _ in range(max_tries):
        zc = rng.uniform(3.0, 5.0)
        z = zc + rng.uniform(-0.5, 0.5, n)
        if kind == "easy":
            P = np.stack([rng.uniform(-0.4, 0.4, n) * (a * z - b2), rng.uniform(-0.4, 0.4, n) * (a * z), z], axis=1)
            P[:, :2] -= P[:, :2].mean(axis=0)  # centroid on the optical axis
            C = np.array([random_spd(rng, 0.003, 0.02) for _ in range(n)])
            objective, max_travel = str(rng.choice(OBJECTIVES)), DEFAULT_MAX_TRAVEL
        else:
            m = 2 * ((n - 1) // 2)  # targets near the edges, in pairs on opposite sides
            c = n - m  # one or two near the centre
            zz = z[c:]
            pair = np.arange(m) // 2
            flip = np.where(np.arange(m) % 2 == 0, 1.0, -1.0)  # the second of a pair opposite the first
            sx = flip * rng.choice([1.0, -1.0])
            sy = flip * np.where(pair % 2 == 0, 1.0, -1.0) * rng.choice([1.0, -1.0])
            slack = rng.uniform(0.02, 0.06, (m, 2))
            x = sx * (a * zz - b2 - slack[:, 0])
            y = sy * (a * zz - slack[:, 1])
            # the first two pairs at corners, any others on an edge (left/right or top/bottom only)
            edge = np.where(pair < 2, 0, np.repeat(rng.integers(1, 3, m // 2), 2)[:m])
            y = np.where(edge == 1, y * rng.uniform(0.0, 0.7, m), y)
            x = np.where(edge == 2, x * rng.uniform(0.0, 0.7, m), x)
            P = np.empty((n, 3))
            P[c:] = np.stack([x, y, zz], axis=1)
            # the central target(s) put the centroid on the optical axis
            centre = -np.array([x.sum(), y.sum()]) / c
            d = rng.uniform(-0.2, 0.2, 2) * np.array([a * z[0] - b2, a * z[0]]) if c == 2 else np.zeros(2)
            P[0] = [*(centre + d), z[0]]
            if c == 2:
                P[1] = [*(centre - d), z[1]]
            if np.any(np.abs(P[:c, :2]) > 0.4 * (a * P[:c, 2:3] - np.array([b2, 0.0]))):
                continue
            s0 = rng.uniform(0.04, 0.06)
            C = np.array([s0**2 * np.eye(3) + random_spd(rng, 0.001, 0.005)]
                         + [random_spd(rng, 0.003, 0.02) for _ in range(n - 1)])
            objective, max_travel = "supremum", 0.1
        if camera.fov_slacks(P).min() < 0.02:
            continue
        u = rng.normal(size=3)
        u /= np.linalg.norm(u)
        if abs(u[2]) > 0.9:  # keep away from looking straight up or down (look_at's roll convention)
            continue
        zbar = float(P[:, 2].mean())
        r = zbar * u  # the centroid is the world origin
        R = look_at_rotation(r, np.zeros(3))
        X = P @ R.T + r
        return Problem(
            name=name or f"random-{kind}-{n}",
            camera=camera,
            position=r,
            rotation=R,
            targets=X,
            covariances=C,
            objective=objective,
            criterion="trace",
            max_travel=max_travel,
        )
    raise SolverError(f"could not draw a feasible random {kind} problem in {max_tries} tries")


# ---------------------------------------------------------------------------------------- solving
@dataclass
class SolveResult:
    """The two stages on one problem: the relative next best view and its realization(s).

    ``results`` maps each method that was run ("barrier", "nlp") to its :class:`Realization`.
    ``objective_target`` is the supremum's target index (0-based), None for the centroid.
    """

    problem: str
    objective: str
    criterion: str
    objective_target: int | None
    objective_position: np.ndarray
    nbv: NBVResult
    spec: RealizationSpec
    results: dict

    @property
    def success(self) -> bool:
        return all(res.success for res in self.results.values())

    def failures(self) -> list[Realization]:
        return [res for res in self.results.values() if not res.success]

    def to_dict(self) -> dict:
        """The JSON object of ``mnbv solve --json`` (non-finite floats become null)."""
        d = {
            "problem": self.problem,
            "objective": self.objective,
            "criterion": self.criterion,
            "objective_target": None if self.objective_target is None else int(self.objective_target),
            "relative": {
                "start": [float(v) for v in self.nbv.start],
                "next_best_view": [float(v) for v in self.nbv.position],
                "value_before": float(self.nbv.value_before),
                "value_after": float(self.nbv.value_after),
            },
        }
        for m in METHODS:
            if m in self.results:
                d[m] = self.results[m].to_dict()
        return _finite_or_null(d)


def _finite_or_null(obj):
    if isinstance(obj, dict):
        return {k: _finite_or_null(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_finite_or_null(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def _methods(method: str) -> tuple:
    if method == "both":
        return METHODS
    if method in METHODS:
        return (method,)
    raise InputError(f"unknown method {method!r}; expected barrier, nlp or both")


def _failed(method: str, spec: RealizationSpec, err: Exception, seconds: float) -> Realization:
    """A method that raised SolverError: reported at the start pose with status 'error', success False."""
    psi, psi_hat, margin = evaluate(spec, spec.position, spec.rotation)
    msg = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
    return Realization(method, "error", False, spec.position.copy(), spec.rotation.copy(), psi, psi_hat,
                       margin, 0, seconds, message=msg)


def realize(spec: RealizationSpec, method: str, options: dict | None = None) -> Realization:
    """Run one realization method ("barrier" or "nlp") on a spec with the given keyword options.

    A :class:`SolverError` raised by the method becomes a Realization with status "error" and
    ``success = False`` (at the start pose); an :class:`InputError` propagates.
    """
    import time

    options = dict(options or {})
    t0 = time.perf_counter()
    try:
        if method == "barrier":
            from mnbv_opt.realize_flow import realize_flow

            return realize_flow(spec, **options)
        if method == "nlp":
            from mnbv_opt.realize_nlp import realize_nlp

            return realize_nlp(spec, **options)
    except SolverError as e:
        return _failed(method, spec, e, time.perf_counter() - t0)
    raise InputError(f"unknown method {method!r}; expected one of {', '.join(METHODS)}")


def solve(problem: Problem, method: str = "both") -> SolveResult:
    """Solve one mNBV instance.

    1. The objective's prior (5) or (6) from the targets' predicted positions and covariances.
    2. Its current relative position ``start = Rᵀ(x̂_o − r)`` and the relative next best view
       ``next_best_view(camera, prior, start, R, max_travel, criterion)``.
    3. ``RealizationSpec(view = p_o, targets = every target, objective = x̂_o, rho, gain, margin)``
       realized by ``method``: "barrier" (the paper's gradient flow), "nlp" (Ipopt) or "both".

    Raises InputError for a bad method or an instance that starts infeasible. A realization that
    fails is returned with ``success = False`` (see :attr:`SolveResult.success`), never raised.
    """
    if not isinstance(problem, Problem):
        raise InputError(f"solve expects a Problem, got {type(problem).__name__}")
    methods = _methods(method)
    prior = problem.prior()
    start = problem.rotation.T @ (prior.position - problem.position)
    if not start[2] > 0:
        raise InputError(f"{problem.name}: the objective is behind the camera at the start (z = {start[2]:.4g} m)")
    nbv = next_best_view(problem.camera, prior.covariance, start, problem.rotation,
                         max_travel=problem.max_travel, criterion=problem.criterion)
    spec = problem.realization_spec(nbv.position, prior.position)
    try:
        spec.check_start()
    except InputError as e:
        raise InputError(f"{problem.name}: {e}") from None
    options = {"barrier": problem.barrier_options, "nlp": problem.nlp_options}
    results = {m: realize(spec, m, options[m]) for m in methods}
    return SolveResult(
        problem=problem.name,
        objective=problem.objective,
        criterion=problem.criterion,
        objective_target=prior.target,
        objective_position=np.asarray(prior.position, float).copy(),
        nbv=nbv,
        spec=spec,
        results=results,
    )
