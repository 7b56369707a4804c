"""Certified safety between samples: the inter-sample margin of the barrier rows.

A CBF row ``L_f h + L_g h v <= -lam h`` holds at the sample ``x_k`` only; the
input is then held for the control period ``T`` (zero-order hold) and the state
may cross the boundary before the next sample. Following Breeden, Garg and
Panagou, "Control barrier functions in sampled-data systems", IEEE L-CSS 6
(2022) 367-372 (a margin from Lipschitz bounds of the row over what the state
can reach in one period), every keep row is tightened to

    L_f h + L_g h v <= -lam h - nu,    nu = L_phi M T / 2,

where, over the ball ``B(x_k, R)``, ``R = M T``, that the state cannot leave
within ``T``: ``M`` bounds ``|f(x) + g(x) u|`` for every admissible ``u`` and
``L_phi = K M + G |A|`` bounds the Lipschitz constant of
``phi(x) = dh/dx (f + g u)`` (``K`` a bound on the Hessian of ``h``, ``G`` on its
gradient, ``|A|`` the Lipschitz constant of ``f`` for a linear model
``f = A x``, ``g = B``). Then ``h(x(t)) <= (1 - lam t) h(x_k) <= 0`` on the
whole period (``lam T <= 1``); a sample deeper than ``G R`` needs no margin
(``nu = 0``). The argument in full: ``docs/method.md``, "Certified safety
between samples". A disturbance bound ``w_max`` enters ``M`` and adds
``G w_max`` to ``nu`` (``disturbance`` below; not yet offered in spec files).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linprog

from stlqp.control.qp import InputPolytope
from stlqp.models.dynamics import ControlAffine
from stlqp.sets.base import Complement, Set, Tightened
from stlqp.sets.composed import OnCoordinates
from stlqp.sets.smooth import Ball, Ellipse, Halfspace
from stlqp.sets.smoothing import SoftL1Ball, SoftMax, SoftMaxAffine

__all__ = ["IntersampleError", "IntersampleMargin", "hessian_bound", "gradient_bound", "input_speed"]


#: The margin where no bound exists at a state (its ball reaches a point where ``h`` is not twice
#: differentiable): finite, so that the QP data stay finite, and large enough that the row cannot be met.
UNCERTIFIED = 1e20


class IntersampleError(ValueError):
    """The inter-sample margin cannot be certified for this controller (one line: the row and why)."""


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


def hessian_bound(
    region: Set, x: NDArray[np.float64], radius: float | NDArray[np.float64]
) -> NDArray[np.float64] | None:
    """A bound ``K >= |d^2h/dx^2|`` (spectral norm) on the ball ``B(x, radius)``; ``None`` for an unknown kind.

    ``x`` has shape ``(n,)`` or ``(N, n)`` (then one bound per state); ``inf`` where the ball reaches a
    point where ``h`` is not twice differentiable (a ball's centre). The bounds:

    * ball ``|x - c| - r``: Hessian ``(I - n n') / |x - c|``, so ``1 / (|x - c| - radius)``;
    * ellipse ``a_min |D (x - c)| - a_min``, ``D = diag(1/a)``: ``a_min |D|^2 / |y| = 1 / (a_min |y|)``
      with ``|y| >= |D (x - c)| - radius / a_min``;
    * half-space: 0;
    * soft maximum of unit-normal facets ``(1/k) log sum exp(k z_i)``: ``k (sum w_i a_i a_i' - abar abar')``,
      positive semidefinite with trace at most ``k``: ``k``; the soft 1-ball: ``diag(k/n sech^2)``, ``k/n``;
    * soft maximum of parts: ``sum_j w_j H_j + k (sum_j w_j g_j g_j' - gbar gbar')``, so
      ``max_j K_j + k max_j G_j^2``;
    * complement, tightening, a set on some coordinates: those of the set inside (a coordinate
      projection maps the ball into a ball of the same radius).
    """
    x = np.asarray(x, dtype=float)
    if isinstance(region, Ball):
        d = np.linalg.norm(x - region.center, axis=-1) - radius
        return np.where(d > 0.0, 1.0 / np.maximum(d, 1e-300), np.inf)
    if isinstance(region, Ellipse):
        scale = float(region.semi_axes.min())
        y = np.linalg.norm((x - region.center) / region.semi_axes, axis=-1) * scale - radius
        return np.where(y > 0.0, 1.0 / np.maximum(y, 1e-300), np.inf)
    shape = x.shape[:-1]
    if isinstance(region, Halfspace):
        return np.zeros(shape)
    if isinstance(region, SoftMaxAffine):
        return np.full(shape, region.k)
    if isinstance(region, SoftL1Ball):
        return np.full(shape, region.k / region.dim)
    if isinstance(region, (Complement, Tightened)):
        return hessian_bound(_inner(region), x, radius)
    if isinstance(region, OnCoordinates):
        return hessian_bound(region.inner, x[..., list(region.coordinates)], radius)
    if isinstance(region, SoftMax):
        gradients = [gradient_bound(p) for p in region.parts]
        hessians = [hessian_bound(p, x, radius) for p in region.parts]
        if any(g is None for g in gradients) or any(k is None for k in hessians):
            return None
        top = np.max(np.stack([np.asarray(k, dtype=float) * np.ones(shape) for k in hessians if k is not None]), axis=0)
        return top + region.k * max(g for g in gradients if g is not None) ** 2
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
            For a nonlinear model, unbounded inputs, ``cbf_gain * period > 1``,
            ``|A| period >= 1``, a row of relative degree 2, or a set with no
            certified curvature bound; the message names the row.
        """
        if system.linear is None:
            raise IntersampleError(
                f"controller.sample_period: the inter-sample margin needs a linear model (x' = A x + B u) for its "
                f"Lipschitz bounds, got {system.name}"
            )
        if cbf_gain * period > 1.0:
            raise IntersampleError(
                f"controller.sample_period: cbf_gain * sample_period = {cbf_gain * period:g} must be at most 1 "
                "(the decay 1 - lam t of h between samples must stay positive)"
            )
        A = system.linear[0]
        drift_norm = float(np.linalg.norm(A, 2))
        if drift_norm * period >= 1.0:
            raise IntersampleError(
                f"controller.sample_period: |A| * sample_period = {drift_norm * period:g} must be below 1 "
                "(the bound on the distance travelled in one period)"
            )
        speed = input_speed(system, limits)
        if not math.isfinite(speed):
            raise IntersampleError(
                "controller.sample_period: the inter-sample margin needs bounded inputs (input_limits), "
                "the inputs here can move the state arbitrarily fast"
            )
        bounds = []
        for label, region, order in zip(labels, regions, orders):
            if order != 1:
                raise IntersampleError(
                    f"controller.sample_period: keep row {label!r} has relative degree {order}; the inter-sample "
                    "margin is certified for rows of relative degree 1 only"
                )
            g = gradient_bound(region)
            probe = hessian_bound(region, np.zeros(region.dim), 0.0)
            if g is None or probe is None:
                raise IntersampleError(
                    f"controller.sample_period: keep row {label!r}: no certified gradient and curvature bound for "
                    f"{region.describe()} (balls, ellipses, half-spaces, their complements and smoothed polytopes "
                    "have one)"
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
            K = hessian_bound(region, x, R)
            assert K is not None  # checked in build
            lipschitz = K * M + G * self.drift_norm
            nu = 0.5 * lipschitz * M * self.period + G * self.disturbance
            out[..., j] = np.where(near, np.minimum(nu, UNCERTIFIED), 0.0)
        return out
