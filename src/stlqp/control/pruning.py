"""Exact row pruning: the keep rows that every admissible input satisfies are left out of the step's QP.

A keep row of the sound formulation reads ``L_f h + L_g h v <= -lam h`` (CBF with a fixed ``lam > 0``,
[`stlqp.control.formulations.sound`][stlqp.control.formulations.sound]). For every admissible input
``u`` in ``U`` (Cauchy-Schwarz)::

    L_f h + L_g h u = dh/dx (f(x) + g(x) u) <= |dh/dx| |f(x) + g(x) u| <= L S(x)

with ``L >= |dh/dx|`` the set's gradient bound (``Set.gradient_bound``; 1 for a signed distance) and
``S(x) >= max_{u in U} |f(x) + g(x) u|``. A row with ``L S(x) <= -lam h(x)`` holds for every input the
QP may choose (the rows ``A_u v <= b_u`` are in it): left out, the feasible set is the same, so the
strictly convex QP has the same optimum and the row's multiplier is 0. As ``h`` is ``L``-Lipschitz,
``h(x) <= h(x_r) + L |x - x_r|``, so with the margin ``mu = -h(x_r) / L`` measured once at a reference
state ``x_r`` every row with::

    mu >= S(x) / lam + |x - x_r|                                                   (1)

is redundant at ``x``, and its gradient is never evaluated. [`RowPruner`][stlqp.control.pruning.RowPruner]
keeps the working set of the rows with ``mu < T = 2 S(x_r) / lam`` and measures again (re-centres) when
``S(x) / lam + |x - x_r|`` exceeds ``T``; the controller solves the QP of the working set, whose rows are
generated code compiled once per working set. ``S``: for a linear model (``f = A x``, ``g = B``)
``|A x_r| + ||A||_2 |x - x_r| + max_{u in U} |B u|`` (the last over the corners of a box input set, else
``||B||_2 R_U``), otherwise ``|f(x)| + ||g(x)||_F R_U``, with ``R_U >= max_{u in U} |u|``.
With a bounded additive disturbance ``|w| <= w_max`` the robust row adds ``max_w dh/dx w <= L |w|_2``
([`robust_term`][stlqp.models.disturbance.robust_term]), so ``S`` adds ``R_W = max |w|_2`` (``w_max`` for
the Euclidean norm, ``sqrt(n) w_max`` for the box). See ``docs/method.md`` (Row pruning).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from typing import Generic, TypeVar

import numpy as np
from numpy.typing import NDArray

from stlqp.control.qp import InputPolytope
from stlqp.core.kernel import FLOAT_OPS
from stlqp.models.dynamics import ControlAffine
from stlqp.sets.base import Set

__all__ = ["SpeedBound", "RowPruner", "input_radius", "disturbance_radius", "MAX_CORNERS", "ROUNDING"]

#: Inputs of a box up to which ``max |B u|`` is taken over its ``2^m`` corners (else ``||B||_2 R_U``).
MAX_CORNERS = 12
#: Relative and absolute allowance for rounding in (1): a row is left out only when (1) holds with it.
ROUNDING = 1e-9
#: Working sets kept compiled per phase (the least recently made is dropped beyond this).
CACHE_SIZE = 32

Plan = TypeVar("Plan")


def input_radius(limits: InputPolytope) -> float:
    """``R_U``, an upper bound of ``|u|`` over ``U``: exact for a box, per-coordinate LP bounds otherwise; ``inf`` when unbounded."""
    if limits.A.shape[0] == 0:
        return math.inf
    box = limits.box_bounds()
    if box is not None:
        return float(np.linalg.norm(np.maximum(np.abs(box[0]), np.abs(box[1]))))
    from scipy.optimize import linprog

    m = limits.input_dim
    largest = np.zeros(m)
    for i in range(m):
        for sign in (1.0, -1.0):
            c = np.zeros(m)
            c[i] = -sign
            res = linprog(c, A_ub=limits.A, b_ub=limits.b, bounds=(None, None), method="highs")
            if res.status != 0:
                return math.inf
            largest[i] = max(largest[i], abs(float(res.x[i])))
    return float(np.linalg.norm(largest)) * (1.0 + ROUNDING)


def disturbance_radius(bound: float, norm: str, n: int) -> float:
    """``R_W = max |w|_2`` over ``|w| <= w_max``: ``w_max`` for ``"euclidean"``, ``sqrt(n) w_max`` for ``"box"``."""
    return float(bound) * (1.0 if norm == "euclidean" else math.sqrt(n)) * (1.0 + ROUNDING)


class SpeedBound:
    """``S(x) >= max_{u in U} |f(x) + g(x) u|``, the bound of the module docstring.

    For a linear model, [`at`][stlqp.control.pruning.SpeedBound.at] is exact in ``|A x|`` and
    ``drift_gain = ||A||_2`` bounds how fast it grows with ``|x - x_r|``; otherwise ``drift_gain`` is
    ``None`` and ``S`` must be measured at every state. ``disturbance`` is ``R_W``
    ([`disturbance_radius`][stlqp.control.pruning.disturbance_radius]), added to every bound.
    """

    def __init__(self, system: ControlAffine, limits: InputPolytope, disturbance: float = 0.0) -> None:
        self.system = system
        self.radius = input_radius(limits)
        self.disturbance = float(disturbance)
        self.drift_gain: float | None = None
        self._A: NDArray[np.float64] | None = None
        self._input_speed = math.inf
        if system.linear is not None and math.isfinite(self.radius):
            A, B = system.linear
            self._A = A
            self.drift_gain = float(np.linalg.norm(A, 2))
            box = limits.box_bounds()
            if box is not None and limits.input_dim <= MAX_CORNERS:
                corners = np.array(list(itertools.product(*zip(box[0], box[1]))), dtype=float)
                self._input_speed = float(np.linalg.norm(corners @ B.T, axis=1).max()) * (1.0 + ROUNDING)
            else:
                self._input_speed = float(np.linalg.norm(B, 2)) * self.radius * (1.0 + ROUNDING)

    @property
    def bounded(self) -> bool:
        """The inputs are bounded, so (1) can hold."""
        return math.isfinite(self.radius)

    def at(self, x: list[float]) -> float:
        """``S(x)``."""
        if self._A is not None:
            drift = float(np.linalg.norm(self._A @ np.asarray(x))) if self.drift_gain else 0.0
            return drift * (1.0 + ROUNDING) + self._input_speed + self.disturbance
        f, g = self.system.vector_field(FLOAT_OPS, x)
        drift = 0.0 if f is None else math.hypot(*f)
        if g is None:  # the identity
            return (drift + self.radius) * (1.0 + ROUNDING) + self.disturbance
        frobenius = math.sqrt(sum(v * v for row in g for v in row))
        return (drift + frobenius * self.radius) * (1.0 + ROUNDING) + self.disturbance


class RowPruner(Generic[Plan]):
    """The working set of a phase's task rows at a state, by (1) of the module docstring.

    Parameters
    ----------
    sets : sequence of Set
        The phase's task sets, keep rows first.
    orders : sequence of int
        Relative degree per task row; only keep rows of relative degree 1 with a gradient bound are candidates.
    n_keep : int
    speed : SpeedBound
        Bounded inputs.
    cbf_gain : float
        ``lam > 0``.
    make_plan : callable
        The QP of a working set, given the indices of its task rows (sorted, keep rows first).

    Notes
    -----
    Holds the reference state between steps (like the controller's scratch buffers, not thread-safe).
    """

    def __init__(
        self,
        sets: Sequence[Set],
        orders: Sequence[int],
        n_keep: int,
        speed: SpeedBound,
        cbf_gain: float,
        make_plan: Callable[[tuple[int, ...]], Plan],
    ) -> None:
        self.candidates = [i for i in range(n_keep) if orders[i] == 1 and (sets[i].gradient_bound or 0.0) > 0.0]
        chosen = set(self.candidates)
        self.always = [i for i in range(len(sets)) if i not in chosen]
        self.n_rows = len(sets)
        self._sets = [sets[i] for i in self.candidates]
        self._bounds = [float(sets[i].gradient_bound or 0.0) for i in self.candidates]
        self._speed = speed
        self._gain = float(cbf_gain)
        self._make = make_plan
        self._cache: dict[tuple[int, ...], tuple[Plan, NDArray[np.intp], int]] = {}
        self._ref: list[float] | None = None
        self._limit = -math.inf  # linear model: largest |x - x_r|; otherwise: largest S(x)/lam + |x - x_r|
        self._current: tuple[Plan, NDArray[np.intp], int] | None = None

    def working(self, x: list[float]) -> tuple[Plan, NDArray[np.intp], int]:
        """``(plan of the working set, its rows' indices among the phase's task rows, rows left out)`` at ``x``."""
        ref = self._ref
        if ref is not None and self._current is not None:
            d = math.dist(x, ref)
            gain = self._speed.drift_gain
            if gain is not None:
                if d <= self._limit:
                    return self._current
            elif self._speed.at(x) / self._gain + d <= self._limit:
                return self._current
        return self._recentre(x)

    def rows_at(self, x: list[float]) -> tuple[tuple[int, ...], float]:
        """The task rows (1) keeps at ``x`` as the reference state, and the threshold ``T``."""
        s = self._speed.at(x)
        threshold = 2.0 * s / self._gain
        cut = threshold * (1.0 + ROUNDING) + ROUNDING
        kept: list[int] = []
        nearest: tuple[float, int] | None = None
        for i, region, bound in zip(self.candidates, self._sets, self._bounds):
            margin = -region.value_and_gradient_list(x)[0] / bound
            if not margin >= cut:  # also a value that is not finite: kept, its row then names it
                kept.append(i)
            elif not self.always and (nearest is None or margin < nearest[0]):
                nearest = (margin, i)
        if not kept and not self.always and nearest is not None:  # one row, redundant: still a QP to solve
            kept.append(nearest[1])
        return tuple(sorted(self.always + kept)), threshold

    def _recentre(self, x: list[float]) -> tuple[Plan, NDArray[np.intp], int]:
        rows, threshold = self.rows_at(x)
        s = self._speed.at(x)
        gain = self._speed.drift_gain
        if gain is not None:  # (|A x_r| + ||A|| d + max |B u|) / lam + d <= T
            self._limit = (threshold - s / self._gain) / (1.0 + gain / self._gain)
        else:
            self._limit = threshold
        entry = self._cache.get(rows)
        if entry is None:
            if len(self._cache) >= CACHE_SIZE:
                self._cache.pop(next(iter(self._cache)))
            entry = (self._make(rows), np.array(rows, dtype=np.intp), self.n_rows - len(rows))
            self._cache[rows] = entry
        self._ref = list(x)
        self._current = entry
        return entry
