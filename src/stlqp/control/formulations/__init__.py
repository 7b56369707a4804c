"""The QP formulations, by name: ``sound`` (the default) and ``paper`` (the paper's QP verbatim).

Each formulation is one file implementing [`Formulation`][stlqp.control.formulations.base.Formulation];
[`get`][stlqp.control.formulations.get] looks one up by its name and refuses an unknown name. Adding a
formulation: write its file and add its class to ``_ALL`` below
(``docs/architecture.md``, Adding a formulation).
"""

from __future__ import annotations

import difflib
from collections.abc import Mapping
from types import MappingProxyType

from stlqp.control.formulations.base import Formulation, RowEntries
from stlqp.control.formulations.paper import Paper
from stlqp.control.formulations.sound import Sound

__all__ = ["Formulation", "RowEntries", "FORMULATIONS", "get", "names"]

_ALL: tuple[Formulation, ...] = (Sound(), Paper())

#: Every formulation by name (read-only).
FORMULATIONS: Mapping[str, Formulation] = MappingProxyType({f.name: f for f in _ALL})


def names() -> tuple[str, ...]:
    """The registered names, the default first."""
    return tuple(FORMULATIONS)


def get(name: str) -> Formulation:
    """The formulation called ``name``.

    Raises
    ------
    ValueError
        For an unknown name, with the known ones (and the closest, when one is close).
    """
    try:
        return FORMULATIONS[name]
    except (KeyError, TypeError):
        close = difflib.get_close_matches(str(name), FORMULATIONS, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise ValueError(
            f"formulation must be one of {', '.join(map(repr, FORMULATIONS))}, got {name!r}{hint}"
        ) from None
