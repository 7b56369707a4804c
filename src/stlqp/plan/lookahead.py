r"""Bridge chains for a vehicle driven at a look-ahead point (a unicycle with ``controller.look_ahead``).

Problem solved
--------------
A unicycle ``px' = v cos th, py' = v sin th, th' = w`` has sets on its axle position and rows
written on the point ``q = (px, py) + d (cos th, sin th)`` ahead of it, every set tightened by ``d``
([`stlqp.sets.composed.LookAhead`][stlqp.sets.composed.LookAhead]; docs/method.md, Mixed relative
degree). An obstacle between the start and a goal stalls it like any CLF-CBF QP, but the bridge
planner ([`stlqp.plan.bridging`][stlqp.plan.bridging]) plans for ``x' = u`` in the whole state, and
this state is 3-D with 2 inputs.

Key idea
--------
The look-ahead point is a single integrator: ``q' = M(x) u`` with ``M = J_q(x) g(x)``, for the
unicycle ``M = R(th) diag(1, d)`` (``R`` a rotation). Its speed available in every direction is the
radius of the largest ball centred at 0 inside ``M(x) U``; for ``U = {A u <= b}`` and ``M``
invertible that is ``{y | A M^{-1} y <= b}``, radius ``min_i b_i / |(A M^{-1})_i|`` (Boyd and
Vandenberghe, *Convex Optimization*, 2004, Section 8.5.1). When ``M(x)^T M(x)`` is the same at every
sampled state (``M = R(th) D`` with a fixed ``D``: rotations keep balls), the radius is the same
everywhere and exact; otherwise bridging is refused. The chain is planned for ``q`` in the plane of the
position coordinates, among the kept sets of those coordinates tightened by ``d`` (the sets the
controller's rows see), with that speed. Its balls ``B(c, r)`` are sets of ``q``; the controller
tightens whatever it is given by ``d`` at ``q``, so each ball is handed over as ``B(c, r + d)`` on the
position coordinates: the controller's row then sees ``B(c, r)`` at ``q``, as planned. The chain's last
phase reaches the phase's own target.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from stlqp.control.options import ControllerOptions, LookAheadPoint
from stlqp.control.qp import InputPolytope
from stlqp.data.phases import KeepTask, Phase, ReachTask
from stlqp.logic.geodesic import segment_clearance
from stlqp.models.dynamics import ControlAffine
from stlqp.plan.bridging import Bridge, BridgeNotApplicable, BridgeWindowError, plan_bridge
from stlqp.sets.base import Set
from stlqp.sets.composed import OnCoordinates
from stlqp.sets.dependencies import restricted, set_dependencies
from stlqp.sets.nonsmooth import Intersection
from stlqp.sets.smooth import Ball

__all__ = ["HEADING_SAMPLES", "look_ahead_bridge", "look_ahead_phases", "look_ahead_point", "look_ahead_speed"]

#: Headings at which ``M(x)`` is sampled (and positions: the start and the goal).
HEADING_SAMPLES = 72


def look_ahead_point(look: LookAheadPoint, x: NDArray[np.float64]) -> NDArray[np.float64]:
    """``q = (x_i, x_j) + d (cos x_k, sin x_k)`` for ``position = (i, j)``, ``heading = k``."""
    (i, j), k, d = look.position, look.heading, look.distance
    return np.array([x[i] + d * math.cos(x[k]), x[j] + d * math.sin(x[k])])


def _velocity_map(system: ControlAffine, look: LookAheadPoint, x: NDArray[np.float64]) -> NDArray[np.float64]:
    """``M(x) = J_q(x) g(x)``: ``q' = M(x) u`` for the model ``x' = f + g u`` (with ``f = 0`` along ``q``)."""
    (i, j), k, d = look.position, look.heading, look.distance
    J = np.zeros((2, system.state_dim))
    J[0, i] = J[1, j] = 1.0
    J[0, k], J[1, k] = -d * math.sin(x[k]), d * math.cos(x[k])
    return J @ np.asarray(system.g(x), dtype=float).reshape(system.state_dim, system.input_dim)


def look_ahead_speed(
    system: ControlAffine, input_limits: InputPolytope, look: LookAheadPoint, points: list[NDArray[np.float64]]
) -> float:
    """The look-ahead point's speed available in every direction (module docstring).

    Parameters
    ----------
    system : ControlAffine
    input_limits : InputPolytope
    look : LookAheadPoint
    points : list of ndarray
        States whose other coordinates are sampled (each at ``HEADING_SAMPLES`` headings).

    Raises
    ------
    BridgeNotApplicable
        Not two inputs, a drift that moves ``q``, ``M(x)`` singular or varying by more than a rotation, or
        0 not inside the input polytope.
    """
    if system.input_dim != 2:
        raise BridgeNotApplicable(
            f"a look-ahead bridge needs 2 inputs moving the point; the model has {system.input_dim}"
        )
    A, b = input_limits.A, input_limits.b
    if A.shape[0] == 0:
        return math.inf
    if not np.all(b > 0.0):
        raise BridgeNotApplicable("u = 0 is not inside the input limits: no speed is available in every direction")
    gram = None
    speed = math.inf
    for point in points:
        for heading in np.linspace(0.0, 2.0 * math.pi, HEADING_SAMPLES, endpoint=False):
            x = np.array(point, dtype=float)
            x[look.heading] = heading
            drift = np.asarray(system.f(x), dtype=float).reshape(-1)
            if np.any(np.abs(drift[list(look.position)]) > 1e-12) or abs(drift[look.heading]) > 1e-12:
                raise BridgeNotApplicable("the drift moves the look-ahead point: a look-ahead bridge needs f = 0 there")
            M = _velocity_map(system, look, x)
            if abs(np.linalg.det(M)) < 1e-12:
                raise BridgeNotApplicable(f"the inputs do not move the look-ahead point in every direction at {x}")
            gram = M.T @ M if gram is None else gram
            if not np.allclose(M.T @ M, gram, rtol=1e-9, atol=1e-12):
                raise BridgeNotApplicable(
                    "the look-ahead point's velocities change with the state by more than a rotation: its speed "
                    "bound would only be sampled"
                )
            rows = A @ np.linalg.inv(M)
            speed = min(speed, float(np.min(b / np.linalg.norm(rows, axis=1))))
    return speed


def _binding_limit(system: ControlAffine, limits: InputPolytope, look: LookAheadPoint, x: NDArray[np.float64]) -> str:
    """Which input limit ``a_i . u <= b_i`` sets the look-ahead point's speed in every direction at ``x``: the row
    of least ``b_i / |(A M^-1)_i|`` (module docstring), written for the inputs (``u1``, ``u2``)."""
    rows = limits.A @ np.linalg.inv(_velocity_map(system, look, x))
    i = int(np.argmin(limits.b / np.linalg.norm(rows, axis=1)))
    a, b = limits.A[i], float(limits.b[i])
    if np.count_nonzero(a) == 1:  # a bound of one input
        k = int(np.flatnonzero(a)[0])
        return f"u{k + 1} {'<=' if a[k] > 0 else '>='} {b / a[k]:g}"
    return " + ".join(f"{c:g} u{k + 1}" for k, c in enumerate(a) if c) + f" <= {b:g}"


def look_ahead_bridge(
    phase: Phase,
    look: LookAheadPoint,
    position: NDArray[np.float64],
    goal: NDArray[np.float64],
    *,
    system: ControlAffine,
    input_limits: InputPolytope | None,
    options: ControllerOptions,
    margin: float,
    clearance: float,
    target: Set,
    speed_fallback: bool,
    at_start: bool,
    leg_gain_cap: float | None = None,
) -> tuple[Bridge, list[Phase]] | None:
    """The chain of a phase for the look-ahead point (module docstring), or ``None`` when none is needed.

    ``position`` is where the phase starts: the initial state (``at_start``: its look-ahead point starts
    the chain), else the deepest point of the previous target, whose axle position starts it (the heading
    there is not known in advance; the point is within ``d`` of it). ``goal`` is the deepest point of the
    target, ``target`` the set the chain ends in (the exact goal when smooth); ``leg_gain_cap`` gives each
    leg its own CBF gain ([`plan_bridge`][stlqp.plan.bridging.plan_bridge]).

    Raises
    ------
    BridgeError
        From [`plan_bridge`][stlqp.plan.bridging.plan_bridge]; BridgeNotApplicable when the model does not
        fit (``look_ahead_speed``) or the phase keeps nothing on the position coordinates.
    """
    n = system.state_dim
    coords = tuple(look.position)
    d = look.distance
    rest = np.zeros(n)
    task = phase.reach[0]
    if not set(set_dependencies(task.target, n)) <= set(coords):
        raise BridgeNotApplicable("a look-ahead bridge needs a target on the position coordinates")
    spatial = [t for t in phase.keep if set(set_dependencies(t.region, n)) <= set(coords)]
    if not spatial:
        return None
    q_sets = [restricted(t.region, coords, rest).tightened(d) for t in spatial]  # what the rows see at q
    kept = q_sets[0] if len(q_sets) == 1 else Intersection(tuple(q_sets))
    q_target = restricted(target, coords, rest).tightened(d)
    start = look_ahead_point(look, position) if at_start else np.asarray(position, float)[list(coords)]
    if float(q_target.value(start)) <= 0.0 or segment_clearance(kept, start, goal[list(coords)]) >= clearance:
        return None
    speed = math.inf
    if input_limits is not None:
        speed = look_ahead_speed(system, input_limits, look, [np.asarray(position, float), np.asarray(goal, float)])
    try:
        bridge = plan_bridge(
            start,
            q_target,
            kept,
            window=(phase.start, phase.end),
            speed_bound=speed if math.isfinite(speed) else None,
            clearance=clearance,
            margin=margin,
            cbf_gain=options.cbf_gain,
            speed_fallback=speed_fallback,
            leg_gain_cap=leg_gain_cap,
            first_leg_gain=at_start,
        )
    except BridgeWindowError as exc:  # say where the speed comes from: a chain's legs count on no more
        if input_limits is None or not math.isfinite(speed):
            raise
        why = (
            f"; {speed:g} is the look-ahead point's speed in every direction (the largest ball inside M(x) U), "
            f"set by the input limit {_binding_limit(system, input_limits, look, np.asarray(position, float))}: "
            "a leg may need to move the point that way"
        )
        raise BridgeWindowError(str(exc) + why, exc.need, exc.available) from None
    return bridge, look_ahead_phases(bridge, phase, look, n, f"{task.label}-bridge")


def look_ahead_phases(bridge: Bridge, phase: Phase, look: LookAheadPoint, n: int, label: str) -> list[Phase]:
    """The phases of a chain planned for the look-ahead point (module docstring), on the whole state.

    Each ball ``B(c, r)`` of the point is handed over as ``B(c, r + d)`` on the position coordinates (the
    controller tightens it by ``d`` at the point); every phase keeps what ``phase`` kept, and the last one
    reaches ``phase``'s own target.
    """
    coords = tuple(look.position)
    d = look.distance
    task = phase.reach[0]
    planar = bridge.phases((), label_prefix=label, check_keep=False)

    def handed(region: Set) -> Set:  # a ball of q handed over as B(c, r + d) on the position coordinates
        if not isinstance(region, Ball):
            raise BridgeNotApplicable(f"a look-ahead chain hands over balls only, got {region.describe()}")
        return OnCoordinates(region.tightened(-d), coords, n)

    chain = []
    for p in planar[:-1]:
        held = tuple(KeepTask(handed(t.region), t.label) for t in p.keep)
        reach = tuple(
            ReachTask(handed(t.target), t.deadline, t.label, None if t.goal is None else handed(t.goal))
            for t in p.reach
        )
        chain.append(Phase(p.start, p.end, phase.keep + held, reach, p.cbf_gain))
    last = planar[-1]
    held = tuple(KeepTask(handed(t.region), t.label) for t in last.keep)
    chain.append(Phase(last.start, last.end, phase.keep + held, (task,), last.cbf_gain))
    return chain
