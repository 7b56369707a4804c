"""Progress of long commands on a terminal, silent elsewhere.

``stlqp run``, ``stlqp paper`` (and ``make demo``) and ``stlqp sweep`` report
``progress(done, total)`` as their runs, scenarios or chunks finish. On a
terminal [`Progress`][stlqp.io.progress.Progress] turns these calls into a tqdm bar (rate, elapsed and
remaining time), shown only once the work has taken ``delay`` seconds (two
by default), so a command that finishes quickly prints nothing extra. When
the stream is not a terminal (a file, a pipe, CI) it writes nothing at all,
so logs and ``--json`` output stay clean. tqdm is imported only when a bar is
drawn.
"""

from __future__ import annotations

from typing import Any, TextIO

__all__ = ["Progress", "SHOW_AFTER_SECONDS"]

#: Work shorter than this shows no bar.
SHOW_AFTER_SECONDS = 2.0


class Progress:
    """A ``progress(done, total)`` callback drawn as a tqdm bar on a terminal stream, silent otherwise.

    Parameters
    ----------
    stream : text stream
        Where the bar goes (``sys.stderr`` for the commands).
    label : str
        Shown before the bar.
    enabled : bool, optional
        Draw at all; by default when ``stream`` is a terminal.
    unit : str
        What is counted (``"run"``, ``"chunk"``).
    delay : float
        Seconds before the bar first appears (`SHOW_AFTER_SECONDS`).

    Notes
    -----
    The bar closes (and ends its line) when ``done`` reaches ``total``, or
    with [`close`][stlqp.io.progress.Progress.close] when the work stops early (an error). A bar that
    never appeared leaves no trace.
    """

    def __init__(
        self,
        stream: TextIO,
        label: str,
        enabled: bool | None = None,
        *,
        unit: str = "run",
        delay: float = SHOW_AFTER_SECONDS,
    ) -> None:
        self.stream = stream
        self.label = label
        self.enabled = _is_terminal(stream) if enabled is None else enabled
        self.unit = unit
        self.delay = delay
        self._bar: Any = None

    def __call__(self, done: int, total: int) -> None:
        """Record that ``done`` of ``total`` are finished."""
        if not self.enabled:
            return
        if self._bar is None:
            from tqdm import tqdm

            self._bar = tqdm(
                total=total,
                desc=self.label,
                file=self.stream,
                unit=self.unit,
                delay=self.delay,
                leave=True,
                dynamic_ncols=True,
            )
        bar = self._bar
        if bar.total != total:
            bar.total = total
        if done != bar.n:
            bar.update(done - bar.n)
        if done >= total:
            self.close()

    def close(self) -> None:
        """End the bar's line (if it was shown); later calls start a new bar."""
        if self._bar is not None:
            self._bar.close()
            self._bar = None


def _is_terminal(stream: TextIO) -> bool:
    isatty = getattr(stream, "isatty", None)
    return bool(isatty is not None and isatty())
