"""``h`` of many sets at many points: one NumPy expression per family of balls, their outsides and tightenings.

A field of 1,000 obstacles is 1,000 sets ``Complement(Ball(c_k, r_k))`` (perhaps tightened); evaluated
one by one on the same points, each costs its own pass through the kernel
([`Set.value`][stlqp.sets.base.Set.value], about 50 us however few the points).
[`values`][stlqp.sets.batch.values] evaluates the sets that are a plain [`Ball`][stlqp.sets.smooth.Ball]
under a chain of [`Complement`][stlqp.sets.base.Complement] and [`Tightened`][stlqp.sets.base.Tightened]
with one chain of the same kinds together, on arrays of shape ``(sets, points)``, with the operations of
their own formulas in the same order (``d_i = x_i - c_i``, ``|d|`` by ``numpy.hypot`` one coordinate after
the other, ``- r``, then ``+ margin`` or ``-`` outward): the values are those of ``Set.value``, bit for bit.
Every other set is evaluated by its own ``value``.

[`ball_chains`][stlqp.sets.batch.ball_chains] groups such sets into
[`BallChains`][stlqp.sets.batch.BallChains], one object per group whose ``formula(ops, x)`` is the
members' formula with their parameters laid along the points (member ``k`` on its own block of points):
the row kernel ([`stlqp.core.kernel`][stlqp.core.kernel]) then evaluates ``h``, ``dh/dx`` and the Lie
derivatives of every member on its own states in one pass of array operations, each element computed by
the same operations, in the same order, as the member's own formula on its states.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from stlqp.sets.base import Complement, Set, Tightened, kept_value
from stlqp.sets.smooth import Ball

__all__ = ["values", "extremes", "CHUNK", "BLOCK", "GAP", "BallChains", "ball_chains", "point_values"]

#: Values per block of sets evaluated together (1,000 obstacles on a run's 12,000 states: blocks of 87 sets).
CHUNK = 1 << 20


def _chain(region: Set) -> tuple[Ball, tuple[tuple[bool, float], ...]] | None:
    """``(ball, steps)`` when ``region`` is a ball under complements and tightenings, else ``None``;
    ``steps`` from the ball outward, ``(True, 0)`` a complement (``-h``), ``(False, m)`` a tightening (``h + m``).
    Found once per set (every evaluation of a field of obstacles asks)."""
    return kept_value(region, "chain", lambda: _find_chain(region))


def _find_chain(region: Set) -> tuple[Ball, tuple[tuple[bool, float], ...]] | None:
    steps: list[tuple[bool, float]] = []
    while True:
        if type(region) is Complement:
            steps.append((True, 0.0))
            region = region.inner
        elif type(region) is Tightened:
            steps.append((False, region.margin))
            region = region.base
        else:
            break
    if type(region) is not Ball:
        return None
    return region, tuple(reversed(steps))


@dataclass(frozen=True)
class _Group:
    """The members of one chain kind in ``values``: their rows, centres ``(K, dim)``, radii and margins ``(K, 1)``."""

    dim: int
    flips: tuple[bool, ...]
    rows: NDArray[np.intp]
    centres: NDArray[np.float64]
    radii: NDArray[np.float64]
    margins: tuple[NDArray[np.float64] | None, ...]


#: The last few ``(sets, dimension, groups, others)`` of ``values``: a depth search evaluates the same
#: field of sets at one point after another (held strongly, so the identities stay valid)
_PREPARED: list[tuple[tuple[Set, ...], int, list[_Group], list[int]]] = []


def _prepared(sets: Sequence[Set], dim: int) -> tuple[list[_Group], list[int]]:
    """The chains of ``sets`` grouped by kind with their parameters stacked, and the other sets' rows."""
    for known, known_dim, groups, others in _PREPARED:
        if known_dim == dim and len(known) == len(sets) and all(a is b for a, b in zip(known, sets)):
            return groups, others
    found: dict[tuple[bool, ...], list[tuple[int, Ball, tuple[tuple[bool, float], ...]]]] = {}
    others = []
    for k, region in enumerate(sets):
        chain = _chain(region)
        if chain is None or chain[0].dim != dim:
            others.append(k)
            continue
        ball, steps = chain
        found.setdefault(tuple(flip for flip, _ in steps), []).append((k, ball, steps))
    groups = [
        _Group(
            dim,
            flips,
            np.array([k for k, _, _ in members], dtype=np.intp),
            np.array([ball.center for _, ball, _ in members]).reshape(len(members), dim),
            np.array([ball.radius for _, ball, _ in members])[:, None],
            tuple(
                None if flip else np.array([steps[j][1] for _, _, steps in members])[:, None]
                for j, flip in enumerate(flips)
            ),
        )
        for flips, members in found.items()
    ]
    _PREPARED.insert(0, (tuple(sets), dim, groups, others))
    del _PREPARED[4:]
    return groups, others


