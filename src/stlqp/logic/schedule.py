r"""From an STL formula to timed phases of keep (CBF) and reach (PT-CLF) rows.

The controller ([`stlqp.control.controller`][stlqp.control.controller]) works on *phases*: on each
window ``[t_i, t_{i+1})`` it keeps some sets (CBF rows, paper eqs. (S inv),
(Si inv const)) and drives to others by a deadline (PT-CLF rows, eq.
(Si+1 FxTS reach)). A mission is an STL formula over named sets
(``docs/spec-format.md``, ``[spec]``). This module

* checks that the formula lies in the fragment, a conjunction of
  ``G[a,b] P`` and ``F[a,b] P`` over set names (else [`FragmentError`][stlqp.logic.schedule.FragmentError]
  naming the conjunct);
* translates it into [`Phase`][stlqp.data.phases.Phase] objects, one per
  window between the breakpoints ``{0} U {finite interval ends}``, with
  smooth controller sets tightened by ``margin`` (reach) and ``margin / 2``
  (keep); the goal of every [`ReachTask`][stlqp.data.phases.ReachTask] is the
  exact set;
* checks, with numeric margins, the assumptions the paper makes in Section
  IV before Problem 2 (``S_i`` meets ``S_{i+1}``, ``S_s`` meets ``S_0``,
  ``t_{i+1} - t_i >= Tbar > 0``): [`build_schedule`][stlqp.logic.schedule.build_schedule] raises
  [`ScheduleError`][stlqp.logic.schedule.ScheduleError] listing every failed check unless ``check=False``;
* describes the result for ``stlqp check`` ([`Schedule.describe`][stlqp.logic.schedule.Schedule.describe]) and
  for ``report.json`` ([`Schedule.to_dict`][stlqp.logic.schedule.Schedule.to_dict]).

Within a phase the rows are the conditions of the paper's Theorem 4, which
QP u P2 meets when it is feasible (Theorem 5). The translation rule, why it
is sound, the margins and the checks: ``docs/method.md``, "Spatio-temporal
tasks" and "Margins".
"""

from __future__ import annotations

import importlib
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from stlqp.control import formulations
from stlqp.control.fixedtime import gains_for_deadline
from stlqp.control.options import ControllerOptions
from stlqp.core.jsonsafe import json_float
from stlqp.core.text import format_time
from stlqp.data.phases import KeepTask, Phase, ReachTask
from stlqp.logic.stl import (
    Always,
    And,
    Eventually,
    Formula,
    Interval,
    Literal,
    Not,
    Or,
    Predicate,
    Until,
    as_formula,
    conjuncts,
)
from stlqp.sets.base import Set, Tightened
from stlqp.sets.smooth import Ball, Ellipse

__all__ = [
    "FragmentError",
    "UnknownSetError",
    "ScheduleError",
    "Task",
    "Check",
    "SmoothedSet",
    "Schedule",
    "build_schedule",
    "check_schedule",
    "intersection_depth",
    "fragment_tasks",
    "format_time",
    "json_float",
]

#: Largest finite time a conjunct may name (s). Beyond it the PT-CLF gains of a
#: deadline (of order 1/T, paper Theorem 2) and the settling-time bounds under-
#: or overflow; a mission of 30 years needs no prescribed-time guarantee.
MAX_TIME = 1e9

#: What every fragment error says the fragment is.
FRAGMENT_TEXT = "only G[a,b] NAME and F[a,b] NAME over set names are supported, joined by '&'"


class FragmentError(ValueError):
    """A formula outside the fragment ``G[a,b] P`` / ``F[a,b] P`` joined by ``&``.

    Attributes
    ----------
    conjunct : str
        The text of the offending conjunct.
    """

    def __init__(self, conjunct: str, hint: str = "", *, problem: str | None = None) -> None:
        if problem is not None:  # in the fragment, but a value the method cannot take
            message = f"conjunct '{conjunct}': {problem}"
        else:
            message = f"conjunct '{conjunct}': {FRAGMENT_TEXT}"
            if hint:
                message += f" ({hint})"
        super().__init__(message)
        self.conjunct = conjunct


class UnknownSetError(ValueError):
    """A predicate that names no known set.

    Attributes
    ----------
    name : str
        The unknown predicate name.
    known : tuple of str
        The names that are defined.
    """

    def __init__(self, name: str, conjunct: str, known: Sequence[str]) -> None:
        names = ", ".join(sorted(known)) if known else "(none)"
        super().__init__(f"conjunct '{conjunct}': unknown set '{name}'; known sets: {names}")
        self.name = name
        self.known = tuple(sorted(known))


class ScheduleError(ValueError):
    """Some assumption check failed (the message lists every failed check).

    Attributes
    ----------
    failed : tuple of Check
        The failed checks.
    schedule : Schedule
        The schedule that was built (for inspection).
    """

    def __init__(self, failed: Sequence[Check], schedule: Schedule) -> None:
        lines = "\n".join(f"  - {c.message}" for c in failed)
        super().__init__(
            f"{len(failed)} assumption check(s) of the schedule failed "
            f"(paper Sec. IV: consecutive sets must intersect, deadlines must leave time):\n{lines}"
        )
        self.failed = tuple(failed)
        self.schedule = schedule


def _window_text(start: float, end: float) -> str:
    return f"[{format_time(start)}, {format_time(end)})"


# --------------------------------------------------------------------------
# Data
# --------------------------------------------------------------------------


