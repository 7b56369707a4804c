"""Whether a kept union of sets lets the state get from where it is to what it must reach.

Problem solved
--------------
``G[0,15] (S1 | S2 | ... | S15) & F[0,15] S15`` keeps the union of the stepping stones
([`stlqp.sets.union.Union`][stlqp.sets.union.Union]); the checks of a phase (its keep and reach
sets share a point) pass, since ``S15`` is in the union. But a continuous trajectory that never
leaves the union stays in one connected piece of it, and stones that do not touch are separate
pieces: from a start on ``S1`` the state can never reach ``S15``, and the CBF row of the union
parks it on the edge of its stone. [`union_checks`][stlqp.logic.connected.union_checks] refuses
such a phase before any simulation.

The argument. Two parts are *joined* when their intersection is deeper than the keep
tightening ``margin / 2`` (the controller keeps the tightened smooth union, so a passage thinner
than that is closed to it). Within a phase that keeps the union ``U``, a trajectory moves
between parts only through such intersections, so it can reach a target ``T`` only through a
part that meets ``T`` and is joined, through a chain of joined parts, to a part the state is
in at the phase start: ``x0`` for the first phase, the previous phase's targets after. A phase
whose targets meet no part of that component fails its check. (Joined parts are necessary, not
sufficient: the other checks and the run decide the rest.)

Depths of two boxes are in closed form (their intersection is a box: half its smallest side,
negative when empty); other pairs are first screened by their bounding boxes, then measured by
[`intersection_depth`][stlqp.logic.depth.intersection_depth].
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from stlqp.data.phases import Phase
from stlqp.logic.checks import Check, window_text
from stlqp.logic.depth import intersection_depth
from stlqp.sets.base import Set
from stlqp.sets.nonsmooth import Box
from stlqp.sets.union import Union

__all__ = ["joined_parts", "union_checks"]


def _pair_depth(a: Set, b: Set) -> float:
    """Depth of ``a n b`` (module docstring): closed form for two boxes, else screened by bounding boxes."""
    if isinstance(a, Box) and isinstance(b, Box):
        lower, upper = np.maximum(a.lower, b.lower), np.minimum(a.upper, b.upper)
        return float(np.min(upper - lower)) / 2.0
    boxes = a.bounding_box(), b.bounding_box()
    if boxes[0] is not None and boxes[1] is not None:
        gap = np.maximum(boxes[0][0], boxes[1][0]) - np.minimum(boxes[0][1], boxes[1][1])
        if float(gap.max()) > 0.0:  # bounding boxes apart: so are the sets
            return -float(gap.max()) / 2.0
    return float(intersection_depth([a, b])[0])


def joined_parts(union: Union, depth: float) -> list[set[int]]:
    """The connected components of the parts of ``union``, two parts joined when their intersection
    is deeper than ``depth``."""
    n = len(union.parts)
    parent = list(range(n))

    def root(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for i in range(n):
        for j in range(i + 1, n):
            if root(i) != root(j) and _pair_depth(union.parts[i], union.parts[j]) > depth:
                parent[root(i)] = root(j)
    groups: dict[int, set[int]] = {}
    for i in range(n):
        groups.setdefault(root(i), set()).add(i)
    return list(groups.values())


def union_checks(
    phases: Sequence[Phase],
    exact: Mapping[str, Set],
    margin: float,
    initial_states: Sequence[ArrayLike] | None,
) -> list[Check]:
    """One [`Check`][stlqp.logic.checks.Check] per phase, kept union and start: the targets are reachable
    inside the union (module docstring).

    Phases are followed in order; a phase starts where the previous one's targets are (the first at
    each initial state; without initial states the first phase is not checked).
    """
    starts: list[tuple[str, list[NDArray[np.float64]] | list[Set]]]
    starts = [(_point_text(x), [np.asarray(x, dtype=float)]) for x in (initial_states or ())]
    out = []
    components: dict[str, list[set[int]]] = {}
    for phase in phases:
        unions = [(t.label, exact[t.label]) for t in phase.keep if isinstance(exact.get(t.label), Union)]
        targets = [(r.label, exact.get(r.label, r.target)) for r in phase.reach]
        for name, union in unions:
            if not targets:
                continue
            assert isinstance(union, Union)
            groups = components.setdefault(name, joined_parts(union, margin / 2.0))
            for where, sources in starts:
                held = _parts_holding(union, sources)
                reachable = set().union(*(g for g in groups if g & held))
                for target_name, target in targets:
                    depths = [_pair_depth(union.parts[j], target) for j in sorted(reachable)]
                    best = max(depths, default=-math.inf)
                    label = f"phase {window_text(phase.start, phase.end)}"
                    if best > 0.0:
                        msg = (
                            f"{label}: keep '{name}' joins {where} to reach '{target_name}' "
                            f"({len(reachable)} of its {len(union.parts)} parts joined to the start; depth {best:.3g})"
                        )
                    else:
                        msg = (
                            f"{label}: keep '{name}' does not join {where} to reach '{target_name}': none of its "
                            f"{len(reachable)} parts joined to the start (overlaps deeper than {margin / 2:g}) meets "
                            f"'{target_name}', and a trajectory that keeps '{name}' cannot leave them"
                        )
                    name_of = f"{label}: keep '{name}' from {where} to '{target_name}'"
                    out.append(Check(name_of, best > 0.0, best, msg, None, where.startswith("x0")))
        starts = [(f"'{label}'", [target]) for label, target in targets] if targets else starts
    return out


def _parts_holding(union: Union, sources: Sequence) -> set[int]:
    """Parts of ``union`` that contain a start point or meet a start set."""
    found: set[int] = set()
    for source in sources:
        for j, part in enumerate(union.parts):
            if isinstance(source, Set):
                inside = _pair_depth(part, source) > 0.0
            else:
                inside = float(np.asarray(part.value(source)).reshape(-1)[0]) < 0.0
            if inside:
                found.add(j)
    return found


def _point_text(x: ArrayLike) -> str:
    return "x0 (" + ", ".join(f"{v:g}" for v in np.asarray(x, dtype=float).reshape(-1)) + ")"
