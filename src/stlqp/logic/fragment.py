r"""Which STL formulas synthesis takes, and the time windows each conjunct asks for.

Problem solved
--------------
The controller ([`stlqp.control.controller`][stlqp.control.controller]) can only be given formulas of
a fragment: a conjunction of ``G[a,b] P`` and ``F[a,b] P`` over set names
(``docs/spec-format.md``, ``[spec]``). This module

* checks that a formula lies in the fragment, else raises
  [`FragmentError`][stlqp.logic.fragment.FragmentError] naming the conjunct and why (or
  [`UnknownSetError`][stlqp.logic.fragment.UnknownSetError] for a predicate that names no set);
* gives every conjunct its [`Task`][stlqp.logic.fragment.Task]: the window ``[start, deadline)``
  of its reach (PT-CLF) row, paper eq. (Si+1 FxTS reach), and the window
  ``[a, b)`` of its keep (CBF) rows, eqs. (S inv), (Si inv const), on the
  breakpoints ``{0} U {finite interval ends}``
  ([`fragment_tasks`][stlqp.logic.fragment.fragment_tasks]).

[`stlqp.logic.schedule`][stlqp.logic.schedule] merges the tasks into phases and
[`stlqp.logic.checks`][stlqp.logic.checks] checks them. The translation rule and why it is
sound: ``docs/method.md``, "Spatio-temporal tasks".
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

from stlqp.core.jsonsafe import json_float
from stlqp.core.text import format_time
from stlqp.logic.stl_formula import (
    Always,
    And,
    Eventually,
    Formula,
    Interval,
    Literal,
    Not,
    Or,
    Predicate,
    Until,
    conjuncts,
)
from stlqp.logic.stl_parse import as_formula
from stlqp.sets.base import Set

__all__ = [
    "MAX_TIME",
    "FRAGMENT_TEXT",
    "FragmentError",
    "UnknownSetError",
    "Task",
    "fragment_tasks",
    "interval_breakpoints",
]


#: Largest finite time a conjunct may name (s). Beyond it the PT-CLF gains of a
#: deadline (of order 1/T, paper Theorem 2) and the settling-time bounds under-
#: or overflow; a mission of 30 years needs no prescribed-time guarantee.
MAX_TIME = 1e9


#: What every fragment error says the fragment is.
FRAGMENT_TEXT = (
    "only G[a,b] NAME and F[a,b] NAME over set names are supported, joined by '&' "
    "(also G over '&', F over '&' of sets, !NAME and true)"
)


class FragmentError(ValueError):
    """A formula outside the fragment ``G[a,b] P`` / ``F[a,b] P`` joined by ``&``.

    Attributes
    ----------
    conjunct : str
        The text of the offending conjunct.
    """

    def __init__(self, conjunct: str, hint: str = "", *, problem: str | None = None) -> None:
        if problem is not None:  # in the fragment, but a value the method cannot take
            message = f"conjunct '{conjunct}': {problem}"
        else:
            message = f"conjunct '{conjunct}': {FRAGMENT_TEXT}"
            if hint:
                message += f" ({hint})"
        super().__init__(message)
        self.conjunct = conjunct


class UnknownSetError(ValueError):
    """A predicate that names no known set.

    Attributes
    ----------
    name : str
        The unknown predicate name.
    known : tuple of str
        The names that are defined.
    """

    def __init__(self, name: str, conjunct: str, known: Sequence[str]) -> None:
        names = ", ".join(sorted(known)) if known else "(none)"
        super().__init__(f"conjunct '{conjunct}': unknown set '{name}'; known sets: {names}")
        self.name = name
        self.known = tuple(sorted(known))


@dataclass(frozen=True)
class Task:
    """One conjunct of the formula and the windows it was given.

    Attributes
    ----------
    text : str
        The conjunct as text (``str`` of the formula node).
    kind : {"G", "F"}
        The temporal operator.
    set_name : str
        The predicate (set) name.
    interval : Interval
        The operator's interval.
    reach_window : (float, float) or None
        ``(start, deadline)``: the conjunct asks for a reach row on
        ``[start, deadline)`` (before merging; ``docs/method.md``, "Spatio-temporal tasks").
    keep_window : (float, float) or None
        ``(start, end)``: keep rows on ``[start, end)``.
    initial : bool
        The conjunct needs ``x(0)`` in the set (``G[0,b]``, ``F[0,0]``).
    """

    text: str
    kind: str
    set_name: str
    interval: Interval
    reach_window: tuple[float, float] | None
    keep_window: tuple[float, float] | None
    initial: bool = False

    @property
    def deadline(self) -> float | None:
        """The reach deadline, or ``None`` if the task has no reach window."""
        return None if self.reach_window is None else self.reach_window[1]

    @property
    def reach_key(self) -> str | None:
        """``"S2 by 15"``: the key of the task's reach time in reports."""
        if self.reach_window is None:
            return None
        return f"{self.set_name} by {format_time(self.reach_window[1])}"

    def to_dict(self) -> dict:
        """JSON-safe dictionary."""

        def win(w):
            return None if w is None else [json_float(w[0]), json_float(w[1])]

        return {
            "text": self.text,
            "kind": self.kind,
            "set": self.set_name,
            "interval": str(self.interval),
            "reach_window": win(self.reach_window),
            "keep_window": win(self.keep_window),
            "initial": self.initial,
        }


