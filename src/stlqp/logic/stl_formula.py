"""The STL formula tree: predicates over named sets, Boolean and temporal operators.

Problem solved
--------------
The mission is an STL formula over named sets, e.g. ``F[5,15] S2 & G[5,15] S1``
(``docs/spec-format.md``, ``[spec]``); the scheduler, the verifier and the
spec reader all need it as data. This module defines the nodes
([`Predicate`][stlqp.logic.stl_formula.Predicate], [`Literal`][stlqp.logic.stl_formula.Literal],
[`Not`][stlqp.logic.stl_formula.Not], [`And`][stlqp.logic.stl_formula.And], [`Or`][stlqp.logic.stl_formula.Or],
[`Always`][stlqp.logic.stl_formula.Always], [`Eventually`][stlqp.logic.stl_formula.Eventually],
[`Until`][stlqp.logic.stl_formula.Until]) and time intervals
([`Interval`][stlqp.logic.stl_formula.Interval]): immutable, hashable, compared structurally,
checked when built, and printed (``str``) in the text notation that
[`stlqp.logic.stl_parse.parse`][stlqp.logic.stl_parse.parse] reads back to an equal formula. Their meaning, the
quantitative semantics of Donze and Maler (FORMATS 2010), is in
[`stlqp.logic.stl_semantics`][stlqp.logic.stl_semantics]; ``docs/method.md``, "Verification".
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass

__all__ = [
    "Interval",
    "Formula",
    "Predicate",
    "Literal",
    "Not",
    "And",
    "Or",
    "Always",
    "Eventually",
    "Until",
    "RESERVED_WORDS",
    "check_formula",
    "conjuncts",
]


#: Words that cannot be predicate names.
RESERVED_WORDS: frozenset[str] = frozenset({"G", "F", "U", "not", "and", "or", "true", "false", "inf"})


# Binding strength used by ``__str__`` to decide on parentheses.
_PREC_OR, _PREC_AND, _PREC_UNTIL, _PREC_UNARY, _PREC_ATOM = 1, 2, 3, 4, 5


def _format_number(value: float) -> str:
    """Shortest text that parses back to exactly ``value``."""
    if math.isinf(value):
        return "inf"
    if float(value).is_integer() and abs(value) < 1e16:
        return str(int(value))
    return repr(float(value))


@dataclass(frozen=True)
class Interval:
    """A time interval ``[start, end]``, with either end possibly open.

    Parameters
    ----------
    start : float
        Lower end, finite and ``>= 0``.
    end : float
        Upper end, ``>= start``; may be ``math.inf`` (then the interval is
        open at the right, whatever ``right_open`` says).
    left_open, right_open : bool
        Whether the ends are excluded.

    Raises
    ------
    ValueError
        If the bounds are not numbers, ``start`` is negative or not finite,
        ``end < start``, or the interval is empty (``start == end`` with an
        open end).
    """

    start: float
    end: float
    left_open: bool = False
    right_open: bool = False

    def __post_init__(self) -> None:
        try:
            start, end = float(self.start), float(self.end)
        except (TypeError, ValueError):
            raise ValueError(f"interval bounds must be numbers, got {self.start!r}, {self.end!r}") from None
        if math.isnan(start) or math.isnan(end):
            raise ValueError("interval bounds must not be NaN")
        if not math.isfinite(start):
            raise ValueError(f"interval start must be finite, got {start}")
        if start < 0:
            raise ValueError(f"interval start must be >= 0, got {_format_number(start)}")
        if end < start:
            raise ValueError(f"interval start {_format_number(start)} is greater than end {_format_number(end)}")
        right_open = bool(self.right_open) or math.isinf(end)
        if start == end and (self.left_open or right_open):
            raise ValueError(f"interval {self._text(start, end, self.left_open, right_open)} is empty")
        object.__setattr__(self, "start", start)
        object.__setattr__(self, "end", end)
        object.__setattr__(self, "left_open", bool(self.left_open))
        object.__setattr__(self, "right_open", right_open)

    @staticmethod
    def _text(start: float, end: float, left_open: bool, right_open: bool) -> str:
        return (
            ("(" if left_open else "[")
            + _format_number(start)
            + ","
            + _format_number(end)
            + (")" if right_open else "]")
        )

    def __str__(self) -> str:
        return self._text(self.start, self.end, self.left_open, self.right_open)

    @property
    def bounded(self) -> bool:
        """True when ``end`` is finite."""
        return math.isfinite(self.end)


def _kept_text(node: object, text: Callable[[], str]) -> str:
    """``text()`` once per (immutable) formula node, kept in its ``__dict__`` (not a field: not compared):
    the planner and the fragment name tasks by the text of conjuncts of 1,000 obstacles again and again."""
    known = node.__dict__.get("_str")
    if known is None:
        known = text()
        object.__setattr__(node, "_str", known)
    return known


class Formula:
    """Base class of STL formula nodes.

    Formulas are immutable and hashable and compare structurally. The
    operators ``&``, ``|`` and ``~`` build [`And`][stlqp.logic.stl_formula.And], [`Or`][stlqp.logic.stl_formula.Or] and
    [`Not`][stlqp.logic.stl_formula.Not].
    """

    __slots__ = ()

    _prec: int = _PREC_ATOM

    def horizon(self) -> float:
        """Time the formula looks ahead of the time it is evaluated at.

        Returns
        -------
        float
            ``0`` for predicates, ``end + horizon(child)`` for temporal
            operators, ``math.inf`` if some interval is unbounded.
        """
        raise NotImplementedError

    def predicates(self) -> frozenset[str]:
        """Names of the predicates the formula mentions.

        Returns
        -------
        frozenset of str
        """
        raise NotImplementedError

    def children(self) -> tuple[Formula, ...]:
        """Direct subformulas, in order."""
        return ()

    def _wrap(self, child: Formula, min_prec: int) -> str:
        text = str(child)
        return f"({text})" if child._prec < min_prec else text

    def __and__(self, other: Formula) -> And:
        if not isinstance(other, Formula):
            return NotImplemented
        return And(self, other)

    def __or__(self, other: Formula) -> Or:
        if not isinstance(other, Formula):
            return NotImplemented
        return Or(self, other)

    def __invert__(self) -> Not:
        return Not(self)


def _is_identifier(name: str) -> bool:
    if not name or not (name[0].isascii() and (name[0].isalpha() or name[0] == "_")):
        return False
    return all(c.isascii() and (c.isalnum() or c == "_") for c in name)


@dataclass(frozen=True)
class Predicate(Formula):
    """Atomic proposition ``x in S_name``, i.e. ``h_name(x) <= 0``.

    Parameters
    ----------
    name : str
        Identifier ``[A-Za-z_][A-Za-z0-9_]*``, not one of `RESERVED_WORDS`.
    """

    name: str
    _prec = _PREC_ATOM

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not _is_identifier(self.name):
            raise ValueError(f"predicate name must be an identifier [A-Za-z_][A-Za-z0-9_]*, got {self.name!r}")
        if self.name in RESERVED_WORDS:
            raise ValueError(f"predicate name {self.name!r} is a reserved word")

    def __str__(self) -> str:
        return self.name

    def horizon(self) -> float:
        return 0.0

    def predicates(self) -> frozenset[str]:
        return frozenset({self.name})


@dataclass(frozen=True)
class Literal(Formula):
    """The constant ``true`` (robustness ``+inf``) or ``false`` (``-inf``).

    Parameters
    ----------
    value : bool
    """

    value: bool
    _prec = _PREC_ATOM

    def __post_init__(self) -> None:
        object.__setattr__(self, "value", bool(self.value))

    def __str__(self) -> str:
        return "true" if self.value else "false"

    def horizon(self) -> float:
        return 0.0

    def predicates(self) -> frozenset[str]:
        return frozenset()


def check_formula(obj: object, what: str) -> Formula:
    """``obj`` itself when it is a [`Formula`][stlqp.logic.stl_formula.Formula], else ``TypeError`` naming ``what``.

    Parameters
    ----------
    obj : object
        The value to check.
    what : str
        What it is, for the message (``"operand of '!'"``).

    Returns
    -------
    Formula
    """
    if not isinstance(obj, Formula):
        raise TypeError(f"{what} must be a Formula, got {type(obj).__name__}")
    return obj


@dataclass(frozen=True)
class Not(Formula):
    """Negation ``!child``.

    Parameters
    ----------
    child : Formula
    """

    child: Formula
    _prec = _PREC_UNARY

    def __post_init__(self) -> None:
        check_formula(self.child, "operand of '!'")

    def __str__(self) -> str:
        return "!" + self._wrap(self.child, _PREC_UNARY)

    def horizon(self) -> float:
        return self.child.horizon()

    def predicates(self) -> frozenset[str]:
        return self.child.predicates()

    def children(self) -> tuple[Formula, ...]:
        return (self.child,)


@dataclass(frozen=True, init=False)
class _NAry(Formula):
    args: tuple[Formula, ...]
    _symbol = ""

    def __init__(self, *args: Formula) -> None:
        if len(args) == 1 and not isinstance(args[0], Formula) and isinstance(args[0], Iterable):
            args = tuple(args[0])
        if len(args) < 2:
            raise ValueError(f"'{self._symbol}' needs at least two operands, got {len(args)}")
        for a in args:
            check_formula(a, f"operand of '{self._symbol}'")
        object.__setattr__(self, "args", tuple(args))

    def __str__(self) -> str:
        return _kept_text(self, lambda: f" {self._symbol} ".join(self._wrap(a, self._prec + 1) for a in self.args))

    def horizon(self) -> float:
        return max(a.horizon() for a in self.args)

    def predicates(self) -> frozenset[str]:
        return frozenset().union(*(a.predicates() for a in self.args))

    def children(self) -> tuple[Formula, ...]:
        return self.args


@dataclass(frozen=True, init=False)
class And(_NAry):
    """Conjunction ``a1 & a2 & ...`` (at least two operands).

    Parameters
    ----------
    *args : Formula
        The operands (or one iterable of them).
    """

    _prec = _PREC_AND
    _symbol = "&"


@dataclass(frozen=True, init=False)
class Or(_NAry):
    """Disjunction ``a1 | a2 | ...`` (at least two operands).

    Parameters
    ----------
    *args : Formula
        The operands (or one iterable of them).
    """

    _prec = _PREC_OR
    _symbol = "|"


def _check_interval(obj: object) -> None:
    if not isinstance(obj, Interval):
        raise TypeError(f"interval must be an Interval, got {type(obj).__name__}")


@dataclass(frozen=True)
class _Temporal(Formula):
    """A unary temporal operator ``OP[a,b] child`` (``G`` or ``F``); one shape for both."""

    interval: Interval
    child: Formula
    _prec = _PREC_UNARY
    _symbol = "?"

    def __post_init__(self) -> None:
        _check_interval(self.interval)
        check_formula(self.child, f"operand of '{self._symbol}'")

    def __str__(self) -> str:
        return _kept_text(self, lambda: f"{self._symbol}{self.interval} {self._wrap(self.child, _PREC_UNARY)}")

    def horizon(self) -> float:
        return self.interval.end + self.child.horizon()

    def predicates(self) -> frozenset[str]:
        return self.child.predicates()

    def children(self) -> tuple[Formula, ...]:
        return (self.child,)


@dataclass(frozen=True)
class Always(_Temporal):
    """``G[a,b] child``: ``child`` holds at every time of ``t + [a,b]``.

    Parameters
    ----------
    interval : Interval
    child : Formula
    """

    _symbol = "G"


@dataclass(frozen=True)
class Eventually(_Temporal):
    """``F[a,b] child``: ``child`` holds at some time of ``t + [a,b]``.

    Parameters
    ----------
    interval : Interval
    child : Formula
    """

    _symbol = "F"


@dataclass(frozen=True)
class Until(Formula):
    """``left U[a,b] right``: ``right`` at some ``t'`` in ``t + [a,b]``, ``left`` on all of ``[t, t']``.

    Parameters
    ----------
    interval : Interval
    left, right : Formula
    """

    interval: Interval
    left: Formula
    right: Formula
    _prec = _PREC_UNTIL

    def __post_init__(self) -> None:
        _check_interval(self.interval)
        check_formula(self.left, "left operand of 'U'")
        check_formula(self.right, "right operand of 'U'")

    def __str__(self) -> str:
        # Until is right-associative: the left operand must bind tighter.
        return f"{self._wrap(self.left, _PREC_UNARY)} U{self.interval} {self._wrap(self.right, _PREC_UNTIL)}"

    def horizon(self) -> float:
        return self.interval.end + max(self.left.horizon(), self.right.horizon())

    def predicates(self) -> frozenset[str]:
        return self.left.predicates() | self.right.predicates()

    def children(self) -> tuple[Formula, ...]:
        return (self.left, self.right)


def conjuncts(formula: Formula) -> list[Formula]:
    """Top-level conjuncts of ``formula``, nested conjunctions flattened.

    Parameters
    ----------
    formula : Formula

    Returns
    -------
    list of Formula
        ``[formula]`` if it is not a conjunction; for ``a & (b & c)`` the list
        ``[a, b, c]``. The robustness of ``formula`` is the minimum of the
        robustness of the conjuncts.
    """
    check_formula(formula, "formula")
    if isinstance(formula, And):
        out: list[Formula] = []
        for a in formula.args:
            out.extend(conjuncts(a))
        return out
    return [formula]
