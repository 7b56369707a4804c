"""One formula, three evaluations: plain floats, NumPy batches, and generated straight-line code.

A formula of stlqp (a set's ``h`` and ``dh/dx``, the Lie derivatives, a
formulation's QP rows) is written once, as a Python function of its inputs
and an *ops* object, using Python's arithmetic operators and the few
functions below. The same function then runs on

* `FLOAT_OPS`: one state as Python floats (the reference, cheap for the
  few-dimensional states here);
* `ARRAY_OPS`: NumPy arrays of one batch shape (many states at once);
* a [`CodeOps`][stlqp.core.kernel.CodeOps]: symbols whose operations *write* lines of Python, so
  that one run of the formula produces one straight-line function with every
  constant inlined (the controller's hot path), compiled by [`CodeOps.compile`][stlqp.core.kernel.CodeOps.compile].

Only numbers (``repr`` of finite floats) and names chosen here enter the
generated source; objects a formula cannot inline (a user's own set, a model
given as functions) are called through [`CodeOps.call`][stlqp.core.kernel.CodeOps.call]. See
``docs/architecture.md`` ("One row kernel").
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any, Protocol, cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["Ops", "FloatOps", "ArrayOps", "CodeOps", "Sym", "FLOAT_OPS", "ARRAY_OPS", "ArrayValue", "literal"]

#: Longest ``a + b + ...`` chain written as such in generated code; longer sums become
#: ``sum((a, b, ...))``: CPython compiles a chain as nested nodes and runs out of recursion
#: depth at a few thousand terms (a polytope of 3,000 facets, hundreds of keep sets).
_CHAIN_TERMS = 64


#: The types of the numbers a formula compares with 0 and 1 (its other values are arrays or symbols).
_NUMBERS = (int, float)


def _is_zero(value: object) -> bool:
    return isinstance(value, _NUMBERS) and value == 0.0


def _is_one(value: object) -> bool:
    return isinstance(value, (int, float)) and value == 1.0


def _is_minus_one(value: object) -> bool:
    return isinstance(value, (int, float)) and value == -1.0


#: A value of an `ArrayOps` evaluation: an array of the batch shape, or a float (constants stay floats).
ArrayValue = float | NDArray[np.float64]


class Ops(Protocol):
    """The functions a formula calls on its ``ops``, shared by `FloatOps`, `ArrayOps` and `CodeOps`.

    The values are floats, arrays or `Sym` depending on the implementation
    (hence ``Any`` here); each implementation types its own.
    """

    name: str
    #: Models with a symbolic form are evaluated through it ([`stlqp.core.dual.DualOps`][stlqp.core.dual.DualOps] only).
    inline_symbolic: bool

    def sqrt(self, v: Any) -> Any: ...

    def exp(self, v: Any) -> Any: ...

    def log(self, v: Any) -> Any: ...

    def log1p(self, v: Any) -> Any: ...

    def tanh(self, v: Any) -> Any: ...

    def atan(self, v: Any) -> Any: ...

    def sin(self, v: Any) -> Any: ...

    def cos(self, v: Any) -> Any: ...

    def abs(self, v: Any) -> Any: ...

    def hypot(self, values: Sequence[Any]) -> Any: ...

    def maximum(self, values: Sequence[Any]) -> Any: ...

    def total(self, values: Sequence[Any]) -> Any: ...

    def dot(self, coefficients: Sequence[Any], values: Sequence[Any]) -> Any: ...

    def where(self, condition: Any, if_true: Any, if_false: Any) -> Any: ...

    def divide_or_zero(self, values: Sequence[Any], denominator: Any) -> list[Any]: ...

    def call(self, fn: Callable[..., Any], *args: Any) -> Any: ...

    def call_set(self, region: Any, x: Sequence[Any]) -> tuple[Any, list[Any]]: ...

    def call_field(
        self,
        floats: Callable[[list[float]], tuple[list[float], list[list[float]]]],
        drift: Callable[[Any], Any],
        input_matrix: Callable[[Any], Any],
        x: Sequence[Any],
        m: int,
    ) -> tuple[list[Any], list[list[Any]]]: ...


class FloatOps:
    """The kernel's functions on Python floats (one state)."""

    name = "float"
    inline_symbolic = False

    @staticmethod
    def sqrt(v: float) -> float:
        return math.sqrt(v)

    @staticmethod
    def exp(v: float) -> float:
        return math.exp(v)

    @staticmethod
    def log(v: float) -> float:
        return math.log(v)

    @staticmethod
    def log1p(v: float) -> float:
        return math.log1p(v)

    @staticmethod
    def tanh(v: float) -> float:
        return math.tanh(v)

    @staticmethod
    def atan(v: float) -> float:
        return math.atan(v)

    @staticmethod
    def sin(v: float) -> float:
        return math.sin(v)

    @staticmethod
    def cos(v: float) -> float:
        return math.cos(v)

    @staticmethod
    def abs(v: float) -> float:
        return abs(v)

    @staticmethod
    def hypot(values: Sequence[float]) -> float:
        """Euclidean norm without overflow or underflow of the squares."""
        return math.hypot(*values)

    @staticmethod
    def maximum(values: Sequence[float]) -> float:
        """Largest value (a NaN operand still reaches the result through the formula using it)."""
        return max(values)

    @staticmethod
    def total(values: Sequence[Any]) -> Any:
        """Sum of ``values`` (0.0 for none)."""
        return sum(values, 0.0)

    @staticmethod
    def dot(coefficients: Sequence[Any], values: Sequence[Any]) -> Any:
        """``sum_i c_i v_i``, exact zeros skipped."""
        # `_is_zero` written out: a dual number's Lie derivatives of a team's state call this for every
        # coordinate of every tangent (hundreds of thousands of terms in one `stlqp check`)
        terms = [
            c * v
            for c, v in zip(coefficients, values)
            if not ((isinstance(c, _NUMBERS) and c == 0.0) or (isinstance(v, _NUMBERS) and v == 0.0))
        ]
        return sum(terms, 0.0)

    @staticmethod
    def where(condition: bool, if_true: Any, if_false: Any) -> Any:
        return if_true if condition else if_false

    @staticmethod
    def divide_or_zero(values: Sequence[float], denominator: float) -> list[float]:
        """Each ``value / denominator`` for ``denominator > 0``, else zeros (a gradient taken as 0 where it does not exist)."""
        if denominator > 0.0:
            return [v / denominator for v in values]
        return [0.0] * len(values)

    @staticmethod
    def call(fn: Callable[..., Any], *args: Any) -> Any:
        """An opaque function of the formula's inputs (a user's set, a model given as functions)."""
        return fn(*args)

    @staticmethod
    def call_set(region: Any, x: Sequence[Any]) -> tuple[Any, list[Any]]:
        """``h`` and ``dh/dx`` of a set without a formula, through its float method."""
        h, grad = region.value_and_gradient_list(list(x))
        return h, list(grad)

    @staticmethod
    def call_field(
        floats: Callable[[list[float]], tuple[list[float], list[list[float]]]],
        drift: Callable[[Any], Any],
        input_matrix: Callable[[Any], Any],
        x: Sequence[Any],
        m: int,
    ) -> tuple[list[Any], list[list[Any]]]:
        """``f(x)`` and ``g(x)`` of a model given as functions: ``floats`` for one state, the others for a batch."""
        f, g = floats(list(x))
        return list(f), [list(row) for row in g]


