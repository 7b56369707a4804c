"""Certified lower bounds on the time to reach a set under the input limits, before any simulation.

A reach task "be in S by T" cannot be met from ``x0`` if every admissible
input needs longer. For a linear model ``x' = A x + B u`` and a set ``S`` of
some coordinates ``p`` (all of them, or those of ``on = [...]``), with a
distance-like ``h`` (so ``h(x0) <= dist(p0, S)``, docs/method.md,
Conventions), the state must travel ``|p(t) - p0| >= h(x0)``:

* when the input drives ``p`` directly (``p' = S A x + S B u`` with
  ``S A = 0``: single integrators, the velocity of a double integrator):
  ``|p'| <= v_max = max_{u in U} |S B u|``, so ``t >= h(x0) / v_max``;
* when the input drives the second derivative (``S B = 0`` and ``S A A = 0``:
  the position of a double integrator): ``p'' = S A B u``, ``|p''| <= a_max``,
  ``|p(t) - p0| <= |p'(0)| t + a_max t^2 / 2``, so
  ``t >= (sqrt(|p'(0)|^2 + 2 a_max h(x0)) - |p'(0)|) / a_max``.

The maxima over ``U`` are taken at its vertices (``|.|`` is convex). Other
models get no bound (``None``): nothing is claimed. ``stlqp check`` compares
the bound with each reach window that starts at ``t = 0``, and ``stlqp run``
refuses a start that cannot make it (docs/method.md, Reach time under input
limits).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import linprog

from stlqp.control.qp import InputPolytope
from stlqp.models.dynamics import ControlAffine
from stlqp.sets.base import Set, Tightened
from stlqp.sets.composed import OnCoordinates

__all__ = ["ReachTimeBound", "reach_time_bound", "polytope_vertices"]


@dataclass(frozen=True)
class ReachTimeBound:
    """A certified lower bound on the time to reach a set from a start.

    Attributes
    ----------
    distance : float
        ``h(x0)``, a lower bound on the distance from the start to the set (0 inside).
    rate : float
        ``v_max`` (order 1) or ``a_max`` (order 2).
    order : int
        1: the input drives the set's coordinates; 2: their second derivative.
    initial_speed : float
        ``|p'(0)|`` (order 2; 0 for order 1).
    time : float
        The bound.
    """

    distance: float
    rate: float
    order: int
    initial_speed: float
    time: float

    def describe(self, label: str) -> str:
        """``x0 is 9.6 from 'goal'; at the largest admissible speed 1.41 that takes at least 6.8 s``."""
        if self.distance <= 0.0:
            return f"x0 is in '{label}'"
        if self.order == 1:
            how = f"at the largest admissible speed {self.rate:.3g}"
        else:
            how = (
                f"from speed {self.initial_speed:.3g} at the largest admissible acceleration {self.rate:.3g}"
                if self.initial_speed
                else f"from rest at the largest admissible acceleration {self.rate:.3g}"
            )
        return f"x0 is {self.distance:.3g} from '{label}'; {how} that takes at least {self.time:.3g} s"


def polytope_vertices(limits: InputPolytope) -> NDArray[np.float64] | None:
    """The vertices of ``{u | A u <= b}`` (``None`` when unbounded or without limits).

    Every vertex is a solution of ``m`` active rows; the candidates are all
    ``m``-subsets of the rows (the polytopes here have few rows), kept when
    they satisfy every row.
    """
    A, b = limits.A, limits.b
    m = limits.input_dim
    if A.shape[0] < m + 1:
        return None
    points = []
    for rows in itertools.combinations(range(A.shape[0]), m):
        M = A[list(rows)]
        if abs(np.linalg.det(M)) < 1e-12:
            continue
        u = np.linalg.solve(M, b[list(rows)])
        if np.all(A @ u <= b + 1e-9 * (1.0 + np.abs(b))):
            points.append(u)
    if not points:
        return None
    for i in range(m):  # bounded iff every coordinate is bounded both ways
        for sign in (1.0, -1.0):
            c = np.zeros(m)
            c[i] = -sign
            if linprog(c, A_ub=A, b_ub=b, bounds=(None, None), method="highs").status != 0:
                return None
    return np.unique(np.round(np.array(points), 12), axis=0)


def _coordinates(region: Set, n: int) -> tuple[int, ...]:
    """The state coordinates ``region`` depends on: those of an ``OnCoordinates`` (through a tightening), else all."""
    if isinstance(region, Tightened):
        return _coordinates(region.base, n)
    if isinstance(region, OnCoordinates):
        return region.coordinates
    return tuple(range(n))


def reach_time_bound(goal: Set, system: ControlAffine, limits: InputPolytope, x0: ArrayLike) -> ReachTimeBound | None:
    """The certified lower bound of the module docstring on the time to reach ``goal`` from ``x0``, or ``None``.

    ``None`` when nothing is certified: a model that is not linear, a set that is
    not distance-like, unbounded inputs, or coordinates the model drives otherwise.
    """
    if system.linear is None or not goal.distance_like:
        return None
    x = np.asarray(x0, dtype=float).reshape(-1)
    h0 = float(goal.value(x))
    if not math.isfinite(h0):
        return None
    A, B = system.linear
    p = list(_coordinates(goal, system.state_dim))
    SA, SB = A[p], B[p]
    if h0 <= 0.0:
        return ReachTimeBound(0.0, 0.0, 1, 0.0, 0.0)
    vertices = polytope_vertices(limits)
    if vertices is None:
        return None
    if not np.any(SA):  # p' = S B u
        v_max = float(max(np.linalg.norm(SB @ u) for u in vertices))
        return None if v_max <= 0.0 else ReachTimeBound(h0, v_max, 1, 0.0, h0 / v_max)
    if not np.any(SB) and not np.any(SA @ A):  # p'' = S A B u
        a_max = float(max(np.linalg.norm(SA @ B @ u) for u in vertices))
        if a_max <= 0.0:
            return None
        speed = float(np.linalg.norm(SA @ x))
        time = (math.sqrt(speed * speed + 2.0 * a_max * h0) - speed) / a_max
        return ReachTimeBound(h0, a_max, 2, speed, time)
    return None
