"""Travel times of a double integrator under an acceleration bound and a kept speed bound.

A position ``p`` with ``|p''| <= a`` (the input) and ``|p'| <= V`` (a kept velocity set) travels a
distance ``d`` in at least [`least_travel_time`][stlqp.control.traveltime.least_travel_time] from speed
``v0``: the speed along any path obeys ``sigma(t) <= min(v0 + a t, V)``, so ``d <= integral of
min(v0 + a t, V)`` over ``[0, T]`` (accelerate, then cruise; a certified lower bound, docs/method.md,
"Travel times of a double integrator"). From rest to rest on a straight line the least time is the
trapezoidal profile's, [`rest_to_rest_time`][stlqp.control.traveltime.rest_to_rest_time] (accelerate,
cruise, brake): the estimate of a leg that ends braked, as the predicted-set reach rows of relative
degree 2 do. [`second_order_rates`][stlqp.control.traveltime.second_order_rates] reads ``a`` and ``V``
of a linear model from its input polytope and a kept velocity box.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from stlqp.control.qp import InputPolytope
from stlqp.models.dynamics import ControlAffine
from stlqp.sets.base import Set
from stlqp.sets.dependencies import restricted, set_dependencies

__all__ = [
    "SecondOrderRates",
    "least_travel_time",
    "rest_to_rest_time",
    "double_integrator_positions",
    "second_order_rates",
]


def least_travel_time(
    distance: float, acceleration: float, speed: float = math.inf, initial_speed: float = 0.0
) -> float:
    """The least ``T`` with ``integral_0^T min(v0 + a t, V) dt >= d``: accelerate at ``a``, then cruise at ``V``.

    Parameters
    ----------
    distance : float
        ``d >= 0``.
    acceleration : float
        ``a > 0``, a bound on ``|p''|``.
    speed : float, default inf
        ``V > 0``, a bound on ``|p'|``.
    initial_speed : float, default 0
        ``v0 = |p'(0)|`` (taken as at most ``V``).

    Returns
    -------
    float
        ``(sqrt(v0^2 + 2 a d) - v0) / a`` when ``V`` is not reached (``d <= (V^2 - v0^2) / (2 a)``), else
        ``(V - v0) / a + (d - (V^2 - v0^2) / (2 a)) / V``. A lower bound on the time of any motion with those
        bounds: ``|p(T) - p(0)| <= integral |p'|`` and ``|p'(t)| <= min(v0 + a t, V)``.
    """
    d, a, V = float(distance), float(acceleration), float(speed)
    if d <= 0.0:
        return 0.0
    if not (a > 0.0 and V > 0.0):
        raise ValueError(f"acceleration and speed must be positive, got {a} and {V}")
    v0 = min(max(float(initial_speed), 0.0), V)
    ramp = (V * V - v0 * v0) / (2.0 * a) if math.isfinite(V) else math.inf
    if d <= ramp:
        return (math.sqrt(v0 * v0 + 2.0 * a * d) - v0) / a
    return (V - v0) / a + (d - ramp) / V


def rest_to_rest_time(distance: float, acceleration: float, speed: float = math.inf) -> float:
    """The least time from rest to rest over ``d`` on a line with ``|p''| <= a``, ``|p'| <= V``.

    The time-optimal profile is bang-bang with a cruise at ``V`` when it is reached (the trapezoidal
    velocity profile; L. Biagiotti and C. Melchiorri, *Trajectory Planning for Automatic Machines and
    Robots*, Springer 2008, Sec. 3.2.1): ``2 sqrt(d / a)`` for ``d <= V^2 / a``, else ``d / V + V / a``.
    """
    d, a, V = float(distance), float(acceleration), float(speed)
    if d <= 0.0:
        return 0.0
    if not (a > 0.0 and V > 0.0):
        raise ValueError(f"acceleration and speed must be positive, got {a} and {V}")
    if not math.isfinite(V) or d <= V * V / a:
        return 2.0 * math.sqrt(d / a)
    return d / V + V / a


@dataclass(frozen=True)
class SecondOrderRates:
    """Acceleration and speed of a double integrator's positions.

    Attributes
    ----------
    positions, velocities : tuple of int
        ``P`` (``B[P] = 0``) and the coordinates ``A[P]`` reads (``p' = A[P] x``).
    acceleration, speed : float
        The largest ``|p''|`` over the input polytope's vertices and the largest ``|p'|`` over the kept
        velocity box's corners (``inf`` without one): bounds for certified lower bounds on times.
    acceleration_all, speed_all : float
        What is available in every direction: the radius of the largest ball around 0 in the image
        of the input polytope (of the velocity box), for an estimate along a way that turns.
    """

    positions: tuple[int, ...]
    velocities: tuple[int, ...]
    acceleration: float
    speed: float
    acceleration_all: float
    speed_all: float

    def rest_to_rest(self, distance: float) -> float:
        """[`rest_to_rest_time`][stlqp.control.traveltime.rest_to_rest_time] at the rates available in
        every direction: the estimate of a leg along a way that turns."""
        return rest_to_rest_time(distance, self.acceleration_all, self.speed_all)


def double_integrator_positions(system: ControlAffine | None) -> tuple[int, ...] | None:
    """``P``: the coordinates with ``B[P] = 0`` that the inputs move at second order in every direction
    (``(A B)[P]`` of full row rank, ``A[P] A = 0``), or ``None`` (not a linear double integrator)."""
    if system is None or system.linear is None:
        return None
    A, B = system.linear
    P = [i for i in range(system.state_dim) if not np.any(B[i]) and np.any((A @ B)[i])]
    if not P or np.any(A[P] @ A) or np.linalg.matrix_rank((A @ B)[P]) < len(P):
        return None
    return tuple(P)


def _inscribed(rows: NDArray[np.float64], bounds: NDArray[np.float64], M: NDArray[np.float64]) -> float:
    """Radius of the largest ball around 0 in ``{M u | rows u <= bounds}`` for a square invertible ``M``
    (the polytope ``{y | rows M^-1 y <= bounds}``: ``min_i bounds_i / |(rows M^-1)_i|``; Boyd and
    Vandenberghe, *Convex Optimization*, 2004, Sec. 8.5.1); 0 when ``M`` is not square or invertible."""
    if M.shape[0] != M.shape[1] or abs(np.linalg.det(M)) < 1e-12 or rows.shape[0] == 0:
        return 0.0 if rows.shape[0] else math.inf
    G = rows @ np.linalg.inv(M)
    return float(np.min(bounds / np.linalg.norm(G, axis=1)))


def _box_rows(
    lower: NDArray[np.float64], upper: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    k = lower.shape[0]
    return np.vstack([np.eye(k), -np.eye(k)]), np.concatenate([upper, -lower])


def second_order_rates(
    system: ControlAffine | None, limits: InputPolytope | None, kept: Sequence[Set] = ()
) -> SecondOrderRates | None:
    """The rates of a linear double integrator under ``limits``, with the velocity bounded by the kept sets.

    ``None`` when the model is not one ([`double_integrator_positions`][stlqp.control.traveltime.double_integrator_positions])
    or the inputs are unbounded. A kept set that depends on the velocities ``A[P]`` reads only, with a
    finite bounding box there, bounds the speed (the box: an outer bound of the set; exact for a box).
    """
    P = double_integrator_positions(system)
    if P is None or limits is None or system is None or system.linear is None or limits.A.shape[0] == 0:
        return None
    from stlqp.control.feasibility import polytope_vertices  # feasibility imports the controller: only here

    A, B = system.linear
    M = (A @ B)[list(P)]
    vertices = polytope_vertices(limits)
    if vertices is None:
        return None
    accel = float(max(np.linalg.norm(M @ u) for u in vertices))
    accel_all = _inscribed(limits.A, limits.b, M) if M.shape[0] == M.shape[1] else 0.0
    Q = tuple(int(j) for j in np.flatnonzero(np.any(A[list(P)] != 0.0, axis=0)))
    speed, speed_all = math.inf, math.inf
    n = system.state_dim
    for region in kept:
        if not set(set_dependencies(region, n)) <= set(Q):
            continue
        box = restricted(region, Q, np.zeros(n)).bounding_box()
        if box is None:
            continue
        lower, upper = (np.asarray(v, dtype=float).reshape(-1) for v in box)
        if not (np.all(np.isfinite(lower)) and np.all(np.isfinite(upper))) or np.any(lower > 0) or np.any(upper < 0):
            continue
        V = A[np.ix_(list(P), list(Q))]
        corners = np.array(np.meshgrid(*[(lo, hi) for lo, hi in zip(lower, upper)])).reshape(len(Q), -1).T
        speed = min(speed, float(max(np.linalg.norm(V @ w) for w in corners)))
        speed_all = min(speed_all, _inscribed(*_box_rows(lower, upper), V))
    if not (accel > 0.0 and accel_all > 0.0 and speed_all > 0.0):
        return None
    return SecondOrderRates(P, Q, accel, speed, accel_all, speed_all)
