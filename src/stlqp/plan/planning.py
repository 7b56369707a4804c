"""Automatic bridging: replace reach phases whose straight way is blocked by bridge chains.

Problem solved
--------------
A CLF-CBF QP drives the state straight at its target and can stall against
an obstacle in the way: the barrier row of the obstacle and the PT-CLF row of
the target cancel at a point of the obstacle's boundary (measured in
``tests/test_bridging.py``: a start on the axis of a disk obstacle, or any
start behind a wall). :mod:`stlqp.plan.bridging` plans a chain of overlapping
balls inside the region to keep, from a start to the target, with a time
split that each leg can meet under the input limits; this module decides
*where* a chain is needed and splices its phases into a schedule.

Rule. For every phase ``[t_i, t_{i+1})`` with exactly one reach row whose
deadline is the phase end (the paper's chain, Theorem 5), take the start
point (``x0`` for the first phase that reaches anything, otherwise the
deepest point of the previous phase's target) and the target's deepest
point. If the straight segment between them comes closer than ``clearance``
to the boundary of what the phase keeps (the intersection of its keep sets,
all distance-like), the phase is replaced by the chain's phases
(:meth:`stlqp.plan.bridging.Bridge.phases`), which keep the same sets plus the
bridge ball being crossed and reach the next ball by its deadline; the last
one reaches the phase's own target by the phase's deadline. Phases with an
unobstructed segment are left as they are, so problems without obstacles
get exactly the schedule of :func:`stlqp.logic.schedule.build_schedule`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from stlqp.plan.bridging import Bridge, plan_bridge
from stlqp.control.options import ControllerOptions
from stlqp.data.phases import Phase
from stlqp.sets.nonsmooth import Intersection
from stlqp.control.qp import InputPolytope
from stlqp.logic.schedule import Schedule, intersection_depth
from stlqp.sets.base import Set

__all__ = ["BridgedPlan", "plan_phases", "segment_clearance"]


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


def segment_clearance(region: Set, start: ArrayLike, end: ArrayLike, samples: int = 200) -> float:
    """Smallest depth ``-h`` of ``region`` along the segment from ``start`` to ``end``."""
    start, end = np.asarray(start, float), np.asarray(end, float)
    s = np.linspace(0.0, 1.0, samples)[:, None]
    return float(-region.value(start + s * (end - start)).max())


def _deepest_point(region: Set) -> NDArray[np.float64]:
    centre = getattr(region, "center", None)
    if centre is not None and float(region.value(np.asarray(centre, float))) < 0:
        return np.asarray(centre, float)
    _, witness = intersection_depth([region])
    return np.asarray(witness, float)


def plan_phases(
    schedule: Schedule,
    x0: ArrayLike,
    input_limits: InputPolytope | None,
    options: ControllerOptions,
    *,
    clearance: float = 0.1,
) -> BridgedPlan:
    """The schedule's phases with blocked reach phases replaced by bridge chains (module docstring).

    Parameters
    ----------
    schedule : Schedule
        From :func:`stlqp.logic.schedule.build_schedule`.
    x0 : array_like
        Initial state (the first reach phase starts from it).
    input_limits : InputPolytope, optional
        Used for the guaranteed speed of each leg.
    options : ControllerOptions
        The CBF gain enters the leg times.
    clearance : float
        Least depth the straight way must keep in the kept region to count as clear.
    """
    phases: list[Phase] = []
    bridges: list[tuple[int, Bridge]] = []
    position = np.asarray(x0, dtype=float)
    for k, phase in enumerate(schedule.phases):
        if len(phase.reach) != 1 or not phase.keep or phase.reach[0].deadline != phase.end:
            phases.append(phase)
            for task in phase.reach:
                position = _deepest_point(task.target)
            continue
        task = phase.reach[0]
        keep_region = phase.keep[0].region if len(phase.keep) == 1 else Intersection(tuple(t.region for t in phase.keep))
        goal = _deepest_point(task.target)
        inside_already = float(task.target.value(position)) <= 0.0
        if inside_already or segment_clearance(keep_region, position, goal) >= clearance:
            phases.append(phase)
            position = goal
            continue
        bridge = plan_bridge(
            position, task.goal if task.goal is not None and task.goal.smooth else task.target, keep_region,
            window=(phase.start, phase.end), input_limits=input_limits, clearance=clearance,
            margin=schedule.margin, cbf_gain=options.cbf_gain,
        )
        phases.extend(bridge.phases(phase.keep, label_prefix=f"{task.label}-bridge", check_keep=False))
        bridges.append((k, bridge))
        position = goal
    return BridgedPlan(tuple(phases), tuple(bridges))