def _hint(c: Formula) -> str:
    """Why ``c`` is not in the fragment, in a few words."""
    if isinstance(c, (Always, Eventually)):
        op = "G" if isinstance(c, Always) else "F"
        child = c.child
        if isinstance(child, (Always, Eventually, Until)):
            return f"nested temporal operators: {op} over another temporal formula"
        if isinstance(child, And):
            return f"{op} over a conjunction of formulas that are not sets or negated sets"
        if isinstance(child, Or):
            return "disjunction '|' inside a task"
        if isinstance(child, Not):
            return "negation '!' of a compound formula inside a task (a negated set, !NAME, is taken)"
        if isinstance(child, Literal):
            return f"{op} over the constant '{child}'"
        return f"{op} over a compound formula"
    if isinstance(c, Predicate):
        return "a predicate without G or F: write G[0,0] NAME for 'x(0) in NAME'"
    if isinstance(c, Or):
        return "disjunction '|'"
    if isinstance(c, Not):
        return "negation '!' of a task"
    if isinstance(c, Until):
        return "until 'U'"
    if isinstance(c, Literal):
        return f"the constant '{c}'"
    return type(c).__name__


def fragment_tasks(formula: Formula | str, sets: Mapping[str, Set] | None = None) -> tuple[Task, ...]:
    """Check the fragment and give every conjunct its reach and keep windows.

    Parameters
    ----------
    formula : Formula or str
        The formula (text is parsed with [`stlqp.logic.stl_parse.parse`][stlqp.logic.stl_parse.parse]).
    sets : mapping str -> Set, optional
        When given, every predicate must name one of them.

    Returns
    -------
    tuple of Task
        One per top-level conjunct, in formula order (translation rule:
        ``docs/method.md``, "Spatio-temporal tasks").

    Raises
    ------
    FragmentError
        For a conjunct outside the fragment.
    UnknownSetError
        For a predicate that is not in ``sets``.
    """
    f = as_formula(formula)
    parts = conjuncts(f)
    checked: list[tuple[str, str, str, Interval]] = []
    for c in parts:
        text = str(c)
        if not (isinstance(c, (Always, Eventually)) and isinstance(c.child, Predicate)):
            raise FragmentError(text, _hint(c))
        kind = "G" if isinstance(c, Always) else "F"
        if kind == "F" and not c.interval.bounded:
            raise FragmentError(text, "F needs a finite deadline: F[a,inf) cannot be prescribed")
        for bound in (c.interval.start, c.interval.end):
            if math.isfinite(bound) and abs(bound) > MAX_TIME:
                raise FragmentError(
                    text,
                    problem=f"time {bound:g} is beyond {MAX_TIME:g} s, where the fixed-time "
                    "gains and settling bounds under- or overflow",
                )
        name = c.child.name
        if sets is not None and name not in sets:
            raise UnknownSetError(name, text, list(sets))
        checked.append((text, kind, name, c.interval))
    breakpoints = interval_breakpoints(iv for _, _, _, iv in checked)
    tasks = []
    for text, kind, name, iv in checked:
        a, b = iv.start, iv.end
        reach: tuple[float, float] | None = None
        keep: tuple[float, float] | None = None
        initial = False
        if kind == "G":
            if b > a:
                keep = (a, b)
            if a == 0.0:
                initial = True
            else:
                reach = (_previous(breakpoints, a), a)
        else:
            if a < b:
                reach = (a, b)
            elif b > 0.0:
                reach = (_previous(breakpoints, b), b)
            else:
                initial = True
        tasks.append(Task(text, kind, name, iv, reach, keep, initial))
    return tuple(tasks)


def interval_breakpoints(intervals: Iterable[Interval]) -> list[float]:
    """The phase boundaries ``{0} U {interval starts} U {finite interval ends}``, sorted.

    Parameters
    ----------
    intervals : iterable of Interval
        The intervals of the conjuncts.

    Returns
    -------
    list of float
    """
    points = {0.0}
    for iv in intervals:
        points.add(float(iv.start))
        if math.isfinite(iv.end):
            points.add(float(iv.end))
    return sorted(points)


def _previous(breakpoints: Sequence[float], c: float) -> float:
    """The largest breakpoint strictly below ``c`` (``c > 0``, so 0 qualifies)."""
    return max(p for p in breakpoints if p < c)
