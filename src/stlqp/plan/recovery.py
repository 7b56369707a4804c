r"""Out of a stall: a bridge chain planned from the state where the run stalled.

Problem solved
--------------
A CLF-CBF QP can stall against a barrier: on the line through an obstacle's centre the pull of
the reach row and the push of the barrier row cancel, and the state comes to rest on the
obstacle's boundary (the diagnosis names it, [`stlqp.logic.diagnosis`][stlqp.logic.diagnosis]).
Re-choice ([`stlqp.plan.rechoice`][stlqp.plan.rechoice]) answers with another candidate of the
formula where a disjunction or another order allows one; with a single candidate there is none.
[`recovery_phases`][stlqp.plan.recovery.recovery_phases] answers with a plan from the stall
state: a bridge chain around the obstacle ([`stlqp.plan.bridging`][stlqp.plan.bridging]) over
what is left of the window.

Key idea
--------
A chain cannot start at the stall state itself: the barrier row leaves it only about
``-h / cbf_gain``-deep in the kept region ``K`` (0.12 for the tutorial's table), and a first
ball must hold its start ``margin`` deep with radius ``depth - clearance`` at least the overlap,
which needs a start at least ``clearance + 3 margin`` deep. So the plan first *retreats*:

1. ``n = -grad h_K(x_s) / |grad h_K(x_s)|`` points away from the active barrier; the retreat
   point is ``p = x_s + rho n`` for the least ``rho`` in ``RETREAT_STEPS`` with
   ``-h_K(p) >= clearance + RETREAT_DEPTH * margin``, the segment ``[x_s, p]`` never shallower
   than half the stall depth (it moves away from the barrier, so that barrier row does not
   oppose it);
2. the retreat set ``R = B(p, -h_K(p) - clearance)`` lies in ``K`` (``h_K`` distance-like,
   docs/method.md, Conventions); a phase ``[t_s, t_r)`` keeps the phase's sets and reaches ``R``
   (tightened by the margin) by ``t_r``: its PT-CLF row pulls along ``n``;
3. from the start set ``R``, [`plan_bridge`][stlqp.plan.bridging.plan_bridge] plans the chain to
   the phase's target over ``[t_r, deadline]``, with the phase's keep sets kept throughout;
   a chain whose window holds only the speed-alone leg times is used too, marked not
   certified in time (``cbf_shortfall``): it replaces a run that is certain to fail.

The retreat is allotted ``max(RETREAT_TIME, 3 |R - x_s| / v)`` (``v`` the guaranteed speed of the
input polytope), at most a quarter of the time left. The recovered run is verified on the original
formula like any other.

Limits: models ``x' = u`` (the chain's leg times assume a single integrator; other models say
so), states of dimension 3 or less (the chain's grid), phases with one reach row due at their end
and something to keep (a link of the paper's chain), and ``controller.bridging`` not ``"off"``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from stlqp.control.options import ControllerOptions
from stlqp.control.qp import InputPolytope
from stlqp.data.phases import Phase, ReachTask
from stlqp.logic.geodesic import segment_clearance
from stlqp.models.dynamics import ControlAffine
from stlqp.plan.bridging import Bridge, BridgeError, BridgeWindowError, guaranteed_speed, plan_bridge
from stlqp.sets.base import Set
from stlqp.sets.nonsmooth import Intersection
from stlqp.sets.smooth import Ball

__all__ = ["RETREAT_DEPTH", "RETREAT_STEPS", "RETREAT_TIME", "Recovery", "recovery_phases"]

#: Retreat distances tried, in order (state units).
RETREAT_STEPS = (0.1, 0.2, 0.3, 0.5, 0.75, 1.0, 1.5, 2.0)

#: The retreat point lies at least ``clearance + RETREAT_DEPTH * margin`` deep in what the phase keeps.
RETREAT_DEPTH = 5.0

#: Least time (seconds) allotted to the retreat.
RETREAT_TIME = 0.2


@dataclass(frozen=True)
class Recovery:
    """A plan out of a stall: a retreat phase, then a bridge chain to the stalled phase's target.

    Attributes
    ----------
    phases : tuple of Phase
        The phases from the stall instant on (retreat, chain, then the plan's later phases).
    bridge : Bridge
        The chain planned from the retreat set.
    retreat : Ball
        The retreat set ``R``.
    task : str
        The label of the reach row that stalled.
    uncertified : str
        Empty when the window holds the chain's CBF-aware leg-time bound; else why the chain is not
        certified in time.
    """

    phases: tuple[Phase, ...]
    bridge: Bridge
    retreat: Ball
    task: str
    uncertified: str = ""

    def describe(self) -> str:
        """One line: where the plan retreats to and the chain it follows."""
        chain = self.bridge
        certified = f"; not certified in time: {self.uncertified}" if self.uncertified else ""
        centre = ", ".join(f"{v:.3g}" for v in self.retreat.center)
        return (
            f"recovered by a bridge of {len(chain.sets)} sets to '{self.task}' from a retreat to ({centre}) "
            f"by t = {chain.window[0]:.4g}{certified}"
        )


def _single_integrator(system: ControlAffine) -> bool:
    """``x' = u``: the model the chain's leg times are for."""
    if system.linear is None:
        return False
    A, B = system.linear
    n = system.state_dim
    return bool(B.shape == (n, n) and np.array_equal(B, np.eye(n)) and not np.any(A))


def _retreat_point(kept: Set, x: NDArray[np.float64], needed: float) -> NDArray[np.float64] | None:
    """``p = x + rho n`` of step 1 (module docstring), or ``None``."""
    gradient = np.asarray(kept.gradient(x), dtype=float).reshape(-1)
    norm = float(np.linalg.norm(gradient))
    depth = -float(kept.value(x))
    if not (norm > 0.0 and math.isfinite(norm) and depth > 0.0):
        return None
    away = -gradient / norm
    for rho in RETREAT_STEPS:
        p = x + rho * away
        if -float(kept.value(p)) >= needed and segment_clearance(kept, x, p, samples=50) >= 0.5 * depth:
            return p
    return None


def recovery_phases(
    phases: Sequence[Phase],
    now: float,
    x_now: NDArray[np.float64],
    *,
    system: ControlAffine,
    input_limits: InputPolytope,
    options: ControllerOptions,
    margin: float,
    clearance: float = 0.1,
) -> Recovery | str:
    """The plan out of a stall at ``(now, x_now)`` (module docstring), or why there is none.

    Parameters
    ----------
    phases : sequence of Phase
        The phases the run followed.
    now : float
        The instant the stall is known.
    x_now : ndarray
        The state then.
    system, input_limits, options, margin
        As for the run.
    clearance : float, default 0.1
        As for [`plan_bridge`][stlqp.plan.bridging.plan_bridge].

    Returns
    -------
    Recovery or str
        The recovery, or one line saying why none applies.
    """
    if not _single_integrator(system):
        return "a recovery bridge is planned for single integrators x' = u"
    if system.state_dim > 3:
        return "a recovery bridge is planned in states of dimension 3 or less"
    index = next((i for i, p in enumerate(phases) if p.start <= now < p.end), None)
    if index is None:
        return "no phase is running"
    phase = phases[index]
    if len(phase.reach) != 1 or not phase.keep or phase.reach[0].deadline != phase.end:
        return "the stalled phase is not one reach row due at its end with sets to keep"
    task = phase.reach[0]
    if float(task.target.value(x_now)) <= 0.0:
        return f"the state is in '{task.label}' already"
    kept = phase.keep[0].region if len(phase.keep) == 1 else Intersection(tuple(t.region for t in phase.keep))
    point = _retreat_point(kept, np.asarray(x_now, dtype=float), clearance + RETREAT_DEPTH * margin)
    if point is None:
        return "no retreat point away from the barrier is deep enough in what the phase keeps"
    retreat = Ball(point, -float(kept.value(point)) - clearance)
    speed = guaranteed_speed(input_limits)
    distance = max(float(retreat.tightened(margin).value(x_now)), 0.0)
    left = task.deadline - now
    retreat_by = now + min(max(RETREAT_TIME, 3.0 * distance / speed), 0.25 * left)
    goal = task.goal if task.goal is not None and task.goal.smooth else task.target
    label = f"{task.label}-recovery"
    window = (retreat_by, task.deadline)
    uncertified = ""
    try:
        try:
            bridge = plan_bridge(
                retreat,
                goal,
                kept,
                window=window,
                input_limits=input_limits,
                clearance=clearance,
                margin=margin,
                cbf_gain=options.cbf_gain,
                speed_fallback=True,
            )
            if not bridge.certified_time:
                uncertified = (
                    f"the window holds its leg times at the speed alone, {bridge.cbf_shortfall:.3g} s short of "
                    "the bound with the CBF gain"
                )
        except BridgeWindowError as exc:  # too short even at the speed alone: split by leg length
            uncertified = (
                f"the window is split by leg length (its leg-time bound {exc.need:.3g} s exceeds the "
                f"{exc.available:.3g} s left)"
            )
            bridge = plan_bridge(retreat, goal, kept, window=window, clearance=clearance, margin=margin, cbf_gain=None)
        chain = bridge.phases(phase.keep, label_prefix=label, check_keep=False)
    except BridgeError as exc:
        return f"no bridge from the retreat: {exc}"
    first = Phase(
        now,
        retreat_by,
        phase.keep,
        (ReachTask(retreat.tightened(margin), retreat_by, f"{label}-retreat", goal=retreat),),
    )
    later = tuple(p for p in phases[index + 1 :])
    return Recovery((first, *chain, *later), bridge, retreat, task.label, uncertified)
