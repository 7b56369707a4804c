r"""From an STL formula to timed phases of keep (CBF) and reach (PT-CLF) rows.

The controller ([`stlqp.control.controller`][stlqp.control.controller]) works on *phases*: on each
window ``[t_i, t_{i+1})`` it keeps some sets (CBF rows, paper eqs. (S inv),
(Si inv const)) and drives to others by a deadline (PT-CLF rows, eq.
(Si+1 FxTS reach)). A mission is an STL formula over named sets
(``docs/spec-format.md``, ``[spec]``). [`build_schedule`][stlqp.logic.schedule.build_schedule]

* takes the conjuncts' windows from [`stlqp.logic.fragment`][stlqp.logic.fragment] (which refuses a
  formula outside the fragment ``G[a,b] P`` / ``F[a,b] P`` joined by ``&``);
* translates them into [`Phase`][stlqp.data.phases.Phase] objects, one per
  window between the breakpoints ``{0} U {finite interval ends}``, with
  smooth controller sets tightened by ``margin`` (reach) and ``margin / 2``
  (keep); the goal of every [`ReachTask`][stlqp.data.phases.ReachTask] is the
  exact set;
* runs the assumption checks of [`stlqp.logic.checks`][stlqp.logic.checks] (paper, Section IV
  before Problem 2) and raises [`ScheduleError`][stlqp.logic.schedule.ScheduleError] listing every
  failed check unless ``check=False``;
* describes the result for ``stlqp check`` ([`Schedule.describe`][stlqp.logic.schedule.Schedule.describe]) and
  for ``report.json`` ([`Schedule.to_dict`][stlqp.logic.schedule.Schedule.to_dict]).

Within a phase the rows are the conditions of the paper's Theorem 4, which
QP u P2 meets when it is feasible (Theorem 5). The translation rule, why it
is sound, the margins and the checks: ``docs/method.md``, "Spatio-temporal
tasks" and "Margins".
"""

from __future__ import annotations

import dataclasses
import functools
import importlib
import math
from collections.abc import Callable, Collection, Mapping, Sequence
from dataclasses import dataclass, field
from typing import cast

from numpy.typing import ArrayLike

from stlqp.control import formulations
from stlqp.control.highorder import reach_gains
from stlqp.control.options import ControllerOptions
from stlqp.core.jsonsafe import json_float
from stlqp.core.text import format_time
from stlqp.data.phases import KeepTask, Phase, ReachTask
from stlqp.logic.candidates import SetMemo, sure_to_fail
from stlqp.logic.checks import Check, assumption_checks, window_text
from stlqp.logic.connected import union_checks
from stlqp.logic.depth import intersection_depth
from stlqp.logic.fragment import FRAGMENT_TEXT as FRAGMENT_TEXT
from stlqp.logic.fragment import MAX_TIME as MAX_TIME
from stlqp.logic.fragment import FragmentError, Task, UnknownSetError, fragment_tasks, interval_breakpoints
from stlqp.logic.planner import PlannedCandidate, PlanReport, plan
from stlqp.logic.rewrite import rewrite
from stlqp.logic.stl_formula import Formula
from stlqp.logic.stl_parse import as_formula
from stlqp.logic.visits import order_visits, resolve_untils
from stlqp.sets.base import Set, Tightened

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
    "MAX_EVALUATED",
    "PlanReport",
    "schedule_phases",
    "json_float",
]


#: Most candidate schedules [`build_schedule`][stlqp.logic.schedule.build_schedule] builds and checks
#: for one formula (each costs the assumption checks).
MAX_EVALUATED = 8

