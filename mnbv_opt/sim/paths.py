"""The targets' true paths of a scenario file (:mod:`mnbv_opt.sim.scenarios`): the path kinds of its
``[[targets]]`` tables, the ``[swarm]`` table that expands into seeded random paths, and their readers.

Circles: ``x(t) = c + ρ (cos θ(t) u + sin θ(t) v)``, ``θ(t) = θ₀ ± (speed/ρ) t`` — counter-clockwise
(+) turns from u toward v, i.e. counter-clockwise as seen from the side ``u × v`` points to (with
the default axes x, z: seen from −y, x to the right and z up, the way one looks at a flag).

Sines: one sine per axis, ``x_j(t) = c_j + a_j sin(2π f_j t + φ_j)`` (j = x, y, z; a Lissajous curve in
3-D). The path is smooth (every derivative exists and is bounded) and never leaves the box
``c ± a``, so a file states where its target flies. With ``ω_j = 2π f_j`` the k-th derivative is
``a_j ω_j^k`` times a sine or cosine, so ``|x⁽ᵏ⁾(t)| ≤ ‖(a_j ω_j^k)_j‖``: :attr:`TargetPath.max_speed`,
:attr:`~TargetPath.max_acceleration` and :attr:`~TargetPath.max_jerk` are these bounds for k = 1, 2, 3.
Each is exact (a maximum) when a single axis moves, and the supremum over all time when the moving
axes' frequencies are rationally independent (the phases ``ω_j t + φ_j`` then come arbitrarily close
to any combination, Kronecker's theorem); otherwise, e.g. equal frequencies with phases 90° apart,
it is an upper bound. Amplitudes and frequencies must be >= 0 and every frequency below the Nyquist
frequency ``fps / 2`` (the frames would alias a faster sine).

Swarms: ``[swarm]`` expands at load time into ``count`` "sines" targets (:class:`Swarm`); target i
draws its numbers from ``Generator(PCG64(SeedSequence(seed, spawn_key=(i,))))`` (the bit generator of
``default_rng`` today, named so that a change of NumPy's default cannot change the swarm) and only
by ``Generator.random``, the plainest transform (uniform on [0, 1)), twelve per try:
per axis the amplitude ``a_j = h_j (lo + (hi - lo) u)``, a relative frequency ``m_j = 1 + (r - 1) u``,
the phase ``φ_j = 2π u`` and the centre ``c_j = center_j + (h_j - a_j)(2u - 1)`` (so the path stays in
the box ``center ± h``, h the half-widths); the frequencies are then ``f_j = s m_j`` with the one s
that makes the path's peak speed ``‖(a_j 2π f_j)_j‖`` equal to ``speed``. A try is kept when the
target's start point ``x(0)`` is at least ``min_separation`` from every earlier target's; after
``max_tries`` rejected tries of one target the file is refused. Target i depends only on the seed
and targets 0..i-1, so a larger count adds targets and keeps the first ones. NumPy promises the same
stream only for the same build on the same machine; ``tests/sim/test_tuning.py`` checks that the
bundled swarm still expands to the paths its noise models were tuned on.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from mnbv_opt.errors import InputError
from mnbv_opt.io.tomlfile import Table

PATH_KINDS = ("circle", "static", "line", "sines")
#: the smallest circle radius accepted (m): a micrometre (the angular rate speed/radius stays finite)
MIN_CIRCLE_RADIUS = 1e-6


@dataclass(frozen=True)
class TargetPath:
    """One target's true trajectory (see the module docstring for the four kinds)."""

    kind: str
    center: np.ndarray  # circle or sines centre, or the start point of "static"/"line"
    radius: float = 0.0
    speed: float = 0.0
    direction: int = 1  # +1 counter-clockwise, -1 clockwise (circles)
    phase: float = 0.0  # rad (circles)
    u: np.ndarray = None
    v: np.ndarray = None
    velocity: np.ndarray = None  # m/s ("line")
    amplitude: np.ndarray = None  # (3,) m ("sines")
    frequency: np.ndarray = None  # (3,) Hz ("sines")
    phases: np.ndarray = None  # (3,) rad ("sines")
    group: str = ""  # a label for figures and tests; the loop ignores it

    def positions(self, t) -> np.ndarray:
        """World positions at times t (s): (len(t), 3)."""
        t = np.asarray(t, float).reshape(-1)
        if self.kind == "circle":
            th = self.phase + self.direction * (self.speed / self.radius) * t
            return self.center + self.radius * (np.cos(th)[:, None] * self.u + np.sin(th)[:, None] * self.v)
        if self.kind == "line":
            return self.center + t[:, None] * self.velocity
        if self.kind == "sines":
            return self.center + self.amplitude * np.sin(2.0 * np.pi * t[:, None] * self.frequency + self.phases)
        return np.broadcast_to(self.center, (t.size, 3)).copy()

    def _sines_bound(self, k: int) -> float:
        """``‖(a_j ω_j^k)_j‖``, the bound on the k-th derivative of a "sines" path (module docstring)."""
        return float(np.linalg.norm(self.amplitude * (2.0 * np.pi * self.frequency) ** k))

    @property
    def max_speed(self) -> float:
        """Largest speed along the path, m/s (``‖(a_j ω_j)_j‖`` on sines: see the module docstring)."""
        if self.kind == "circle":
            return self.speed
        if self.kind == "line":
            return float(np.linalg.norm(self.velocity))
        return self._sines_bound(1) if self.kind == "sines" else 0.0

    @property
    def max_acceleration(self) -> float:
        """Largest acceleration along the path, m/s² (``speed²/ρ`` on a circle, ``‖(a_j ω_j²)_j‖`` on
        sines: an upper bound, exact in the cases the module docstring names)."""
        if self.kind == "circle":
            return self.speed**2 / self.radius
        return self._sines_bound(2) if self.kind == "sines" else 0.0

    @property
    def max_jerk(self) -> float:
        """Largest jerk along the path, m/s³ (``speed³/ρ²`` on a circle, ``‖(a_j ω_j³)_j‖`` on sines: an
        upper bound, exact in the cases the module docstring names)."""
        if self.kind == "circle":
            return self.speed**3 / self.radius**2
        return self._sines_bound(3) if self.kind == "sines" else 0.0


