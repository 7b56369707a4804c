r"""Order visits that a fragment formula asks for at the same time in sets that do not meet.

Problem solved
--------------
``F[0,5] A & F[0,5] B`` translates into two reach rows that both run on ``[0, 5)``
(``docs/method.md``, "Spatio-temporal tasks"): the state must end in ``A`` and ``B`` at
once, which fails when they are disjoint, although visiting one and then the other
satisfies the formula. The same happens when a visit overlaps a hold ``G[c,d] C`` in a
set disjoint from the visited one. [`order_visits`][stlqp.logic.visits.order_visits]
gives each such visit its own instant: ``F[a_i,b_i] P_i`` becomes ``F[s_{i-1}, s_i] P_i``
with ``a_i <= s_i <= b_i`` and the instants in the chosen order, outside the holds of
disjoint sets. ``F[s_{i-1}, s_i] P_i`` implies ``F[a_i, b_i] P_i`` because
``[s_{i-1}, s_i]`` lies in ``[a_i, b_i]``, so every ordered formula implies the original.
An until ``H U[a_i,b_i] P_i`` that the planner left open is a visit of ``P_i`` too, whose
held set ``H`` is released at its instant: it becomes ``G[0, s_i] H & F[s_{i-1}, s_i] P_i``
(``P_i`` met at some ``tau`` in ``[s_{i-1}, s_i]``, ``H`` held on ``[0, s_i]``, which contains
``[0, tau]``: the until holds with the witness ``tau``); it competes with the visits of sets
that miss ``P_i`` or ``H``. [`resolve_untils`][stlqp.logic.visits.resolve_untils] gives the
untils that no visit competes with the instant ``b_i``.

The instants split the time by estimated leg lengths: with ``l_i`` the distance from the
previous event (an initial state, a visited set, a held set) to ``P_i`` (along a grid of the
sets held over the whole span of the visits, the obstacles' outsides,
[`stlqp.logic.geodesic`][stlqp.logic.geodesic]; without such sets, or where the grid cannot
tell, straight: ``h_{P_i}`` where ``-h`` is a distance, else the distance to the set's deepest
point), the instants
maximise the least ratio ``(s_i - s_{i-1}) / l_i``: a bisection over the ratio ``r``
with the earliest placement ``s_i = max(a_i, s_{i-1} + r l_i)``. With ``leg_time`` (a double
integrator: [`stlqp.control.traveltime`][stlqp.control.traveltime], from rest to rest under its
acceleration and kept speed) ``l_i`` is replaced by that estimated time of the leg, so that short legs,
which a double integrator spends mostly accelerating and braking, get their share; feasible when every
``s_i <= b_i`` and every hold is reached in time. The estimate only chooses the split;
the schedule's checks and the run decide whether it works. Up to ``MAX_PERMUTED`` visits
are tried in every order; more in the order of their deadlines.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from stlqp.core.text import format_time
from stlqp.logic.candidates import SetMemo
from stlqp.logic.geodesic import KeptDistances
from stlqp.logic.stl_formula import (
    Always,
    And,
    Eventually,
    Formula,
    Interval,
    Literal,
    Not,
    Predicate,
    Until,
    conjuncts,
)
from stlqp.sets.base import Set
from stlqp.sets.nonsmooth import Intersection

__all__ = ["MAX_PERMUTED", "OrderedVisits", "order_visits", "resolve_untils"]

#: Most visits of one group tried in every order (``5! = 120`` orders).
MAX_PERMUTED = 5


@dataclass(frozen=True)
class OrderedVisits:
    """A fragment formula with some visits given their own instants.

    Attributes
    ----------
    formula : Formula
        The ordered formula (implies the one it came from).
    steps : tuple of str
        One line per ordered group: the order and the instants.
    ratio : float
        The least time per unit of estimated distance over the ordered legs (larger is
        easier; ``inf`` when every leg has length zero).
    """

    formula: Formula
    steps: tuple[str, ...]
    ratio: float


@dataclass(frozen=True)
class _Event:
    index: int  # position in the conjunct list
    name: str
    start: float
    end: float
    movable: bool  # a visit with a window (F[a,b], a < b), or a fixed hold (G, or F at an instant)
    held: str | None = None  # an until's left side, held from t = 0 up to the visit's instant


class _Legs:
    """Estimated distances between initial states, sets and sets: along the grid of what the leg
    keeps ([`stlqp.logic.geodesic`][stlqp.logic.geodesic]: the sets held over the whole span, and the
    held sides of the untils still closed) where there is one, else straight."""

    def __init__(
        self,
        sets: Mapping[str, Set],
        starts: NDArray[np.float64] | None,
        memo: SetMemo,
        kept: Callable[[frozenset[str]], KeptDistances | None] | None = None,
    ) -> None:
        self.sets = sets
        self.starts = starts
        self.memo = memo
        self.kept = kept
        self._known: dict[tuple[str | None, str, frozenset[str]], float | None] = {}

    def centre(self, name: str) -> NDArray[np.float64] | None:
        return self.memo.centre(name, self.sets[name])

    def to_set(self, points: NDArray[np.float64], name: str, closed: frozenset[str] = frozenset()) -> float:
        """The largest estimated distance from ``points`` (rows) to the set ``name``."""
        field = self.kept(closed) if self.kept is not None else None
        if field is None:
            return self._straight(points, name)
        toward = self.centre(name)
        around = [field.detour(p, self.sets[name], self._straight(p[None, :], name), toward) for p in points]
        if all(d is not None for d in around):
            return max(float(d) for d in around if d is not None)
        return self._straight(points, name)  # the grid cannot tell for some point: straight

    def _straight(self, points: NDArray[np.float64], name: str) -> float:
        """The largest straight-line estimate from ``points`` to the set ``name`` (once per points and set for
        all the candidates of a formula: kept in the shared memo)."""
        key = "straight from " + np.ascontiguousarray(points, dtype=float).tobytes().hex()
        return cast(float, self.memo.made(key, name, self.sets[name], lambda _: self._measured(points, name)))

    def _measured(self, points: NDArray[np.float64], name: str) -> float:
        target = self.sets[name]
        with np.errstate(all="ignore"):
            if target.distance_like:
                values = np.asarray(target.value(points), dtype=float).reshape(-1)
                d = float(np.max(np.maximum(values, 0.0)))
            else:
                c = self.centre(name)
                if c is None:
                    return 0.0
                inside = np.asarray(target.value(points), dtype=float).reshape(-1) <= 0.0
                dist = np.linalg.norm(points - c, axis=1)
                d = float(np.max(np.where(inside, 0.0, dist)))
        return d if math.isfinite(d) else 0.0

    def between(self, source: str | None, name: str, closed: frozenset[str] = frozenset()) -> float | None:
        """From the previous event (``None``: the initial states) to ``name`` with the untils ``closed``
        still held; ``None`` if unknown."""
        key = (source, name, closed)
        if key not in self._known:
            if source is None:
                self._known[key] = None if self.starts is None else self.to_set(self.starts, name, closed)
            else:
                c = self.centre(source)
                self._known[key] = 0.0 if c is None else self.to_set(c.reshape(1, -1), name, closed)
        return self._known[key]


def _place(
    order: Sequence[_Event], holds: Sequence[_Event], legs: dict[tuple[str | None, str], float], t0: float, r: float
) -> list[tuple[_Event, float, float]] | None:
    """Earliest instants at ratio ``r``: ``(event, previous end, instant)`` per visit, or ``None``."""
    now, here = t0, None
    pending = sorted(holds, key=lambda h: h.start)
    out: list[tuple[_Event, float, float]] = []
    k = 0
    for v in order:
        while True:
            earliest = max(v.start, now + r * legs[(here, v.name)])
            if k < len(pending):
                h = pending[k]
                fits = earliest <= v.end and earliest + r * legs[(v.name, h.name)] <= h.start
                if not fits:
                    if now + r * legs[(here, h.name)] > h.start + 1e-12:
                        return None
                    now, here = max(now, h.end), h.name
                    k += 1
                    continue
            break
        if earliest > v.end + 1e-12:
            return None
        out.append((v, now, min(earliest, v.end)))
        now, here = min(earliest, v.end), v.name
    for h in pending[k:]:
        if now + r * legs[(here, h.name)] > h.start + 1e-12:
            return None
        now, here = max(now, h.end), h.name
    return out


def _best_ratio(order, holds, legs, t0: float) -> float:
    if _place(order, holds, legs, t0, 0.0) is None:
        return -math.inf
    hi = 1.0
    while _place(order, holds, legs, t0, hi) is not None:
        hi *= 4.0
        if hi > 1e12:
            return math.inf
    lo = 0.0
    for _ in range(24):  # the ratio to 6e-8 of its bracket (the windows are rounded to 1 % of the span after)
        mid = 0.5 * (lo + hi)
        if _place(order, holds, legs, t0, mid) is not None:
            lo = mid
        else:
            hi = mid
    return lo


def _cannot_enter(order, holds, legs, t0: float, least: float) -> bool:
    """Whether the ratio of ``order`` is surely below ``least`` (the smallest of the best ratios kept), so
    that the order cannot be among them: without holds, placing at a ratio is monotone (each instant
    ``min(max(a_i, s_{i-1} + r l_i), b_i)`` grows with ``r`` and with the previous one, also in floats, whose
    rounding is monotone, for legs ``l_i >= 0``), so an order that cannot be placed at ``least`` has a
    bisected ratio below it (the ratio found is a placeable one); an order that ties ``least`` comes after
    the kept ones (a stable sort) and would not enter either. With holds, or an infinite ``least``, decided
    by the full search (``False``) unless ``least`` is infinite."""
    if math.isinf(least):
        return least > 0.0  # nothing exceeds an infinite ratio
    if holds or not all(v >= 0.0 for v in legs.values()):
        return False
    return _place(order, holds, legs, t0, least) is None


def _overlap(a: _Event, b: _Event) -> bool:
    """The windows share an open interval, or one is an instant inside the other."""
    lo, hi = max(a.start, b.start), min(a.end, b.end)
    return hi > lo or (hi == lo and (a.start == a.end or b.start == b.end))


def _nice(value: float, low: float, high: float, tolerance: float) -> float:
    """``value`` rounded to the fewest decimals that keep it in ``[low, high]`` and within ``tolerance``."""
    for digits in (0, 1, 2, 3, 4, 6):
        r = round(value, digits)
        if low - 1e-12 <= r <= high + 1e-12 and abs(r - value) <= tolerance:
            return r
    return value


def order_visits(
    formula: Formula,
    sets: Mapping[str, Set],
    *,
    initial_states: Sequence[ArrayLike] | None = None,
    margin: float = 0.05,
    orders: int = 3,
    memo: SetMemo | None = None,
    leg_time: Callable[[float], float] | None = None,
) -> tuple[OrderedVisits, ...]:
    """Orderings of the visits of ``formula`` that conflict in time and space (module docstring).

    Parameters
    ----------
    formula : Formula
        A conjunction of ``G[a,b] NAME`` and ``F[a,b] NAME`` (the fragment, after
        [`stlqp.logic.rewrite.rewrite`][stlqp.logic.rewrite.rewrite]).
    sets : mapping str -> Set
        The exact sets by name.
    initial_states : sequence of array_like, optional
        Initial states (the first leg starts there; without them it gets the mean leg).
    margin : float, default 0.05
        Two sets whose intersection is not deeper than this count as disjoint.
    orders : int, default 3
        Most orderings returned, best ratio first.
    memo : SetMemo, optional
        Disjointness and deepest points already computed for these sets (shared by the
        candidates of one formula).
    leg_time : callable, optional
        The estimated time of a leg of a given length (module docstring); ``None``: the length itself.

    Returns
    -------
    tuple of OrderedVisits
        Empty when no visits conflict (or no ordering fits the windows).
    """
    parts = conjuncts(formula)
    events: list[_Event] = []
    for i, c in enumerate(parts):
        if isinstance(c, (Always, Eventually)) and isinstance(c.child, Predicate) and math.isfinite(c.interval.end):
            movable = isinstance(c, Eventually) and c.interval.end > c.interval.start
            events.append(_Event(i, c.child.name, c.interval.start, c.interval.end, movable))
        elif isinstance(c, Until) and _is_until(c) and math.isfinite(c.interval.end):
            a, b = c.interval.start, c.interval.end
            events.append(_Event(i, cast(Predicate, c.right).name, a, b, b > a, cast(Predicate, c.left).name))
    visits = [e for e in events if e.movable]
    memo = memo if memo is not None else SetMemo(margin)
    conflicts = _conflicts(events, sets, memo)
    groups = _components(conflicts)
    if not groups or not visits:
        return ()
    starts = None
    if initial_states is not None and len(initial_states):
        starts = np.asarray([np.asarray(x, dtype=float).reshape(-1) for x in initial_states])
    legs_of = _Legs(sets, starts, memo, _kept_distances(parts, events, visits, sets, starts, memo))

    per_group: list[list[tuple[float, dict[int, tuple[float, float]], str]]] = []
    for group in groups:
        members = [events[k] for k in sorted(group)]
        group_visits = [e for e in members if e.movable]
        holds = [e for e in members if not e.movable]
        if not group_visits:
            continue
        per_group.append(_orderings(group_visits, holds, legs_of, orders, leg_time))
    if not per_group or any(not g for g in per_group):
        return ()
    out: list[OrderedVisits] = []
    for combo in itertools.islice(itertools.product(*per_group), orders):
        new_parts = list(parts)
        steps: list[str] = []
        ratio = math.inf
        for r, windows, text in combo:
            ratio = min(ratio, r)
            steps.append(text)
            for index, (lo, hi) in windows.items():
                part = parts[index]
                if isinstance(part, Until):  # held up to the visit's instant (module docstring)
                    new_parts[index] = And(
                        Always(Interval(0.0, hi), part.left), Eventually(Interval(lo, hi), part.right)
                    )
                else:
                    new_parts[index] = Eventually(Interval(lo, hi), part.child)  # type: ignore[attr-defined]
        flat = [c for p in new_parts for c in conjuncts(p)]
        formula_out = flat[0] if len(flat) == 1 else And(*flat)
        out.append(OrderedVisits(formula_out, tuple(steps), ratio))
    return tuple(out)


def _kept_distances(
    parts: Sequence[Formula],
    events: Sequence[_Event],
    visits: Sequence[_Event],
    sets: Mapping[str, Set],
    starts: NDArray[np.float64] | None,
    memo: SetMemo,
) -> Callable[[frozenset[str]], KeptDistances | None]:
    """Per set of untils still closed: the grid distances inside the sets held over the whole span
    of the visits and those untils' held sides (``None``: nothing held)."""
    first, last = min(e.start for e in visits), max(e.end for e in visits)
    always = {
        e.name
        for e in events
        if not e.movable and isinstance(parts[e.index], Always) and e.start <= first + 1e-9 and e.end >= last - 1e-9
    }
    points = starts if starts is not None else np.zeros((0, next(iter(sets.values())).dim))
    joined = [sets[e.name] for e in visits]

    def field(closed: frozenset[str]) -> KeptDistances | None:
        held = sorted(always | closed)
        if not held:
            return None
        key = "|".join(held) + "@" + points.tobytes().hex()
        region = Intersection(tuple(sets[n] for n in held)) if len(held) > 1 else sets[held[0]]
        made = memo.made(
            "kept distances", key, region, lambda _: KeptDistances.around([sets[n] for n in held], points, joined)
        )
        return cast("KeptDistances | None", made)

    return field


