"""Signal temporal logic: formulas, a text parser and exact robustness on samples.

Problem solved
--------------
The mission is an STL formula over named sets, e.g. ``F[5,15] S2 & G[5,15] S1``
(``docs/spec-format.md``, ``[spec]``). Two stages need it in machine form: the
scheduler (which turns the formula into phases of CBF and PT-CLF rows) and
the verifier, which checks the *original* formula on a simulated trajectory
with exact quantitative semantics. This module provides

* the formula tree ([`Predicate`][stlqp.logic.stl.Predicate], [`Literal`][stlqp.logic.stl.Literal],
  [`Not`][stlqp.logic.stl.Not], [`And`][stlqp.logic.stl.And], [`Or`][stlqp.logic.stl.Or],
  [`Always`][stlqp.logic.stl.Always], [`Eventually`][stlqp.logic.stl.Eventually], [`Until`][stlqp.logic.stl.Until],
  intervals [`Interval`][stlqp.logic.stl.Interval]), immutable and hashable;
* [`parse`][stlqp.logic.stl.parse], a hand-written tokenizer and recursive-descent parser for
  the text notation (no ``eval``), whose errors name the 1-based character
  position and what was expected;
* [`robustness_signal`][stlqp.logic.stl.robustness_signal] and [`robustness`][stlqp.logic.stl.robustness], the
  discrete-time quantitative semantics of Donze and Maler (FORMATS 2010) on the sample
  times ``T``, vectorised with NumPy: a predicate has the signal
  ``rho_P(t_k) = -h_P(x(t_k))`` and, for instance,
  ``rho(G_I phi, t) = min_{t' in T, t' in t+I} rho(phi, t')``.

The semantics in full, the conventions at the end of a trajectory (windows
past the last sample, empty windows, the time tolerance) and the
algorithms (sliding min/max, sparse tables): ``docs/method.md``, "Verification".
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.ndimage import maximum_filter1d, minimum_filter1d

__all__ = [
    "STLSyntaxError",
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
    "parse",
    "as_formula",
    "robustness",
    "robustness_signal",
    "conjuncts",
]

#: Words that cannot be predicate names.
RESERVED_WORDS: frozenset[str] = frozenset({"G", "F", "U", "not", "and", "or", "true", "false", "inf"})

# Binding strength used by ``__str__`` to decide on parentheses.
_PREC_OR, _PREC_AND, _PREC_UNTIL, _PREC_UNARY, _PREC_ATOM = 1, 2, 3, 4, 5


class STLSyntaxError(ValueError):
    """A formula text that does not follow the grammar of [`parse`][stlqp.logic.stl.parse].

    Attributes
    ----------
    position : int
        1-based character position of the offending token in the text.
    text : str
        The formula text.
    """

    def __init__(self, message: str, position: int, text: str) -> None:
        super().__init__(f"position {position}: {message}")
        self.position = position
        self.text = text


# --------------------------------------------------------------------------
# Formula tree
# --------------------------------------------------------------------------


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


class Formula:
    """Base class of STL formula nodes.

    Formulas are immutable and hashable and compare structurally. The
    operators ``&``, ``|`` and ``~`` build [`And`][stlqp.logic.stl.And], [`Or`][stlqp.logic.stl.Or] and
    [`Not`][stlqp.logic.stl.Not].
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


def _check_formula(obj: object, what: str) -> Formula:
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
        _check_formula(self.child, "operand of '!'")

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
            _check_formula(a, f"operand of '{self._symbol}'")
        object.__setattr__(self, "args", tuple(args))

    def __str__(self) -> str:
        return f" {self._symbol} ".join(self._wrap(a, self._prec + 1) for a in self.args)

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
        _check_formula(self.child, f"operand of '{self._symbol}'")

    def __str__(self) -> str:
        return f"{self._symbol}{self.interval} {self._wrap(self.child, _PREC_UNARY)}"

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
        _check_formula(self.left, "left operand of 'U'")
        _check_formula(self.right, "right operand of 'U'")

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
    _check_formula(formula, "formula")
    if isinstance(formula, And):
        out: list[Formula] = []
        for a in formula.args:
            out.extend(conjuncts(a))
        return out
    return [formula]


