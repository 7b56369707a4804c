"""Which prescribed-time guarantees a run actually kept, per reach row.

A PT-CLF row of the sound formulation may be relaxed by a slack ``delta``
(Garg, Arabi and Panagou, Automatica 2022, eq. (9)) and a failed QP falls
back to the least-violation input; the deadline is then no longer guaranteed
by the gains alone. For one run and each reach row of each phase it went
through, this module reports what still holds in continuous time: the gains'
settling bound if the row was never relaxed; with slacks up to ``delta_max``
the smaller of ``start + T(delta_max)`` (Lemma 1 there,
[`stlqp.control.fixedtime.settling_time_with_slack`][stlqp.control.fixedtime.settling_time_with_slack]) and
``t_last + T(0)`` after the last relaxed step; nothing after a fallback step,
and nothing beyond the end of the row's phase (a row relaxed until its phase
ends never made the progress a bound would claim). Where the input-aware
bound of [`stlqp.control.reachbound`][stlqp.control.reachbound] from the run's
state at the phase start is certified (slack included), it bounds the time too.
A reach row of relative degree 2 guarantees its predicted set by then
([`stlqp.control.highorder`][stlqp.control.highorder]) and the target itself a tail
``tau ln(1 + h / m)`` later, with ``h`` the run's value at that time. See
``docs/method.md`` (Per-run guarantees).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from stlqp.control.highorder import PredictedSet, reach_gains, tail_time
from stlqp.control.options import ControllerOptions
from stlqp.control.reachbound import LegBound
from stlqp.core.text import format_time
from stlqp.data.phases import Phase
from stlqp.data.runs import StepInfo, StepLog

__all__ = ["ReachGuarantee", "reach_guarantees"]


@dataclass(frozen=True)
class ReachGuarantee:
    """What the PT-CLF theory still guarantees for one reach row of one phase of a run.

    Attributes
    ----------
    task : str
        ``"S2 by 15"`` (the set label and deadline).
    phase : tuple of float
        ``(start, end)`` of the phase.
    deadline : float
    steps : int
        Control steps of the run in this phase.
    relaxed_steps : int
        Steps whose row needed slack (``delta > 0``).
    fallback_steps : int
        Steps where the QP failed and the least-violation input was used.
    max_slack : float
        Largest ``delta`` used (0 when never relaxed).
    bound : float
        Settling-time bound under ``max_slack`` from the phase start (``inf``
        when the slack is too large or a fallback step occurred).
    last_relaxed : float
        End of the last relaxed step (``nan`` when never relaxed or no times given).
    guaranteed_by : float
        ``min(start + bound, last_relaxed + T(0), certified_by)`` (module docstring; ``certified_by`` only
        without a fallback step), plus ``tail``; ``inf`` when that is after the phase end.
    holds : bool
        ``guaranteed_by <= deadline``: the deadline is still guaranteed.
    tail : float
        For a row of relative degree 2: ``tau ln(1 + h / m)`` from the time its
        predicted set is guaranteed (``inf`` when that is after the run); 0 otherwise.
    certified_by : float
        The input-aware upper bound from the run's state at the phase start
        ([`stlqp.control.reachbound.leg_bounds`][stlqp.control.reachbound.leg_bounds]; ``inf`` when not certified).
    certified_reason : str
        Why it is not certified (empty when it is, or when not computed).
    """

    task: str
    phase: tuple[float, float]
    deadline: float
    steps: int
    relaxed_steps: int
    fallback_steps: int
    max_slack: float
    bound: float
    last_relaxed: float
    guaranteed_by: float
    holds: bool
    tail: float = 0.0
    certified_by: float = math.inf
    certified_reason: str = ""

    def to_dict(self) -> dict:
        """JSON-safe dictionary (infinities as strings)."""
        from stlqp.core.jsonsafe import jsonable

        return jsonable(
            {
                "task": self.task,
                "phase": list(self.phase),
                "deadline": self.deadline,
                "steps": self.steps,
                "relaxed_steps": self.relaxed_steps,
                "fallback_steps": self.fallback_steps,
                "max_slack": self.max_slack,
                "bound": self.bound,
                "last_relaxed": None if math.isnan(self.last_relaxed) else self.last_relaxed,
                "guaranteed_by": self.guaranteed_by,
                "holds": self.holds,
                "tail": self.tail,
                "certified_by": self.certified_by,
                "certified_reason": self.certified_reason,
            }
        )


def reach_guarantees(
    phases: Sequence[Phase],
    steps: Sequence[StepInfo],
    options: ControllerOptions,
    times: Sequence[float] | NDArray[np.float64] | None = None,
    dt: float | None = None,
    *,
    predicted: Sequence[Sequence[PredictedSet | None]] | None = None,
    states: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None,
    certified: Sequence[LegBound] | None = None,
) -> tuple[ReachGuarantee, ...]:
    """The [`ReachGuarantee`][stlqp.control.guarantees.ReachGuarantee] of every reach row of every phase the run
    visited.

    Parameters
    ----------
    phases : sequence of Phase
        The controller's phases for this run (with bridge chains spliced in).
    steps : sequence of StepInfo
        The run's diagnostics (``Trajectory.steps``; read as a [`StepLog`][stlqp.data.runs.StepLog]).
    options : ControllerOptions
        ``mu`` and the gain rule, as the controller used them.
    times, dt : optional
        The control instants of ``steps`` and the period
        (``Trajectory.control_times``, ``Trajectory.dt``), for ``last_relaxed``.
    predicted : sequence of sequence of PredictedSet or None, optional
        Per phase and reach row, the predicted set of a row of relative degree 2
        ([`Controller.predicted_sets`][stlqp.control.controller.Controller.predicted_sets]).
    states : (t, x), optional
        The run's dense times and states (``Trajectory.t``, ``Trajectory.x``), for the tail.
    certified : sequence of LegBound, optional
        The input-aware bounds from the run's states at the phase starts
        ([`stlqp.control.reachbound.leg_bounds`][stlqp.control.reachbound.leg_bounds]): a certified one, in a phase
        without a fallback step, bounds ``guaranteed_by`` too.
    """
    legs = {(leg.phase, leg.task): leg for leg in certified or ()}
    cols = StepLog.from_steps(steps)
    out = []
    for k in np.unique(cols.phase[cols.phase >= 0]).tolist():
        phase = phases[k]
        indices = np.flatnonzero(cols.phase == k)
        status = cols.status[indices]
        fallback = int(np.count_nonzero(status == "fallback"))
        slack = cols.phase_slack(indices)
        for j, task in enumerate(phase.reach):
            target = predicted[k][j] if predicted is not None else None
            gains = reach_gains(task.deadline - phase.start, 1 if target is None else 2, options)
            relaxed_here = (status == "relaxed") & (slack[:, j] > 0.0)
            relaxed = indices[relaxed_here]
            max_slack = max(0.0, float(np.max(slack[relaxed_here, j]))) if relaxed.size else 0.0
            bound = math.inf if fallback else gains.settling_bound_with_slack(max_slack)
            guaranteed_by = phase.start + bound
            last = math.nan
            if relaxed.size and times is not None and dt is not None:
                last = float(times[int(relaxed[-1])]) + float(dt)
                if not fallback:  # unrelaxed from then on: T(0) from any state
                    guaranteed_by = min(guaranteed_by, last + gains.settling_bound_with_slack(0.0))
            leg = legs.get(((phase.start, phase.end), f"{task.label} by {format_time(task.deadline)}"))
            certified_by = leg.reach_by if leg is not None and leg.certified else math.inf
            if not fallback:  # the bound holds for the QP's closed loop, not for the fallback's input
                guaranteed_by = min(guaranteed_by, certified_by)
            if guaranteed_by > phase.end:  # the row ends with its phase: nothing holds after that
                guaranteed_by = math.inf
            tail = 0.0 if target is None else _tail(target, guaranteed_by, states)
            guaranteed_by += tail
            out.append(
                ReachGuarantee(
                    f"{task.label} by {format_time(task.deadline)}",
                    (phase.start, phase.end),
                    task.deadline,
                    int(indices.size),
                    int(relaxed.size),
                    fallback,
                    max_slack,
                    bound,
                    last,
                    guaranteed_by,
                    bool(guaranteed_by <= task.deadline * (1.0 + 1e-12)),
                    tail,
                    certified_by,
                    "" if leg is None else leg.reason,
                )
            )
    return tuple(out)


def _tail(target: PredictedSet, at: float, states: tuple[NDArray[np.float64], NDArray[np.float64]] | None) -> float:
    """``tau ln(1 + h / m)`` with the target's ``h`` in the run at time ``at`` (``inf`` when not known)."""
    if states is None or not math.isfinite(at):
        return math.inf
    t, x = states
    if at > t[-1]:
        return math.inf
    state = x[min(int(np.searchsorted(t, at)), len(t) - 1)]
    return tail_time(float(target.base.value(state)), target)