def _is_until(c: Formula) -> bool:
    """An until between two set names (left by the planner for its instant to be chosen here)."""
    return isinstance(c, Until) and isinstance(c.left, Predicate) and isinstance(c.right, Predicate)


def _static(f: Formula) -> bool:
    """No temporal operator in ``f`` (set names, negations, conjunctions, constants)."""
    if isinstance(f, (Predicate, Literal)):
        return True
    if isinstance(f, Not):
        return _static(f.child)
    return isinstance(f, And) and all(_static(a) for a in f.args)


def resolve_untils(formula: Formula) -> Formula:
    """Each top-level until ``P U[a,b] Q`` of state formulas in ``formula`` as ``G[0,b] P & F[a,b] Q``.

    The instant of an until that no other visit competes with: ``Q`` reached by ``b`` (at some
    ``tau`` in ``[a, b]``) with ``P`` held on ``[0, b]``, which contains ``[0, tau]``, so the
    until holds with the witness ``tau``. Other conjuncts are kept as they are; a formula without
    such untils is returned as it is.
    """
    parts = conjuncts(formula)
    untils = [isinstance(c, Until) and _static(c.left) and _static(c.right) for c in parts]
    if not any(untils):
        return formula
    out: list[Formula] = []
    for c, is_until in zip(parts, untils):
        if is_until:
            u = cast(Until, c)
            out += [Always(Interval(0.0, u.interval.end), u.left), Eventually(u.interval, u.right)]
        else:
            out.append(c)
    return out[0] if len(out) == 1 else And(*out)