# --------------------------------------------------------------------------
# Tokenizer and parser
# --------------------------------------------------------------------------

# Token kinds
_IDENT, _NUMBER, _LBRACK, _RBRACK, _LPAREN, _RPAREN = "ident", "number", "[", "]", "(", ")"
_COMMA, _AND, _OR, _NOT, _EOF = ",", "&", "|", "!", "end"


@dataclass(frozen=True)
class _Token:
    kind: str
    text: str
    pos: int  # 1-based


def _describe(tok: _Token) -> str:
    return "end of input" if tok.kind == _EOF else f"'{tok.text}'"


#: The tokens of one character, by character.
_SINGLE = {"[": _LBRACK, "]": _RBRACK, "(": _LPAREN, ")": _RPAREN, ",": _COMMA, "!": _NOT, "~": _NOT}


def _digits_end(text: str, j: int) -> int:
    """The end of the run of digits that starts at ``text[j]`` (``j`` when there is none)."""
    while j < len(text) and text[j].isdigit():
        j += 1
    return j


def _ident_end(text: str, i: int) -> int:
    """The end of the identifier (ASCII letters, digits, ``_``) whose first character is ``text[i]``."""
    j = i + 1
    while j < len(text) and text[j].isascii() and (text[j].isalnum() or text[j] == "_"):
        j += 1
    return j


def _starts_number(text: str, i: int) -> bool:
    """A number starts at ``text[i]``: a digit, or a sign or ``.`` before a digit, or a sign before ``.`` and a digit."""
    c, n = text[i], len(text)
    return c.isdigit() or (
        c in ".+-"
        and i + 1 < n
        and (text[i + 1].isdigit() or (c != "." and text[i + 1] == "." and i + 2 < n and text[i + 2].isdigit()))
    )


def _number_end(text: str, i: int) -> int:
    """The end of the number that starts at ``text[i]``: ``[+-]digits[.digits][(e|E)[+-]digits]``.

    An ``e`` not followed by digits (after an optional sign) is not part of the number.
    """
    n = len(text)
    j = _digits_end(text, i + 1 if text[i] in "+-" else i)
    if j < n and text[j] == ".":
        j = _digits_end(text, j + 1)
    if j < n and text[j] in "eE":
        k = j + 1
        if k < n and text[k] in "+-":
            k += 1
        if k < n and text[k].isdigit():
            j = _digits_end(text, k)
    return j


def _token_at(text: str, i: int) -> _Token:
    """The token whose first character is ``text[i]`` (not a space)."""
    c = text[i]
    if c in _SINGLE:
        return _Token(_SINGLE[c], c, i + 1)
    if c in "&|":
        j = i + 2 if text[i : i + 2] == c + c else i + 1  # '&&' and '||' accepted
        return _Token(_AND if c == "&" else _OR, text[i:j], i + 1)
    if c.isascii() and (c.isalpha() or c == "_"):
        return _Token(_IDENT, text[i : _ident_end(text, i)], i + 1)
    if _starts_number(text, i):
        return _Token(_NUMBER, text[i : _number_end(text, i)], i + 1)
    raise STLSyntaxError(
        f"unexpected character {c!r}; expected a predicate name, '!', 'G[', 'F[', "
        "'U[', '&', '|', parentheses or an interval",
        i + 1,
        text,
    )


def _tokenize(text: str) -> list[_Token]:
    tokens: list[_Token] = []
    i = 0
    while i < len(text):
        if text[i].isspace():
            i += 1
            continue
        token = _token_at(text, i)
        tokens.append(token)
        i += len(token.text)  # never empty
    tokens.append(_Token(_EOF, "", len(text) + 1))
    return tokens