@dataclass(frozen=True)
class Task:
    """One conjunct of the formula and the windows it was given.

    Attributes
    ----------
    text : str
        The conjunct as text (``str`` of the formula node).
    kind : {"G", "F"}
        The temporal operator.
    set_name : str
        The predicate (set) name.
    interval : Interval
        The operator's interval.
    reach_window : (float, float) or None
        ``(start, deadline)``: the conjunct asks for a reach row on
        ``[start, deadline)`` (before merging; ``docs/method.md``, "Spatio-temporal tasks").
    keep_window : (float, float) or None
        ``(start, end)``: keep rows on ``[start, end)``.
    initial : bool
        The conjunct needs ``x(0)`` in the set (``G[0,b]``, ``F[0,0]``).
    """

    text: str
    kind: str
    set_name: str
    interval: Interval
    reach_window: tuple[float, float] | None
    keep_window: tuple[float, float] | None
    initial: bool = False

    @property
    def deadline(self) -> float | None:
        """The reach deadline, or ``None`` if the task has no reach window."""
        return None if self.reach_window is None else self.reach_window[1]

    @property
    def reach_key(self) -> str | None:
        """``"S2 by 15"``: the key of the task's reach time in reports."""
        if self.reach_window is None:
            return None
        return f"{self.set_name} by {format_time(self.reach_window[1])}"

    def to_dict(self) -> dict:
        """JSON-safe dictionary."""

        def win(w):
            return None if w is None else [json_float(w[0]), json_float(w[1])]

        return {
            "text": self.text,
            "kind": self.kind,
            "set": self.set_name,
            "interval": str(self.interval),
            "reach_window": win(self.reach_window),
            "keep_window": win(self.keep_window),
            "initial": self.initial,
        }


@dataclass(frozen=True)
class Check:
    """One assumption check.

    Attributes
    ----------
    name : str
        Short identifier, e.g. ``"phase [5, 15): reach S2 with keep S1"``.
    passed : bool
        Whether the assumption holds (``margin > 0``).
    margin : float
        How much room there is (positive) or how much is missing (negative),
        in the units of the check (time or state distance).
    message : str
        A sentence for people, with the margin.
    witness : tuple of float, optional
        A point achieving the margin (intersection checks).
    initial_state : bool
        The check is about one initial state (``x(0)`` in a set), not about
        the formula and its sets: when it fails, only runs from that state
        are affected.
    """

    name: str
    passed: bool
    margin: float
    message: str
    witness: tuple[float, ...] | None = None
    initial_state: bool = False

    def to_dict(self) -> dict:
        """JSON-safe dictionary."""
        return {
            "name": self.name,
            "passed": self.passed,
            "margin": json_float(self.margin),
            "message": self.message,
            "witness": None if self.witness is None else [float(v) for v in self.witness],
        }


@dataclass(frozen=True)
class SmoothedSet:
    """A non-smooth set replaced by a smooth inner approximation in the controller.

    Attributes
    ----------
    name : str
    method : str
        The construction (``SmoothApproximation.method``).
    gap : float
        Proved gap bound (``SmoothApproximation.gap``).
    """

    name: str
    method: str
    gap: float


