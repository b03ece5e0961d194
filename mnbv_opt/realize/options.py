"""Options of the two realization methods, as frozen dataclasses that own their defaults and checks.

:class:`FlowOptions` configures the paper's barrier gradient flow (:func:`mnbv_opt.realize.flow.realize_flow`),
:class:`NLPOptions` the Ipopt NLP (:func:`mnbv_opt.realize.nlp.realize_nlp`). Each validates itself on
construction (a bad value is an :class:`~mnbv_opt.errors.InputError` naming the field) and can be
read from a TOML table (``[planner.flow]``, ``[planner.nlp]`` with ``[planner.nlp.ipopt]``) by
``from_table``, which rejects unknown keys. The defaults are written here and nowhere else.

The barrier weight ρ and gain K of (19)-(20) belong to the instance (:class:`~mnbv_opt.realize.spec.RealizationSpec`),
since the NLP reports ψ̂ with the same ρ; their defaults, the paper's, are :data:`RHO` and :data:`GAIN`.

(Just over 500 lines and kept as one file: it is the one home of every realization default and
check, which the module's readers look up side by side; the Ipopt option checks are most of it.)
"""

from __future__ import annotations

import contextlib
import difflib
import io
import math
import re
import threading
from dataclasses import dataclass, fields, replace

from mnbv_opt.errors import InputError

#: the paper's barrier weight ρ of (19) and gain K of (20a) (Section V)
RHO = 1e-2
GAIN = 0.1

#: the flow's step-control constants that are not options (see :mod:`mnbv_opt.realize.flow_graph`):
#: the largest growth of Δt after an accepted step, the shrink factor after a rejected one, and a
#: Δt cap (a guard: the error control keeps Δt far below it)
GROW = 2.0
SHRINK = 0.2
DT_MAX = 1e3


#: the order of the flow's scalar stop and step-control parameters in its compiled graph (the fields of
#: FlowOptions and the three constants above)
STOP_PARAMETERS = ("grad_tol", "psi_tol", "max_iter", "grow", "shrink", "dt_max", "view_tol", "stall_rtol",
                   "stall_steps", "stall_hat_rtol", "balance_tol", "step_tol", "floor_factor")

#: the hybrid loop's frame stops (:meth:`FlowOptions.for_frames`, the scenario's ``[planner] frame_stop``):
#: the settings of the four "view realized" stops of each. Every rule also ends a frame at its travel limit.
#:
#: - ``"view_tol"``: ψ (13) below 1 mm² (1e-6 m²). Below the barrier's floor on ψ in nearly every frame,
#:   so frames end at the travel limit (the rule of the studies so far);
#: - ``"floor"``: ψ within :data:`FLOOR_FACTOR` of the barrier's own floor on ψ at the current pose
#:   (:func:`mnbv_opt.realize.flow_graph.psi_floor`), or below 1 mm²;
#: - ``"balance"``: the single-instance balance stop (20 accepted steps in a row at which the barrier
#:   holds ψ), or ψ below 1 mm².
FRAME_STOPS = {
    "view_tol": {"view_tol": 1e-6, "floor_factor": 0.0, "balance_tol": 0.0, "stall_steps": 0},
    "floor": {"view_tol": 1e-6, "floor_factor": 1.5, "balance_tol": 0.0, "stall_steps": 0},
    "balance": {"view_tol": 1e-6, "floor_factor": 0.0, "balance_tol": 5e-2, "stall_steps": 0},
}
#: the factor of the ``"floor"`` frame stop: ψ ≤ FLOOR_FACTOR · ψ_floor (see FRAME_STOPS)
FLOOR_FACTOR = FRAME_STOPS["floor"]["floor_factor"]


def frame_stop_settings(stop: str) -> dict:
    """The stop settings of the frame stop ``stop`` (:data:`FRAME_STOPS`); an :class:`InputError`
    naming the choices for an unknown name."""
    kw = FRAME_STOPS.get(stop) if isinstance(stop, str) else None
    if kw is None:
        raise InputError(f"unknown frame stop {stop!r}; expected one of {', '.join(FRAME_STOPS)}")
    return dict(kw)


def _check_nonneg(name: str, v) -> float:
    try:
        v = float(v)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a number, got {v!r}") from None
    if not (v >= 0 and math.isfinite(v)):
        raise InputError(f"{name} must be a finite number >= 0, got {v}")
    return v


