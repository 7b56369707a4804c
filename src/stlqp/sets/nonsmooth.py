"""Exact non-smooth sets: norm balls, boxes, polytopes and their intersections.

Problem solved
--------------
The verifier must evaluate the robustness of the *original* specification on
the *exact* sets. Scenario 3 of Garg and Panagou (CDC 2019) uses such sets:
the square safe region ``|x|_inf <= 2`` (the infinity-norm reading: the
paper's 1-norm ball of radius 2 cannot contain the targets) with the unit
disk cut out, and the diamond targets ``C_i = {|x - c_i|_1 <= 0.5}``. Their
``h`` has kinks, so they are flagged ``smooth = False``; the controller
replaces them by the smooth inner approximations of
[`stlqp.sets.smoothing`][stlqp.sets.smoothing], the verifier uses the classes below.

Every ``h`` here is distance-like (``|h(x)|`` never exceeds the Euclidean
distance to the boundary), proved in each class docstring: exact signed
distance for [`NormBall`][stlqp.sets.nonsmooth.NormBall] (``p`` in 1, 2, inf) and [`Box`][stlqp.sets.nonsmooth.Box];
``h = max_i (a_i.x - b_i)/|a_i|``, exact inside and a lower bound outside,
for [`Polytope`][stlqp.sets.nonsmooth.Polytope] ``{A x <= b}``; ``h = max_j h_j`` for
[`Intersection`][stlqp.sets.nonsmooth.Intersection]. Complements are
[`stlqp.sets.base.Complement`][stlqp.sets.base.Complement]. ``gradient`` returns a subgradient (that of the active
piece), so that code that asks still works; these sets are meant for verification, not for
CBF/CLF rows. See ``docs/method.md``, "Non-smooth sets and smooth inner
approximations".
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from stlqp.core.bounds import axis_bounds
from stlqp.sets.base import Set, as_vector, positive_number, unit_rows

__all__ = [
    "NormBall",
    "Box",
    "Polytope",
    "Intersection",
    "polytope_bounding_box",
    "checked_parts",
    "active_part",
]


def _states(x: ArrayLike, dim: int, what: str) -> NDArray[np.float64]:
    """``x`` as a float array of shape ``(..., dim)``, or ``ValueError``."""
    arr = np.asarray(x, dtype=float)
    if arr.ndim == 0 or arr.shape[-1] != dim:
        raise ValueError(f"{what} is {dim}-dimensional; states must have shape (..., {dim}), got {arr.shape}")
    return arr


def _norm_order(p: object) -> float:
    """Validate the order ``p`` of a norm ball: 1, 2 or infinity ("inf")."""
    message = f"norm ball p must be 1, 2 or 'inf', got {p!r}"
    if isinstance(p, bool):
        raise ValueError(message)
    if isinstance(p, str):
        text = p.strip().lower()
        if text in ("inf", "infinity", "+inf"):
            return math.inf
        try:
            p = float(text)
        except ValueError:
            raise ValueError(message) from None
    try:
        order = float(p)  # type: ignore[arg-type]  # any object: float() raising is the check
    except (TypeError, ValueError):
        raise ValueError(message) from None
    if order not in (1.0, 2.0, math.inf):
        raise ValueError(message)
    return order


def checked_parts(parts: object, what: str) -> tuple[Set, ...]:
    """The parts of an intersection or a union as a tuple, or ``ValueError`` (at least one set, one dimension)."""
    if isinstance(parts, Set):
        raise ValueError(f"{what} parts must be a list of sets, got a single set")
    try:
        found = tuple(parts) if isinstance(parts, Iterable) else None
    except TypeError:
        found = None
    if found is None:
        raise ValueError(f"{what} parts must be a list of sets, got {parts!r}")
    if not found:
        raise ValueError(f"{what} needs at least one part")
    for i, part in enumerate(found):
        if not isinstance(part, Set):
            raise ValueError(f"{what} part {i} is not a set: {part!r}")
    dims = [part.dim for part in found]
    if len(set(dims)) != 1:
        raise ValueError(f"{what} parts must have the same dimension, got {dims}")
    return found


def active_part(
    parts: Sequence[Set], x: NDArray[np.float64], *, largest: bool
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``max_j h_j`` (``largest``) or ``min_j h_j`` of the parts at ``x``, with the active part's gradient."""
    pairs = [part.value_and_gradient(x) for part in parts]
    values = np.stack([np.asarray(v, dtype=float) for v, _ in pairs], axis=-1)
    grads = np.stack([np.broadcast_to(np.asarray(g, dtype=float), x.shape) for _, g in pairs], axis=-2)
    active = np.argmax(values, axis=-1) if largest else np.argmin(values, axis=-1)
    value = np.take_along_axis(values, active[..., None], axis=-1)[..., 0]
    grad = np.take_along_axis(grads, active[..., None, None], axis=-2)[..., 0, :]
    return value, grad