@dataclass(frozen=True)
class Schedule:
    """The formula as phases for the controller, with the assumption checks.

    Attributes
    ----------
    phases : tuple of Phase
        Consecutive windows ``[start, end)`` with their keep and reach rows
        (labels are the set names); pass them to
        [`Controller`][stlqp.control.controller.Controller].
    tasks : tuple of Task
        The conjuncts, in formula order.
    checks : tuple of Check
        Every assumption check (``docs/method.md``, "Spatio-temporal tasks").
    horizon : float
        End of the last phase (``inf`` when some ``G`` is unbounded).
    options : ControllerOptions
        The options the gains in [`describe`][stlqp.logic.schedule.Schedule.describe] are computed with.
    margin : float
        Tightening margin (reach targets by ``margin``, keep sets by half).
    smoothed : tuple of SmoothedSet
        Sets the controller uses a smooth inner approximation of.
    """

    phases: tuple[Phase, ...]
    tasks: tuple[Task, ...]
    checks: tuple[Check, ...]
    horizon: float
    options: ControllerOptions = field(default_factory=ControllerOptions)
    margin: float = 0.05
    smoothed: tuple[SmoothedSet, ...] = ()

    @property
    def passed(self) -> bool:
        """True when every check passed."""
        return all(c.passed for c in self.checks)

    @property
    def failed_checks(self) -> tuple[Check, ...]:
        """The checks that failed."""
        return tuple(c for c in self.checks if not c.passed)

    @property
    def infeasible_checks(self) -> tuple[Check, ...]:
        """The failed checks about the formula and its sets (not about an initial state).

        When one fails, no run can meet the schedule (a deadline without time,
        an empty target, sets that must hold together but do not meet), so the
        command line refuses to simulate (``stlqp run --force`` does anyway).
        """
        return tuple(c for c in self.failed_checks if not c.initial_state)

    @property
    def last_breakpoint(self) -> float:
        """The largest finite phase boundary (a natural simulation length)."""
        ends = [p.end for p in self.phases if math.isfinite(p.end)]
        return max(ends) if ends else self.phases[-1].start

    def reach_tasks(self) -> tuple[Task, ...]:
        """The tasks with a reach window."""
        return tuple(t for t in self.tasks if t.reach_window is not None)

    def describe(self, checks: bool = True) -> str:
        """Readable multi-line text of the phases (and checks).

        For every reach row: the deadline, the time ``T`` from the phase
        start, and the gains ``a1, a2`` and settling-time bound that meet it
        ([`stlqp.control.fixedtime.gains_for_deadline`][stlqp.control.fixedtime.gains_for_deadline] with the options'
        ``mu`` and gain rule; for the ``paper`` formulation, where ``a1, a2`` are
        decision variables, their lower bounds from (a1 T const),
        (a2 T const)). The settling bound is Parsegov's
        (``FixedTimeGains.settling_bound``).

        Parameters
        ----------
        checks : bool, default True
            Also list the assumption checks with their margins.

        Returns
        -------
        str
        """
        opt = self.options
        lines = [
            f"{len(self.phases)} phase(s), horizon {format_time(self.horizon)}; "
            f"margin {self.margin:g} (reach targets tightened by {self.margin:g}, "
            f"keep sets by {self.margin / 2:g}); mu = {opt.mu:g}, gain rule '{opt.gains}', "
            f"formulation '{opt.formulation}'"
        ]
        for s in self.smoothed:
            lines.append(f"  set '{s.name}': smooth inner approximation ({s.method}), gap <= {s.gap:.3g}")
        for i, phase in enumerate(self.phases, 1):
            lines.append(f"  phase {i} {_window_text(phase.start, phase.end)}:")
            keep = ", ".join(t.label for t in phase.keep) or "(nothing)"
            lines.append(f"    keep   {keep}")
            if not phase.reach:
                lines.append("    reach  (nothing)")
            for t in phase.reach:
                T = t.deadline - phase.start
                formulation = formulations.get(opt.formulation)
                g = gains_for_deadline(T, opt.mu, formulation.gain_rule(opt))
                gains = formulation.gains_text(g)
                lines.append(
                    f"    reach  {t.label} by {format_time(t.deadline)} (T = {T:g}: "
                    f"{gains}, settling bound {g.settling_bound:.4g})"
                )
        if checks:
            lines.append("checks:")
            for c in self.checks:
                lines.append(f"  [{'ok' if c.passed else 'FAIL'}] {c.message}")
        return "\n".join(lines)

    def to_dict(self) -> dict:
        """JSON-safe dictionary for ``report.json`` (stable keys: ``docs/cli.md``, "Output files").

        ``phases`` holds ``start``, ``end`` (``"inf"`` for an unbounded end),
        ``keep`` (set names) and ``reach`` (list of ``{set, deadline}``).
        """
        return {
            "horizon": json_float(self.horizon),
            "margin": self.margin,
            "phases": [
                {
                    "start": json_float(p.start),
                    "end": json_float(p.end),
                    "keep": [t.label for t in p.keep],
                    "reach": [{"set": t.label, "deadline": json_float(t.deadline)} for t in p.reach],
                }
                for p in self.phases
            ],
            "tasks": [t.to_dict() for t in self.tasks],
            "checks": [c.to_dict() for c in self.checks],
            "smoothed": [{"set": s.name, "method": s.method, "gap": s.gap} for s in self.smoothed],
        }


# --------------------------------------------------------------------------
# Fragment and translation
# --------------------------------------------------------------------------


def _hint(c: Formula) -> str:
    """Why ``c`` is not in the fragment, in a few words."""
    if isinstance(c, (Always, Eventually)):
        op = "G" if isinstance(c, Always) else "F"
        child = c.child
        if isinstance(child, (Always, Eventually, Until)):
            return f"nested temporal operators: {op} over another temporal formula"
        if isinstance(child, And):
            return f"{op} over a conjunction: write one {op} per set"
        if isinstance(child, Or):
            return "disjunction '|' inside a task"
        if isinstance(child, Not):
            return "negation '!' inside a task: use the complement set (outside = NAME)"
        if isinstance(child, Literal):
            return f"{op} over the constant '{child}'"
        return f"{op} over a compound formula"
    if isinstance(c, Predicate):
        return "a predicate without G or F: write G[0,0] NAME for 'x(0) in NAME'"
    if isinstance(c, Or):
        return "disjunction '|'"
    if isinstance(c, Not):
        return "negation '!' of a task"
    if isinstance(c, Until):
        return "until 'U'"
    if isinstance(c, Literal):
        return f"the constant '{c}'"
    return type(c).__name__


def fragment_tasks(formula: Formula | str, sets: Mapping[str, Set] | None = None) -> tuple[Task, ...]:
    """Check the fragment and give every conjunct its reach and keep windows.

    Parameters
    ----------
    formula : Formula or str
        The formula (text is parsed with [`stlqp.logic.stl.parse`][stlqp.logic.stl.parse]).
    sets : mapping str -> Set, optional
        When given, every predicate must name one of them.

    Returns
    -------
    tuple of Task
        One per top-level conjunct, in formula order (translation rule:
        ``docs/method.md``, "Spatio-temporal tasks").

    Raises
    ------
    FragmentError
        For a conjunct outside the fragment.
    UnknownSetError
        For a predicate that is not in ``sets``.
    """
    f = as_formula(formula)
    parts = conjuncts(f)
    checked: list[tuple[str, str, str, Interval]] = []
    for c in parts:
        text = str(c)
        if not (isinstance(c, (Always, Eventually)) and isinstance(c.child, Predicate)):
            raise FragmentError(text, _hint(c))
        kind = "G" if isinstance(c, Always) else "F"
        if kind == "F" and not c.interval.bounded:
            raise FragmentError(text, "F needs a finite deadline: F[a,inf) cannot be prescribed")
        for bound in (c.interval.start, c.interval.end):
            if math.isfinite(bound) and abs(bound) > MAX_TIME:
                raise FragmentError(
                    text,
                    problem=f"time {bound:g} is beyond {MAX_TIME:g} s, where the fixed-time "
                    "gains and settling bounds under- or overflow",
                )
        name = c.child.name
        if sets is not None and name not in sets:
            raise UnknownSetError(name, text, list(sets))
        checked.append((text, kind, name, c.interval))
    breakpoints = _breakpoints(iv for _, _, _, iv in checked)
    tasks = []
    for text, kind, name, iv in checked:
        a, b = iv.start, iv.end
        reach: tuple[float, float] | None = None
        keep: tuple[float, float] | None = None
        initial = False
        if kind == "G":
            if b > a:
                keep = (a, b)
            if a == 0.0:
                initial = True
            else:
                reach = (_previous(breakpoints, a), a)
        else:
            if a < b:
                reach = (a, b)
            elif b > 0.0:
                reach = (_previous(breakpoints, b), b)
            else:
                initial = True
        tasks.append(Task(text, kind, name, iv, reach, keep, initial))
    return tuple(tasks)


