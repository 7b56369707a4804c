"""Certified safety between samples: the inter-sample margin of the barrier rows.

A CBF row ``L_f h + L_g h v <= -lam h`` holds at the sample ``x_k`` only; the
input is then held for the control period ``T`` (zero-order hold) and the state
may cross the boundary before the next sample. Following Breeden, Garg and
Panagou, "Control barrier functions in sampled-data systems", IEEE L-CSS 6
(2022) 367-372 (a margin from Lipschitz bounds of the row over what the state
can reach in one period), every keep row is tightened to

    L_f h + L_g h v <= -lam h - nu,    nu = [(K M + G |A|) M T / 2 + G w_max + h_k / T - lam h_k]+,

for a linear model ``x' = A x + B u (+ w)``: over the ball ``B(x_k, R)``,
``R = M T``, that the state cannot leave within ``T``, ``M`` bounds
``|A x + B u + w|`` for every admissible ``u``; ``G`` bounds ``|dh/dx|`` and
``K`` the quadratic remainder ``h(x_k + d) - h(x_k) - dh/dx(x_k) . d <= K |d|^2 / 2``
(0 for an obstacle's outside, which is concave). Then
``h(x(t)) <= h_k + phi_k t + (K M + G |A|) M t^2 / 2 <= 0`` on the whole period,
``phi_k`` the row's ``L_f h + L_g h u`` at the sample; a sample deeper than
``G R`` needs no margin (``nu = 0``). The argument in full: ``docs/method.md``, "Certified safety
between samples". ``w_max`` bounds an additive disturbance ``|w| <= w_max``
(``disturbance`` below, 0 here; not yet offered in spec files).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from stlqp.control.highorder import HighOrderError
from stlqp.control.qp import InputPolytope
from stlqp.models.dynamics import ControlAffine
from stlqp.sets.base import Complement, Set, Tightened
from stlqp.sets.composed import OnCoordinates
from stlqp.sets.smooth import Ball, Ellipse, Halfspace
from stlqp.sets.smoothing import SoftL1Ball, SoftMax, SoftMaxAffine

__all__ = ["IntersampleError", "IntersampleMargin", "curvature_bounds", "gradient_bound", "input_speed"]


#: The margin where no bound exists at a state (its ball reaches a point where ``h`` is not twice
#: differentiable): finite, so that the QP data stay finite, and large enough that the row cannot be met.
UNCERTIFIED = 1e20


class IntersampleError(HighOrderError):
    """The inter-sample margin cannot be certified for this controller (one line: the row, if any, and why).

    A subclass of [`HighOrderError`][stlqp.control.highorder.HighOrderError] for a row (``label``), so that
    [`stlqp.pipeline.build`][stlqp.pipeline.build] reports it as a spec error naming the task; without a
    row (the model, the inputs) a plain ``ValueError`` message (the spec reader checks those first).
    """

    def __init__(self, message: str, label: str | None = None) -> None:
        if label is None:
            ValueError.__init__(self, message)
            self.label = ""
        else:
            super().__init__(label, f"the inter-sample margin (controller.intersample): {message}")


def gradient_bound(region: Set) -> float | None:
    """A bound ``G >= |dh/dx|`` valid everywhere, or ``None`` when the set's kind has none here.

    Balls, ellipses (``h = a_min (|(x - c)/a| - 1)``), half-spaces with unit normals and the soft
    maxima of ``stlqp.sets.smoothing`` (``docs/method.md``, "Non-smooth sets and smooth inner
    approximations": gradient norm at most that of the parts) have ``G = 1``.
    """
    if isinstance(region, (Ball, Ellipse, Halfspace, SoftMaxAffine, SoftL1Ball)):
        return 1.0
    if isinstance(region, (Complement, Tightened, OnCoordinates)):
        return gradient_bound(_inner(region))
    if isinstance(region, SoftMax):
        parts = [gradient_bound(p) for p in region.parts]
        return None if any(p is None for p in parts) else max(p for p in parts if p is not None)
    return None


def _inner(region: Complement | Tightened | OnCoordinates) -> Set:
    if isinstance(region, Complement):
        return region.inner
    if isinstance(region, Tightened):
        return region.base
    return region.inner


def curvature_bounds(
    region: Set, x: NDArray[np.float64], radius: float | NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
    """Bounds ``(lo, up)``, ``lo <= 0 <= up``, on the quadratic remainder of ``h`` at ``x`` within ``radius``.

    For every ``|d| <= radius``:
    ``lo |d|^2 / 2 <= h(x + d) - h(x) - dh/dx(x) . d <= up |d|^2 / 2``. ``x`` has shape ``(n,)`` or
    ``(N, n)`` (one pair per state); ``inf`` where no bound holds (a ball's centre, where ``h`` is not
    differentiable). ``None`` for a kind without bounds here. The bounds:

    * ball ``|y| - r``, ``y = x - c``: convex, so ``lo = 0``; ``sqrt(a^2 + b) <= a + b / (2a)`` gives
      ``|y + d| <= |y| + y.d/|y| + |d|^2 / (2 |y|)``: ``up = 1 / |y|`` (at ``x``, for every ``d``);
    * ellipse ``a_min (|D y| - 1)``, ``D = diag(1/a)``: the same with ``D y``, ``up = 1 / (a_min |D y|)``;
    * half-space: ``(0, 0)``;
    * soft maximum of unit-normal facets: convex with Hessian ``k (sum w_i a_i a_i' - abar abar') <= k I``:
      ``(0, k)``; the soft 1-ball, Hessian ``diag(k/n sech^2)``: ``(0, k/n)``;
    * soft maximum ``LSE_k(h_j)`` of parts with bounds ``(lo_j, up_j)`` and ``|grad h_j| <= G``: LSE is
      increasing and convex in the ``h_j``, with ``delta' Hess delta <= k max_j delta_j^2``, so
      ``lo = min_j lo_j`` and ``up = max_j up_j + k (G + max_j up_j radius / 2)^2``;
    * complement: ``(-up, -lo)`` of the set inside (an obstacle's outside is concave: ``up = 0``);
      tightening: unchanged; a set on some coordinates: those of the set inside (``|d_p| <= |d|``).
    """
    x = np.asarray(x, dtype=float)
    shape = x.shape[:-1]
    zero = np.zeros(shape)
    if isinstance(region, Ball):
        y = np.linalg.norm(x - region.center, axis=-1)
        return zero, np.where(y > 0.0, 1.0 / np.maximum(y, 1e-300), np.inf)
    if isinstance(region, Ellipse):
        scale = float(region.semi_axes.min())
        y = np.linalg.norm((x - region.center) / region.semi_axes, axis=-1) * scale
        return zero, np.where(y > 0.0, 1.0 / np.maximum(y, 1e-300), np.inf)
    if isinstance(region, Halfspace):
        return zero, zero
    if isinstance(region, SoftMaxAffine):
        return zero, np.full(shape, region.k)
    if isinstance(region, SoftL1Ball):
        return zero, np.full(shape, region.k / region.dim)
    if isinstance(region, Complement):
        inner = curvature_bounds(region.inner, x, radius)
        return None if inner is None else (-inner[1], -inner[0])
    if isinstance(region, Tightened):
        return curvature_bounds(region.base, x, radius)
    if isinstance(region, OnCoordinates):
        return curvature_bounds(region.inner, x[..., list(region.coordinates)], radius)
    if isinstance(region, SoftMax):
        G = gradient_bound(region)
        parts = [curvature_bounds(p, x, radius) for p in region.parts]
        if G is None or any(b is None for b in parts):
            return None
        lows = np.stack([np.broadcast_to(b[0], shape) for b in parts if b is not None])
        ups = np.stack([np.broadcast_to(b[1], shape) for b in parts if b is not None])
        top = ups.max(axis=0)
        return np.minimum(lows.min(axis=0), 0.0), top + region.k * (G + top * radius / 2.0) ** 2
    return None


def input_speed(system: ControlAffine, limits: InputPolytope) -> float:
    """An upper bound on ``max_{u in U} |B u|`` (``inf`` for unbounded inputs).

    ``sqrt(sum_i max_{u in U} (B u)_i^2)``: two linear programs per state coordinate; exact for
    a box and a diagonal ``B`` (attained at one vertex), at most ``sqrt(n)`` times too large otherwise.
    """
    assert system.linear is not None
    B = system.linear[1]
    if limits.A.shape[0] == 0:
        return math.inf if np.any(B) else 0.0
    from scipy.optimize import linprog  # here: SciPy's optimiser costs a second to import

    total = 0.0
    for row in B:
        if not np.any(row):
            continue
        largest = 0.0
        for sign in (1.0, -1.0):
            res = linprog(-sign * row, A_ub=limits.A, b_ub=limits.b, bounds=(None, None), method="highs")
            if res.status != 0:
                return math.inf
            largest = max(largest, -float(res.fun))
        total += largest**2
    return math.sqrt(total)


@dataclass(frozen=True)
class IntersampleMargin:
    """The inter-sample margins ``nu`` of a phase's keep rows (module docstring).

    Attributes
    ----------
    period : float
        The control period ``T`` the margins are for.
    rows : tuple of int
        The keep rows (indices among the task rows) that get a margin.
    regions : tuple of Set
        Their sets.
    gradient_bounds : tuple of float
        ``G`` per row.
    drift : ndarray
        ``A`` of the linear model ``x' = A x + B u``.
    drift_norm : float
        ``|A|_2``, the Lipschitz constant of ``f``.
    speed : float
        A bound on ``max_{u in U} |B u|`` ([`input_speed`][stlqp.control.intersample.input_speed]).
    cbf_gain : float
        ``lam`` of the CBF rows.
    disturbance : float
        ``w_max`` of an additive disturbance ``|w| <= w_max`` (0: none).
    """

    period: float
    rows: tuple[int, ...]
    regions: tuple[Set, ...]
    gradient_bounds: tuple[float, ...]
    drift: NDArray[np.float64]
    drift_norm: float
    speed: float
    cbf_gain: float
    disturbance: float = 0.0

    @classmethod
    def build(
        cls,
        period: float,
        labels: Sequence[str],
        regions: Sequence[Set],
        orders: Sequence[int],
        system: ControlAffine,
        limits: InputPolytope,
        cbf_gain: float,
        disturbance: float = 0.0,
    ) -> IntersampleMargin:
        """The margins of the keep rows ``regions`` (labels and relative degrees alongside).

        Raises
        ------
        IntersampleError
            For a nonlinear model, unbounded inputs, ``|A| period >= 1``, a row
            of relative degree 2, or a set with no certified curvature bound;
            the message names the row.
        """
        if system.linear is None:
            raise IntersampleError(
                f"the inter-sample margin needs a linear model (x' = A x + B u) for its "
                f"Lipschitz bounds, got {system.name}"
            )
        A = system.linear[0]
        drift_norm = float(np.linalg.norm(A, 2))
        if drift_norm * period >= 1.0:
            raise IntersampleError(
                f"the inter-sample margin needs |A| * dt < 1, got {drift_norm * period:g} must be below 1 "
                "(the bound on the distance travelled in one period)"
            )
        speed = input_speed(system, limits)
        if not math.isfinite(speed):
            raise IntersampleError(
                "the inter-sample margin needs bounded inputs (input_limits), "
                "the inputs here can move the state arbitrarily fast"
            )
        bounds = []
        for label, region, order in zip(labels, regions, orders):
            if order != 1:
                raise IntersampleError(
                    f"keep row {label!r} has relative degree {order}; the inter-sample "
                    "margin is certified for rows of relative degree 1 only",
                    label,
                )
            g = gradient_bound(region)
            probe = curvature_bounds(region, np.zeros(region.dim), 0.0)
            if g is None or probe is None:
                raise IntersampleError(
                    f"keep row {label!r}: no certified gradient and curvature bound for "
                    f"{region.describe()} (balls, ellipses, half-spaces, their complements and smoothed polytopes "
                    "have one)",
                    label,
                )
            bounds.append(g)
        return cls(
            float(period),
            tuple(range(len(regions))),
            tuple(regions),
            tuple(bounds),
            np.asarray(A, dtype=float),
            drift_norm,
            speed,
            float(cbf_gain),
            float(disturbance),
        )

    def travel(self, x: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(M, R)``: the speed bound on ``B(x, R)`` and ``R = M T``, for states ``x`` ``(n,)`` or ``(N, n)``.

        ``|x' | <= |A x_k| + |A| R + s + w_max`` on the ball; ``M`` solves ``M = |A x_k| + |A| M T + s + w_max``,
        so the state cannot reach the ball's boundary before ``T`` (``|x(t) - x_k| <= M t``).
        """
        drift = np.linalg.norm(np.asarray(x, dtype=float) @ self.drift.T, axis=-1)
        M = (drift + self.speed + self.disturbance) / (1.0 - self.drift_norm * self.period)
        return M, M * self.period

    def margins(self, x: NDArray[np.float64], h: NDArray[np.float64]) -> NDArray[np.float64]:
        """``nu`` per keep row at states ``x`` (``(n,)`` or ``(N, n)``) with row values ``h`` (``(p,)`` or ``(N, p)``).

        Returns an array of the shape of ``h``; ``UNCERTIFIED`` where no bound exists at that state (the
        row cannot be met: the fallback names it).
        """
        x = np.asarray(x, dtype=float)
        h = np.asarray(h, dtype=float)
        M, R = self.travel(x)
        out = np.zeros(h.shape)
        for j, (region, G) in enumerate(zip(self.regions, self.gradient_bounds)):
            near = h[..., j] > -G * R  # deeper than G R: h cannot reach 0 within the period
            if not np.any(near):
                continue
            bounds = curvature_bounds(region, x, R)
            assert bounds is not None  # checked in build
            growth = (np.maximum(bounds[1], 0.0) * M + G * self.drift_norm) * M  # the t^2/2 coefficient
            T, hj = self.period, h[..., j]
            # h(t) <= h_k + (phi_k + G w) t + growth t^2/2 <= 0 on (0, T] with phi_k <= -lam h_k - nu: the bound
            # nu >= growth t/2 + G w + h_k/t - lam h_k increases with t (h_k <= 0), so t = T is the worst
            nu = np.maximum(0.5 * growth * T + G * self.disturbance + hj / T - self.cbf_gain * hj, 0.0)
            out[..., j] = np.where(near, np.minimum(nu, UNCERTIFIED), 0.0)
        return out
