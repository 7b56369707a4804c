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

import math
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from stlqp.control.legbound import NO_RATE, precheck, prediction_offset
from stlqp.control.options import ControllerOptions
from stlqp.control.qp import InputPolytope
from stlqp.control.traveltime import SecondOrderRates
from stlqp.data.phases import KeepTask, Phase, ReachTask
from stlqp.logic.geodesic import segment_clearance
from stlqp.logic.schedule import Schedule, intersection_depth
from stlqp.models.dynamics import ControlAffine
from stlqp.plan.bridging import Bridge, BridgeError, BridgeNotApplicable, plan_bridge
from stlqp.plan.lookahead import look_ahead_bridge
from stlqp.plan.rd2chain import ChainCertificate, certify_chain, retimed
from stlqp.sets.base import Set
from stlqp.sets.composed import OnCoordinates
from stlqp.sets.dependencies import restricted, set_dependencies
from stlqp.sets.nonsmooth import Intersection
from stlqp.sets.smooth import Ball

__all__ = [
    "APPLIES_TO",
    "BridgedPlan",
    "lifted",
    "plan_phases",
    "second_order_positions",
    "split_by_estimates",
    "segment_clearance",
]  # segment_clearance: from stlqp.logic.geodesic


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
        """The bridges, one block each, and the phases left direct with why."""
        if self.note and not self.applicable:
            return f"bridging does not apply to this model, the direct schedule is used: {self.note}"
        if self.note and not self.bridges:
            return f"bridging failed, the direct schedule is used: {self.note}"
        if not self.bridges:
            return "no bridging needed: every reach phase has a clear straight way"
        blocks = [f"phase {k} bridged:\n{bridge.describe()}" for k, bridge in self.bridges]
        if self.note:
            blocks.append(f"bridging failed for the other phases, they keep their direct schedule: {self.note}")
        return "\n".join(blocks)


#: The models bridging plans chains for (said when it does not apply).
APPLIES_TO = (
    "chains are planned for x' = u, for a double integrator's positions (certified in time by the leg "
    'bound of relative degree 2, else used with controller.bridging = "uncertified") and for a '
    "vehicle's look-ahead point (controller.look_ahead)"
)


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


def second_order_positions(system: ControlAffine | None, phase: Phase) -> tuple[int, ...] | None:
    """The coordinates a double integrator's bridge is planned in, or ``None`` (plan in the whole state).

    For a linear model ``x' = A x + B u`` and a phase whose reach target depends on the coordinates
    ``P`` only (``stlqp.sets.dependencies``) with ``B[P] = 0`` and ``(A B)[P]`` of full row rank, the
    inputs move ``P`` at second order in every direction (positions driven through their velocities).
    The chain of balls is planned in ``P``, among the kept sets that depend on ``P`` only; the balls are
    sets of ``P`` (relative degree 2: high-order CBF rows, predicted-state PT-CLF rows).
    """
    if system is None or system.linear is None or len(phase.reach) != 1:
        return None
    A, B = system.linear
    n = system.state_dim
    P = tuple(set_dependencies(phase.reach[0].target, n))
    if len(P) == n or np.any(B[list(P)]):
        return None
    AB = (A @ B)[list(P)]
    return P if np.linalg.matrix_rank(AB) == len(P) else None


def lifted(phase: Phase, positions: tuple[int, ...], n: int, keep: tuple[KeepTask, ...]) -> Phase:
    """A chain phase planned in ``positions`` as a phase of the state: its sets on those coordinates, and ``keep``."""

    def on(region: Set) -> Set:
        return OnCoordinates(region, positions, n)

    return Phase(
        phase.start,
        phase.end,
        keep + tuple(KeepTask(on(t.region), t.label) for t in phase.keep),
        tuple(
            ReachTask(on(t.target), t.deadline, t.label, None if t.goal is None else on(t.goal)) for t in phase.reach
        ),
    )