def _breakpoints(intervals) -> list[float]:
    points = {0.0}
    for iv in intervals:
        points.add(float(iv.start))
        if math.isfinite(iv.end):
            points.add(float(iv.end))
    return sorted(points)


def _previous(breakpoints: Sequence[float], c: float) -> float:
    """The largest breakpoint strictly below ``c`` (``c > 0``, so 0 qualifies)."""
    return max(p for p in breakpoints if p < c)


def _windows(tasks: Sequence[Task]) -> list[tuple[float, float]]:
    points = _breakpoints(t.interval for t in tasks)
    wins = list(zip(points[:-1], points[1:]))
    unbounded = any(t.kind == "G" and not t.interval.bounded for t in tasks)
    if unbounded or not wins:
        wins.append((points[-1], math.inf))
    return wins


def _covers(window: tuple[float, float] | None, start: float) -> bool:
    return window is not None and window[0] <= start < window[1]


def _rows(tasks: Sequence[Task], start: float) -> tuple[list[str], list[tuple[str, float]]]:
    """Merged keep names and reach ``(name, deadline)`` of the phase starting at ``start``."""
    keep: list[str] = []
    for t in tasks:
        if _covers(t.keep_window, start) and t.set_name not in keep:
            keep.append(t.set_name)
    reach: dict[str, float] = {}
    for t in tasks:
        w = t.reach_window
        if w is not None and _covers(w, start) and t.set_name not in keep:
            d = w[1]
            reach[t.set_name] = min(d, reach.get(t.set_name, math.inf))
    return keep, list(reach.items())


# --------------------------------------------------------------------------
# Controller sets
# --------------------------------------------------------------------------


def _smooth_version(name: str, set_: Set) -> tuple[Set, SmoothedSet | None]:
    if set_.smooth:
        return set_, None
    try:  # lazily: only non-smooth sets need it
        smoothing = importlib.import_module("stlqp.sets.smoothing")
    except ImportError as exc:
        raise ValueError(
            f"set '{name}' ({set_.describe()}) is not smooth and stlqp.sets.smoothing is not available "
            f"to build a smooth inner approximation: {exc}"
        ) from None
    try:
        approx = smoothing.smooth_inner(set_)
    except (TypeError, ValueError) as exc:
        raise ValueError(
            f"set '{name}' ({set_.describe()}) is not smooth and has no usable smooth inner approximation: {exc}"
        ) from None
    return approx.smooth, SmoothedSet(name, approx.method, float(approx.gap))


def _tighten(set_: Set, margin: float) -> Set:
    if margin == 0.0:
        return set_
    try:
        return set_.tightened(margin)
    except ValueError:
        # e.g. a ball with radius <= margin: keep the (empty) generic tightening,
        # the nonemptiness check reports it
        return Tightened(set_, float(margin))


# --------------------------------------------------------------------------
# Depth of a common point
# --------------------------------------------------------------------------


def _ball_params(s: Set) -> tuple[NDArray[np.float64], float] | None:
    """``(c, r)`` with ``h = |x - c| - r`` (``r`` may be <= 0), else None."""
    if isinstance(s, Ball):
        return s.center, float(s.radius)
    if isinstance(s, Tightened):
        inner = _ball_params(s.base)
        if inner is not None:
            return inner[0], inner[1] - float(s.margin)
    return None


def _single_closed(s: Set) -> tuple[float, NDArray[np.float64]] | None:
    """Depth ``max_x -h(x)`` of one ball or ellipse (tightened or not)."""
    shift = 0.0
    base = s
    while isinstance(base, Tightened):
        shift += float(base.margin)
        base = base.base
    if isinstance(base, Ball):
        return float(base.radius) - shift, base.center.copy()
    if isinstance(base, Ellipse):
        return float(base.semi_axes.min()) - shift, base.center.copy()
    return None


def _two_balls(p1, p2) -> tuple[float, NDArray[np.float64]]:
    """``max_x min(r1 - |x - c1|, r2 - |x - c2|) = min((r1 + r2 - d)/2, r1, r2)``.

    For any ``x``, ``|x - c1| + |x - c2| >= d`` gives the first bound; ``x`` on
    the segment at ``s = (d + r1 - r2)/2`` from ``c1`` attains it when
    ``d >= |r1 - r2|``; otherwise the smaller ball's centre gives its radius.
    """
    (c1, r1), (c2, r2) = p1, p2
    delta = c2 - c1
    d = float(np.linalg.norm(delta))
    depth = min(0.5 * (r1 + r2 - d), r1, r2)
    if d >= abs(r1 - r2) and d > 0.0:
        x = c1 + (0.5 * (d + r1 - r2) / d) * delta
    elif r1 >= r2:
        x = c2.copy()
    else:
        x = c1.copy()
    return float(depth), x


