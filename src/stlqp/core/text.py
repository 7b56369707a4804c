"""Short texts of numbers shared by reports, checks and messages."""

from __future__ import annotations

import math

__all__ = ["format_time"]


def format_time(value: float) -> str:
    """Short text of a time: ``5``, ``2.5``, ``inf``."""
    if math.isinf(value):
        return "inf" if value > 0 else "-inf"
    return f"{value:g}"
