"""Control-affine models ``x' = f(x) + g(x) u`` whose ``f`` and ``g`` are written as text.

Problem solved
--------------
A spec file may give its model as expressions, ``f = ["-y", "x"]`` and
``g = [["1"], ["0"]]`` (the ``[system]`` table of the spec format,
docs/spec-format.md). [`expression_model`][stlqp.models.expression.expression_model] compiles them with
[`stlqp.core.expr`][stlqp.core.expr] (a whitelist parser, never ``eval``) into a
[`ControlAffine`][stlqp.models.dynamics.ControlAffine].

Key points
----------
* ``f`` and ``g`` are vectorised NumPy functions of the state; the same
  expressions in plain floats serve the controller's hot path (``fg_list``).
* A model with ``f(x) = A x`` and a constant ``g = B`` is recognised
  symbolically and carries ``linear = (A, B)``, which the simulator
  integrates exactly under a held input.
* Every error is an [`ExpressionModelError`][stlqp.models.expression.ExpressionModelError] that names the offending
  entry (``system.f[0]``, ``system.g[1][0]``) or the model as a whole.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, cast

import numpy as np
from numpy.typing import NDArray

from stlqp.core.expr_names import ExpressionError, check_names
from stlqp.models.dynamics import ControlAffine, VectorField

if TYPE_CHECKING:
    import sympy

    from stlqp.core.expr import Compiled, ExpressionFunction

__all__ = ["ExpressionModelError", "expression_model"]


class ExpressionModelError(ExpressionError):
    """An expression model that cannot be built: which entry, and what is wrong.

    Parameters
    ----------
    key : str
        Dotted key of the offending entry: ``WHERE.f[i]``, ``WHERE.g[i][j]``
        (or ``WHERE.f``, ``WHERE.g`` for the list as a whole), or ``WHERE``
        when the compiled functions do not make a valid model.
    message : str
        What is wrong, without the key.
    """

    def __init__(self, key: str, message: str) -> None:
        super().__init__(f"{key}: {message}" if key else message)
        self.key = key
        self.message = message

    def __reduce__(self) -> tuple[Any, ...]:
        return (type(self), (self.key, self.message))


def _dotted(where: str, name: str) -> str:
    return f"{where}.{name}" if where else name


def _refused(exc: ExpressionError, key: str) -> ExpressionModelError:
    """``exc`` (whose text starts with the prefix ``key`` it was compiled with) split into key and message."""
    text = str(exc)
    if text.startswith(key):
        where, _, message = text.partition(": ")
        return ExpressionModelError(where, message)
    return ExpressionModelError(key, text)


def _compiled(compile_: Callable[..., Compiled], texts: Any, state: tuple[str, ...], key: str) -> Compiled:
    """``compile_(texts, state, key)``, an [`ExpressionModelError`][stlqp.models.expression.ExpressionModelError] for an
    expression refused."""
    try:
        return compile_(texts, state, key)
    except ExpressionError as exc:
        raise _refused(exc, key) from None


@dataclass(frozen=True)
class _ExpressionFG:
    """``ControlAffine.fg_list`` of an expression model: ``f`` and ``g`` in plain floats.

    ``ExpressionFunction.floats`` (Python's ``math``, NumPy's values wherever
    the two would differ); picklable, unlike a closure.
    """

    f: ExpressionFunction
    g: ExpressionFunction
    input_dim: int

    def __call__(self, x: list[float]) -> tuple[list[float], list[list[float]]]:
        flat = self.g.floats(x)
        m = self.input_dim
        return self.f.floats(x), [flat[i : i + m] for i in range(0, len(flat), m)]


def _linear_part(
    f: sympy.ImmutableMatrix, g: sympy.ImmutableMatrix, symbols: tuple[sympy.Symbol, ...]
) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
    """``(A, B)`` when ``f(x) = A x`` and ``g(x) = B`` with finite constant entries, else ``None``."""
    jac = f.jacobian(list(symbols))
    at_zero = f.subs({s: 0 for s in symbols})
    if jac.free_symbols or g.free_symbols or not all(v == 0 for v in at_zero):
        return None
    try:
        A, B = np.array(jac.tolist(), dtype=float), np.array(g.tolist(), dtype=float)
    except (TypeError, ValueError):  # pragma: no cover - constants that are not real numbers
        return None
    if not (np.all(np.isfinite(A)) and np.all(np.isfinite(B))):
        return None
    return A, B


#: A number as a spec's ``g`` may write it: digits, an optional fraction and sign (no exponent, no names).
_PLAIN_NUMBER = re.compile(r"-?[0-9]{1,15}(\.[0-9]{1,15})?")


@dataclass(frozen=True)
class _Selection:
    """``f`` or ``g`` of a plain linear model (``_plain_linear``) on states ``(n,)`` or ``(..., n)``: each entry
    a state coordinate (``sources[k] >= 0``) or the constant ``constants[k]``, in the shape ``shape``; the
    values the compiled expressions give (a coordinate copied, a constant as a float)."""

    sources: tuple[int, ...]
    constants: tuple[float, ...]
    shape: tuple[int, ...]

    def __call__(self, x: Any) -> NDArray[np.float64]:
        arr = np.asarray(x, dtype=float)
        flat = np.empty(arr.shape[:-1] + (len(self.sources),))
        for k, (i, c) in enumerate(zip(self.sources, self.constants)):
            flat[..., k] = arr[..., i] if i >= 0 else c
        return flat.reshape(arr.shape[:-1] + self.shape)


def _plain_linear(
    state_names: Sequence[str], input_names: Sequence[str], f_texts: Sequence[str], g_texts: Sequence[Sequence[str]]
) -> ControlAffine | None:
    """The model without SymPy when every ``f_i`` is a state name or ``0`` and every ``g_ij`` a plain number
    (a double integrator: ``f = ["vx", "vy", "0", "0"]``), else ``None`` (the general path, which also gives
    every error). The same model as the general path: ``f(x) = A x`` with one 1 per row that names a state,
    the constant ``g = B``, ``linear = (A, B)``; its exact relative degrees come from ``(A, B)``
    (``stlqp.core.symbolic``)."""
    try:
        state = check_names(state_names)
    except ExpressionError:
        return None
    n, m = len(state), len(input_names)
    texts = [t for t in f_texts] + [t for row in g_texts for t in row] if len(f_texts) == n else []
    if not texts or not all(isinstance(t, str) for t in texts) or m < 1:
        return None
    if len(g_texts) != n or any(isinstance(row, str) or len(row) != m for row in g_texts):
        return None
    index = {name: i for i, name in enumerate(state)}
    sources = [index.get(t, -1) for t in f_texts]
    if any(i < 0 and t != "0" for i, t in zip(sources, f_texts)):
        return None
    if not all(_PLAIN_NUMBER.fullmatch(t) for row in g_texts for t in row):
        return None
    A = np.zeros((n, n))
    for row, i in enumerate(sources):
        if i >= 0:
            A[row, i] = 1.0
    B = np.array([[float(t) for t in row] for row in g_texts], dtype=float)
    f = _Selection(tuple(sources), (0.0,) * n, (n,))
    g = _Selection((-1,) * (n * m), tuple(B.ravel().tolist()), (n, m))
    return ControlAffine(f, g, n, m, name="expression model", vectorized=True, linear=(A, B))


def expression_model(
    state_names: Sequence[str],
    input_names: Sequence[str],
    f_texts: Sequence[str],
    g_texts: Sequence[Sequence[str]],
    *,
    where: str = "",
) -> ControlAffine:
    """Compile ``f`` and ``g`` given as expressions into a control-affine model.

    Parameters
    ----------
    state_names : sequence of str
        The ``n`` state names, in order: the variables of the expressions.
    input_names : sequence of str
        The ``m`` input names, one per column of ``g`` (only their number is used).
    f_texts : sequence of str
        The drift, one expression per state.
    g_texts : sequence of sequence of str
        The input matrix, ``n`` rows of ``m`` expressions.
    where : str, optional
        Prefix of the keys in errors: ``f`` is reported as ``WHERE.f``, ``g``
        as ``WHERE.g`` (a spec file uses ``"system"``).

    Returns
    -------
    ControlAffine
        Named ``"expression model"``, vectorised; with ``linear = (A, B)``
        when the model is linear, else with ``fg_list`` (plain floats).

    Raises
    ------
    ExpressionModelError
        For an expression refused by [`stlqp.core.expr`][stlqp.core.expr] (key
        ``WHERE.f[i]`` or ``WHERE.g[i][j]``), a ``g`` without one column per
        input (key ``WHERE.g``), or compiled functions that do not make a
        valid [`ControlAffine`][stlqp.models.dynamics.ControlAffine] (key ``WHERE``).
    """
    fast = _plain_linear(state_names, input_names, f_texts, g_texts)
    if fast is not None:  # a double integrator's "vx" and "1": no SymPy needed
        return fast
    from stlqp.core.expr import compile_matrix, compile_vector, make_symbols  # SymPy: only for expression models

    state = tuple(state_names)
    f_key, g_key = _dotted(where, "f"), _dotted(where, "g")
    fc = _compiled(compile_vector, f_texts, state, f_key)
    gc = _compiled(compile_matrix, g_texts, state, g_key)
    n, m = len(state), len(input_names)
    if gc.expr.cols != m:
        columns = "1 column" if gc.expr.cols == 1 else f"{gc.expr.cols} columns"
        raise ExpressionModelError(g_key, f"has {columns}, expected {m} (one per input)")
    linear = _linear_part(fc.expr, gc.expr, make_symbols(state))
    try:
        return ControlAffine(
            cast(VectorField, fc.function),  # a vector and a matrix expression: arrays, never a scalar
            cast(VectorField, gc.function),
            n,
            m,
            name="expression model",
            vectorized=True,
            linear=linear,
            fg_list=None if linear is not None else _ExpressionFG(fc.function, gc.function, m),
            symbolic=(make_symbols(state), fc.expr, gc.expr),
        )
    except (TypeError, ValueError) as exc:
        raise ExpressionModelError(where, str(exc)) from exc
