"""From a [`Problem`][stlqp.io.spec.Problem] to a controller and verified runs.

[`build`][stlqp.pipeline.build] translates the formula into phases ([`stlqp.logic.schedule`][stlqp.logic.schedule])
and builds the controller; [`plan_runs`][stlqp.pipeline.plan_runs] splices bridge chains per
initial state ([`stlqp.plan.planning`][stlqp.plan.planning]); [`run`][stlqp.pipeline.run] simulates and verifies
every initial state. The ``stlqp`` command and the Python API both go through
these functions, so they give the same numbers.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import ArrayLike

from stlqp.control.controller import Controller, RowOrders
from stlqp.control.feasibility import ReachTimeBound, high_order_starts, reach_time_bound
from stlqp.control.highorder import HighOrderError
from stlqp.control.reldeg import RelativeDegreeError
from stlqp.control.traveltime import SecondOrderRates, second_order_rates
from stlqp.core.errors import SpecError
from stlqp.core.text import format_time
from stlqp.data.phases import Phase
from stlqp.data.runs import Trajectory
from stlqp.io.spec import Problem
from stlqp.logic.geodesic import KeptDistances
from stlqp.logic.schedule import Schedule, build_schedule
from stlqp.logic.stl_formula import Always, Predicate, conjuncts
from stlqp.logic.verify import RunReport
from stlqp.plan.bridging import BridgeError, BridgeNotApplicable
from stlqp.plan.planning import BridgedPlan, plan_phases
from stlqp.plan.rechoice import switch_branch
from stlqp.sets.base import Set
from stlqp.sim.runs import BATCH_MIN_STATES, simulate_runs

__all__ = [
    "build",
    "run",
    "continued",
    "plan_runs",
    "at_period",
    "ReachTimeCheck",
    "least_reach_slack",
    "reach_time_checks",
    "double_integrator_rates",
    "leg_gain_cap",
]


@dataclass(frozen=True)
class ReachTimeCheck:
    """One reach task against the certified lower bound on its reach time from one start.

    Attributes
    ----------
    x0 : tuple of float
    label : str
        ``"goal by 15"``.
    goal : str
        The set's label.
    deadline : float
        The time from ``t = 0`` the task allows.
    bound : ReachTimeBound
        [`stlqp.control.feasibility.reach_time_bound`][stlqp.control.feasibility.reach_time_bound].
    """

    x0: tuple[float, ...]
    label: str
    goal: str
    deadline: float
    bound: ReachTimeBound

    @property
    def passed(self) -> bool:
        """The bound leaves time before the deadline."""
        return self.bound.time <= self.deadline

    def describe(self) -> str:
        """One line for ``stlqp check`` and errors."""
        start = ", ".join(f"{v:g}" for v in self.x0)
        verdict = "leaves" if self.passed else "but the window has"
        return (
            f"reach '{self.label}' from x0 = ({start}): {self.bound.describe(self.goal)}, "
            f"{verdict} {format_time(self.deadline)} s"
        )


def build(
    problem: Problem,
    *,
    initial_states: Sequence[ArrayLike] | None = None,
    check: bool = False,
    refuse_starts: bool = False,
) -> tuple[Controller, Schedule]:
    """The schedule of phases and the controller of a problem.

    Parameters
    ----------
    problem : Problem
    initial_states : sequence of array_like, optional
        Initial states whose membership in the sets ``x(0)`` must be in is
        checked (default: ``problem.x0``).
    check : bool, default False
        Raise [`ScheduleError`][stlqp.logic.schedule.ScheduleError] when an assumption check
        fails (by default the checks are only recorded in the schedule).
    refuse_starts : bool, default False
        Raise [`SpecError`][stlqp.core.errors.SpecError] (key ``simulation.x0``) for an initial state
        outside the high-order safe set of a keep row of relative degree 2
        ([`high_order_starts`][stlqp.control.feasibility.high_order_starts]), with the gain that fixes it.

    Returns
    -------
    controller : Controller
    schedule : Schedule

    Notes
    -----
    Exactly ``build_schedule(problem.formula, problem.sets, problem.options,
    margin=problem.margin, initial_states=...)`` and ``Controller(system,
    schedule.phases, problem.input_limits, problem.options)``.
    """
    states = problem.x0 if initial_states is None else tuple(problem.check_x0(x) for x in initial_states)
    # the intersection checks search the plane numerically and may visit far
    # points where an expression overflows; that is harmless there
    grids: dict[tuple[str, ...], KeptDistances | None] = {}  # the preference's grids, shared by the candidates
    bounds: dict[tuple[Set, tuple[float, ...]], ReachTimeBound | None] = {}  # and its reach-time bounds
    rates = double_integrator_rates(problem)
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        schedule = build_schedule(
            problem.synthesis_formula,
            problem.sets,
            problem.options,
            margin=problem.margin,
            check=check,
            initial_states=states or None,
            prefer=lambda candidate: least_reach_slack(problem, candidate, states, grids, bounds, rates),
            leg_time=None if rates is None else rates.rest_to_rest,
        )
    try:
        controller = Controller(problem.system, schedule.phases, problem.input_limits, problem.options)
    except RelativeDegreeError as exc:  # again, with the input names of the spec
        named = RelativeDegreeError(exc.label, exc.result, problem.input_names)
        raise SpecError(problem.source, "spec.formula", str(named)) from None
    except HighOrderError as exc:
        raise SpecError(problem.source, "spec.formula", str(exc)) from None
    if refuse_starts:
        for x0 in states:
            for start in high_order_starts(controller, x0):
                if not start.holds:
                    raise SpecError(
                        problem.source,
                        "simulation.x0",
                        f"x0 = ({', '.join(f'{v:g}' for v in x0)}): high-order safe set of " + start.describe(),
                    )
    return controller, schedule


def run(
    problem: Problem,
    x0s: Sequence[ArrayLike] | None = None,
    dt: float | None = None,
    progress: Callable[[int, int], None] | None = None,
    *,
    schedule: Schedule | None = None,
    plans: Sequence[BridgedPlan] | None = None,
    batch: bool = True,
    rechoice: bool = True,
    orders: RowOrders | None = None,
) -> list[tuple[Trajectory, RunReport]]:
    """Simulate the closed loop from every initial state and verify each run.

    Parameters
    ----------
    problem : Problem
    x0s : sequence of array_like, optional
        Initial states (default: ``problem.x0``).
    dt : float, optional
        Control period (default: ``problem.dt``).
    progress : callable, optional
        ``progress(done, total)`` in runs, after each run (during a batch, in
        proportion to its control instants).
    schedule : Schedule, optional
        A schedule from [`build`][stlqp.pipeline.build] (built here when omitted).
    plans : sequence of BridgedPlan, optional
        The phases per initial state from [`plan_runs`][stlqp.pipeline.plan_runs] (planned here when omitted).
    batch : bool, default True
        Step the runs that share their phases together on the batch path when
        there are enough of them ([`stlqp.sim.runs.simulate_runs`][stlqp.sim.runs.simulate_runs]); False: one
        by one. The trajectories agree to rounding either way.
    rechoice : bool, default True
        When the planner chose among candidates (``schedule.plan``) and a run fails (a stall, a
        fallback, a missed deadline), continue it from that instant on another candidate that can
        still be met ([`stlqp.plan.rechoice.switch_branch`][stlqp.plan.rechoice.switch_branch]); when
        none is left (or there was one candidate) and the run stalled, continue it on a plan out of
        the stall ([`stlqp.plan.recovery`][stlqp.plan.recovery], unless ``controller.bridging = "off"``).
        The trajectory then carries the [`BranchSwitch`][stlqp.data.runs.BranchSwitch]. Not with a
        disturbance (``problem.disturbance``, simulated on every run).
    orders : RowOrders, optional
        The rows' relative degrees found by another controller of ``problem.system`` (``build``'s
        ``controller.row_orders``), so that they are not sampled again.

    Returns
    -------
    list of (Trajectory, RunReport)
        One per initial state, in order. A run does not depend on the others:
        it equals ``simulate(Controller(system, plan.phases, ...), system, x0,
        t_final, dt, substeps=...)`` followed by ``verify_run(formula, sets,
        trajectory, input_limits, schedule)`` (to rounding when it was stepped
        in a batch).

    Raises
    ------
    SpecError
        Without initial states, or for one of the wrong length.
    ValueError
        For a bad ``dt``.
    """
    states, step = _states_and_step(problem, x0s, dt)
    problem = at_period(problem, step)
    if schedule is None:
        _, schedule = build(problem, initial_states=states, refuse_starts=True)
    if plans is None:
        plans = plan_runs(problem, schedule, states)
    rates = double_integrator_rates(problem) if rechoice else None  # the re-choice's split of visits
    trajectories = simulate_runs(
        problem.system,
        [plan.phases for plan in plans],
        states,
        problem.t_final,
        step,
        input_limits=problem.input_limits,
        options=problem.options,
        substeps=problem.substeps,
        batch_min_states=BATCH_MIN_STATES if batch else len(states) + 1,
        progress=progress,
        disturbance=problem.disturbance,
        orders=orders,
    )
    out = []
    for traj, plan in zip(trajectories, plans):
        report = problem.verify_run(traj, schedule)
        out.append(continued(problem, schedule, plan.phases, traj, report, rates) if rechoice else (traj, report))
    return out


def continued(
    problem: Problem,
    schedule: Schedule,
    phases: Sequence[Phase],
    traj: Trajectory,
    report: RunReport,
    rates: SecondOrderRates | None = None,
) -> tuple[Trajectory, RunReport]:
    """A failed run continued from its first failure on another candidate or out of its stall, verified again.

    [`stlqp.plan.rechoice.switch_branch`][stlqp.plan.rechoice.switch_branch] (its recovery from a stall unless
    ``controller.bridging = "off"``); the run as it is when it was satisfied or nothing applies. A disturbed
    run (``problem.disturbance``) continues on the same disturbed plant.

    Parameters
    ----------
    problem : Problem
    schedule : Schedule
    phases : sequence of Phase
        The phases the run followed (its [`BridgedPlan`][stlqp.plan.planning.BridgedPlan]'s).
    traj, report : Trajectory, RunReport
        The run and its verification.
    rates : SecondOrderRates, optional
        A double integrator's rates ([`double_integrator_rates`][stlqp.pipeline.double_integrator_rates]): the
        continuation splits its visits' windows by their times from rest to rest.
    """
    if report.satisfied or problem.sampled is not None:
        return traj, report
    switched = switch_branch(
        problem.formula,
        problem.sets,
        schedule,
        phases,
        traj,
        report,
        system=problem.system,
        input_limits=problem.input_limits,
        options=problem.options,
        margin=problem.margin,
        t_final=problem.t_final,
        substeps=problem.substeps,
        recover=problem.bridging != "off",
        leg_time=None if rates is None else rates.rest_to_rest,
        disturbance=problem.disturbance,
    )
    if switched is None:
        return traj, report
    return switched, problem.verify_run(switched, schedule)


def at_period(problem: Problem, dt: float) -> Problem:
    """``problem`` with its inter-sample margin for the control period ``dt`` (``controller.intersample``).

    The spec reader builds the margin for the spec's own ``controller.dt``; a run or a sweep at another
    period (``--dt``) needs the margin of that period, or the keep rows are certified for the wrong one
    (a coarser period leaves the sets between samples). Without the margin, ``problem`` as it is.
    """
    o = problem.options
    if o.sample_period is None or o.sample_period == dt:
        return problem
    return replace(problem, options=replace(o, sample_period=float(dt)))


def _states_and_step(
    problem: Problem, x0s: Sequence[ArrayLike] | None, dt: float | None
) -> tuple[tuple[tuple[float, ...], ...], float]:
    """The checked initial states and control period of [`run`][stlqp.pipeline.run]."""
    states = problem.x0 if x0s is None else tuple(problem.check_x0(x, f"x0[{i}]") for i, x in enumerate(x0s))
    if not states:
        raise SpecError(problem.source, "simulation.x0", "no initial states: give simulation.x0 in the spec (or --x0)")
    step = problem.dt if dt is None else float(dt)
    if not (math.isfinite(step) and 0 < step < problem.t_final):
        raise ValueError(f"dt must be a positive number smaller than t_final = {problem.t_final:g}, got {dt}")
    return states, step


#: A way at most this many times the straight distance is not a detour for the double integrator's estimate.
SECOND_ORDER_DETOUR = 1.5


def double_integrator_rates(problem: Problem) -> SecondOrderRates | None:
    """The acceleration and speed of a double integrator's positions
    ([`stlqp.control.traveltime.second_order_rates`][stlqp.control.traveltime.second_order_rates]), the
    velocity bounded by the sets the formula keeps (``G[0,T] NAME``) over its whole horizon; ``None`` for
    other models."""
    horizon = problem.formula.horizon()
    kept = [
        problem.sets[c.child.name]
        for c in conjuncts(problem.formula)
        if isinstance(c, Always)
        and isinstance(c.child, Predicate)
        and c.interval.start <= 0.0
        and c.interval.end >= horizon
        and c.child.name in problem.sets
    ]
    return second_order_rates(problem.system, problem.input_limits, kept)


def least_reach_slack(
    problem: Problem,
    schedule: Schedule,
    x0s: Sequence[ArrayLike],
    fields: dict[tuple[str, ...], KeptDistances | None] | None = None,
    known: dict[tuple[Set, tuple[float, ...]], ReachTimeBound | None] | None = None,
    rates: SecondOrderRates | None = None,
) -> float:
    """The least ``deadline - time`` over [`reach_time_checks`][stlqp.pipeline.reach_time_checks] (``inf`` if none).

    The planner's preference among candidate schedules with the same checks
    ([`stlqp.logic.schedule.build_schedule`][stlqp.logic.schedule.build_schedule], ``prefer``):
    negative when some reach is certainly late. ``time`` is the certified bound, or, for a set the
    input drives directly, the longer estimate along the way that stays in what the task's phase
    keeps (the grid distance of [`stlqp.logic.geodesic`][stlqp.logic.geodesic] at the same largest
    speed): a goal behind an obstacle, or behind a door still closed in that phase, then looks as far
    as it is. The estimate only ranks candidates; the checks use the certified bound. ``fields``: the
    grids already made, by the labels of the sets kept, and ``known``: the bounds already computed
    ([`reach_time_checks`][stlqp.pipeline.reach_time_checks]); both shared by the candidates of one
    formula, whose sets of one name are the same. For a double integrator (``rates``, of
    [`double_integrator_rates`][stlqp.pipeline.double_integrator_rates]) the time along the way is the
    estimate from rest to rest under the acceleration and the kept speed available in every direction
    ([`stlqp.control.traveltime.rest_to_rest_time`][stlqp.control.traveltime.rest_to_rest_time]): the
    certified bound of relative degree 2 sees the acceleration alone, so a far goal behind a maze looked
    near. The way replaces the straight distance there only when it is a real detour, longer than
    `SECOND_ORDER_DETOUR` times the straight distance (stlpy's DoorPuzzle: 1.63 to the goal behind the
    closed doors); below that the grid's own error in a narrow passage (1.2 on stlpy's NarrowPassage) would
    rank a branch the direct controller cannot meet above one it meets.
    """
    fields = {} if fields is None else fields
    slacks = []
    for c in reach_time_checks(problem, schedule, x0s, known):
        time = c.bound.time
        phase, task = next(
            ((p, t) for p in schedule.phases for t in p.reach if (t.label, t.deadline) == (c.goal, c.deadline)),
            (None, None),
        )
        second = c.bound.order == 2 and rates is not None
        if (
            phase is not None
            and task is not None
            and phase.keep
            and (c.bound.order == 1 or second)
            and c.bound.distance > 0.0
        ):
            key = tuple(t.label for t in phase.keep)
            if key not in fields:
                starts = np.asarray([np.asarray(x, dtype=float).reshape(-1) for x in x0s])
                # the box around every set of the problem: the same grid for every candidate
                fields[key] = KeptDistances.around([t.region for t in phase.keep], starts, list(problem.sets.values()))
            field = fields[key]
            goal = task.goal or task.target
            centre = getattr(goal, "center", None)  # a clear straight way to it needs no grid
            toward = None if centre is None else np.asarray(centre, dtype=float)
            x0 = np.asarray(c.x0, dtype=float)
            way = None if field is None else field.detour(x0, goal, c.bound.distance, toward)
            if second and rates is not None:
                detour = way is not None and way > SECOND_ORDER_DETOUR * c.bound.distance
                time = max(time, rates.rest_to_rest(way if detour and way is not None else c.bound.distance))
            elif way is not None and math.isfinite(c.bound.rate) and c.bound.rate > 0.0:
                time = max(time, way / c.bound.rate)
        slacks.append(c.deadline - time)
    return min(slacks) if slacks else math.inf


def reach_time_checks(
    problem: Problem,
    schedule: Schedule,
    x0s: Sequence[ArrayLike],
    known: dict[tuple[Set, tuple[float, ...]], ReachTimeBound | None] | None = None,
) -> tuple[ReachTimeCheck, ...]:
    """Every reach task of ``schedule`` against its certified reach-time bound from each start.

    A bound from ``x0`` holds for any path, so it applies to every reach task,
    whatever phase it is in, with the time from ``t = 0`` to its deadline.
    Tasks whose model or set gives no bound are left out
    ([`reach_time_bound`][stlqp.control.feasibility.reach_time_bound]). ``known``: bounds already
    computed, by goal set (sets compare by value) and start (shared by the candidates of one formula).
    """
    known = {} if known is None else known
    out = []
    for x0 in x0s:
        start = tuple(float(v) for v in np.asarray(x0, dtype=float).reshape(-1))
        seen: set[tuple[str, float]] = set()
        for phase in schedule.phases:
            for task in phase.reach:
                if (task.label, task.deadline) in seen or not math.isfinite(task.deadline):
                    continue
                seen.add((task.label, task.deadline))
                goal = task.goal if task.goal is not None else task.target
                if (goal, start) not in known:
                    known[(goal, start)] = reach_time_bound(goal, problem.system, problem.input_limits, start)
                bound = known[(goal, start)]
                if bound is not None:
                    label = f"{task.label} by {format_time(task.deadline)}"
                    out.append(ReachTimeCheck(start, label, task.label, task.deadline, bound))
    return tuple(out)


def leg_gain_cap(dt: float) -> float:
    """The largest CBF gain a bridge leg gets, ``0.5 / dt``: the sampled row ``h_(k+1) ~ (1 - lam dt) h_k``
    then halves ``h`` at most per control period, the rest of the held input's overshoot being what the
    kept sets' ``margin / 2`` is for (docs/bridging.md, step 5)."""
    return 0.5 / float(dt)