def common_bounding_box(parts: Iterable[Set]) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
    """A box containing the intersection of ``parts``: the overlap of their bounded boxes.

    ``None`` when no part is bounded. An empty overlap is returned as the
    degenerate box at its lower corner.
    """
    boxes = [box for box in (part.bounding_box() for part in parts) if box is not None]
    if not boxes:
        return None
    lower = np.max([lo for lo, _ in boxes], axis=0)
    upper = np.min([hi for _, hi in boxes], axis=0)
    return lower, np.maximum(upper, lower)


def polytope_bounding_box(A: ArrayLike, b: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
    """Smallest box containing ``{x | A x <= b}``, by ``2 n`` linear programs.

    Parameters
    ----------
    A : array_like, shape (N, n)
        Constraint matrix.
    b : array_like, shape (N,)
        Right-hand side.

    Returns
    -------
    (lower, upper) or None
        ``None`` when the polytope is unbounded or empty.
    """
    box = axis_bounds(A, b)  # every row on one coordinate: the bounds themselves, no linear program
    if box is not None:
        finite = bool(np.all(np.isfinite(box[0])) and np.all(np.isfinite(box[1])))
        return box if finite and not np.any(box[0] > box[1]) else None
    from scipy.optimize import linprog  # local import: keep module import cheap

    A = np.asarray(A, dtype=float)
    b = np.asarray(b, dtype=float)
    n = A.shape[1]
    lower = np.empty(n)
    upper = np.empty(n)
    for i in range(n):
        for sign, out in ((1.0, lower), (-1.0, upper)):
            cost = np.zeros(n)
            cost[i] = sign
            res = linprog(cost, A_ub=A, b_ub=b, bounds=[(None, None)] * n, method="highs")
            if res.status != 0:  # 2 infeasible, 3 unbounded, anything else: no box
                return None
            out[i] = res.x[i]
    return lower, upper


@dataclass(frozen=True, eq=False)
class NormBall(Set):
    """Norm ball ``|x - center|_p <= radius`` for ``p`` in 1, 2, infinity.

    ``h`` is the exact signed Euclidean distance to the boundary (negative
    inside), so ``|h|`` equals the distance and ``-h`` is an exact margin.
    With ``d = x - center`` and ``r = radius``:

    * ``p = 2``: ``h = |d|_2 - r``. This is [`stlqp.sets.smooth.Ball`][stlqp.sets.smooth.Ball], and like
      it the set is flagged smooth (gradient 0 at the centre).
    * ``p = inf`` (a cube of half-width ``r``): with ``q = |d| - r``
      componentwise, ``h = |max(q, 0)|_2 + min(max_j q_j, 0)``. Inside, the cube
      is the polytope ``{+-d_j <= r}`` with unit normals, where
      [`Polytope`][stlqp.sets.nonsmooth.Polytope] proves ``-max_j q_j`` is the exact distance to the
      boundary. Outside, the nearest point of a box is the coordinatewise clip
      (the squared distance separates over coordinates), at distance
      ``|max(q, 0)|_2``.
    * ``p = 1`` (a cross-polytope): inside, ``h = (|d|_1 - r)/sqrt(n)``. The
      1-ball is the polytope ``{s.d <= r, s in {-1, 1}^n}`` whose rows have
      norm ``sqrt(n)``, so by [`Polytope`][stlqp.sets.nonsmooth.Polytope] this is the exact distance
      inside, ``max_s (s.d - r)/sqrt(n)``. Outside, ``h = |d - P(d)|_2`` with
      ``P`` the Euclidean projection onto the 1-ball, computed exactly by the
      sort-and-threshold algorithm of Held, Wolfe and Crowder (1974) and
      Duchi, Shalev-Shwartz, Singer and Chandra, "Efficient projections onto
      the l1-ball for learning in high dimensions", ICML 2008 (Fig. 1):
      ``O(n log n)`` per state, vectorised.

    The set is flagged ``smooth = False`` for ``p`` in 1, inf. The gradient is
    the gradient of the distance outside, ``(x - P(x))/|x - P(x)|``, and
    inside the gradient of the active facet (``sign(d_j) e_j`` for the largest
    ``q_j``; ``sign(d)/sqrt(n)`` for ``p = 1``): a subgradient of this convex
    ``h`` everywhere, with ``sign(0) = 0``.

    Parameters
    ----------
    center : array_like, shape (n,)
        Centre, finite.
    radius : float
        Radius, positive and finite.
    p : {1, 2, inf, "inf"}
        Order of the norm; stored as a float (``math.inf`` for infinity).
    """

    center: NDArray[np.float64]
    radius: float
    p: float = 2.0

    if TYPE_CHECKING:  # array_like parameters; __post_init__ stores them as float arrays

        def __init__(self, center: ArrayLike, radius: float, p: float | str = 2.0) -> None: ...

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", as_vector(self.center, "norm ball center"))
        object.__setattr__(self, "radius", positive_number(self.radius, "norm ball radius"))
        object.__setattr__(self, "p", _norm_order(self.p))
        if self.center.shape[0] == 0:
            raise ValueError("norm ball center must have at least one entry")

    @property
    def smooth(self) -> bool:  # type: ignore[override]  # read-only, from p; a class attribute elsewhere
        return self.p == 2.0

    @property
    def dim(self) -> int:
        return int(self.center.shape[0])

    def value(self, x: ArrayLike) -> NDArray[np.float64] | np.float64:
        return self.value_and_gradient(x)[0]

    def gradient(self, x: ArrayLike) -> NDArray[np.float64]:
        return self.value_and_gradient(x)[1]

    def value_and_gradient(self, x: ArrayLike) -> tuple[NDArray[np.float64] | np.float64, NDArray[np.float64]]:
        d = _states(x, self.dim, "this norm ball") - self.center
        if self.p == 2.0:
            norm = np.sqrt(np.einsum("...i,...i->...", d, d))
            safe = np.where(norm > 0.0, norm, 1.0)
            return norm - self.radius, d / safe[..., None]
        if self.p == math.inf:
            return _box_signed_distance(d, np.full(self.dim, self.radius))
        return _l1_signed_distance(d, self.radius)

    def bounding_box(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        return self.center - self.radius, self.center + self.radius

    def describe(self) -> str:
        p = "inf" if self.p == math.inf else f"{self.p:g}"
        return f"norm ball |x - {self.center.tolist()}|_{p} <= {self.radius:g}"


def _box_signed_distance(
    d: NDArray[np.float64], half: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Signed distance to the box ``|d_j| <= half_j`` and a (sub)gradient."""
    q = np.abs(d) - half
    sign = np.sign(d)
    qmax = q.max(axis=-1)
    outside_part = np.maximum(q, 0.0)
    out_norm = np.sqrt(np.einsum("...i,...i->...", outside_part, outside_part))
    value = out_norm + np.minimum(qmax, 0.0)
    # Inside (and on the boundary): the active facet's normal.
    active = np.argmax(q, axis=-1)
    grad_in = np.zeros_like(d)
    np.put_along_axis(grad_in, active[..., None], np.take_along_axis(sign, active[..., None], axis=-1), axis=-1)
    safe = np.where(out_norm > 0.0, out_norm, 1.0)
    grad_out = sign * outside_part / safe[..., None]
    grad = np.where((out_norm > 0.0)[..., None], grad_out, grad_in)
    return value, grad


def _l1_signed_distance(d: NDArray[np.float64], radius: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Signed distance to the 1-ball ``|d|_1 <= radius`` and a (sub)gradient."""
    n = d.shape[-1]
    a = np.abs(d)
    l1 = a.sum(axis=-1)
    # Projection onto the 1-ball (Duchi et al. 2008): sort |d| descending,
    # rho = last j with u_j > (sum_{i<=j} u_i - r)/j, theta = (cumsum_rho - r)/rho.
    u = -np.sort(-a, axis=-1)
    css = np.cumsum(u, axis=-1)
    j = np.arange(1, n + 1, dtype=float)
    cond = u * j > css - radius
    # The condition holds on a prefix (Duchi et al., Lemma 2); take its last
    # index. j = 1 always holds since r > 0. Inside, theta <= 0 is clipped to 0.
    last = n - 1 - np.argmax(cond[..., ::-1], axis=-1)
    rho = (last + 1).astype(float)
    theta = (np.take_along_axis(css, last[..., None], axis=-1)[..., 0] - radius) / rho
    theta = np.maximum(theta, 0.0)
    proj = np.sign(d) * np.maximum(a - theta[..., None], 0.0)
    diff = d - proj
    dist = np.sqrt(np.einsum("...i,...i->...", diff, diff))
    outside = l1 > radius
    root_n = math.sqrt(n)
    value = np.where(outside, dist, (l1 - radius) / root_n)
    safe = np.where(dist > 0.0, dist, 1.0)
    grad_out = diff / safe[..., None]
    grad_in = np.sign(d) / root_n
    grad = np.where((outside & (dist > 0.0))[..., None], grad_out, grad_in)
    return value, grad


@dataclass(frozen=True, eq=False)
class Box(Set):
    """Axis-aligned box ``lower <= x <= upper``; ``h`` is the exact signed distance.

    With ``c = (lower + upper)/2``, ``r = (upper - lower)/2``, ``d = x - c`` and
    ``q = |d| - r``: ``h = |max(q, 0)|_2 + min(max_j q_j, 0)``. Proof as for the
    infinity-norm [`NormBall`][stlqp.sets.nonsmooth.NormBall] (which is the box with equal half-widths):
    inside, the box is the polytope ``{+-(x_j - c_j) <= r_j}`` with unit
    normals, where ``-max_j q_j`` is the exact distance to the boundary
    ([`Polytope`][stlqp.sets.nonsmooth.Polytope]); outside, the nearest point is ``clip(x, lower,
    upper)``, at distance ``|max(q, 0)|_2``.

    ``lower == upper`` in some coordinates is allowed (a flat box, no
    interior: then ``h >= 0`` everywhere and ``h`` is the distance to it).

    Parameters
    ----------
    lower, upper : array_like, shape (n,)
        Corners, finite, ``lower <= upper``.
    """

    lower: NDArray[np.float64]
    upper: NDArray[np.float64]
    _center: NDArray[np.float64] = field(init=False, repr=False, compare=False)
    _half: NDArray[np.float64] = field(init=False, repr=False, compare=False)

    smooth = False

    if TYPE_CHECKING:  # array_like parameters; __post_init__ stores them as float arrays

        def __init__(self, lower: ArrayLike, upper: ArrayLike) -> None: ...

    def __post_init__(self) -> None:
        lower = as_vector(self.lower, "box lower")
        upper = as_vector(self.upper, "box upper", lower.shape[0])
        if lower.shape[0] == 0:
            raise ValueError("box lower must have at least one entry")
        bad = np.nonzero(lower > upper)[0]
        if bad.size:
            i = int(bad[0])
            raise ValueError(
                f"box lower must not exceed upper: coordinate {i} has lower {lower[i]:g} > upper {upper[i]:g}"
            )
        object.__setattr__(self, "lower", lower)
        object.__setattr__(self, "upper", upper)
        object.__setattr__(self, "_center", 0.5 * (lower + upper))
        object.__setattr__(self, "_half", 0.5 * (upper - lower))

    @property
    def dim(self) -> int:
        return int(self.lower.shape[0])

    def value(self, x: ArrayLike) -> NDArray[np.float64] | np.float64:
        return self.value_and_gradient(x)[0]

    def gradient(self, x: ArrayLike) -> NDArray[np.float64]:
        return self.value_and_gradient(x)[1]

    def value_and_gradient(self, x: ArrayLike) -> tuple[NDArray[np.float64] | np.float64, NDArray[np.float64]]:
        d = _states(x, self.dim, "this box") - self._center
        return _box_signed_distance(d, self._half)

    def bounding_box(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        return self.lower.copy(), self.upper.copy()

    def describe(self) -> str:
        return f"box {self.lower.tolist()} <= x <= {self.upper.tolist()}"


@dataclass(frozen=True, eq=False)
class Polytope(Set):
    """Polyhedron ``{x | A x <= b}``; ``h = max_i (a_i.x - b_i) / |a_i|``.

    Distance-like, exact inside. Write ``s_i(x) = (b_i - a_i.x)/|a_i|``, the
    signed distance from ``x`` to the hyperplane of row ``i``.

    *Inside* (``h(x) <= 0``): the closed ball ``B(x, rho)`` lies in the
    half-space of row ``i`` iff ``max_{|u| <= rho} a_i.(x + u) = a_i.x +
    rho |a_i| <= b_i``, i.e. iff ``rho <= s_i(x)``. A ball lies in the
    polytope iff it lies in every half-space, so the largest ball around ``x``
    inside the polytope has radius ``min_i s_i(x) = -h(x)``; that radius is
    the distance from ``x`` to the complement, which for ``x`` in the closed
    set equals the distance to the boundary. Redundant rows do not change
    this (a ball inside the polytope is inside every half-space containing
    it).

    *Outside* (``h(x) > 0``): the polytope lies in every half-space, so the
    distance to it (which is the distance to its boundary, the nearest point
    being a boundary point) is at least the distance to each half-space,
    ``max(0, -s_i(x))``, hence at least ``max_i -s_i(x) = h(x)``. It is a lower
    bound, not equal near vertices and edges (the exact distance needs a QP).

    Parameters
    ----------
    A : array_like, shape (N, n)
        Constraint matrix, finite, no zero row, ``N >= 1``.
    b : array_like, shape (N,)
        Right-hand side, finite.

    Notes
    -----
    Emptiness and boundedness are not checked (`bounding_box` returns
    ``None`` for both). The subgradient is the unit normal of the most
    violated (or least slack) row.
    """

    A: NDArray[np.float64]
    b: NDArray[np.float64]
    _unit_A: NDArray[np.float64] = field(init=False, repr=False, compare=False)
    _unit_b: NDArray[np.float64] = field(init=False, repr=False, compare=False)

    smooth = False

    if TYPE_CHECKING:  # array_like parameters; __post_init__ stores them as float arrays

        def __init__(self, A: ArrayLike, b: ArrayLike) -> None: ...

    def __post_init__(self) -> None:
        A = np.asarray(self.A, dtype=float)
        if A.ndim != 2 or A.shape[0] == 0 or A.shape[1] == 0:
            raise ValueError(f"polytope A must be a non-empty matrix (rows x dimension), got shape {A.shape}")
        if not np.all(np.isfinite(A)):
            raise ValueError("polytope A must be finite")
        b = as_vector(self.b, "polytope b", A.shape[0])
        zero = np.flatnonzero(np.abs(A).max(axis=1) == 0.0)
        if zero.size:
            raise ValueError(f"polytope A must not have a zero row, row {int(zero[0])} is zero")
        unit_A, unit_b = unit_rows(A, b, "polytope")
        object.__setattr__(self, "A", A)
        object.__setattr__(self, "b", b)
        object.__setattr__(self, "_unit_A", unit_A)
        object.__setattr__(self, "_unit_b", unit_b)

    @property
    def dim(self) -> int:
        return int(self.A.shape[1])

    @property
    def unit_rows(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(A / |a_i|, b / |a_i|)``: the same polytope with unit normals."""
        return self._unit_A.copy(), self._unit_b.copy()

    def pieces(self, x: ArrayLike) -> NDArray[np.float64]:
        """Signed distances to the facet hyperplanes, shape ``(..., N)``."""
        return _states(x, self.dim, "this polytope") @ self._unit_A.T - self._unit_b

    def value(self, x: ArrayLike) -> NDArray[np.float64] | np.float64:
        return self.pieces(x).max(axis=-1)

    def gradient(self, x: ArrayLike) -> NDArray[np.float64]:
        return self.value_and_gradient(x)[1]

    def value_and_gradient(self, x: ArrayLike) -> tuple[NDArray[np.float64] | np.float64, NDArray[np.float64]]:
        z = self.pieces(x)
        active = np.argmax(z, axis=-1)
        return np.take_along_axis(z, active[..., None], axis=-1)[..., 0], self._unit_A[active]

    def bounding_box(self) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
        return polytope_bounding_box(self._unit_A, self._unit_b)

    def describe(self) -> str:
        return f"polytope A x <= b with {self.A.shape[0]} rows in R^{self.dim}"


@dataclass(frozen=True, eq=False)
class Intersection(Set):
    """Intersection of sets; ``h = max_j h_j``.

    Distance-like when every part is. Write ``S_j`` for the parts and ``S``
    for their intersection.

    *Inside* (all ``h_j(x) <= 0``): ``S^c`` is the union of the ``S_j^c``, so
    ``dist(x, S^c) = min_j dist(x, S_j^c) >= min_j |h_j(x)| = |max_j h_j(x)|``,
    with equality when every part's ``h`` is exact inside (norm balls, boxes,
    polytopes, balls, half-spaces).

    *Outside* (``h(x) = max_j h_j(x) > 0``): ``S`` lies in every ``S_j``, so
    ``dist(x, S) >= dist(x, S_j) >= h_j(x)`` for every part with ``h_j(x) > 0``,
    hence ``dist(x, S) >= h(x)``; a lower bound.

    Flagged ``smooth = False`` (a maximum has kinks even of smooth parts). The
    subgradient is the active part's gradient.

    Parameters
    ----------
    parts : iterable of Set
        At least one set, all of the same dimension; stored as a tuple.
    """

    parts: tuple[Set, ...]

    smooth = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "parts", checked_parts(self.parts, "intersection"))

    @property
    def dim(self) -> int:
        return self.parts[0].dim

    def value(self, x: ArrayLike) -> NDArray[np.float64] | np.float64:
        x = _states(x, self.dim, "this intersection")
        values = np.stack([np.asarray(part.value(x), dtype=float) for part in self.parts], axis=-1)
        return values.max(axis=-1)

    def gradient(self, x: ArrayLike) -> NDArray[np.float64]:
        return self.value_and_gradient(x)[1]

    def value_and_gradient(self, x: ArrayLike) -> tuple[NDArray[np.float64] | np.float64, NDArray[np.float64]]:
        return active_part(self.parts, _states(x, self.dim, "this intersection"), largest=True)

    def bounding_box(self) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
        return common_bounding_box(self.parts)

    def describe(self) -> str:
        return " and ".join(f"({part.describe()})" for part in self.parts)
