"""Reading STL formulas from text, without ``eval``, with errors that say where and what.

Problem solved
--------------
Spec files and the Python API give the mission as text, e.g.
``"G[0,inf) safe & F[5,15] S2"`` (``docs/spec-format.md``, ``[spec]``).
[`parse`][stlqp.logic.stl_parse.parse] turns it into the formula tree of
[`stlqp.logic.stl_formula`][stlqp.logic.stl_formula] with a hand-written tokenizer and a
recursive-descent parser over the grammar in its docstring; nothing of the text
is ever executed. A text that does not follow the grammar raises
[`STLSyntaxError`][stlqp.logic.stl_parse.STLSyntaxError] (a ``ValueError``) naming the 1-based
character position and what was expected there.
[`as_formula`][stlqp.logic.stl_parse.as_formula] accepts either form.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from stlqp.logic.stl_formula import (
    RESERVED_WORDS,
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
)

__all__ = ["STLSyntaxError", "parse", "as_formula"]


class STLSyntaxError(ValueError):
    """A formula text that does not follow the grammar of [`parse`][stlqp.logic.stl_parse.parse].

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
    """Recursive descent over the grammar documented in [`parse`][stlqp.logic.stl_parse.parse]."""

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
    """Parse STL text into a [`Formula`][stlqp.logic.stl_formula.Formula].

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
    ``a & b & c`` gives one [`And`][stlqp.logic.stl_formula.And] of three operands; parentheses are
    kept as written, so ``(a & b) & c`` is an [`And`][stlqp.logic.stl_formula.And] inside an
    [`And`][stlqp.logic.stl_formula.And]. ``G[0,1] a U[0,2] b`` reads ``(G[0,1] a) U[0,2] b``.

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
    """``formula`` itself, or [`parse`][stlqp.logic.stl_parse.parse] of its text; ``TypeError`` for anything else."""
    if isinstance(formula, str):
        return parse(formula)
    if not isinstance(formula, Formula):
        raise TypeError(f"formula must be a Formula or its text, got {type(formula).__name__}")
    return formula