class _Parser:
    """Recursive descent over the grammar documented in [`parse`][stlqp.logic.stl.parse]."""

    def __init__(self, text: str) -> None:
        self.text = text
        self.tokens = _tokenize(text)
        self.i = 0

    # -- helpers -----------------------------------------------------------
    @property
    def tok(self) -> _Token:
        return self.tokens[self.i]

    def advance(self) -> _Token:
        tok = self.tokens[self.i]
        if tok.kind != _EOF:
            self.i += 1
        return tok

    def error(self, message: str, tok: _Token | None = None) -> STLSyntaxError:
        tok = self.tok if tok is None else tok
        return STLSyntaxError(f"{message}, found {_describe(tok)}", tok.pos, self.text)

    def is_word(self, *words: str) -> bool:
        return self.tok.kind == _IDENT and self.tok.text in words

    def is_until(self) -> bool:
        return self.is_word("U")

    # -- grammar -----------------------------------------------------------
    def parse(self) -> Formula:
        if self.tok.kind == _EOF:
            raise self.error("expected a formula")
        f = self.parse_or()
        if self.tok.kind != _EOF:
            if self.tok.kind == _RPAREN:
                raise self.error("unbalanced parentheses: expected end of input")
            raise self.error("expected '&', '|', 'U[' or end of input")
        return f

    def parse_or(self) -> Formula:
        args = [self.parse_and()]
        while self.tok.kind == _OR or self.is_word("or"):
            self.advance()
            args.append(self.parse_and())
        return args[0] if len(args) == 1 else Or(*args)

    def parse_and(self) -> Formula:
        args = [self.parse_until()]
        while self.tok.kind == _AND or self.is_word("and"):
            self.advance()
            args.append(self.parse_until())
        return args[0] if len(args) == 1 else And(*args)

    def parse_until(self) -> Formula:
        left = self.parse_unary()
        if self.is_until():
            op = self.advance()
            interval = self.parse_interval(op)
            right = self.parse_until()  # right-associative
            return Until(interval, left, right)
        return left

    def parse_unary(self) -> Formula:
        tok = self.tok
        if tok.kind == _NOT or self.is_word("not"):
            self.advance()
            return Not(self.parse_unary())
        if self.is_word("G", "F"):
            self.advance()
            interval = self.parse_interval(tok)
            child = self.parse_unary()
            return Always(interval, child) if tok.text == "G" else Eventually(interval, child)
        return self.parse_atom()

    def parse_atom(self) -> Formula:
        tok = self.tok
        if tok.kind == _LPAREN:
            self.advance()
            if self.tok.kind == _RPAREN:
                raise self.error("expected a formula inside parentheses")
            f = self.parse_or()
            if self.tok.kind != _RPAREN:
                raise self.error(f"unbalanced parentheses: expected ')' to close '(' at position {tok.pos}")
            self.advance()
            return f
        if tok.kind == _IDENT:
            if tok.text in ("true", "false"):
                self.advance()
                return Literal(tok.text == "true")
            if tok.text in RESERVED_WORDS:
                raise self.error(f"expected a formula ('{tok.text}' is a reserved word)")
            self.advance()
            return Predicate(tok.text)
        if tok.kind == _RPAREN:
            raise self.error("unbalanced parentheses: expected a formula")
        raise self.error("expected a formula (predicate name, '!', 'G[', 'F[' or '(')")

    def parse_number(self, what: str) -> tuple[float, _Token]:
        tok = self.tok
        if tok.kind == _NUMBER:
            value = float(tok.text)
            if not math.isfinite(value):  # 1e400 overflows: only the word inf means infinity
                raise self.error(f"the number {tok.text} overflows a float; write inf for an unbounded interval")
            self.advance()
            return value, tok
        if self.is_word("inf"):
            self.advance()
            return math.inf, tok
        raise self.error(f"expected a number for the interval {what}")

    def parse_interval(self, op: _Token) -> Interval:
        open_tok = self.tok
        if open_tok.kind not in (_LBRACK, _LPAREN):
            raise self.error(f"expected '[' or '(' to open the time interval after '{op.text}'")
        self.advance()
        start, start_tok = self.parse_number("start")
        if math.isinf(start) or math.isnan(start):
            raise STLSyntaxError(f"interval start must be finite, found '{start_tok.text}'", start_tok.pos, self.text)
        if start < 0:
            raise STLSyntaxError(
                f"interval start must be >= 0 (time cannot be negative), found '{start_tok.text}'",
                start_tok.pos,
                self.text,
            )
        if self.tok.kind != _COMMA:
            raise self.error("expected ',' after interval start")
        self.advance()
        end, end_tok = self.parse_number("end (or 'inf')")
        if end < 0:
            raise STLSyntaxError(
                f"interval end must be >= 0 (time cannot be negative), found '{end_tok.text}'",
                end_tok.pos,
                self.text,
            )
        close_tok = self.tok
        if close_tok.kind not in (_RBRACK, _RPAREN):
            raise self.error("expected ']' or ')' after interval end")
        self.advance()
        if end < start:
            raise STLSyntaxError(
                f"expected interval start <= end, found start {start_tok.text} > end {end_tok.text}",
                start_tok.pos,
                self.text,
            )
        try:
            return Interval(start, end, open_tok.kind == _LPAREN, close_tok.kind == _RPAREN)
        except ValueError as exc:
            raise STLSyntaxError(str(exc), open_tok.pos, self.text) from None