@dataclass(frozen=True)
class _Epigraph:
    """``min t`` s.t. ``h_i(x) <= t`` over ``z = (x, t)``: the depth problem for SLSQP.

    Attributes
    ----------
    sets : tuple of Set
        The sets ``S_i`` (all of one dimension).
    """

    sets: tuple[Set, ...]

    @property
    def dim(self) -> int:
        """Dimension of ``x``."""
        return self.sets[0].dim

    def max_h(self, x: NDArray[np.float64]) -> float:
        """``max_i h_i(x)``, ``inf`` when not finite (the function the depth is minus the minimum of)."""
        v = max(float(s.value(x)) for s in self.sets)
        return v if math.isfinite(v) else math.inf

    def objective(self, z: NDArray[np.float64]) -> float:
        """``t``."""
        return z[-1]

    def objective_jac(self, z: NDArray[np.float64]) -> NDArray[np.float64]:
        """Gradient of ``t`` in ``z``."""
        g = np.zeros(self.dim + 1)
        g[-1] = 1.0
        return g

    def constraint(self, z: NDArray[np.float64]) -> NDArray[np.float64]:
        """``t - h_i(x)`` for every set (``>= 0`` when feasible)."""
        x = z[:-1]
        return z[-1] - np.array([float(s.value(x)) for s in self.sets])

    def constraint_jac(self, z: NDArray[np.float64]) -> NDArray[np.float64]:
        """Jacobian of ``constraint`` in ``z``."""
        x = z[:-1]
        dim = self.dim
        J = np.empty((len(self.sets), dim + 1))
        for i, s in enumerate(self.sets):
            J[i, :dim] = -np.asarray(s.gradient(x), dtype=float)
        J[:, dim] = 1.0
        return J


