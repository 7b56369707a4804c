"""Certified safety between samples: the inter-sample margin of the barrier rows.

A CBF row ``L_f h + L_g h v <= -lam h`` holds at the sample ``x_k`` only; the
input is then held for the control period ``T`` (zero-order hold) and the state
may cross the boundary before the next sample. Following Breeden, Garg and
Panagou, "Control barrier functions in sampled-data systems", IEEE L-CSS 6
(2022) 367-372 (a margin from Lipschitz bounds of the row over what the state
can reach in one period), every keep row is tightened to

    L_f h + L_g h v <= -lam h - nu,    nu = [(K M + G L) M T / 2 + h_k / T - lam h_k]+,

for a control-affine model ``x' = f(x) + g(x) u (+ w)``: over the ball ``B(x_k, R)``,
``R = M T``, that the state cannot leave within ``T``, ``M`` bounds
``|f(x) + g(x) u + w|`` for every admissible ``u`` and ``L`` is a Lipschitz constant of
``f + g u`` there (``|A|`` for a linear model ``f = A x``, ``g = B``; for a nonlinear one from
interval enclosures of the Jacobians on a box around the sample,
[`stlqp.models.lipschitz`][stlqp.models.lipschitz]); ``G`` bounds ``|dh/dx|`` and
``K`` the quadratic remainder ``h(x_k + d) - h(x_k) - dh/dx(x_k) . d <= K |d|^2 / 2``
(0 for an obstacle's outside, which is concave). Then
``h(x(t)) <= h_k + phi_k t + (K M + G L) M t^2 / 2 <= 0`` on the whole period,
``phi_k`` the row's ``L_f h + L_g h u`` at the sample; a sample deeper than
``G R`` needs no margin (``nu = 0``). A bounded disturbance ``|w| <= w_max`` enters ``M``
(``disturbance``, a bound of ``|w|_2``), and its first-order term ``dh/dx(x_k) . w`` is covered by
the robust row's ``|dh/dx|_* w_max`` (``docs/method.md``, "Bounded disturbances"). The argument
in full: ``docs/method.md``, "Certified safety between samples".
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from stlqp.control.highorder import HighOrderError
from stlqp.control.intersample_ho import HighOrderSampledMargin
from stlqp.control.qp import InputPolytope
from stlqp.core.bounds import axis_bounds
from stlqp.core.interval import NotEnclosed
from stlqp.models.dynamics import ControlAffine
from stlqp.models.lipschitz import enclosable, lipschitz_bound
from stlqp.sets.base import Complement, Set, Tightened
from stlqp.sets.composed import OnCoordinates
from stlqp.sets.smooth import Ball, Ellipse, Halfspace
from stlqp.sets.smoothing import SoftL1Ball, SoftMax, SoftMaxAffine

__all__ = [
    "IntersampleError",
    "IntersampleMargin",
    "curvature_bounds",
    "gradient_bound",
    "input_speed",
    "input_magnitudes",
    "disturbance_norm_bound",
]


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


def input_magnitudes(limits: InputPolytope) -> NDArray[np.float64]:
    """``ubar``: ``ubar_c >= |u_c|`` for every ``u`` in ``U`` (``inf`` where ``U`` does not bound ``u_c``).

    A box's bounds directly ([`stlqp.core.bounds.axis_bounds`][stlqp.core.bounds.axis_bounds]); another
    polytope: two linear programs per input coordinate.
    """
    m = limits.input_dim
    if limits.A.shape[0] == 0:
        return np.full(m, math.inf)
    box = axis_bounds(limits.A, limits.b)
    if box is not None:
        return np.maximum(np.abs(box[0]), np.abs(box[1]))
    from scipy.optimize import linprog  # here: SciPy's optimiser costs a second to import

    out = np.zeros(m)
    for c in range(m):
        for sign in (1.0, -1.0):
            res = linprog(-sign * np.eye(m)[c], A_ub=limits.A, b_ub=limits.b, bounds=(None, None), method="highs")
            out[c] = max(out[c], -float(res.fun)) if res.status == 0 else math.inf
    return out


def disturbance_norm_bound(bound: float, norm: str, n: int) -> float:
    """A bound on ``|w|_2`` for ``|w| <= bound`` in ``norm``: ``sqrt(n) bound`` for the box, ``bound`` for the ball."""
    return float(bound) * (math.sqrt(n) if norm == "box" else 1.0)


#: Enlargements of the box on which the Lipschitz bound of a nonlinear model is taken (``IntersampleMargin.travel``).
BOX_TRIES = 6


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
    drift : ndarray or None
        ``A`` of a linear model ``x' = A x + B u``; ``None`` for a nonlinear one.
    drift_norm : float
        ``|A|_2``, the Lipschitz constant of ``f`` (linear model; 0 otherwise).
    speed : float
        A bound on ``max_{u in U} |B u|`` ([`input_speed`][stlqp.control.intersample.input_speed]; linear model).
    cbf_gain : float
        ``lam`` of the CBF rows.
    disturbance : float
        A bound on ``|w|_2`` of an additive disturbance (0: none); it enters the travel ``M``. Its
        first-order term ``dh/dx(x_k) . w`` is the robust row's own ``|dh/dx|_* w_max``
        ([`stlqp.models.disturbance.robust_term`][stlqp.models.disturbance.robust_term]).
    system : ControlAffine or None
        A nonlinear model (``None`` for a linear one): ``f``, ``g`` at the sample and the Lipschitz bound
        [`lipschitz_bound`][stlqp.models.lipschitz.lipschitz_bound] on a box around it.
    input_bound : ndarray or None
        ``ubar`` of [`input_magnitudes`][stlqp.control.intersample.input_magnitudes]: the nonlinear model's
        Lipschitz bound, and the bound of a row that has no certified margin at a state
        ([`tighten`][stlqp.control.intersample.IntersampleMargin.tighten]).
    second : HighOrderSampledMargin or None
        The margins of the keep rows of relative degree 2
        ([`stlqp.control.intersample_ho`][stlqp.control.intersample_ho]); ``rows``, ``regions`` and
        ``gradient_bounds`` are those of relative degree 1.
    """

    period: float
    rows: tuple[int, ...]
    regions: tuple[Set, ...]
    gradient_bounds: tuple[float, ...]
    drift: NDArray[np.float64] | None
    drift_norm: float
    speed: float
    cbf_gain: float
    disturbance: float = 0.0
    system: ControlAffine | None = field(default=None, repr=False)
    input_bound: NDArray[np.float64] | None = None
    second: HighOrderSampledMargin | None = None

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
        first_gain: float | None = None,
        robust: tuple[float, str] | None = None,
    ) -> IntersampleMargin:
        """The margins of the keep rows ``regions`` (labels and relative degrees alongside).

        ``disturbance`` bounds ``|w|_2`` ([`disturbance_norm_bound`][stlqp.control.intersample.disturbance_norm_bound]).
        Rows of relative degree 2 need ``first_gain`` (``lam1`` of their ``psi1``) and, for robust rows,
        ``robust = (w_max, norm)``; their margin is
        [`HighOrderSampledMargin`][stlqp.control.intersample_ho.HighOrderSampledMargin].

        Raises
        ------
        IntersampleError
            For unbounded inputs, ``|A| period >= 1`` (linear model, with rows of relative degree 1), a
            model whose Jacobians have no interval enclosure (given only as Python functions), a row of
            relative degree 2 without ``first_gain`` or whose set has no interval enclosure, or a set with no
            certified curvature bound; the message names the row.
        """
        nonlinear = system.linear is None
        first = [i for i, order in enumerate(orders) if order == 1]
        second = [i for i, order in enumerate(orders) if order != 1]
        ubar: NDArray[np.float64] | None
        if nonlinear or second:
            reason = enclosable(system)
            if reason is not None:
                raise IntersampleError(
                    f"the inter-sample margin needs bounds of the model's Jacobians on a box, and {system.name} "
                    f"has none: {reason}"
                )
        if nonlinear:
            A, drift_norm = None, 0.0
            ubar = input_magnitudes(limits)
            speed = math.inf if not np.all(np.isfinite(ubar)) else 0.0
        else:
            assert system.linear is not None
            A = np.asarray(system.linear[0], dtype=float)
            drift_norm = float(np.linalg.norm(A, 2))
            if first and drift_norm * period >= 1.0:
                raise IntersampleError(
                    f"the inter-sample margin needs |A| * dt < 1, got {drift_norm * period:g} must be below 1 "
                    "(the bound on the distance travelled in one period)"
                )
            ubar = input_magnitudes(limits) if limits.A.shape[0] else None
            speed = input_speed(system, limits)
        if not math.isfinite(speed):
            raise IntersampleError(
                "the inter-sample margin needs bounded inputs (input_limits), "
                "the inputs here can move the state arbitrarily fast"
            )
        bounds = []
        for i in first:
            label, region = labels[i], regions[i]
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
        high = None
        if second:
            high = _second_order(
                period,
                [labels[i] for i in second],
                second,
                [regions[i] for i in second],
                system,
                limits,
                cbf_gain,
                first_gain,
                robust,
            )
        return cls(
            float(period),
            tuple(first),
            tuple(regions[i] for i in first),
            tuple(bounds),
            A,
            drift_norm,
            speed,
            float(cbf_gain),
            float(disturbance),
            system if nonlinear else None,
            ubar,
            high,
        )

    def travel(self, x: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(M, R)``: the speed bound on ``B(x, R)`` and ``R = M T``, for states ``x`` ``(n,)`` or ``(N, n)``.

        ``M = inf`` where no bound is certified (a nonlinear model whose box could not be closed).
        """
        M, R, _ = self.travel_and_lipschitz(x)
        return M, R

    def travel_and_lipschitz(
        self, x: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """``(M, R, L)``: the speed bound ``M`` on ``B(x, R)``, ``R = M T``, and the Lipschitz constant ``L`` of
        ``f + g u`` (every ``u`` in ``U``) on that ball.

        Linear model: ``L = |A|``, ``|x'| <= |A x_k| + |A| R + s + |w|`` on the ball, and
        ``M = (|A x_k| + s + |w|) / (1 - |A| T)``. Nonlinear model: at the sample ``c_k = |f(x_k)| + s_k + |w|``
        with ``s_k = sqrt(sum_i (sum_c |g_ic(x_k)| ubar_c)^2) >= |g(x_k) u|``; on the box ``|x - x_k|_inf <= r``
        (which contains the ball of radius ``r``) ``L`` is
        [`lipschitz_bound`][stlqp.models.lipschitz.lipschitz_bound], so ``|x'| <= c_k + L |x - x_k|`` there and
        ``M = c_k / (1 - L T)``, ``R = M T``; valid when ``L T < 1`` and ``R <= r``. ``r`` starts at
        ``2 c_k T`` and is enlarged (to twice the ``R`` found) up to ``BOX_TRIES`` times. Either way the
        state cannot reach the sphere of radius ``R`` before ``T`` (its speed is below ``M`` inside), so
        ``|x(t) - x_k| <= M t`` on the period.
        """
        x = np.asarray(x, dtype=float)
        T, w = self.period, self.disturbance
        if self.system is None:
            assert self.drift is not None
            drift = np.linalg.norm(x @ self.drift.T, axis=-1)
            M = (drift + self.speed + w) / (1.0 - self.drift_norm * T)
            return M, M * T, np.full(np.shape(M), self.drift_norm)
        assert self.input_bound is not None
        system, ubar = self.system, self.input_bound
        with np.errstate(over="ignore", invalid="ignore"):
            f = system.drift(x)
            g = system.input_matrix(x)
            s = np.sqrt(np.sum((np.abs(g) @ ubar) ** 2, axis=-1))
            c = np.linalg.norm(f, axis=-1) + s + w
        c = np.where(np.isfinite(c), c, np.inf)
        r = np.maximum(2.0 * c * T, 1e-12)
        M = np.full(c.shape, np.inf)
        L = np.full(c.shape, np.inf)
        open_ = np.isfinite(c)
        for _ in range(BOX_TRIES):
            if not np.any(open_):
                break
            radius = np.where(open_, r, 0.0)[..., None]
            with np.errstate(over="ignore", invalid="ignore"):
                lip = np.asarray(lipschitz_bound(system, x - radius, x + radius, ubar), dtype=float)
                fits = open_ & (lip * T < 1.0)
                m_new = np.where(fits, c / np.where(fits, 1.0 - lip * T, 1.0), np.inf)
            closed = fits & (m_new * T <= r)
            M = np.where(closed, m_new, M)
            L = np.where(closed, lip, L)
            open_ = open_ & ~closed & fits
            r = np.where(open_, 2.0 * m_new * T, r)
        return M, M * T, L

    def margins(self, x: NDArray[np.float64], h: NDArray[np.float64]) -> NDArray[np.float64]:
        """``nu`` per keep row at states ``x`` (``(n,)`` or ``(N, n)``) with row values ``h`` (``(p,)`` or ``(N, p)``).

        Returns an array of the shape of ``h``; ``UNCERTIFIED`` where no bound exists at that state (the
        row cannot be met: the fallback names it).
        """
        x = np.asarray(x, dtype=float)
        h = np.asarray(h, dtype=float)
        out = np.zeros(h.shape)
        if self.second is not None:
            columns = list(self.second.rows)
            nu2 = self.second.margins(x, h[..., columns])
            out[..., columns] = np.where(np.isfinite(nu2), np.minimum(nu2, UNCERTIFIED), UNCERTIFIED)
        if not self.rows:
            return out
        M, R, L = self.travel_and_lipschitz(x)
        certified = np.isfinite(M)
        Rf = np.where(certified, R, 0.0)
        for j, region, G in zip(self.rows, self.regions, self.gradient_bounds):
            near = ~certified | (h[..., j] > -G * Rf)  # deeper than G R: h cannot reach 0 within the period
            if not np.any(near):
                continue
            bounds = curvature_bounds(region, x, Rf)
            assert bounds is not None  # checked in build
            with np.errstate(over="ignore", invalid="ignore"):
                Mf = np.where(certified, M, 0.0)
                growth = (np.maximum(bounds[1], 0.0) * Mf + G * np.where(certified, L, 0.0)) * Mf  # the t^2/2 term
                T, hj = self.period, h[..., j]
                # h(t) <= h_k + phi_k t + growth t^2/2 <= 0 on (0, T] with phi_k <= -lam h_k - nu: the bound
                # nu >= growth t/2 + h_k/t - lam h_k increases with t (h_k <= 0), so t = T is the worst
                nu = np.maximum(0.5 * growth * T + hj / T - self.cbf_gain * hj, 0.0)
                nu = np.where(certified & np.isfinite(nu), nu, UNCERTIFIED)
            out[..., j] = np.where(near, np.minimum(nu, UNCERTIFIED), 0.0)
        return out

    def tighten(
        self, x: NDArray[np.float64], h: NDArray[np.float64], A: NDArray[np.float64], b: NDArray[np.float64]
    ) -> None:
        """Subtract the margins from the keep rows' upper bounds ``b`` in place (``A`` their ``v`` columns).

        One state: ``x`` ``(n,)``, ``h`` and ``b`` ``(p,)``, ``A`` ``(p, m)``; a batch: ``x`` ``(N, n)``, ``h``
        ``(N, p)``, ``b`` ``(p, N)``, ``A`` ``(p, m, N)``. Where a row has no certified margin
        (``UNCERTIFIED``) its bound becomes ``-sum_c |A_c| ubar_c - 1``: below ``A v`` for every admissible
        ``v``, so the row cannot be met (the fallback names it), and the least-violation fallback
        decreases ``h`` as fast as the inputs allow. A bound of ``1e20`` instead would swamp the
        fallback's objective (its input came out as 0, leaving the state to the drift).
        """
        nu = self.margins(x, h)
        batch = np.ndim(x) == 2
        nu = nu.T if batch else nu
        bad = nu >= UNCERTIFIED
        b -= np.where(bad, 0.0, nu)
        if np.any(bad):
            ubar = self.input_bound
            assert ubar is not None  # bounded inputs: checked in build
            floor = -np.einsum("pm...,m->p...", np.abs(A), np.where(np.isfinite(ubar), ubar, 0.0)) - 1.0
            b[bad] = floor[bad]


def _second_order(
    period: float,
    labels: Sequence[str],
    rows: Sequence[int],
    regions: Sequence[Set],
    system: ControlAffine,
    limits: InputPolytope,
    cbf_gain: float,
    first_gain: float | None,
    robust: tuple[float, str] | None,
) -> HighOrderSampledMargin:
    """The margin of the keep rows of relative degree 2 (``IntersampleMargin.build``), after checking that each
    set has an interval enclosure and that the input set is bounded."""
    if first_gain is None:
        raise IntersampleError(
            f"keep row {labels[0]!r} has relative degree 2 and no gain lam1 was given for its psi1", labels[0]
        )
    box = axis_bounds(limits.A, limits.b) if limits.A.shape[0] else None
    if box is not None and np.all(np.isfinite(box[0])) and np.all(np.isfinite(box[1])):
        inputs = (np.asarray(box[0], dtype=float), np.asarray(box[1], dtype=float))
    else:
        ubar = input_magnitudes(limits)
        inputs = (-ubar, ubar)
    margin = HighOrderSampledMargin.build(period, rows, regions, system, inputs, first_gain, cbf_gain, robust)
    n = system.state_dim
    for j, label in enumerate(labels):
        probe = replace(margin, rows=(rows[j],), regions=(regions[j],))
        try:
            probe.margins(np.zeros(n), np.zeros(1))
        except NotEnclosed as exc:
            raise IntersampleError(
                f"keep row {label!r} (relative degree 2): {regions[j].describe()} has no interval enclosure ({exc})",
                label,
            ) from None
    return margin
