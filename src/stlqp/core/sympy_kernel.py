"""SymPy expressions evaluated with the row kernel's operations.

An expression model keeps ``f`` and ``g`` as SymPy matrices
(``ControlAffine.symbolic``). To differentiate them exactly with
[`stlqp.core.dual.DualOps`][stlqp.core.dual.DualOps] (the Jacobians that a
row of relative degree 2 needs), [`evaluate`][stlqp.core.sympy_kernel.evaluate]
walks an expression tree and maps each node to the kernel's arithmetic and
functions ([`stlqp.core.kernel`][stlqp.core.kernel]), sharing repeated
subexpressions. The nodes are those the whitelist of
[`stlqp.core.expr`][stlqp.core.expr] can produce (sums, products, powers,
``sin``, ``cos``, ``tan``, ``exp``, ``log``, ``tanh``, ``abs``, ``min``,
``max``, numbers and the state's symbols); any other node raises
[`Unsupported`][stlqp.core.sympy_kernel.Unsupported], and the caller falls
back to the model's functions.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

__all__ = ["Unsupported", "evaluate"]


class Unsupported(TypeError):
    """An expression node without a kernel counterpart."""


def _functions(sympy: Any, ops: Any) -> dict[Any, Callable[..., Any]]:
    """SymPy function -> its kernel counterpart on the walked arguments."""
    return {
        sympy.exp: lambda a: ops.exp(a),
        sympy.log: lambda a: ops.log(a),
        sympy.sin: lambda a: ops.sin(a),
        sympy.cos: lambda a: ops.cos(a),
        sympy.tan: lambda a: ops.sin(a) / ops.cos(a),
        sympy.tanh: lambda a: ops.tanh(a),
        sympy.Abs: lambda a: ops.abs(a),
        sympy.Max: lambda *a: ops.maximum(list(a)),
        sympy.Min: lambda *a: -ops.maximum([-v for v in a]),
    }


def _power(ops: Any, base: Any, exponent: Any) -> Any:
    """``base ** exponent`` for a numeric SymPy exponent (square roots and small integers spelt out)."""
    if exponent == 0.5:
        return ops.sqrt(base)
    if exponent == -0.5:
        return 1.0 / ops.sqrt(base)
    if exponent == -1:
        return 1.0 / base
    if exponent in (1, 2, 3, 4):
        out = base
        for _ in range(int(exponent) - 1):
            out = out * base
        return out
    return base ** float(exponent)


def evaluate(expression: Any, values: Mapping[Any, Any], ops: Any, memo: dict[Any, Any] | None = None) -> Any:
    """The value of a SymPy ``expression`` with its symbols replaced by ``values``, computed with ``ops``.

    Parameters
    ----------
    expression : sympy.Expr
    values : mapping
        Symbol -> value of ``ops`` (a float, an array, a ``Sym`` or a ``Dual``).
    ops : Ops
        The kernel's operations.
    memo : dict, optional
        Shared between calls to reuse subexpressions (the entries of one matrix).
    """
    import sympy

    memo = {} if memo is None else memo
    functions = _functions(sympy, ops)

    def walk(e: Any) -> Any:
        if e not in memo:
            memo[e] = node(e)
        return memo[e]

    def node(e: Any) -> Any:
        if e.is_Symbol:
            if e not in values:
                raise Unsupported(f"unknown symbol {e}")
            return values[e]
        if e.is_Number or e.is_NumberSymbol:
            return float(e)
        if e.is_Add:
            return ops.total([walk(a) for a in e.args])
        if e.is_Mul:
            out = walk(e.args[0])
            for a in e.args[1:]:
                out = out * walk(a)
            return out
        if e.is_Pow:
            base, exponent = e.args
            if exponent.is_Number:
                return _power(ops, walk(base), float(exponent))
            if base is sympy.E:
                return ops.exp(walk(exponent))
            raise Unsupported("a power with a variable exponent")
        fn = functions.get(e.func)
        if fn is None or (e.func is sympy.log and len(e.args) != 1):
            raise Unsupported(f"no kernel operation for {e.func.__name__}")
        return fn(*(walk(a) for a in e.args))

    return walk(expression)
