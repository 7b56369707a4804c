"""Sets of a larger state: a set on some coordinates, and a set seen from a look-ahead point.

* [`OnCoordinates`][stlqp.sets.composed.OnCoordinates]: a set of the positions
  ``(px, py)`` of a state ``(px, py, vx, vy)`` is the cylinder
  ``{x | h(x_S) <= 0}`` over those coordinates. Its ``h`` is the inner set's,
  so it stays distance-like (the distance of ``x`` to the cylinder's boundary
  is that of ``x_S`` to the inner set's boundary).
* [`LookAhead`][stlqp.sets.composed.LookAhead]: for a vehicle with heading
  ``th``, the point ``y = p + d (cos th, sin th)`` moves with both its speed
  and its turn rate, while the axle ``p`` moves only along its heading (a
  mixed relative degree, ``docs/method.md``). The set
  ``{x | h(y(x)) + d <= 0}`` is inside ``{x | h(x) <= 0}`` whenever ``h`` is
  distance-like: ``h(y) <= -d`` puts the ball of radius ``d`` around ``y``,
  and so ``p`` (``|p - y| = d``), inside the set. Rows on it keep or bring the
  real axle inside; the verifier checks the user's sets on the real state.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from stlqp.sets.base import Set, positive_number

__all__ = ["OnCoordinates", "LookAhead"]


@dataclass(frozen=True, eq=False)
class OnCoordinates(Set):
    """``{x in R^state_dim | h_inner(x[coordinates]) <= 0}``.

    Parameters
    ----------
    inner : Set
        A set of ``len(coordinates)`` dimensions.
    coordinates : tuple of int
        The state coordinates the inner set is on, in the inner set's order.
    state_dim : int
    names : tuple of str, optional
        The coordinates' names, for descriptions.
    """

    inner: Set
    coordinates: tuple[int, ...]
    state_dim: int
    names: tuple[str, ...] = field(default=(), compare=False)

    def __post_init__(self) -> None:
        coordinates = tuple(int(i) for i in self.coordinates)
        object.__setattr__(self, "coordinates", coordinates)
        if len(coordinates) != self.inner.dim:
            raise ValueError(f"the set has dimension {self.inner.dim} but is placed on {len(coordinates)} coordinates")
        if len(set(coordinates)) != len(coordinates):
            raise ValueError(f"coordinates must be distinct, got {list(coordinates)}")
        if any(not 0 <= i < self.state_dim for i in coordinates):
            raise ValueError(f"coordinates must be between 0 and {self.state_dim - 1}, got {list(coordinates)}")

    @property
    def smooth(self) -> bool:  # type: ignore[override]  # read-only, from the inner set; a class attribute elsewhere
        return self.inner.smooth

    @property
    def distance_like(self) -> bool:  # type: ignore[override]  # from the inner set
        return self.inner.distance_like

    @property
    def convex(self) -> bool:  # type: ignore[override]  # h of a linear map of x
        return self.inner.convex

    @property
    def gradient_bound(self) -> float | None:  # type: ignore[override]  # the inner gradient, zeros elsewhere
        return self.inner.gradient_bound

    @property
    def dim(self) -> int:
        return self.state_dim

    def formula(self, ops, x):
        h, inner_gradient = self.inner.formula(ops, [x[i] for i in self.coordinates])
        gradient = [0.0] * self.state_dim  # exact zeros: the other coordinates never enter h
        for i, value in zip(self.coordinates, inner_gradient):
            gradient[i] = value
        return h, gradient

    def bounding_box(self):
        return None  # unbounded along the other coordinates

    def sampling_box(self):
        """The inner set's box on its coordinates, ``[-3, 3]`` on the others."""
        inner = self.inner.sampling_box()
        if inner is None:
            return None
        lower, upper = np.full(self.state_dim, -3.0), np.full(self.state_dim, 3.0)
        for k, i in enumerate(self.coordinates):
            lower[i], upper[i] = inner[0][k], inner[1][k]
        return lower, upper

    def describe(self) -> str:
        on = ", ".join(self.names) if self.names else ", ".join(f"x[{i}]" for i in self.coordinates)
        return f"{self.inner.describe()} on ({on})"


@dataclass(frozen=True, eq=False)
class LookAhead(Set):
    """``{x | h_base(y(x)) + distance <= 0}`` with ``y`` the look-ahead point (module docstring).

    ``y`` equals ``x`` except ``y[i] = x[i] + d cos x[k]``, ``y[j] = x[j] + d sin x[k]``
    for ``position = (i, j)`` and ``heading = k``.

    Parameters
    ----------
    base : Set
        A distance-like set of the state.
    position : tuple of int
        The two coordinates of the axle position.
    heading : int
        The coordinate of the heading angle.
    distance : float
        ``d > 0``.
    """

    base: Set
    position: tuple[int, int]
    heading: int
    distance: float

    def __post_init__(self) -> None:
        if not self.base.distance_like:
            raise ValueError(
                f"a look-ahead point needs a distance-like set (its tightening by d is then sound), "
                f"got {self.base.describe()}"
            )
        object.__setattr__(self, "distance", positive_number(self.distance, "look-ahead distance"))
        i, j = (int(v) for v in self.position)
        k = int(self.heading)
        if len({i, j, k}) != 3 or any(not 0 <= v < self.base.dim for v in (i, j, k)):
            raise ValueError(f"look-ahead position {[i, j]} and heading {k} must be three distinct coordinates")
        object.__setattr__(self, "position", (i, j))
        object.__setattr__(self, "heading", k)

    @property
    def smooth(self) -> bool:  # type: ignore[override]  # read-only, from the base set; a class attribute elsewhere
        return self.base.smooth

    @property
    def distance_like(self) -> bool:  # type: ignore[override]  # |dh/dx| reaches sqrt(1 + d^2): h is taken at y(x)
        return False

    @property
    def dim(self) -> int:
        return self.base.dim

    def formula(self, ops, x):
        (i, j), k, d = self.position, self.heading, self.distance
        cos, sin = ops.cos(x[k]), ops.sin(x[k])
        y = list(x)
        y[i] = x[i] + d * cos
        y[j] = x[j] + d * sin
        h, gy = self.base.formula(ops, y)
        gradient = list(gy)  # chain rule: dy_i/dth = -d sin th, dy_j/dth = d cos th
        gradient[k] = gy[k] + d * (cos * gy[j] - sin * gy[i])
        return h + d, gradient

    def sampling_box(self):
        return self.base.sampling_box()

    def describe(self) -> str:
        return f"({self.base.describe()}) at the look-ahead point {self.distance:g} ahead, tightened by it"
