r"""The union of sets, exact: ``h = min_j h_j``.

Problem solved
--------------
``G[0,10] (hall | room)``, stay in an L-shaped corridor made of two boxes, asks the state to
be in one of the sets at every instant, not in the same one all along. Its robustness is
``min_t max(rho_hall, rho_room) = min_t -min(h_hall, h_room)``: the robustness of
``G[0,10] U`` with the set ``U`` whose ``h`` is the minimum of the parts'.
[`Union`][stlqp.sets.union.Union] is that set, exact for the verifier; the controller keeps its
smooth inner approximation ([`stlqp.sets.smoothing.smooth_inner`][stlqp.sets.smoothing.smooth_inner]),
built as the outside of the outer approximation of the intersection of the parts' outsides
(the union is the complement of that intersection, and ``min_j h_j = -max_j (-h_j)``).

Distance-like when every part is. Write ``S_j`` for the parts and ``S`` for their union.
*Outside* ``S``: ``h_j(x) <= dist(x, S_j)`` for every part, so
``min_j h_j(x) <= min_j dist(x, S_j) = dist(x, S)``. *Inside* (``x`` in some ``S_j``):
``-min_j h_j(x) = max_j -h_j(x)``, the largest over the parts that contain ``x`` (the others
give negative numbers); for such a part ``-h_j(x) <= dist(x, S_j^c)``, and
``dist(x, S_j^c) <= dist(x, S^c)`` because a point outside ``S`` is outside ``S_j``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from stlqp.sets.base import Set
from stlqp.sets.nonsmooth import active_part, checked_parts

__all__ = ["Union"]


@dataclass(frozen=True, eq=False)
class Union(Set):
    """Union of sets; ``h = min_j h_j`` (module docstring).

    Flagged ``smooth = False`` (a minimum has kinks even of smooth parts). The subgradient is
    the active part's gradient.

    Parameters
    ----------
    parts : iterable of Set
        At least one set, all of the same dimension; stored as a tuple.
    """

    parts: tuple[Set, ...]

    smooth = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "parts", checked_parts(self.parts, "union"))

    @property
    def dim(self) -> int:
        return self.parts[0].dim

    @property
    def distance_like(self) -> bool:  # type: ignore[override]  # from the parts; a class attribute elsewhere
        return all(part.distance_like for part in self.parts)

    def value(self, x: ArrayLike) -> NDArray[np.float64] | np.float64:
        return self.value_and_gradient(x)[0]

    def gradient(self, x: ArrayLike) -> NDArray[np.float64]:
        return self.value_and_gradient(x)[1]

    def value_and_gradient(self, x: ArrayLike) -> tuple[NDArray[np.float64] | np.float64, NDArray[np.float64]]:
        x = np.asarray(x, dtype=float)
        if x.ndim == 0 or x.shape[-1] != self.dim:
            raise ValueError(
                f"this union is {self.dim}-dimensional; states must have shape (..., {self.dim}), got {x.shape}"
            )
        return active_part(self.parts, x, largest=False)

    def bounding_box(self) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
        boxes = [part.bounding_box() for part in self.parts]
        if any(b is None for b in boxes):
            return None
        lower = np.min([np.asarray(b[0], dtype=float) for b in boxes if b is not None], axis=0)
        upper = np.max([np.asarray(b[1], dtype=float) for b in boxes if b is not None], axis=0)
        return lower, upper

    def describe(self) -> str:
        return " or ".join(f"({part.describe()})" for part in self.parts)
