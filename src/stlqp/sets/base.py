"""The set interface ``S = {x | h(x) <= 0}`` and checks of the numbers that define sets.

``h <= 0`` inside (the paper's sign), ``h`` distance-like: ``docs/method.md``, "Conventions".
"""

from __future__ import annotations

import dataclasses
import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from stlqp.core.kernel import ARRAY_OPS, FLOAT_OPS, Ops
from stlqp.sets.pointcode import array_kernel, point_kernel


def as_vector(values: ArrayLike, name: str, length: int | None = None) -> NDArray[np.float64]:
    """Return ``values`` as a finite 1-D float array, or raise ``ValueError``.

    Parameters
    ----------
    values : array_like
        The numbers.
    name : str
        What the numbers are, used in the error message.
    length : int, optional
        Required length.
    """
    arr = np.asarray(values, dtype=float)
    if arr.ndim != 1:
        raise ValueError(f"{name} must be a list of numbers, got shape {arr.shape}")
    if length is not None and arr.shape[0] != length:
        raise ValueError(f"{name} must have {length} entries, got {arr.shape[0]}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr.tolist()}")
    return arr


def unit_rows(A: ArrayLike, b: ArrayLike, name: str) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Rows ``a_i . x <= b_i`` rescaled to ``|a_i| = 1`` (same half-spaces), or ``ValueError``.

    The norms are computed after dividing each row by its largest entry, so
    that rows like ``[1e200, 1e200]`` or ``[1e-300, 0]`` neither overflow nor
    underflow (``numpy.linalg.norm`` squares the entries first). A zero row,
    or an offset that is not finite after the rescaling, is an error naming
    ``name``.
    """
    A = np.atleast_2d(np.asarray(A, dtype=float))
    b = np.atleast_1d(np.asarray(b, dtype=float))
    scale = np.abs(A).max(axis=1)
    zero = np.flatnonzero(scale == 0.0)
    if zero.size:
        raise ValueError(
            f"{name}: row {int(zero[0])} of a is zero" if A.shape[0] > 1 else f"{name}: a must not be the zero vector"
        )
    scaled = A / scale[:, None]  # largest entry +-1
    r = np.sqrt(np.einsum("ij,ij->i", scaled, scaled))  # in [1, sqrt(n)]: |a| = scale * r, never formed
    unit_b = (b / scale) / r
    if not np.all(np.isfinite(unit_b)):
        raise ValueError(f"{name}: b / |a| is not a finite number (the row is badly scaled)")
    return scaled / r[:, None], unit_b


def positive_number(value: float, name: str) -> float:
    """``value`` as a positive finite float, or ``ValueError`` naming ``name``."""
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a positive finite number, got {value!r}") from None
    if not math.isfinite(value) or value <= 0.0:
        raise ValueError(f"{name} must be a positive finite number, got {value}")
    return value


class Set(ABC):
    """A closed set ``{x | h(x) <= 0}`` in ``R^dim``.

    Subclasses implement [`formula`][stlqp.sets.base.Set.formula] once (every evaluation derives from it,
    docs/architecture.md), or, for a set only NumPy can evaluate, ``value_and_gradient`` for states of
    shape ``(..., dim)``, which must accept a single state ``(dim,)``.
    """

    #: True when ``h`` is continuously differentiable (usable in a CLF/CBF row).
    smooth: bool = True
    #: True when ``|h(x)|`` never exceeds the distance from ``x`` to the boundary (docs/method.md,
    #: Conventions): margins and look-ahead tightenings are then distances. A set that is not says so.
    distance_like: bool = True
    #: True when ``h`` is a convex function (the reach rows of relative degree 2 need it,
    #: ``stlqp.control.highorder``); False unless a kind says so.
    convex: bool = False
    #: A number ``L`` with ``|dh/dx| <= L`` everywhere (so ``h`` is ``L``-Lipschitz), or ``None`` when not known.
    #: A signed distance has ``L = 1``. The controller's row pruning needs it (``stlqp.control.pruning``).
    gradient_bound: float | None = None

    @property
    @abstractmethod
    def dim(self) -> int:
        """Dimension of the ambient space."""

    # A kind of set gives ``h`` and ``dh/dx`` in one of two ways:
    # * ``formula(ops, x)``, written once with the kernel's operations (stlqp.core.kernel):
    #   every evaluation below (one state, a batch, the controller's generated code) derives from it;
    # * ``value_and_gradient(x)`` (or ``value`` and ``gradient``) in NumPy, for batches: such a set
    #   is called as an opaque object by the generated code (exact non-smooth sets, expression sets).
    def formula(self, ops: Ops, x: Sequence[Any]) -> tuple[Any, list[Any]]:
        """``h`` and ``dh/dx`` of the coordinates ``x`` with the kernel's operations ``ops``.

        The default calls the set's own NumPy or float methods as an opaque function.
        """
        return ops.call_set(self, x)

    def _has_formula(self) -> bool:
        return type(self).formula is not Set.formula

    def value(self, x: ArrayLike) -> NDArray[np.float64] | np.float64:
        """``h(x)`` for states ``x`` of shape ``(..., dim)``; shape ``(...)``."""
        if not self._has_formula():
            if type(self).value_and_gradient is Set.value_and_gradient:
                raise NotImplementedError(f"{type(self).__name__} defines neither formula nor value")
            return self.value_and_gradient(x)[0]
        x = np.asarray(x, dtype=float)
        if x.ndim < 2 or x.shape[-1] != self.dim or type(self).value_and_gradient is not Set.value_and_gradient:
            return self.value_and_gradient(x)[0]
        compiled = array_kernel(self, value_only=True)  # h alone: the same operations, without the gradient's
        if compiled is None:
            return self.value_and_gradient(x)[0]
        h = compiled(*[x[..., i] for i in range(self.dim)])
        return np.broadcast_to(h, x.shape[:-1]).astype(float, copy=True)

    def gradient(self, x: ArrayLike) -> NDArray[np.float64]:
        """``dh/dx`` for states of shape ``(..., dim)``; shape ``(..., dim)``."""
        if not self._has_formula() and type(self).value_and_gradient is Set.value_and_gradient:
            raise NotImplementedError(f"{type(self).__name__} defines neither formula nor gradient")
        return self.value_and_gradient(x)[1]

    def value_and_gradient(self, x: ArrayLike) -> tuple[NDArray[np.float64] | np.float64, NDArray[np.float64]]:
        """Both ``h(x)`` and ``dh/dx(x)`` for states of shape ``(..., dim)``."""
        if not self._has_formula():
            if type(self).value is Set.value or type(self).gradient is Set.gradient:
                raise NotImplementedError(f"{type(self).__name__} defines neither formula nor value and gradient")
            return self.value(x), self.gradient(x)
        x = np.asarray(x, dtype=float)
        if x.ndim == 0 or x.shape[-1] != self.dim:
            raise ValueError(f"states must have shape (..., {self.dim}), got {x.shape}")
        if x.ndim == 1:  # one state: plain floats are far cheaper than 0-d arrays
            h, grad = self._point_formula(x.tolist())
            return np.float64(h), np.array(grad, dtype=float)
        columns = [x[..., i] for i in range(self.dim)]
        compiled = array_kernel(self, value_only=False)
        h, grad = self.formula(ARRAY_OPS, columns) if compiled is None else compiled(*columns)
        shape = x.shape[:-1]
        gradient = np.stack([np.broadcast_to(g, shape) for g in grad], axis=-1)
        return np.broadcast_to(h, shape).astype(float, copy=True), gradient

    def value_and_gradient_list(self, x: list[float]) -> tuple[float, list[float]]:
        """``h`` and ``dh/dx`` at one state given as a list of floats, as Python numbers."""
        if not self._has_formula():
            h, g = self.value_and_gradient(np.asarray(x, dtype=float))
            return float(h), np.asarray(g, dtype=float).tolist()
        h, grad = self._point_formula(x)
        return float(h), [float(v) for v in grad]

    def _point_formula(self, x: list[float]) -> tuple[Any, list[Any]]:
        """The formula on the floats ``x``: compiled once the set was asked often (``stlqp.sets.pointcode``,
        the same numbers bit for bit), else on the float kernel."""
        compiled = point_kernel(self)
        if compiled is None or len(x) != self.dim:
            return self.formula(FLOAT_OPS, x)
        return compiled(*x)

    def contains(self, x: ArrayLike) -> NDArray[np.bool_] | np.bool_:
        """Boolean mask of the states with ``h(x) <= 0``."""
        return self.value(x) <= 0.0

    def complement(self) -> Set:
        """The closure of the complement, ``{x | -h(x) <= 0}``."""
        return Complement(self)

    def tightened(self, margin: float) -> Set:
        """The inner set ``{x | h(x) + margin <= 0}`` (at least ``margin`` inside)."""
        return Tightened(self, float(margin))

    def bounding_box(self) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
        """A box ``(lower, upper)`` containing the set, or ``None`` if unbounded."""
        return None

    def sampling_box(self) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
        """A finite box around the set to draw test states from (``bounding_box`` unless a kind knows better)."""
        return self.bounding_box()

    def describe(self) -> str:
        """One-line human description."""
        return repr(self)

    # Value equality and hashing over the dataclass fields, arrays compared by
    # value (the dataclass-generated __eq__ fails on NumPy arrays). Subclasses
    # are declared with ``eq=False`` so that these are used.
    def _identity(self) -> tuple:
        parts = []
        for f in dataclasses.fields(self):  # type: ignore[arg-type]  # every concrete Set is a dataclass, the ABC is not
            if not f.compare:
                continue
            value = getattr(self, f.name)
            if isinstance(value, np.ndarray):
                value = (value.shape, tuple(value.ravel().tolist()))
            elif isinstance(value, list):
                value = tuple(value)
            parts.append(value)
        return (type(self), tuple(parts))

    def __eq__(self, other: object) -> bool:
        if other is self:  # a set's parameters are finite numbers: it equals itself
            return True
        if type(other) is not type(self):
            return NotImplemented
        return self._identity() == other._identity()

    def __hash__(self) -> int:
        # kept after the first call: a set is a frozen value (its arrays are read at construction, as a
        # ball's centre list is), and a field of 1,000 obstacles is hashed by every controller's memo of
        # relative degrees, each hash walking the whole chain of complements and tightenings
        state = getattr(self, "__dict__", None)
        known = None if state is None else state.get("_hash")
        if known is None:
            known = hash(self._identity())
            if state is not None:
                object.__setattr__(self, "_hash", known)
        return known

    def __getstate__(self) -> Any:
        # without what was kept (kept_value): the hash of a kind (a class) differs from one process to the next
        state = getattr(self, "__dict__", None)
        if state is None:  # a kind of set with slots keeps nothing
            return super().__getstate__()  # object's (Python 3.11): the slots' state
        return {k: v for k, v in state.items() if k != "_hash" and not k.startswith("_kept_")}


def kept_value(region: Set, key: str, compute: Callable[[], Any]) -> Any:
    """``compute()`` once per set under ``key``, kept in the set's ``__dict__`` (a set is a frozen value):
    for what is asked again and again of each of 1,000 obstacles (its structure, its dependencies).
    Not compared, hashed or pickled; a set without a ``__dict__`` computes it each time."""
    state = getattr(region, "__dict__", None)
    if state is None:
        return compute()
    name = "_kept_" + key
    if name in state:
        return state[name]
    value = compute()
    object.__setattr__(region, name, value)
    return value


@dataclass(frozen=True, eq=False)
class Complement(Set):
    """Closure of the complement of ``inner``: ``h = -h_inner`` (an obstacle's outside)."""

    inner: Set

    @property
    def smooth(self) -> bool:  # type: ignore[override]  # read-only, from the inner set; a class attribute elsewhere
        return self.inner.smooth

    @property
    def distance_like(self) -> bool:  # type: ignore[override]  # from the inner set
        return self.inner.distance_like

    @property
    def gradient_bound(self) -> float | None:  # type: ignore[override]  # |d(-h)/dx| = |dh/dx|
        return self.inner.gradient_bound

    @property
    def dim(self) -> int:
        return self.inner.dim

    def formula(self, ops, x):
        h, grad = self.inner.formula(ops, x)
        return -h, [-g for g in grad]

    def complement(self) -> Set:
        return self.inner

    def sampling_box(self):
        return self.inner.sampling_box()  # states near the boundary: around the inner set

    def describe(self) -> str:
        return f"outside of ({self.inner.describe()})"


@dataclass(frozen=True, eq=False)
class Tightened(Set):
    """``{x | h_base(x) + margin <= 0}``: points at least ``margin`` inside ``base``.

    Sound because ``|h_base|`` never exceeds the distance to the boundary
    (distance-like ``h``: ``docs/method.md``, "Conventions"), so ``h_base <= -margin`` implies a distance of at
    least ``margin`` from the complement.
    """

    base: Set
    margin: float

    @property
    def smooth(self) -> bool:  # type: ignore[override]  # read-only, from the base set; a class attribute elsewhere
        return self.base.smooth

    @property
    def distance_like(self) -> bool:  # type: ignore[override]  # from the base set
        return self.base.distance_like

    @property
    def gradient_bound(self) -> float | None:  # type: ignore[override]  # h + margin: the same gradient
        return self.base.gradient_bound

    @property
    def convex(self) -> bool:  # type: ignore[override]  # h + margin is convex when h is
        return self.base.convex

    @property
    def dim(self) -> int:
        return self.base.dim

    def formula(self, ops, x):
        h, grad = self.base.formula(ops, x)
        return h + self.margin, grad

    def bounding_box(self):
        return self.base.bounding_box()

    def sampling_box(self):
        return self.base.sampling_box()

    def describe(self) -> str:
        return f"({self.base.describe()}) tightened by {self.margin:g}"
