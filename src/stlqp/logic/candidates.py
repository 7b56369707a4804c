"""Memos and quick tests for choosing among many candidate schedules of one formula.

Problem solved
--------------
A formula with several disjunctions (stlpy's ``MultiTarget``: five visits, each to one of
two boxes) has dozens of planned candidates ([`stlqp.logic.planner`][stlqp.logic.planner]),
each with orderings of its visits ([`stlqp.logic.visits`][stlqp.logic.visits]). Building
each one recomputes the same smooth approximations and tightenings, and the assumption
checks ([`stlqp.logic.checks`][stlqp.logic.checks]) search the same intersections
numerically. [`SetMemo`][stlqp.logic.candidates.SetMemo] computes each of those once per
set (by name, checked by value), and [`sure_to_fail`][stlqp.logic.candidates.sure_to_fail]
finds the candidates whose checks must fail (two sets that do not meet in one phase)
without running them.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence

import numpy as np
from numpy.typing import NDArray

from stlqp.data.phases import Phase
from stlqp.logic.depth import intersection_depth
from stlqp.sets.base import Complement, Set
from stlqp.sets.batch import ball_chains, point_values
from stlqp.sets.dependencies import restricted, set_dependencies

__all__ = ["SetMemo", "sure_to_fail"]


class SetMemo:
    """Per-formula memo of what is computed per set: smooth versions, tightenings, disjointness, centres.

    Entries are keyed by set name and reused only when the set stored under that name is equal
    (by value) to the one asked about, so a memo can be shared by every candidate of one formula.

    Parameters
    ----------
    margin : float
        Two sets whose common depth is not larger than this count as disjoint.
    """

    def __init__(self, margin: float) -> None:
        self.margin = float(margin)
        self._made: dict[tuple[str, str], tuple[Set, object]] = {}
        self._disjoint: dict[tuple[str, str], tuple[Set, Set, bool]] = {}
        self._centres: dict[str, tuple[Set, NDArray[np.float64] | None]] = {}
        self._alone: dict[str, tuple[Set, float]] = {}

    def made(self, what: str, name: str, set_: Set, make: Callable[[Set], object]) -> object:
        """``make(set_)`` once per ``(what, name)`` while the set under ``name`` stays equal."""
        key = (what, name)
        hit = self._made.get(key)
        if hit is not None and hit[0] == set_:
            return hit[1]
        value = make(set_)
        self._made[key] = (set_, value)
        return value

    def disjoint(self, a: str, set_a: Set, b: str, set_b: Set) -> bool:
        """Whether the two sets have no common point deeper than ``margin``."""
        if a == b:
            return False
        key = (a, b) if a < b else (b, a)
        first, second = (set_a, set_b) if a < b else (set_b, set_a)
        hit = self._disjoint.get(key)
        if hit is not None and hit[0] == first and hit[1] == second:
            return hit[2]
        quick = _quick_disjoint(set_a, set_b, self.margin)
        if quick is not None:
            result = quick
        elif _common_centre(set_a, set_b, self.margin):
            result = False
        else:
            try:
                with np.errstate(all="ignore"):
                    depth = self._pair_depth(a, set_a, b, set_b)
                result = not depth > self.margin
            except (ValueError, TypeError, ArithmeticError):
                result = False
        self._disjoint[key] = (first, second, result)
        return result

    def _pair_depth(self, a: str, set_a: Set, b: str, set_b: Set) -> float:
        """``intersection_depth([set_a, set_b])``'s depth. Two sets on disjoint coordinates (two robots' goals
        and separations of a team) meet as deep as the lesser of their own depths, which is what
        ``intersection_depth`` finds for them, set by set; each set's own depth is found once here."""
        n = set_a.dim
        if set_b.dim == n and set(set_dependencies(set_a, n)).isdisjoint(set_dependencies(set_b, n)):
            depth = math.inf
            for name, region in ((a, set_a), (b, set_b)):
                hit = self._alone.get(name)
                if hit is None or hit[0] != region:
                    hit = (region, intersection_depth([region])[0])
                    self._alone[name] = hit
                depth = min(depth, hit[1])
            return depth
        return intersection_depth([set_a, set_b])[0]

    def any_disjoint(self, a: str, set_a: Set, others: Sequence[tuple[str, Set]]) -> bool:
        """``any(self.disjoint(a, set_a, b, set_b) for b, set_b in others)``, the pairs that the quick test
        leaves open and the centre of ``set_a``'s sampling box decides (it lies deeper than ``margin`` in
        both: they meet) found together: the balls under complements and tightenings among ``others`` are
        evaluated at that centre at once ([`point_values`][stlqp.sets.batch.point_values], each equal to
        the set's ``value`` there) and compared as ``_common_centre`` compares them. The other pairs, in
        order, by ``disjoint``."""
        open_: list[tuple[str, Set]] = []
        for b, set_b in others:
            if a == b:
                continue
            key = (a, b) if a < b else (b, a)
            first, second = (set_a, set_b) if a < b else (set_b, set_a)
            hit = self._disjoint.get(key)
            if hit is not None and hit[0] == first and hit[1] == second:
                if hit[2]:
                    return True
                continue
            open_.append((b, set_b))
        centre = _box_centre(set_a)
        chains = [(b, set_b) for b, set_b in open_ if ball_chains([set_b], set_b.dim)[0]]
        met: set[str] = set()
        if centre is not None and chains and centre.shape == (set_a.dim,):
            try:
                with np.errstate(all="ignore"):
                    value_a = float(set_a.value(centre))
                    at_centre = point_values([set_b for _, set_b in chains], centre.tolist())
            except (ValueError, TypeError, ArithmeticError):
                at_centre = []
            for (b, set_b), value_b in zip(chains, at_centre):
                if _quick_disjoint(set_a, set_b, self.margin) is None and max(value_a, value_b) < -self.margin:
                    key = (a, b) if a < b else (b, a)
                    first, second = (set_a, set_b) if a < b else (set_b, set_a)
                    self._disjoint[key] = (first, second, False)  # what disjoint finds: a common centre
                    met.add(b)
        return any(self.disjoint(a, set_a, b, set_b) for b, set_b in open_ if b not in met)

    def centre(self, name: str, set_: Set) -> NDArray[np.float64] | None:
        """The deepest point of the set (``None`` when it has none that is finite)."""
        hit = self._centres.get(name)
        if hit is not None and hit[0] == set_:
            return hit[1]
        try:
            with np.errstate(all="ignore"):
                depth, point = intersection_depth([set_])
            value = np.asarray(point, dtype=float) if math.isfinite(depth) else None
        except (ValueError, TypeError, ArithmeticError):
            value = None
        self._centres[name] = (set_, value)
        return value


