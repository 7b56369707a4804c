"""Control-affine models ``x' = f(x) + g(x) u`` (paper, eq. (cont aff sys)).

Problem solved
--------------
The QP needs ``f(x)`` (shape ``(n,)``) and ``g(x)`` (shape ``(n, m)``) at the
current state, and the simulator needs ``f(x) + g(x) u``. A user gives the two
vector fields as functions; this module checks their shapes once, with a
clear error, and offers the ready models the paper uses: a single integrator
of any dimension (scenarios 2 and 3) and the unstable nonlinear system of
scenario 1.

The functions ``f`` and ``g`` of a [`ControlAffine`][stlqp.models.dynamics.ControlAffine] accept a state of
shape ``(n,)``. When ``vectorized`` is true they also accept a batch
``(..., n)`` and return ``(..., n)`` and ``(..., n, m)``; otherwise the
batched helpers loop. Conventions (the input polytope ``A_u u <= b_u``, the
paper's scenarios): ``docs/method.md``, "Conventions" and "Details the paper
leaves out".
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from stlqp.core.kernel import FLOAT_OPS, Ops
from stlqp.core.sympy_kernel import Unsupported, evaluate

__all__ = ["ControlAffine", "single_integrator", "paper_scenario1"]

#: ``f`` or ``g`` of a model: a state (or a batch) to an array.
VectorField = Callable[[NDArray[np.float64]], NDArray[np.float64]]
#: ``fg_list`` of a model: one state as a list to ``f`` as a list and ``g`` as a list of rows.
FieldLists = Callable[[list[float]], tuple[list[float], list[list[float]]]]


@dataclass(frozen=True)
class ControlAffine:
    """A control-affine system ``x' = f(x) + g(x) u``.

    Parameters
    ----------
    f : callable
        Drift, ``f(x) -> (n,)`` for ``x`` of shape ``(n,)``.
    g : callable
        Input matrix, ``g(x) -> (n, m)``.
    state_dim, input_dim : int
        ``n`` and ``m``.
    name : str
        Label for reports.
    vectorized : bool
        True when ``f`` and ``g`` accept batches ``(..., n)``.
    linear : tuple of ndarray, optional
        ``(A, B)`` when the model is linear, ``f(x) = A x`` and ``g(x) = B``;
        the simulator then integrates it exactly under a held input.
    fg_list : callable, optional
        ``fg_list(x) -> (f, g)`` for one state given as a list of floats,
        returning ``f`` as a list and ``g`` as a list of rows: the same
        functions in plain float arithmetic, for the controller's hot path
        (checked against ``f`` and ``g`` at construction).
    symbolic : tuple, optional
        ``(symbols, f, g)``: the state's SymPy symbols and ``f``, ``g`` as SymPy
        matrices, when the model is known symbolically (expression models);
        used for exact relative degrees ([`stlqp.control.reldeg`][stlqp.control.reldeg]).
    formula : callable, optional
        ``formula(ops, x) -> (f, g)``: the same ``f`` and ``g`` written with the row kernel's
        operations ([`stlqp.core.kernel`][stlqp.core.kernel]), like a set's ``formula``. Evaluators that
        must see into the model (dual numbers, for exact derivatives instead of central differences;
        intervals, for the Jacobian bounds of the inter-sample margin,
        [`stlqp.models.lipschitz`][stlqp.models.lipschitz]) use it; the controller's generated code still
        calls ``fg_list``. Checked against ``f`` and ``g`` at construction.
    """

    f: VectorField
    g: VectorField
    state_dim: int
    input_dim: int
    name: str = "custom"
    vectorized: bool = False
    linear: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None
    fg_list: FieldLists | None = None
    symbolic: tuple[Any, Any, Any] | None = field(default=None, repr=False, compare=False)
    formula: Callable[[Ops, list[Any]], tuple[list[Any], list[list[Any]]]] | None = field(
        default=None, repr=False, compare=False
    )
    _linear_lists: tuple[list[list[float]], list[list[float]]] | None = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not callable(self.f) or not callable(self.g):
            raise TypeError("f and g must be callables of the state")
        n, m = int(self.state_dim), int(self.input_dim)
        if n < 1 or m < 1:
            raise ValueError(f"state and input dimensions must be >= 1, got n={n}, m={m}")
        probe = np.full(n, 0.1234)
        fx = np.asarray(self.f(probe), dtype=float)
        gx = np.asarray(self.g(probe), dtype=float)
        if fx.shape != (n,):
            raise ValueError(f"f(x) must have shape ({n},), got {fx.shape}")
        if gx.shape != (n, m):
            raise ValueError(f"g(x) must have shape ({n}, {m}), got {gx.shape}")
        if self.fg_list is not None:
            f_l, g_l = self.fg_list(probe.tolist())
            same = np.allclose(np.asarray(f_l, dtype=float), fx, equal_nan=True) and np.allclose(
                np.asarray(g_l, dtype=float), gx, equal_nan=True
            )
            if not same:
                raise ValueError("fg_list does not match f and g")
        if self.formula is not None:
            f_k, g_k = self.formula(FLOAT_OPS, probe.tolist())
            same = np.allclose(np.asarray(f_k, dtype=float), fx, equal_nan=True) and np.allclose(
                np.asarray(g_k, dtype=float).reshape(n, m), gx, equal_nan=True
            )
            if not same:
                raise ValueError("formula does not match f and g")
        if self.linear is not None:
            A, B = (np.asarray(M, dtype=float) for M in self.linear)
            if A.shape != (n, n) or B.shape != (n, m):
                raise ValueError(f"linear model needs A of shape ({n}, {n}) and B of shape ({n}, {m})")
            if not (np.allclose(A @ probe, fx) and np.allclose(B, gx)):
                raise ValueError("linear (A, B) does not match f and g")
            object.__setattr__(self, "linear", (A, B))
        linear = None if self.linear is None else (self.linear[0].tolist(), self.linear[1].tolist())
        object.__setattr__(self, "_linear_lists", linear)

    @property
    def drift_free(self) -> bool:
        """The model is linear with ``f = 0``."""
        return self.linear is not None and not np.any(self.linear[0])

    @property
    def identity_input(self) -> bool:
        """The model is linear with ``g = I``."""
        return (
            self.linear is not None
            and self.linear[1].shape[0] == self.input_dim
            and np.array_equal(self.linear[1], np.eye(self.input_dim))
        )

    def vector_field(self, ops: Ops, x: list[Any]) -> tuple[list[Any] | None, list[list[Any]] | None]:
        """``f(x)`` and ``g(x)`` with the kernel's operations ([`stlqp.core.kernel`][stlqp.core.kernel]).

        ``None`` for ``f`` when the model is drift-free (``L_f h = 0``) and for
        ``g`` when it is the identity (``L_g h = dh/dx``). A linear model's
        matrices enter as constants (inlined by generated code, exact zeros
        skipped); other models are called through [`field_floats`][stlqp.models.dynamics.ControlAffine.field_floats] for
        one state and [`drift`][stlqp.models.dynamics.ControlAffine.drift] /
        [`input_matrix`][stlqp.models.dynamics.ControlAffine.input_matrix] for a batch.
        """
        if self._linear_lists is not None:
            A, B = self._linear_lists
            f = None if self.drift_free else [ops.dot(row, x) for row in A]
            return f, (None if self.identity_input else B)
        if self.formula is not None and ops.inline_symbolic:
            return self.formula(ops, x)
        if self.symbolic is not None and ops.inline_symbolic:
            try:
                return self._symbolic_field(ops, x)
            except Unsupported:
                pass  # through the model's functions below
        return ops.call_field(self.field_floats, self.drift, self.input_matrix, x, self.input_dim)

    def _symbolic_field(self, ops: Ops, x: list[Any]) -> tuple[list[Any], list[list[Any]]]:
        """``f(x)`` and ``g(x)`` from the symbolic form, evaluated with ``ops`` ([`stlqp.core.sympy_kernel`][stlqp.core.sympy_kernel])."""
        assert self.symbolic is not None
        symbols, F, G = self.symbolic
        values = dict(zip(symbols, x))
        memo: dict[Any, Any] = {}
        f = [evaluate(F[i], values, ops, memo) for i in range(self.state_dim)]
        g = [[evaluate(G[i, c], values, ops, memo) for c in range(self.input_dim)] for i in range(self.state_dim)]
        return f, g

    def field_floats(self, x: list[float]) -> tuple[list[float], list[list[float]]]:
        """``f(x)`` and ``g(x)`` at one state given as a list, as Python lists (``fg_list`` when given)."""
        if self.fg_list is not None:
            return self.fg_list(x)
        state = np.asarray(x, dtype=float)
        return self.drift(state).tolist(), self.input_matrix(state).tolist()

    def drift(self, x: ArrayLike) -> NDArray[np.float64]:
        """``f(x)`` for one state or a batch ``(..., n)``."""
        x = np.asarray(x, dtype=float)
        if x.ndim == 1 or self.vectorized:
            return np.asarray(self.f(x), dtype=float)
        flat = x.reshape(-1, self.state_dim)
        out = np.array([self.f(row) for row in flat], dtype=float)
        return out.reshape(x.shape)

    def input_matrix(self, x: ArrayLike) -> NDArray[np.float64]:
        """``g(x)`` for one state or a batch; shape ``(..., n, m)``."""
        x = np.asarray(x, dtype=float)
        if x.ndim == 1 or self.vectorized:
            return np.asarray(self.g(x), dtype=float)
        flat = x.reshape(-1, self.state_dim)
        out = np.array([self.g(row) for row in flat], dtype=float)
        return out.reshape(x.shape + (self.input_dim,))

    def rhs(self, x: ArrayLike, u: ArrayLike) -> NDArray[np.float64]:
        """``f(x) + g(x) u`` for one state or matching batches of states and inputs."""
        u = np.asarray(u, dtype=float)
        return self.drift(x) + np.einsum("...ij,...j->...i", self.input_matrix(x), u)


def single_integrator(dim: int = 2) -> ControlAffine:
    """``x' = u`` with ``x, u`` in ``R^dim`` (paper, scenarios 2 and 3)."""
    dim = int(dim)
    eye = np.eye(dim)

    def f(x: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.zeros_like(x)

    def g(x: NDArray[np.float64]) -> NDArray[np.float64]:
        if x.ndim == 1:
            return eye
        return np.broadcast_to(eye, x.shape[:-1] + (dim, dim))

    return ControlAffine(
        f,
        g,
        dim,
        dim,
        name=f"single_integrator({dim})",
        vectorized=True,
        linear=(np.zeros((dim, dim)), eye.copy()),
    )


def paper_scenario1() -> ControlAffine:
    """The unstable system of the paper's scenario 1 (Section V).

    ``x1' = -x2 + x1^2 + x1 u``, ``x2' = x1 + x2 tanh(x2) + x2 u``, ``u`` scalar.
    """

    def f(x: NDArray[np.float64]) -> NDArray[np.float64]:
        if x.ndim == 1:  # one state: plain floats are much cheaper than stacking
            x1, x2 = float(x[0]), float(x[1])
            return np.array([-x2 + x1 * x1, x1 + x2 * math.tanh(x2)])
        X1, X2 = x[..., 0], x[..., 1]
        return np.stack([-X2 + X1 * X1, X1 + X2 * np.tanh(X2)], axis=-1)

    def g(x: NDArray[np.float64]) -> NDArray[np.float64]:
        return x[..., :, None].copy()

    def fg_list(x: list[float]) -> tuple[list[float], list[list[float]]]:
        x1, x2 = x
        return [-x2 + x1 * x1, x1 + x2 * math.tanh(x2)], [[x1], [x2]]

    def formula(ops: Ops, x: list[Any]) -> tuple[list[Any], list[list[Any]]]:
        x1, x2 = x
        return [-x2 + x1 * x1, x1 + x2 * ops.tanh(x2)], [[x1], [x2]]

    return ControlAffine(f, g, 2, 1, name="paper_scenario1", vectorized=True, fg_list=fg_list, formula=formula)
