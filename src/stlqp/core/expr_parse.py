"""Safe parsing of the math expressions of spec files into SymPy, against a whitelist.

Problem solved
--------------
A spec file gives the dynamics and some sets as strings (``f = ["-y + x**2",
"x + y*tanh(y)"]``, ``expr = "x**2 + y**2 - 1"``). A spec file is data and
must never be able to run code, so the text never reaches ``eval``,
``sympy.sympify`` or ``parse_expr``:
[`parse_expression`][stlqp.core.expr_parse.parse_expression] parses it with `ast.parse` (which
executes nothing), walks that tree against a strict whitelist (numbers, the
declared names, ``pi``, ``e``, ``+ - * / **``, the functions ``sin cos tan
exp log sqrt tanh abs min max``) and builds the SymPy expression node by
node; anything else raises [`ExpressionError`][stlqp.core.expr_parse.ExpressionError] naming the
construct and where it is. Size, depth, exponent and constant limits
(`MAX_LENGTH`, `MAX_NODES`, `MAX_DEPTH`, `MAX_MINMAX_ARGS`, `MAX_EXPONENT`,
`MAX_CONSTANT_BITS`) are checked before any SymPy object is built. Constants
take NumPy's values (``log(0)`` is ``-inf``, ``(-8)**(1/3)`` is ``nan``).
[`stlqp.core.expr`][stlqp.core.expr] compiles the result to NumPy. The rules in full:
``docs/method.md``, "Spec-file expressions"; the grammar for users:
``docs/spec-format.md``.
"""

from __future__ import annotations

import ast
import math
import warnings
from collections.abc import Callable, Sequence
from types import MappingProxyType
from typing import Any, NamedTuple, NoReturn

import numpy as np
import sympy

from stlqp.core.expr_names import CONSTANTS, FUNCTIONS, ExpressionError, check_names, refuse, where_prefixed

__all__ = [
    "ExpressionError",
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
    "parse_with_symbols",
    "refuse",
    "where_prefixed",
]


#: Longest accepted expression text, in characters.
MAX_LENGTH = 2_000


#: Deepest accepted nesting of the syntax tree (a left-associated chain of
#: ``+``/``-`` or of ``*``/``/`` counts as one level).
MAX_DEPTH = 50


#: Largest accepted number of syntax-tree nodes.
MAX_NODES = 2_000


#: Largest accepted absolute value of a constant exponent.
MAX_EXPONENT = 100


#: Largest accepted size, in bits, of the numerator or denominator of an
#: exact constant.
MAX_CONSTANT_BITS = 4_096


#: Largest accepted total number of arguments of all ``min``/``max`` calls.
MAX_MINMAX_ARGS = 16


_VARIADIC = frozenset({"min", "max"})


# Read-only tables (no mutable module state).
_OPERATOR_SYMBOLS: MappingProxyType[type, str] = MappingProxyType(
    {
        ast.FloorDiv: "//",
        ast.Mod: "%",
        ast.MatMult: "@",
        ast.BitAnd: "&",
        ast.BitOr: "|",
        ast.BitXor: "^",
        ast.LShift: "<<",
        ast.RShift: ">>",
        ast.Invert: "~",
        ast.Not: "not",
    }
)


_REFUSED_NODES: MappingProxyType[type, str] = MappingProxyType(
    {
        ast.Attribute: "attribute access ('.') is not allowed",
        ast.Subscript: "subscripts ('[...]') are not allowed",
        ast.Slice: "slices are not allowed",
        ast.Lambda: "lambda expressions are not allowed",
        ast.ListComp: "list comprehensions are not allowed",
        ast.SetComp: "set comprehensions are not allowed",
        ast.DictComp: "dict comprehensions are not allowed",
        ast.GeneratorExp: "generator expressions are not allowed",
        ast.List: "lists ('[...]') are not allowed",
        ast.Tuple: "tuples (',') are not allowed",
        ast.Set: "sets ('{...}') are not allowed",
        ast.Dict: "dicts ('{...}') are not allowed",
        ast.JoinedStr: "f-strings are not allowed",
        ast.FormattedValue: "f-strings are not allowed",
        ast.Starred: "starred expressions ('*') are not allowed",
        ast.IfExp: "conditional expressions ('... if ... else ...') are not allowed",
        ast.BoolOp: "boolean operators ('and', 'or') are not allowed",
        ast.Compare: "comparisons are not allowed",
        ast.NamedExpr: "assignment expressions (':=') are not allowed",
        ast.Await: "'await' is not allowed",
        ast.Yield: "'yield' is not allowed",
        ast.YieldFrom: "'yield from' is not allowed",
    }
)


