"""Sets as sublevel sets ``S = {x | h(x) <= 0}`` with values and gradients.

Problem solved
--------------
The controller needs, for every set a task mentions, the value ``h(x)`` and
the gradient ``dh/dx(x)`` (for the Lie derivatives ``L_f h = dh/dx f`` and
``L_g h = dh/dx g`` of the paper, Section II-A); the verifier needs ``h`` on
the exact set. Both are needed for one state ``x`` of shape ``(n,)`` and for
a batch of states of shape ``(..., n)``.

Conventions (DESIGN.md, "Mathematics")
--------------------------------------
* ``h(x) <= 0`` inside, the sign of the paper (Garg and Panagou 2019, Sec. III).
* ``h`` is scaled to be *distance-like*: ``|h(x)|`` never exceeds the
  Euclidean distance from ``x`` to the boundary of the set, and equals it for
  balls and half-spaces. Hence ``h(x) <= -m`` guarantees that ``x`` lies at
  least ``m`` inside, which is what makes :meth:`Set.tightened` sound, and the
  robustness ``-h`` reported by the verifier is a guaranteed margin.

Every concrete set is a frozen dataclass; adding a kind of set means adding
one class that implements :meth:`Set.value` and :meth:`Set.gradient`.
"""

from __future__ import annotations

import math
import operator
from abc import ABC, abstractmethod
import dataclasses
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "Set",
    "Ball",
    "Ellipse",
    "Halfspace",
    "Complement",
    "Tightened",
    "as_vector",
    "positive_number",
    "unit_rows",
]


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
        raise ValueError(f"{name}: row {int(zero[0])} of a is zero" if A.shape[0] > 1 else f"{name}: a must not be the zero vector")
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

    Subclasses implement :meth:`value` and :meth:`gradient` for states of
    shape ``(..., dim)``; both must accept a single state ``(dim,)``.
    """

    #: True when ``h`` is continuously differentiable (usable in a CLF/CBF row).
    smooth: bool = True

    @property
    @abstractmethod
    def dim(self) -> int:
        """Dimension of the ambient space."""

    @abstractmethod
    def value(self, x: ArrayLike) -> NDArray[np.float64]:
        """``h(x)`` for states ``x`` of shape ``(..., dim)``; shape ``(...)``."""

    @abstractmethod
    def gradient(self, x: ArrayLike) -> NDArray[np.float64]:
        """``dh/dx`` for states of shape ``(..., dim)``; shape ``(..., dim)``."""

    def value_and_gradient(self, x: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Both ``h(x)`` and ``dh/dx(x)``; subclasses may share work."""
        return self.value(x), self.gradient(x)

    def value_and_gradient_list(self, x: list[float]) -> tuple[float, list[float]]:
        """``h`` and ``dh/dx`` at one state given as a list of floats, as Python numbers.

        The controller's hot path: for the few-dimensional states of these
        problems, plain float arithmetic is several times cheaper than NumPy
        calls. Subclasses override it; this default goes through NumPy.
        """
        h, g = self.value_and_gradient(np.asarray(x, dtype=float))
        return float(h), g.tolist()

    def contains(self, x: ArrayLike) -> NDArray[np.bool_]:
        """Boolean mask of the states with ``h(x) <= 0``."""
        return self.value(x) <= 0.0

    def complement(self) -> "Set":
        """The closure of the complement, ``{x | -h(x) <= 0}``."""
        return Complement(self)

    def tightened(self, margin: float) -> "Set":
        """The inner set ``{x | h(x) + margin <= 0}`` (at least ``margin`` inside)."""
        return Tightened(self, float(margin))

    def bounding_box(self) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
        """A box ``(lower, upper)`` containing the set, or ``None`` if unbounded."""
        return None

    def describe(self) -> str:
        """One-line human description."""
        return repr(self)

    # Value equality and hashing over the dataclass fields, arrays compared by
    # value (the dataclass-generated __eq__ fails on NumPy arrays). Subclasses
    # are declared with ``eq=False`` so that these are used.
    def _identity(self) -> tuple:
        parts = []
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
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
        if type(other) is not type(self):
            return NotImplemented
        return self._identity() == other._identity()  # type: ignore[attr-defined]

    def __hash__(self) -> int:
        return hash(self._identity())


