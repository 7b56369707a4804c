"""A progress bar for long commands, redrawn in place on a terminal and silent elsewhere."""

from __future__ import annotations

from typing import TextIO

__all__ = ["Progress"]


class Progress:
    """``\\r``-redrawn progress bar on a terminal stream; silent otherwise."""

    def __init__(self, stream: TextIO, label: str, enabled: bool) -> None:
        self.stream = stream
        self.label = label
        self.enabled = enabled

    def __call__(self, done: int, total: int) -> None:
        if not self.enabled:
            return
        width = 24
        filled = int(round(width * done / total)) if total else width
        self.stream.write(f"\r{self.label} [{'#' * filled}{'.' * (width - filled)}] {done}/{total}")
        if done >= total:
            self.stream.write("\n")
        self.stream.flush()