def values(sets: Sequence[Set], points: ArrayLike) -> NDArray[np.float64]:
    """``h_k(x_p)`` of every set at every point, shape ``(len(sets), len(points))`` (``points``: ``(P, n)``).

    Equal to ``[s.value(points) for s in sets]`` (module docstring); a set that cannot be evaluated on
    arrays raises as its ``value`` does.
    """
    x = np.atleast_2d(np.asarray(points, dtype=float))
    out = np.empty((len(sets), x.shape[0]))
    groups, others = _prepared(sets, x.shape[1])
    for k in others:
        out[k] = np.broadcast_to(np.asarray(sets[k].value(x), dtype=float), (x.shape[0],))
    size = max(1, CHUNK // max(x.shape[0], 1))  # sets per block: its arrays hold about CHUNK values
    for group in groups:
        dim = group.dim
        for i in range(0, group.rows.size, size):
            part = slice(i, i + size)
            centres = group.centres[part]
            d = [x[None, :, j] - centres[:, j, None] for j in range(dim)]  # Ball.formula: x_i - c_i
            h = np.abs(d[0], out=d[0]) if dim == 1 else np.hypot(d[0], d[1], out=d[0])  # ARRAY_OPS.hypot
            for v in d[2:]:
                np.hypot(h, v, out=h)
            h -= group.radii[part]  # the same operations in place: no temporaries of (sets, points)
            for flip, margin in zip(group.flips, group.margins):
                if flip:
                    np.negative(h, out=h)
                else:
                    assert margin is not None
                    h += margin[part]
            out[group.rows[part]] = h
    return out


#: Samples per block of ``extremes``' bounding boxes.
BLOCK = 64

#: ``extremes`` prunes a block only beyond this relative gap (far above the rounding of a few float operations).
GAP = 1e-9


def extremes(sets: Sequence[Set], points: ArrayLike, largest: Sequence[bool]) -> NDArray[np.float64]:
    """The largest (``largest[k]``) or least ``h_k`` over the points of each set: equal to
    ``values(sets, points).max(axis=1)`` (or ``min``), without evaluating every set at every point.

    For a ball under complements and tightenings, ``h = g(|x - c|)`` with ``g`` the chain's float
    operations (``- r``, negations, ``+ margin``), each monotone (rounding to nearest is), so the
    extreme of ``h`` over the points is ``g`` of the extreme of the computed ``|x_p - c|`` (the least
    one or the largest, by the number of negations): exactly the extreme of the values. That extreme
    is searched on blocks of ``BLOCK`` consecutive points: the distance from ``c`` to a block's
    bounding box bounds every point's distance below, the distance to its farthest corner above, and a
    block is skipped only when its bound is beyond the best bound of another block by the relative
    ``GAP`` (its points can then be neither the least nor the largest distance, as the computed
    distances are within a few roundings of the exact ones); the points of the other blocks are
    evaluated as ``values`` evaluates them (``d_i = x_i - c_i``, ``numpy.hypot``). Other sets, and
    coordinates beyond ``1e150`` (where the bounds' squares could overflow), by ``values``.
    """
    x = np.atleast_2d(np.asarray(points, dtype=float))
    count, dim = x.shape
    out = np.empty(len(sets))
    groups, others = _prepared(sets, dim)
    if not count or not np.all(np.abs(x) < 1e150):
        groups, others = [], list(range(len(sets)))
    for k in others:
        v = np.broadcast_to(np.asarray(sets[k].value(x), dtype=float), (count,))
        out[k] = v.max() if largest[k] else v.min()
    if not groups:
        return out
    blocks = -(-count // BLOCK)
    padded = np.concatenate([x, np.repeat(x[-1:], blocks * BLOCK - count, axis=0)]).reshape(blocks, BLOCK, dim)
    low, high = padded.min(axis=1), padded.max(axis=1)  # (blocks, dim)
    for group in groups:
        centres = group.centres
        if not np.all(np.abs(centres) < 1e150):
            for k in group.rows.tolist():
                v = np.broadcast_to(np.asarray(sets[k].value(x), dtype=float), (count,))
                out[k] = v.max() if largest[k] else v.min()
            continue
        # h = g(|d|) increases with |d| after an even number of negations: its largest value at the
        # largest distance; after an odd number, at the least
        flips = sum(group.flips) % 2
        farthest = np.array([largest[k] != bool(flips) for k in group.rows.tolist()])
        c = centres[:, None, :]
        near = np.sqrt((np.maximum(np.maximum(low[None] - c, c - high[None]), 0.0) ** 2).sum(axis=2))  # (K, blocks)
        far = np.sqrt((np.maximum(np.abs(c - low[None]), np.abs(c - high[None])) ** 2).sum(axis=2))
        least_far = far.min(axis=1, keepdims=True)  # some point is at most this far
        most_near = near.max(axis=1, keepdims=True)  # some point is at least this far
        keep = np.where(
            farthest[:, None], far >= most_near * (1.0 - GAP) - 1e-200, near <= least_far * (1.0 + GAP) + 1e-200
        )
        member, block = np.nonzero(keep)  # sorted by member: every member keeps its best block
        index = (block[:, None] * BLOCK + np.arange(BLOCK)[None, :]).reshape(-1)
        owner = np.repeat(member, BLOCK)
        valid = index < count
        index, owner = index[valid], owner[valid]
        d = [x[index, i] - centres[owner, i] for i in range(dim)]  # Ball.formula: x_i - c_i
        a = np.abs(d[0]) if dim == 1 else np.hypot(d[0], d[1])
        for v in d[2:]:
            a = np.hypot(a, v)
        starts = np.flatnonzero(np.r_[True, owner[1:] != owner[:-1]])
        best = np.where(farthest, np.maximum.reduceat(a, starts), np.minimum.reduceat(a, starts))
        h = best - group.radii[:, 0]  # the chain's operations, as values applies them
        for flip, margin in zip(group.flips, group.margins):
            if flip:
                h = -h
            else:
                assert margin is not None
                h = h + margin[:, 0]
        out[group.rows] = h
    return out


class BallChains:
    """Balls under one chain of complements and tightenings, member ``k`` on points ``k * count ...``.

    ``formula(ops, x)`` takes coordinates of ``len(members) * count`` points, the first ``count`` for
    the first member, the next for the second, and so on, and returns each member's ``h`` and ``dh/dx``
    at its own points: ``Ball.formula`` (``d_i = x_i - c_i``,
    ``|d|`` by ``ops.hypot``, ``- r``, the gradient ``ops.divide_or_zero(d, |d|)``), then each
    [`Complement`][stlqp.sets.base.Complement] (``-h``, ``-dh/dx``) and
    [`Tightened`][stlqp.sets.base.Tightened] (``h + margin``) from the ball outward, with the members'
    parameters repeated along their points: elementwise the same operations as each member's formula,
    so the values equal theirs bit for bit (tests/test_sets_batch.py compares).

    Parameters
    ----------
    members : sequence of Set
        Each a ball under the chain ``steps`` ([`ball_chains`][stlqp.sets.batch.ball_chains]).
    count : int or sequence of int
        Points per member (the same for all, or one count per member: member ``k`` then on the points
        after those of the members before it).
    """

    def __init__(self, members: Sequence[Set], count: int | Sequence[int]) -> None:
        chains = [_chain(region) for region in members]
        if not chains or any(c is None for c in chains):
            raise ValueError("every member must be a ball under complements and tightenings")
        found = [c for c in chains if c is not None]
        flips = tuple(flip for flip, _ in found[0][1])
        if any(tuple(flip for flip, _ in steps) != flips or ball.dim != found[0][0].dim for ball, steps in found):
            raise ValueError("the members must share their chain of complements and tightenings and dimension")
        self.members = tuple(members)
        repeats = np.asarray(count, dtype=np.intp)
        self.flips = flips
        self.dim = found[0][0].dim
        centres = np.array([ball.center for ball, _ in found], dtype=float).reshape(len(found), self.dim)
        self._centres = [np.repeat(centres[:, i], repeats) for i in range(self.dim)]
        self._radii = np.repeat(np.array([ball.radius for ball, _ in found], dtype=float), repeats)
        self._margins = [
            None if flip else np.repeat(np.array([steps[j][1] for _, steps in found], dtype=float), repeats)
            for j, flip in enumerate(flips)
        ]

    def formula(self, ops: Any, x: Sequence[Any]) -> tuple[Any, list[Any]]:
        """``h`` and ``dh/dx`` of every member at its points (class docstring)."""
        d = [xi - ci for xi, ci in zip(x, self._centres)]
        norm = ops.hypot(d)
        h, grad = norm - self._radii, ops.divide_or_zero(d, norm)
        for flip, margin in zip(self.flips, self._margins):
            if flip:
                h, grad = -h, [-g for g in grad]
            else:
                h = h + margin
        return h, grad


def point_values(sets: Sequence[Set], x: Sequence[float]) -> list[float]:
    """``float(s.value(x))`` of every set at one state ``x``, equal to it: a set's ``value`` at one state
    runs its formula on Python floats ([`Set.value_and_gradient`][stlqp.sets.base.Set.value_and_gradient]),
    and for a ball under complements and tightenings these are the same float operations written out
    (``d_i = x_i - c_i``, ``math.hypot`` as the float kernel's ``hypot``, ``- r``, then ``-h`` or
    ``h + margin`` outward) without the kernel's calls; other sets are evaluated by their ``value``."""
    state = [float(v) for v in x]
    point = np.asarray(state, dtype=float)
    out = []
    for region in sets:
        found = _chain(region)
        if found is None or found[0].dim != len(state):
            out.append(float(region.value(point)))
            continue
        ball, steps = found
        h = math.hypot(*[xi - ci for xi, ci in zip(state, ball.center.tolist())]) - ball.radius
        for flip, margin in steps:
            h = -h if flip else h + margin
        out.append(h)
    return out


def ball_chains(sets: Sequence[Set], dim: int) -> tuple[list[list[int]], list[int]]:
    """The positions of ``sets`` grouped by chain (balls of dimension ``dim`` under one chain of complements
    and tightenings, [`BallChains`][stlqp.sets.batch.BallChains]), and the positions of the others."""
    groups: dict[tuple[bool, ...], list[int]] = {}
    rest: list[int] = []
    for k, region in enumerate(sets):
        found = _chain(region)
        if found is None or found[0].dim != dim:
            rest.append(k)
            continue
        groups.setdefault(tuple(flip for flip, _ in found[1]), []).append(k)
    return list(groups.values()), rest