#: Most of the planner's candidates a formula's schedule is chosen among (their phases are built
#: and scored; the rest are counted as not evaluated).
MAX_STRUCTURAL = 16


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
        tried = ""
        if schedule.plan is not None and len(schedule.plan.candidates) > 1:
            tried = f"; the planner tried {len(schedule.plan.candidates)} candidate schedules, this is the best"
        super().__init__(
            f"{len(failed)} assumption check(s) of the schedule failed "
            f"(paper Sec. IV: consecutive sets must intersect, deadlines must leave time){tried}:\n{lines}"
        )
        self.failed = tuple(failed)
        self.schedule = schedule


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
    plan : PlanReport or None
        How the planner turned the formula into this schedule (``None`` when the formula was
        translated as written).
    """

    phases: tuple[Phase, ...]
    tasks: tuple[Task, ...]
    checks: tuple[Check, ...]
    horizon: float
    options: ControllerOptions = field(default_factory=ControllerOptions)
    margin: float = 0.05
    smoothed: tuple[SmoothedSet, ...] = ()
    plan: PlanReport | None = None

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

    def describe(self, checks: bool = True, high_order: Collection[str] = ()) -> str:
        """Readable multi-line text of the phases (and checks).

        For every reach row: the deadline, the time ``T`` from the phase
        start, and the gains ``a1, a2`` and settling-time bound that meet it
        ([`stlqp.control.fixedtime.gains_for_deadline`][stlqp.control.fixedtime.gains_for_deadline] with the options'
        ``mu`` and gain rule; for the ``paper`` formulation, where ``a1, a2`` are
        decision variables, their lower bounds from (a1 T const),
        (a2 T const)). The settling bound is Parsegov's
        (``FixedTimeGains.settling_bound``). A reach row of relative degree 2
        (its label in ``high_order``) gets gains for the approach share of its
        window ([`stlqp.control.highorder.reach_gains`][stlqp.control.highorder.reach_gains]).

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
        if self.plan is not None:
            lines.extend(self.plan.describe())
        for s in self.smoothed:
            lines.append(f"  set '{s.name}': smooth inner approximation ({s.method}), gap <= {s.gap:.3g}")
        for i, phase in enumerate(self.phases, 1):
            lines.append(f"  phase {i} {window_text(phase.start, phase.end)}:")
            keep = ", ".join(t.label for t in phase.keep) or "(nothing)"
            lines.append(f"    keep   {keep}")
            if not phase.reach:
                lines.append("    reach  (nothing)")
            for t in phase.reach:
                T = t.deadline - phase.start
                formulation = formulations.get(opt.formulation)
                order = 2 if t.label in high_order else 1
                g = reach_gains(T, order, opt)
                gains = formulation.gains_text(g)
                window = f"T = {T:g}" if order == 1 else f"relative degree 2: {g.deadline:g} of T = {T:g}"
                lines.append(
                    f"    reach  {t.label} by {format_time(t.deadline)} ({window}: "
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
            "plan": None if self.plan is None else self.plan.to_dict(),
        }


def _windows(tasks: Sequence[Task]) -> list[tuple[float, float]]:
    points = interval_breakpoints(t.interval for t in tasks)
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


@dataclass(frozen=True)
class _Versions:
    """The controller's versions of one set: smooth (with what was smoothed), keep and reach tightenings."""

    smooth: Set
    info: SmoothedSet | None
    keep: Set
    reach: Set


def _versions(name: str, set_: Set, *, margin: float) -> _Versions:
    smooth, info = _smooth_version(name, set_)
    return _Versions(smooth, info, _tighten(smooth, margin / 2.0), _tighten(smooth, margin))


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


