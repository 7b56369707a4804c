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

**A double integrator** (``p' = v``, ``v' = u``; [`stlqp.plan.planning.second_order_positions`][stlqp.plan.planning.second_order_positions])
is planned in its positions: the retreat starts from where it would come to rest braking at the
acceleration available in every direction, ``p_s + v_s |v_s| / (2 a)``, among the kept sets on the
positions; the retreat phase reaches ``R`` on the positions (a predicted-set row of relative degree 2),
and the chain's balls are waypoints, timed by estimates from rest to rest (docs/bridging.md, Double
integrators; not certified in time: where the state is at the stall is not known in advance). **A
vehicle with a look-ahead point** (``controller.look_ahead``) is planned for its point ``q``: the
retreat is taken from ``q`` among the kept sets tightened by ``d``, and ``R`` and the chain's balls are
handed to the controller as balls of the position ``d`` larger
([`stlqp.plan.lookahead.look_ahead_phases`][stlqp.plan.lookahead.look_ahead_phases]).

Limits: models ``x' = u``, double integrators' positions and look-ahead points (other models say so),
positions of dimension 3 or less (the chain's grid), phases with one reach row due at their end and
something to keep (a link of the paper's chain), and ``controller.bridging`` not ``"off"``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from stlqp.control.options import ControllerOptions
from stlqp.control.qp import InputPolytope
from stlqp.control.traveltime import second_order_rates
from stlqp.data.phases import Phase, ReachTask
from stlqp.logic.geodesic import segment_clearance
from stlqp.models.dynamics import ControlAffine
from stlqp.plan.bridging import Bridge, BridgeError, BridgeWindowError, guaranteed_speed, plan_bridge
from stlqp.plan.lookahead import look_ahead_phases, look_ahead_point, look_ahead_speed
from stlqp.plan.planning import lifted, second_order_positions, split_by_estimates
from stlqp.sets.base import Set
from stlqp.sets.composed import OnCoordinates
from stlqp.sets.dependencies import restricted, set_dependencies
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
    index = next((i for i, p in enumerate(phases) if p.start <= now < p.end), None)
    if index is None:
        return "no phase is running"
    phase = phases[index]
    if len(phase.reach) != 1 or not phase.keep or phase.reach[0].deadline != phase.end:
        return "the stalled phase is not one reach row due at its end with sets to keep"
    task = phase.reach[0]
    if float(task.target.value(x_now)) <= 0.0:
        return f"the state is in '{task.label}' already"
    x_now = np.asarray(x_now, dtype=float)
    later = tuple(phases[index + 1 :])
    common = _Stall(phase, now, x_now, later, input_limits, options, margin, clearance)
    if options.look_ahead is not None:
        return _look_ahead_recovery(common, system)
    positions = second_order_positions(system, phase)
    if positions is not None and not _single_integrator(system):
        return _second_order_recovery(common, system, positions)
    if not _single_integrator(system):
        return "a recovery bridge is planned for x' = u, a double integrator's positions and a look-ahead point"
    if system.state_dim > 3:
        return "a recovery bridge is planned in states of dimension 3 or less"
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
    return Recovery((first, *chain, *later), bridge, retreat, task.label, uncertified)


@dataclass(frozen=True)
class _Stall:
    """What every kind of recovery reads: the stalled phase, the stall, what follows, the run's settings."""

    phase: Phase
    now: float
    x: NDArray[np.float64]
    later: tuple[Phase, ...]
    input_limits: InputPolytope
    options: ControllerOptions
    margin: float
    clearance: float


def _spatial(phase: Phase, coords: Sequence[int], n: int, shrink: float = 0.0) -> Set | None:
    """The intersection of the phase's kept sets on ``coords`` only, restricted there (tightened by ``shrink``)."""
    rest = np.zeros(n)
    sets = [
        restricted(t.region, tuple(coords), rest).tightened(shrink)
        if shrink
        else restricted(t.region, tuple(coords), rest)
        for t in phase.keep
        if set(set_dependencies(t.region, n)) <= set(coords)
    ]
    if not sets:
        return None
    return sets[0] if len(sets) == 1 else Intersection(tuple(sets))


def _retreat_ball(stall: _Stall, kept: Set, point: NDArray[np.float64]) -> Ball | str:
    """``R`` of step 2 (module docstring) from ``point`` among ``kept``, or why there is none."""
    found = _retreat_point(kept, point, stall.clearance + RETREAT_DEPTH * stall.margin)
    if found is None:
        return "no retreat point away from the barrier is deep enough in what the phase keeps"
    return Ball(found, -float(kept.value(found)) - stall.clearance)


def _bounds(retreat: Ball, goal: Set) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
    """A search box around ``R`` and the goal's box (its sampling box when it has no bounding box), padded by
    ``max(1, half its largest side)`` as [`plan_bridge`][stlqp.plan.bridging.plan_bridge] pads its own."""
    box = goal.bounding_box() or goal.sampling_box()
    if box is None:
        return None
    lo = np.minimum(retreat.center - retreat.radius, np.asarray(box[0], dtype=float).reshape(-1))
    hi = np.maximum(retreat.center + retreat.radius, np.asarray(box[1], dtype=float).reshape(-1))
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        return None
    pad = max(1.0, 0.5 * float(np.max(hi - lo)))
    return lo - pad, hi + pad


def _by_length(stall: _Stall, retreat: Ball, goal: Set, kept: Set, start: float, bounds) -> Bridge:
    """The chain from ``R`` to ``goal`` over ``[start, deadline]``, its window split by leg length (no time bound)."""
    window = (start, stall.phase.reach[0].deadline)
    return plan_bridge(
        retreat, goal, kept, window=window, clearance=stall.clearance, margin=stall.margin, cbf_gain=None, bounds=bounds
    )


def _retreat_by(stall: _Stall, seconds: float) -> float:
    """The end of the retreat: ``max(RETREAT_TIME, seconds)`` after the stall, at most a quarter of the time left."""
    left = stall.phase.reach[0].deadline - stall.now
    return stall.now + min(max(RETREAT_TIME, seconds), 0.25 * left)


def _second_order_recovery(stall: _Stall, system: ControlAffine, positions: tuple[int, ...]) -> Recovery | str:
    """A double integrator's recovery, planned in its positions (module docstring)."""
    if len(positions) > 3:
        return "a recovery bridge is planned in positions of dimension 3 or less"
    n, P = system.state_dim, list(positions)
    phase, task = stall.phase, stall.phase.reach[0]
    kept = _spatial(phase, P, n)
    rates = second_order_rates(system, stall.input_limits, [t.region for t in phase.keep])
    if kept is None or rates is None:
        return "the stalled phase keeps no set of the positions, or the inputs do not bound the acceleration"
    v = stall.x[list(rates.velocities)] if len(rates.velocities) == len(P) else np.zeros(len(P))
    stop = stall.x[P] + v * float(np.linalg.norm(v)) / (2.0 * rates.acceleration_all)  # where braking ends
    retreat = _retreat_ball(stall, kept, stop)
    if isinstance(retreat, str):
        return retreat
    seconds = 3.0 * rates.rest_to_rest(max(float(retreat.tightened(stall.margin).value(stop)), 0.0))
    retreat_by = _retreat_by(stall, seconds + float(np.linalg.norm(v)) / rates.acceleration_all)
    label = f"{task.label}-recovery"
    goal = restricted(task.goal if task.goal is not None and task.goal.smooth else task.target, positions, np.zeros(n))
    try:
        bounds = None if kept.bounding_box() is not None else _bounds(retreat, goal)
        bridge = split_by_estimates(_by_length(stall, retreat, goal, kept, retreat_by, bounds), rates)
    except BridgeError as exc:
        return f"no bridge from the retreat: {exc}"
    planar = bridge.phases((), label_prefix=label, check_keep=False)
    chain = [lifted(Phase(p.start, p.end, (), p.reach), positions, n, phase.keep) for p in planar]
    chain[-1] = Phase(chain[-1].start, chain[-1].end, chain[-1].keep, (task,))
    on = OnCoordinates(retreat, positions, n)
    reach = ReachTask(OnCoordinates(retreat.tightened(stall.margin), positions, n), retreat_by, f"{label}-retreat", on)
    first = Phase(stall.now, retreat_by, phase.keep, (reach,))
    why = "a double integrator's chain from a stall is split by estimates from rest to rest"
    return Recovery((first, *chain, *stall.later), bridge, retreat, task.label, why)


def _look_ahead_recovery(stall: _Stall, system: ControlAffine) -> Recovery | str:
    """A look-ahead point's recovery, planned for the point (module docstring)."""
    look = stall.options.look_ahead
    assert look is not None  # the caller checked
    n, coords, d = system.state_dim, tuple(look.position), look.distance
    phase, task = stall.phase, stall.phase.reach[0]
    kept = _spatial(phase, coords, n, shrink=d)
    if kept is None:
        return "the stalled phase keeps no set of the position coordinates"
    retreat = _retreat_ball(stall, kept, look_ahead_point(look, stall.x))
    if isinstance(retreat, str):
        return retreat
    try:
        speed = look_ahead_speed(system, stall.input_limits, look, [stall.x])
    except BridgeError as exc:
        return f"no recovery for the look-ahead point: {exc}"
    point = look_ahead_point(look, stall.x)
    retreat_by = _retreat_by(stall, 3.0 * max(float(retreat.tightened(stall.margin).value(point)), 0.0) / speed)
    label = f"{task.label}-recovery"
    goal = task.goal if task.goal is not None and task.goal.smooth else task.target
    q_goal = restricted(goal, coords, np.zeros(n)).tightened(d)
    bounds = None if kept.bounding_box() is not None else _bounds(retreat, restricted(goal, coords, np.zeros(n)))
    uncertified = ""
    try:
        try:
            bridge = plan_bridge(
                retreat,
                q_goal,
                kept,
                window=(retreat_by, task.deadline),
                speed_bound=speed,
                clearance=stall.clearance,
                margin=stall.margin,
                cbf_gain=stall.options.cbf_gain,
                speed_fallback=True,
                bounds=bounds,
            )
            if not bridge.certified_time:
                uncertified = f"the window holds its leg times at the speed alone, {bridge.cbf_shortfall:.3g} s short"
        except BridgeWindowError as exc:
            uncertified = (
                f"the window is split by leg length (its leg-time bound {exc.need:.3g} s exceeds the time left)"
            )
            bridge = _by_length(stall, retreat, q_goal, kept, retreat_by, bounds)
        chain = look_ahead_phases(bridge, phase, look, n, label)
    except BridgeError as exc:
        return f"no bridge from the retreat: {exc}"
    handed = OnCoordinates(retreat.tightened(stall.margin).tightened(-d), coords, n)
    reach = ReachTask(handed, retreat_by, f"{label}-retreat", OnCoordinates(retreat.tightened(-d), coords, n))
    first = Phase(stall.now, retreat_by, phase.keep, (reach,))
    return Recovery((first, *chain, *stall.later), bridge, retreat, task.label, uncertified)
