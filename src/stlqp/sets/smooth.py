"""Sets as sublevel sets ``S = {x | h(x) <= 0}`` with values and gradients.

Problem solved
--------------
The controller needs, for every set a task mentions, the value ``h(x)`` and
the gradient ``dh/dx(x)`` (for the Lie derivatives ``L_f h = dh/dx f`` and
``L_g h = dh/dx g`` of the paper, Section II-A); the verifier needs ``h`` on
the exact set. Both are needed for one state ``x`` of shape ``(n,)`` and for
a batch of states of shape ``(..., n)``.

Conventions (``docs/method.md``, "Conventions")
-----------------------------------------------
* ``h(x) <= 0`` inside, the sign of the paper (Garg and Panagou 2019, Sec. III).
* ``h`` is scaled to be *distance-like*: ``|h(x)|`` never exceeds the
  Euclidean distance from ``x`` to the boundary of the set, and equals it for
  balls and half-spaces. Hence ``h(x) <= -m`` guarantees that ``x`` lies at
  least ``m`` inside, which is what makes [`Set.tightened`][stlqp.sets.base.Set.tightened] sound, and the
  robustness ``-h`` reported by the verifier is a guaranteed margin.

Every concrete set is a frozen dataclass; adding a kind of set means adding
one class that implements [`Set.formula`][stlqp.sets.base.Set.formula] (docs/architecture.md).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from stlqp.sets.base import Set, as_vector, positive_number, unit_rows


@dataclass(frozen=True, eq=False)
class Ball(Set):
    """Euclidean ball ``|x - center| <= radius``; ``h = |x - c| - r`` (signed distance).

    The gradient at the centre, where ``h`` is not differentiable, is taken as 0.
    """

    convex = True  # a norm (of an affine map) minus a constant, or affine
    gradient_bound = 1.0  # the gradient is a unit vector (or 0 at the centre)

    center: NDArray[np.float64]
    radius: float
    _center_list: list[float] = field(init=False, repr=False, compare=False)

    if TYPE_CHECKING:  # array_like parameters; __post_init__ stores them as float arrays

        def __init__(self, center: ArrayLike, radius: float) -> None: ...

    def __post_init__(self) -> None:
        object.__setattr__(self, "center", as_vector(self.center, "ball center"))
        object.__setattr__(self, "radius", positive_number(self.radius, "ball radius"))
        object.__setattr__(self, "_center_list", self.center.tolist())

    @property
    def dim(self) -> int:
        return int(self.center.shape[0])

    def formula(self, ops, x):
        d = [xi - ci for xi, ci in zip(x, self._center_list)]
        norm = ops.hypot(d)  # no overflow or underflow of the squares
        return norm - self.radius, ops.divide_or_zero(d, norm)  # the gradient at the centre is taken as 0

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

    convex = True  # a norm (of an affine map) minus a constant, or affine
    gradient_bound = 1.0  # |dh/dx| = a_min |(x - c) / a^2| / q <= a_min / a_min = 1

    center: NDArray[np.float64]
    semi_axes: NDArray[np.float64]
    _inv_sq: NDArray[np.float64] = field(init=False, repr=False, compare=False)
    _scale: float = field(init=False, repr=False, compare=False)
    _center_list: list[float] = field(init=False, repr=False, compare=False)
    _inv_sq_list: list[float] = field(init=False, repr=False, compare=False)

    if TYPE_CHECKING:  # array_like parameters; __post_init__ stores them as float arrays

        def __init__(self, center: ArrayLike, semi_axes: ArrayLike) -> None: ...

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

    def formula(self, ops, x):
        d = [xi - ci for xi, ci in zip(x, self._center_list)]
        w = [di * wi for di, wi in zip(d, self._inv_sq_list)]
        q = ops.sqrt(ops.dot(d, w))  # |(x - c) / a|
        scale = self._scale
        gradient = ops.divide_or_zero([wi * scale for wi in w], q)  # the gradient at the centre is taken as 0
        return scale * (q - 1.0), gradient

    def bounding_box(self):
        return self.center - self.semi_axes, self.center + self.semi_axes

    def describe(self) -> str:
        return f"ellipse center {self.center.tolist()} semi-axes {self.semi_axes.tolist()}"


@dataclass(frozen=True, eq=False)
class Halfspace(Set):
    """Half-space ``a . x <= b``; ``h = (a . x - b) / |a|`` (signed distance)."""

    convex = True  # a norm (of an affine map) minus a constant, or affine
    gradient_bound = 1.0  # the unit normal

    normal: NDArray[np.float64]
    offset: float
    _normal_list: list[float] = field(init=False, repr=False, compare=False)

    if TYPE_CHECKING:  # array_like parameters; __post_init__ stores them as float arrays

        def __init__(self, normal: ArrayLike, offset: float) -> None: ...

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

    def formula(self, ops, x):
        return ops.dot(self._normal_list, x) - self.offset, list(self._normal_list)

    def describe(self) -> str:
        return f"halfspace {self.normal.tolist()} . x <= {self.offset:g}"
