"""A set's formula as compiled functions, made once per set and equal to the kernel's evaluations.

Problem solved
--------------
A set's ``h`` and ``dh/dx`` run its formula on the kernel
([`stlqp.core.kernel`][stlqp.core.kernel]): ``FLOAT_OPS`` at one state, ``ARRAY_OPS``
on a batch. Every operation is a call of the kernel, and a set built of others
(a soft maximum of facets, on some coordinates, outside an obstacle) walks the
whole chain each time; on a batch, ``value`` also computes the gradient it
throws away. The planner asks the same few sets thousands of times: the
depth of an intersection by SLSQP and Nelder-Mead at one state
([`stlqp.logic.depth`][stlqp.logic.depth]), the bridge planner's grids and
segments on batches ([`stlqp.plan.gridsearch`][stlqp.plan.gridsearch]).
[`point_kernel`][stlqp.sets.pointcode.point_kernel] and
[`array_kernel`][stlqp.sets.pointcode.array_kernel] write the formula once as
straight-line Python (the kernel's generated code,
[`CodeOps`][stlqp.core.kernel.CodeOps]; on batches with NumPy's functions, as
``ARRAY_OPS`` calls them) and keep the compiled function with the set (a set
is a frozen value), after the set was asked `COMPILE_AFTER` times at one state
or `ARRAY_COMPILE_AFTER` times on batches (a set asked once or twice, one of
1,000 obstacles, is not worth a compile). For ``value`` on a batch only the
lines ``h`` depends on are kept.

The functions give the kernel's numbers bit for bit: each operation is the
same Python float (or NumPy) operation on the same operands in the same
order. Where the generated code's own shortcuts would not (``v + 0.0`` or
``v - 0.0`` written as ``v``, which turns ``-0.0`` into ``0.0``; sums written as
chains, which the kernels start from ``0.0``; constants folded with ``math``
where the array kernel calls NumPy), this module writes what the kernel
computes (``sum((...), 0.0)``, the addition of a zero, NumPy on a constant).
A formula the generated code cannot run (one that tests a value with ``if``,
or calls ``math`` on it) keeps the kernel.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Sequence
from typing import Any, cast

import numpy as np

from stlqp.core.kernel import ArrayOps, CodeOps, Sym

__all__ = ["ARRAY_COMPILE_AFTER", "COMPILE_AFTER", "array_kernel", "point_kernel"]

#: Evaluations at one state of a set before its formula is compiled (compiling a small formula costs
#: about as much as 30 evaluations on the float kernel).
COMPILE_AFTER = 24

#: Batches of a set before its formula is compiled for batches (a batch costs tens of evaluations).
ARRAY_COMPILE_AFTER = 4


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


class _ArrayCode(_FloatCode):
    """The array kernel's operations written out (``ArrayOps``: NumPy's functions, constants that stay
    floats), for batches of states; sums and zeros as the float kernel's, which ``ArrayOps`` shares."""

    def __init__(self, arguments: Sequence[str]) -> None:
        super().__init__(arguments)
        self.namespace.update(
            np=np,
            sqrt=np.sqrt,
            exp=np.exp,
            log=np.log,
            log1p=np.log1p,
            tanh=np.tanh,
            atan=np.arctan,
            sin=np.sin,
            cos=np.cos,
            _divide_or_zero=ArrayOps.divide_or_zero,
            _call_set=ArrayOps.call_set,
            _call_field=ArrayOps.call_field,
        )

    def text(self, value: object) -> str:
        if isinstance(value, np.floating) and not isinstance(value, Sym):
            return self.obj(value, "number")  # a NumPy scalar stays one, as in the array kernel
        return super().text(value)

    def _call1(self, fn: str, v: Any) -> Any:
        if not isinstance(v, Sym):
            return getattr(ArrayOps, fn)(v)  # a constant: the array kernel's NumPy function on it
        return self.let(f"{fn}({v.code})")

    def abs(self, v: Any) -> Any:
        return self.let(f"np.abs({v.code})") if isinstance(v, Sym) else ArrayOps.abs(v)

    def hypot(self, values: Sequence[object]) -> Any:
        if not any(isinstance(v, Sym) for v in values):
            return ArrayOps.hypot(cast(Sequence[Any], values))
        if len(values) == 1:
            return self.let(f"np.abs({self.text(values[0])})")
        out = self.let(f"np.hypot({self.text(values[0])}, {self.text(values[1])})")
        for v in values[2:]:
            out = self.let(f"np.hypot({out.code}, {self.text(v)})")
        return out

    def maximum(self, values: Sequence[object]) -> Any:
        if len(values) == 1:
            return values[0]
        if not any(isinstance(v, Sym) for v in values):
            return ArrayOps.maximum(cast(Sequence[Any], values))
        return self.let(f"np.maximum.reduce(np.broadcast_arrays({', '.join(self.text(v) for v in values)}))")

    def where(self, condition: object, if_true: object, if_false: object) -> Any:
        return self.let(f"np.where({self.text(condition)}, {self.text(if_true)}, {self.text(if_false)})")

    def divide_or_zero(self, values: Sequence[object], denominator: object) -> list[Any]:
        result = self.let(f"_divide_or_zero([{', '.join(self.text(v) for v in values)}], {self.text(denominator)})")
        return [self.item(result, i) for i in range(len(values))]

    def call_set(self, region: Any, x: Sequence[object]) -> tuple[Sym, list[Sym]]:
        result = self.let(f"_call_set({self.obj(region, 'set')}, [{', '.join(self.text(v) for v in x)}])")
        gradient = self.item(result, 1)
        return self.item(result, 0), [self.item(gradient, i) for i in range(len(x))]

    def call_field(self, floats, drift, input_matrix, x, m):  # noqa: ANN001 - see ArrayOps.call_field
        names = ", ".join(self.obj(fn, "fn") for fn in (floats, drift, input_matrix))
        result = self.let(f"_call_field({names}, [{', '.join(self.text(v) for v in x)}], {int(m)})")
        f, g = self.item(result, 0), self.item(result, 1)
        n = len(x)
        return [self.item(f, i) for i in range(n)], [[self.item(g, i, c) for c in range(m)] for i in range(n)]


