"""The row kernel's set formulas on SymPy expressions, and exact relative degrees.

A set's ``formula(ops, x)`` ([`stlqp.core.kernel`][stlqp.core.kernel]) run with
[`SympyOps`][stlqp.core.symbolic.SympyOps] on the state's symbols gives ``h`` as a SymPy expression;
with the model's ``f`` and ``g`` as SymPy matrices, the Lie derivatives
``L_f h = dh/dx f`` and ``L_g h = dh/dx g`` are exact, and so is the relative
degree: the smallest ``r`` with ``L_g L_f^(r-1) h`` not identically zero
(Isidori, *Nonlinear Control Systems*, 1995, Sec. 4.1). Only
[`stlqp.control.reldeg`][stlqp.control.reldeg] uses this module (SymPy is imported on first use).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

__all__ = ["NotSymbolic", "SympyOps", "symbolic_model", "lie_relative_degree"]


class NotSymbolic(Exception):
    """A set or model without a symbolic form (a user's own Python set, a model given as functions)."""


class SympyOps:
    """The kernel's functions on SymPy expressions (``where`` as ``Piecewise``, ``maximum`` as ``Max``)."""

    name = "sympy"

    def __init__(self) -> None:
        import sympy

        self.sp = sympy

    def sqrt(self, v: Any) -> Any:
        return self.sp.sqrt(v)

    def exp(self, v: Any) -> Any:
        return self.sp.exp(v)

    def log(self, v: Any) -> Any:
        return self.sp.log(v)

    def log1p(self, v: Any) -> Any:
        return self.sp.log(1 + v)

    def tanh(self, v: Any) -> Any:
        return self.sp.tanh(v)

    def atan(self, v: Any) -> Any:
        return self.sp.atan(v)

    def abs(self, v: Any) -> Any:
        return self.sp.Abs(v)

    def hypot(self, values: Sequence[Any]) -> Any:
        return self.sp.sqrt(sum((v**2 for v in values), self.sp.Integer(0)))

    def maximum(self, values: Sequence[Any]) -> Any:
        # SymPy's Max differentiates into Heaviside terms whose zero tests do not finish
        # (a soft maximum's shift); such sets are tested on sampled states instead
        raise NotSymbolic("a maximum has no tractable symbolic derivative")

    def total(self, values: Sequence[Any]) -> Any:
        return sum(values, self.sp.Integer(0))

    def dot(self, coefficients: Sequence[Any], values: Sequence[Any]) -> Any:
        return sum((c * v for c, v in zip(coefficients, values)), self.sp.Integer(0))

    def where(self, condition: Any, if_true: Any, if_false: Any) -> Any:
        return self.sp.Piecewise((if_true, condition), (if_false, True))

    def divide_or_zero(self, values: Sequence[Any], denominator: Any) -> list[Any]:
        return [v / denominator for v in values]  # the gradient away from where it does not exist

    def call(self, fn: Callable[..., Any], *args: Any) -> Any:
        raise NotSymbolic(f"{fn!r} has no symbolic form")

    def call_set(self, region: Any, x: Sequence[Any]) -> tuple[Any, list[Any]]:
        expression = getattr(region, "expression", None)  # expression sets carry their SymPy expression
        if expression is None or not isinstance(expression, self.sp.Expr):
            raise NotSymbolic(f"{type(region).__name__} has no symbolic form")
        names = getattr(region, "names", None)  # the state names the expression is written in, in order
        if names is None:
            raise NotSymbolic(f"{type(region).__name__} does not name its variables")
        own = [self.sp.Symbol(name, real=True) for name in names]  # stlqp.core.expr.make_symbols
        h = expression.subs(dict(zip(own, x)), simultaneous=True)
        return h, [self.sp.diff(h, xi) for xi in x]

    def call_field(self, floats: Any, drift: Any, input_matrix: Any, x: Sequence[Any], m: int) -> Any:
        raise NotSymbolic("the model is given as functions")


def symbolic_model(system: Any) -> tuple[tuple[Any, ...], Any, Any] | None:
    """``(symbols, f, g)`` of a model as SymPy matrices, or ``None`` when it has no symbolic form."""
    import sympy

    if getattr(system, "symbolic", None) is not None:
        symbols, f, g = system.symbolic
        return tuple(symbols), sympy.Matrix(f), sympy.Matrix(g)
    if system.linear is not None:
        A, B = system.linear
        symbols = tuple(sympy.Symbol(f"x{i}", real=True) for i in range(system.state_dim))
        x = sympy.Matrix(symbols)

        def exact(M: Any) -> Any:  # the floats as exact rationals: zero tests are then exact
            return sympy.Matrix([[sympy.Rational(float(v)) for v in row] for row in M.tolist()])

        return symbols, exact(A) * x, exact(B)
    return None


def lie_relative_degree(
    region: Any,
    symbols: Sequence[Any],
    f: Any,
    g: Any,
    *,
    max_order: int,
    points: Sequence[Sequence[float]] | None = None,
) -> tuple[int | None, tuple[int, ...]]:
    """The relative degree of ``region`` (its ``formula`` on ``symbols``) for ``x' = f + g u``, and the inputs at that order.

    Raises [`NotSymbolic`][stlqp.core.symbolic.NotSymbolic] when the set has no symbolic form.
    """
    import sympy

    h, _ = region.formula(SympyOps(), list(symbols))
    x = sympy.Matrix(symbols)
    points = _probe_points(len(symbols)) if points is None else points
    current = h
    for order in range(1, max_order + 1):
        gradient = sympy.Matrix([current]).jacobian(x)
        lg = gradient * g
        inputs = tuple(c for c in range(g.shape[1]) if not _is_zero(lg[0, c], symbols, points))
        if inputs:
            return order, inputs
        current = (gradient * f)[0, 0]
        if _is_zero(current, symbols, points):
            return None, ()
    return None, ()


def _probe_points(n: int, count: int = 12) -> list[list[float]]:
    """Fixed pseudo-random states (no state is special, unlike 0 or 1) where expressions are evaluated."""
    import numpy as np

    rng = np.random.default_rng(20261217)
    return rng.uniform(-3.7, 4.1, size=(count, n)).tolist()


def _is_zero(expression: Any, symbols: Sequence[Any], points: Sequence[Sequence[float]]) -> bool:
    """``expression`` is identically zero.

    Zero by construction (SymPy's automatic simplification: a derivative by a
    state the expression does not contain) is zero; a non-zero value at any
    probe point proves it is not (the common case). Anything else is left
    undecided ([`NotSymbolic`][stlqp.core.symbolic.NotSymbolic]: the caller samples instead).
    """
    import sympy

    if expression == 0:
        return True
    try:
        fn = sympy.lambdify(list(symbols), expression, modules=["math", "mpmath", "sympy"])
    except (TypeError, ValueError, SyntaxError):  # pragma: no cover - every kernel function lambdifies
        fn = None
    if fn is not None:
        for point in points:
            try:
                value = complex(fn(*point))
            except (ArithmeticError, ValueError, TypeError):
                continue
            if abs(value) > 1e-9:
                return False
    # vanishes at every probe state without being zero by construction: undecided (sympy.simplify
    # can take minutes on such expressions), so the caller samples instead
    raise NotSymbolic("vanishes at every probe state but is not zero by construction")
