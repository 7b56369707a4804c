"""The input errors the command line reports as bad input (exit 2), in one light module.

Problem solved
--------------
``stlqp.cli`` must tell a diagnosed input problem (one line, ``FILE: KEY:
what is wrong``, exit 2) from a bug (exit 3) without importing the heavy
modules (SymPy, SciPy, Matplotlib) at start-up, so that ``stlqp --help`` and
a bad option answer at once. The classes live here and are re-exported by
[`stlqp.io.spec`][stlqp.io.spec] and [`stlqp.sweep`][stlqp.sweep], where they are raised.
"""

from __future__ import annotations

__all__ = ["SpecError", "SweepInputError"]


class SpecError(ValueError):
    """A spec file (or dictionary) that cannot be turned into a [`Problem`][stlqp.io.spec.Problem].

    ``str(error)`` is one line, ``FILE: KEY: what is wrong``.

    Parameters
    ----------
    file : str
        The file as given (or the ``source`` of [`stlqp.io.spec.parse_spec`][stlqp.io.spec.parse_spec]).
    key : str
        Dotted path of the offending value, ``file`` or ``line N``.
    message : str
        What is wrong (newlines are folded into ``"; "``).

    Attributes
    ----------
    file, key, message : str
    """

    def __init__(self, file: str, key: str, message: str) -> None:
        message = "; ".join(part.strip() for part in str(message).splitlines() if part.strip())
        self.file = str(file)
        self.key = str(key)
        self.message = message
        super().__init__(f"{self.file}: {self.key}: {self.message}")


class SweepInputError(ValueError):
    """A bad sampling request (sample count, region, box): the command line's exit 2."""