_NAME = re.compile(r"\bt[0-9]+\b")


def _needed(lines: Sequence[str], result: str) -> list[str]:
    """The assignments of straight-line code that ``result`` depends on (the others are left out: the same
    operations on the same operands give the kept values, bit for bit)."""
    needed = set(_NAME.findall(result))
    kept: list[str] = []
    for line in reversed(lines):
        name, _, expression = line.strip().partition(" = ")
        if name in needed:
            kept.append(line)
            needed.update(_NAME.findall(expression))
    return kept[::-1]


def _compile(region: Any, ops: CodeOps | None = None, value_only: bool = False) -> Callable[..., Any] | None:
    """The set's formula as ``fn(x_0, ..., x_{n-1}) -> (h, [dh/dx_i])`` (``value_only``: ``-> h``) on the kernel of
    ``ops`` (default: floats), or ``None`` when it cannot be written."""
    dim = int(region.dim)
    names = [f"x{i}" for i in range(dim)]
    ops = _FloatCode(names) if ops is None else ops
    try:
        h, gradient = region.formula(ops, [ops.symbol(name) for name in names])
        result = ops.text(h) if value_only else f"{ops.text(h)}, [{', '.join(ops.text(g) for g in gradient)}]"
    except (TypeError, ValueError, ArithmeticError, AttributeError):  # a formula that tests or converts a value
        return None
    ops.lines = [*_needed(ops.lines, result), f"    return {result}"]
    return ops.compile("set_formula", f"<formula of {type(region).__name__}>")


def _kept(
    region: Any, key: str, after: int, make: Callable[[], Callable[..., Any] | None]
) -> Callable[..., Any] | None:
    """``make()`` kept with the set under ``key`` from its ``after``-th request on (``None`` before, and for a
    formula that cannot be written)."""
    state = getattr(region, "__dict__", None)
    if state is None:
        return None
    known = state.get("_kept_" + key)
    if known is not None:
        return known or None  # False: cannot be compiled
    calls = state.get("_kept_calls_" + key, 0) + 1
    if calls < after:
        object.__setattr__(region, "_kept_calls_" + key, calls)
        return None
    fn = make()
    object.__setattr__(region, "_kept_" + key, fn if fn is not None else False)
    return fn


def point_kernel(region: Any) -> Callable[..., tuple[Any, list[Any]]] | None:
    """The compiled formula of ``region`` at one state (module docstring), or ``None`` while the float kernel
    is used: before the set's `COMPILE_AFTER`-th evaluation, for a set without a ``__dict__``, and for a
    formula the generated code cannot run. Kept with the set (not compared, hashed or pickled)."""
    return _kept(region, "point_kernel", COMPILE_AFTER, lambda: _compile(region))


def array_kernel(region: Any, value_only: bool) -> Callable[..., Any] | None:
    """The compiled formula of ``region`` on batches, ``h`` and ``dh/dx`` or (``value_only``) ``h`` alone, equal
    to the array kernel's numbers (module docstring); ``None`` before the set's `ARRAY_COMPILE_AFTER`-th
    batch, and as `point_kernel` otherwise."""
    key = "array_value" if value_only else "array_kernel"
    names = [f"x{i}" for i in range(int(region.dim))]
    return _kept(region, key, ARRAY_COMPILE_AFTER, lambda: _compile(region, _ArrayCode(names), value_only))
