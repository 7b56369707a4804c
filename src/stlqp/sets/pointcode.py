"""A set's formula at one state as one compiled function, made once per set and equal to the float kernel.

Problem solved
--------------
A set's ``h`` and ``dh/dx`` at one state run its formula on Python floats
([`stlqp.core.kernel`][stlqp.core.kernel], ``FLOAT_OPS``): every operation is a call
of the kernel, and a set built of others (a soft maximum of facets, on some
coordinates, outside an obstacle) walks the whole chain each time. The
numerical searches of the planner (the depth of an intersection by SLSQP and
Nelder-Mead, [`stlqp.logic.depth`][stlqp.logic.depth]) ask the same few sets
thousands of times. [`point_kernel`][stlqp.sets.pointcode.point_kernel] writes
the formula once as straight-line Python (the kernel's generated code,
[`CodeOps`][stlqp.core.kernel.CodeOps]) and keeps the compiled function with the
set (a set is a frozen value), after the set was asked `COMPILE_AFTER` times
(a set asked once or twice, one of 1,000 obstacles, is not worth a compile).

The function gives the float kernel's numbers bit for bit: each operation is
the same Python float operation on the same operands in the same order. Where
the generated code's own shortcuts would not (``v + 0.0`` or ``v - 0.0`` written as ``v``,
which turns ``-0.0`` into ``0.0`` on floats; sums written as chains, which the
float kernel starts from ``0.0``), this module writes what the float kernel
computes (``sum((...), 0.0)``, the addition of a zero). A formula the
generated code cannot run (one that tests a value with ``if``, or calls
``math`` on it) keeps the float kernel.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, cast

from stlqp.core.kernel import CodeOps, Sym

__all__ = ["COMPILE_AFTER", "point_kernel"]

#: Evaluations at one state of a set before its formula is compiled (compiling a small formula costs
#: about as much as 30 evaluations on the float kernel).
COMPILE_AFTER = 24


def _is_zero(value: object) -> bool:
    return isinstance(value, (int, float)) and value == 0.0


class _FloatSym(Sym):
    """A generated value whose ``+ 0.0`` and ``- 0.0`` are written out, as floats compute them (``-0.0 + 0.0 = 0.0``)."""

    __slots__ = ()

    def __add__(self, other: object) -> Sym:
        return self._binary("+", other)

    def __radd__(self, other: object) -> Sym:
        return self._binary("+", other, True)

    def __sub__(self, other: object) -> Sym:  # v - (-0.0) is v + 0.0
        return self._binary("-", other)


class _FloatCode(CodeOps):
    """[`CodeOps`][stlqp.core.kernel.CodeOps] whose sums are the float kernel's (module docstring)."""

    sym_class = _FloatSym

    def _sum(self, texts: Sequence[str]) -> Any:
        """``sum(values, 0.0)`` as the float kernel's ``total`` and ``dot`` compute it."""
        if not texts:
            return 0.0
        return self.let(f"sum(({', '.join(texts)},), 0.0)")

    def total(self, values: Sequence[object]) -> Any:
        if not any(isinstance(v, Sym) for v in values):  # constants only: the float kernel's own sum
            return sum(cast(Sequence[Any], values), 0.0)
        return self._sum([self.text(v) for v in values])

    def dot(self, coefficients: Sequence[object], values: Sequence[object]) -> Any:
        terms: list[str] = []
        constants: list[Any] = []
        for c, v in zip(coefficients, values):
            if _is_zero(c) or _is_zero(v):
                continue
            if isinstance(c, Sym) or isinstance(v, Sym):
                terms.append(f"{self.text(c)} * {self.text(v)}")
            else:
                product = cast(Any, c) * v  # numbers: their product, as the float kernel forms it
                terms.append(self.text(product))
                constants.append(product)
        if terms and len(constants) == len(terms):  # constants only: the float kernel's number
            return sum(constants, 0.0)
        return self._sum(terms)


def _compile(region: Any) -> Callable[..., tuple[Any, list[Any]]] | None:
    """The set's formula as ``fn(x_0, ..., x_{n-1}) -> (h, [dh/dx_i])``, or ``None`` when it cannot be written."""
    dim = int(region.dim)
    names = [f"x{i}" for i in range(dim)]
    ops = _FloatCode(names)
    try:
        h, gradient = region.formula(ops, [ops.symbol(name) for name in names])
        ops.line(f"return {ops.text(h)}, [{', '.join(ops.text(g) for g in gradient)}]")
    except (TypeError, ValueError, ArithmeticError, AttributeError):  # a formula that tests or converts a value
        return None
    return ops.compile("point_formula", f"<formula of {type(region).__name__}>")


def point_kernel(region: Any) -> Callable[..., tuple[Any, list[Any]]] | None:
    """The compiled formula of ``region`` at one state (module docstring), or ``None`` while the float kernel
    is used: before the set's `COMPILE_AFTER`-th evaluation, for a set without a ``__dict__``, and for a
    formula the generated code cannot run. Kept with the set (not compared, hashed or pickled)."""
    state = getattr(region, "__dict__", None)
    if state is None:
        return None
    known = state.get("_kept_point_kernel")
    if known is not None:
        return known or None  # False: cannot be compiled
    calls = state.get("_kept_point_calls", 0) + 1
    if calls < COMPILE_AFTER:
        object.__setattr__(region, "_kept_point_calls", calls)
        return None
    fn = _compile(region)
    object.__setattr__(region, "_kept_point_kernel", fn if fn is not None else False)
    return fn