def parse(text: str) -> Formula:
    """Parse STL text into a [`Formula`][stlqp.logic.stl.Formula].

    Grammar (loosest binding first; ``I`` is an interval)::

        formula := and ( '|' and )*                 ('||', 'or' also accepted)
        and     := until ( '&' until )*             ('&&', 'and' also accepted)
        until   := unary [ 'U' I until ]            (right-associative)
        unary   := ('!' | '~' | 'not') unary
                 | 'G' I unary | 'F' I unary
                 | atom
        atom    := NAME | 'true' | 'false' | '(' formula ')'
        I       := ('[' | '(') NUMBER ',' (NUMBER | 'inf') (']' | ')')

    ``NAME`` is ``[A-Za-z_][A-Za-z0-9_]*`` other than the reserved words
    ``G F U not and or true false inf``. Numbers are integers or decimals with
    an optional exponent. An interval needs ``0 <= start <= end``, a finite
    start and must not be empty; ``[a,inf]`` is read as ``[a,inf)``.
    ``a & b & c`` gives one [`And`][stlqp.logic.stl.And] of three operands; parentheses are
    kept as written, so ``(a & b) & c`` is an [`And`][stlqp.logic.stl.And] inside an
    [`And`][stlqp.logic.stl.And]. ``G[0,1] a U[0,2] b`` reads ``(G[0,1] a) U[0,2] b``.

    Parameters
    ----------
    text : str
        The formula, e.g. ``"G[0,inf) safe & F[5,15] S2"``.

    Returns
    -------
    Formula

    Raises
    ------
    STLSyntaxError
        (a ``ValueError``) naming the 1-based position and what was
        expected, e.g. ``position 7: expected ']' or ')' after interval end,
        found 'x'``.
    """
    if not isinstance(text, str):
        raise TypeError(f"formula text must be a str, got {type(text).__name__}")
    return _Parser(text).parse()


def as_formula(formula: Formula | str) -> Formula:
    """``formula`` itself, or [`parse`][stlqp.logic.stl.parse] of its text; ``TypeError`` for anything else."""
    if isinstance(formula, str):
        return parse(formula)
    if not isinstance(formula, Formula):
        raise TypeError(f"formula must be a Formula or its text, got {type(formula).__name__}")
    return formula


# --------------------------------------------------------------------------
# Quantitative semantics
# --------------------------------------------------------------------------


#: Relative tolerance of time comparisons (capped at a quarter of the sample spacing).
_REL_TOL = 1e-9


def _floor_log2(lengths: NDArray[np.int64]) -> NDArray[np.int64]:
    """Exact ``floor(log2(m))`` for positive integers ``m``."""
    return (np.frexp(lengths.astype(np.float64))[1] - 1).astype(np.int64)