# Syntax-tree nodes that are tokens of their parent, not counted as nodes.
_TOKEN_NODES = (ast.expr_context, ast.operator, ast.unaryop, ast.boolop, ast.cmpop)


def _shorten(text: str, limit: int = 40) -> str:
    return text if len(text) <= limit else text[: limit - 3] + "..."


def make_symbols(names: Sequence[str], *, where: str = "") -> tuple[sympy.Symbol, ...]:
    """The SymPy symbols used for ``names`` by every function of this module.

    Parameters
    ----------
    names : sequence of str
        Declared state (and input) names, in order.
    where : str, optional
        Prefix of error messages.

    Returns
    -------
    tuple of sympy.Symbol
        ``sympy.Symbol(name, real=True)`` for each name; SymPy caches
        symbols, so equal names give equal symbols across calls.

    Raises
    ------
    ExpressionError
        If a name is not an identifier, is duplicated, starts with ``__`` or
        is one of `FUNCTIONS` or `CONSTANTS`.
    """
    return tuple(sympy.Symbol(n, real=True) for n in check_names(names, where))


def _measure(tree: ast.AST) -> tuple[int, int]:
    """Node count and nesting depth of ``tree``, without recursion.

    A ``BinOp`` that is the left operand of a ``BinOp`` of the same family
    (``+``/``-`` or ``*``/``/``) does not add a level.
    """
    count = 0
    deepest = 0
    stack: list[tuple[ast.AST, int]] = [(tree, 0)]
    while stack:
        node, depth = stack.pop()
        count += 1
        deepest = max(deepest, depth)
        family = _family(node)
        for child in ast.iter_child_nodes(node):
            if isinstance(child, _TOKEN_NODES):
                continue
            same_chain = (
                family is not None and isinstance(node, ast.BinOp) and child is node.left and _family(child) == family
            )
            stack.append((child, depth if same_chain else depth + 1))
    return count, deepest


def _family(node: ast.AST) -> str | None:
    if isinstance(node, ast.BinOp):
        if isinstance(node.op, (ast.Add, ast.Sub)):
            return "add"
        if isinstance(node.op, (ast.Mult, ast.Div)):
            return "mul"
    return None


class _Term(NamedTuple):
    """A built subexpression and, when it is a constant, its float value."""

    expr: sympy.Expr
    value: float | None


def _finite(*values: float | None) -> bool:
    return all(v is not None and math.isfinite(v) for v in values)


