"""Which prescribed-time guarantees a run actually kept, per reach row.

A PT-CLF row of the sound formulation may be relaxed by a slack ``delta``
(Garg, Arabi and Panagou, Automatica 2022, eq. (9)) and a failed QP falls
back to the least-violation input; the deadline is then no longer guaranteed
by the gains alone. For one run and each reach row of each phase it went
through, this module reports what still holds in continuous time: the gains'
settling bound if the row was never relaxed; with slacks up to ``delta_max``
the smaller of ``start + T(delta_max)`` (Lemma 1 there,
[`stlqp.control.fixedtime.settling_time_with_slack`][stlqp.control.fixedtime.settling_time_with_slack]) and
``t_last + T(0)`` after the last relaxed step; nothing after a fallback step. See
``docs/method.md`` (Per-run guarantees).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from stlqp.control.fixedtime import gains_for_deadline
from stlqp.control.options import ControllerOptions
from stlqp.core.text import format_time
from stlqp.data.phases import Phase
from stlqp.data.runs import StepInfo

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
        ``min(start + bound, last_relaxed + T(0))`` (module docstring).
    holds : bool
        ``guaranteed_by <= deadline``: the deadline is still guaranteed.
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
            }
        )


def reach_guarantees(
    phases: Sequence[Phase],
    steps: Sequence[StepInfo],
    options: ControllerOptions,
    times: Sequence[float] | NDArray[np.float64] | None = None,
    dt: float | None = None,
) -> tuple[ReachGuarantee, ...]:
    """The [`ReachGuarantee`][stlqp.control.guarantees.ReachGuarantee] of every reach row of every phase the run
    visited.

    Parameters
    ----------
    phases : sequence of Phase
        The controller's phases for this run (with bridge chains spliced in).
    steps : sequence of StepInfo
        The run's diagnostics (``Trajectory.steps``).
    options : ControllerOptions
        ``mu`` and the gain rule, as the controller used them.
    times, dt : optional
        The control instants of ``steps`` and the period
        (``Trajectory.control_times``, ``Trajectory.dt``), for ``last_relaxed``.
    """
    per_phase: dict[int, list[int]] = {}
    for n, info in enumerate(steps):
        if info.phase >= 0:
            per_phase.setdefault(info.phase, []).append(n)
    out = []
    for k, indices in sorted(per_phase.items()):
        phase = phases[k]
        infos = [steps[n] for n in indices]
        fallback = sum(1 for i in infos if i.status == "fallback")
        for j, task in enumerate(phase.reach):
            gains = gains_for_deadline(task.deadline - phase.start, options.mu, options.gain_rule)
            relaxed = [n for n, i in zip(indices, infos) if i.status == "relaxed" and i.slack[j] > 0.0]
            max_slack = max([0.0] + [float(steps[n].slack[j]) for n in relaxed])
            bound = math.inf if fallback else gains.settling_bound_with_slack(max_slack)
            guaranteed_by = phase.start + bound
            last = math.nan
            if relaxed and times is not None and dt is not None:
                last = float(times[relaxed[-1]]) + float(dt)
                if not fallback:  # unrelaxed from then on: T(0) from any state
                    guaranteed_by = min(guaranteed_by, last + gains.settling_bound_with_slack(0.0))
            out.append(
                ReachGuarantee(
                    f"{task.label} by {format_time(task.deadline)}",
                    (phase.start, phase.end),
                    task.deadline,
                    len(infos),
                    len(relaxed),
                    fallback,
                    max_slack,
                    bound,
                    last,
                    guaranteed_by,
                    bool(guaranteed_by <= task.deadline * (1.0 + 1e-12)),
                )
            )
    return tuple(out)