def plan_phases(
    schedule: Schedule,
    x0: ArrayLike,
    input_limits: InputPolytope | None,
    options: ControllerOptions,
    *,
    clearance: float = 0.1,
    speed_fallback: bool = False,
    system: ControlAffine | None = None,
    rates: SecondOrderRates | None = None,
    per_phase: bool = True,
    leg_gain_cap: float | None = None,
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
    system : ControlAffine, optional
        The model: with ``speed_fallback`` (uncertified chains asked for), a double integrator's chains
        are planned in its positions ([`second_order_positions`][stlqp.plan.planning.second_order_positions]),
        with no time bound of the legs (the window is split by their lengths; not certified in time).
    rates : SecondOrderRates, optional
        A double integrator's acceleration and kept speed: its chain's window is split by the legs'
        estimated times from rest to rest ([`stlqp.control.traveltime.rest_to_rest_time`][stlqp.control.traveltime.rest_to_rest_time])
        instead of their lengths (still not certified in time).
    per_phase : bool, default True
        A phase whose chain fails (a window too short, no path) keeps its direct schedule and the others
        keep their chains; the failures are in ``note``, one ``phase k: why`` each (just ``why`` when the
        only blocked phase failed). False: the first failure raises.
    leg_gain_cap : float, optional
        Give each leg of a chain of ``x' = u`` or of a look-ahead point its own CBF gain, at most this
        ([`plan_bridge`][stlqp.plan.bridging.plan_bridge]; ``docs/bridging.md``, step 5).

    Returns
    -------
    BridgedPlan
        The phases, and the bridges with the index of the schedule phase each replaces.

    Raises
    ------
    BridgeNotApplicable
        When bridging does not apply to the model.
    BridgeError
        With ``per_phase = False``, when a blocked phase admits no chain (from
        [`stlqp.plan.bridging.plan_bridge`][stlqp.plan.bridging.plan_bridge]).
    """
    phases: list[Phase] = []
    bridges: list[tuple[int, Bridge]] = []
    failed: list[tuple[int, str]] = []  # phases left direct because their chain failed, with why
    start = np.asarray(x0, dtype=float)
    position = start
    for k, phase in enumerate(schedule.phases):
        if not _bridgeable(phase):
            phases.append(phase)
            for task in phase.reach:
                position = _deepest_point(task.target)
            continue
        goal = _deepest_point(phase.reach[0].target)
        try:
            chain, bridge = _plan_phase(
                phase,
                position,
                goal,
                at_start=position is start,
                schedule=schedule,
                input_limits=input_limits,
                options=options,
                clearance=clearance,
                speed_fallback=speed_fallback,
                system=system,
                rates=rates,
                leg_gain_cap=leg_gain_cap,
            )
        except BridgeNotApplicable:
            raise
        except BridgeError as exc:
            if not per_phase:
                raise
            failed.append((k, str(exc)))
            chain, bridge = [phase], None
        phases.extend(chain)
        if bridge is not None:
            bridges.append((k, bridge))
        position = goal
    if len(failed) == 1 and not bridges:
        note = failed[0][1]
    else:
        note = "; ".join(f"phase {k}: {why}" for k, why in failed)
    return BridgedPlan(tuple(phases), tuple(bridges), note=note)


def _plan_phase(
    phase: Phase,
    position: NDArray[np.float64],
    goal: NDArray[np.float64],
    *,
    at_start: bool,
    schedule: Schedule,
    input_limits: InputPolytope | None,
    options: ControllerOptions,
    clearance: float,
    speed_fallback: bool,
    system: ControlAffine | None,
    rates: SecondOrderRates | None,
    leg_gain_cap: float | None = None,
) -> tuple[list[Phase], Bridge | None]:
    """One bridgeable phase as it is, or its chain, from ``position`` (``plan_phases``)."""
    task = phase.reach[0]
    inside_already = float(task.target.value(position)) <= 0.0
    if options.look_ahead is not None and system is not None:  # rows on the point ahead of an axle
        if inside_already:
            return [phase], None
        found = look_ahead_bridge(
            phase,
            options.look_ahead,
            position,
            goal,
            system=system,
            input_limits=input_limits,
            options=options,
            margin=schedule.margin,
            clearance=clearance,
            target=_bridge_target(task),
            speed_fallback=speed_fallback,
            at_start=at_start,
            leg_gain_cap=leg_gain_cap,
        )
        return ([phase], None) if found is None else (found[1], found[0])
    positions = second_order_positions(system, phase)
    if positions is not None and system is not None:
        refuse = ""  # what makes every chain uncertified, known before planning one
        if not speed_fallback:
            why = (
                precheck(system, input_limits, [t.region for t in phase.keep], options)
                if at_start
                else "the state where the chain starts is not known in advance (a later phase)"
            )
            refuse = f"a double integrator's chain is not certified in time: leg 1: {why}" if why else ""
        found = _second_order_bridge(
            phase, positions, position, goal, schedule.margin, clearance, inside_already, rates, refuse
        )
        if found is None:
            return [phase], None
        bridge, chain = found
        cert = certify_chain(chain, position if at_start else None, system, input_limits, options)
        if NO_RATE in cert.reason:  # smaller balls: each leg visits less around an obstacle (docs/method.md)
            args = (schedule.margin, clearance, rates, options, system, input_limits)
            small = _smaller_balls(phase, positions, position, goal, *args, largest=_largest_ball(bridge))
            if small is not None:
                bridge, chain, cert = small
        if cert.certified:  # the legs' certified times split the window (docs/bridging.md, Double integrators)
            chain = retimed(chain, cert.deadlines)
            return chain, replace(
                bridge, deadlines=cert.deadlines, leg_times=cert.times, times_estimated=False, relative_degree=2
            )
        if not speed_fallback:
            raise BridgeError(f"a double integrator's chain is not certified in time: {cert.reason}")
        return chain, replace(bridge, leg_note=cert.reason, relative_degree=2)
    keep_region = _kept_region(phase)
    if inside_already or segment_clearance(keep_region, position, goal) >= clearance:
        return [phase], None
    try:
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
            leg_gain_cap=leg_gain_cap,
            first_leg_gain=at_start,  # a later phase starts where the state is planned to be, not known to be
        )
    except BridgeNotApplicable as exc:  # said for the spec: the API's speed_bound is no spec key
        reason = str(exc).split(" (give speed_bound")[0].split("; pass speed_bound")[0]
        raise BridgeNotApplicable(f"{reason}; {APPLIES_TO}") from None
    return list(bridge.phases(phase.keep, label_prefix=f"{task.label}-bridge", check_keep=False)), bridge


def _largest_ball(bridge: Bridge) -> float:
    """The largest radius among a chain's balls (the target excluded)."""
    radii = [float(s.radius) for s in bridge.sets[:-1] if isinstance(s, Ball)]
    return max(radii, default=0.0)


def _smaller_balls(
    phase: Phase,
    positions: tuple[int, ...],
    position: NDArray[np.float64],
    goal: NDArray[np.float64],
    margin: float,
    clearance: float,
    rates: SecondOrderRates | None,
    options: ControllerOptions,
    system: ControlAffine,
    input_limits: InputPolytope | None,
    largest: float = math.inf,
) -> tuple[Bridge, list[Phase], ChainCertificate] | None:
    """A double integrator's chain from ``x0`` certified with balls of radius at most the prediction offset
    ``max_i V_i / lam1``, else half of it ([`prediction_offset`][stlqp.control.legbound.prediction_offset]);
    ``None`` when neither is. A cap not below ``largest`` (the uncapped chain's largest ball) changes
    nothing and is not tried."""
    offset = prediction_offset(system, [t.region for t in phase.keep], options)
    for cap in () if offset is None else (offset, offset / 2.0):
        if cap >= largest:
            continue
        try:
            found = _second_order_bridge(phase, positions, position, goal, margin, clearance, False, rates, "", cap)
        except BridgeError:
            continue
        if found is None:
            return None
        cert = certify_chain(found[1], position, system, input_limits, options)
        if cert.certified:
            return found[0], found[1], cert
    return None


def _second_order_bridge(
    phase: Phase,
    positions: tuple[int, ...],
    position: NDArray[np.float64],
    goal: NDArray[np.float64],
    margin: float,
    clearance: float,
    inside_already: bool,
    rates: SecondOrderRates | None = None,
    refuse: str = "",
    max_radius: float | None = None,
) -> tuple[Bridge, list[Phase]] | None:
    """The chain of a double integrator's phase in its ``positions`` (``None``: none needed), its phases lifted.

    The kept sets that depend on the positions only make the safe region there; every kept set (the
    obstacles' outsides, a velocity box) is kept in every phase of the chain as it was, and the balls are
    waypoints: each phase reaches the next ball and does not hold the one it starts in (a held ball's
    high-order row fails at the switch when the state arrives at speed with only its predicted
    position inside). The window is split by leg length, or with ``rates`` by the legs' estimated times
    from rest to rest ([`stlqp.plan.rd2chain.certify_chain`][stlqp.plan.rd2chain.certify_chain] may then
    split it by certified bounds); with ``refuse``, a phase that needs a chain raises
    [`BridgeError`][stlqp.plan.bridging.BridgeError] with it instead of planning one (no chain could be used);
    ``max_radius`` caps the balls' radii ([`plan_bridge`][stlqp.plan.bridging.plan_bridge]).
    """
    n = position.shape[0]
    rest = np.zeros(n)
    spatial = [t for t in phase.keep if set(set_dependencies(t.region, n)) <= set(positions)]
    if inside_already or not spatial:
        return None
    safe_sets = [restricted(t.region, positions, rest) for t in spatial]
    keep_region = safe_sets[0] if len(safe_sets) == 1 else Intersection(tuple(safe_sets))
    start, end = position[list(positions)], goal[list(positions)]
    if segment_clearance(keep_region, start, end) >= clearance:
        return None
    if refuse:  # a chain is needed, and none could be used
        raise BridgeError(refuse)
    task = phase.reach[0]
    bridge = plan_bridge(
        start,
        restricted(_bridge_target(task), positions, rest),
        keep_region,
        window=(phase.start, phase.end),
        clearance=clearance,
        margin=margin,
        cbf_gain=None,
        max_radius=max_radius,
    )
    if rates is not None:
        bridge = split_by_estimates(bridge, rates)
    planar = bridge.phases((), label_prefix=f"{task.label}-bridge", check_keep=False)
    # the balls are waypoints, reached and not held (docs/bridging.md, Double integrators)
    chain = [lifted(Phase(p.start, p.end, (), p.reach), positions, n, phase.keep) for p in planar]
    # the chain's last phase reaches the phase's own target (in the whole state, as planned)
    last = chain[-1]
    chain[-1] = Phase(last.start, last.end, last.keep, (task,))
    return bridge, chain


def split_by_estimates(bridge: Bridge, rates: SecondOrderRates) -> Bridge:
    """``bridge`` with its window split in proportion to the legs' times from rest to rest (an estimate:
    accelerate, cruise at the kept speed, brake; ``docs/bridging.md``, Double integrators)."""
    times = tuple(rates.rest_to_rest(length) for length in bridge.leg_lengths)
    t0, t1 = bridge.window
    weights = np.maximum(np.asarray(times, dtype=float), 1e-9 * max(sum(times), 1e-300))
    fractions = np.cumsum(weights) / np.sum(weights)
    deadlines = (t0,) + tuple(float(t0 + (t1 - t0) * f) for f in fractions[:-1]) + (t1,)
    speed = rates.speed_all
    return replace(bridge, deadlines=deadlines, leg_times=times, speed=speed, times_estimated=True)