class _Builder:
    """Walks a whitelisted syntax tree and builds the SymPy expression."""

    def __init__(self, text: str, symbols: dict[str, sympy.Symbol], where: str, column: int = 0) -> None:
        self.text = text
        self.column = column
        self.symbols = symbols
        self.where = where
        self.minmax_args = 0

    # -- errors ------------------------------------------------------------

    def fail(self, node: ast.AST | None, message: str) -> NoReturn:
        if node is not None and hasattr(node, "col_offset"):
            segment = ast.get_source_segment(self.text, node) or ""
            line = getattr(node, "lineno", 1)
            column = node.col_offset + 1 + (self.column if line == 1 else 0)
            place = f"line {line}, column {column}" if line > 1 else f"column {column}"
            message = f"{message}, in {_shorten(segment)!r} at {place}"
        refuse(self.where, message)

    def check_constant(self, node: ast.AST, term: _Term, *inputs: float | None) -> _Term:
        """Refuse overflowing, infinite or oversized constants built at ``node``."""
        expr = term.expr
        if expr is sympy.S.ComplexInfinity or (expr is sympy.S.NaN and _finite(*inputs)):
            self.fail(node, "this constant is infinite or undefined")
        if term.value is not None and math.isinf(term.value) and _finite(*inputs):
            self.fail(node, "this constant overflows a floating-point number")
        bits = max(expr.p.bit_length(), expr.q.bit_length()) if expr.is_Rational else 0
        if bits > MAX_CONSTANT_BITS:
            self.fail(node, f"this constant needs more than {MAX_CONSTANT_BITS} bits")
        return term

    # -- dispatch ----------------------------------------------------------

    def build(self, node: ast.AST) -> _Term:
        if isinstance(node, ast.Constant):
            return self.constant(node)
        if isinstance(node, ast.Name):
            return self.name(node)
        if isinstance(node, ast.UnaryOp):
            return self.unary(node)
        if isinstance(node, ast.BinOp):
            return self.binary(node)
        if isinstance(node, ast.Call):
            return self.call(node)
        for kind, message in _REFUSED_NODES.items():
            if isinstance(node, kind):
                self.fail(node, message)
        self.fail(node, f"{type(node).__name__} expressions are not allowed")

    @staticmethod
    def as_term(expr: sympy.Expr, value: float | None) -> _Term:
        """Attach the float value of ``expr`` when SymPy has reduced it to a number."""
        if expr.is_Number or expr.is_NumberSymbol:
            try:
                value = float(expr)
            except (OverflowError, TypeError, ValueError):  # pragma: no cover - refused later
                value = math.inf
        return _Term(expr, value)

    # -- leaves ------------------------------------------------------------

    def constant(self, node: ast.Constant) -> _Term:
        value = node.value
        if isinstance(value, bool):
            self.fail(node, f"booleans ({value}) are not allowed")
        if isinstance(value, int):
            try:
                as_float = float(value)
            except OverflowError:
                self.fail(node, "this integer is too large")
            return _Term(sympy.Integer(value), as_float)
        if isinstance(value, float):
            if not math.isfinite(value):
                self.fail(node, "numbers must be finite (this literal is out of the floating-point range)")
            return _Term(sympy.Float(value), value)
        if isinstance(value, complex):
            self.fail(node, "complex numbers are not allowed")
        if isinstance(value, str):
            self.fail(node, "strings are not allowed")
        if isinstance(value, bytes):
            self.fail(node, "bytes are not allowed")
        self.fail(node, f"{value!r} is not allowed")

    def name(self, node: ast.Name) -> _Term:
        ident = node.id
        if ident in self.symbols:
            return _Term(self.symbols[ident], None)
        if ident == "pi":
            return _Term(sympy.pi, math.pi)
        if ident == "e":
            return _Term(sympy.E, math.e)
        if ident in FUNCTIONS:
            self.fail(node, f"{ident!r} is a function; call it as {ident}(...)")
        declared = ", ".join(self.symbols) or "none"
        self.fail(node, f"{_shorten(ident)!r} is not a declared name (declared: {declared})")

    # -- operators ---------------------------------------------------------

    def unary(self, node: ast.UnaryOp) -> _Term:
        if isinstance(node.op, ast.UAdd):
            return self.build(node.operand)
        if isinstance(node.op, ast.USub):
            inner = self.build(node.operand)
            value = None if inner.value is None else -inner.value
            return self.as_term(-inner.expr, value)
        self.fail(node, f"operator {_OPERATOR_SYMBOLS.get(type(node.op), '?')!r} is not allowed")

    def binary(self, node: ast.BinOp) -> _Term:
        family = _family(node)
        if family is None:
            if isinstance(node.op, ast.Pow):
                return self.power(node, self.build(node.left), self.build(node.right))
            symbol = _OPERATOR_SYMBOLS.get(type(node.op), type(node.op).__name__)
            self.fail(node, f"operator {symbol!r} is not allowed")
        # Flatten the left-associated chain a + b - c + ... (or a * b / c ...)
        # iteratively, so that a long sum neither recurses nor is rebuilt
        # by SymPy once per term.
        chain: list[tuple[ast.operator | None, ast.AST]] = []
        current: ast.AST = node
        while isinstance(current, ast.BinOp) and _family(current) == family:
            chain.append((current.op, current.right))
            current = current.left
        chain.append((None, current))
        chain.reverse()
        exprs: list[sympy.Expr] = []
        values: list[float | None] = []
        for op, operand in chain:
            term = self.build(operand)
            values.append(term.value)
            if isinstance(op, ast.Sub):
                exprs.append(-term.expr)
            elif isinstance(op, ast.Div):
                if term.expr.is_zero if term.expr.is_Number else term.value == 0.0:
                    self.fail(operand, "division by zero (the divisor is a constant 0)")
                exprs.append(sympy.Pow(term.expr, -1))
            else:
                exprs.append(term.expr)
        value: float | None = None
        known = [v for v in values if v is not None]
        if len(known) == len(values):
            value = known[0]
            for (op, _), v in zip(chain[1:], known[1:]):
                if isinstance(op, ast.Add):
                    value += v
                elif isinstance(op, ast.Sub):
                    value -= v
                elif isinstance(op, ast.Mult):
                    value *= v
                else:
                    value = _divide(value, v)
        expr = sympy.Add(*exprs) if family == "add" else sympy.Mul(*exprs)
        # Overflow: finite operands, infinite result.
        return self.check_constant(node, self.as_term(expr, value), *values)

    def power(self, node: ast.BinOp, base: _Term, exponent: _Term) -> _Term:
        if exponent.value is not None:
            if not math.isfinite(exponent.value):
                self.fail(node.right, "the exponent is not a finite number")
            if abs(exponent.value) > MAX_EXPONENT:
                self.fail(node, f"huge exponent (|exponent| > {MAX_EXPONENT})")
        if base.value is None or exponent.value is None:
            expr = sympy.Pow(base.expr, exponent.expr)
            if expr.is_Pow and expr.exp.is_Number and abs(float(expr.exp)) > MAX_EXPONENT:
                self.fail(node, f"huge exponent (|exponent| > {MAX_EXPONENT} after simplification)")
            return self.check_constant(node, self.as_term(expr, None))
        b, p = base.value, exponent.value
        integer_exponent = bool(exponent.expr.is_Integer) or float(p).is_integer()
        negative_base = bool(base.expr.is_negative) if base.expr.is_Number else b < 0
        zero_base = bool(base.expr.is_zero) if base.expr.is_Number else b == 0.0
        if zero_base and p < 0:
            self.fail(node, "division by zero (zero to a negative power)")
        if negative_base and not integer_exponent:
            # NumPy's value, not SymPy's complex one (docs/method.md, "Spec-file expressions").
            return _Term(sympy.S.NaN, math.nan)
        if base.expr.is_Rational and exponent.expr.is_Integer:
            size = max(base.expr.p.bit_length(), base.expr.q.bit_length()) * abs(int(exponent.expr))
            if size > MAX_CONSTANT_BITS:
                self.fail(node, f"this constant needs more than {MAX_CONSTANT_BITS} bits")
        try:
            value = math.pow(b, p) if math.isfinite(b) else float(np.power(b, p))
        except OverflowError:
            self.fail(node, "this constant overflows a floating-point number")
        except ValueError:
            value = math.nan
        return self.check_constant(node, self.as_term(sympy.Pow(base.expr, exponent.expr), value), b, p)

    # -- calls -------------------------------------------------------------

    def call(self, node: ast.Call) -> _Term:
        func = node.func
        if not isinstance(func, ast.Name):
            if isinstance(func, ast.Attribute):
                self.fail(func, "attribute access ('.') is not allowed")
            self.fail(node, f"only the functions {', '.join(sorted(FUNCTIONS))} can be called")
        fname = func.id
        if fname not in FUNCTIONS:
            self.fail(
                node,
                f"{_shorten(fname)!r} is not an allowed function (allowed: {', '.join(sorted(FUNCTIONS))})",
            )
        if node.keywords:
            self.fail(node, f"keyword arguments are not allowed (in a call of {fname})")
        for arg in node.args:
            if isinstance(arg, ast.Starred):
                self.fail(arg, "starred arguments ('*') are not allowed")
        nargs = len(node.args)
        if fname in _VARIADIC:
            if nargs < 2:
                self.fail(node, f"{fname} takes at least 2 arguments, got {nargs}")
            self.minmax_args += nargs
            if self.minmax_args > MAX_MINMAX_ARGS:
                self.fail(node, f"too many min/max arguments (more than {MAX_MINMAX_ARGS} in one expression)")
        elif nargs != 1:
            self.fail(node, f"{fname} takes exactly 1 argument, got {nargs}")
        args = [self.build(arg) for arg in node.args]
        if fname in _VARIADIC:
            return self.minmax(node, fname, args)
        return self.unary_function(node, fname, args[0])

    def unary_function(self, node: ast.Call, fname: str, arg: _Term) -> _Term:
        v = arg.value
        if fname == "log" and v is not None and not v > 0.0:
            # log(0) = -inf, log(negative or nan) = nan, as NumPy gives.
            if v == 0.0:
                return _Term(sympy.S.NegativeInfinity, -math.inf)
            return _Term(sympy.S.NaN, math.nan)
        if fname == "sqrt" and v is not None and not v >= 0.0:
            return _Term(sympy.S.NaN, math.nan)
        builder, numeric = _unary_functions()[fname]
        value: float | None = None
        if v is not None:
            try:
                value = numeric(v)
            except OverflowError:
                self.fail(node, "this constant overflows a floating-point number")
            except ValueError:
                value = math.nan
        return self.check_constant(node, self.as_term(builder(arg.expr), value), v)

    def minmax(self, node: ast.Call, fname: str, args: list[_Term]) -> _Term:
        exprs = [a.expr for a in args]
        kind = sympy.Max if fname == "max" else sympy.Min
        if all(e.is_Number for e in exprs):
            expr = kind(*exprs)
        else:
            # Unevaluated, as a left fold of two-argument Max/Min: SymPy's
            # simplification and derivative of an n-argument Max/Min compare
            # every pair of arguments symbolically, a cost quadratic in n;
            # two arguments at a time it stays small.
            expr = exprs[0]
            for other in exprs[1:]:
                expr = kind(expr, other, evaluate=False)
        values = [a.value for a in args]
        known = [v for v in values if v is not None]
        value = None
        if len(known) == len(values):
            if any(math.isnan(v) for v in known):
                value = math.nan  # NumPy's maximum/minimum propagate nan
            else:
                value = (max if fname == "max" else min)(known)
        return _Term(expr, value)


