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
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from stlqp.control.fixedtime import FixedTimeGains
from stlqp.control.formulations import Formulation, RowEntries
from stlqp.control.options import ControllerOptions
from stlqp.control.qp import QPLayout
from stlqp.core.kernel import ARRAY_OPS, FLOAT_OPS, CodeOps, Ops
from stlqp.models.dynamics import ControlAffine
from stlqp.sets.base import Set

__all__ = [
    "PhaseRows",
    "TaskValues",
    "task_rows",
    "assemble_floats",
    "assemble_arrays",
    "compile_assemble",
    "AssembleFn",
]

#: The generated function: ``(x as a list, A, bupper) -> the rows were finite``.
AssembleFn = Callable[[list, np.ndarray, np.ndarray], bool]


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
    """

    sets: tuple[Set, ...]
    system: ControlAffine
    formulation: Formulation
    layout: QPLayout
    gains: tuple[FixedTimeGains, ...]
    options: ControllerOptions


@dataclass(frozen=True)
class TaskValues:
    """The kernel's values at a state: per task row ``h``, ``dh/dx``, ``L_f h``, ``L_g h``; the model's ``f``, ``g``."""

    h: list[Any]
    gradients: list[list[Any]]
    lf: list[Any]
    lg: list[list[Any]]
    f: list[Any] | None
    g: list[list[Any]] | None


def task_values(ops: Ops, phase: PhaseRows, x: list[Any]) -> TaskValues:
    """``h``, ``dh/dx`` of every task set and the Lie derivatives at ``x`` (paper, Sec. II-A)."""
    pairs = [s.formula(ops, x) for s in phase.sets]
    h = [value for value, _ in pairs]
    gradients = [list(gradient) for _, gradient in pairs]
    m = phase.system.input_dim
    f, g = phase.system.vector_field(ops, x)
    lf = [0.0 if f is None else ops.dot(gradient, f) for gradient in gradients]  # L_f h = dh/dx f
    if g is None:  # g = I: L_g h = dh/dx
        lg = [list(gradient) for gradient in gradients]
    else:  # L_g h = dh/dx g, column by column
        lg = [[ops.dot(gradient, [row[c] for row in g]) for c in range(m)] for gradient in gradients]
    return TaskValues(h, gradients, lf, lg, f, g)


def task_rows(ops: Ops, phase: PhaseRows, values: TaskValues) -> RowEntries:
    """The formulation's task rows from the kernel's values."""
    return phase.formulation.rows(ops, values.h, values.lf, values.lg, phase.layout, phase.gains, phase.options)


def _finite(values: Sequence[Any]) -> bool:
    return all(math.isfinite(v) for v in values)


def assemble_floats(phase: PhaseRows, x: list[float], A: NDArray[np.float64], bupper: NDArray[np.float64]) -> None:
    """Write the task rows at one state ``x`` (a list of floats) into ``A`` and ``bupper``.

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
    if not _finite(values.h + values.lf + [v for row in values.lg for v in row]):
        raise FloatingPointError(f"non-finite set value or Lie derivative at x = {x}")
    entries = task_rows(FLOAT_OPS, phase, values)
    nv = phase.layout.n_var
    for i, c, value in entries.matrix:
        A[i, c] = value
    for i, value in entries.upper:
        bupper[nv + i] = value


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


def compile_assemble(phase: PhaseRows) -> AssembleFn | None:
    """The phase's generated ``assemble(x, A, b) -> bool`` (its text is ``fn.source``).

    The function writes the task rows at the state ``x`` (a list of floats)
    into the row buffer ``A`` and the upper bounds ``b`` and returns ``True``,
    or returns ``False`` (buffers unspecified) when a value, gradient or Lie
    derivative is not finite, so that the caller reruns [`assemble_floats`][stlqp.control.rows.assemble_floats]
    for the precise error. ``None`` when the phase is too large for Python's compiler.
    """
    n = phase.system.state_dim
    ops = CodeOps(("x", "A", "b"))
    names = [f"x{i}" for i in range(n)]
    ops.line(f"{', '.join(names)}, = x")
    values = task_values(ops, phase, [ops.symbol(name) for name in names])
    checked = values.h + values.lf + [v for g in values.gradients for v in g] + [v for row in values.lg for v in row]
    symbols = [ops.text(v) for v in checked if not isinstance(v, (int, float))]
    if symbols:
        ops.line(f"if not isfinite({ops.sum_text(symbols)}):")
        ops.line("    return False")
    entries = task_rows(ops, phase, values)
    nv = phase.layout.n_var
    for i, c, value in entries.matrix:
        ops.line(f"A[{i}, {c}] = {ops.text(value)}")
    for i, value in entries.upper:
        ops.line(f"b[{nv + i}] = {ops.text(value)}")
    ops.line("return True")
    return ops.compile("assemble", "<stlqp.control.rows: phase rows>")