@dataclass(frozen=True)
class _SearchBox:
    """Where the numerical search samples starts (``[lo, hi]``) and may move (``span`` beyond it).

    Attributes
    ----------
    lo, hi : ndarray, shape (n,)
        The union of the sets' bounding boxes, or a box of half-width 10 around
        the mean of their centres when none has one.
    span : ndarray, shape (n,)
        ``max(hi - lo, 1)``: the search bounds are ``[lo - span, hi + span]``.
    """

    lo: NDArray[np.float64]
    hi: NDArray[np.float64]
    span: NDArray[np.float64]

    @property
    def bounds(self) -> list[tuple[float, float]]:
        """The search bounds per coordinate, ``[lo - span, hi + span]``."""
        return [(float(a), float(b)) for a, b in zip(self.lo - self.span, self.hi + self.span)]

    def clip(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """``x`` moved into the search bounds."""
        return np.clip(x, self.lo - self.span, self.hi + self.span)


@dataclass(frozen=True)
class _Best:
    """The lowest ``max_i h_i`` found so far and where."""

    value: float
    x: NDArray[np.float64]

    def improved(self, value: float, x: NDArray[np.float64]) -> _Best:
        """This, or ``(value, x)`` when ``value`` is strictly lower."""
        return _Best(value, x) if value < self.value else self


def _center_of(s: Set) -> NDArray[np.float64] | None:
    base = s
    while isinstance(base, Tightened):
        base = base.base
    c = getattr(base, "center", None)
    if c is None:
        return None
    c = np.asarray(c, dtype=float)
    return c if c.shape == (s.dim,) else None


def _start_points(sets: Sequence[Set], seed: int, n_random: int) -> tuple[list[NDArray[np.float64]], _SearchBox]:
    """The starts of the search and its box.

    The starts are, in this order: every set's centre and bounding-box centre
    (set by set), ``n_random`` seeded uniform points of the box, the box centre.
    """
    dim = sets[0].dim
    starts: list[NDArray[np.float64]] = []
    lows, highs = [], []
    for s in sets:
        c = _center_of(s)
        if c is not None:
            starts.append(c)
        bb = s.bounding_box()
        if bb is not None:
            lo, hi = (np.asarray(v, dtype=float) for v in bb)
            lows.append(lo)
            highs.append(hi)
            starts.append(0.5 * (lo + hi))
    if lows:
        lo, hi = np.min(lows, axis=0), np.max(highs, axis=0)
    else:
        centre = np.mean(starts, axis=0) if starts else np.zeros(dim)
        lo, hi = centre - 10.0, centre + 10.0
    box = _SearchBox(lo, hi, np.maximum(hi - lo, 1.0))
    rng = np.random.default_rng(seed)
    starts.extend(rng.uniform(lo, hi, size=(n_random, dim)))
    starts.append(0.5 * (lo + hi))
    return starts, box


def _slsqp_from(problem: _Epigraph, z0: NDArray[np.float64], box: _SearchBox) -> NDArray[np.float64] | None:
    """The ``x`` SLSQP reaches on the epigraph problem from ``z0``, or None when it raises."""
    from scipy.optimize import minimize

    try:
        res = minimize(
            problem.objective,
            z0,
            jac=problem.objective_jac,
            method="SLSQP",
            constraints=[{"type": "ineq", "fun": problem.constraint, "jac": problem.constraint_jac}],
            bounds=box.bounds + [(None, None)],
            options={"maxiter": 200, "ftol": 1e-12},
        )
        return np.asarray(res.x[:-1], dtype=float)
    except (ValueError, FloatingPointError):  # pragma: no cover - defensive
        return None


def _slsqp_search(problem: _Epigraph, starts: Sequence[NDArray[np.float64]], box: _SearchBox) -> _Best:
    """The best of the first start and of SLSQP from the better half (at least 4) of the starts."""
    fmax = problem.max_h
    best = _Best(fmax(starts[0]), starts[0])
    scored = sorted(starts, key=fmax)
    for x0 in scored[: max(4, len(scored) // 2)]:
        x0 = box.clip(x0)
        v0 = fmax(x0)
        best = best.improved(v0, x0)
        if not math.isfinite(v0):
            continue
        x = _slsqp_from(problem, np.append(x0, v0), box)
        if x is not None:
            best = best.improved(fmax(x), x)
    return best


def _nelder_mead_polish(problem: _Epigraph, best: _Best, box: _SearchBox) -> _Best:
    """Nelder-Mead on ``max_i h_i`` from ``best``: robust at its kinks (and at the kink of h at a ball centre)."""
    from scipy.optimize import minimize

    dim = problem.dim
    step = 0.05 * box.span
    simplex = np.vstack([best.x] + [best.x + step[i] * np.eye(dim)[i] for i in range(dim)])
    res = minimize(
        problem.max_h,
        best.x,
        method="Nelder-Mead",
        options={"initial_simplex": simplex, "xatol": 1e-10, "fatol": 1e-13, "maxiter": 400 * (dim + 1)},
    )
    x = np.asarray(res.x, dtype=float)
    return best.improved(problem.max_h(x), x)


def _numeric_depth(sets: Sequence[Set], seed: int, n_random: int) -> tuple[float, NDArray[np.float64]]:
    """``max_x -max_i h_i(x)`` and a point attaining it, numerically (``intersection_depth``)."""
    problem = _Epigraph(tuple(sets))
    starts, box = _start_points(sets, seed, n_random)
    best = _nelder_mead_polish(problem, _slsqp_search(problem, starts, box), box)
    return -best.value, np.asarray(best.x, dtype=float)


def intersection_depth(sets: Sequence[Set], *, seed: int = 0, n_random: int = 8) -> tuple[float, NDArray[np.float64]]:
    """Depth of the deepest common point, ``max_x -max_i h_i(x)``, and that point.

    Positive: the sets intersect, and the returned point is at least that
    deep in each (in ``h``, a lower bound on the distance to each boundary
    for distance-like ``h``). Negative: no common point; no point is within
    ``|depth|`` of all sets (``h_i(y) <= dist(y, S_i)`` outside).

    Exact for one ball or ellipse and for two balls (tightened or not):
    ``min((r1 + r2 - |c1 - c2|)/2, r1, r2)``. Otherwise numerical: SLSQP on
    the epigraph form ``min t s.t. h_i(x) <= t`` from the sets' centres and
    bounding-box centres and ``n_random`` seeded random points of the union
    of their bounding boxes, then a Nelder-Mead polish of ``max_i h_i``.
    The point found is a witness, so a positive numerical depth is certain
    (``max_i h_i`` is evaluated there); a negative one could in principle be
    an optimiser miss.

    Parameters
    ----------
    sets : sequence of Set
        At least one set, all of one dimension.
    seed : int, default 0
        Seed of the random starts (the result is deterministic).
    n_random : int, default 8
        Number of random starts.

    Returns
    -------
    depth : float
    point : ndarray, shape (n,)
    """
    sets = list(sets)
    if not sets:
        raise ValueError("intersection_depth needs at least one set")
    dims = {s.dim for s in sets}
    if len(dims) != 1:
        raise ValueError(f"sets of different dimensions: {sorted(dims)}")
    if len(sets) == 1:
        closed = _single_closed(sets[0])
        if closed is not None:
            return closed
    if len(sets) == 2:
        p1, p2 = _ball_params(sets[0]), _ball_params(sets[1])
        if p1 is not None and p2 is not None:
            return _two_balls(p1, p2)
    return _numeric_depth(sets, seed, n_random)


# --------------------------------------------------------------------------
# Checks
# --------------------------------------------------------------------------


def _names(role: str, names: Sequence[str], conjuncts: Mapping[str, str] | None = None) -> str:
    """``keep 'A' (G[0,5] A), 'B' (...)``: the set names with the conjuncts that put them in the phase."""
    conjuncts = conjuncts or {}
    return f"{role} " + ", ".join(f"'{n}'" + (f" ({conjuncts[n]})" if n in conjuncts else "") for n in names)


def _phase_conjuncts(phase: Phase, tasks: Sequence[Task]) -> tuple[dict[str, str], dict[str, str]]:
    """The conjuncts behind the phase's keep and reach rows, by set name (for messages)."""

    def active(window: tuple[float, float] | None) -> bool:
        return window is not None and window[0] <= phase.start < window[1]

    keep: dict[str, list[str]] = {}
    reach: dict[str, list[str]] = {}
    for t in tasks:
        if active(t.keep_window):
            keep.setdefault(t.set_name, []).append(t.text)
        if active(t.reach_window):
            reach.setdefault(t.set_name, []).append(t.text)
    return ({k: " & ".join(v) for k, v in keep.items()}, {k: " & ".join(v) for k, v in reach.items()})


def _intersection_check(
    label: str, subject: str, obj: str, plural: bool, sets: Sequence[Set], cache: dict, key
) -> Check:
    if key not in cache:
        cache[key] = intersection_depth(sets)
    depth, x = cache[key]
    point = tuple(float(v) for v in x)
    # a negative depth -d: no point is within d of every set; for two sets, a gap of 2 d
    # between them (the midpoint of a shortest segment is d from both)
    miss = -depth
    gap = f"a gap of {2 * miss:.3g} between them" if len(sets) == 2 else f"no point within {miss:.3g} of all"
    if obj:
        if depth > 0:
            msg = f"{label}: {subject} meets {obj}: common depth {depth:.3g}"
        else:
            msg = f"{label}: {subject} does not meet {obj}: {gap} (depth {depth:.3g})"
    elif plural:
        if depth > 0:
            msg = f"{label}: {subject} have a common point: depth {depth:.3g}"
        else:
            msg = f"{label}: {subject} have no common point: {gap} (depth {depth:.3g})"
    else:
        if depth > 0:
            msg = f"{subject} is nonempty after tightening: depth {depth:.3g}"
        else:
            msg = f"{subject} is empty after tightening: its depth is {depth:.3g}"
    name = f"{label}: {subject}" + (f" with {obj}" if obj else "")
    return Check(name, bool(depth > 0), float(depth), msg, point)


def _phase_checks(phase: Phase, cache: dict, tasks: Sequence[Task] = ()) -> list[Check]:
    label = f"phase {_window_text(phase.start, phase.end)}"
    keep_of, reach_of = _phase_conjuncts(phase, tasks)
    keep_names = [t.label for t in phase.keep]
    keep_sets = [t.region for t in phase.keep]
    keep_key = tuple(("keep", n) for n in keep_names)
    out = []
    for r in phase.reach:
        if keep_sets:
            out.append(
                _intersection_check(
                    label,
                    _names("reach", [r.label], reach_of),
                    _names("keep", keep_names, keep_of),
                    False,
                    [r.target] + keep_sets,
                    cache,
                    (("reach", r.label),) + keep_key,
                )
            )
    if len(phase.reach) >= 2:
        reach_names = [t.label for t in phase.reach]
        # the translation holds a reached target until its deadline, so targets reached
        # in one phase must share a point; the formula itself may still be satisfiable
        # by visiting them in turn (a limit of the translation, docs/method.md "Spatio-temporal tasks")
        subject = _names("reach targets", reach_names, reach_of) + " (each held once reached, until its deadline)"
        if keep_names:
            subject += " and " + _names("keep", keep_names, keep_of)
        out.append(
            _intersection_check(
                label,
                subject,
                "",
                True,
                [t.target for t in phase.reach] + keep_sets,
                cache,
                tuple(("reach", n) for n in reach_names) + keep_key,
            )
        )
    if keep_sets and (len(keep_sets) >= 2 or not phase.reach):
        out.append(
            _intersection_check(
                label,
                _names("keep", keep_names),
                "",
                len(keep_sets) >= 2,
                keep_sets,
                cache,
                keep_key,
            )
        )
    return out


def _deadline_checks(tasks: Sequence[Task]) -> list[Check]:
    """Check (1): every deadline leaves time after its window start (``Tbar > 0``)."""
    checks: list[Check] = []
    for t in tasks:
        if t.reach_window is None:
            continue
        s, d = t.reach_window
        T = d - s
        checks.append(
            Check(
                f"deadline '{t.reach_key}'",
                T > 0,
                T,
                f"deadline '{t.reach_key}' ({t.text}): {T:g} s from the window start {format_time(s)}"
                + ("" if T > 0 else ": no time to reach it"),
            )
        )
    return checks


def _target_checks(targets: Mapping[str, Set], margin: float, cache: dict) -> list[Check]:
    """Check (3): every reach target is nonempty after tightening."""
    return [
        _intersection_check(
            f"target '{name}'",
            f"reach target '{name}' (tightened by {margin:g})",
            "",
            False,
            [target],
            cache,
            (("reach", name),),
        )
        for name, target in targets.items()
    ]


def _initial_sets(tasks: Sequence[Task]) -> list[tuple[str, str]]:
    """``(set name, conjunct)`` of every set ``x(0)`` must be in, first conjunct per set, in formula order."""
    names: list[tuple[str, str]] = []
    for t in tasks:
        if t.initial and t.set_name not in [n for n, _ in names]:
            names.append((t.set_name, t.text))
    return names


def _initial_state_check(x: NDArray[np.float64], name: str, text: str, set_: Set, margin: float) -> Check:
    """Whether the initial state ``x`` is in ``set_`` (named ``name``, needed by conjunct ``text``)."""
    xt = "(" + ", ".join(f"{v:g}" for v in x) + ")"
    if x.shape[0] != set_.dim:
        raise ValueError(f"initial state {xt} has {x.shape[0]} entries, set '{name}' is in R^{set_.dim}")
    m = -float(set_.value(x))
    if m > 0:
        msg = f"initial state {xt} is inside '{name}' by {m:.3g} ({text} needs x(0) in {name})"
        if m < margin / 2:
            msg += f"; less than the keep margin {margin / 2:g}, the CBF row pulls it deeper"
    else:
        msg = f"initial state {xt} is outside '{name}' by {-m:.3g}, but {text} needs x(0) in {name}"
    return Check(f"x0 {xt} in '{name}'", m > 0, m, msg, tuple(float(v) for v in x), True)


def _initial_state_checks(
    tasks: Sequence[Task], exact: Mapping[str, Set], margin: float, initial_states: Sequence[ArrayLike]
) -> list[Check]:
    """Check (4): every initial state is in every (exact) set ``x(0)`` must be in."""
    names = _initial_sets(tasks)
    checks: list[Check] = []
    for x0 in initial_states:
        x = np.asarray(x0, dtype=float).reshape(-1)
        checks.extend(_initial_state_check(x, name, text, exact[name], margin) for name, text in names)
    return checks


def _checks(
    schedule_phases: Sequence[Phase],
    tasks: Sequence[Task],
    targets: Mapping[str, Set],
    exact: Mapping[str, Set],
    margin: float,
    initial_states: Sequence[ArrayLike] | None,
) -> list[Check]:
    """Every assumption check, one per message: deadlines (1), targets (3), phases (2), initial states (4)."""
    cache: dict = {}
    checks = _deadline_checks(tasks) + _target_checks(targets, margin, cache)
    # (2) sets that must hold together share a point
    for phase in schedule_phases:
        checks.extend(_phase_checks(phase, cache, tasks))
    if initial_states is not None:
        checks.extend(_initial_state_checks(tasks, exact, margin, initial_states))
    # one check per statement (several phases can ask the same, e.g. a keep set on its own)
    unique: dict[str, Check] = {}
    for c in checks:
        unique.setdefault(c.message, c)
    return list(unique.values())


# --------------------------------------------------------------------------
# Public entry points
# --------------------------------------------------------------------------


def build_schedule(
    formula: Formula | str,
    sets: Mapping[str, Set],
    options: ControllerOptions | None = None,
    *,
    margin: float = 0.05,
    check: bool = True,
    initial_states: Sequence[ArrayLike] | None = None,
) -> Schedule:
    """Translate ``formula`` into phases for the controller and check the assumptions.

    Parameters
    ----------
    formula : Formula or str
        A conjunction of ``G[a,b] NAME`` and ``F[a,b] NAME`` (module docstring).
    sets : mapping str -> Set
        The exact sets by name (smooth or not; non-smooth ones are replaced
        by smooth inner approximations in the controller).
    options : ControllerOptions, optional
        Controller options (``mu`` and gain rule for [`Schedule.describe`][stlqp.logic.schedule.Schedule.describe]).
    margin : float, default 0.05
        Reach targets are tightened by ``margin``, keep sets by ``margin / 2``
        (state units).
    check : bool, default True
        Raise [`ScheduleError`][stlqp.logic.schedule.ScheduleError] when a check fails.
    initial_states : sequence of array_like, optional
        Initial states to check against the sets ``x(0)`` must be in.

    Returns
    -------
    Schedule

    Raises
    ------
    FragmentError, UnknownSetError
        For a formula outside the fragment or a predicate that names no set.
    ScheduleError
        When ``check`` and some assumption check fails (all failures listed).
    ValueError
        For a bad margin, sets of different dimensions, or a non-smooth set
        without a smooth inner approximation.
    """
    options = options or ControllerOptions()
    margin = float(margin)
    if not (math.isfinite(margin) and margin >= 0.0):
        raise ValueError(f"margin must be a finite number >= 0, got {margin}")
    if not isinstance(sets, Mapping):
        raise TypeError(f"sets must be a mapping name -> Set, got {type(sets).__name__}")
    tasks = fragment_tasks(formula, sets)
    used = []
    for t in tasks:
        if t.set_name not in used:
            used.append(t.set_name)
    for name in used:
        if not isinstance(sets[name], Set):
            raise TypeError(f"set '{name}' must be a Set, got {type(sets[name]).__name__}")
    dims = {name: sets[name].dim for name in used}
    if len(set(dims.values())) > 1:
        raise ValueError(
            "the sets of the formula have different dimensions: " + ", ".join(f"{n} in R^{d}" for n, d in dims.items())
        )

    smooth: dict[str, Set] = {}
    smoothed: list[SmoothedSet] = []
    for name in used:
        s, info = _smooth_version(name, sets[name])
        smooth[name] = s
        if info is not None:
            smoothed.append(info)
    keep_sets = {n: _tighten(smooth[n], margin / 2.0) for n in used}
    reach_sets = {n: _tighten(smooth[n], margin) for n in used}

    phases = []
    targets: dict[str, Set] = {}
    for start, end in _windows(tasks):
        keep, reach = _rows(tasks, start)
        for n, _ in reach:
            targets.setdefault(n, reach_sets[n])
        phases.append(
            Phase(
                start,
                end,
                tuple(KeepTask(keep_sets[n], n) for n in keep),
                tuple(ReachTask(reach_sets[n], d, n, goal=sets[n]) for n, d in reach),
            )
        )
    checks = _checks(phases, tasks, targets, sets, margin, initial_states)
    schedule = Schedule(tuple(phases), tasks, tuple(checks), phases[-1].end, options, margin, tuple(smoothed))
    if check and not schedule.passed:
        raise ScheduleError(schedule.failed_checks, schedule)
    return schedule


def check_schedule(
    formula: Formula | str,
    sets: Mapping[str, Set],
    options: ControllerOptions | None = None,
    *,
    margin: float = 0.05,
    initial_states: Sequence[ArrayLike] | None = None,
) -> tuple[Check, ...]:
    """All assumption checks of ``formula`` on ``sets``, without raising on failures.

    Same parameters as [`build_schedule`][stlqp.logic.schedule.build_schedule]; returns its ``checks``.
    Fragment and unknown-set errors are still raised.
    """
    return build_schedule(formula, sets, options, margin=margin, check=False, initial_states=initial_states).checks