def _conflicts(events: Sequence[_Event], sets: Mapping[str, Set], memo: SetMemo) -> dict[int, set[int]]:
    """Pairs of events (at least one a visit) whose windows overlap and whose sets do not meet."""
    conflicts: dict[int, set[int]] = {k: set() for k in range(len(events))}
    for i, j in itertools.combinations(range(len(events)), 2):
        a, b = events[i], events[j]
        if (a.movable or b.movable) and _overlap(a, b) and _apart(a, b, sets, memo):
            conflicts[i].add(j)
            conflicts[j].add(i)
    return conflicts


def _apart(a: _Event, b: _Event, sets: Mapping[str, Set], memo: SetMemo) -> bool:
    """The sets of ``a`` and ``b`` do not meet, or one's set misses the other's held set (an until's left)."""
    pairs = [(a.name, b.name)] + [(a.held, b.name)] * (a.held is not None) + [(a.name, b.held)] * (b.held is not None)
    return any(memo.disjoint(p, sets[p], q, sets[q]) for p, q in pairs if p is not None and q is not None)


def _components(conflicts: dict[int, set[int]]) -> list[set[int]]:
    seen: set[int] = set()
    out: list[set[int]] = []
    for k, nb in conflicts.items():
        if k in seen or not nb:
            continue
        stack, comp = [k], set()
        while stack:
            i = stack.pop()
            if i in comp:
                continue
            comp.add(i)
            stack.extend(conflicts[i] - comp)
        seen |= comp
        out.append(comp)
    return out