def _outside_of_bounded(s: Set) -> bool:
    """``s`` is the outside of a bounded set (an obstacle's outside): it holds every far point."""
    return isinstance(s, Complement) and s.inner.bounding_box() is not None


def _quick_disjoint(a: Set, b: Set, margin: float) -> bool | None:
    """Disjointness decided without a search, or ``None``.

    * The outsides of two bounded sets meet, arbitrarily deep: the points far from both.
    * Two bounded sets whose bounding boxes do not overlap are disjoint; for distance-like sets a
      common point deeper than ``margin`` has the ball of radius ``margin`` around it in both
      (``|h|`` is at most the distance to the boundary), so bounding boxes that overlap by less
      than ``2 margin`` along some axis also mean no such point.
    * Two sets that depend only on some coordinates ``P`` (the positions of a double integrator,
      unbounded in its velocities) are decided as their restrictions to ``P``: the sets are those
      restrictions times the other coordinates' space, with the same ``h``, so they meet as deep as
      their restrictions do.
    """
    if _outside_of_bounded(a) and _outside_of_bounded(b):
        return False
    n = a.dim
    used = tuple(sorted(set(set_dependencies(a, n)) | set(set_dependencies(b, n))))
    if 0 < len(used) < n and b.dim == n:
        rest = np.zeros(n)
        return _quick_disjoint(restricted(a, used, rest), restricted(b, used, rest), margin)
    try:
        box_a, box_b = a.bounding_box(), b.bounding_box()
    except (ValueError, TypeError, ArithmeticError):
        return None
    if box_a is None or box_b is None:
        return None
    lower = np.maximum(np.asarray(box_a[0], dtype=float), np.asarray(box_b[0], dtype=float))
    upper = np.minimum(np.asarray(box_a[1], dtype=float), np.asarray(box_b[1], dtype=float))
    width = float(np.min(upper - lower))
    if width < 0.0 or (a.distance_like and b.distance_like and width < 2.0 * margin):
        return True
    return None


def _box_centre(s: Set) -> NDArray[np.float64] | None:
    """The centre of ``s``'s sampling box (``None`` without one, or when it cannot be found)."""
    try:
        box = s.sampling_box()
        if box is None:
            return None
        return 0.5 * (np.asarray(box[0], dtype=float) + np.asarray(box[1], dtype=float))
    except (ValueError, TypeError, ArithmeticError):
        return None


def _common_centre(a: Set, b: Set, margin: float) -> bool:
    """Whether the centre of either set's sampling box lies deeper than ``margin`` in both sets."""
    for s in (a, b):
        try:
            box = s.sampling_box()
            if box is None:
                continue
            centre = 0.5 * (np.asarray(box[0], dtype=float) + np.asarray(box[1], dtype=float))
            with np.errstate(all="ignore"):
                if max(float(a.value(centre)), float(b.value(centre))) < -margin:
                    return True
        except (ValueError, TypeError, ArithmeticError):
            continue
    return False


def sure_to_fail(phases: Sequence[Phase], sets: Mapping[str, Set], memo: SetMemo) -> bool:
    """True when some phase asks for two sets that do not meet (its checks must fail).

    Every set a phase keeps or reaches (by the labels, which are set names) must meet every
    other one there (``docs/method.md``, "Spatio-temporal tasks", checks 2 and 3); two exact sets
    without a common point deeper than the margin make those checks fail whatever the rest.
    Pairs of outsides of bounded sets are not formed (they meet far away, as
    [`SetMemo.disjoint`][stlqp.logic.candidates.SetMemo.disjoint] would answer): a field of ``N``
    obstacles costs ``N`` pairs per other set, not ``N^2 / 2`` look-ups.
    """
    for phase in phases:
        names = [t.label for t in phase.keep] + [t.label for t in phase.reach]
        names = [n for n in dict.fromkeys(names) if n in sets]
        outside = [n for n in names if _outside_of_bounded(sets[n])]
        others = [n for n in names if not _outside_of_bounded(sets[n])]
        for i, a in enumerate(others):
            if memo.any_disjoint(a, sets[a], [(b, sets[b]) for b in others[i + 1 :] + outside]):
                return True
    return False