def build_schedule(
    formula: Formula | str,
    sets: Mapping[str, Set],
    options: ControllerOptions | None = None,
    *,
    margin: float = 0.05,
    check: bool = True,
    initial_states: Sequence[ArrayLike] | None = None,
    prefer: Callable[[Schedule], float] | None = None,
    leg_time: Callable[[float], float] | None = None,
) -> Schedule:
    """Translate ``formula`` into phases for the controller and check the assumptions.

    A formula in the fragment (a conjunction of ``G[a,b] NAME`` and ``F[a,b] NAME``, after the
    exact rewrites of [`stlqp.logic.rewrite`][stlqp.logic.rewrite]) is translated as it is. When its
    checks fail, or when the formula is beyond the fragment (``|``, ``U``, patrols, reach and
    stay, ...), the planner ([`stlqp.logic.planner`][stlqp.logic.planner],
    [`stlqp.logic.visits`][stlqp.logic.visits]) gives candidate formulas in the fragment that
    imply it; up to ``MAX_EVALUATED`` of them are built and checked, and the best one is kept
    (fewest failed checks about the formula, then fewest failed checks in all, then the largest
    ``prefer`` score, then the order of the formula). The choice is in
    [`Schedule.plan`][stlqp.logic.schedule.Schedule].

    Parameters
    ----------
    formula : Formula or str
        The mission (module docstring).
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
        Initial states to check against the sets ``x(0)`` must be in (and to estimate the
        first leg of ordered visits from).
    prefer : callable Schedule -> float, optional
        A score of a candidate schedule, larger is better (the command line passes the least
        slack of the input-aware reach-time bounds), used to rank candidates with the same checks.
    leg_time : callable, optional
        The estimated time of a leg of a given length, for the split of a window among ordered
        visits ([`stlqp.logic.visits.order_visits`][stlqp.logic.visits.order_visits]; a double
        integrator's); ``None``: split by length.

    Returns
    -------
    Schedule

    Raises
    ------
    FragmentError, UnknownSetError
        For a formula the planner cannot take or a predicate that names no set.
    ScheduleError
        When ``check`` and some assumption check of the chosen candidate fails (all listed).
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
    original = as_formula(formula)
    candidates = plan(original, sets)
    memo = SetMemo(margin)
    structural = [
        _pending(c.formula, c.steps, sets, options, margin, k, memo) for k, c in enumerate(candidates[:MAX_STRUCTURAL])
    ]
    # a candidate that must fail its checks (two sets of one phase do not meet) is not checked:
    # its orderings of visits take its place; the rest are checked in the order of their score
    # until one passes, and one that fails adds its orderings
    tried: list[_Pending] = []
    skipped = max(0, len(candidates) - MAX_STRUCTURAL)
    ruled_out = 0
    queue: list[_Pending] = []
    score = _Scores(prefer)

    def expand(item: _Pending) -> None:
        nonlocal ruled_out
        for ordered in order_visits(
            item.fragment, item.sets, initial_states=initial_states, margin=margin, memo=memo, leg_time=leg_time
        ):
            q = _pending(
                ordered.formula,
                item.steps + ordered.steps,
                item.sets,
                options,
                margin,
                len(structural) + len(queue) + len(tried),
                memo,
            )
            if q.sure_to_fail:
                ruled_out += 1
            else:
                queue.append(q)

    for item in structural:
        if item.sure_to_fail:
            ruled_out += 1
            expand(item)
        else:
            queue.append(item)
    while queue:
        if len(tried) >= MAX_EVALUATED:
            skipped += len(queue)
            break
        if len(queue) > 1:
            queue.sort(key=lambda p: (-score(p), p.order))
        item = queue.pop(0)
        if _checked(item, margin, initial_states, tried).schedule.passed:
            skipped += len(queue)
            break
        expand(item)
    if not tried:  # every candidate must fail: check the first one, to say why
        _checked(structural[0], margin, initial_states, tried)
        ruled_out -= 1
    scores = [score(p) for p in tried] if len(tried) > 1 else [0.0]
    best = min(
        range(len(tried)),
        key=lambda k: (
            len(tried[k].schedule.infeasible_checks),
            len(tried[k].schedule.failed_checks),
            -scores[k],
            tried[k].order,
        ),
    )
    steps_best, schedule = tried[best].steps, tried[best].schedule
    if len(tried) > 1 or steps_best or skipped or ruled_out:
        report = PlanReport(
            str(original),
            best,
            tuple(
                PlannedCandidate(
                    str(resolve_untils(p.formula)), p.steps, len(p.schedule.failed_checks), score(p) if prefer else None
                )
                for p in tried
            ),
            skipped,
            ruled_out,
        )
        schedule = dataclasses.replace(schedule, plan=report)
    if check and not schedule.passed:
        raise ScheduleError(schedule.failed_checks, schedule)
    return schedule


class _Scores:
    """``prefer`` of a candidate, computed once and only where candidates are compared (a formula with
    one candidate never asks for it: the planner's preference measures legs on grids); 0 without it."""

    def __init__(self, prefer: Callable[[Schedule], float] | None) -> None:
        self._prefer = prefer
        self._known: dict[int, float] = {}

    def __call__(self, item: _Pending) -> float:
        if self._prefer is None:
            return 0.0
        if item.order not in self._known:  # a candidate's order is unique in one build_schedule
            self._known[item.order] = float(self._prefer(item.schedule))
        return self._known[item.order]


@dataclass(frozen=True)
class _Pending:
    """A candidate with its phases built; ``schedule.checks`` are filled in when it is evaluated."""

    formula: Formula
    steps: tuple[str, ...]
    schedule: Schedule
    fragment: Formula
    sets: dict[str, Set]
    targets: dict[str, Set]
    order: int
    sure_to_fail: bool


def _pending(
    formula: Formula,
    steps: tuple[str, ...],
    sets: Mapping[str, Set],
    options: ControllerOptions,
    margin: float,
    order: int,
    memo: SetMemo,
) -> _Pending:
    schedule, fragment, fragment_sets, targets = _build_candidate(formula, sets, options, margin, memo)
    fails = sure_to_fail(schedule.phases, fragment_sets, memo)
    return _Pending(formula, steps, schedule, fragment, fragment_sets, targets, order, fails)


def _checked(
    item: _Pending, margin: float, initial_states: Sequence[ArrayLike] | None, tried: list[_Pending]
) -> _Pending:
    """``item`` with its assumption checks run, appended to ``tried``."""
    checks = assumption_checks(
        item.schedule.phases, item.schedule.tasks, item.targets, item.sets, margin, initial_states
    ) + union_checks(item.schedule.phases, item.sets, margin, initial_states)
    done = dataclasses.replace(item, schedule=dataclasses.replace(item.schedule, checks=tuple(checks)))
    tried.append(done)
    return done


def schedule_phases(
    formula: Formula | str,
    sets: Mapping[str, Set],
    options: ControllerOptions | None = None,
    *,
    margin: float = 0.05,
    memo: SetMemo | None = None,
) -> tuple[Schedule, dict[str, Set]]:
    """The phases of a formula in the fragment, without the assumption checks (cheap).

    For comparing many candidates before checking the few that matter
    ([`stlqp.plan.rechoice`][stlqp.plan.rechoice]); ``schedule.checks`` is empty, so it says nothing
    about feasibility. Returns the schedule and the sets after the exact rewrites.
    """
    schedule, _, fragment_sets, _ = _build_candidate(
        as_formula(formula), sets, options or ControllerOptions(), float(margin), memo
    )
    return schedule, fragment_sets


def _build_candidate(
    formula: Formula,
    sets: Mapping[str, Set],
    options: ControllerOptions,
    margin: float,
    memo: SetMemo | None = None,
) -> tuple[Schedule, Formula, dict[str, Set], dict[str, Set]]:
    """The phases of one fragment formula (no checks yet), the rewritten formula and sets, the targets."""
    # exact rewrites first (G over &, F over a conjunction of sets, !P, true: stlqp.logic.rewrite)
    formula, sets = rewrite(formula, sets)
    # the untils whose instant no ordering of visits chose: released at their deadlines
    tasks = fragment_tasks(resolve_untils(formula), sets)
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

    memo = memo if memo is not None else SetMemo(margin)
    smoothed: list[SmoothedSet] = []
    keep_sets: dict[str, Set] = {}
    reach_sets: dict[str, Set] = {}
    for name in used:
        # once per set for all the candidates of a formula (SetMemo checks the set by value)
        versions = cast(
            _Versions, memo.made("versions", name, sets[name], functools.partial(_versions, name, margin=margin))
        )
        if versions.info is not None:
            smoothed.append(versions.info)
        keep_sets[name], reach_sets[name] = versions.keep, versions.reach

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
    schedule = Schedule(tuple(phases), tasks, (), phases[-1].end, options, margin, tuple(smoothed))
    return schedule, formula, sets, targets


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
