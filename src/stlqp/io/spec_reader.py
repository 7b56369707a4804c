"""Value checks of the spec reader, each failing with one line ``FILE: KEY: what is wrong``.

Problem solved
--------------
Every table of a spec file (docs/spec-format.md, "Errors") is checked with
the same few questions: is it a table, are its keys known, is this a
string, a finite number, a list of numbers of the right length, a matrix,
a list of declarable names? [`Reader`][stlqp.io.spec_reader.Reader] answers them and raises
[`SpecError`][stlqp.core.errors.SpecError] naming the file and the dotted key of
the offending value (``[i]`` for list entries), with the closest known key
suggested for a typo. The helpers build those keys and texts.
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Sequence
from typing import NoReturn

import numpy as np
from numpy.typing import NDArray

from stlqp.core.errors import SpecError
from stlqp.core.expr_names import ExpressionError, check_names

__all__ = ["Reader", "counted", "first_nonfinite", "join_key", "kind_name", "show", "suggest"]


def join_key(key: str, sub: str | int) -> str:
    """``key.sub``, or ``key[sub]`` for a list index, or ``sub`` at the top level."""
    if isinstance(sub, int):
        return f"{key}[{sub}]"
    return f"{key}.{sub}" if key else str(sub)


def kind_name(value: object) -> str:
    """``a number``, ``a string``, ``a table``...: what a TOML value is, for messages."""
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, (int, float)):
        return "a number"
    if isinstance(value, str):
        return "a string"
    if isinstance(value, dict):
        return "a table"
    if isinstance(value, list):
        return "a list"
    return type(value).__name__


def show(value: object) -> str:
    """A value as quoted in a message: strings in quotes, ``2.0`` as ``2``, at most 60 characters."""
    text = repr(value) if isinstance(value, str) else str(value)
    if isinstance(value, float) and value.is_integer():
        text = str(int(value))
    return text if len(text) <= 60 else text[:57] + "..."


def suggest(word: str, options: Sequence[str], what: str = "expected one of") -> str:
    """``; did you mean 'x'?`` for a close option, else ``; WHAT: a, b, c`` (empty without options)."""
    close = difflib.get_close_matches(word, list(options), n=1, cutoff=0.6)
    if close:
        return f"; did you mean '{close[0]}'?"
    return f"; {what}: " + ", ".join(options) if options else ""


def counted(k: int, noun: str) -> str:
    """``1 entry``, ``3 entries``: ``noun`` is the singular; plural by ``s``/``ies``."""
    if k == 1:
        return f"1 {noun}"
    plural = noun[:-1] + "ies" if noun.endswith("y") else noun + "s"
    return f"{k} {plural}"


def first_nonfinite(value: object, key: str) -> tuple[str, float] | None:
    """Path and value of the first NaN or infinite float in a TOML tree."""
    stack: list[tuple[object, str]] = [(value, key)]
    while stack:
        item, where = stack.pop()
        if isinstance(item, float) and not math.isfinite(item):
            return where, item
        if isinstance(item, dict):
            stack.extend(reversed([(v, join_key(where, k)) for k, v in item.items()]))
        elif isinstance(item, list):
            stack.extend(reversed([(v, join_key(where, i)) for i, v in enumerate(item)]))
    return None


class Reader:
    """Validation helpers that raise [`SpecError`][stlqp.core.errors.SpecError] naming the file and key.

    Parameters
    ----------
    source : str
        The file name used as ``FILE`` in every message.
    """

    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, key: str, message: str) -> NoReturn:
        """Raise ``SpecError(source, key, message)`` (key ``(top level)`` when empty)."""
        raise SpecError(self.source, key or "(top level)", message)

    def expression_error(self, exc: ExpressionError, key: str) -> NoReturn:
        """Raise the [`SpecError`][stlqp.core.errors.SpecError] of an expression refused under the prefix ``key``."""
        text = str(exc)
        # ExpressionError texts start with the ``where`` prefix given by us.
        if text.startswith(key):
            where, _, message = text.partition(": ")
            self.fail(where, message)
        self.fail(key, text)

    def table(self, value: object, key: str) -> dict:
        """``value`` if it is a table."""
        if not isinstance(value, dict):
            self.fail(key, f"must be a table, got {kind_name(value)}")
        return value

    def keys(self, table: dict, key: str, allowed: Sequence[str], required: Sequence[str] = ()) -> None:
        """Refuse keys of ``table`` not in ``allowed`` (closest one suggested) and missing ``required`` ones."""
        for k in table:
            if k not in allowed:
                self.fail(join_key(key, k), "unknown key" + suggest(k, allowed))
        for k in required:
            if k not in table:
                self.fail(join_key(key, k), "missing (required)")

    def string(self, value: object, key: str, *, nonempty: bool = True) -> str:
        """``value`` if it is a string (not blank, unless ``nonempty`` is false)."""
        if not isinstance(value, str):
            self.fail(key, f"must be a string, got {kind_name(value)}")
        if nonempty and not value.strip():
            self.fail(key, "must not be empty")
        return value

    def boolean(self, value: object, key: str) -> bool:
        """``value`` if it is ``true`` or ``false``."""
        if not isinstance(value, bool):
            self.fail(key, f"must be true or false, got {kind_name(value)} {show(value)}")
        return value

    def choice(self, value: object, key: str, options: Sequence[str]) -> str:
        """``value`` if it is one of the strings ``options`` (a close one suggested otherwise)."""
        text = self.string(value, key)
        if text not in options:
            quoted = " or ".join(f"'{o}'" for o in options)
            hint = difflib.get_close_matches(text, list(options), n=1, cutoff=0.5)
            self.fail(key, f"must be {quoted}, got {show(text)}" + (f"; did you mean '{hint[0]}'?" if hint else ""))
        return text

    def number(
        self,
        value: object,
        key: str,
        *,
        positive: bool = False,
        nonnegative: bool = False,
        above: float | None = None,
    ) -> float:
        """``value`` as a finite float, optionally ``> 0``, ``>= 0`` or ``> above``."""
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            self.fail(key, f"must be a number, got {kind_name(value)} {show(value)}")
        try:
            x = float(value)
        except OverflowError:
            self.fail(key, "must be a finite number, got an integer too large for a float")
        if not math.isfinite(x):
            self.fail(key, f"must be a finite number, got {x}")
        if positive and not x > 0:
            self.fail(key, f"must be a positive number, got {show(value)}")
        if nonnegative and not x >= 0:
            self.fail(key, f"must be a number >= 0, got {show(value)}")
        if above is not None and not x > above:
            self.fail(key, f"must be a number > {above:g}, got {show(value)}")
        return x

    def integer(self, value: object, key: str, *, minimum: int) -> int:
        """``value`` if it is an integer ``>= minimum``."""
        if isinstance(value, bool) or not isinstance(value, int):
            self.fail(key, f"must be an integer, got {kind_name(value)} {show(value)}")
        if value < minimum:
            self.fail(key, f"must be an integer >= {minimum}, got {value}")
        return int(value)

    def vector(self, value: object, key: str, length: int | None = None, what: str = "") -> NDArray[np.float64]:
        """A non-empty list of finite numbers (of ``length`` entries; ``what`` says what they are)."""
        if not isinstance(value, list):
            self.fail(key, f"must be a list of numbers, got {kind_name(value)}")
        if not value:
            self.fail(key, "must not be empty")
        out = np.array([self.number(v, join_key(key, i)) for i, v in enumerate(value)], dtype=float)
        if length is not None and out.shape[0] != length:
            self.fail(key, f"has {counted(out.shape[0], 'entry')}, expected {length}" + (f" ({what})" if what else ""))
        return out

    def matrix(self, value: object, key: str, columns: int | None = None, what: str = "") -> NDArray[np.float64]:
        """A non-empty list of rows of equal length (``columns`` of them; ``what`` says what they are)."""
        if not isinstance(value, list):
            self.fail(key, f"must be a list of rows (lists of numbers), got {kind_name(value)}")
        if not value:
            self.fail(key, "must have at least one row")
        rows = []
        for i, row in enumerate(value):
            if not isinstance(row, list):
                self.fail(join_key(key, i), f"must be a row (a list of numbers), got {kind_name(row)}")
            rows.append(self.vector(row, join_key(key, i)))
        width = rows[0].shape[0]
        for i, row in enumerate(rows):
            if row.shape[0] != width:
                self.fail(join_key(key, i), f"has {counted(row.shape[0], 'entry')}, row 0 has {width}")
        if columns is not None and width != columns:
            self.fail(key, f"rows have {counted(width, 'entry')}, expected {columns}" + (f" ({what})" if what else ""))
        return np.array(rows, dtype=float)

    def names(self, value: object, key: str) -> tuple[str, ...]:
        """A non-empty list of names that expressions may use
        ([`stlqp.core.expr_names.check_names`][stlqp.core.expr_names.check_names])."""
        if not isinstance(value, list):
            self.fail(key, f"must be a list of names (strings), got {kind_name(value)}")
        if not value:
            self.fail(key, "must name at least one variable")
        for i, name in enumerate(value):
            if not isinstance(name, str):
                self.fail(join_key(key, i), f"must be a name (a string), got {kind_name(name)}")
        try:
            check_names(value, where=key)
        except ExpressionError as exc:
            self.expression_error(exc, key)
        return tuple(value)