def _divide(a: float, b: float) -> float:
    try:
        return a / b
    except ZeroDivisionError:
        return math.nan


def _unary_functions() -> dict[str, tuple[Callable[[Any], Any], Callable[[float], float]]]:
    """SymPy builder and float counterpart of each one-argument function."""
    return {
        "sin": (sympy.sin, math.sin),
        "cos": (sympy.cos, math.cos),
        "tan": (sympy.tan, math.tan),
        "exp": (sympy.exp, math.exp),
        "log": (sympy.log, math.log),
        "sqrt": (sympy.sqrt, math.sqrt),
        "tanh": (sympy.tanh, math.tanh),
        "abs": (sympy.Abs, abs),
    }


def parse_with_symbols(text: object, symbols: dict[str, sympy.Symbol], where: str) -> sympy.Expr:
    """[`parse_expression`][stlqp.core.expr_parse.parse_expression] with the symbols already made.

    Parameters
    ----------
    text : object
        The expression; anything but a string is refused.
    symbols : dict of str -> sympy.Symbol
        The declared names and their symbols, from
        [`make_symbols`][stlqp.core.expr_parse.make_symbols].
    where : str
        Prefix of error messages.

    Returns
    -------
    sympy.Expr

    Raises
    ------
    ExpressionError
        As [`parse_expression`][stlqp.core.expr_parse.parse_expression].
    """
    if not isinstance(text, str):
        refuse(where, f"an expression must be a string, got {type(text).__name__} {_shorten(repr(text))}")
    if len(text) > MAX_LENGTH:
        refuse(where, f"expression too long ({len(text)} characters, at most {MAX_LENGTH})")
    stripped = text.strip()
    column = len(text) - len(text.lstrip())
    if not stripped:
        refuse(where, "empty expression")
    try:
        with warnings.catch_warnings():
            # The parser may warn (SyntaxWarning for an invalid escape in a
            # string literal, say); such input is refused below anyway. Note
            # that catch_warnings swaps the warnings filters of the process
            # for the duration of the parse.
            warnings.simplefilter("ignore")
            tree = ast.parse(stripped, mode="eval")
    except SyntaxError as exc:
        line = exc.lineno or 1
        if not exc.offset:
            where_col = ""
        elif line == 1 and "\n" not in stripped:
            where_col = f" at column {column + exc.offset}"
        else:  # a multi-line string (a TOML \n escape or a triple-quoted value)
            where_col = f" at line {line}, column {exc.offset} of the expression"
        refuse(where, f"not a valid expression{where_col}: {exc.msg}")
    except (ValueError, RecursionError, MemoryError, OverflowError) as exc:
        refuse(where, f"not a valid expression: {type(exc).__name__}: {_shorten(str(exc), 80)}")
    count, depth = _measure(tree.body)
    if count > MAX_NODES:
        refuse(where, f"expression too large ({count} nodes, at most {MAX_NODES})")
    if depth > MAX_DEPTH:
        refuse(where, f"expression nested too deeply ({depth} levels, at most {MAX_DEPTH})")
    builder = _Builder(stripped, symbols, where, column)
    expr = builder.build(tree.body).expr
    if expr.has(sympy.S.ComplexInfinity, sympy.S.ImaginaryUnit):
        refuse(where, "the expression contains an infinite, undefined or complex constant")
    return expr