class ArrayOps:
    """The kernel's functions on NumPy arrays of one batch shape (constants stay floats)."""

    name = "array"
    inline_symbolic = False

    @staticmethod
    def sqrt(v: ArrayValue) -> ArrayValue:
        return np.sqrt(v)

    @staticmethod
    def exp(v: ArrayValue) -> ArrayValue:
        return np.exp(v)

    @staticmethod
    def log(v: ArrayValue) -> ArrayValue:
        return np.log(v)

    @staticmethod
    def log1p(v: ArrayValue) -> ArrayValue:
        return np.log1p(v)

    @staticmethod
    def tanh(v: ArrayValue) -> ArrayValue:
        return np.tanh(v)

    @staticmethod
    def atan(v: ArrayValue) -> ArrayValue:
        return np.arctan(v)

    @staticmethod
    def sin(v: ArrayValue) -> ArrayValue:
        return np.sin(v)

    @staticmethod
    def cos(v: ArrayValue) -> ArrayValue:
        return np.cos(v)

    @staticmethod
    def abs(v: ArrayValue) -> ArrayValue:
        return np.abs(v)

    @staticmethod
    def hypot(values: Sequence[ArrayValue]) -> ArrayValue:
        if len(values) == 1:
            return np.abs(values[0])
        out = np.hypot(values[0], values[1])
        for v in values[2:]:
            out = np.hypot(out, v)
        return out

    @staticmethod
    def maximum(values: Sequence[ArrayValue]) -> ArrayValue:
        return values[0] if len(values) == 1 else np.maximum.reduce(np.broadcast_arrays(*values))

    @staticmethod
    def total(values: Sequence[ArrayValue]) -> ArrayValue:
        return sum(values, 0.0)

    @staticmethod
    def dot(coefficients: Sequence[ArrayValue], values: Sequence[ArrayValue]) -> ArrayValue:
        return FloatOps.dot(coefficients, values)

    @staticmethod
    def where(condition: ArrayLike, if_true: ArrayLike, if_false: ArrayLike) -> NDArray[np.float64]:
        return np.where(condition, if_true, if_false)

    @staticmethod
    def divide_or_zero(values: Sequence[ArrayValue], denominator: ArrayValue) -> list[NDArray[np.float64]]:
        denominator = np.asarray(denominator, dtype=float)
        positive = denominator > 0.0
        out: list[NDArray[np.float64]] = []
        for v in values:
            v = np.broadcast_to(np.asarray(v, dtype=float), np.broadcast_shapes(np.shape(v), denominator.shape))
            out.append(np.divide(v, denominator, out=np.zeros(v.shape), where=positive))
        return out

    @staticmethod
    def call(fn: Callable[..., Any], *args: Any) -> Any:
        return fn(*args)

    @staticmethod
    def call_field(
        floats: Callable[[list[float]], tuple[list[float], list[list[float]]]],
        drift: Callable[[NDArray[np.float64]], ArrayLike],
        input_matrix: Callable[[NDArray[np.float64]], ArrayLike],
        x: Sequence[ArrayValue],
        m: int,
    ) -> tuple[list[NDArray[np.float64]], list[list[NDArray[np.float64]]]]:
        states = np.stack(np.broadcast_arrays(*x), axis=-1)
        F = np.asarray(drift(states), dtype=float)
        G = np.asarray(input_matrix(states), dtype=float)
        n = len(x)
        return [F[..., i] for i in range(n)], [[G[..., i, c] for c in range(m)] for i in range(n)]

    @staticmethod
    def call_set(region: Any, x: Sequence[ArrayValue]) -> tuple[NDArray[np.float64], list[NDArray[np.float64]]]:
        """``h`` and ``dh/dx`` of a set without a formula, through its NumPy method."""
        states = np.stack(np.broadcast_arrays(*x), axis=-1)
        h, grad = region.value_and_gradient(states)
        grad = np.asarray(grad, dtype=float)
        return np.asarray(h, dtype=float), [grad[..., i] for i in range(grad.shape[-1])]


