"""Why a run failed, in one line: what it missed and what the controller did meanwhile.

``satisfied: NO`` and a negative robustness say that a run failed, not why.
[`diagnose`][stlqp.logic.diagnosis.diagnose] reads a run's trajectory and step
diagnostics ([`stlqp.data.runs`][stlqp.data.runs]) and its verification
([`stlqp.logic.verify.RunReport`][stlqp.logic.verify.RunReport]) and reports the
conjuncts it missed, each reach task late or never reached, how often a reach
row was relaxed, from when the QP fell back to the least-violation input and
which rows conflicted, and a *stall*: the state almost at rest (slower than
a tenth of its own top speed so far, for ``STALL_TIME`` = 0.1 s) while a reach
row is relaxed (the QP could not meet it: at rest the PT-CLF row asks for a
decrease no input gives) and a barrier row is active, the deadlock of a CLF-CBF
QP against an obstacle (the barrier slows the approach exponentially, so the
speed falls through any fixed threshold late). The relaxed row is what tells
a deadlock from a state that is merely slow while a barrier is active (the
examples' unstable scenario 1 near its start, a turn along a wall): with it
no example run has a stall it did not have at 0.5 s (docs/method.md,
Re-choice during a run). The speed is that of the coordinates the reach
targets depend on ([`progress_coordinates`][stlqp.logic.diagnosis.progress_coordinates]):
a double integrator parked at an obstacle's corner under a disturbance has a
velocity that flips by ``a dt`` at every step while its position does not move.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from stlqp.core.jsonsafe import jsonable
from stlqp.data.phases import Phase
from stlqp.data.runs import Trajectory
from stlqp.logic.verify import RunReport
from stlqp.sets.dependencies import set_dependencies

__all__ = ["Diagnosis", "diagnose", "progress_coordinates"]

#: A state moving slower than this share of its top speed so far counts as almost at rest.
STALL_SHARE = 0.1

#: ... and always below this speed (state units per second).
STALL_SPEED = 1e-3

#: At rest for at least this long (seconds) with a reach row relaxed and a barrier row active: a stall.
STALL_TIME = 0.1

#: The speed is the step's, or the state's displacement over the last this long (seconds) divided by it
#: when smaller: a double integrator pressed against a barrier chatters (its velocity flips by ``a dt``
#: every step) while it does not move.
STALL_WINDOW = 0.1


@dataclass(frozen=True)
class Diagnosis:
    """What a run missed and what the controller did (module docstring).

    Attributes
    ----------
    missed : tuple of str
        The conjuncts not satisfied.
    late : tuple of (str, float, float)
        ``(task, deadline, reach time)`` of each reach task met after its deadline or never (``inf``).
    relaxed_share : float
        Share of the control steps with a relaxed reach row.
    fallback_from : float or None
        Time of the first fallback step.
    fallback_steps : int
    conflicts : tuple of str
        Rows the fallback named.
    stalled_from : float or None
        Start of the first stall.
    stalled_against : tuple of str
        The barrier rows active during it (when the row labels are known).
    """

    missed: tuple[str, ...]
    late: tuple[tuple[str, float, float], ...]
    relaxed_share: float
    fallback_from: float | None
    fallback_steps: int
    conflicts: tuple[str, ...]
    stalled_from: float | None
    stalled_against: tuple[str, ...] = ()

    def describe(self) -> str:
        """One line: ``missed F[0,15] goal (never reached); stalled from t = 4.1 against 'free'; ...``."""
        parts = []
        if self.missed:
            parts.append("missed " + ", ".join(self.missed))
        for task, deadline, reached in self.late:
            if math.isinf(reached):
                parts.append(f"'{task}' never reached")
            else:
                parts.append(f"'{task}' reached {reached - deadline:.3g} s late")
        if self.stalled_from is not None:
            against = f" against {', '.join(repr(a) for a in self.stalled_against)}" if self.stalled_against else ""
            parts.append(f"stalled from t = {self.stalled_from:.3g}{against} (almost at rest, a reach row relaxed)")
        if self.relaxed_share > 0:
            parts.append(f"a reach row relaxed at {self.relaxed_share:.0%} of the steps")
        if self.fallback_from is not None:
            named = f" ({', '.join(self.conflicts)} in conflict)" if self.conflicts else ""
            parts.append(f"fallback from t = {self.fallback_from:.3g} at {self.fallback_steps} steps{named}")
        return "; ".join(parts) if parts else "nothing unusual"

    def to_dict(self) -> dict:
        """JSON-safe dictionary for ``report.json`` (``runs[i].diagnosis``)."""
        return jsonable(
            {
                "missed": list(self.missed),
                "late": [{"task": t, "deadline": d, "reached": r} for t, d, r in self.late],
                "relaxed_share": self.relaxed_share,
                "fallback_from": self.fallback_from,
                "fallback_steps": self.fallback_steps,
                "conflicts": list(self.conflicts),
                "stalled_from": self.stalled_from,
                "stalled_against": list(self.stalled_against),
                "text": self.describe(),
            }
        )


def progress_coordinates(phases: Sequence[Phase], n: int) -> tuple[int, ...] | None:
    """The state coordinates whose motion is progress toward the phases' reach targets, or ``None`` (all).

    The union, over every reach task, of the coordinates its target's ``h`` depends on
    ([`stlqp.sets.dependencies.set_dependencies`][stlqp.sets.dependencies.set_dependencies]): a
    double integrator's positions when its targets are sets of the positions; ``None`` when that is the
    whole state or no phase reaches.
    """
    found = sorted({i for phase in phases for task in phase.reach for i in set_dependencies(task.target, n)})
    return tuple(found) if found and len(found) < n else None


def _stall(
    traj: Trajectory, labels: Sequence[Sequence[str]] | None, coordinates: Sequence[int] | None = None
) -> tuple[float | None, tuple[str, ...]]:
    """The first stall of a run (module docstring) and the barrier rows active in it.

    A step *stalls* when the state is slow there, a reach row is relaxed (not ``"optimal"``) and a barrier
    row is active; a stall is a stretch of such steps lasting ``STALL_TIME``. The speeds are
    compared on arrays; the steps' diagnostics (Python objects, one per control instant) are read only at
    every ``stride``-th step and around those that stall: a stretch of ``L`` steps or more contains one of
    them when ``stride <= L``, so the first stall found is the first one there is.
    """
    times = np.asarray(traj.control_times, dtype=float)
    if times.size < 2:
        return None, ()
    states = traj.x[np.minimum(np.searchsorted(traj.t, times), len(traj.t) - 1)]
    if coordinates is not None:  # the motion that is progress toward the targets (module docstring)
        states = states[:, list(coordinates)]
    step = np.linalg.norm(np.diff(states, axis=0), axis=1) / traj.dt
    # ... or the displacement over the STALL_WINDOW before, when smaller (a chattering velocity)
    back = np.searchsorted(times, times[1:] - STALL_WINDOW - 1e-12)
    span = times[1:] - times[back]
    with np.errstate(invalid="ignore", divide="ignore"):
        window = np.where(span > 0.0, np.linalg.norm(states[1:] - states[back], axis=1) / span, np.inf)
    speed = np.minimum(step, window)
    top = np.maximum.accumulate(speed)
    steps = traj.steps
    count = min(len(steps), len(speed))
    slow = (speed[:count] < np.maximum(STALL_SHARE * top[:count], STALL_SPEED)).tolist()

    def stalling(k: int) -> bool:
        if not slow[k]:
            return False
        info = steps[k]
        if info.phase < 0 or info.slack.size == 0 or info.status == "optimal":  # a reach row met: no deadlock
            return False
        keep = np.asarray(info.multipliers[: len(info.multipliers) - info.slack.size])
        return bool(keep.size and np.any(keep > 1e-9))

    # a stretch lasting STALL_TIME has more than STALL_TIME / (largest gap between instants) steps
    gap = float(np.max(np.diff(times)))
    stride = max(1, int(STALL_TIME / gap)) if gap > 0.0 else 1
    k = 0
    while k < count:
        if not stalling(k):
            k += stride
            continue
        first, end = k, k + 1
        while first > 0 and stalling(first - 1):
            first -= 1
        while end < count and stalling(end):
            end += 1
        long_enough = np.flatnonzero(times[first:end] - times[first] >= STALL_TIME)
        if long_enough.size:
            info = steps[first + int(long_enough[0])]
            n_keep = len(info.multipliers) - info.slack.size
            active = np.flatnonzero(np.asarray(info.multipliers[:n_keep]) > 1e-9)
            names: tuple[str, ...] = ()
            if labels is not None and 0 <= info.phase < len(labels):
                names = tuple(dict.fromkeys(labels[info.phase][int(i)] for i in active))
            return float(times[first]), names
        k = end + 1  # the next stretch starts after this one
    return None, ()


def diagnose(
    traj: Trajectory,
    report: RunReport,
    labels: Sequence[Sequence[str]] | None = None,
    coordinates: Sequence[int] | None = None,
) -> Diagnosis:
    """The [`Diagnosis`][stlqp.logic.diagnosis.Diagnosis] of one run.

    Parameters
    ----------
    traj : Trajectory
    report : RunReport
        Its verification.
    labels : sequence of sequence of str, optional
        Per controller phase, the task label of each row
        ([`Controller.plan`][stlqp.control.controller.Controller.plan]``(k).labels``), to name the barrier a stall is against.
    coordinates : sequence of int, optional
        The coordinates whose speed tells a stall
        ([`progress_coordinates`][stlqp.logic.diagnosis.progress_coordinates] of the run's phases); all by default.
    """
    cols = traj.columns
    missed = tuple(c.text for c in report.conjuncts if not c.satisfied)
    late = tuple(
        (task, report.deadlines[task], float(t))
        for task, t in report.reach_times.items()
        if not t <= report.deadlines[task] + 1e-9
    )
    relaxed = int(np.count_nonzero(cols.status == "relaxed"))
    fallback = np.flatnonzero(cols.status == "fallback")
    times = traj.control_times
    stalled_from, against = _stall(traj, labels, coordinates)
    return Diagnosis(
        missed,
        late,
        relaxed / len(cols) if len(cols) else 0.0,
        float(times[int(fallback[0])]) if fallback.size else None,
        int(fallback.size),
        cols.conflicts(),
        stalled_from,
        against,
    )