def plan_runs(problem: Problem, schedule: Schedule, x0s: Sequence[ArrayLike]) -> tuple[BridgedPlan, ...]:
    """The controller phases for each initial state (automatic bridging, [`stlqp.plan.planning`][stlqp.plan.planning]).

    With ``controller.bridging = "off"`` every state gets the schedule's
    phases; with ``"auto"`` a chain is used only when its window holds the CBF-aware leg-time
    bound, with ``"uncertified"`` also when it holds the times at the speed alone (the bridge's
    ``cbf_shortfall`` says by how much the other bound is missed). When no chain fits a blocked phase ([`BridgeError`][stlqp.plan.bridging.BridgeError],
    e.g. a window too short for the detour), the direct schedule is used and
    the reason is kept in `note` (shown by
    ``stlqp check`` and in ``report.json``).

    Parameters
    ----------
    problem : Problem
    schedule : Schedule
        The schedule from [`build`][stlqp.pipeline.build].
    x0s : sequence of array_like
        The initial states.

    Returns
    -------
    tuple of BridgedPlan
        One per initial state, in order.
    """
    plans = []
    rates = double_integrator_rates(problem) if problem.bridging != "off" else None
    for x0 in x0s:
        if problem.bridging == "off":
            plans.append(BridgedPlan(schedule.phases, ()))
            continue
        try:
            plans.append(
                plan_phases(
                    schedule,
                    x0,
                    problem.input_limits,
                    problem.options,
                    speed_fallback=problem.bridging == "uncertified",
                    system=problem.system,
                    rates=rates,
                    leg_gain_cap=leg_gain_cap(problem.dt) if problem.leg_gains else None,
                )
            )
        except BridgeNotApplicable as exc:
            plans.append(BridgedPlan(schedule.phases, (), note=str(exc), applicable=False))
        except BridgeError as exc:
            plans.append(BridgedPlan(schedule.phases, (), note=str(exc)))
    return tuple(plans)
