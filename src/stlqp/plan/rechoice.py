r"""When the planned candidate fails during a run, continue on another one that can still succeed.

Problem solved
--------------
The planner ([`stlqp.logic.planner`][stlqp.logic.planner]) chooses one candidate before
the run ("visit A, then B"; "reach the dock, not the pad"). A run can still lose it: the
state stalls against a barrier (a CLF-CBF deadlock), the QP falls back, a deadline passes.
[`switch_branch`][stlqp.plan.rechoice.switch_branch] finds the first such event from what
was known at its time (the run's own diagnostics, [`stlqp.logic.diagnosis`][stlqp.logic.diagnosis]:
a stall is known ``STALL_TIME`` after it began, a fallback at once, a missed deadline at
the deadline), and from that control instant ``t_s`` and state ``x_s`` continues on the
best candidate that can still be met:

* for every candidate of the formula (the planner's, before any ordering of visits) its
  *residual* at ``t_s``: a ``F[a,b] P`` already met on the run so far is dropped, one whose
  window is over is a failure, else it becomes ``F[max(a, t_s), b] P``; a ``G[a,b] P`` must
  have held so far and becomes ``G[max(a, t_s), b] P`` (``x_s`` in ``P`` if it is in force);
* a residual met from ``t_s`` on, joined to the run so far, satisfies the candidate and so
  the formula (each conjunct is met either on the prefix or on the rest);
* each residual, and its orderings of visits from ``x_s`` ([`stlqp.logic.visits`][stlqp.logic.visits]),
  is built into phases and kept when its checks about the formula pass, every keep set in
  force at ``t_s`` contains ``x_s``, and it differs from the plan that just failed; the one
  with the largest least slack of the input-aware reach-time bounds from ``x_s`` wins.

The run is then simulated again from ``(t_s, x_s)`` under the joined phases (the old ones
before ``t_s``, the new ones after), and the [`BranchSwitch`][stlqp.data.runs.BranchSwitch]
is recorded on the trajectory. The verifier checks the original formula on the joined run.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence

import numpy as np
from numpy.typing import NDArray

from stlqp.control.controller import Controller
from stlqp.control.feasibility import reach_time_bound
from stlqp.control.options import ControllerOptions
from stlqp.control.qp import InputPolytope
from stlqp.core.text import format_time
from stlqp.data.phases import Phase, ReachTask
from stlqp.data.runs import BranchSwitch, StepLog, Trajectory
from stlqp.logic.candidates import SetMemo, sure_to_fail
from stlqp.logic.diagnosis import STALL_TIME, Diagnosis, diagnose, progress_coordinates
from stlqp.logic.planner import plan
from stlqp.logic.rewrite import rewrite
from stlqp.logic.schedule import MAX_STRUCTURAL, Schedule, build_schedule, schedule_phases
from stlqp.logic.stl_formula import Always, And, Eventually, Formula, Interval, Predicate, Until, conjuncts
from stlqp.logic.verify import RunReport
from stlqp.logic.visits import order_visits
from stlqp.models.disturbance import Disturbance
from stlqp.models.dynamics import ControlAffine
from stlqp.plan.recovery import recovery_phases
from stlqp.sets.base import Set
from stlqp.sim.disturbed import simulate_disturbed

__all__ = ["MAX_CHECKED", "MISS_CHECK_PERIOD", "switch_branch", "switch_time", "residual"]


#: How often (seconds) a run is tested for a reach task it can no longer meet.
MISS_CHECK_PERIOD = 0.05

#: Most continuations whose assumption checks are run (the most promising by reach-time slack).
MAX_CHECKED = 3


def switch_time(
    traj: Trajectory,
    report: RunReport,
    phases: Sequence[Phase] | None = None,
    system: ControlAffine | None = None,
    input_limits: InputPolytope | None = None,
) -> tuple[float, str] | None:
    """The first instant the run's plan is known to fail, and why (``None``: it did not fail).

    A stall is known ``STALL_TIME`` after it began, a fallback of the QP at its first step, a
    reach task not met by its deadline at the deadline. With ``phases``, ``system`` and
    ``input_limits``, also the first instant (tested every ``MISS_CHECK_PERIOD`` s) at which a
    pending reach task certainly cannot be met any more: its input-aware reach-time bound from
    the state then ([`stlqp.control.feasibility.reach_time_bound`][stlqp.control.feasibility.reach_time_bound],
    a lower bound over every path) exceeds the time left.
    """
    if report.satisfied:
        return None
    moving = None if phases is None else progress_coordinates(phases, traj.x.shape[1])
    event = _first_event(traj, diagnose(traj, report, coordinates=moving), phases, system, input_limits)
    return None if event is None else (event[0], event[1])


def _first_event(
    traj: Trajectory,
    d: Diagnosis,
    phases: Sequence[Phase] | None,
    system: ControlAffine | None,
    input_limits: InputPolytope | None,
) -> tuple[float, str, str] | None:
    """``switch_time``'s ``(time, reason)`` from the run's diagnosis ``d``, and what it is: ``"stall"``,
    ``"fallback"``, ``"late"`` or ``"miss"``."""
    events: list[tuple[float, str, str]] = []
    if d.stalled_from is not None:
        events.append((d.stalled_from + STALL_TIME, f"stalled from t = {d.stalled_from:g}", "stall"))
    if d.fallback_from is not None:
        events.append((d.fallback_from, "the QP fell back", "fallback"))
    for task, deadline, _ in d.late:
        events.append((deadline, f"'{task}' not reached by its deadline", "late"))
    if phases is not None and system is not None and input_limits is not None:
        miss = _certain_miss(traj, phases, system, input_limits, min(events)[0] if events else math.inf)
        if miss is not None:
            events.append((*miss, "miss"))
    if not events:
        return None
    return min(events)


def _certain_miss(
    traj: Trajectory, phases: Sequence[Phase], system: ControlAffine, limits: InputPolytope, until: float
) -> tuple[float, str] | None:
    """The first tested instant before ``until`` where a pending reach task can no longer be met."""
    times = np.asarray(traj.control_times, dtype=float)
    stride = max(1, int(round(MISS_CHECK_PERIOD / traj.dt)))
    for k in range(0, len(times), stride):
        now = float(times[k])
        if now >= until:
            return None
        phase = next((p for p in phases if p.start <= now < p.end), None)
        if phase is None or not phase.reach:
            continue
        _, x = _state_at(traj, now)
        for task in phase.reach:
            goal = task.goal if task.goal is not None else task.target
            if float(np.asarray(goal.value(x)).reshape(-1)[0]) <= 0.0:
                continue
            bound = reach_time_bound(goal, system, limits, tuple(float(v) for v in x))
            if bound is not None and bound.time > task.deadline - now + 1e-9:
                return now, (
                    f"'{task.label} by {task.deadline:g}' can no longer be met: at least {bound.time:.3g} s "
                    f"from the state at t = {now:g}, {task.deadline - now:.3g} s left"
                )
    return None


def _state_at(traj: Trajectory, t: float) -> tuple[int, NDArray[np.float64]]:
    """Index into ``traj.t`` of the control instant ``t`` and the state there."""
    i = int(np.clip(np.searchsorted(traj.t, t - 1e-12), 0, len(traj.t) - 1))
    return i, np.asarray(traj.x[i], dtype=float)


def residual(
    formula: Formula, sets: Mapping[str, Set], t: NDArray[np.float64], x: NDArray[np.float64], now: float
) -> Formula | None:
    """What is left of a fragment formula at ``now`` after the run ``(t, x)`` so far (module docstring).

    ``None`` when the run so far already violates it (a window over and unmet, a hold broken).
    """
    out: list[Formula] = []
    for c in conjuncts(formula):
        if isinstance(c, Until) and isinstance(c.left, Predicate) and isinstance(c.right, Predicate):
            rest = _until_residual(c, sets, t, x, now)
            if rest is False:
                return None
            if rest is not True:
                out.append(rest)
            continue
        if not (isinstance(c, (Always, Eventually)) and isinstance(c.child, Predicate)):
            return None
        h_set = sets[c.child.name]
        a, b = c.interval.start, c.interval.end
        seen = (t >= a - 1e-12) & (t <= min(b, now) + 1e-12)
        values = np.asarray(h_set.value(x[seen]), dtype=float) if np.any(seen) else np.empty(0)
        if isinstance(c, Eventually):
            if values.size and float(values.min()) < 0.0:
                continue  # met already
            if b < now:
                return None
            out.append(Eventually(Interval(max(a, now), b), c.child))
        else:
            if values.size and float(values.max()) >= 0.0:
                return None
            if b <= now:
                continue
            out.append(Always(Interval(max(a, now), b), c.child))
    if not out:
        return None
    return out[0] if len(out) == 1 else And(*out)


def _until_residual(
    c: Until, sets: Mapping[str, Set], t: NDArray[np.float64], x: NDArray[np.float64], now: float
) -> Formula | bool:
    """What is left of ``P U[a,b] Q`` (at time 0) at ``now``: ``True`` met, ``False`` violated, or an until.

    Met when ``Q`` held at some sampled ``tau`` in ``[a, min(b, now)]`` with ``P`` on every sample
    of ``[0, tau]``; violated when ``P`` broke before any such ``tau`` or the window is over;
    else ``P U[max(a, now), b] Q``, whose ``P`` on ``[0, now]`` the run so far has met.
    """
    a, b = c.interval.start, c.interval.end
    seen = t <= now + 1e-12
    p_values = np.asarray(sets[c.left.name].value(x[seen]), dtype=float).reshape(-1)  # type: ignore[attr-defined]
    q_values = np.asarray(sets[c.right.name].value(x[seen]), dtype=float).reshape(-1)  # type: ignore[attr-defined]
    held = np.logical_and.accumulate(p_values < 0.0)  # P on every sample up to each one
    in_window = (t[seen] >= a - 1e-12) & (t[seen] <= b + 1e-12)
    if np.any(held & in_window & (q_values < 0.0)):
        return True
    if (held.size and not held[-1]) or b < now:
        return False
    return Until(Interval(max(a, now), b), c.left, c.right)


def _joined_phases(old: Sequence[Phase], new: Sequence[Phase], now: float) -> tuple[Phase, ...]:
    before = [Phase(p.start, min(p.end, now), p.keep, p.reach) for p in old if p.start < now]
    after = [Phase(max(p.start, now), p.end, p.keep, p.reach) for p in new if p.end > now]
    return tuple(before + after)


def _phases_from(
    phases: Sequence[Phase], now: float
) -> list[tuple[float, tuple[str, ...], tuple[tuple[str, float], ...]]]:
    return [
        (max(p.start, now), tuple(k.label for k in p.keep), tuple((r.label, r.deadline) for r in p.reach))
        for p in phases
        if p.end > now
    ]


def _slack(phases: Sequence[Phase], system: ControlAffine, limits: InputPolytope, x: NDArray, now: float) -> float:
    """The least ``deadline - now - bound`` over the reach tasks after ``now`` (``inf`` when none has a bound)."""
    slacks = [math.inf]
    for phase in phases:
        if phase.end <= now:
            continue
        for task in phase.reach:
            goal = task.goal if task.goal is not None else task.target
            bound = reach_time_bound(goal, system, limits, tuple(float(v) for v in x))
            if bound is not None:
                slacks.append(task.deadline - now - bound.time)
    return min(slacks)


def _holds(schedule: Schedule, x: NDArray, now: float) -> bool:
    for phase in schedule.phases:
        if phase.start <= now < phase.end:
            return all(float(np.asarray(k.region.value(x)).reshape(-1)[0]) <= 0.0 for k in phase.keep)
    return True


def _late_phases(
    phases: Sequence[Phase], report: RunReport, now: float, t_final: float
) -> tuple[tuple[Phase, ...], tuple[str, ...]] | None:
    """The phases from ``now`` on with every reach task missed by ``now`` running on to ``t_final``.

    A reach row ends with its phase; after a missed deadline the run would never say when, if ever, the
    set was reached (issue: "how late the robot would have been"). The missed rows are added to every
    later phase (their keep rows still hold) and to a last phase up to ``t_final``; their gains are for
    the time left to ``t_final``. ``None`` when no missed task is found or no time is left.
    """
    late_keys = set(report.late)
    missed: dict[str, ReachTask] = {}
    for phase in phases:
        for task in phase.reach:
            key = f"{task.label} by {format_time(task.deadline)}"
            if key in late_keys and task.deadline <= now + 1e-9 and key not in missed:
                missed[key] = task
    if not missed or not t_final > now:
        return None
    rows = tuple(ReachTask(t.target, t_final, f"{t.label} (late)", t.goal) for t in missed.values())
    # the phases from now to t_final (a phase from t_final on is never run, and a row due at t_final cannot start there)
    after = [
        Phase(max(p.start, now), p.end, p.keep, p.reach + rows) for p in phases if p.end > now and p.start < t_final
    ]
    last = after[-1].end if after else now
    if last < t_final:
        after.append(Phase(last, t_final, (), rows))
    return tuple(after), tuple(missed)


def _best_candidate(
    formula: Formula,
    sets: Mapping[str, Set],
    phases: Sequence[Phase],
    t_seen: NDArray[np.float64],
    x_seen: NDArray[np.float64],
    now: float,
    x_now: NDArray[np.float64],
    *,
    system: ControlAffine,
    input_limits: InputPolytope,
    options: ControllerOptions,
    margin: float,
    leg_time: Callable[[float], float] | None,
) -> tuple[float, int, Formula, Schedule, dict[str, Set]] | None:
    """The candidate the run continues on from ``(now, x_now)`` (module docstring), or ``None``."""
    failed_plan = _phases_from(phases, now)
    memo = SetMemo(margin)
    ranked: list[tuple[float, int, Formula, dict[str, Set]]] = []
    for cand in plan(formula, sets)[:MAX_STRUCTURAL]:
        fragment, fragment_sets = rewrite(cand.formula, sets)
        rest = residual(fragment, fragment_sets, t_seen, x_seen, now)
        if rest is None:
            continue
        ordered = order_visits(rest, fragment_sets, initial_states=[x_now], margin=margin, memo=memo, leg_time=leg_time)
        for f in [rest] + [o.formula for o in ordered[:2]]:
            try:
                with np.errstate(all="ignore"):
                    phases_only, option_sets = schedule_phases(f, fragment_sets, options, margin=margin, memo=memo)
            except (ValueError, TypeError):
                continue
            ahead = [p for p in phases_only.phases if p.end > now]
            if not _holds(phases_only, x_now, now) or _phases_from(phases_only.phases, now) == failed_plan:
                continue
            if sure_to_fail(ahead, option_sets, memo):
                continue
            ranked.append((_slack(phases_only.phases, system, input_limits, x_now, now), len(ranked), f, option_sets))
    ranked.sort(key=lambda r: (-r[0], r[1]))
    best: tuple[float, int, Formula, Schedule, dict[str, Set]] | None = None
    for slack, order, f, option_sets in ranked[:MAX_CHECKED]:  # the checks only for the most promising
        with np.errstate(all="ignore"):
            built = build_schedule(f, option_sets, options, margin=margin, check=False)
        if not built.infeasible_checks:
            best = (slack, order, f, built, option_sets)
            break
    return best


def switch_branch(
    formula: Formula,
    sets: Mapping[str, Set],
    schedule: Schedule,
    phases: Sequence[Phase],
    traj: Trajectory,
    report: RunReport,
    *,
    system: ControlAffine,
    input_limits: InputPolytope,
    options: ControllerOptions,
    margin: float,
    t_final: float,
    substeps: int = 4,
    leg_time: Callable[[float], float] | None = None,
    recover: bool = True,
    disturbance: Disturbance | None = None,
) -> Trajectory | None:
    """The run continued on another candidate from the first failure of its plan (module docstring).

    When no other candidate can be met and the failure is a stall, the run continues on a plan out of
    the stall from its state ([`stlqp.plan.recovery`][stlqp.plan.recovery]: a retreat, then a bridge
    chain to the stalled phase's target), with ``recover``.

    Parameters
    ----------
    formula : Formula
        The mission as written.
    sets : mapping str -> Set
        The exact sets.
    schedule : Schedule
        The schedule the run followed (with its [`PlanReport`][stlqp.logic.planner.PlanReport]).
    phases : sequence of Phase
        The phases the run followed (the schedule's, or its bridged version).
    traj, report : Trajectory, RunReport
        The run and its verification.
    system, input_limits, options, margin, t_final, substeps
        As for the run.
    leg_time : callable, optional
        The estimated time of a leg of a given length for the split of a residual's ordered visits
        ([`stlqp.logic.visits.order_visits`][stlqp.logic.visits.order_visits]; a double integrator's, as
        in the planning before the run); ``None``: split by length.
    recover : bool, default True
        Plan out of a stall when no other candidate is left (``controller.bridging`` not ``"off"``).
    disturbance : Disturbance, optional
        The run's disturbance ([`stlqp.models.disturbance`][stlqp.models.disturbance]): the continuation is
        simulated on the same disturbed plant
        ([`simulate_disturbed`][stlqp.sim.disturbed.simulate_disturbed], its generator drawn again from the
        switch on).

    Returns
    -------
    Trajectory or None
        The joined run with its [`BranchSwitch`][stlqp.data.runs.BranchSwitch], or ``None`` when the run
        did not fail, or neither another candidate nor a recovery can still be met from the failure.
    """
    if report.satisfied:
        return None
    diagnosis = diagnose(traj, report, coordinates=progress_coordinates(phases, traj.x.shape[1]))
    event = _first_event(traj, diagnosis, phases, system, input_limits)
    if event is None:
        return None
    detected, reason, kind = event
    missed_at = min((deadline for _, deadline, _ in diagnosis.late), default=math.inf)
    if schedule.plan is None and not ((recover and kind == "stall") or math.isfinite(missed_at)):
        return None
    k = int(np.searchsorted(traj.control_times, detected - 1e-12))
    if k >= len(traj.control_times) - 1:
        return None
    now = float(f"{float(traj.control_times[k]):.12g}")  # the control instant, without float noise
    i, x_now = _state_at(traj, now)
    t_seen, x_seen = traj.t[: i + 1], traj.x[: i + 1]
    best = (
        _best_candidate(
            formula,
            sets,
            phases,
            t_seen,
            x_seen,
            now,
            x_now,
            system=system,
            input_limits=input_limits,
            options=options,
            margin=margin,
            leg_time=leg_time,
        )
        if schedule.plan is not None
        else None
    )
    planned = str(formula) if schedule.plan is None else schedule.plan.kept.formula
    recovery = ""
    if best is not None:
        slack, _, chosen, built, _ = best
        joined = _joined_phases(phases, built.phases, now)
        to_formula = str(chosen)
    elif recover and kind == "stall":
        found = recovery_phases(
            phases, now, x_now, system=system, input_limits=input_limits, options=options, margin=margin
        )
        if isinstance(found, str):
            return None
        joined = _joined_phases(phases, found.phases, now)
        slack = _slack(found.phases, system, input_limits, x_now, now)
        to_formula, recovery = planned, found.describe()
    elif kind != "stall" and math.isfinite(missed_at):  # no other way: say when the missed set is reached
        k = int(np.searchsorted(traj.control_times, missed_at - 1e-12))
        if k >= len(traj.control_times) - 1:
            return None
        now = float(f"{float(traj.control_times[k]):.12g}")
        i, x_now = _state_at(traj, now)
        reason = next(f"'{task}' not reached by its deadline" for task, d, _ in diagnosis.late if d == missed_at)
        late = _late_phases(phases, report, now, t_final)
        if late is None:
            return None
        after, missed = late
        joined = _joined_phases(phases, after, now)
        slack = -math.inf  # the formula is already violated: the rest only says when the set is reached
        to_formula = planned
        recovery = (
            f"{', '.join(repr(m) for m in missed)} missed: its reach row keeps running after the deadline "
            f"(to t = {t_final:g}), to say when the set is reached"
        )
    else:
        return None
    try:
        controller = Controller(system, joined, input_limits, options)
        rest_traj = simulate_disturbed(
            controller, system, disturbance, x_now, t_final, traj.dt, substeps=substeps, t0=now
        )
    except (ValueError, ArithmeticError, FloatingPointError):
        return None
    steps = StepLog.from_steps(traj.steps)[:k] + StepLog.from_steps(rest_traj.steps)
    switch = BranchSwitch(now, reason, planned, to_formula, joined, float(slack), recovery)
    return Trajectory(
        np.concatenate([traj.t[:i], rest_traj.t]),
        np.concatenate([traj.x[:i], rest_traj.x]),
        np.concatenate([traj.u[:i], rest_traj.u]),
        np.concatenate([traj.control_times[:k], rest_traj.control_times]),
        steps,
        traj.dt,
        traj.wall_time + rest_traj.wall_time,
        switch,
    )