def _sparse_table(x: NDArray[np.float64], op: np.ufunc, fill: float, max_len: int) -> NDArray[np.float64]:
    """``tab[j, i] = op(x[i : i + 2**j])`` for ``2**j <= max_len`` (``fill`` where out of range)."""
    n = x.shape[0]
    levels = int(_floor_log2(np.array([max(max_len, 1)]))[0]) + 1
    tab = np.full((levels, n), fill)
    tab[0] = x
    for j in range(1, levels):
        half = 1 << (j - 1)
        m = n - (1 << j) + 1
        if m <= 0:
            return tab[:j]
        tab[j, :m] = op(tab[j - 1, :m], tab[j - 1, half : half + m])
    return tab


def _table_query(
    tab: NDArray[np.float64], op: np.ufunc, fill: float, lo: NDArray[np.int64], hi: NDArray[np.int64]
) -> NDArray[np.float64]:
    """``op(x[lo_k : hi_k])`` for every k, ``fill`` for empty ranges."""
    out = np.full(lo.shape, fill)
    nonempty = hi > lo
    if np.any(nonempty):
        l, h = lo[nonempty], hi[nonempty]
        j = _floor_log2(h - l)
        out[nonempty] = op(tab[j, l], tab[j, h - (1 << j)])
    return out


