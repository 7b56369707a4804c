"""The names spec-file expressions may use and declare, and the error they raise, without SymPy.

Problem solved
--------------
Reading a spec file checks its state and input names (the names its
expressions may use) for every spec, also one without any expression; the
parser that turns expressions into SymPy ([`stlqp.core.expr_parse`][stlqp.core.expr_parse])
costs most of a second to import because of SymPy. The name rules, the
reserved function and constant names and
[`ExpressionError`][stlqp.core.expr_names.ExpressionError] live here, in plain Python, and
are re-exported by [`stlqp.core.expr_parse`][stlqp.core.expr_parse] and [`stlqp.core.expr`][stlqp.core.expr].
"""

from __future__ import annotations

import keyword
import unicodedata
from collections.abc import Sequence
from typing import NoReturn

__all__ = ["CONSTANTS", "FUNCTIONS", "ExpressionError", "check_names", "refuse", "where_prefixed"]


#: Functions an expression may call; ``min``/``max`` take two or more arguments.
FUNCTIONS = frozenset({"sin", "cos", "tan", "exp", "log", "sqrt", "tanh", "abs", "min", "max"})


#: Constants an expression may use.
CONSTANTS = frozenset({"pi", "e"})


class ExpressionError(ValueError):
    """An expression of a spec file is malformed, unsafe or too large.

    The message starts with the ``where`` prefix given by the caller (for
    example ``"sets.S1.expr"``) and names the offending construct.
    """


def where_prefixed(where: str, message: str) -> str:
    """``message`` after ``where: `` (``sets.S1.expr: ...``), or alone when ``where`` is empty."""
    return f"{where}: {message}" if where else message


def refuse(where: str, message: str) -> NoReturn:
    """Raise [`ExpressionError`][stlqp.core.expr_names.ExpressionError] with ``message`` prefixed by ``where``."""
    raise ExpressionError(where_prefixed(where, message))


def check_names(names: Sequence[str], where: str = "") -> tuple[str, ...]:
    """``names`` as a tuple when every one may be declared, else [`ExpressionError`][stlqp.core.expr_names.ExpressionError].

    A declared name is an identifier, not a keyword, in Unicode normal form
    NFKC, does not start with ``__``, is not one of `FUNCTIONS` or `CONSTANTS`
    and is declared once.
    """
    if isinstance(names, (str, bytes)) or not isinstance(names, Sequence):
        refuse(where, f"the declared names must be a list of strings, got {type(names).__name__}")
    out: list[str] = []
    for name in names:
        if not isinstance(name, str):
            refuse(where, f"declared name {name!r} is not a string")
        if not name.isidentifier() or keyword.iskeyword(name):
            refuse(where, f"declared name {name!r} is not a valid identifier")
        if unicodedata.normalize("NFKC", name) != name:
            refuse(where, f"declared name {name!r} is not in Unicode normal form NFKC")
        if name.startswith("__"):
            refuse(where, f"declared name {name!r} must not start with '__'")
        if name in FUNCTIONS or name in CONSTANTS:
            refuse(where, f"declared name {name!r} is reserved (a function or constant of expressions)")
        if name in out:
            refuse(where, f"name {name!r} is declared twice")
        out.append(name)
    return tuple(out)
