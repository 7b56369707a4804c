"""Automatic bridging: replace reach phases whose straight way is blocked by bridge chains.

Problem solved
--------------
A CLF-CBF QP drives the state straight at its target and can stall against
an obstacle in the way: the obstacle's barrier row and the target's PT-CLF
row cancel on the obstacle's boundary (shown in ``tests/test_bridging.py``:
a start on the axis of a disk obstacle, or behind a wall).
[`stlqp.plan.bridging`][stlqp.plan.bridging] plans a chain of balls around the obstacle; this
module decides *where* a chain is needed and splices its phases into a schedule.

Key idea
--------
A phase with one reach row due at the phase end (the chain of Garg and
Panagou, CDC 2019, Theorem 5) is *blocked* when the straight segment from its
start point (``x0``, or the deepest point of the previous target) to the
deepest point of its target comes closer than ``clearance`` to the boundary
of what the phase keeps. A blocked phase is replaced by the chain's phases
([`stlqp.plan.bridging.Bridge.phases`][stlqp.plan.bridging.Bridge.phases]), the last one reaching the
phase's own target by its deadline; every other phase is left as it is, so a
problem without obstacles gets exactly the schedule of
[`stlqp.logic.schedule.build_schedule`][stlqp.logic.schedule.build_schedule].

The rule in full: ``docs/bridging.md`` (Where a chain is needed); see docs/method.md (Bridging).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from stlqp.control.options import ControllerOptions
from stlqp.control.qp import InputPolytope
from stlqp.data.phases import Phase, ReachTask
from stlqp.logic.geodesic import segment_clearance
from stlqp.logic.schedule import Schedule, intersection_depth
from stlqp.plan.bridging import Bridge, plan_bridge
from stlqp.sets.base import Set
from stlqp.sets.nonsmooth import Intersection

__all__ = ["BridgedPlan", "plan_phases", "segment_clearance"]  # segment_clearance: from stlqp.logic.geodesic


@dataclass(frozen=True)
class BridgedPlan:
    """Phases for one initial state, and the bridges spliced into them."""

    phases: tuple[Phase, ...]
    bridges: tuple[tuple[int, Bridge], ...]  # (index of the replaced schedule phase, bridge)
    note: str = ""  # why no bridge was used where one was wanted
    applicable: bool = True  # False: bridging does not apply to the model (note says why)

    @property
    def blocked(self) -> bool:
        """A bridge was needed and applicable, but none was found (the direct schedule is used)."""
        return bool(self.note) and self.applicable

    def describe(self) -> str:
        """The bridges, one block each."""
        if self.note and not self.applicable:
            return f"bridging does not apply to this model, the direct schedule is used: {self.note}"
        if self.note:
            return f"bridging failed, the direct schedule is used: {self.note}"
        if not self.bridges:
            return "no bridging needed: every reach phase has a clear straight way"
        return "\n".join(f"phase {k} bridged:\n{bridge.describe()}" for k, bridge in self.bridges)


def _deepest_point(region: Set) -> NDArray[np.float64]:
    """The region's centre when it lies inside, else the deepest point
    [`intersection_depth`][stlqp.logic.schedule.intersection_depth] finds."""
    centre = getattr(region, "center", None)
    if centre is not None and float(region.value(np.asarray(centre, float))) < 0:
        return np.asarray(centre, float)
    _, witness = intersection_depth([region])
    return np.asarray(witness, float)


def _bridgeable(phase: Phase) -> bool:
    """One reach row due at the phase end and something to keep: a link of the paper's chain (Theorem 5)."""
    return len(phase.reach) == 1 and bool(phase.keep) and phase.reach[0].deadline == phase.end


def _kept_region(phase: Phase) -> Set:
    """What the phase keeps: its keep set, or the intersection of its keep sets."""
    return phase.keep[0].region if len(phase.keep) == 1 else Intersection(tuple(t.region for t in phase.keep))


def _bridge_target(task: ReachTask) -> Set:
    """The set the chain ends in: the exact goal when it is smooth, else the task's smooth target.

    [`stlqp.plan.bridging.Bridge.phases`][stlqp.plan.bridging.Bridge.phases] tightens the chain's last set by
    the margin itself, so the exact goal is preferred to the already tightened target.
    """
    return task.goal if task.goal is not None and task.goal.smooth else task.target


def plan_phases(
    schedule: Schedule,
    x0: ArrayLike,
    input_limits: InputPolytope | None,
    options: ControllerOptions,
    *,
    clearance: float = 0.1,
    speed_fallback: bool = False,
) -> BridgedPlan:
    """The schedule's phases with blocked reach phases replaced by bridge chains (``docs/bridging.md``).

    Parameters
    ----------
    schedule : Schedule
        From [`stlqp.logic.schedule.build_schedule`][stlqp.logic.schedule.build_schedule].
    x0 : array_like
        Initial state (the first reach phase starts from it).
    input_limits : InputPolytope, optional
        Used for the guaranteed speed of each leg.
    options : ControllerOptions
        The CBF gain enters the leg times.
    clearance : float
        Least depth the straight way must keep in the kept region to count as clear.
    speed_fallback : bool
        Passed to [`plan_bridge`][stlqp.plan.bridging.plan_bridge]: a chain whose window misses the
        CBF-aware leg-time bound but holds the times at the speed alone is used, marked uncertified in time.

    Returns
    -------
    BridgedPlan
        The phases, and the bridges with the index of the schedule phase each replaces.

    Raises
    ------
    BridgeError
        When a blocked phase admits no chain (from
        [`stlqp.plan.bridging.plan_bridge`][stlqp.plan.bridging.plan_bridge]).
    """
    phases: list[Phase] = []
    bridges: list[tuple[int, Bridge]] = []
    position = np.asarray(x0, dtype=float)
    for k, phase in enumerate(schedule.phases):
        if not _bridgeable(phase):
            phases.append(phase)
            for task in phase.reach:
                position = _deepest_point(task.target)
            continue
        task = phase.reach[0]
        keep_region = _kept_region(phase)
        goal = _deepest_point(task.target)
        inside_already = float(task.target.value(position)) <= 0.0
        if inside_already or segment_clearance(keep_region, position, goal) >= clearance:
            phases.append(phase)
            position = goal
            continue
        bridge = plan_bridge(
            position,
            _bridge_target(task),
            keep_region,
            window=(phase.start, phase.end),
            input_limits=input_limits,
            clearance=clearance,
            margin=schedule.margin,
            cbf_gain=options.cbf_gain,
            speed_fallback=speed_fallback,
        )
        phases.extend(bridge.phases(phase.keep, label_prefix=f"{task.label}-bridge", check_keep=False))
        bridges.append((k, bridge))
        position = goal
    return BridgedPlan(tuple(phases), tuple(bridges))
