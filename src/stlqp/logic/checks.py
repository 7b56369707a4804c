"""The assumption checks of a schedule, each with its margin and a sentence for people.

Problem solved
--------------
The guarantees of the paper (Theorems 4 and 5) rest on assumptions stated in
Section IV before Problem 2: consecutive sets meet (``S_i`` meets
``S_{i+1}``, ``S_s`` meets ``S_0``) and every deadline leaves time
(``t_{i+1} - t_i >= Tbar > 0``). [`assumption_checks`][stlqp.logic.checks.assumption_checks] checks
them on the phases that [`stlqp.logic.schedule`][stlqp.logic.schedule] built, with numeric
margins: (1) every deadline leaves time after its window start, (2) the sets
a phase keeps and reaches share a point, by the depth of
[`intersection_depth`][stlqp.logic.depth.intersection_depth], (3) every reach target is nonempty
after tightening, (4) every initial state lies in the sets ``x(0)`` must be
in. Check (5), that a kept union of sets joins the start of each phase to
its targets, is [`stlqp.logic.connected`][stlqp.logic.connected]'s. Each result is a [`Check`][stlqp.logic.checks.Check] whose message names the conjuncts behind
it. The checks and their margins: ``docs/method.md``, "Spatio-temporal
tasks" and "Margins".
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from stlqp.core.jsonsafe import json_float
from stlqp.core.text import format_time
from stlqp.data.phases import Phase
from stlqp.logic.depth import intersection_depth
from stlqp.logic.fragment import Task
from stlqp.sets.base import Set
from stlqp.sets.batch import values as batch_values

__all__ = ["Check", "assumption_checks", "window_text"]


def window_text(start: float, end: float) -> str:
    """``[5, 15)``: the window ``[start, end)`` as text for messages."""
    return f"[{format_time(start)}, {format_time(end)})"


@dataclass(frozen=True)
class Check:
    """One assumption check.

    Attributes
    ----------
    name : str
        Short identifier, e.g. ``"phase [5, 15): reach S2 with keep S1"``.
    passed : bool
        Whether the assumption holds (``margin > 0``).
    margin : float
        How much room there is (positive) or how much is missing (negative),
        in the units of the check (time or state distance).
    message : str
        A sentence for people, with the margin.
    witness : tuple of float, optional
        A point achieving the margin (intersection checks).
    initial_state : bool
        The check is about one initial state (``x(0)`` in a set), not about
        the formula and its sets: when it fails, only runs from that state
        are affected.
    """

    name: str
    passed: bool
    margin: float
    message: str
    witness: tuple[float, ...] | None = None
    initial_state: bool = False

    def to_dict(self) -> dict:
        """JSON-safe dictionary."""
        return {
            "name": self.name,
            "passed": self.passed,
            "margin": json_float(self.margin),
            "message": self.message,
            "witness": None if self.witness is None else [float(v) for v in self.witness],
        }


def _names(role: str, names: Sequence[str], conjuncts: Mapping[str, str] | None = None) -> str:
    """``keep 'A' (G[0,5] A), 'B' (...)``: the set names with the conjuncts that put them in the phase."""
    conjuncts = conjuncts or {}
    shown = list(names)
    if len(shown) > LISTED_NAMES:  # a team's pairwise separations: the first few, the last, and how many
        text = ", ".join(f"'{n}'" for n in shown[: LISTED_NAMES - 1])
        return f"{role} {len(shown)} sets: {text}, ..., '{shown[-1]}'"
    return f"{role} " + ", ".join(f"'{n}'" + (f" ({conjuncts[n]})" if n in conjuncts else "") for n in shown)


#: Up to this many set names are listed in a message with their conjuncts; more are counted.
LISTED_NAMES = 4


def _phase_conjuncts(phase: Phase, tasks: Sequence[Task]) -> tuple[dict[str, str], dict[str, str]]:
    """The conjuncts behind the phase's keep and reach rows, by set name (for messages)."""

    def active(window: tuple[float, float] | None) -> bool:
        return window is not None and window[0] <= phase.start < window[1]

    keep: dict[str, list[str]] = {}
    reach: dict[str, list[str]] = {}
    for t in tasks:
        if active(t.keep_window):
            keep.setdefault(t.set_name, []).append(t.text)
        if active(t.reach_window):
            reach.setdefault(t.set_name, []).append(t.text)
    return ({k: " & ".join(v) for k, v in keep.items()}, {k: " & ".join(v) for k, v in reach.items()})