def literal(value: float) -> str:
    """A finite float as source text that reads back exactly (parenthesised for signs)."""
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"cannot inline the non-finite constant {value}")
    return f"({value!r})"


class Sym:
    """A value of generated code: the name of a local variable (or a literal) of the program being written."""

    __slots__ = ("code", "ops")

    def __init__(self, code: str, ops: CodeOps) -> None:
        self.code = code
        self.ops = ops

    def _binary(self, op: str, other: object, reflected: bool = False) -> Sym:
        a, b = self.code, self.ops.text(other)
        if reflected:
            a, b = b, a
        return self.ops.let(f"{a} {op} {b}")

    def __add__(self, other: object) -> Sym:
        return self if _is_zero(other) else self._binary("+", other)

    def __radd__(self, other: object) -> Sym:
        return self if _is_zero(other) else self._binary("+", other, True)

    def __sub__(self, other: object) -> Sym:
        return self if _is_zero(other) else self._binary("-", other)

    def __rsub__(self, other: object) -> Sym:
        if _is_zero(other) and math.copysign(1.0, float(other)) < 0:  # type: ignore[arg-type]  # a number
            return -self  # -0.0 - v is exactly -v
        return self._binary("-", other, True)

    def __mul__(self, other: object) -> Sym:
        return self if _is_one(other) else self._binary("*", other)

    def __rmul__(self, other: object) -> Sym:
        return self if _is_one(other) else self._binary("*", other, True)

    def __truediv__(self, other: object) -> Sym:
        return self._binary("/", other)

    def __rtruediv__(self, other: object) -> Sym:
        return self._binary("/", other, True)

    def __pow__(self, other: object) -> Sym:
        return self._binary("**", other)

    def __neg__(self) -> Sym:
        return self.ops.let(f"-{self.code}")

    def __gt__(self, other: object) -> Sym:
        return self._binary(">", other)

    def __lt__(self, other: object) -> Sym:
        return self._binary("<", other)

    def __bool__(self) -> bool:
        raise TypeError("a generated value has no truth value; use ops.where")