def _check_turn(v) -> float | None:
    """A rotation limit (rad): a number >= 0, None or +inf (no limit, stored as None)."""
    if v is None:
        return None
    try:
        f = float(v)
    except (TypeError, ValueError):
        raise InputError(f"max_turn must be a number of radians, got {v!r}") from None
    if f == math.inf:
        return None
    return _check_nonneg("max_turn", f)


def _check_count(name: str, v, minimum: int = 0) -> int:
    ok = not isinstance(v, bool)
    try:
        ok = ok and float(v).is_integer() and int(v) >= minimum
    except (TypeError, ValueError, OverflowError):
        ok = False
    if not ok:
        raise InputError(f"{name} must be an integer >= {minimum}, got {v!r}")
    return int(v)


@dataclass(frozen=True)
class FlowOptions:
    """Stops, step control and execution of the barrier gradient flow (20).

    Parameters
    ----------
    max_iter : int
        Cap on the steps attempted (accepted and rejected).
    grad_tol : float
        Stop when :math:`\\sqrt{|\\nabla_r \\hat\\psi|^2 + \\|\\nabla_R \\hat\\psi\\|_F^2}` falls below it.
    psi_tol : float
        Stop when an accepted step lowers ψ̂ by less, or the first-order decrease of the next
        (shrunk) step after a rejection is below it.
    view_tol : float
        Stop ("converged") once ψ (13) is below this (m²): the view is realized. 0: off.
    stall_steps, stall_rtol, stall_hat_rtol : int, float, float
        Stall stop: ``stall_steps`` accepted steps in a row with ψ down by less than the relative
        ``stall_rtol`` and ψ̂ falling at a relative rate below ``stall_hat_rtol`` per unit of flow
        time. ``stall_steps = 0``: off.
    balance_tol : float
        Balance stop: the barrier holds ψ at its floor (the flow changes ψ at less than this
        fraction of the rate ψ alone would, for 20 accepted steps in a row; see
        :mod:`mnbv_opt.realize.flow_graph`). 0: off.
    floor_factor : float
        Floor stop: ψ at most this times its floor at the current pose, ``|∇_r ψ̂ - ∇_r ψ|² / 4``, the
        ψ at which the barrier's push balances ψ's pull (:func:`mnbv_opt.realize.flow_graph.psi_floor`).
        0: off (the default); the hybrid loop's ``"floor"`` frame stop uses :data:`FLOOR_FACTOR`.
    step_tol : float
        Local error per step of the integration (m of camera position and of the view's lever).
        0: no error control.
    dt0 : float
        Initial flow step Δt.
    max_travel : float or None
        Cap on the camera's path length (m) of a single realization; None: no cap. The hybrid loop
        passes each frame's own limit instead.
    max_turn : float or None
        Cap on the camera's rotation (rad) of a single realization: the rotation angles of the
        accepted steps summed (which bounds the angle of ``R_startᵀ R_end``); None (or inf): no cap. As
        with the travel, a step that would exceed it is shortened to end on it and the flow stops
        there (status ``"turn_limit"``); the hybrid loop passes each frame's own limit instead.
    chunk : int or None
        Steps per compiled call (None: by the target count); it does not change the result.
    native : bool or None
        Compiled C (True), CasADi's virtual machine (False) or whichever is available (None).
    """

    max_iter: int = 20000
    grad_tol: float = 1e-10
    psi_tol: float = 1e-14
    view_tol: float = 0.0
    stall_steps: int = 50
    stall_rtol: float = 1e-3
    stall_hat_rtol: float = 1e-5
    balance_tol: float = 5e-2
    floor_factor: float = 0.0
    step_tol: float = 1e-4
    dt0: float = 0.2
    max_travel: float | None = None
    max_turn: float | None = None
    chunk: int | None = None
    native: bool | None = None

    def __post_init__(self):
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731
        set_("max_iter", _check_count("max_iter", self.max_iter))
        set_("stall_steps", _check_count("stall_steps", self.stall_steps))
        for k in ("grad_tol", "psi_tol", "view_tol", "stall_rtol", "stall_hat_rtol", "balance_tol", "step_tol",
                  "floor_factor"):
            set_(k, _check_nonneg(k, getattr(self, k)))
        dt0 = _check_nonneg("dt0", self.dt0)
        if dt0 <= 0:
            raise InputError(f"dt0 must be positive, got {dt0}")
        set_("dt0", dt0)
        if self.max_travel is not None:
            set_("max_travel", _check_nonneg("max_travel", self.max_travel))
        set_("max_turn", _check_turn(self.max_turn))
        if self.chunk is not None:
            set_("chunk", _check_count("chunk", self.chunk, 1))
        if self.native is not None and not isinstance(self.native, bool):
            raise InputError(f"native must be true, false or unset, got {self.native!r}")

    @classmethod
    def for_frames(cls, stop: str = "view_tol", **overrides) -> FlowOptions:
        """The hybrid loop's flow: as the paper's frame, "move until the view is realized or the
        maximum distance is reached", with "realized" as the frame stop ``stop`` says
        (:data:`FRAME_STOPS`): ``"view_tol"`` (the default, the rule of the studies so far) ψ below
        1 mm² (``view_tol = 1e-6``); ``"floor"`` ψ within :data:`FLOOR_FACTOR` of the barrier's floor
        on ψ, or below 1 mm²; ``"balance"`` the balance stop. The other single-instance stops are off.
        ``overrides``: fields changed on top."""
        return cls(**{**frame_stop_settings(stop), **overrides})

    @property
    def frame_stop(self) -> str:
        """The frame stop these options are (a name of :data:`FRAME_STOPS`), by their four stop
        settings; ``"custom"`` for any other combination."""
        mine = {k: getattr(self, k) for k in FRAME_STOPS["view_tol"]}
        return next((name for name, kw in FRAME_STOPS.items() if kw == mine), "custom")

    def with_(self, **changes) -> FlowOptions:
        """A validated copy with some fields changed."""
        return replace(self, **changes) if changes else self

    def stop_vector(self) -> tuple[float, ...]:
        """The scalar stop and step-control parameters in the compiled flow's layout,
        :data:`STOP_PARAMETERS` (the tail of :data:`mnbv_opt.realize.flow_graph.PAR`), by name."""
        fixed = {"grow": GROW, "shrink": SHRINK, "dt_max": DT_MAX}
        return tuple(float(fixed[k] if k in fixed else getattr(self, k)) for k in STOP_PARAMETERS)

    @classmethod
    def from_table(cls, t, base: FlowOptions | None = None) -> FlowOptions:
        """Read the keys of a TOML table (:class:`~mnbv_opt.io.tomlfile.Table`) over ``base``
        (default: the defaults); an unknown key is an error naming it."""
        base = cls() if base is None else base
        kw = {}
        for f in fields(cls):
            if not t.has(f.name):
                continue
            if f.name in ("native",):
                v = t.raw(f.name)
                if not isinstance(v, bool):
                    raise InputError(f"{t.where}: '{f.name}' must be true or false, got {v!r}")
            elif f.name in ("max_iter", "stall_steps", "chunk"):
                v = t.number(f.name, integer=True, nonnegative=True)
            else:
                v = t.number(f.name, nonnegative=True)
            kw[f.name] = v
        t.done()
        try:
            return replace(base, **kw)
        except InputError as e:
            raise InputError(f"{t.where}: {e}") from None