def _orderings(
    visits: Sequence[_Event],
    holds: Sequence[_Event],
    legs_of: _Legs,
    keep: int,
    leg_time: Callable[[float], float] | None = None,
) -> list[tuple[float, dict[int, tuple[float, float]], str]]:
    names = {e.name for e in visits} | {e.name for e in holds}
    known = [d for a in names for b in names if a != b and (d := legs_of.between(a, b))]
    fallback = float(np.mean(known)) if known else 1.0
    timed = (lambda d: d) if leg_time is None else (lambda d: 0.0 if d <= 0.0 else float(leg_time(d)))

    tables: dict[tuple[frozenset[str], ...], dict[tuple[str | None, str], float]] = {}
    ordered_names = sorted(names)

    def table(order: Sequence[_Event]) -> dict[tuple[str | None, str], float]:
        """The legs of ``order``: into a visit, with the untils of it and of the later visits still closed
        (one table per pattern of closed untils, read only: without untils every order shares one)."""
        closed = {v.name: frozenset(w.held for w in order[i:] if w.held) for i, v in enumerate(order)}
        key = tuple(closed.get(b, frozenset()) for b in ordered_names)
        if key not in tables:
            tables[key] = legs_for(closed)
        return tables[key]

    def legs_for(closed: dict[str, frozenset[str]]) -> dict[tuple[str | None, str], float]:
        legs: dict[tuple[str | None, str], float] = {}
        for b in names:
            shut = closed.get(b, frozenset())
            for a in names:
                d = 0.0 if a == b else legs_of.between(a, b, shut)
                legs[(a, b)] = 0.0 if d is None else timed(d)
            d = legs_of.between(None, b, shut)
            legs[(None, b)] = timed(fallback if d is None else d)
        return legs

    t0 = min(e.start for e in list(visits) + list(holds))
    if len(visits) <= MAX_PERMUTED:
        candidates = [list(p) for p in itertools.permutations(visits)]
    else:
        candidates = [sorted(visits, key=lambda e: (e.end, e.start))]
    scored = []
    kept_ratios: list[float] = []  # the `keep` best ratios so far, largest first
    for order in candidates:
        legs = table(order)
        if keep > 0 and len(kept_ratios) == keep and _cannot_enter(order, holds, legs, t0, kept_ratios[-1]):
            continue
        r = _best_ratio(order, holds, legs, t0)
        if r > 0.0 or (r == 0.0 and all(legs[k] == 0.0 for k in legs)):
            scored.append((r, order, legs))
            kept_ratios = sorted([*kept_ratios, r], reverse=True)[:keep]
    scored.sort(key=lambda item: -item[0])
    out = []
    for r, order, legs in scored[:keep]:
        placed = _place(order, holds, legs, t0, 0.0 if math.isinf(r) else r)
        if placed is None:  # pragma: no cover - r was feasible
            continue
        windows: dict[int, tuple[float, float]] = {}
        shown = []
        span = max(e.end for e in visits) - t0
        last_raw, last_rounded = -math.inf, -math.inf
        for event, previous_end, instant in placed:
            start = last_rounded if previous_end == last_raw else previous_end
            s = _nice(instant, max(event.start, start), event.end, 0.01 * span)
            windows[event.index] = (max(event.start, min(start, s)), s)
            last_raw, last_rounded = instant, s
            shown.append(f"{event.name} by {format_time(s)}")
        kept = [
            f"{h.name} at {format_time(h.start)}"
            if h.start == h.end
            else f"{h.name} on [{format_time(h.start)},{format_time(h.end)}]"
            for h in holds
        ]
        text = "visits in one window ordered: " + ", then ".join(shown)
        if kept:
            text += f" (around {', '.join(kept)})"
        out.append((r, windows, text))
    return out
