"""Certified safety between samples for keep rows of relative degree 2 (high-order CBF rows).

A keep row of relative degree 2 ([`stlqp.control.highorder`][stlqp.control.highorder]) is the
formulation's CBF row on ``psi1 = L_f h + sigma1 + lam1 h`` (``sigma1 = 0`` without a disturbance),

    L_f psi1 + L_g psi1 v <= -lam2 psi1,

written at the sample ``x_k`` only; the input is then held for the control period ``T``. Its
certificate (Xiao and Belta, CDC 2019, Thm. 4) needs ``psi1 <= 0`` at *every* time: then
``h' = L_f h + dh/dx w <= psi1 - lam1 h <= -lam1 h`` (``L_g h = 0``) and ``h`` cannot become positive.
As for relative degree 1 (Breeden, Garg and Panagou, "Control barrier functions in sampled-data
systems", IEEE L-CSS 6 (2022) 367-372), the row is tightened by a margin ``nu`` that bounds how much
the row's left side can change over the period:

1. **A box the state cannot leave within ``T``** ([`reach_box`][stlqp.control.intersample_ho.reach_box]):
   with ``E = f(B) + g(B) U + W`` an interval enclosure of the velocity over a box ``B`` (``U`` the
   input box, ``W`` the disturbance's), if ``x_k + [0, T] E`` lies strictly inside ``B`` then
   ``x(t) in x_k + [0, t] E`` on the whole period (the a priori enclosure of validated ODE solvers:
   Lohner 1987; Nedialkov, Jackson and Corliss, Appl. Math. Comput. 105 (1999), Sec. 3.1).
2. **The row's variation over the box**: interval enclosures of ``L_f psi1`` (with the robust term
   ``|dpsi1/dx|_* w_max``) and of ``L_g psi1`` on ``B``, the model's and the sets' formulas run on
   dual numbers over intervals ([`stlqp.core.interval`][stlqp.core.interval]), give
   ``e = max_B L_f psi1 - L_f psi1(x_k) + sum_c ubar_c max_B |L_g_c psi1 - L_g_c psi1(x_k)|``; along the
   period ``psi1' <= L_f psi1(x(t)) + L_g psi1(x(t)) u + |dpsi1/dx(x(t))|_* w_max <= phi_k + e``, with
   ``phi_k`` the row's left side at the sample.
3. **The margin**: ``psi1(t) <= psi1_k + (phi_k + e) t``; the row tightened to
   ``phi_k <= -lam2 psi1_k - nu`` with ``nu = [e + psi1_k / T - lam2 psi1_k]+`` gives
   ``psi1(t) <= psi1_k (1 - t / T) + (e - nu + psi1_k / T - lam2 psi1_k) t <= 0`` on ``(0, T]`` for
   ``psi1_k <= 0`` (``psi1_k / t`` grows with ``t``: ``t = T`` is the worst case). A sample with
   ``psi1_k > 0`` (outside the high-order safe set) gets ``nu = e``: ``psi1`` then decreases over the
   period as the row asks at the sample (``psi1(t) <= psi1_k (1 - lam2 t)``). Where the enclosure of ``psi1``
   itself on the box is ``<= 0``, ``psi1 <= 0`` holds on the period whatever the input, and ``nu = 0``.

The argument in full: ``docs/method.md``, "Certified safety between samples, relative degree 2".
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from stlqp.control.highorder import HighOrderGains
from stlqp.control.rows import high_order_row, lie_values
from stlqp.core.interval import INTERVAL_OPS, Interval
from stlqp.core.kernel import ARRAY_OPS
from stlqp.models.dynamics import ControlAffine
from stlqp.sets.base import Set

__all__ = ["BOX_TRIES", "HighOrderSampledMargin", "reach_box"]

#: Enlargements of the box of [`reach_box`][stlqp.control.intersample_ho.reach_box] before it gives up.
BOX_TRIES = 8
#: Relative and absolute widening of a candidate box, so that the next enclosure lies strictly inside it.
_WIDEN = 2.0
_ABS = 1e-9


def _ends(v: Any, shape: tuple[int, ...]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``(lo, hi)`` of an interval or a number, broadcast to ``shape``; NaN ends become infinite."""
    if isinstance(v, Interval):
        lo, hi = np.asarray(v.lo, dtype=float), np.asarray(v.hi, dtype=float)
    else:
        lo = hi = np.asarray(v, dtype=float)
    lo = np.where(np.isnan(lo), -np.inf, lo)
    hi = np.where(np.isnan(hi), np.inf, hi)
    return np.broadcast_to(lo, shape), np.broadcast_to(hi, shape)


