"""Phases of a mission: time windows with the sets to keep and to reach (plain data).

On ``[t_i, t_{i+1})`` keep sets give CBF rows and reach sets PT-CLF rows with a deadline
(paper, QP u P2); how a formula becomes phases: ``docs/method.md``, "Spatio-temporal tasks".
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from stlqp.sets.base import Set


@dataclass(frozen=True)
class KeepTask:
    """Stay in ``region`` during the phase (a CBF row, paper eq. (S inv), (Si inv const))."""

    region: Set
    label: str


@dataclass(frozen=True)
class ReachTask:
    """Reach ``target`` by ``deadline`` (a PT-CLF row, paper eq. (Si+1 FxTS reach)).

    ``target`` is the set the controller drives to, normally the exact goal
    tightened by the margin; ``goal`` is the set the user asked for (used by
    the verifier and the figures).
    """

    target: Set
    deadline: float
    label: str
    goal: Set | None = None


@dataclass(frozen=True)
class Phase:
    """Time window ``[start, end)`` with its keep and reach tasks.

    ``cbf_gain``, when given, replaces the controller's ``cbf_gain`` in this phase's rows (a bridge leg's
    own gain: docs/bridging.md, step 5).
    """

    start: float
    end: float
    keep: tuple[KeepTask, ...] = ()
    reach: tuple[ReachTask, ...] = ()
    cbf_gain: float | None = None

    def __post_init__(self) -> None:
        if not (math.isfinite(self.start) and self.end > self.start):
            raise ValueError(f"phase [{self.start}, {self.end}) is empty or not finite at its start")
        for reach in self.reach:
            if not reach.deadline > self.start:
                raise ValueError(
                    f"reach task {reach.label!r}: deadline {reach.deadline} is not after the phase start {self.start}"
                )
        for task in self.keep + self.reach:
            region = task.region if isinstance(task, KeepTask) else task.target
            if not region.smooth:
                raise ValueError(
                    f"task {task.label!r}: the controller needs a continuously differentiable set; "
                    "use a smooth inner approximation (stlqp.sets.smoothing)"
                )


def reach_and_stay(
    target: Set,
    deadline: float,
    *,
    safe: Set | None = None,
    horizon: float | None = None,
    label: str = "target",
) -> list[Phase]:
    """Phases for the paper's Problem 1 with a safe set (Theorem 3, Corollary 2).

    Reach ``target`` by ``deadline`` and stay (the PT-CLF row keeps the set
    invariant once reached), never leaving ``safe``.

    Parameters
    ----------
    target : Set
        The set the controller drives to (smooth; tightened by the caller if wanted).
    deadline : float
        Prescribed time ``T``.
    safe : Set, optional
        Set to stay in at all times (a CBF row).
    horizon : float, optional
        End of the phase (default ``inf``: the task holds forever).
    """
    keep = (KeepTask(safe, "safe"),) if safe is not None else ()
    end = math.inf if horizon is None else float(horizon)
    return [Phase(0.0, end, keep, (ReachTask(target, float(deadline), label),))]