#: Ipopt options of the NLP; every key can be overridden through :attr:`NLPOptions.ipopt`
IPOPT_DEFAULTS = {
    "print_level": 0,
    "sb": "yes",
    "linear_solver": "mumps",
    "bound_relax_factor": 0.0,
    "mu_strategy": "adaptive",
    "mu_oracle": "loqo",  # the adaptive μ by LOQO's rule: fewer linear solves per iteration than the quality function
    "fast_step_computation": "yes",  # no residual check of the (tiny, well-scaled) KKT solves: ~8 % per solve
    "max_iter": 500,
}


# ------------------------------------------------------------------------------- Ipopt option checks
#: Ipopt's integers are 32-bit: an integer option outside this range is refused (CasADi would wrap it)
IPOPT_INT_MAX = 2**31 - 1
_IPOPT_LOCK = threading.RLock()
_IPOPT_TYPES: dict | None = None
#: check_ipopt_options' answers per input (names, value types and values)
_IPOPT_CHECKED: dict = {}
#: verdicts of :func:`_probe_ipopt` per option set: None (valid) or the one-line reason
_IPOPT_VERDICTS: dict = {}
#: options the probe's one-off solve adds unless the user sets them (a wall-time guard)
_PROBE_GUARD = {"max_wall_time": 5.0}


def _capture_stdout(fn):
    """Run ``fn()`` with Python's stdout captured (CasADi prints Ipopt's messages through it);
    returns ``(result or the exception raised, captured text)``."""
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        try:
            res = fn()
        except Exception as e:  # noqa: BLE001 - the caller reads the exception
            res = e
    return res, buf.getvalue()


