"""The task rows of a phase's QP, written once and evaluated three ways.

At a state ``x`` each task row needs its set's ``h`` and ``dh/dx``, the Lie
derivatives ``L_f h = dh/dx f(x)`` and ``L_g h = dh/dx g(x)`` (paper,
Section II-A) and then the formulation's rows. [`task_rows`][stlqp.control.rows.task_rows] computes
all of it with the operations of [`stlqp.core.kernel`][stlqp.core.kernel], from the sets'
and the model's own formulas and the formulation's [`rows`][stlqp.control.formulations.base.Formulation.rows]. From that
one definition come

* [`assemble_floats`][stlqp.control.rows.assemble_floats]: one state in plain floats (the reference; it names
  what is not finite);
* [`assemble_arrays`][stlqp.control.rows.assemble_arrays]: a batch of states in NumPy;
* [`compile_assemble`][stlqp.control.rows.compile_assemble]: the controller's hot path, one generated
  straight-line function per phase.

``tests/test_rows.py`` checks that the three agree. See ``docs/architecture.md``
(One row kernel).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from stlqp.control.fixedtime import FixedTimeGains
from stlqp.control.formulations import Formulation, RowEntries
from stlqp.control.highorder import HighOrderGains, composite, first_robust_term, robust_composite
from stlqp.control.objective import deep_reference
from stlqp.control.options import ControllerOptions
from stlqp.control.qp import QPLayout
from stlqp.core.dual import DualOps, tangent_of, value_of
from stlqp.core.kernel import ARRAY_OPS, FLOAT_OPS, CodeOps, Ops
from stlqp.models.disturbance import robust_term
from stlqp.models.dynamics import ControlAffine
from stlqp.sets.base import Set

__all__ = [
    "PhaseRows",
    "TaskValues",
    "task_values",
    "lie_values",
    "row_values",
    "robust_lie",
    "high_order_row",
    "task_rows",
    "assemble_floats",
    "assemble_arrays",
    "compile_assemble",
    "AssembleFn",
]

#: The generated function: ``(x as a list, A, bupper) -> the rows were finite``; compiled ``with_values``, it
#: takes a fourth buffer for the rows' ``h`` as the formulation sees them ([`row_values`][stlqp.control.rows.row_values]).
AssembleFn = Callable[..., bool]


@dataclass(frozen=True)
class PhaseRows:
    """What the task rows of one phase are made of (fixed for the phase).

    Attributes
    ----------
    sets : tuple of Set
        One per task row: the keep sets, then the reach targets.
    system : ControlAffine
    formulation : Formulation
    layout : QPLayout
        The formulation's layout of the phase's QP.
    gains : tuple of FixedTimeGains
        One per reach row.
    options : ControllerOptions
    orders : tuple of int
        Relative degree (1 or 2) per task row; empty: all 1.
    high_order : tuple of HighOrderGains or None
        Per task row, the gains of a row of relative degree 2 ([`stlqp.control.highorder`][stlqp.control.highorder]).
    """

    sets: tuple[Set, ...]
    system: ControlAffine
    formulation: Formulation
    layout: QPLayout
    gains: tuple[FixedTimeGains, ...]
    options: ControllerOptions
    orders: tuple[int, ...] = ()
    high_order: tuple[HighOrderGains | None, ...] = ()

    def order(self, i: int) -> int:
        """Relative degree of task row ``i``."""
        return self.orders[i] if self.orders else 1


@dataclass(frozen=True)
class TaskValues:
    """The kernel's values at a state: per task row ``h``, ``dh/dx``, ``L_f h``, ``L_g h``; the model's ``f``, ``g``.

    For rows of relative degree 2 also ``L_f^2 h`` (``lf2``) and ``L_g L_f h``
    (``lglf``); ``None`` for the other rows. With a disturbance bound
    ([`lie_values`][stlqp.control.rows.lie_values]' ``disturbance``), rows of relative degree 2 also
    have ``d(L_f h)/dx`` (``lf_slope``), ``sigma1`` (``sigma``,
    [`first_robust_term`][stlqp.control.highorder.first_robust_term]) and ``dsigma1/dx``
    (``sigma_slope``), for [`robust_composite`][stlqp.control.highorder.robust_composite].
    """

    h: list[Any]
    gradients: list[list[Any]]
    lf: list[Any]
    lg: list[list[Any]]
    f: list[Any] | None
    g: list[list[Any]] | None
    lf2: list[Any] = field(default_factory=list)
    lglf: list[list[Any] | None] = field(default_factory=list)
    lf_slope: list[list[Any] | None] = field(default_factory=list)
    sigma: list[Any] = field(default_factory=list)
    sigma_slope: list[list[Any] | None] = field(default_factory=list)

    def checked(self) -> list[Any]:
        """Every value whose finiteness the rows need: ``h``, ``dh/dx``, ``g``, the Lie derivatives."""
        out = list(self.h) + list(self.lf) + [v for grad in self.gradients for v in grad]
        out += [v for row in self.lg for v in row]
        if self.g is not None:
            out += [v for row in self.g for v in row]
        out += [v for v in self.lf2 if v is not None] + [v for row in self.lglf if row is not None for v in row]
        out += [v for v in self.sigma if v is not None]
        out += [v for rows in (self.lf_slope, self.sigma_slope) for row in rows if row is not None for v in row]
        return out


def _lie(ops: Ops, gradient: Sequence[Any], f: Sequence[Any] | None, g: Sequence[Sequence[Any]] | None, m: int):
    """``L_f h = dh/dx f`` and ``L_g h = dh/dx g`` column by column (``g = None``: the identity)."""
    lf = 0.0 if f is None else ops.dot(gradient, f)
    if g is None:
        return lf, list(gradient)
    return lf, [ops.dot(gradient, [row[c] for row in g]) for c in range(m)]


def task_values(ops: Ops, phase: PhaseRows, x: list[Any]) -> TaskValues:
    """``h``, ``dh/dx`` of every task set and the Lie derivatives at ``x`` (paper, Sec. II-A).

    [`lie_values`][stlqp.control.rows.lie_values] of the phase's sets.
    """
    o = phase.options
    disturbance = (o.disturbance_bound, o.disturbance_norm) if o.disturbance_bound > 0.0 else None
    return lie_values(ops, phase.sets, phase.system, x, [phase.order(i) for i in range(len(phase.sets))], disturbance)


def lie_values(
    ops: Ops,
    sets: Sequence[Set],
    system: ControlAffine,
    x: list[Any],
    orders: Sequence[int],
    disturbance: tuple[float, str] | None = None,
) -> TaskValues:
    """``h``, ``dh/dx`` and the Lie derivatives of ``sets`` at ``x``, to order 2 where ``orders`` asks.

    Sets of order 2 run their and the model's formulas on dual numbers
    ([`stlqp.core.dual`][stlqp.core.dual]): ``d(L_f h)/dx`` gives
    ``L_f^2 h = d(L_f h)/dx f`` and ``L_g L_f h = d(L_f h)/dx g`` (Isidori 1995, Sec. 4.1).
    With ``disturbance = (w_max, norm)`` they also give ``sigma1`` of the robust high-order row and
    its gradient: ``sigma1`` is a constant where the set bounds its gradient, else computed from the
    dual gradient, whose tangents are the rows of the Hessian of ``h``, so ``dsigma1/dx`` is a
    Hessian-vector product ([`first_robust_term`][stlqp.control.highorder.first_robust_term]).
    """
    m = system.input_dim
    second = [order == 2 for order in orders]
    if not any(second):
        f, g = system.vector_field(ops, x)
        pairs = [s.formula(ops, x) for s in sets]
        lies = [_lie(ops, gradient, f, g, m) for _, gradient in pairs]
        return TaskValues(
            [h for h, _ in pairs], [list(gr) for _, gr in pairs], [a for a, _ in lies], [b for _, b in lies], f, g
        )
    dual = DualOps(ops, len(x))
    xd = dual.variables(x)
    fd, gd = system.vector_field(dual, xd)
    f = None if fd is None else [value_of(v) for v in fd]
    g = None if gd is None else [[value_of(v) for v in row] for row in gd]
    h: list[Any] = []
    gradients: list[list[Any]] = []
    lf: list[Any] = []
    lg: list[list[Any]] = []
    lf2: list[Any] = []
    lglf: list[list[Any] | None] = []
    lf_slope: list[list[Any] | None] = []
    sigma: list[Any] = []
    sigma_slope: list[list[Any] | None] = []
    for region, is_second in zip(sets, second):
        if not is_second:
            value, gradient = region.formula(ops, x)
            a, b = _lie(ops, gradient, f, g, m)
            h.append(value)
            gradients.append(list(gradient))
            lf.append(a)
            lg.append(b)
            lf2.append(None)
            lglf.append(None)
            lf_slope.append(None)
            sigma.append(None)
            sigma_slope.append(None)
            continue
        value, gradient = region.formula(dual, xd)
        rate = 0.0 if fd is None else dual.dot(gradient, fd)  # L_f h as a dual number
        slope = tangent_of(rate, len(x))  # d(L_f h)/dx
        gradient_values = [value_of(v) for v in gradient]
        b = _lie(ops, gradient_values, None, g, m)[1]
        a = value_of(rate)  # L_f h: the value part of the dual number, not computed twice
        h.append(value_of(value))
        gradients.append(gradient_values)
        lf.append(a)
        lg.append(b)
        lf2.append(0.0 if f is None else ops.dot(slope, f))
        lglf.append(_lie(ops, slope, None, g, m)[1])
        if disturbance is None:
            continue
        term = first_robust_term(dual, region, gradient, *disturbance)
        lf_slope.append(list(slope))
        sigma.append(value_of(term))
        sigma_slope.append(list(tangent_of(term, len(x))))
    return TaskValues(h, gradients, lf, lg, f, g, lf2, lglf, lf_slope, sigma, sigma_slope)


def row_values(ops: Ops, phase: PhaseRows, values: TaskValues) -> tuple[list[Any], list[Any], list[list[Any]]]:
    """``(h, L_f h, L_g h)`` as the formulation sees them: composite functions for rows of relative degree 2.

    See [`stlqp.control.highorder.composite`][stlqp.control.highorder.composite]. With a disturbance bound
    (``options.disturbance_bound``, [`robust_lie`][stlqp.control.rows.robust_lie]) ``L_f h`` is the worst case
    over the disturbances.
    """
    o = phase.options
    if o.disturbance_bound > 0.0:
        values = robust_lie(ops, phase, values)
    if not values.lf2:
        return values.h, values.lf, values.lg
    h, lf, lg = list(values.h), list(values.lf), [list(row) for row in values.lg]
    for i, gains in enumerate(phase.high_order):
        if gains is not None and values.lglf[i] is not None:
            h[i], lf[i], lg[i] = high_order_row(ops, values, i, gains, o.disturbance_bound, o.disturbance_norm)
    return h, lf, lg


def high_order_row(
    ops: Ops, values: TaskValues, i: int, gains: HighOrderGains, bound: float = 0.0, norm: str = "box"
) -> tuple[Any, Any, list[Any]]:
    """``(psi1, L_f psi1, L_g psi1)`` of row ``i`` (relative degree 2) as the formulation sees them.

    [`composite`][stlqp.control.highorder.composite]; with ``bound > 0`` (``values`` from
    [`lie_values`][stlqp.control.rows.lie_values] with that disturbance) the robust row of
    [`robust_composite`][stlqp.control.highorder.robust_composite], whose ``L_f psi1`` includes
    ``|dpsi1/dx|_* w_max``.
    """
    lglf = values.lglf[i] or []
    if bound <= 0.0:
        return composite(values.h[i], values.lf[i], values.lg[i], values.lf2[i], lglf, gains)
    lf_slope, sigma_slope = values.lf_slope[i], values.sigma_slope[i]
    if lf_slope is None or sigma_slope is None:
        raise ValueError("the values of a robust high-order row need lie_values with the disturbance")
    m = len(values.lg[i])
    return robust_composite(
        ops,
        values.h[i],
        values.lf[i],
        values.gradients[i],
        lf_slope,
        values.sigma[i],
        sigma_slope,
        values.f,
        values.g,
        m,
        gains,
        bound,
        norm,
    )


def robust_lie(ops: Ops, phase: PhaseRows, values: TaskValues) -> TaskValues:
    """``values`` with ``L_f h + |dh/dx|_* w_max`` in place of ``L_f h`` (rows of relative degree 1).

    Along ``x' = f + g u + w``, ``|w| <= w_max``, every row's ``h' <= L_f h + |dh/dx|_* w_max + L_g h u``
    ([`stlqp.models.disturbance.robust_term`][stlqp.models.disturbance.robust_term]), so a CBF row written with it
    keeps its set for every disturbance (Jankovic, Automatica 2018, Sec. 3) and a PT-CLF row gives
    ``h' <= -a1 h^g1 - a2 h^g2`` (plus the slack term), hence the same settling bound (Polyakov 2012, Lemma 1).
    Rows of relative degree 2 are left to [`high_order_row`][stlqp.control.rows.high_order_row] (their
    ``sigma1`` enters ``psi1``, not ``L_f h``).
    """
    o = phase.options
    lf = [
        a if phase.order(i) != 1 else a + robust_term(ops, gradient, o.disturbance_bound, o.disturbance_norm)
        for i, (a, gradient) in enumerate(zip(values.lf, values.gradients))
    ]
    return replace(values, lf=lf)


def task_rows(ops: Ops, phase: PhaseRows, values: TaskValues) -> RowEntries:
    """The formulation's task rows from the kernel's values."""
    h, lf, lg = row_values(ops, phase, values)
    return phase.formulation.rows(ops, h, lf, lg, phase.layout, phase.gains, phase.options)


def _finite(values: Sequence[Any]) -> bool:
    return all(math.isfinite(v) for v in values)


def assemble_floats(
    phase: PhaseRows,
    x: list[float],
    A: NDArray[np.float64],
    bupper: NDArray[np.float64],
    row_h: NDArray[np.float64] | None = None,
    cost: NDArray[np.float64] | None = None,
) -> None:
    """Write the task rows at one state ``x`` (a list of floats) into ``A`` and ``bupper``.

    With ``row_h``, also each row's ``h`` as the formulation sees it (``psi1`` for a high-order
    CBF row, [`row_values`][stlqp.control.rows.row_values]); with ``cost`` and ``objective = "deep"``,
    ``-v_deep`` into its first ``m`` entries ([`stlqp.control.objective.deep_reference`][stlqp.control.objective.deep_reference]).

    Raises
    ------
    FloatingPointError
        Naming what is not finite: a set's gradient, ``g(x)``, or a value or Lie derivative.
    """
    values = task_values(FLOAT_OPS, phase, x)
    if not _finite([v for grad in values.gradients for v in grad]):
        raise FloatingPointError(f"non-finite gradient of a set at x = {x}")
    if values.g is not None and not _finite([v for row in values.g for v in row]):
        raise FloatingPointError(f"non-finite g(x) at x = {x}")
    if not _finite(values.checked()):
        raise FloatingPointError(f"non-finite set value or Lie derivative at x = {x}")
    h, lf, lg = row_values(FLOAT_OPS, phase, values)
    entries = phase.formulation.rows(FLOAT_OPS, h, lf, lg, phase.layout, phase.gains, phase.options)
    nv = phase.layout.n_var
    for i, c, value in entries.matrix:
        A[i, c] = value
    for i, value in entries.upper:
        bupper[nv + i] = value
    if row_h is not None:
        row_h[:] = h
    if cost is not None and phase.options.objective == "deep":
        o = phase.options
        cost[: len(lg[0]) if lg else 0] = [
            -v for v in deep_reference(FLOAT_OPS, h, lg, phase.layout.n_keep, o.deep_gain, o.deep_spread)
        ]


def assemble_arrays(
    phase: PhaseRows, X: NDArray[np.float64]
) -> tuple[TaskValues, NDArray[np.float64], NDArray[np.float64]]:
    """The task rows of every state of ``X`` (shape ``(N, n)``), batch axis last.

    Returns
    -------
    values : TaskValues
        The kernel's arrays (entries that do not depend on the state stay floats).
    A : ndarray, shape (n_task, n_var, N)
    b : ndarray, shape (n_task, N)
        Upper bounds of the task rows.
    """
    N = X.shape[0]
    values = task_values(ARRAY_OPS, phase, [X[:, i] for i in range(X.shape[1])])
    entries = task_rows(ARRAY_OPS, phase, values)
    layout = phase.layout
    A = np.zeros((layout.n_task_rows, layout.n_var, N))
    b = np.empty((layout.n_task_rows, N))
    for i, c, value in entries.matrix:
        A[i, c] = value
    for i, value in entries.upper:
        b[i] = value
    return values, A, b


def compile_assemble(phase: PhaseRows, with_values: bool = False, with_cost: bool = False) -> AssembleFn | None:
    """The phase's generated ``assemble(x, A, b) -> bool`` (its text is ``fn.source``).

    ``with_values``: a further argument ``row_h``, into which it also writes each row's ``h`` as
    the formulation sees it (for the inter-sample margin); ``with_cost`` (``objective = "deep"``):
    a last argument ``cost``, whose first ``m`` entries it sets to ``-v_deep``
    ([`stlqp.control.objective.deep_reference`][stlqp.control.objective.deep_reference]).

    The function writes the task rows at the state ``x`` (a list of floats)
    into the row buffer ``A`` and the upper bounds ``b`` and returns ``True``,
    or returns ``False`` (buffers unspecified) when a value, gradient or Lie
    derivative is not finite, so that the caller reruns [`assemble_floats`][stlqp.control.rows.assemble_floats]
    for the precise error. ``None`` when the phase is too large for Python's compiler.
    """
    n = phase.system.state_dim
    ops = CodeOps(("x", "A", "b") + (("row_h",) if with_values else ()) + (("cost",) if with_cost else ()))
    names = [f"x{i}" for i in range(n)]
    ops.line(f"{', '.join(names)}, = x")
    values = task_values(ops, phase, [ops.symbol(name) for name in names])
    symbols = [ops.text(v) for v in values.checked() if not isinstance(v, (int, float))]
    if symbols:
        ops.line(f"if not isfinite({ops.sum_text(symbols)}):")
        ops.line("    return False")
    h, lf, lg = row_values(ops, phase, values)
    entries = phase.formulation.rows(ops, h, lf, lg, phase.layout, phase.gains, phase.options)
    nv = phase.layout.n_var
    for i, c, value in entries.matrix:
        ops.line(f"A[{i}, {c}] = {ops.text(value)}")
    for i, value in entries.upper:
        ops.line(f"b[{nv + i}] = {ops.text(value)}")
    if with_values:
        for i, value in enumerate(h):
            ops.line(f"row_h[{i}] = {ops.text(value)}")
    if with_cost:
        o = phase.options
        v_deep = deep_reference(ops, h, lg, phase.layout.n_keep, o.deep_gain, o.deep_spread)
        for c, value in enumerate(v_deep):
            ops.line(f"cost[{c}] = {ops.text(-value)}")
    ops.line("return True")
    return ops.compile("assemble", "<stlqp.control.rows: phase rows>")