def _windowed(
    x: NDArray[np.float64], lo: NDArray[np.int64], hi: NDArray[np.int64], use_min: bool
) -> NDArray[np.float64]:
    """``min`` (or ``max``) of ``x[lo_k : hi_k]`` for every k; ``+inf`` (``-inf``) if empty."""
    n = x.shape[0]
    fill = math.inf if use_min else -math.inf
    op = np.minimum if use_min else np.maximum
    k = np.arange(n)
    # Unbounded windows: a running min/max from the right, O(n).
    if np.all(hi == n):
        suffix = op.accumulate(x[::-1])[::-1]
        out = np.full(n, fill)
        ok = lo < n
        out[ok] = suffix[lo[ok]]
        return out
    # Translates of one window [k + s, k + e), cut at n: O(n) sliding filter.
    s, e = int(lo[0]), int(hi[0])
    if e > s and np.array_equal(lo, np.minimum(k + s, n)) and np.array_equal(hi, np.minimum(k + e, n)):
        w = e - s
        filt = minimum_filter1d if use_min else maximum_filter1d
        # origin -(w // 2) makes m[i] = op(x[i : i + w]), padded with ``fill``.
        m = filt(x, size=w, mode="constant", cval=fill, origin=-(w // 2))
        out = np.full(n, fill)
        if s < n:
            out[: n - s] = m[s:]
        return out
    # General sampling: sparse table, O(n log n).
    max_len = int(np.max(hi - lo)) if n else 0
    if max_len <= 0:
        return np.full(n, fill)
    tab = _sparse_table(x, op, fill, max_len)
    return _table_query(tab, op, fill, lo, hi)


def _until(
    phi: NDArray[np.float64], psi: NDArray[np.float64], lo: NDArray[np.int64], hi: NDArray[np.int64]
) -> NDArray[np.float64]:
    """``max_{lo_k <= j < hi_k} min(psi_j, min phi[k..j])`` for every k (``-inf`` if empty)."""
    n = phi.shape[0]
    k = np.arange(n)
    out = np.full(n, -math.inf)
    nonempty = hi > lo
    if not np.any(nonempty):
        return out
    max_len = int(np.max(np.where(nonempty, hi - lo, 0)))
    ptab = _sparse_table(phi, np.minimum, math.inf, max(max_len, int(np.max(lo - k)), 1))
    levels = ptab.shape[0]
    # btab[j, i] = B(i, i + 2**j) = max_{i <= j' < i + 2**j} min(psi_j', min phi[i..j'])
    btab = np.full((levels, n), -math.inf)
    btab[0] = np.minimum(psi, phi)
    for j in range(1, levels):
        half = 1 << (j - 1)
        m = n - (1 << j) + 1
        btab[j, :m] = np.maximum(btab[j - 1, :m], np.minimum(ptab[j - 1, :m], btab[j - 1, half : half + m]))
    l, h, kk = lo[nonempty], hi[nonempty], k[nonempty]
    lev = _floor_log2(h - l)  # j of the comment below, one per window
    mid = h - (1 << lev)
    # B(l, h) from two overlapping halves [l, l + 2^j) and [mid, h).
    b = np.maximum(
        btab[lev, l],
        np.minimum(_table_query(ptab, np.minimum, math.inf, l, mid), btab[lev, mid]),
    )
    # phi must also hold on [k, lo_k) before the window opens.
    out[nonempty] = np.minimum(_table_query(ptab, np.minimum, math.inf, kk, l), b)
    return out


def _cap(times: NDArray[np.float64]) -> float:
    """A quarter of the smallest sample spacing (``inf`` for one sample)."""
    return 0.25 * float(np.min(np.diff(times))) if times.shape[0] > 1 else math.inf


def _windows(times: NDArray[np.float64], interval: Interval) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Index windows ``[lo_k, hi_k)`` of the samples ``t_j`` in ``t_k + interval``.

    An end ``c`` of the interval is compared with tolerance
    ``eps = min(_REL_TOL * max(1, |t_k|, |t_k + c|), spacing / 4)``.
    """
    n = times.shape[0]
    cap = _cap(times)
    scale = np.maximum(1.0, np.abs(times))

    def eps(threshold: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.minimum(_REL_TOL * np.maximum(scale, np.abs(threshold)), cap)

    a_thr = times + interval.start
    if interval.left_open:  # first j with t_j > t_k + a
        lo = np.searchsorted(times, a_thr + eps(a_thr), side="right")
    else:  # first j with t_j >= t_k + a
        lo = np.searchsorted(times, a_thr - eps(a_thr), side="left")
    if math.isinf(interval.end):
        hi = np.full(n, n)
    else:
        b_thr = times + interval.end
        if interval.right_open:  # number of j with t_j < t_k + b
            hi = np.searchsorted(times, b_thr - eps(b_thr), side="left")
        else:  # number of j with t_j <= t_k + b
            hi = np.searchsorted(times, b_thr + eps(b_thr), side="right")
    lo = np.maximum(lo.astype(np.int64), np.arange(n))  # a no-op, as eps < spacing
    hi = np.maximum(hi.astype(np.int64), lo)
    return lo, hi


def _check_inputs(
    formula: Formula, times: ArrayLike, signals: Mapping[str, ArrayLike]
) -> tuple[NDArray[np.float64], dict[str, NDArray[np.float64]]]:
    _check_formula(formula, "formula")
    t = np.asarray(times, dtype=float)
    if t.ndim != 1 or t.shape[0] == 0:
        raise ValueError(f"times must be a non-empty 1-D array, got shape {t.shape}")
    if not np.all(np.isfinite(t)):
        raise ValueError("times must be finite")
    if t.shape[0] > 1 and not np.all(np.diff(t) > 0):
        raise ValueError("times must be strictly increasing")
    if not isinstance(signals, Mapping):
        raise TypeError(f"signals must be a mapping name -> array, got {type(signals).__name__}")
    needed = formula.predicates()
    missing = sorted(needed - set(signals))
    if missing:
        raise ValueError(f"no signal for predicate(s) {', '.join(missing)}")
    out: dict[str, NDArray[np.float64]] = {}
    for name in needed:
        s = np.asarray(signals[name], dtype=float)
        if s.shape != t.shape:
            raise ValueError(f"signal {name!r} has shape {s.shape}, expected {t.shape} (one value per sample time)")
        if np.any(np.isnan(s)):
            raise ValueError(f"signal {name!r} contains NaN")
        out[name] = s
    return t, out


def _evaluate(
    f: Formula,
    times: NDArray[np.float64],
    sig: dict[str, NDArray[np.float64]],
    memo: dict[Formula, NDArray[np.float64]],
) -> NDArray[np.float64]:
    hit = memo.get(f)
    if hit is not None:
        return hit
    if isinstance(f, Predicate):
        r = sig[f.name]
    elif isinstance(f, Literal):
        r = np.full(times.shape, math.inf if f.value else -math.inf)
    elif isinstance(f, Not):
        r = -_evaluate(f.child, times, sig, memo)
    elif isinstance(f, And):
        r = np.minimum.reduce([_evaluate(a, times, sig, memo) for a in f.args])
    elif isinstance(f, Or):
        r = np.maximum.reduce([_evaluate(a, times, sig, memo) for a in f.args])
    elif isinstance(f, (Always, Eventually)):
        lo, hi = _windows(times, f.interval)
        r = _windowed(_evaluate(f.child, times, sig, memo), lo, hi, isinstance(f, Always))
    elif isinstance(f, Until):
        lo, hi = _windows(times, f.interval)
        r = _until(
            _evaluate(f.left, times, sig, memo),
            _evaluate(f.right, times, sig, memo),
            lo,
            hi,
        )
    else:  # pragma: no cover - all node types are handled above
        raise TypeError(f"unknown formula node {type(f).__name__}")
    memo[f] = r
    return r


def robustness_signal(formula: Formula, times: ArrayLike, signals: Mapping[str, ArrayLike]) -> NDArray[np.float64]:
    """Robustness ``rho(formula, t_k)`` at every sample time ``t_k``.

    Parameters
    ----------
    formula : Formula
        The formula (see [`parse`][stlqp.logic.stl.parse]).
    times : array_like, shape (n,)
        Strictly increasing, finite sample times. Uniform spacing is not
        required (it only enables the O(n) sliding filters).
    signals : mapping str -> array_like of shape (n,)
        For every predicate ``P`` of the formula, ``rho_P(t_k) = -h_P(x(t_k))``
        (positive inside ``S_P``). Values may be ``+-inf``, not NaN.

    Returns
    -------
    ndarray, shape (n,)
        Donze-Maler robustness at each sample (``docs/method.md``, "Verification"): windows that
        reach past the last sample use the samples that exist; an empty
        window gives ``+inf`` for ``G`` and ``-inf`` for ``F`` and ``U``.

    Raises
    ------
    ValueError
        On malformed times or signals, or a predicate without a signal.
    """
    t, sig = _check_inputs(formula, times, signals)
    r = _evaluate(formula, t, sig, {})
    return np.array(r, dtype=float, copy=True)


def robustness(formula: Formula, times: ArrayLike, signals: Mapping[str, ArrayLike], t: float = 0.0) -> float:
    """Robustness ``rho(formula, t)`` at the sample time ``t``.

    Parameters
    ----------
    formula : Formula
    times : array_like, shape (n,)
        Strictly increasing sample times.
    signals : mapping str -> array_like of shape (n,)
        Predicate robustness signals, as for [`robustness_signal`][stlqp.logic.stl.robustness_signal].
    t : float, optional
        Evaluation time; must be one of ``times`` (within the time
        tolerance). Default ``0.0``.

    Returns
    -------
    float
        Positive: satisfied with that margin; negative: violated. May be
        ``+-inf`` when a window holds no sample.

    Raises
    ------
    ValueError
        If ``t`` is not a sample time, or as [`robustness_signal`][stlqp.logic.stl.robustness_signal].
    """
    r = robustness_signal(formula, times, signals)
    tt = np.asarray(times, dtype=float)
    tol = min(_REL_TOL * max(1.0, abs(float(t))), _cap(tt))
    k = int(np.searchsorted(tt, float(t) - tol, side="left"))
    if k >= tt.shape[0] or abs(tt[k] - float(t)) > tol:
        raise ValueError(
            f"t = {t} is not a sample time (samples span [{tt[0]}, {tt[-1]}]); "
            "the semantics is defined on the samples only"
        )
    return float(r[k])
