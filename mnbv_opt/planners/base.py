"""The planner interface of the hybrid loop: what a planner is given each frame and what it returns.

The loop (:func:`mnbv_opt.sim.loop.simulate_run`) observes the true targets, updates and predicts
one Kalman filter per target, and then asks a :class:`Planner` for the camera's next pose with one
:class:`Frame`: the predicted targets (full states, so positions, position covariances and
velocities are at hand), the motion model, the current pose, the frame's travel limit and the
field-of-view safety margin the loop requires. The planner answers with a :class:`Plan`: the next
pose and a small diagnostics record. The loop touches nothing else of a planner.

A new planner is one class in one file, decorated with :func:`register`, with a frozen options
dataclass (its ``Options``) that has a ``from_table`` classmethod reading a TOML table; problem
files, scenarios and the CLI find it by its registered name (``[planner] kind = "..."``,
``--planner``).

The rules a planner follows (``tests/planners/test_contract.py`` checks them for every registered one):

- one instance per run: the loop builds a new planner for every run, so warm-start state kept in
  the instance never leaks from one run into the next;
- :meth:`Planner.plan` returns a :class:`Plan` with a status from :data:`PLAN_STATUSES`; when it
  cannot plan it returns the current pose with a status from :data:`FAILURE_STATUSES` (the loop also
  treats a :class:`~mnbv_opt.errors.SolverError` raised by a planner, or a non-finite pose, as
  ``realization_failed``);
- the frame is read-only (its arrays are the loop's filter state);
- objectives: a planner that plans for a chosen objective lists the names it knows in
  ``objectives`` and has an ``objective`` field in its options; the study varies it with
  ``dataclasses.replace``. A planner with ``objectives = ()`` is run under one objective name
  only, and asking it for an objective is an error.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, fields, replace
from typing import ClassVar

import numpy as np

from mnbv_opt.errors import InputError
from mnbv_opt.model.camera import StereoCamera
from mnbv_opt.model.filter import MotionModel, TargetFilters

#: the words a :class:`Plan` may use for its status (the run records their index per frame)
PLAN_STATUSES = (
    "converged",  # the planned pose was reached (a realization converged / an NLP solved within the limit)
    "travel_limit",  # the flow stopped at the frame's travel limit
    "max_iter",  # a solver hit its iteration cap (the pose reached is used)
    "nlp_clipped",  # an NLP's pose was clipped to the travel limit against its tolerance
    "realization_failed",  # the solver failed or its pose was infeasible: the pose is kept
    "nbv_failed",  # no next best view (objective behind the camera, ...): the pose is kept
    "no_target_in_view",  # set by the loop: no predicted target in the current view, nothing planned
    "last_frame",  # set by the loop: the last frame plans nothing
    "turn_limit",  # the motion stopped at the frame's rotation limit (appended: saved runs keep their codes)
)
STATUS_CODE = {s: i for i, s in enumerate(PLAN_STATUSES)}
#: the statuses that mean "no new pose": the camera kept its pose (counted as failures in summaries)
FAILURE_STATUSES = ("realization_failed", "nbv_failed")

#: how a frame's motion ended (the run records their index per frame, ``RunResult.frame_end``): finer
#: than :data:`PLAN_STATUSES`, whose "converged" it splits. "Realized" is ``view_reached`` or ``at_floor``.
FRAME_ENDS = (
    "view_reached",  # the view was reached: the flow's ψ below view_tol; the NLP's optimum inside the travel limit
    "at_floor",  # the flow stopped with ψ at the barrier's floor on ψ (the floor, balance or stall stop)
    "at_rest",  # the flow came to rest first (gradient norm or ψ̂'s decrease below its tolerance)
    "travel_limit",  # the frame's travel was used up (the flow's path; the NLP's travel constraint active)
    "max_iter",  # the solver's iteration cap (the pose reached is used)
    "nlp_clipped",  # the NLP's pose was clipped to the travel limit against its tolerance
    "realization_failed",  # the pose is kept
    "nbv_failed",  # the pose is kept
    "no_target_in_view",  # set by the loop
    "last_frame",  # set by the loop
    "turn_limit",  # the frame's rotation was used up (appended: saved runs keep their codes)
)
FRAME_END_CODE = {s: i for i, s in enumerate(FRAME_ENDS)}
#: the frame end of a plan that gives none: its status's word, "converged" read as "view_reached"
END_OF_STATUS = {s: ("view_reached" if s == "converged" else s) for s in PLAN_STATUSES}


@dataclass(eq=False, slots=True, kw_only=True)
class Frame:
    """What a planner is given each frame (everything in the world frame, metres and seconds).

    Read-only by contract (a planner must not change it); slotted rather than frozen because the
    loop builds one per frame and a frozen dataclass costs microseconds to construct.

    Attributes
    ----------
    k : int
        The frame index; the plan's pose is where the camera is at frame ``k + 1``.
    camera : StereoCamera
    position : ndarray
        The camera position r_k of the current pose ``(r_k, R_k)``.
    rotation : ndarray
        The camera rotation R_k of the current pose; R's columns are the camera axes in the world.
    predicted : TargetFilters
        Every target's predicted state ``ẑ_{k+1|k}`` and covariance ``U_{k+1|k}`` (n targets).
    motion : MotionModel
        The filters' motion model (Φ, W per frame), for planners that look further ahead.
    max_travel : float
        How far the camera may move before the next frame (camera speed / frame rate).
    max_turn : float
        How far the camera may turn before the next frame (rad; angular speed / frame rate; ``inf``
        without a limit): the angle of ``R_kᵀ R_{k+1}`` may not exceed it.
    margin : float
        The safety margin (m) every kept target's signed field-of-view slack (14) should exceed
        at the planned pose (:func:`mnbv_opt.sim.loop.safety_margin`).
    slack : ndarray
        (n,) each predicted target's smallest signed slack of (14) at the current pose.
    keep : ndarray
        (n,) bool: the targets observed at this frame, the ones the plan must keep in view (a kept
        target's prediction may already lie outside the current view, ``slack <= 0``: a target at
        the edge moving outward, which the plan must bring back); the others are lost and their
        filters only predict.
    all_in_view : bool
        ``keep.all()``.
    """

    k: int
    camera: StereoCamera
    position: np.ndarray
    rotation: np.ndarray
    predicted: TargetFilters
    motion: MotionModel
    max_travel: float
    margin: float
    slack: np.ndarray
    keep: np.ndarray
    all_in_view: bool
    max_turn: float = float("inf")

    @property
    def positions(self) -> np.ndarray:
        """The predicted target positions ``H ẑ``, (n, 3)."""
        return self.predicted.x[:, :3]

    @property
    def covariances(self) -> np.ndarray:
        """The predicted position covariances ``H U Hᵀ``, (n, 3, 3)."""
        return self.predicted.P[:, :3, :3]

    @property
    def n(self) -> int:
        return self.predicted.x.shape[0]

    @property
    def kept_inside(self) -> np.ndarray:
        """(n,) bool: the kept targets whose predictions lie inside the current view (``slack > 0``),
        the ones a planner that needs an interior start (the barrier flow) can keep."""
        return self.keep & (self.slack > 0)


@dataclass(eq=False, slots=True, kw_only=True)
class Plan:
    """A planner's answer: the next pose and a small diagnostics record (slotted, as :class:`Frame`).

    Attributes
    ----------
    position : ndarray
        The camera position for the next frame (the current one when nothing was planned).
    rotation : ndarray
        The camera rotation for the next frame (a rotation matrix; the current one when nothing
        was planned).
    status : str
        One of :data:`PLAN_STATUSES`.
    margin : float
        The safety margin the planner actually kept (it may shrink the frame's when the current pose
        already violates it), metres; nan when no pose was planned.
    iterations : int
        The solver's effort (steps or iterations), 0 when not applicable.
    view_seconds : float
        Time spent choosing the view before realizing it (the paper's first stage), if the planner
        has such a split; the loop reports it apart from the rest of the plan.
    target : int or None
        The target the plan was made for (the supremum's worst target), if any.
    end : str or None
        How the motion ended, one of :data:`FRAME_ENDS`; None: the status's own word
        (:data:`END_OF_STATUS`, "converged" → "view_reached").
    path_length : float
        The camera's path to the planned pose (m), for a planner whose motion is not a straight line
        (the flow's accepted steps); nan: the straight line ‖r_{k+1} - r_k‖.
    turn_deg : float
        The rotation angle along that path (degrees, the flow's steps summed); nan: the angle of
        ``R_kᵀ R_{k+1}``.
    """

    position: np.ndarray
    rotation: np.ndarray
    status: str
    margin: float = float("nan")
    iterations: int = 0
    view_seconds: float = 0.0
    target: int | None = None
    end: str | None = None
    path_length: float = float("nan")
    turn_deg: float = float("nan")


class Planner(ABC):
    """A planner of the hybrid loop: one instance per run, :meth:`plan` once per frame.

    Subclasses set ``name`` (the registry's key) and ``Options`` (a frozen dataclass with defaults,
    validation and ``from_table``) and implement :meth:`plan`.
    """

    name: ClassVar[str]
    Options: ClassVar[type]
    #: the objectives this planner can be asked to plan for (an ``objective`` field of its options)
    objectives: ClassVar[tuple] = ()

    def __init__(self, camera: StereoCamera, options=None):
        self.camera = camera
        self.options = self.Options() if options is None else options
        if not isinstance(self.options, self.Options):
            raise InputError(f"planner {self.name!r} takes {self.Options.__name__}, got {type(self.options).__name__}")

    def reset(self, seed: np.random.SeedSequence) -> None:
        """Called by the loop once per run before the first frame, with the run's own seed for the
        planner (independent of the start's, the same for a run of any planner: common random
        numbers). A planner that draws random numbers builds its generator from it; the default
        does nothing."""
        return None

    @abstractmethod
    def plan(self, frame: Frame) -> Plan:
        """The next pose for ``frame``; a failure is a Plan at the current pose with a failure status,
        never an exception (bad *input* may raise :class:`~mnbv_opt.errors.InputError`)."""

    def hold(self, frame: Frame, status: str, **diagnostics) -> Plan:
        """A plan that keeps the current pose."""
        return Plan(position=frame.position, rotation=frame.rotation, status=status, **diagnostics)


# ---------------------------------------------------------------------------------- registry
PLANNERS: dict[str, type[Planner]] = {}


def register(cls: type[Planner]) -> type[Planner]:
    """Class decorator: make ``cls`` available under ``cls.name`` to files and the CLI."""
    name = getattr(cls, "name", None)
    if not isinstance(name, str) or not name:
        raise TypeError(f"{cls.__name__} needs a class attribute 'name'")
    if name in PLANNERS and PLANNERS[name] is not cls:
        raise TypeError(f"a planner named {name!r} is registered already ({PLANNERS[name].__name__})")
    PLANNERS[name] = cls
    return cls


def planner_class(kind: str) -> type[Planner]:
    """The registered planner class named ``kind`` (an :class:`InputError` naming the choices if none)."""
    cls = PLANNERS.get(kind)
    if cls is None:
        raise InputError(f"unknown planner {kind!r}; expected one of {', '.join(sorted(PLANNERS))}")
    return cls


def vary(kind: str, options, objective: str | None = None, realization: str | None = None):
    """``options`` of planner ``kind`` with the objective (and, for a planner that has one, the
    realization) replaced; an :class:`InputError` when the planner cannot vary them."""
    cls = planner_class(kind)
    changes = {}
    if objective is not None:
        if not cls.objectives:
            raise InputError(f"planner {kind!r} plans for no objective; run it without --objective choices")
        if objective not in cls.objectives:
            raise InputError(f"unknown objective {objective!r} for planner {kind!r}; expected one of "
                             f"{', '.join(cls.objectives)}")
        changes["objective"] = objective
    if realization is not None:
        if "realization" not in {f.name for f in fields(options)}:
            raise InputError(f"planner {kind!r} has no realization to choose")
        changes["realization"] = realization
    return replace(options, **changes) if changes else options


def make_planner(kind: str, camera: StereoCamera, options=None) -> Planner:
    """A new planner ``kind`` for ``camera`` (its default options unless given)."""
    return planner_class(kind)(camera, options)


__all__ = ["Frame", "Plan", "Planner", "PLANNERS", "PLAN_STATUSES", "FAILURE_STATUSES", "STATUS_CODE", "FRAME_ENDS",
           "FRAME_END_CODE", "END_OF_STATUS", "register", "planner_class", "make_planner"]