def _probe_nlp():
    import casadi as ca

    x = ca.SX.sym("x", 2)
    return {"x": x, "f": (x[0] - 1) ** 2 + (x[1] - 2) ** 2, "g": x[0] + x[1]}


def ipopt_option_types() -> dict:
    """Ipopt's documented options, ``name -> "integer" | "real" | "string"``, as Ipopt itself lists
    them: the documentation it prints (``print_options_documentation`` in doxygen mode, advanced
    options included) when a one-variable ``nlpsol`` is built. Read once per process (about 40 ms)
    and only when Ipopt options are given. Options Ipopt leaves undocumented (``sb``) are not
    listed; :func:`check_ipopt_options` lets Ipopt itself judge those. (The dict is shared: do
    not change it.)"""
    global _IPOPT_TYPES
    if _IPOPT_TYPES is not None:
        return _IPOPT_TYPES
    with _IPOPT_LOCK:
        if _IPOPT_TYPES is None:
            import casadi as ca

            opts = {"print_options_documentation": "yes", "print_advanced_options": "yes",
                    "print_options_mode": "doxygen", "sb": "yes"}  # (print_level 0 would silence it)
            _, text = _capture_stdout(lambda: ca.nlpsol("mnbv_ipopt_doc", "ipopt", _probe_nlp(),
                                                        {"ipopt": opts, "print_time": False}))
            types = {}
            for chunk in text.split("\\anchor OPT_")[1:]:
                name = chunk.split(None, 1)[0]
                m = re.search(r"this (integer|real|string) option", chunk)
                if m:
                    types[name] = m.group(1)
            _IPOPT_TYPES = types  # empty if this Ipopt prints no documentation: the probe alone judges
        return _IPOPT_TYPES


def _casadi_option_names() -> frozenset:
    from mnbv_opt.realize.nlp_graph import _CASADI_OPTS  # the nlpsol-level names the NLP passes to CasADi

    return frozenset(_CASADI_OPTS)


def _check_casadi_option(name: str, v):
    import casadi as ca

    kind = ca.nlpsol_option_type("ipopt", name)
    if kind == "OT_BOOL":
        if not isinstance(v, bool):
            raise InputError(f"CasADi option '{name}' must be true or false, got {v!r}")
        return v
    if kind == "OT_STRING":
        if not isinstance(v, str):
            raise InputError(f"CasADi option '{name}' must be a string, got {v!r}")
        return v
    raise InputError(f"CasADi option '{name}' takes a {kind[3:].lower()}, which cannot be given here")


def _check_ipopt_value(name: str, v, types: dict):
    """The value of one Ipopt option, checked against its documented type (a whole number for an
    integer option, a finite number for a real one, a string for a string one)."""
    kind = types.get(name)
    if isinstance(v, bool):
        raise InputError(f"Ipopt option '{name}' has no true/false setting (Ipopt spells them \"yes\"/\"no\"), got {v!r}")
    if isinstance(v, (int, float)) and not isinstance(v, str):
        if isinstance(v, float) and not math.isfinite(v):
            raise InputError(f"Ipopt option '{name}' must be finite, got {v!r}")
        if kind == "string":
            raise InputError(f"Ipopt option '{name}' takes a string, got {v!r}")
        if kind == "real":
            return float(v)
        if kind == "integer" or isinstance(v, int):
            if not float(v).is_integer():
                raise InputError(f"Ipopt option '{name}' must be a whole number, got {v!r}")
            if abs(v) > IPOPT_INT_MAX:
                raise InputError(f"Ipopt option '{name}' must be an integer within ±{IPOPT_INT_MAX}, got {v!r}")
            return int(v)
        return float(v)
    if isinstance(v, str):
        if kind in ("integer", "real"):
            raise InputError(f"Ipopt option '{name}' takes {'an integer' if kind == 'integer' else 'a number'}, got {v!r}")
        return v
    raise InputError(f"Ipopt option '{name}' must be a number or a string, got {v!r}")


