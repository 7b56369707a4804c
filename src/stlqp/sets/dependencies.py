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

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from stlqp.sets.base import Complement, Set, Tightened, kept_value
from stlqp.sets.composed import OnCoordinates
from stlqp.sets.separation import Separation

__all__ = ["set_dependencies", "coordinate_groups", "restricted", "Restricted"]


def set_dependencies(region: Set, n: int) -> tuple[int, ...]:
    """The sorted state coordinates ``h`` of ``region`` may depend on (module docstring); ``n``: the state dimension.

    Found once per set and ``n`` (the depth, the pruner and the grids ask again for each of 1,000 obstacles).
    """
    known: dict[int, tuple[int, ...]] = kept_value(region, "dependencies", dict)
    found = known.get(n)
    if found is None:
        found = known[n] = _dependencies(region, n)
    return found


def _dependencies(region: Set, n: int) -> tuple[int, ...]:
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


def coordinate_groups(sets: Sequence[Set], n: int) -> list[tuple[set[int], list[Set]]]:
    """``sets`` grouped so that no two groups depend on a common coordinate (connected components), each
    group with the coordinates its sets depend on. A region all the sets keep is then the product of the
    groups' regions: each group's on its own coordinates."""
    groups: list[tuple[set[int], list[Set]]] = []
    for region in sets:
        coordinates = set(set_dependencies(region, n))
        merged: tuple[set[int], list[Set]] = (coordinates, [region])
        for group in [g for g in groups if g[0] & coordinates]:
            merged[0].update(group[0])
            merged[1][:0] = group[1]
            groups.remove(group)
        groups.append(merged)
    return groups


def restricted(region: Set, used: tuple[int, ...], rest: NDArray[np.float64]) -> Set:
    """``region`` as a set of the coordinates ``used`` (its ``h`` depends on no other one): a set on some
    coordinates or a separation renumbered (through complements and tightenings, so that the closed forms
    and the starts at centres still apply; a set on exactly ``used`` is its inner set), else
    [`Restricted`][stlqp.sets.dependencies.Restricted]."""
    index = {c: k for k, c in enumerate(used)}
    if isinstance(region, Tightened):
        return Tightened(restricted(region.base, used, rest), region.margin)
    if isinstance(region, Complement):
        return Complement(restricted(region.inner, used, rest))
    if isinstance(region, OnCoordinates):
        if tuple(region.coordinates) == used:
            return region.inner
        return OnCoordinates(region.inner, tuple(index[c] for c in region.coordinates), len(used), region.names)
    if isinstance(region, Separation):
        return dataclasses.replace(
            region,
            first=tuple(index[c] for c in region.first),
            second=tuple(index[c] for c in region.second),
            state_dim=len(used),
        )
    return Restricted(region, used, rest)


@dataclass(frozen=True, eq=False)
class Restricted(Set):
    """A set that depends only on the coordinates ``used``, as a set of those coordinates.

    ``h(y) = h_base(x)`` with ``x[used] = y`` and the other coordinates at ``rest``: exact for every ``rest``,
    as ``h_base`` does not depend on them ([`set_dependencies`][stlqp.sets.dependencies.set_dependencies]), and so is the gradient, ``dh_base/dx[used]``.
    The depth of sets on a few coordinates of a larger state (positions of a double integrator) is
    searched in those coordinates.
    """

    base: Set
    used: tuple[int, ...]
    rest: NDArray[np.float64]

    @property
    def dim(self) -> int:
        return len(self.used)

    @property
    def smooth(self) -> bool:  # type: ignore[override]  # read-only, from the base set
        return self.base.smooth

    @property
    def distance_like(self) -> bool:  # type: ignore[override]  # distances in the used coordinates
        return self.base.distance_like

    def formula(self, ops, x):
        full = [float(v) for v in self.rest]
        for i, v in zip(self.used, x):
            full[i] = v
        h, gradient = self.base.formula(ops, full)
        return h, [gradient[i] for i in self.used]

    def bounding_box(self):
        box = self.base.bounding_box()
        return None if box is None else (np.asarray(box[0])[list(self.used)], np.asarray(box[1])[list(self.used)])

    def sampling_box(self):
        box = self.base.sampling_box()
        return None if box is None else (np.asarray(box[0])[list(self.used)], np.asarray(box[1])[list(self.used)])

    def describe(self) -> str:
        return self.base.describe()
