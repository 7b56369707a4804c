"""Values for strict JSON: infinities as strings, NaN as null, NumPy scalars as Python.

Problem solved
--------------
Reports (``report.json``, ``sweep.json``, the paper tables) hold robustness
values and reach times that are legitimately infinite (a target never
reached, a window with no sample). Strict JSON has no infinity; these
helpers write ``"inf"`` / ``"-inf"`` and ``null`` for NaN, everywhere the
same way.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["json_float", "jsonable"]


def json_float(value: float) -> float | str | None:
    """``value`` for JSON: ``+-inf`` as ``"inf"``/``"-inf"``, NaN as ``None``."""
    value = float(value)
    if math.isnan(value):
        return None
    if math.isinf(value):
        return "inf" if value > 0 else "-inf"
    return value


def jsonable(obj: Any) -> Any:
    """``obj`` with every float made JSON-safe ([`json_float`][stlqp.core.jsonsafe.json_float]), recursively.

    Dicts, lists and tuples are walked; NumPy scalars and arrays become
    Python numbers and lists.
    """
    if isinstance(obj, dict):
        return {k: jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist())
    if isinstance(obj, (np.floating, np.integer, np.bool_)):
        return jsonable(obj.item())
    if isinstance(obj, float):
        return json_float(obj)
    return obj