#: A depth beyond this is reported as unbounded (the search ran out to huge points of an unbounded set).
UNBOUNDED_DEPTH = 1e12


def _depth_text(depth: float) -> str:
    """``0.422``, or ``unbounded`` for a set the search found arbitrarily deep points of (an obstacle's outside)."""
    return "unbounded" if depth > UNBOUNDED_DEPTH else f"{depth:.3g}"


def _intersection_check(
    label: str, subject: str, obj: str, plural: bool, sets: Sequence[Set], cache: dict, key
) -> Check:
    if key not in cache:
        cache[key] = intersection_depth(sets, hints=cache.get("hints", ()))
    depth, x = cache[key]
    point = tuple(float(v) for v in x)
    # a negative depth -d: no point is within d of every set; for two sets, a gap of 2 d
    # between them (the midpoint of a shortest segment is d from both)
    miss = -depth
    gap = f"a gap of {2 * miss:.3g} between them" if len(sets) == 2 else f"no point within {miss:.3g} of all"
    if obj:
        if depth > 0:
            msg = f"{label}: {subject} meets {obj}: common depth {_depth_text(depth)}"
        else:
            msg = f"{label}: {subject} does not meet {obj}: {gap} (depth {depth:.3g})"
    elif plural:
        if depth > 0:
            msg = f"{label}: {subject} have a common point: depth {_depth_text(depth)}"
        else:
            msg = f"{label}: {subject} have no common point: {gap} (depth {depth:.3g})"
    else:
        if depth > 0:
            msg = f"{subject} is nonempty after tightening: depth {_depth_text(depth)}"
        else:
            msg = f"{subject} is empty after tightening: its depth is {depth:.3g}"
    name = f"{label}: {subject}" + (f" with {obj}" if obj else "")
    return Check(name, bool(depth > 0), float(depth), msg, point)


def _phase_checks(phase: Phase, cache: dict, tasks: Sequence[Task] = ()) -> list[Check]:
    label = f"phase {window_text(phase.start, phase.end)}"
    keep_of, reach_of = _phase_conjuncts(phase, tasks)
    keep_names = [t.label for t in phase.keep]
    keep_sets = [t.region for t in phase.keep]
    keep_key = tuple(("keep", n) for n in keep_names)
    out = []
    for r in phase.reach:
        if keep_sets:
            out.append(
                _intersection_check(
                    label,
                    _names("reach", [r.label], reach_of),
                    _names("keep", keep_names, keep_of),
                    False,
                    [r.target] + keep_sets,
                    cache,
                    (("reach", r.label),) + keep_key,
                )
            )
    if len(phase.reach) >= 2:
        reach_names = [t.label for t in phase.reach]
        # the translation holds a reached target until its deadline, so targets reached
        # in one phase must share a point; the formula itself may still be satisfiable
        # by visiting them in turn (a limit of the translation, docs/method.md "Spatio-temporal tasks")
        subject = _names("reach targets", reach_names, reach_of) + " (each held once reached, until its deadline)"
        if keep_names:
            subject += " and " + _names("keep", keep_names, keep_of)
        out.append(
            _intersection_check(
                label,
                subject,
                "",
                True,
                [t.target for t in phase.reach] + keep_sets,
                cache,
                tuple(("reach", n) for n in reach_names) + keep_key,
            )
        )
    if keep_sets and (len(keep_sets) >= 2 or not phase.reach):
        out.append(
            _intersection_check(
                label,
                _names("keep", keep_names),
                "",
                len(keep_sets) >= 2,
                keep_sets,
                cache,
                keep_key,
            )
        )
    return out


def _deadline_checks(tasks: Sequence[Task]) -> list[Check]:
    """Check (1): every deadline leaves time after its window start (``Tbar > 0``)."""
    checks: list[Check] = []
    for t in tasks:
        if t.reach_window is None:
            continue
        s, d = t.reach_window
        T = d - s
        checks.append(
            Check(
                f"deadline '{t.reach_key}'",
                T > 0,
                T,
                f"deadline '{t.reach_key}' ({t.text}): {T:g} s from the window start {format_time(s)}"
                + ("" if T > 0 else ": no time to reach it"),
            )
        )
    return checks