def _velocity(
    system: ControlAffine,
    lo: NDArray[np.float64],
    hi: NDArray[np.float64],
    inputs: tuple[NDArray[np.float64], NDArray[np.float64]],
    disturbance: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """An enclosure ``(lo, hi)`` of ``f(x) + g(x) u + w`` over the boxes ``[lo, hi]`` (shape ``(..., n)``), ``u`` in
    the input box ``inputs`` and ``|w_i| <= disturbance_i``."""
    n, m = system.state_dim, system.input_dim
    shape = lo.shape[:-1]
    x = [Interval(lo[..., i], hi[..., i]) for i in range(n)]
    u = [Interval(inputs[0][c], inputs[1][c]) for c in range(m)]
    with np.errstate(all="ignore"):
        f, g = system.vector_field(INTERVAL_OPS, x)
        rows = []
        for i in range(n):
            value: Any = 0.0 if f is None else f[i]
            if g is None:
                value = value + u[i]
            else:
                for c in range(m):
                    value = value + g[i][c] * u[c]
            rows.append(_ends(value + Interval(-disturbance[i], disturbance[i]), shape))
    return np.stack([a for a, _ in rows], axis=-1), np.stack([b for _, b in rows], axis=-1)


def reach_box(
    system: ControlAffine,
    x: NDArray[np.float64],
    inputs: tuple[NDArray[np.float64], NDArray[np.float64]],
    disturbance: NDArray[np.float64],
    period: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
    """``(lo, hi, closed)``: a box that contains ``x(t)`` for every ``t`` in ``[0, period]`` from the sample ``x``.

    ``x`` has shape ``(n,)`` or ``(N, n)``; ``inputs`` is the input box ``(u_lo, u_hi)``, ``disturbance`` the
    bound of ``|w_i|`` per component. With ``E(B)`` the enclosure of the velocity over ``B``
    (``f(B) + g(B) U + W``), a box ``B`` with ``x + [0, T] E(B)`` strictly inside it proves that the state
    stays in ``x + [0, T] E(B)`` (module docstring, step 1: at a first exit time ``t*`` the state would lie
    in ``x + [0, t*] E(B)``, inside ``B``). The candidate starts at ``x`` widened by ``T E(x)`` and is
    enlarged ``BOX_TRIES`` times at most; ``closed`` is ``False`` where no box closed (then ``lo = -inf``,
    ``hi = inf``).
    """
    x = np.asarray(x, dtype=float)
    T = float(period)
    lo_out = np.full(x.shape, -np.inf)
    hi_out = np.full(x.shape, np.inf)
    closed = np.zeros(x.shape[:-1], dtype=bool)
    e_lo, e_hi = _velocity(system, x, x, inputs, disturbance)
    lo = x + _WIDEN * T * np.minimum(e_lo, 0.0) - _ABS * (1.0 + np.abs(x))
    hi = x + _WIDEN * T * np.maximum(e_hi, 0.0) + _ABS * (1.0 + np.abs(x))
    open_ = np.all(np.isfinite(lo) & np.isfinite(hi), axis=-1)
    for _ in range(BOX_TRIES):
        if not np.any(open_):
            break
        e_lo, e_hi = _velocity(
            system, np.where(open_[..., None], lo, x), np.where(open_[..., None], hi, x), inputs, disturbance
        )
        new_lo = x + T * np.minimum(e_lo, 0.0)
        new_hi = x + T * np.maximum(e_hi, 0.0)
        fits = open_ & np.all((new_lo > lo) & (new_hi < hi), axis=-1)
        lo_out = np.where(fits[..., None], new_lo, lo_out)
        hi_out = np.where(fits[..., None], new_hi, hi_out)
        closed |= fits
        open_ &= ~fits & np.all(np.isfinite(new_lo) & np.isfinite(new_hi), axis=-1)
        lo = np.where(open_[..., None], x + _WIDEN * (new_lo - x) - _ABS * (1.0 + np.abs(x)), lo)
        hi = np.where(open_[..., None], x + _WIDEN * (new_hi - x) + _ABS * (1.0 + np.abs(x)), hi)
    return lo_out, hi_out, closed


@dataclass(frozen=True)
class HighOrderSampledMargin:
    """The inter-sample margins ``nu`` of a phase's keep rows of relative degree 2 (module docstring).

    Attributes
    ----------
    period : float
        The control period ``T``.
    rows : tuple of int
        The rows (indices among the phase's keep rows) that get this margin.
    regions : tuple of Set
        Their sets.
    first_gain : float
        ``lam1`` of ``psi1``.
    cbf_gain : float
        ``lam2``, the gain of the CBF row on ``psi1``.
    inputs : (ndarray, ndarray)
        The input box ``(u_lo, u_hi)`` (the axis bounds of a box, ``-ubar, ubar`` of another polytope).
    disturbance : (float, str) or None
        ``(w_max, norm)`` of the robust rows (``None``: none; the rows are then the nominal ``psi1 = L_f h + lam1 h``).
    system : ControlAffine
        The model (its formulas run on intervals).
    """

    period: float
    rows: tuple[int, ...]
    regions: tuple[Set, ...]
    first_gain: float
    cbf_gain: float
    inputs: tuple[NDArray[np.float64], NDArray[np.float64]]
    disturbance: tuple[float, str] | None
    system: ControlAffine = field(repr=False)

    def _rows(
        self, lo: NDArray[np.float64], hi: NDArray[np.float64]
    ) -> tuple[list[tuple[Any, Any, list[Any]]], NDArray[np.bool_]]:
        """``(psi1, L_f psi1, L_g psi1)`` per row, enclosed over the boxes ``[lo, hi]`` (the robust row's ``L_f psi1``
        with ``|dpsi1/dx|_* w_max``), and per box and row whether ``L_g h`` is enclosed by ``{0}`` (the argument needs
        it: ``h' = L_f h + dh/dx w``). ``hi is lo``: the values at the states ``lo`` on plain arrays."""
        n, shape = self.system.state_dim, lo.shape[:-1]
        point = hi is lo  # the values at the samples themselves: plain arrays (the rows' own values)
        ops: Any = ARRAY_OPS if point else INTERVAL_OPS
        x = [lo[..., i] if point else Interval(lo[..., i], hi[..., i]) for i in range(n)]
        values = lie_values(ops, self.regions, self.system, x, [2] * len(self.regions), self.disturbance)
        bound, norm = self.disturbance if self.disturbance is not None else (0.0, "box")
        gains = HighOrderGains(self.first_gain)
        out = [high_order_row(ops, values, j, gains, bound, norm) for j in range(len(self.regions))]
        zero = np.ones(shape + (len(self.regions),), dtype=bool)
        for j, lg in enumerate(values.lg):
            for v in lg:
                a, b = _ends(v, shape)
                zero[..., j] &= (a == 0.0) & (b == 0.0)
        return out, zero

    def margins(self, x: NDArray[np.float64], psi: NDArray[np.float64]) -> NDArray[np.float64]:
        """``nu`` per row at the samples ``x`` (``(n,)`` or ``(N, n)``) with the rows' ``psi1`` (``(p,)`` or ``(N, p)``).

        ``inf`` where no bound is certified (no box closed, a non-finite enclosure).
        """
        x = np.asarray(x, dtype=float)
        psi = np.asarray(psi, dtype=float)
        shape = x.shape[:-1]
        w = 0.0 if self.disturbance is None else float(self.disturbance[0])
        lo, hi, closed = reach_box(self.system, x, self.inputs, np.full(x.shape[-1], w), self.period)
        safe_lo, safe_hi = np.where(closed[..., None], lo, x), np.where(closed[..., None], hi, x)
        with np.errstate(all="ignore"):
            over, zero = self._rows(safe_lo, safe_hi)
            at, _ = self._rows(x, x)
        ubar = np.maximum(np.abs(self.inputs[0]), np.abs(self.inputs[1]))
        out = np.zeros(psi.shape)
        T, lam2 = self.period, self.cbf_gain
        for j, ((psi_box, lf_box, lg_box), (_, lf_at, lg_at)) in enumerate(zip(over, at)):
            e = _ends(lf_box, shape)[1] - _ends(lf_at, shape)[0]
            for c, (a, b) in enumerate(zip(lg_box, lg_at)):
                (a_lo, a_hi), (b_lo, b_hi) = _ends(a, shape), _ends(b, shape)
                e = e + ubar[c] * np.maximum(a_hi - b_lo, b_hi - a_lo)
            p = psi[..., j]
            with np.errstate(all="ignore"):
                nu = np.where(p <= 0.0, np.maximum(e + p / T - lam2 * p, 0.0), np.maximum(e, 0.0))
                nu = np.where(_ends(psi_box, shape)[1] <= 0.0, 0.0, nu)  # psi1 <= 0 on the whole box: nothing to add
            out[..., j] = np.where(closed & zero[..., j] & np.isfinite(nu), nu, np.inf)
        return out

    @classmethod
    def build(
        cls,
        period: float,
        rows: Sequence[int],
        regions: Sequence[Set],
        system: ControlAffine,
        inputs: tuple[NDArray[np.float64], NDArray[np.float64]],
        first_gain: float,
        cbf_gain: float,
        disturbance: tuple[float, str] | None,
    ) -> HighOrderSampledMargin:
        """The margins of the keep rows ``rows`` (their sets ``regions``) of relative degree 2."""
        return cls(
            float(period),
            tuple(rows),
            tuple(regions),
            float(first_gain),
            float(cbf_gain),
            (np.asarray(inputs[0], dtype=float), np.asarray(inputs[1], dtype=float)),
            disturbance,
            system,
        )