@dataclass(frozen=True)
class Swarm:
    """A seeded random swarm of "sines" paths, the ``[swarm]`` table of a scenario file.

    Attributes
    ----------
    count : int
        Targets.
    seed : int
        The swarm's own seed (the scenario's ``seed`` draws the camera's starts, not the swarm).
    center : numpy.ndarray
        The centre of the swarm's box, (3,) m.
    half_widths : numpy.ndarray
        The box's half-widths h, (3,) m: every path stays within ``center ± h`` at all times.
    amplitude_fraction : tuple of float
        ``(lo, hi)``, ``0 < lo <= hi <= 1``: each axis' amplitude is ``h_j`` times a uniform draw
        from this range.
    speed : float
        Every target's peak speed ``‖(a_j ω_j)_j‖``, m/s.
    frequency_ratio : float
        r >= 1: the relative frequencies ``m_j`` of a target's axes are drawn from [1, r] (r = 1: one
        frequency for the three axes, a closed curve, an ellipse; r > 1: a 3-D path that does not close).
    min_separation : float
        The smallest distance between two targets' start points ``x(0)``, m.
    max_tries : int
        Tries per target before the file is refused.
    """

    count: int
    seed: int
    center: np.ndarray
    half_widths: np.ndarray
    amplitude_fraction: tuple
    speed: float
    frequency_ratio: float
    min_separation: float
    max_tries: int = 1000

    def paths(self, where: str = "[swarm]") -> tuple:
        """The swarm's ``count`` paths (see the module docstring for the rule); ``where`` starts the
        :class:`InputError` raised when a target cannot be placed ``min_separation`` from the others."""
        lo, hi = self.amplitude_fraction
        h = np.asarray(self.half_widths, float)
        out, starts = [], []
        for i in range(self.count):
            rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence(self.seed, spawn_key=(i,))))
            for _ in range(self.max_tries):
                u = rng.random(12)
                a = h * (lo + (hi - lo) * u[0:3])
                m = 1.0 + (self.frequency_ratio - 1.0) * u[3:6]
                phases = 2.0 * np.pi * u[6:9]
                c = self.center + (h - a) * (2.0 * u[9:12] - 1.0)
                f = m * self.speed / float(np.linalg.norm(a * 2.0 * np.pi * m))
                x0 = c + a * np.sin(phases)
                if all(float(np.linalg.norm(x0 - y)) >= self.min_separation for y in starts):
                    break
            else:
                raise InputError(
                    f"{where}: cannot place target {i} of {self.count} at least {self.min_separation:g} m from the "
                    f"others' start points in {self.max_tries} tries (widen 'half_widths' or lower 'min_separation')"
                )
            starts.append(x0)
            out.append(TargetPath("sines", c, amplitude=a, frequency=f, phases=phases, group="swarm"))
        return tuple(out)


# ------------------------------------------------------------------------------------------ reading
def _unit(a: np.ndarray, where: str, key: str) -> np.ndarray:
    n = float(np.linalg.norm(a))
    if n == 0:
        raise InputError(f"{where}: '{key}' must not be the zero vector")
    return a / n


