r"""Smooth inner approximations of non-smooth sets, with a proved inclusion.

Problem solved
--------------
The CLF and CBF rows of the controller need a continuously differentiable
``h``; the sets of scenario 3 of Garg and Panagou (CDC 2019) are not smooth:
the square ``|x|_inf <= 2`` with the unit disk removed, and the diamonds
``|x - c_i|_1 <= 0.5``. Given an exact set ``E = {h_E <= 0}`` (the classes of
[`stlqp.sets.nonsmooth`][stlqp.sets.nonsmooth], intersections, complements and tightenings of
them, and any smooth [`stlqp.sets.base.Set`][stlqp.sets.base.Set]), [`smooth_inner`][stlqp.sets.smoothing.smooth_inner]
builds a ``C^1`` function ``h~`` with, for every ``x``:

* **inclusion**: ``h~(x) <= 0  =>  h_E(x) <= h~(x)``, so a margin reached in
  the smooth set is a margin in the exact set;
* **gap**: ``h_E(x) <= -gap  =>  h~(x) <= 0``, with the reported ``gap``;
* **1-Lipschitz**: ``|grad h~| <= 1`` when the smooth parts are (so ``h~``
  is distance-like, as in [`stlqp.sets.smooth`][stlqp.sets.smooth]).

The tool is the soft maximum of facet distances or parts (log-sum-exp;
Boyd and Vandenberghe, *Convex Optimization*, 2004, Sec. 3.1.5):

.. math:: \max_i h_i \le \mathrm{LSE}_k(h) = \tfrac1k \log \textstyle\sum_i e^{k h_i}
          \le \max_i h_i + \tfrac{\log N}{k},

with obstacles approximated from outside. The constructions, the proofs and
the gap bookkeeping: ``docs/method.md``, "Non-smooth sets and smooth inner
approximations".
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from stlqp.core.kernel import FLOAT_OPS
from stlqp.sets.base import Complement, Set, Tightened, as_vector, kept_value, positive_number, unit_rows
from stlqp.sets.composed import OnCoordinates
from stlqp.sets.nonsmooth import (
    Box,
    Intersection,
    NormBall,
    Polytope,
    common_bounding_box,
    polytope_bounding_box,
)
from stlqp.sets.smooth import Halfspace
from stlqp.sets.union import Union

__all__ = [
    "polytope_facets",
    "DEFAULT_TIGHTNESS",
    "SmoothApproximation",
    "SoftMaxAffine",
    "SoftL1Ball",
    "SoftMax",
    "smooth_inner",
]

#: Default soft-max sharpness ``k`` (1 / state unit). With it the square of
#: scenario 3 gets a gap bound ``log 4 / 50 = 0.028`` and the diamonds
#: ``2 log 2 / 50 = 0.028`` (5.6 % of their radius 0.5); pass a larger value
#: for smaller sets, a smaller one for gentler curvature (the boundary's
#: curvature at a rounded corner is of order ``k``).
DEFAULT_TIGHTNESS: float = 50.0


def _finite(value: float, name: str) -> float:
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value}")
    return value


def soft_maximum(ops, values, gradients, k: float, shift: float):
    """``(1/k) log sum_j exp(k v_j) - shift`` and its gradient ``sum_j w_j grad_j`` (softmax weights ``w``).

    Written once with the kernel's operations ([`stlqp.core.kernel`][stlqp.core.kernel]); the
    largest value is subtracted before the exponentials, so nothing overflows.
    """
    top = ops.maximum(values)
    weights = [ops.exp(k * (v - top)) for v in values]
    total = ops.total(weights)
    value = top + ops.log(total) / k - shift
    n = len(gradients[0])
    return value, [ops.dot(weights, [g[i] for g in gradients]) / total for i in range(n)]


@dataclass(frozen=True, eq=False)
class SoftMaxAffine(Set):
    """``h(x) = (1/k) log sum_i exp(k (a_i.x - b_i)) - shift`` with unit ``a_i``.

    The soft maximum of the signed distances to the hyperplanes ``a_i.x = b_i``:
    ``max_i (a_i.x - b_i) - shift <= h <= max_i (a_i.x - b_i) + log(N)/k - shift``,
    ``|grad h| <= 1``, ``C^infinity``. With ``shift = 0`` its zero-sublevel set
    lies inside the polytope ``{A x <= b}``; with ``shift = log(N)/k`` it
    contains it.

    Parameters
    ----------
    normals : array_like, shape (N, n)
        Rows ``a_i``, finite and non-zero; rescaled to unit length (with
        ``offsets``), which leaves the polytope unchanged.
    offsets : array_like, shape (N,)
        ``b_i``.
    k : float
        Sharpness, positive.
    shift : float, default 0
        Constant subtracted from the soft maximum.
    of_polytope : bool, default False
        The set stands for the polytope ``{A x <= b}`` (it is its smooth inner
        approximation, [`smooth_inner`][stlqp.sets.smoothing.smooth_inner]): a keep row of relative
        degree 2 may then keep the polytope facet by facet
        ([`polytope_facets`][stlqp.sets.smoothing.polytope_facets]).
    """

    convex = True  # log-sum-exp of affine functions

    normals: NDArray[np.float64]
    offsets: NDArray[np.float64]
    k: float
    shift: float = 0.0
    of_polytope: bool = field(default=False, compare=False)
    _rows_list: tuple = field(init=False, repr=False, compare=False)

    if TYPE_CHECKING:  # array_like parameters; __post_init__ stores them as float arrays

        def __init__(
            self, normals: ArrayLike, offsets: ArrayLike, k: float, shift: float = 0.0, of_polytope: bool = False
        ) -> None: ...

    def __post_init__(self) -> None:
        A = np.asarray(self.normals, dtype=float)
        if A.ndim != 2 or A.shape[0] == 0 or A.shape[1] == 0 or not np.all(np.isfinite(A)):
            raise ValueError(f"soft-max normals must be a finite non-empty matrix, got shape {A.shape}")
        b = as_vector(self.offsets, "soft-max offsets", A.shape[0])
        if np.any(np.abs(A).max(axis=1) == 0.0):
            raise ValueError("soft-max normals must not have a zero row")
        unit_A, unit_b = unit_rows(A, b, "soft-max")
        object.__setattr__(self, "normals", unit_A)
        object.__setattr__(self, "offsets", unit_b)
        object.__setattr__(self, "_rows_list", (unit_A.tolist(), unit_b.tolist()))
        object.__setattr__(self, "k", positive_number(self.k, "soft-max sharpness k"))
        object.__setattr__(self, "shift", _finite(self.shift, "soft-max shift"))

    @property
    def dim(self) -> int:
        return int(self.normals.shape[1])

    def formula(self, ops, x):
        rows, offsets = self._rows_list
        z = [ops.dot(a, x) - b for a, b in zip(rows, offsets)]  # signed distances to the facets
        return soft_maximum(ops, z, rows, self.k, self.shift)

    def bounding_box(self) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
        # {h <= 0} lies in {max_i (a_i.x - b_i) <= shift}.
        return polytope_bounding_box(self.normals, self.offsets + self.shift)

    def describe(self) -> str:
        return f"soft max (k = {self.k:g}) of {self.normals.shape[0]} facets, shift {self.shift:g}"


@dataclass(frozen=True, eq=False)
class SoftL1Ball(Set):
    """Soft maximum of the ``2^n`` facets of a 1-norm ball, in ``O(n)``.

    ``h(x) = (1/k) sum_j log(2 cosh(k z_j)) - r / sqrt(n) - shift`` with
    ``z = (x - c)/sqrt(n)``, which equals ``(1/k) log sum_s exp(k (s.(x - c) -
    r)/sqrt(n)) - shift`` over the sign vectors ``s`` (the product
    ``prod_j (e^{k z_j} + e^{-k z_j})`` expands into that sum). With
    ``m(x) = (|x - c|_1 - r)/sqrt(n)``: ``m - shift <= h <= m + n log(2)/k -
    shift``, gradient ``tanh(k z)/sqrt(n)`` of norm ``<= 1``, ``C^infinity``.
    Evaluated as ``log(2 cosh t) = |t| + log1p(exp(-2|t|))`` (no overflow).

    Parameters
    ----------
    center : array_like, shape (n,)
    radius : float
        Positive.
    k : float
        Sharpness, positive.
    shift : float, default 0
    """

    convex = True  # log-sum-exp of affine functions

    center: NDArray[np.float64]
    radius: float
    k: float
    shift: float = 0.0
    _root_n: float = field(init=False, repr=False, compare=False)
    _center_list: list = field(init=False, repr=False, compare=False)

    if TYPE_CHECKING:  # array_like parameters; __post_init__ stores them as float arrays

        def __init__(self, center: ArrayLike, radius: float, k: float, shift: float = 0.0) -> None: ...

    def __post_init__(self) -> None:
        center = as_vector(self.center, "soft 1-ball center")
        if center.shape[0] == 0:
            raise ValueError("soft 1-ball center must have at least one entry")
        object.__setattr__(self, "center", center)
        object.__setattr__(self, "radius", positive_number(self.radius, "soft 1-ball radius"))
        object.__setattr__(self, "k", positive_number(self.k, "soft-max sharpness k"))
        object.__setattr__(self, "shift", _finite(self.shift, "soft 1-ball shift"))
        object.__setattr__(self, "_root_n", math.sqrt(center.shape[0]))
        object.__setattr__(self, "_center_list", center.tolist())

    @property
    def dim(self) -> int:
        return int(self.center.shape[0])

    def formula(self, ops, x):
        k, root_n = self.k, self._root_n
        scale = k / root_n
        z = [(xi - ci) * scale for xi, ci in zip(x, self._center_list)]
        a = [ops.abs(zi) for zi in z]
        log_2cosh = ops.total([ai + ops.log1p(ops.exp(-2.0 * ai)) for ai in a])  # log(2 cosh z), no overflow
        value = log_2cosh / k - self.radius / root_n - self.shift
        return value, [ops.tanh(zi) / root_n for zi in z]

    def bounding_box(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        # {h <= 0} lies in {|x - c|_1 <= r + sqrt(n) shift} (when that is >= 0).
        reach = max(self.radius + self._root_n * self.shift, 0.0)
        return self.center - reach, self.center + reach

    def describe(self) -> str:
        return f"soft 1-ball (k = {self.k:g}) |x - {self.center.tolist()}|_1 <~ {self.radius:g}, shift {self.shift:g}"


@dataclass(frozen=True, eq=False)
class SoftMax(Set):
    """``h(x) = (1/k) log sum_j exp(k h_j(x)) - shift`` of smooth parts.

    ``max_j h_j - shift <= h <= max_j h_j + log(J)/k - shift``; the gradient
    ``sum_j w_j grad h_j`` (softmax weights) has norm at most
    ``max_j |grad h_j|``, so ``h`` is 1-Lipschitz when every part is. ``C^1``
    wherever every part is.

    Parameters
    ----------
    parts : iterable of Set
        Smooth sets of one dimension; stored as a tuple.
    k : float
        Sharpness, positive.
    shift : float, default 0
    """

    parts: tuple[Set, ...]
    k: float
    shift: float = 0.0

    @property
    def convex(self) -> bool:  # type: ignore[override]  # log-sum-exp of convex functions is convex
        return all(part.convex for part in self.parts)

    def __post_init__(self) -> None:
        parts = tuple(self.parts)
        if not parts:
            raise ValueError("soft max needs at least one part")
        for i, part in enumerate(parts):
            if not isinstance(part, Set):
                raise ValueError(f"soft-max part {i} is not a set: {part!r}")
            if not part.smooth:
                raise ValueError(f"soft-max part {i} is not smooth: {part.describe()}")
        dims = [part.dim for part in parts]
        if len(set(dims)) != 1:
            raise ValueError(f"soft-max parts must have the same dimension, got {dims}")
        object.__setattr__(self, "parts", parts)
        object.__setattr__(self, "k", positive_number(self.k, "soft-max sharpness k"))
        object.__setattr__(self, "shift", _finite(self.shift, "soft-max shift"))

    @property
    def dim(self) -> int:
        return self.parts[0].dim

    def formula(self, ops, x):
        pairs = [part.formula(ops, x) for part in self.parts]
        return soft_maximum(ops, [v for v, _ in pairs], [g for _, g in pairs], self.k, self.shift)

    def bounding_box(self) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
        if self.shift > 0.0:  # the parts' sets grow by an unknown amount
            return None
        # {h <= 0} lies in every part's set.
        return common_bounding_box(self.parts)

    def describe(self) -> str:
        inner = ", ".join(part.describe() for part in self.parts)
        return f"soft max (k = {self.k:g}, shift {self.shift:g}) of [{inner}]"


@dataclass(frozen=True)
class SmoothApproximation:
    """A smooth inner approximation and what is guaranteed about it.

    Attributes
    ----------
    exact : Set
        The exact set ``{h_E <= 0}`` (for the verifier).
    smooth : Set
        The smooth set ``{h~ <= 0}`` (for the controller), ``smooth = True``.
        Guarantee: ``h~(x) <= 0`` implies ``h_E(x) <= h~(x)``.
    gap : float
        Proved bound: ``h_E(x) <= -gap`` implies ``h~(x) <= 0``. ``0`` when the
        exact set was already smooth.
    gap_measured : float
        Largest ``-h_E`` found at sampled points of the exact set that are
        not strictly inside the smooth set (uniform samples around the set
        and points on the smooth boundary): a lower estimate of the smallest
        valid gap, at most ``gap``. ``nan`` when no bounded sampling region is
        known (e.g. the outside of a half-space) or sampling was switched off.
    method : str
        The construction used, in words.
    tightness : float
        The soft-max sharpness ``k`` used.
    """

    exact: Set
    smooth: Set
    gap: float
    gap_measured: float
    method: str
    tightness: float


@dataclass(frozen=True)
class _Approx:
    """A smooth approximation with its offset ``g`` and slope ``c`` (``docs/method.md``, "Gap bookkeeping")."""

    set: Set
    offset: float
    slope: float
    method: str

    @property
    def gap(self) -> float:
        return self.slope * self.offset


def _negate(s: Set) -> Set:
    return s.inner if isinstance(s, Complement) else Complement(s)


def _box_rows(
    center: NDArray[np.float64], half: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    n = center.shape[0]
    eye = np.eye(n)
    return np.vstack([eye, -eye]), np.concatenate([center + half, half - center])


def _polyhedral_rows(s: Set) -> tuple[NDArray[np.float64], NDArray[np.float64], bool] | None:
    """Unit facet rows of a box-like set, and whether its ``h`` is the Euclidean distance outside."""
    if isinstance(s, Box):
        return (*_box_rows(0.5 * (s.lower + s.upper), 0.5 * (s.upper - s.lower)), True)
    if isinstance(s, NormBall) and s.p == math.inf:
        return (*_box_rows(s.center, np.full(s.dim, s.radius)), True)
    if isinstance(s, Polytope):
        A, b = s.unit_rows
        return A, b, False
    return None


def _unsupported(s: Set) -> TypeError:
    return TypeError(
        f"no smooth approximation is known for {s.describe()} ({type(s).__name__}); supported: smooth sets, "
        "NormBall, Box, Polytope, Intersection, Union, Complement, Tightened and OnCoordinates of these"
    )


def _on_coordinates(s: OnCoordinates, part: _Approx) -> _Approx:
    """The approximation of a cylinder: that of its inner set, on the same coordinates (same ``h`` values)."""
    return _Approx(OnCoordinates(part.set, s.coordinates, s.state_dim, s.names), part.offset, part.slope, part.method)


def _inner(s: Set, k: float) -> _Approx:
    """Smooth ``h~`` with ``h~ <= 0 => h_E <= h~`` and ``h~ <= g + h_E/c`` where ``h_E <= 0``."""
    if s.smooth:
        return _Approx(s, 0.0, 1.0, f"smooth, used as is: {s.describe()}")
    if isinstance(s, OnCoordinates):
        return _on_coordinates(s, _inner(s.inner, k))
    rows = _polyhedral_rows(s)
    if rows is not None:
        A, b, _ = rows
        n_rows = A.shape[0]
        return _Approx(
            SoftMaxAffine(A, b, k, of_polytope=True), math.log(n_rows) / k, 1.0, f"log-sum-exp of {n_rows} facets"
        )
    if isinstance(s, NormBall) and s.p == 1.0:
        n = s.dim
        return _Approx(
            SoftL1Ball(s.center, s.radius, k),
            n * math.log(2.0) / k,
            1.0,
            f"log-sum-exp of the 2^{n} facets of a 1-ball (product of cosh)",
        )
    if isinstance(s, Intersection):
        parts = [_inner(part, k) for part in s.parts]
        if len(parts) == 1:
            return parts[0]
        offset = soft_maximum(FLOAT_OPS, [p.offset for p in parts], [[0.0] for _ in parts], k, 0.0)[0]
        slope = max(p.slope for p in parts)
        method = "log-sum-exp of [" + "; ".join(p.method for p in parts) + "]"
        return _Approx(SoftMax(tuple(p.set for p in parts), k), offset, slope, method)
    if isinstance(s, Complement):
        outer = _outer(s.inner, k)
        return _Approx(
            _negate(outer.set), outer.offset, outer.slope, f"outside of an outer approximation ({outer.method})"
        )
    if isinstance(s, Tightened):
        if s.margin < 0.0:
            raise ValueError(
                f"cannot build a smooth inner approximation of {s.describe()}: the margin {s.margin:g} is "
                "negative (a loosened non-smooth set); tighten by a margin >= 0"
            )
        base = _inner(s.base, k)
        offset = base.offset + s.margin * (1.0 - 1.0 / base.slope)
        return _Approx(Tightened(base.set, s.margin), offset, base.slope, f"({base.method}) tightened by {s.margin:g}")
    if isinstance(s, Union):  # the outside of the intersection of the parts' outsides (stlqp.sets.union)
        return _inner(_as_complement(s), k)
    raise _unsupported(s)


def _as_complement(s: Union) -> Complement:
    """``S_1 u ... u S_N`` as the complement of ``S_1^c n ... n S_N^c``: the same ``h = min_j h_j``."""
    return Complement(Intersection(tuple(_negate(part) for part in s.parts)))


def _outer(s: Set, k: float) -> _Approx:
    """Smooth ``h_O`` with ``h_O >= 0 => h_O <= h_X`` and ``h_O >= h_X/c - g`` where ``h_X >= 0``."""
    if s.smooth:
        return _Approx(s, 0.0, 1.0, f"smooth, used as is: {s.describe()}")
    if isinstance(s, OnCoordinates):
        return _on_coordinates(s, _outer(s.inner, k))
    rows = _polyhedral_rows(s)
    if rows is not None:
        A, b, euclidean_outside = rows
        n_rows = A.shape[0]
        offset = math.log(n_rows) / k
        slope = math.sqrt(s.dim) if euclidean_outside else 1.0
        return _Approx(
            SoftMaxAffine(A, b, k, shift=offset), offset, slope, f"log-sum-exp of {n_rows} facets minus log({n_rows})/k"
        )
    if isinstance(s, NormBall) and s.p == 1.0:
        n = s.dim
        offset = n * math.log(2.0) / k
        return _Approx(
            SoftL1Ball(s.center, s.radius, k, shift=offset),
            offset,
            math.sqrt(n),
            f"log-sum-exp of the 2^{n} facets of a 1-ball minus {n} log(2)/k",
        )
    if isinstance(s, Intersection):
        parts = [_outer(part, k) for part in s.parts]
        if len(parts) == 1:
            return parts[0]
        shift = math.log(len(parts)) / k
        offset = max(p.offset for p in parts) + shift
        slope = max(p.slope for p in parts)
        method = f"log-sum-exp minus log({len(parts)})/k of [" + "; ".join(p.method for p in parts) + "]"
        return _Approx(SoftMax(tuple(p.set for p in parts), k, shift=shift), offset, slope, method)
    if isinstance(s, Complement):
        inner = _inner(s.inner, k)
        return _Approx(
            _negate(inner.set), inner.offset, inner.slope, f"outside of an inner approximation ({inner.method})"
        )
    if isinstance(s, Tightened):
        if s.margin > 0.0:
            raise ValueError(
                f"cannot build a smooth outer approximation of {s.describe()} (needed for its complement): "
                f"the margin {s.margin:g} is positive; use the complement of the base set, tightened"
            )
        base = _outer(s.base, k)
        offset = base.offset - s.margin * (1.0 - 1.0 / base.slope)
        return _Approx(Tightened(base.set, s.margin), offset, base.slope, f"({base.method}) tightened by {s.margin:g}")
    if isinstance(s, Union):
        return _outer(_as_complement(s), k)
    raise _unsupported(s)


def polytope_facets(s: Set) -> tuple[Set, ...] | None:
    """The half-spaces whose intersection the smooth inner approximation ``s`` of a polytope stands for.

    For ``s`` a [`SoftMaxAffine`][stlqp.sets.smoothing.SoftMaxAffine] made by
    [`smooth_inner`][stlqp.sets.smoothing.smooth_inner] from a box or a polytope
    (``of_polytope``, no shift), possibly on some coordinates and tightened:
    one [`Halfspace`][stlqp.sets.smooth.Halfspace] per facet, wrapped the same
    way. Their intersection contains ``{h_s <= 0}`` (``max <= soft max``) and
    is the exact polytope, tightened as ``s`` is. A high-order CBF row per
    facet has no curvature, where the soft maximum's is ``k / 4`` where two facets meet.
    ``None`` for any other set.
    """
    if isinstance(s, Tightened):
        inner = polytope_facets(s.base)
        return None if inner is None else tuple(Tightened(f, s.margin) for f in inner)
    if isinstance(s, OnCoordinates):
        inner = polytope_facets(s.inner)
        return None if inner is None else tuple(OnCoordinates(f, s.coordinates, s.state_dim, s.names) for f in inner)
    if isinstance(s, SoftMaxAffine) and s.of_polytope and s.shift == 0.0:
        return tuple(Halfspace(a, b) for a, b in zip(s.normals, s.offsets))
    return None


def _sampling_box(s: Set) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
    """A box that holds the part of the boundary of ``s`` where the gap lives."""
    box = s.bounding_box()
    if box is not None:
        return box
    if isinstance(s, OnCoordinates):
        return s.sampling_box()
    if isinstance(s, Complement):
        return _sampling_box(s.inner)
    if isinstance(s, Tightened):
        return _sampling_box(s.base)
    if isinstance(s, Intersection):
        boxes = [b for b in (_sampling_box(part) for part in s.parts) if b is not None]
        if boxes:
            return np.min([lo for lo, _ in boxes], axis=0), np.max([hi for _, hi in boxes], axis=0)
    return None


def _project_to_boundary(s: Set, x: NDArray[np.float64], scale: float, iterations: int = 40) -> NDArray[np.float64]:
    """Newton steps ``x -= h grad / |grad|^2`` towards ``{h = 0}``; returns the converged points."""
    y = x.copy()
    for _ in range(iterations):
        h, g = s.value_and_gradient(y)
        g2 = np.einsum("...i,...i->...", g, g)
        ok = g2 > 1e-12
        step = np.where(ok, h / np.where(ok, g2, 1.0), 0.0)[..., None] * g
        length = np.linalg.norm(step, axis=-1, keepdims=True)
        step = step * np.minimum(1.0, scale / np.maximum(length, 1e-300))
        y = y - step
    h = s.value(y)
    return y[np.abs(h) <= 1e-10 * (1.0 + scale)]


def _measure(exact: Set, smooth: Set, gap: float, samples: int, seed: int) -> tuple[float, bool]:
    """Sampled gap and whether the smooth set looks empty while the exact one is not."""
    box = _sampling_box(exact)
    if box is None or samples <= 0:
        return math.nan, False
    lower, upper = (np.asarray(v, dtype=float) for v in box)
    extent = float(np.max(upper - lower))
    pad = 2.0 * gap + 0.05 * extent + 1e-9
    rng = np.random.default_rng(seed)
    x = rng.uniform(lower - pad, upper + pad, size=(samples, exact.dim))
    on_boundary = _project_to_boundary(smooth, x[: max(1, samples // 4)], scale=extent + 2.0 * pad)
    points = np.concatenate([x, on_boundary], axis=0)
    h_exact = np.asarray(exact.value(points), dtype=float)
    h_smooth = np.asarray(smooth.value(points), dtype=float)
    in_exact = h_exact <= 0.0
    missed = in_exact & (h_smooth >= 0.0)
    measured = float(np.max(-h_exact[missed])) if np.any(missed) else 0.0
    looks_empty = bool(np.any(in_exact)) and not bool(np.any(h_smooth <= 1e-12))
    return max(measured, 0.0), looks_empty


def smooth_inner(
    set_: Set,
    tightness: float | None = None,
    *,
    samples: int = 10_000,
    seed: int = 0,
) -> SmoothApproximation:
    """A continuously differentiable inner approximation of ``set_``.

    Parameters
    ----------
    set_ : Set
        The exact set: a smooth [`Set`][stlqp.sets.base.Set] (returned as is), a
        [`NormBall`][stlqp.sets.nonsmooth.NormBall], [`Box`][stlqp.sets.nonsmooth.Box],
        [`Polytope`][stlqp.sets.nonsmooth.Polytope],
        [`Intersection`][stlqp.sets.nonsmooth.Intersection], [`Union`][stlqp.sets.union.Union],
        [`Complement`][stlqp.sets.base.Complement] or [`Tightened`][stlqp.sets.base.Tightened]
        (margin ``>= 0``) built from these.
    tightness : float, optional
        Soft-max sharpness ``k > 0`` in 1 / state unit; default
        `DEFAULT_TIGHTNESS`. The gap bound scales as ``1/k``.
    samples : int, default 10000
        Number of random states used to measure the gap (0: skip).
    seed : int, default 0
        Seed of the sampling (the result is deterministic).

    Returns
    -------
    SmoothApproximation
        ``smooth`` with ``h~ <= 0 => h_E <= h~`` (inclusion, margins carry
        over), ``h_E <= -gap => h~ <= 0``, and ``|grad h~| <= 1`` when the
        smooth parts are 1-Lipschitz (proofs: ``docs/method.md``, "Non-smooth sets and smooth inner approximations").

    Raises
    ------
    TypeError
        For a kind of set with no known construction.
    ValueError
        For a non-positive ``tightness``, a tightened set with a negative
        margin (or a complement of one with a positive margin), or when the
        sampled smooth set is empty although the exact one is not (the gap is
        larger than the set: increase ``tightness``).
    """
    if not isinstance(set_, Set):
        raise TypeError(f"smooth_inner needs a Set, got {type(set_).__name__}")
    k = DEFAULT_TIGHTNESS if tightness is None else positive_number(tightness, "tightness")
    if isinstance(samples, bool) or int(samples) != samples or samples < 0:
        raise ValueError(f"samples must be a non-negative integer, got {samples!r}")
    if set_.smooth:
        return SmoothApproximation(set_, set_, 0.0, 0.0, "already smooth: used as is", k)
    # a set is a frozen value and the approximation a function of it and of (k, samples, seed): made once
    # per set (the spec's check and the schedule both ask, each a 2,500-point boundary projection)
    return kept_value(
        set_, f"smooth_inner {k!r} {int(samples)} {seed!r}", lambda: _smooth_inner(set_, k, int(samples), seed)
    )


def _smooth_inner(set_: Set, k: float, samples: int, seed: int) -> SmoothApproximation:
    approx = _inner(set_, k)
    gap = approx.gap
    measured, looks_empty = _measure(set_, approx.set, gap, samples, seed)
    if looks_empty:
        raise ValueError(
            f"the smooth inner approximation of {set_.describe()} is empty at tightness {k:g} "
            f"(gap bound {gap:.3g} exceeds the set's depth); increase tightness"
        )
    return SmoothApproximation(set_, approx.set, gap, measured, approx.method, k)