@dataclass(frozen=True, eq=False)
class Ball(Set):
    """Euclidean ball ``|x - center| <= radius``; ``h = |x - c| - r`` (signed distance).

    The gradient at the centre, where ``h`` is not differentiable, is taken as 0.
    """

    center: NDArray[np.float64]
    radius: float
    _center_list: list[float] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", as_vector(self.center, "ball center"))
        object.__setattr__(self, "radius", positive_number(self.radius, "ball radius"))
        object.__setattr__(self, "_center_list", self.center.tolist())

    @property
    def dim(self) -> int:
        return int(self.center.shape[0])

    def value(self, x: ArrayLike) -> NDArray[np.float64]:
        d = np.asarray(x, dtype=float) - self.center
        return np.sqrt(np.einsum("...i,...i->...", d, d)) - self.radius

    def gradient(self, x: ArrayLike) -> NDArray[np.float64]:
        return self.value_and_gradient(x)[1]

    def value_and_gradient(self, x: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        d = np.asarray(x, dtype=float) - self.center
        if d.ndim == 1:  # one state: avoid the batch machinery (controller hot path)
            norm = math.sqrt(float(d @ d))
            return norm - self.radius, (d / norm if norm > 0.0 else d * 0.0)
        norm = np.sqrt(np.einsum("...i,...i->...", d, d))
        safe = np.where(norm > 0.0, norm, 1.0)
        return norm - self.radius, d / safe[..., None]

    def value_and_gradient_list(self, x: list[float]) -> tuple[float, list[float]]:
        c = self._center_list
        norm = math.dist(x, c)
        if norm == 0.0:
            return -self.radius, [0.0] * len(c)
        return norm - self.radius, [(xi - ci) / norm for xi, ci in zip(x, c)]

    def bounding_box(self):
        return self.center - self.radius, self.center + self.radius

    def tightened(self, margin: float) -> Set:
        """The concentric ball of radius ``radius - margin`` (exact for a signed distance)."""
        if margin >= self.radius:
            raise ValueError(f"margin {margin} is not smaller than the ball radius {self.radius}")
        return Ball(self.center, self.radius - float(margin))

    def describe(self) -> str:
        return f"ball |x - {self.center.tolist()}| <= {self.radius:g}"


@dataclass(frozen=True, eq=False)
class Ellipse(Set):
    """Axis-aligned ellipse ``sum_i ((x_i - c_i) / a_i)^2 <= 1``.

    ``h = a_min (q - 1)`` with ``q = |(x - c) / a|`` and ``a_min`` the smallest
    semi-axis. With ``x = c + a * y``, boundary points ``c + a * z`` (``|z| = 1``)
    are at distance ``|a * (z - y)| >= a_min |z - y| >= a_min |q - 1|``, so
    ``|h|`` is a lower bound on the distance to the boundary, with equality for
    a circle.
    """

    center: NDArray[np.float64]
    semi_axes: NDArray[np.float64]
    _inv_sq: NDArray[np.float64] = field(init=False, repr=False, compare=False)
    _scale: float = field(init=False, repr=False, compare=False)
    _center_list: list[float] = field(init=False, repr=False, compare=False)
    _inv_sq_list: list[float] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        center = as_vector(self.center, "ellipse center")
        axes = as_vector(self.semi_axes, "ellipse semi_axes", center.shape[0])
        if np.any(axes <= 0):
            raise ValueError(f"ellipse semi_axes must be positive, got {axes.tolist()}")
        if np.any(axes < 1e-100) or np.any(axes > 1e100):  # 1 / a^2 and a^2 must stay finite and normal
            raise ValueError(f"ellipse semi_axes must be between 1e-100 and 1e100, got {axes.tolist()}")
        object.__setattr__(self, "center", center)
        object.__setattr__(self, "semi_axes", axes)
        object.__setattr__(self, "_inv_sq", 1.0 / axes**2)
        object.__setattr__(self, "_scale", float(axes.min()))
        object.__setattr__(self, "_center_list", center.tolist())
        object.__setattr__(self, "_inv_sq_list", self._inv_sq.tolist())

    @property
    def dim(self) -> int:
        return int(self.center.shape[0])

    def value(self, x: ArrayLike) -> NDArray[np.float64]:
        d = np.asarray(x, dtype=float) - self.center
        q = np.sqrt(np.einsum("...i,i,...i->...", d, self._inv_sq, d))
        return self._scale * (q - 1.0)

    def gradient(self, x: ArrayLike) -> NDArray[np.float64]:
        return self.value_and_gradient(x)[1]

    def value_and_gradient(self, x: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        d = np.asarray(x, dtype=float) - self.center
        w = d * self._inv_sq
        if d.ndim == 1:  # one state: avoid the batch machinery (controller hot path)
            q = math.sqrt(float(w @ d))
            return self._scale * (q - 1.0), (w * (self._scale / q) if q > 0.0 else w * 0.0)
        q = np.sqrt(np.einsum("...i,...i->...", w, d))
        safe = np.where(q > 0.0, q, 1.0)
        return self._scale * (q - 1.0), (self._scale / safe)[..., None] * w

    def value_and_gradient_list(self, x: list[float]) -> tuple[float, list[float]]:
        d = [xi - ci for xi, ci in zip(x, self._center_list)]
        w = [di * wi for di, wi in zip(d, self._inv_sq_list)]
        q = math.sqrt(sum(map(operator.mul, d, w)))
        if q == 0.0:
            return -self._scale, [0.0] * len(d)
        c = self._scale / q
        return self._scale * (q - 1.0), [wi * c for wi in w]

    def bounding_box(self):
        return self.center - self.semi_axes, self.center + self.semi_axes

    def describe(self) -> str:
        return f"ellipse center {self.center.tolist()} semi-axes {self.semi_axes.tolist()}"


@dataclass(frozen=True, eq=False)
class Halfspace(Set):
    """Half-space ``a . x <= b``; ``h = (a . x - b) / |a|`` (signed distance)."""

    normal: NDArray[np.float64]
    offset: float
    _normal_list: list[float] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        a = as_vector(self.normal, "halfspace a")
        b = float(self.offset)
        if not np.isfinite(b):
            raise ValueError(f"halfspace b must be finite, got {b}")
        unit_a, unit_b = unit_rows(a[None, :], [b], "halfspace")
        object.__setattr__(self, "normal", unit_a[0])
        object.__setattr__(self, "offset", float(unit_b[0]))
        object.__setattr__(self, "_normal_list", unit_a[0].tolist())

    @property
    def dim(self) -> int:
        return int(self.normal.shape[0])

    def value(self, x: ArrayLike) -> NDArray[np.float64]:
        return np.asarray(x, dtype=float) @ self.normal - self.offset

    def gradient(self, x: ArrayLike) -> NDArray[np.float64]:
        x = np.asarray(x, dtype=float)
        return np.broadcast_to(self.normal, x.shape).copy()

    def value_and_gradient_list(self, x: list[float]) -> tuple[float, list[float]]:
        normal = self._normal_list
        return sum(map(operator.mul, normal, x)) - self.offset, list(normal)

    def describe(self) -> str:
        return f"halfspace {self.normal.tolist()} . x <= {self.offset:g}"


@dataclass(frozen=True, eq=False)
class Complement(Set):
    """Closure of the complement of ``inner``: ``h = -h_inner`` (an obstacle's outside)."""

    inner: Set

    @property
    def smooth(self) -> bool:  # type: ignore[override]
        return self.inner.smooth

    @property
    def dim(self) -> int:
        return self.inner.dim

    def value(self, x: ArrayLike) -> NDArray[np.float64]:
        return -self.inner.value(x)

    def gradient(self, x: ArrayLike) -> NDArray[np.float64]:
        return -self.inner.gradient(x)

    def value_and_gradient(self, x: ArrayLike):
        h, dh = self.inner.value_and_gradient(x)
        return -h, -dh

    def value_and_gradient_list(self, x: list[float]) -> tuple[float, list[float]]:
        h, dh = self.inner.value_and_gradient_list(x)
        return -h, [-v for v in dh]

    def complement(self) -> Set:
        return self.inner

    def describe(self) -> str:
        return f"outside of ({self.inner.describe()})"


@dataclass(frozen=True, eq=False)
class Tightened(Set):
    """``{x | h_base(x) + margin <= 0}``: points at least ``margin`` inside ``base``.

    Sound because ``|h_base|`` never exceeds the distance to the boundary
    (module docstring), so ``h_base <= -margin`` implies a distance of at
    least ``margin`` from the complement.
    """

    base: Set
    margin: float

    @property
    def smooth(self) -> bool:  # type: ignore[override]
        return self.base.smooth

    @property
    def dim(self) -> int:
        return self.base.dim

    def value(self, x: ArrayLike) -> NDArray[np.float64]:
        return self.base.value(x) + self.margin

    def gradient(self, x: ArrayLike) -> NDArray[np.float64]:
        return self.base.gradient(x)

    def value_and_gradient(self, x: ArrayLike):
        h, dh = self.base.value_and_gradient(x)
        return h + self.margin, dh

    def value_and_gradient_list(self, x: list[float]) -> tuple[float, list[float]]:
        h, dh = self.base.value_and_gradient_list(x)
        return h + self.margin, dh

    def bounding_box(self):
        return self.base.bounding_box()

    def describe(self) -> str:
        return f"({self.base.describe()}) tightened by {self.margin:g}"
