"""Which state coordinates a set's ``h`` depends on, read from the set's structure.

Several exact shortcuts need it: an input whose column of a linear model's ``B`` is zero on those
coordinates never appears in ``L_g h`` (relative degree, [`stlqp.control.reldeg`][stlqp.control.reldeg]),
and the deepest common point of sets that all live on a few coordinates of a larger state is searched
in those coordinates only ([`stlqp.logic.depth`][stlqp.logic.depth]). The answer is exact by
construction (a superset of the true dependencies), never sampled: the coordinates of a set on some
coordinates ([`OnCoordinates`][stlqp.sets.composed.OnCoordinates]), of a
[`Separation`][stlqp.sets.separation.Separation], of a set that says so itself (a ``dependencies()``
method returning a tuple, or ``None`` when it cannot tell), through complements, tightenings, unions
and intersections; all coordinates otherwise.
"""

from __future__ import annotations

from stlqp.sets.base import Complement, Set, Tightened
from stlqp.sets.composed import OnCoordinates
from stlqp.sets.separation import Separation

__all__ = ["set_dependencies"]


def set_dependencies(region: Set, n: int) -> tuple[int, ...]:
    """The sorted state coordinates ``h`` of ``region`` may depend on (module docstring); ``n``: the state dimension."""
    if isinstance(region, Tightened):
        return set_dependencies(region.base, n)
    if isinstance(region, Complement):
        return set_dependencies(region.inner, n)
    if isinstance(region, OnCoordinates):
        return tuple(sorted(region.coordinates))
    if isinstance(region, Separation):
        return tuple(sorted(region.first + region.second))
    parts = getattr(region, "parts", None)  # a union or an intersection: h is a function of its parts' h
    if isinstance(parts, tuple) and parts and all(isinstance(p, Set) for p in parts):
        return tuple(sorted({i for p in parts for i in set_dependencies(p, n)}))
    own = getattr(region, "dependencies", None)  # e.g. a predicted set of a linear model (control.highorder)
    found = own() if callable(own) else None
    return tuple(range(n)) if found is None else tuple(sorted(found))