def _probe_ipopt(items: tuple) -> str | None:
    """Build (and solve once) a two-variable Ipopt problem with :data:`IPOPT_DEFAULTS` and ``items``:
    Ipopt checks every name, type and range when the solver is built, and loads the linear solver
    (e.g. HSL's ``ma27``) when it solves. Returns None when Ipopt accepts the options, else a
    one-line reason. About 5-10 ms per new option set, cached."""
    import casadi as ca

    ipopt = {**IPOPT_DEFAULTS, **dict(items)}
    for k, v in _PROBE_GUARD.items():
        ipopt.setdefault(k, v)

    def run(opts):
        S = ca.nlpsol("mnbv_ipopt_probe", "ipopt", _probe_nlp(),
                      {"ipopt": opts, "print_time": False, "error_on_fail": False})
        S(x0=0, lbg=-10, ubg=10)
        return str(S.stats().get("return_status", ""))

    res, text = _capture_stdout(lambda: run(ipopt))
    if isinstance(res, Exception):
        msg = str(res)
        m = re.search(r"No such IPOPT option: (\S+)", msg)
        if m:
            name = m.group(1)
            near = difflib.get_close_matches(name, list(ipopt_option_types()), n=1)
            return f"unknown Ipopt option '{name}'" + (f" (did you mean '{near[0]}'?)" if near else "")
        m = re.search(r'Setting: "(.*)" is not a valid setting for Option: (\S+?)\.', text)
        if m:
            value, name = m.group(1), m.group(2)
            rng = re.search(r"^\s*(\S+)\s*(<=?)\s*\(.*\)\s*(<=?)\s*(\S+)\s*$", text, re.M)
            valid = re.findall(r"^\t(\S+) \(", text.split("Valid Settings:", 1)[1], re.M) if "Valid Settings:" in text else []
            extra = (f" (valid: {', '.join(valid)})" if valid else
                     f" (valid: {rng.group(1)} {rng.group(2)} {name} {rng.group(3)} {rng.group(4)})" if rng else "")
            return f"Ipopt option '{name}': {value!r} is not a valid setting{extra}"
        last = [ln.strip() for ln in msg.strip().splitlines() if ln.strip()]
        return "Ipopt refused the options: " + (last[-1] if last else type(res).__name__)
    if res == "Invalid_Option":  # refused when the solve started (a linear solver that is not installed, ...)
        _, text = _capture_stdout(lambda: run({**ipopt, "print_level": 5}))
        m = re.search(r"Exception message: (.*)", text)
        why = m.group(1).strip() if m else "no reason given"
        return f"Ipopt refused the options when a solve started (Invalid_Option): {why}"
    return None


def check_ipopt_options(items) -> tuple:
    """Check Ipopt options (``(name, value)`` pairs) before any work: return them with numbers
    normalized (int for Ipopt's integer options, float for its real ones) or raise
    :class:`InputError` naming the option.

    Names: Ipopt's own (``"max_iter"`` or ``"ipopt.max_iter"``) or the nlpsol-level ones CasADi
    takes (``print_time``, ``expand``, ...; true/false or a string). Types: by Ipopt's documented
    option list (:func:`ipopt_option_types`): an integer option takes a whole number within
    ±(2³¹ - 1), a real one a finite number, a string one a string; true/false is refused (Ipopt
    says "yes"/"no"). Names and values: Ipopt's verdict when a tiny solver is built with the
    options over :data:`IPOPT_DEFAULTS` and solved once (:func:`_probe_ipopt`): unknown names,
    out-of-range numbers, invalid settings and linear solvers that cannot be loaded are refused.
    The verdict is cached per option set; the cost is about 40 ms once per process (the option
    list) plus 5-10 ms per new option set, and nothing for no options.
    """
    items = tuple(items)
    if not items:
        return ()
    try:  # the hot path: options already checked (NLPOptions.with_ in every frame of the loop)
        memo = tuple((k, type(v), v) for k, v in items)
        hit = _IPOPT_CHECKED.get(memo)
    except (TypeError, ValueError):  # not hashable (a list value, ...): checked below, not memoized
        memo = hit = None
    if hit is not None:
        return hit
    out, ipopt_level, seen = [], [], {}
    casadi_names = _casadi_option_names()
    types = None
    for k, v in items:
        if not isinstance(k, str) or not k:
            raise InputError(f"Ipopt option names must be non-empty strings, got {k!r}")
        name = k[6:] if k.startswith("ipopt.") else k
        if name in seen:
            raise InputError(f"Ipopt option '{name}' is given twice ('{seen[name]}' and '{k}')")
        seen[name] = k
        if k == name and name in casadi_names:
            out.append((k, _check_casadi_option(name, v)))
            continue
        if types is None:
            types = ipopt_option_types()
        v = _check_ipopt_value(name, v, types)
        ipopt_level.append((name, v))
        out.append((k, v))
    if ipopt_level:
        key = tuple(sorted(ipopt_level, key=lambda kv: kv[0]))
        key = tuple((k, type(v).__name__, v) for k, v in key)
        with _IPOPT_LOCK:
            if key not in _IPOPT_VERDICTS:
                _IPOPT_VERDICTS[key] = _probe_ipopt(tuple(ipopt_level))
            why = _IPOPT_VERDICTS[key]
        if why is not None:
            raise InputError(why)
    out = tuple(out)
    if memo is not None:
        _IPOPT_CHECKED[memo] = out
    return out