def parse_expression(text: str, names: Sequence[str], *, where: str = "") -> sympy.Expr:
    """Parse a whitelisted math expression into a SymPy expression, safely.

    Parameters
    ----------
    text : str
        The expression, for example ``"x**2 + y**2 - 1"``. Allowed: int and
        float literals, the names in ``names``, ``pi``, ``e``, ``+ - * / **``,
        unary ``-``/``+``, parentheses and calls of ``sin cos tan exp log
        sqrt tanh abs`` (one argument) and ``min max`` (two or more).
    names : sequence of str
        The declared state and input names that ``text`` may use.
    where : str, optional
        Location of the expression, prefixed to error messages, for example
        ``"sets.S1.expr"``.

    Returns
    -------
    sympy.Expr
        The expression in the real symbols [`make_symbols`][stlqp.core.expr_parse.make_symbols] gives.

    Raises
    ------
    ExpressionError
        If ``text`` is not a string, is empty, too long, too large or too
        deeply nested, is not valid syntax, or uses anything outside the
        whitelist (the message says what, and where). See the module
        docstring for the limits and the treatment of constants.

    Notes
    -----
    The text is parsed with `ast.parse`, which executes nothing, and
    the SymPy expression is built node by node; no ``eval``, ``sympify`` or
    ``parse_expr`` ever sees the text. ``log`` of a constant that is not
    positive is not an error: it takes NumPy's value (``-inf`` or ``nan``).

    Examples
    --------
    >>> parse_expression("x**2 + y*tanh(y)", ["x", "y"])
    x**2 + y*tanh(y)
    """
    symbols = make_symbols(names, where=where)
    return parse_with_symbols(text, {s.name: s for s in symbols}, where)