def _at_least(t: Table, key: str, low: float, unit: str, default=...) -> float:
    v = t.number(key, default, positive=True)
    if v < low:
        raise InputError(f"{t.where}: '{key}' must be at least {low:g} {unit}, got {v:g}")
    return v


def _below_nyquist(where: str, key: str, f: np.ndarray, fps: float) -> None:
    if float(np.max(f)) >= fps / 2:
        raise InputError(f"{where}: '{key}' {float(np.max(f)):g} Hz is not below the Nyquist frequency fps/2 = "
                         f"{fps / 2:g} Hz (the frames would alias the path)")


def _nonnegative_array(t: Table, key: str, shape: tuple, unit: str, default=...) -> np.ndarray:
    a = t.array(key, shape, default=default)
    if np.any(a < 0):
        raise InputError(f"{t.where}: '{key}' must be >= 0 {unit} in every entry, got {a.tolist()}")
    return a


def read_target(t: Table, fps: float) -> TargetPath:
    kind = t.string("path", "circle", choices=PATH_KINDS)
    group = t.string("group", "")
    if kind == "static":
        p = TargetPath("static", t.array("position", (3,)))
    elif kind == "line":
        p = TargetPath("line", t.array("position", (3,)), velocity=t.array("velocity", (3,)))
    elif kind == "sines":
        amplitude = _nonnegative_array(t, "amplitude", (3,), "m (a sign is a phase of 180 deg)")
        frequency = _nonnegative_array(t, "frequency", (3,), "Hz")
        _below_nyquist(t.where, "frequency", frequency, fps)
        p = TargetPath("sines", t.array("center", (3,)), amplitude=amplitude, frequency=frequency,
                       phases=np.radians(t.array("phase_deg", (3,), default=[0.0, 0.0, 0.0])))
    else:
        axes = t.array("axes", (2, 3), default=[[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
        u = _unit(axes[0], t.where, "axes")
        v = axes[1] - (axes[1] @ u) * u
        if np.linalg.norm(v) < 1e-9 * np.linalg.norm(axes[1]) or np.linalg.norm(axes[1]) == 0:
            raise InputError(f"{t.where}: 'axes' must hold two non-parallel vectors")
        v = v / np.linalg.norm(v)
        direction = t.string("direction", "ccw", choices=("ccw", "cw"))
        p = TargetPath(
            "circle",
            t.array("center", (3,)),
            radius=_at_least(t, "radius", MIN_CIRCLE_RADIUS, "m"),
            speed=t.number("speed", positive=True),
            direction=1 if direction == "ccw" else -1,
            phase=math.radians(t.number("phase_deg", 0.0)),
            u=u,
            v=v,
        )
    t.done()
    return dataclasses.replace(p, group=group) if group else p


def read_swarm(t: Table, fps: float) -> tuple:
    """The paths of the :class:`Swarm` of a ``[swarm]`` table (every key checked)."""
    count = t.number("count", positive=True, integer=True)
    seed = t.number("seed", nonnegative=True, integer=True)
    center = t.array("center", (3,), default=[0.0, 0.0, 0.0])
    h = t.array("half_widths", (3,))
    if np.any(h <= 0):
        raise InputError(f"{t.where}: 'half_widths' must be positive in every entry (m), got {h.tolist()}")
    frac = t.array("amplitude_fraction", (2,))
    if not 0 < frac[0] <= frac[1] <= 1:
        raise InputError(f"{t.where}: 'amplitude_fraction' must be [lo, hi] with 0 < lo <= hi <= 1, got {frac.tolist()}")
    speed = t.number("speed", positive=True)
    ratio = t.number("frequency_ratio", positive=True)
    if ratio < 1:
        raise InputError(f"{t.where}: 'frequency_ratio' must be at least 1, got {ratio:g}")
    sep = t.number("min_separation", nonnegative=True)
    tries = t.number("max_tries", 1000, positive=True, integer=True)
    t.done()
    sw = Swarm(count=count, seed=seed, center=center, half_widths=h, amplitude_fraction=(float(frac[0]), float(frac[1])),
               speed=speed, frequency_ratio=ratio, min_separation=sep, max_tries=tries)
    paths = sw.paths(t.where)
    f = max(float(np.max(p.frequency)) for p in paths)
    if f >= fps / 2:
        raise InputError(f"{t.where}: 'speed' gives a target a frequency of {f:g} Hz, not below the Nyquist frequency "
                         f"fps/2 = {fps / 2:g} Hz (the frames would alias the path)")
    return paths


__all__ = ["PATH_KINDS", "TargetPath", "Swarm", "read_target", "read_swarm"]