def _target_checks(targets: Mapping[str, Set], margin: float, cache: dict) -> list[Check]:
    """Check (3): every reach target is nonempty after tightening."""
    return [
        _intersection_check(
            f"target '{name}'",
            f"reach target '{name}' (tightened by {margin:g})",
            "",
            False,
            [target],
            cache,
            (("reach", name),),
        )
        for name, target in targets.items()
    ]


def _initial_sets(tasks: Sequence[Task]) -> list[tuple[str, str]]:
    """``(set name, conjunct)`` of every set ``x(0)`` must be in, first conjunct per set, in formula order."""
    names: dict[str, str] = {}
    for t in tasks:
        if t.initial:
            names.setdefault(t.set_name, t.text)
    return list(names.items())


def _initial_state_check(x: NDArray[np.float64], name: str, text: str, h: float, margin: float) -> Check:
    """Whether the initial state ``x`` is in the set ``name`` (needed by conjunct ``text``), given its ``h(x)``."""
    xt = "(" + ", ".join(f"{v:g}" for v in x) + ")"
    m = -float(h)
    if m > 0:
        msg = f"initial state {xt} is inside '{name}' by {m:.3g} ({text} needs x(0) in {name})"
        if m < margin / 2:
            msg += f"; less than the keep margin {margin / 2:g}, the CBF row pulls it deeper"
    else:
        msg = f"initial state {xt} is outside '{name}' by {-m:.3g}, but {text} needs x(0) in {name}"
    return Check(f"x0 {xt} in '{name}'", m > 0, m, msg, tuple(float(v) for v in x), True)


def _initial_state_checks(
    tasks: Sequence[Task], exact: Mapping[str, Set], margin: float, initial_states: Sequence[ArrayLike]
) -> list[Check]:
    """Check (4): every initial state is in every (exact) set ``x(0)`` must be in.

    The sets are evaluated on all the initial states together ([`values`][stlqp.sets.batch.values]: a
    field of balls in one array expression, each value that of the set's batch path).
    """
    names = _initial_sets(tasks)
    states = [np.asarray(x0, dtype=float).reshape(-1) for x0 in initial_states]
    if not states or not names:
        return []
    for x in states:
        for name, _ in names:
            if x.shape[0] != exact[name].dim:
                xt = "(" + ", ".join(f"{v:g}" for v in x) + ")"
                raise ValueError(f"initial state {xt} has {x.shape[0]} entries, set '{name}' is in R^{exact[name].dim}")
    X = np.stack(states)
    table = batch_values([exact[name] for name, _ in names], X)  # (sets, states)
    h = {name: table[k] for k, (name, _) in enumerate(names)}
    return [
        _initial_state_check(x, name, text, float(h[name][k]), margin)
        for k, x in enumerate(states)
        for name, text in names
    ]


def assumption_checks(
    schedule_phases: Sequence[Phase],
    tasks: Sequence[Task],
    targets: Mapping[str, Set],
    exact: Mapping[str, Set],
    margin: float,
    initial_states: Sequence[ArrayLike] | None,
) -> list[Check]:
    """Every assumption check, one per message: deadlines (1), targets (3), phases (2), initial states (4).

    Parameters
    ----------
    schedule_phases : sequence of Phase
        The phases of the schedule (controller sets, tightened).
    tasks : sequence of Task
        The conjuncts the phases come from (named in the messages).
    targets : mapping str -> Set
        The tightened reach target of every set that is reached.
    exact : mapping str -> Set
        The exact sets by name (initial states are checked against them).
    margin : float
        The tightening margin (named in the messages).
    initial_states : sequence of array_like or None
        Initial states to check (none when ``None``).

    Returns
    -------
    list of Check
        In the order deadlines, targets, phases, initial states; a check whose
        message another one already has is left out.
    """
    cache: dict = {"hints": tuple(initial_states or ())}  # the initial states: starts of the depth searches
    checks = _deadline_checks(tasks) + _target_checks(targets, margin, cache)
    # (2) sets that must hold together share a point
    for phase in schedule_phases:
        checks.extend(_phase_checks(phase, cache, tasks))
    if initial_states is not None:
        checks.extend(_initial_state_checks(tasks, exact, margin, initial_states))
    # one check per statement (several phases can ask the same, e.g. a keep set on its own)
    unique: dict[str, Check] = {}
    for c in checks:
        unique.setdefault(c.message, c)
    return list(unique.values())
