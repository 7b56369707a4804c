"""Sound bounds of a model's Jacobians on a box of states: the Lipschitz constants of ``f + g u``.

The inter-sample margin ([`stlqp.control.intersample`][stlqp.control.intersample]) needs, on the
box ``[lo, hi]`` that a state cannot leave within one control period, a constant ``L`` with

    |(f(x) + g(x) u) - (f(y) + g(y) u)| <= L |x - y|    for all x, y in the box and all u in U.

By the mean-value inequality (the box is convex) ``L = sup_box |J_f + sum_c u_c J_{g_c}|_2`` serves,
``J_{g_c}`` the Jacobian of the ``c``-th column of ``g``. With entrywise magnitudes
``|J_f| <= F`` and ``|J_{g_c}| <= G_c`` on the box and ``|u_c| <= ubar_c`` on ``U``, every such matrix
is entrywise at most ``F + sum_c ubar_c G_c`` in magnitude, and the spectral norm is monotone on
nonnegative matrices (``|A|_2 <= || |A| ||_2 <= |B|_2`` for ``|A| <= B``: Horn and Johnson, *Matrix
Analysis*, 2nd ed., 2013, Thm. 8.1.18), so

    L = |F + sum_c ubar_c G_c|_2 .

``F`` and ``G_c`` come from the model's formula run on dual numbers over intervals
([`stlqp.core.dual.DualOps`][stlqp.core.dual.DualOps] over
[`stlqp.core.interval.IntervalOps`][stlqp.core.interval.IntervalOps]): linear models (constant
Jacobians), expression models (through their symbolic form) and models with a kernel ``formula``
(``paper_scenario1``). A model given only as Python functions has no enclosure
([`NotEnclosed`][stlqp.core.interval.NotEnclosed]).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from stlqp.core.dual import DualOps
from stlqp.core.interval import INTERVAL_OPS, Interval, NotEnclosed
from stlqp.models.dynamics import ControlAffine

__all__ = ["INFLATION", "jacobian_magnitudes", "lipschitz_bound", "enclosable"]

#: Relative inflation of the bounds, for the rounding of the interval endpoints (to nearest, not outward).
INFLATION = 1e-9


def _magnitude(v: Any, shape: tuple[int, ...]) -> NDArray[np.float64]:
    """``max |v|`` over an interval (or a number), broadcast to ``shape``; ``inf`` where it is not finite."""
    if isinstance(v, Interval):
        with np.errstate(invalid="ignore"):
            top = np.maximum(np.abs(np.asarray(v.lo, dtype=float)), np.abs(np.asarray(v.hi, dtype=float)))
        top = np.where(np.isnan(top), np.inf, top)
    else:
        top = np.abs(np.asarray(v, dtype=float))
    return np.broadcast_to(top, shape)


def jacobian_magnitudes(
    system: ControlAffine, lo: ArrayLike, hi: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``(F, G)``: ``F[..., i, j] >= |df_i/dx_j|`` and ``G[..., c, i, j] >= |dg_ic/dx_j|`` on the box ``[lo, hi]``.

    ``lo`` and ``hi`` have shape ``(n,)`` or ``(N, n)`` (one box per row). Raises
    [`NotEnclosed`][stlqp.core.interval.NotEnclosed] for a model the kernel cannot see into.
    """
    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    n, m = system.state_dim, system.input_dim
    shape = lo.shape[:-1]
    dual = DualOps(INTERVAL_OPS, n)
    x = dual.variables([Interval(lo[..., i], hi[..., i]) for i in range(n)])
    with np.errstate(over="ignore", invalid="ignore"):
        f, g = system.vector_field(dual, x)
    F = np.zeros(shape + (n, n))
    G = np.zeros(shape + (m, n, n))
    if f is not None:
        for i, fi in enumerate(f):
            for j, t in enumerate(dual.tangent(fi)):
                F[..., i, j] = _magnitude(t, shape)
    if g is not None:
        for i, row in enumerate(g):
            for c, gic in enumerate(row):
                for j, t in enumerate(dual.tangent(gic)):
                    G[..., c, i, j] = _magnitude(t, shape)
    return F * (1.0 + INFLATION), G * (1.0 + INFLATION)


def lipschitz_bound(system: ControlAffine, lo: ArrayLike, hi: ArrayLike, input_bound: ArrayLike) -> Any:
    """``L = |F + sum_c ubar_c G_c|_2`` on the box ``[lo, hi]`` (module docstring); a float or ``(N,)``.

    ``input_bound`` is ``ubar``, ``|u_c| <= ubar_c`` on the input set. ``inf`` where a bound is not finite.
    """
    F, G = jacobian_magnitudes(system, lo, hi)
    ubar = np.asarray(input_bound, dtype=float)
    total = F + np.einsum("c,...cij->...ij", ubar, G)
    finite = np.all(np.isfinite(total), axis=(-2, -1))
    norm = np.linalg.norm(np.where(finite[..., None, None], total, 0.0), ord=2, axis=(-2, -1))
    out = np.where(finite, norm * (1.0 + INFLATION), np.inf)
    return float(out) if out.ndim == 0 else out


def enclosable(system: ControlAffine) -> str | None:
    """``None`` when the model's Jacobians have interval enclosures, else the reason (one line)."""
    n = system.state_dim
    try:
        jacobian_magnitudes(system, np.full(n, -0.5), np.full(n, 0.5))
    except NotEnclosed as exc:
        return str(exc)
    return None