class CodeOps:
    """The kernel's functions on [`Sym`][stlqp.core.kernel.Sym]: each operation appends a line to one function.

    Parameters
    ----------
    arguments : sequence of str
        The generated function's parameters.
    """

    name = "code"
    inline_symbolic = False
    #: The class of the values written (a subclass may write some shortcuts out).
    sym_class: type[Sym] = Sym

    def __init__(self, arguments: Sequence[str]) -> None:
        self.arguments = tuple(arguments)
        self.lines: list[str] = []
        self.namespace: dict[str, object] = {
            "sqrt": math.sqrt,
            "hypot": math.hypot,
            "exp": math.exp,
            "log": math.log,
            "log1p": math.log1p,
            "tanh": math.tanh,
            "atan": math.atan,
            "sin": math.sin,
            "cos": math.cos,
            "isfinite": math.isfinite,
            "fabs": math.fabs,
            "inf": math.inf,
        }
        self._count = 0
        self._written: dict[str, Sym] = {}

    # ------------------------------------------------------------ program text
    def text(self, value: object) -> str:
        """Source text of a value: a symbol's name or an inlined constant."""
        if isinstance(value, Sym):
            return value.code
        if isinstance(value, (bool, np.bool_)):
            return repr(bool(value))
        if isinstance(value, (int, float, np.floating, np.integer)):
            if math.isinf(value):  # a fixed name, like the functions below
                return "inf" if value > 0 else "(-inf)"
            return literal(float(value))
        raise TypeError(f"cannot write {type(value).__name__} into generated code")

    def let(self, expression: str) -> Sym:
        """Assign ``expression`` to a fresh local; its symbol (the earlier one for an expression written before).

        The generated code is straight-line and every operation is pure, so an
        expression already assigned has the same value: it is written once
        (common subexpressions, e.g. a ball's unit normal in its gradient and in
        the derivative of its norm).
        """
        known = self._written.get(expression)
        if known is not None:
            return known
        self._count += 1
        name = f"t{self._count}"
        self.lines.append(f"    {name} = {expression}")
        sym = self.sym_class(name, self)
        self._written[expression] = sym
        return sym

    def symbol(self, code: str) -> Sym:
        """A symbol for source text that needs no assignment (a parameter, an unpacked name)."""
        return self.sym_class(code, self)

    def line(self, text: str) -> None:
        """Append a statement."""
        self.lines.append(f"    {text}")

    def obj(self, value: object, prefix: str = "obj") -> str:
        """Make ``value`` available to the generated code under a fresh name."""
        self._count += 1
        name = f"_{prefix}{self._count}"
        self.namespace[name] = value
        return name

    def sum_text(self, parts: Sequence[str]) -> str:
        if not parts:
            return "0.0"
        if len(parts) <= _CHAIN_TERMS:
            return " + ".join(parts)
        return f"sum(({', '.join(parts)},))"

    def compile(self, name: str, filename: str) -> Callable[..., Any] | None:
        """The function written so far, compiled; its text is ``fn.source``.

        ``None`` when the source is too large for Python's compiler.
        """
        source = f"def {name}({', '.join(self.arguments)}):\n" + "\n".join(self.lines or ["    pass"]) + "\n"
        try:
            code = compile(source, filename, "exec")
        except (RecursionError, MemoryError, SyntaxError):
            return None
        namespace: dict[str, Any] = dict(self.namespace)  # exec binds the function in it
        exec(code, namespace)  # noqa: S102 - numbers and fixed names only (module docstring)
        fn = namespace[name]
        fn.source = source  # for inspection and tests
        return fn

    # ------------------------------------------------------------ functions
    def _call1(self, fn: str, v: Sym | float) -> Sym | float:
        if not isinstance(v, Sym):
            return getattr(FloatOps, fn)(float(v))
        return self.let(f"{fn}({v.code})")

    def sqrt(self, v: Sym | float) -> Sym | float:
        return self._call1("sqrt", v)

    def exp(self, v: Sym | float) -> Sym | float:
        return self._call1("exp", v)

    def log(self, v: Sym | float) -> Sym | float:
        return self._call1("log", v)

    def log1p(self, v: Sym | float) -> Sym | float:
        return self._call1("log1p", v)

    def tanh(self, v: Sym | float) -> Sym | float:
        return self._call1("tanh", v)

    def atan(self, v: Sym | float) -> Sym | float:
        return self._call1("atan", v)

    def sin(self, v: Sym | float) -> Sym | float:
        return self._call1("sin", v)

    def cos(self, v: Sym | float) -> Sym | float:
        return self._call1("cos", v)

    def abs(self, v: Sym | float) -> Sym | float:
        return self.let(f"abs({self.text(v)})") if isinstance(v, Sym) else abs(float(v))

    def hypot(self, values: Sequence[object]) -> Any:
        return self.let(f"hypot({', '.join(self.text(v) for v in values)})")

    def maximum(self, values: Sequence[object]) -> Any:
        if len(values) == 1:
            return values[0]
        return self.let(f"max({', '.join(self.text(v) for v in values)})")

    def total(self, values: Sequence[object]) -> Any:
        if not any(isinstance(v, Sym) for v in values):  # constants only: their sum, as a number
            return sum((float(cast(float, v)) for v in values), 0.0)
        syms = [self.text(v) for v in values if not _is_zero(v)]
        if not syms:
            return 0.0
        if len(syms) == 1 and isinstance(values[0], Sym):
            return next(v for v in values if not _is_zero(v))
        return self.let(self.sum_text(syms))

    def dot(self, coefficients: Sequence[object], values: Sequence[object]) -> Any:
        terms: list[tuple[bool, str]] = []  # (subtracted, text); constant +-1 factors written as a sign
        single: object = None
        for c, v in zip(coefficients, values):
            if _is_zero(c) or _is_zero(v):
                continue
            single = v if _is_one(c) else c if _is_one(v) else None
            if _is_one(c) or _is_one(v):
                terms.append((False, self.text(v if _is_one(c) else c)))
            elif _is_minus_one(c) or _is_minus_one(v):
                terms.append((True, self.text(v if _is_minus_one(c) else c)))
            else:
                terms.append((False, f"{self.text(c)} * {self.text(v)}"))
        if not terms:
            return 0.0
        if len(terms) == 1 and not terms[0][0] and isinstance(single, Sym):
            return single  # 1 * v: the symbol itself
        if any(minus for minus, _ in terms) and len(terms) <= _CHAIN_TERMS:
            first_minus, first = terms[0]
            text = ("-" if first_minus else "") + first
            text += "".join(f" {'-' if minus else '+'} {term}" for minus, term in terms[1:])
            return self.let(text)
        return self.let(self.sum_text([f"-{term}" if minus else term for minus, term in terms]))

    def where(self, condition: object, if_true: object, if_false: object) -> Any:
        return self.let(f"{self.text(if_true)} if {self.text(condition)} else {self.text(if_false)}")

    def divide_or_zero(self, values: Sequence[object], denominator: object) -> list[Any]:
        d = self.text(denominator)
        return [self.let(f"{self.text(v)} / {d} if {d} > 0.0 else 0.0") for v in values]

    def call(self, fn: Callable[..., Any], *args: object) -> Sym:
        """A call of an object the code cannot inline; ``args`` are symbols (or their names)."""
        name = self.obj(fn, "fn")
        return self.let(f"{name}({', '.join(a.code if isinstance(a, Sym) else str(a) for a in args)})")

    def call_set(self, region: Any, x: Sequence[object]) -> tuple[Sym, list[Sym]]:
        """``h`` and ``dh/dx`` of a set without a formula: a call of its float method."""
        result = self.call(region.value_and_gradient_list, "[" + ", ".join(self.text(v) for v in x) + "]")
        gradient = self.item(result, 1)
        return self.item(result, 0), [self.item(gradient, i) for i in range(len(x))]

    def call_field(self, floats, drift, input_matrix, x, m):  # noqa: ANN001 - see FloatOps.call_field
        result = self.call(floats, "[" + ", ".join(self.text(v) for v in x) + "]")
        f, g = self.item(result, 0), self.item(result, 1)
        n = len(x)
        return [self.item(f, i) for i in range(n)], [[self.item(g, i, c) for c in range(m)] for i in range(n)]

    def item(self, container: Sym, *index: int) -> Sym:
        """``container[i][j]...`` of a called object's result."""
        return self.let(container.code + "".join(f"[{i}]" for i in index))


#: The kernel's float functions (stateless, shared).
FLOAT_OPS = FloatOps()
#: The kernel's NumPy functions (stateless, shared).
ARRAY_OPS = ArrayOps()
