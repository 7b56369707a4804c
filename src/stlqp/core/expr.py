"""Spec-file expressions as fast NumPy functions of the state, with their derivatives.

Problem solved
--------------
The dynamics and some sets of a spec file are strings (``f = ["-y + x**2",
"x + y*tanh(y)"]``, ``expr = "x**2 + y**2 - 1"``). The controller needs them
as fast functions of the state with their derivatives: the gradient of a
set's ``h`` for the Lie derivatives ``L_f h = dh/dx f``, ``L_g h = dh/dx g``
of the CBF and PT-CLF rows (paper, Section II-A). The functions here parse
the text safely ([`stlqp.core.expr_parse`][stlqp.core.expr_parse], whose names this module
also offers), differentiate it with SymPy and compile it:
[`ExpressionFunction`][stlqp.core.expr.ExpressionFunction] turns a SymPy expression (never spec
text) into NumPy code with `sympy.lambdify` (states ``(n,)`` or
``(..., n)``) and, for one state, into plain ``math``
([`ExpressionFunction.floats`][stlqp.core.expr.ExpressionFunction.floats]), which answers with
NumPy's values wherever the two would disagree.
[`compile_vector`][stlqp.core.expr.compile_vector], [`compile_matrix`][stlqp.core.expr.compile_matrix],
[`compile_jacobian`][stlqp.core.expr.compile_jacobian] and
[`compile_scalar_with_gradient`][stlqp.core.expr.compile_scalar_with_gradient] do both steps for the
drift ``f``, the input matrix ``g`` and a set's ``h``. The rules in full:
``docs/method.md``, "Spec-file expressions".
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, NamedTuple, cast

import numpy as np
import sympy
from numpy.typing import ArrayLike, NDArray
from sympy.printing.numpy import NumPyPrinter
from sympy.printing.pycode import PythonCodePrinter

from stlqp.core.expr_parse import (
    CONSTANTS,
    FUNCTIONS,
    MAX_CONSTANT_BITS,
    MAX_DEPTH,
    MAX_EXPONENT,
    MAX_LENGTH,
    MAX_MINMAX_ARGS,
    MAX_NODES,
    ExpressionError,
    make_symbols,
    parse_expression,
    parse_with_symbols,
    refuse,
    where_prefixed,
)

__all__ = [
    "ExpressionError",
    "ExpressionFunction",
    "Compiled",
    "ScalarWithGradient",
    "FUNCTIONS",
    "CONSTANTS",
    "MAX_LENGTH",
    "MAX_DEPTH",
    "MAX_NODES",
    "MAX_EXPONENT",
    "MAX_CONSTANT_BITS",
    "MAX_MINMAX_ARGS",
    "make_symbols",
    "parse_expression",
    "compile_vector",
    "compile_matrix",
    "compile_jacobian",
    "compile_scalar_with_gradient",
]


class _Printer(NumPyPrinter):
    """NumPy code printer with exact floats and a fast ``Heaviside``."""

    def _print_Float(self, expr: sympy.Float) -> str:
        return repr(float(expr))

    def _print_Integer(self, expr: sympy.Integer) -> str:
        # Beyond 2**53 a Python int in NumPy code could overflow int64.
        return str(expr.p) if abs(expr.p) < 2**53 else repr(float(expr.p))

    def _print_Heaviside(self, expr: sympy.Heaviside) -> str:
        h0 = expr.args[1] if len(expr.args) > 1 else sympy.S.Half
        return f"{self._module_format(self._module + '.heaviside')}({self._print(expr.args[0])}, {self._print(h0)})"


_INERT_NAMES = MappingProxyType({"Max": "_stlqp_maximum", "Min": "_stlqp_minimum"})


def _inert_minmax(expr: sympy.Expr, memo: dict[sympy.Basic, sympy.Basic]) -> sympy.Basic:
    """``expr`` with every ``Max``/``Min`` replaced by an inert function.

    `sympy.lambdify` rebuilds expressions (for common subexpressions
    and dummy arguments), and rebuilding a ``Max`` or ``Min`` re-runs its
    pairwise symbolic comparisons, which is slow. The inert
    functions print as ``numpy.maximum``/``numpy.minimum``.
    """
    if not expr.args:
        return expr
    done = memo.get(expr)
    if done is not None:
        return done
    args = tuple(_inert_minmax(a, memo) for a in expr.args)
    if isinstance(expr, (sympy.Max, sympy.Min)):
        inert = sympy.Function(_INERT_NAMES[type(expr).__name__])
        out: sympy.Basic = args[0]
        for other in args[1:]:
            out = inert(out, other)
    elif args == expr.args:
        out = expr
    else:
        out = expr.func(*args)
    memo[expr] = out
    return out


def _lambdify(
    symbols: tuple[sympy.Symbol, ...],
    inert: list[sympy.Basic],
    printer_class: type,
    maximum: str,
    minimum: str,
    modules: object,
) -> Callable[..., Any]:
    """`sympy.lambdify` of expressions already passed through `_inert_minmax`.

    ``maximum`` and ``minimum`` are the names the inert ``Max``/``Min`` print as;
    ``modules`` is lambdify's namespace (which must provide them).
    """
    printer = printer_class(
        {
            "fully_qualified_modules": False,
            "inline": True,
            "allow_unknown_functions": False,
            "user_functions": {_INERT_NAMES["Max"]: maximum, _INERT_NAMES["Min"]: minimum},
        }
    )
    return sympy.lambdify(symbols, inert, modules=modules, printer=printer, dummify=True, cse=True)


class _FloatPrinter(PythonCodePrinter):
    """Plain-``math`` code printer with exact floats (the
    [`ExpressionFunction.floats`][stlqp.core.expr.ExpressionFunction.floats] path)."""

    _print_Float = _Printer._print_Float


def _float_maximum(a: float, b: float) -> float:
    """``numpy.maximum`` for two floats: NaN if either is NaN (Python's ``max`` may drop it)."""
    if a != a or b != b:
        return math.nan
    return a if a >= b else b


def _float_minimum(a: float, b: float) -> float:
    """``numpy.minimum`` for two floats: NaN if either is NaN."""
    if a != a or b != b:
        return math.nan
    return a if a <= b else b


def _lambdify_floats(symbols: tuple[sympy.Symbol, ...], inert: list[sympy.Basic]) -> Callable[..., Any] | None:
    """``inert`` as a function of plain floats with the ``math`` module, or ``None`` if it cannot be printed."""
    helpers = {"_stlqp_float_maximum": _float_maximum, "_stlqp_float_minimum": _float_minimum}
    try:
        return _lambdify(
            symbols, inert, _FloatPrinter, "_stlqp_float_maximum", "_stlqp_float_minimum", [helpers, "math"]
        )
    except Exception:  # noqa: BLE001 - a construct the math printer lacks: the NumPy path serves
        return None


@dataclass(frozen=True)
class ExpressionFunction:
    """A SymPy expression (scalar or array) compiled to a vectorised NumPy function.

    Calling it on states ``x`` of shape ``(n,)`` or ``(..., n)`` (``n`` the
    number of symbols, in order) returns an array of shape ``shape`` or
    ``(...) + shape``; constant entries are broadcast to the batch shape.
    A single state with ``shape == ()`` gives a ``numpy.float64``.

    Parameters
    ----------
    expr : sympy.Expr or sympy.MatrixBase
        What to compute; stored as a ``sympy.ImmutableMatrix`` when it is a
        matrix.
    symbols : tuple of sympy.Symbol
        The arguments, in the order of the last axis of ``x``.
    shape : tuple of int, optional
        Output shape per state. Default: ``()`` for a scalar, the matrix's
        shape for a matrix. A column ``n x 1`` matrix may be given shape
        ``(n,)``.
    where : str, optional
        Prefix of error messages.

    Notes
    -----
    The NumPy code is generated by `sympy.lambdify` (with common
    subexpression elimination) from the SymPy expression, never from spec
    text. Instances pickle by their expression and are recompiled on
    unpickling.
    """

    expr: sympy.Expr | sympy.ImmutableMatrix
    symbols: tuple[sympy.Symbol, ...]
    shape: tuple[int, ...] | None = None
    where: str = ""
    _function: Callable[..., Any] = field(init=False, repr=False, compare=False)
    _float_function: Callable[..., Any] | None = field(init=False, repr=False, compare=False)
    _size: int = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        expr = self.expr
        if isinstance(expr, sympy.MatrixBase):
            expr = sympy.ImmutableMatrix(expr)
            entries = list(expr)
            default = tuple(expr.shape)
        elif isinstance(expr, sympy.Expr):
            entries = [expr]
            default = ()
        else:
            raise TypeError(f"expr must be a SymPy expression or matrix, got {type(expr).__name__}")
        shape = default if self.shape is None else tuple(int(s) for s in self.shape)
        if math.prod(shape) != len(entries):
            raise ValueError(f"shape {shape} does not hold {len(entries)} entries")
        symbols = tuple(self.symbols)
        if not all(isinstance(s, sympy.Symbol) for s in symbols):
            raise TypeError("symbols must be SymPy symbols")
        object.__setattr__(self, "expr", expr)
        object.__setattr__(self, "symbols", symbols)
        object.__setattr__(self, "shape", shape)
        object.__setattr__(self, "_size", len(entries))
        memo: dict[sympy.Basic, sympy.Basic] = {}
        inert = [_inert_minmax(e, memo) for e in entries]  # once, for both functions
        object.__setattr__(
            self, "_function", _lambdify(symbols, inert, _Printer, "numpy.maximum", "numpy.minimum", "numpy")
        )
        object.__setattr__(self, "_float_function", _lambdify_floats(symbols, inert))

    def __reduce__(self) -> tuple[Any, ...]:
        return (type(self), (self.expr, self.symbols, self.shape, self.where))

    @property
    def names(self) -> tuple[str, ...]:
        """The argument names, in order."""
        return tuple(s.name for s in self.symbols)

    def __call__(self, x: ArrayLike) -> NDArray[np.float64] | np.float64:
        """Evaluate at states ``x`` of shape ``(n,)`` or ``(..., n)``.

        Parameters
        ----------
        x : array_like
            States; the last axis holds the values of `symbols`.

        Returns
        -------
        numpy.ndarray
            Shape ``(...) + shape`` (a ``numpy.float64`` for one state and a
            scalar expression).

        Raises
        ------
        ValueError
            If the last axis of ``x`` does not have one entry per symbol.
        """
        arr = np.asarray(x, dtype=float)
        n = len(self.symbols)
        if arr.ndim == 0 or arr.shape[-1] != n:
            raise ValueError(where_prefixed(self.where, f"expected states of shape (..., {n}), got shape {arr.shape}"))
        shape = self.shape
        assert shape is not None
        if arr.ndim == 1:
            # One state: NumPy scalars (NumPy semantics, no array overhead).
            results = self._function(*arr)
            if not shape:
                return np.float64(results[0])
            out = np.array(results, dtype=float)
            return out if len(shape) == 1 else out.reshape(shape)
        batch = arr.shape[:-1]
        results = self._function(*(arr[..., i] for i in range(n)))
        flat = np.empty(batch + (self._size,))
        for k, value in enumerate(results):
            flat[..., k] = value  # broadcasts constant entries
        return flat.reshape(batch + shape)

    def floats(self, x: Sequence[float]) -> list[float]:
        """The entries (row-major) at one state given as floats, in plain ``math`` arithmetic.

        Entries that are constant may come back as Python ``int``.

        Same values as ``self(x).ravel().tolist()`` to rounding; where
        ``math`` raises (domain, overflow, division by zero), gives a complex
        number or a non-finite value, those NumPy values are returned
        instead, so both paths agree on every input.

        Parameters
        ----------
        x : sequence of float
            One value per symbol.
        """
        fn = self._float_function
        if fn is not None:
            try:
                out = fn(*x)  # a list; constant entries may be ints
                if math.isfinite(math.fsum(out)):  # TypeError for a complex entry
                    return out
            except (ArithmeticError, ValueError, TypeError):  # also a wrong number of values
                pass
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # NumPy's nan/inf, reported by the caller
            return np.asarray(self(np.asarray(x, dtype=float)), dtype=float).ravel().tolist()


class Compiled(NamedTuple):
    """A SymPy matrix and its compiled NumPy function.

    Attributes
    ----------
    expr : sympy.ImmutableMatrix
        The parsed (or differentiated) expressions.
    function : ExpressionFunction
        ``expr`` as a vectorised NumPy function of the states.
    """

    expr: sympy.ImmutableMatrix
    function: ExpressionFunction


class ScalarWithGradient(NamedTuple):
    """A scalar expression ``h``, its gradient, and their compiled functions.

    Attributes
    ----------
    expr : sympy.Expr
        ``h``.
    gradient_expr : sympy.ImmutableMatrix
        ``dh/dx`` as an ``n x 1`` matrix, from `sympy.diff`.
    value : ExpressionFunction
        ``h(x)``, shape ``(...)`` for states ``(..., n)``.
    gradient : ExpressionFunction
        ``dh/dx(x)``, shape ``(..., n)``.
    both : ExpressionFunction
        ``[h, dh/dx_1, ..., dh/dx_n]``, shape ``(..., 1 + n)``; one call that
        shares subexpressions, used by [`value_and_gradient`][stlqp.core.expr.ScalarWithGradient.value_and_gradient].
    """

    expr: sympy.Expr
    gradient_expr: sympy.ImmutableMatrix
    value: ExpressionFunction
    gradient: ExpressionFunction
    both: ExpressionFunction

    def value_and_gradient(self, x: ArrayLike) -> tuple[NDArray[np.float64] | np.float64, NDArray[np.float64]]:
        """Both ``h(x)`` and ``dh/dx(x)`` in one call.

        Parameters
        ----------
        x : array_like
            States of shape ``(n,)`` or ``(..., n)``.

        Returns
        -------
        tuple of numpy.ndarray
            Shapes ``(...)`` and ``(..., n)`` (views into one array).
        """
        out = cast("NDArray[np.float64]", self.both(x))  # [h, dh/dx]: an array even for one state
        if out.ndim == 1:
            return out[0], out[1:]
        return out[..., 0], out[..., 1:]


def _sequence(value: object, what: str, where: str) -> Sequence[Any]:
    if isinstance(value, (str, bytes)) or not isinstance(value, Sequence):
        refuse(where, f"{what} must be a list, got {type(value).__name__}")
    if len(value) == 0:
        refuse(where, f"{what} must not be empty")
    return value


def _parse_vector(
    exprs: Sequence[str], names: Sequence[str], where: str
) -> tuple[sympy.ImmutableMatrix, tuple[sympy.Symbol, ...]]:
    symbols = make_symbols(names, where=where)
    table = {s.name: s for s in symbols}
    items = _sequence(exprs, "the expressions", where)
    column = [parse_with_symbols(text, table, f"{where}[{i}]") for i, text in enumerate(items)]
    return sympy.ImmutableMatrix(column), symbols


def compile_vector(exprs: Sequence[str], names: Sequence[str], where: str = "") -> Compiled:
    """Parse and compile a vector of expressions, such as the drift ``f``.

    Parameters
    ----------
    exprs : sequence of str
        One expression per output entry (for ``f``, one per state).
    names : sequence of str
        The argument names (for ``f``, the state names).
    where : str, optional
        Prefix of error messages; entry ``i`` is reported as ``where[i]``.

    Returns
    -------
    Compiled
        ``(expr, function)``: the ``m x 1`` ``sympy.ImmutableMatrix`` and an
        [`ExpressionFunction`][stlqp.core.expr.ExpressionFunction] mapping ``(..., n)`` to ``(..., m)``.

    Raises
    ------
    ExpressionError
        If ``exprs`` is not a non-empty list or an entry is refused by
        [`parse_expression`][stlqp.core.expr_parse.parse_expression].
    """
    matrix, symbols = _parse_vector(exprs, names, where)
    return Compiled(matrix, ExpressionFunction(matrix, symbols, (matrix.rows,), where))


def compile_matrix(rows: Sequence[Sequence[str]], names: Sequence[str], where: str = "") -> Compiled:
    """Parse and compile a matrix of expressions, such as the input matrix ``g``.

    Parameters
    ----------
    rows : sequence of sequence of str
        ``n`` rows of ``m`` expressions each.
    names : sequence of str
        The argument names (for ``g``, the state names).
    where : str, optional
        Prefix of error messages; entry ``(i, j)`` is reported as
        ``where[i][j]``.

    Returns
    -------
    Compiled
        ``(expr, function)``: the ``n x m`` ``sympy.ImmutableMatrix`` and an
        [`ExpressionFunction`][stlqp.core.expr.ExpressionFunction] mapping ``(..., n_names)`` to
        ``(..., n, m)``.

    Raises
    ------
    ExpressionError
        If ``rows`` is not a non-empty list of non-empty lists of equal
        length, or an entry is refused by [`parse_expression`][stlqp.core.expr_parse.parse_expression].
    """
    symbols = make_symbols(names, where=where)
    table = {s.name: s for s in symbols}
    rows = _sequence(rows, "the matrix", where)
    parsed: list[list[sympy.Expr]] = []
    width: int | None = None
    for i, row in enumerate(rows):
        row = _sequence(row, f"row {i}", f"{where}[{i}]")
        if width is None:
            width = len(row)
        elif len(row) != width:
            refuse(where, f"row {i} has {len(row)} entries, row 0 has {width}")
        parsed.append([parse_with_symbols(text, table, f"{where}[{i}][{j}]") for j, text in enumerate(row)])
    matrix = sympy.ImmutableMatrix(parsed)
    return Compiled(matrix, ExpressionFunction(matrix, symbols, tuple(matrix.shape), where))


def compile_jacobian(exprs: Sequence[str], names: Sequence[str], where: str = "") -> Compiled:
    """Parse a vector of expressions and compile its Jacobian.

    Parameters
    ----------
    exprs : sequence of str
        ``m`` expressions (for ``f``, one per state).
    names : sequence of str
        The ``n`` names to differentiate with respect to.
    where : str, optional
        Prefix of error messages.

    Returns
    -------
    Compiled
        ``(J, function)`` with ``J[i, j] = d exprs[i] / d names[j]`` (an
        ``m x n`` ``sympy.ImmutableMatrix``) and an
        [`ExpressionFunction`][stlqp.core.expr.ExpressionFunction] mapping ``(..., n)`` to ``(..., m, n)``.

    Raises
    ------
    ExpressionError
        As [`compile_vector`][stlqp.core.expr.compile_vector].
    """
    matrix, symbols = _parse_vector(exprs, names, where)
    jac = sympy.ImmutableMatrix(matrix.jacobian(list(symbols)))
    return Compiled(jac, ExpressionFunction(jac, symbols, tuple(jac.shape), where))


def compile_scalar_with_gradient(text: str, names: Sequence[str], where: str = "") -> ScalarWithGradient:
    """Parse and compile a scalar expression, such as a set's ``h``, and its gradient.

    Parameters
    ----------
    text : str
        The expression.
    names : sequence of str
        The ``n`` argument names (the state names).
    where : str, optional
        Prefix of error messages, e.g. ``"sets.S1.expr"``.

    Returns
    -------
    ScalarWithGradient
        ``expr``, ``gradient_expr`` (``n x 1``, from `sympy.diff`),
        ``value`` (``(..., n)`` to ``(...)``), ``gradient`` (``(..., n)`` to
        ``(..., n)``) and ``both`` (``(..., n)`` to ``(..., 1 + n)``, value
        first), used by
        [`ScalarWithGradient.value_and_gradient`][stlqp.core.expr.ScalarWithGradient.value_and_gradient].

    Raises
    ------
    ExpressionError
        As [`parse_expression`][stlqp.core.expr_parse.parse_expression].
    """
    symbols = make_symbols(names, where=where)
    expr = parse_with_symbols(text, {s.name: s for s in symbols}, where)
    grad = sympy.ImmutableMatrix([sympy.diff(expr, s) for s in symbols])
    n = len(symbols)
    both = sympy.ImmutableMatrix([expr, *grad])
    return ScalarWithGradient(
        expr,
        grad,
        ExpressionFunction(expr, symbols, (), where),
        ExpressionFunction(grad, symbols, (n,), where),
        ExpressionFunction(both, symbols, (n + 1,), where),
    )