@dataclass(frozen=True)
class NLPOptions:
    """Options of the Ipopt realization NLP.

    Parameters
    ----------
    motion_weight : float
        μ_m of the motion term ``μ_m (‖r - r0‖² + ‖R - R0‖_F²)`` that picks the least motion among
        ψ's minimizers.
    tol : float
        Ipopt's ``tol``.
    max_travel : float or None
        ``‖r - r0‖ <= max_travel`` as a constraint of a single realization; None: no limit (the
        hybrid loop passes each frame's own limit).
    max_turn : float or None
        The rotation limit (rad) as the constraint ``tr(R0ᵀ R) >= 1 + 2 cos(max_turn)`` (the angle of
        ``R0ᵀ R`` at most ``max_turn``); None, inf or any value >= π: no limit (the hybrid loop
        passes each frame's own limit).
    ipopt : tuple of (name, value) pairs
        Ipopt options over :data:`IPOPT_DEFAULTS` (``"max_iter"`` or ``"ipopt.max_iter"``); the
        nlpsol-level names (``print_time``, ``jit``, ...) go to CasADi. A dict is accepted. Checked
        on construction by :func:`check_ipopt_options` against Ipopt's own option list, types and
        valid settings, whether or not the NLP is then run.
    """

    motion_weight: float = 1e-6
    tol: float = 1e-10
    max_travel: float | None = None
    ipopt: tuple = ()
    max_turn: float | None = None

    def __post_init__(self):
        object.__setattr__(self, "motion_weight", _check_nonneg("motion_weight", self.motion_weight))
        tol = _check_nonneg("tol", self.tol)
        if tol <= 0:
            raise InputError(f"tol must be positive, got {tol}")
        object.__setattr__(self, "tol", tol)
        if self.max_travel is not None:
            object.__setattr__(self, "max_travel", _check_nonneg("max_travel", self.max_travel))
        object.__setattr__(self, "max_turn", _check_turn(self.max_turn))
        items = self.ipopt.items() if isinstance(self.ipopt, dict) else self.ipopt
        try:
            items = tuple((k, v) for k, v in items)
        except (TypeError, ValueError):
            raise InputError(f"ipopt options must be name-value pairs, got {self.ipopt!r}") from None
        object.__setattr__(self, "ipopt", check_ipopt_options(items))

    @property
    def ipopt_options(self) -> dict:
        """The Ipopt option overrides as a dict."""
        return dict(self.ipopt)

    def with_(self, **changes) -> NLPOptions:
        """A validated copy with some fields changed."""
        return replace(self, **changes) if changes else self

    @classmethod
    def from_table(cls, t, base: NLPOptions | None = None) -> NLPOptions:
        """Read ``motion_weight``, ``tol``, ``max_travel``, ``max_turn`` and the sub-table ``ipopt`` of a TOML table."""
        base = cls() if base is None else base
        kw = {}
        if t.has("motion_weight"):
            kw["motion_weight"] = t.number("motion_weight", nonnegative=True)
        if t.has("tol"):
            kw["tol"] = t.number("tol", positive=True)
        for k in ("max_travel", "max_turn"):
            if t.has(k):
                kw[k] = t.number(k, nonnegative=True)
        if t.has("ipopt"):
            it = t.table("ipopt")
            for k in it.data:
                it.raw(k)
            try:
                kw["ipopt"] = check_ipopt_options(tuple(it.data.items()))
            except InputError as e:
                raise InputError(f"{it.where}: {e}") from None
        t.done()
        try:
            return replace(base, **kw)
        except InputError as e:
            raise InputError(f"{t.where}: {e}") from None


__all__ = ["FlowOptions", "NLPOptions", "RHO", "GAIN", "FRAME_STOPS", "FLOOR_FACTOR", "frame_stop_settings",
           "IPOPT_DEFAULTS", "check_ipopt_options", "ipopt_option_types"]
