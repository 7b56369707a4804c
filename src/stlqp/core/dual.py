"""Derivatives of the kernel's formulas: dual numbers over any of its evaluators.

A row of relative degree 2 (``docs/method.md``, Relative degree 2) needs the
Lie derivatives of ``L_f h = dh/dx f(x)`` itself: ``L_f^2 h = d(L_f h)/dx f``
and ``L_g L_f h = d(L_f h)/dx g`` (Isidori, *Nonlinear Control Systems*,
1995, Sec. 4.1), that is the Hessian of ``h`` and the Jacobians of ``f`` and
``g``. Instead of a second formula per set and model,
[`DualOps`][stlqp.core.dual.DualOps] runs the existing formulas
([`stlqp.core.kernel`][stlqp.core.kernel]) on dual numbers ``(value,
tangent)`` whose tangent is the derivative with respect to the state
(forward-mode automatic differentiation: Griewank and Walther, *Evaluating
Derivatives*, 2nd ed., 2008, Ch. 3). The value and every tangent entry are
values of a *base* evaluator (floats, NumPy batches or a
[`CodeOps`][stlqp.core.kernel.CodeOps]), so one run gives the derivatives as
numbers, arrays or lines of generated code. Exact zeros are kept as the float
``0.0`` and skipped, so a linear model's constant Jacobian costs nothing.

Pieces the kernel cannot see into (a set or a model given only as Python
functions) are differentiated by central differences of their calls, with a
step ``1e-5 (1 + |x_i|)`` (truncation error of order ``1e-10`` times the
third derivative); models with a symbolic form are evaluated through it
instead (``inline_symbolic``), exactly.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, TypeGuard

__all__ = ["Dual", "DualOps", "FD_STEP"]

#: Relative step of the central differences of opaque functions: ``1e-5 (1 + |x_i|)``.
FD_STEP = 1e-5


def _zero(v: object) -> bool:
    return isinstance(v, (int, float)) and v == 0.0


def _one(v: object) -> bool:
    return isinstance(v, (int, float)) and v == 1.0


def add(a: Any, b: Any) -> Any:
    """``a + b`` with exact zeros skipped."""
    if _zero(a):
        return b
    if _zero(b):
        return a
    return a + b


def sub(a: Any, b: Any) -> Any:
    """``a - b`` with exact zeros skipped."""
    if _zero(b):
        return a
    if _zero(a):
        return -b
    return a - b


def mul(a: Any, b: Any) -> Any:
    """``a * b`` with exact zeros and ones skipped."""
    if _zero(a) or _zero(b):
        return 0.0
    if _one(a):
        return b
    if _one(b):
        return a
    return a * b


def div(a: Any, b: Any) -> Any:
    """``a / b``, exactly ``0.0`` when ``a`` is an exact zero."""
    return 0.0 if _zero(a) else a / b


class Dual:
    """A value and its derivative with respect to the ``n`` state coordinates.

    Attributes
    ----------
    value : float, ndarray or Sym
        A value of the base evaluator.
    tangent : tuple
        ``d value / d x_j`` for ``j = 0..n-1`` (base values, exact zeros as ``0.0``).
    """

    __slots__ = ("value", "tangent", "owner")

    def __init__(self, value: Any, tangent: Sequence[Any], owner: object) -> None:
        self.value = value
        self.tangent = tuple(tangent)
        self.owner = owner  # the DualOps that made it: duals of duals (nested evaluators) stay apart

    def _same(self, other: object) -> TypeGuard[Dual]:
        return isinstance(other, Dual) and other.owner is self.owner

    def _new(self, value: Any, tangent: Sequence[Any]) -> Dual:
        return Dual(value, tangent, self.owner)

    # --------------------------------------------------------- arithmetic
    def __add__(self, other: object) -> Dual:
        if self._same(other):
            return self._new(add(self.value, other.value), [add(a, b) for a, b in zip(self.tangent, other.tangent)])
        return self._new(add(self.value, other), self.tangent)

    __radd__ = __add__

    def __sub__(self, other: object) -> Dual:
        if self._same(other):
            return self._new(sub(self.value, other.value), [sub(a, b) for a, b in zip(self.tangent, other.tangent)])
        return self._new(sub(self.value, other), self.tangent)

    def __rsub__(self, other: object) -> Dual:
        return self._new(sub(other, self.value), [sub(0.0, a) for a in self.tangent])

    def __mul__(self, other: object) -> Dual:
        if self._same(other):
            tangent = [add(mul(self.value, b), mul(other.value, a)) for a, b in zip(self.tangent, other.tangent)]
            return self._new(mul(self.value, other.value), tangent)
        return self._new(mul(self.value, other), [mul(a, other) for a in self.tangent])

    __rmul__ = __mul__

    def __truediv__(self, other: object) -> Dual:
        if self._same(other):  # (a/b)' = (a' - (a/b) b') / b
            q = self.value / other.value
            return self._new(q, [div(sub(a, mul(q, b)), other.value) for a, b in zip(self.tangent, other.tangent)])
        return self._new(self.value / other, [div(a, other) for a in self.tangent])

    def __rtruediv__(self, other: object) -> Dual:
        q = other / self.value  # (c/b)' = -(c/b) b' / b
        factor = -q / self.value
        return self._new(q, [mul(factor, a) for a in self.tangent])

    def __pow__(self, exponent: object) -> Dual:
        if self._same(exponent) or not isinstance(exponent, (int, float)):
            raise TypeError("a dual number is raised only to a constant power")
        if exponent == 1:
            return self
        factor = exponent * self.value ** (exponent - 1)  # (a^p)' = p a^(p-1) a'
        return self._new(self.value**exponent, [mul(factor, a) for a in self.tangent])

    def __neg__(self) -> Dual:
        return self._new(-self.value, [sub(0.0, a) for a in self.tangent])

    # ------------------------------------------------ comparisons (values only)
    def __gt__(self, other: object) -> Any:
        return self.value > (other.value if self._same(other) else other)

    def __lt__(self, other: object) -> Any:
        return self.value < (other.value if self._same(other) else other)

    def __ge__(self, other: object) -> Any:
        return self.value >= (other.value if self._same(other) else other)

    def __le__(self, other: object) -> Any:
        return self.value <= (other.value if self._same(other) else other)

    def __bool__(self) -> bool:
        raise TypeError("a dual number has no truth value; compare it, or use ops.where")


def value_of(v: Any, owner: object = None) -> Any:
    """The base value of a dual number (of ``owner``, when given), or the constant itself."""
    return v.value if isinstance(v, Dual) and (owner is None or v.owner is owner) else v


def tangent_of(v: Any, n: int, owner: object = None) -> tuple[Any, ...]:
    """The tangent of a dual number (of ``owner``, when given), zeros for a constant."""
    return v.tangent if isinstance(v, Dual) and (owner is None or v.owner is owner) else (0.0,) * n


class DualOps:
    """The kernel's functions on [`Dual`][stlqp.core.dual.Dual] numbers over a base evaluator.

    Parameters
    ----------
    base : FloatOps, ArrayOps or CodeOps
        Computes the values and the tangent entries.
    n : int
        Number of state coordinates (the length of every tangent).
    """

    #: Models with a symbolic form are evaluated through it (exact derivatives).
    inline_symbolic = True

    def __init__(self, base: Any, n: int) -> None:
        self.base = base
        self.n = n
        self.name = f"dual[{base.name}]"

    def variables(self, values: Sequence[Any]) -> list[Dual]:
        """The state coordinates as dual numbers: ``x_j`` with tangent ``e_j``."""
        n = self.n
        return [Dual(v, [1.0 if j == i else 0.0 for j in range(n)], self) for i, v in enumerate(values)]

    def value(self, v: Any) -> Any:
        """The base value of one of this evaluator's dual numbers, or the constant itself."""
        return value_of(v, self)

    def tangent(self, v: Any) -> tuple[Any, ...]:
        """The tangent of one of this evaluator's dual numbers, zeros for a constant."""
        return tangent_of(v, self.n, self)

    def _mine(self, v: object) -> TypeGuard[Dual]:
        return isinstance(v, Dual) and v.owner is self

    def _dual(self, value: Any, tangent: Sequence[Any]) -> Dual:
        return Dual(value, tangent, self)

    def _chain(self, value: Any, derivative: Any, v: Dual) -> Dual:
        """``phi(v)`` with ``phi'(v) = derivative``."""
        return self._dual(value, [mul(derivative, a) for a in v.tangent])

    # ------------------------------------------------------------ functions
    def sqrt(self, v: Any) -> Any:
        if not self._mine(v):
            return self.base.sqrt(v)
        s = self.base.sqrt(v.value)
        # (sqrt a)' = a' / (2 sqrt a), taken as 0 where sqrt a = 0 (no derivative there)
        tangent = [0.0 if _zero(a) else a for a in v.tangent]
        live = [i for i, a in enumerate(tangent) if not _zero(a)]
        quotients = self.base.divide_or_zero([mul(0.5, tangent[i]) for i in live], s)
        for i, q in zip(live, quotients):
            tangent[i] = q
        return self._dual(s, tangent)

    def exp(self, v: Any) -> Any:
        if not self._mine(v):
            return self.base.exp(v)
        e = self.base.exp(v.value)
        return self._chain(e, e, v)

    def log(self, v: Any) -> Any:
        if not self._mine(v):
            return self.base.log(v)
        return self._dual(self.base.log(v.value), [div(a, v.value) for a in v.tangent])

    def log1p(self, v: Any) -> Any:
        if not self._mine(v):
            return self.base.log1p(v)
        return self._chain(self.base.log1p(v.value), 1.0 / (1.0 + v.value), v)

    def tanh(self, v: Any) -> Any:
        if not self._mine(v):
            return self.base.tanh(v)
        y = self.base.tanh(v.value)
        return self._chain(y, 1.0 - y * y, v)

    def atan(self, v: Any) -> Any:
        if not self._mine(v):
            return self.base.atan(v)
        return self._chain(self.base.atan(v.value), 1.0 / (1.0 + v.value * v.value), v)

    def sin(self, v: Any) -> Any:
        if not self._mine(v):
            return self.base.sin(v)
        return self._chain(self.base.sin(v.value), self.base.cos(v.value), v)

    def cos(self, v: Any) -> Any:
        if not self._mine(v):
            return self.base.cos(v)
        return self._chain(self.base.cos(v.value), -self.base.sin(v.value), v)

    def abs(self, v: Any) -> Any:
        if not self._mine(v):
            return self.base.abs(v)
        negative = v.value < 0.0
        tangent = [a if _zero(a) else self.base.where(negative, -a, a) for a in v.tangent]
        return self._dual(self.base.abs(v.value), tangent)

    def hypot(self, values: Sequence[Any]) -> Any:
        if not any(self._mine(v) for v in values):
            return self.base.hypot(values)
        vals = [self.value(v) for v in values]
        r = self.base.hypot(vals)
        # |v|' = sum_i v_i v_i' / |v|, taken as 0 at v = 0
        numerators = [self.base.dot(vals, [self.tangent(v)[j] for v in values]) for j in range(self.n)]
        live = [j for j, a in enumerate(numerators) if not _zero(a)]
        tangent: list[Any] = [0.0] * self.n
        for j, q in zip(live, self.base.divide_or_zero([numerators[j] for j in live], r)):
            tangent[j] = q
        return self._dual(r, tangent)

    def maximum(self, values: Sequence[Any]) -> Any:
        if not any(self._mine(v) for v in values):
            return self.base.maximum(values)
        if len(values) == 1:
            return values[0]
        best, tangent = self.value(values[0]), list(self.tangent(values[0]))
        for v in values[1:]:  # the derivative of the largest operand (the first of equals)
            larger = self.value(v) > best
            other = self.tangent(v)
            tangent = [a if _zero(a) and _zero(b) else self.base.where(larger, b, a) for a, b in zip(tangent, other)]
            best = self.base.where(larger, self.value(v), best)
        return self._dual(self.base.maximum([self.value(v) for v in values]), tangent)

    def total(self, values: Sequence[Any]) -> Any:
        if not any(self._mine(v) for v in values):
            return self.base.total(values)
        tangent = []
        for j in range(self.n):
            parts = [t for t in (self.tangent(v)[j] for v in values) if not _zero(t)]
            tangent.append(self.base.total(parts) if parts else 0.0)
        return self._dual(self.base.total([self.value(v) for v in values]), tangent)

    def dot(self, coefficients: Sequence[Any], values: Sequence[Any]) -> Any:
        duals = any(self._mine(v) for v in list(coefficients) + list(values))
        if not duals:
            return self.base.dot(coefficients, values)
        cv, vv = [self.value(c) for c in coefficients], [self.value(v) for v in values]
        ct = [self.tangent(c) for c in coefficients]
        vt = [self.tangent(v) for v in values]
        tangent = [
            add(self.base.dot(cv, [t[j] for t in vt]), self.base.dot(vv, [t[j] for t in ct])) for j in range(self.n)
        ]
        return self._dual(self.base.dot(cv, vv), tangent)

    def where(self, condition: Any, if_true: Any, if_false: Any) -> Any:
        condition = self.value(condition)
        if not (self._mine(if_true) or self._mine(if_false)):
            return self.base.where(condition, if_true, if_false)
        a, b = self.tangent(if_true), self.tangent(if_false)
        tangent = [0.0 if _zero(x) and _zero(y) else self.base.where(condition, x, y) for x, y in zip(a, b)]
        return self._dual(self.base.where(condition, self.value(if_true), self.value(if_false)), tangent)

    def divide_or_zero(self, values: Sequence[Any], denominator: Any) -> list[Any]:
        vals = [self.value(v) for v in values]
        d = self.value(denominator)
        quotients = self.base.divide_or_zero(vals, d)
        dt = self.tangent(denominator)
        out = []
        for v, q in zip(values, quotients):  # (a/d)' = (a' - (a/d) d') / d, zero where d <= 0
            numerators = [sub(a, mul(q, b)) for a, b in zip(self.tangent(v), dt)]
            live = [j for j, a in enumerate(numerators) if not _zero(a)]
            tangent: list[Any] = [0.0] * self.n
            for j, t in zip(live, self.base.divide_or_zero([numerators[j] for j in live], d)):
                tangent[j] = t
            out.append(self._dual(q, tangent))
        return out

    def call(self, fn: Callable[..., Any], *args: Any) -> Any:
        raise TypeError("an opaque function has no derivative here; use call_set or call_field")

    # ------------------------------------------ opaque pieces: central differences
    def _steps(self, x: Sequence[Any]) -> list[Any]:
        return [FD_STEP * (1.0 + self.base.abs(self.value(v))) for v in x]

    def _shifted(self, x: Sequence[Any], i: int, step: Any) -> list[Any]:
        return [self.value(v) + step if j == i else self.value(v) for j, v in enumerate(x)]

    def _compose(self, value: Any, partials: Sequence[Any], x: Sequence[Any]) -> Dual:
        """``value`` with derivative ``sum_i partials[i] dx_i/dx`` (the chain rule through the call's inputs)."""
        tangents = [self.tangent(v) for v in x]
        return self._dual(value, [self.base.dot(partials, [t[j] for t in tangents]) for j in range(self.n)])

    def call_set(self, region: Any, x: Sequence[Any]) -> tuple[Any, list[Any]]:
        """``h`` and ``dh/dx`` of an opaque set; the Hessian by central differences of its gradient."""
        base = self.base
        h, gradient = base.call_set(region, [self.value(v) for v in x])
        columns = []
        for i, step in enumerate(self._steps(x)):
            up = base.call_set(region, self._shifted(x, i, step))[1]
            down = base.call_set(region, self._shifted(x, i, -step))[1]
            columns.append([(a - b) / (2.0 * step) for a, b in zip(up, down)])
        hessian_rows = [[column[k] for column in columns] for k in range(len(gradient))]
        return self._compose(h, gradient, x), [self._compose(g, row, x) for g, row in zip(gradient, hessian_rows)]

    def call_field(
        self,
        floats: Callable[[list[float]], tuple[list[float], list[list[float]]]],
        drift: Callable[[Any], Any],
        input_matrix: Callable[[Any], Any],
        x: Sequence[Any],
        m: int,
    ) -> tuple[list[Any], list[list[Any]]]:
        """``f(x)`` and ``g(x)`` of a model given as functions; their Jacobians by central differences."""
        base = self.base
        f, g = base.call_field(floats, drift, input_matrix, [self.value(v) for v in x], m)
        df, dg = [], []
        for i, step in enumerate(self._steps(x)):
            f_up, g_up = base.call_field(floats, drift, input_matrix, self._shifted(x, i, step), m)
            f_down, g_down = base.call_field(floats, drift, input_matrix, self._shifted(x, i, -step), m)
            df.append([(a - b) / (2.0 * step) for a, b in zip(f_up, f_down)])
            dg.append([[(a - b) / (2.0 * step) for a, b in zip(ru, rd)] for ru, rd in zip(g_up, g_down)])
        n_in = len(x)
        f_dual = [self._compose(f[k], [df[i][k] for i in range(n_in)], x) for k in range(len(f))]
        g_dual = [
            [self._compose(g[k][c], [dg[i][k][c] for i in range(n_in)], x) for c in range(m)] for k in range(len(g))
        ]
        return f_dual, g_dual
