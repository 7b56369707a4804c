"""Parameter sweeps: the spec's numbers given as ranges, expanded into points, written into the spec.

Problem solved
--------------
Besides the initial states, a user wants to know how the verdict depends on
the mission's and the controller's numbers: which deadline is still
feasible, how coarse a control period may be, how small a margin still
gives positive robustness. ``stlqp sweep SPEC --param KEY=LO:HI:N`` names a
number of the spec file by its place in the file (``controller.margin``,
``sets.S2.ball.radius``, ``sets.S2.ball.center[1]``,
``input_limits.box[0][1]``) or a time bound of the formula
(``spec.formula.time[k]``: the k-th bound of the formula as written, from 0),
and a range: ``LO:HI:N`` (``N`` evenly spaced values, ends included),
``V1,V2,...`` (these values) or ``LO:HI`` (random draws only).

Several ``--param`` make a grid (their Cartesian product, the last varying
fastest) or, with ``random`` draws, that many points drawn uniformly from the
ranges with the sweep's seed. Each point is the spec's parsed TOML with the
values written in (`apply_parameters`), read again by the spec reader, so a
value the spec format refuses is refused with the reader's message. The
command line: ``docs/sweeps.md``.
"""

from __future__ import annotations

import copy
import itertools
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from stlqp.core.errors import SweepInputError

__all__ = [
    "ParameterRange",
    "parse_parameter",
    "parameter_points",
    "apply_parameters",
    "formula_time_bounds",
    "point_label",
    "MAX_POINTS",
]

#: Most parameter points one sweep may have (a grid grows as a product).
MAX_POINTS = 100_000

_NAME = r"[A-Za-z_][A-Za-z0-9_\-]*"
_STEP = re.compile(rf"({_NAME})((?:\[\d+\])*)")
_TIME_KEY = re.compile(r"spec\.formula\.time\[(\d+(?:\s*,\s*\d+)*)\]")
# one interval of the formula's grammar: '[' bound ',' bound (']' | ')'); set names never contain '['
_INTERVAL = re.compile(r"\[\s*([^\[\](),\s]+)\s*,\s*([^\[\](),\s]+)\s*[\])]")


@dataclass(frozen=True)
class ParameterRange:
    """One ``--param KEY=...``: the key and the values it takes.

    Attributes
    ----------
    key : str
        Where the number is in the spec, as given (``controller.margin``).
    values : tuple of float or int
        The grid's values (``LO:HI:N``) or the listed ones; empty for ``LO:HI``.
    low, high : float
        The range (for listed values, their smallest and largest).
    listed : bool
        The values were listed: random draws pick among them.
    integer : bool
        Every value of a grid or list is an integer (written into the spec as one).
    """

    key: str
    values: tuple[float | int, ...]
    low: float
    high: float
    listed: bool = False
    integer: bool = False


def _number(text: str, where: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise SweepInputError(f"{where}: {text.strip()!r} is not a number") from None
    if not math.isfinite(value):
        raise SweepInputError(f"{where}: values must be finite, got {text.strip()!r}")
    return value


def _is_integer_text(text: str) -> bool:
    return re.fullmatch(r"\s*[+-]?\d+\s*", text) is not None


def _check_key(key: str, where: str) -> None:
    if _TIME_KEY.fullmatch(key):
        return
    if not all(_STEP.fullmatch(step) for step in key.split(".")):
        raise SweepInputError(
            f"{where}: {key!r} is not a key of the spec: table names and keys joined by '.', "
            "list positions as [i] (controller.margin, sets.S2.ball.center[1], spec.formula.time[1])"
        )


def parse_parameter(text: str) -> ParameterRange:
    """``KEY=LO:HI:N``, ``KEY=V1,V2,...`` or ``KEY=LO:HI`` as a [`ParameterRange`][stlqp.sweep_params.ParameterRange].

    Raises
    ------
    SweepInputError
        One line naming the ``--param`` and what is wrong.
    """
    where = f"--param {text}"
    key, sep, spec = text.partition("=")
    key = key.strip()
    if not sep or not key or not spec.strip():
        raise SweepInputError(f"{where}: expected KEY=LO:HI:N, KEY=V1,V2,... or KEY=LO:HI")
    _check_key(key, where)
    if ":" in spec:
        parts = spec.split(":")
        if len(parts) not in (2, 3):
            raise SweepInputError(f"{where}: a range is LO:HI:N (N values) or LO:HI (random draws)")
        low, high = _number(parts[0], where), _number(parts[1], where)
        if not low < high:
            raise SweepInputError(f"{where}: the range's LO must be below its HI")
        if len(parts) == 2:  # random draws: real numbers (list the values to draw integers)
            return ParameterRange(key, (), low, high)
        integer = _is_integer_text(parts[0]) and _is_integer_text(parts[1])
        if not _is_integer_text(parts[2]) or int(parts[2]) < 2:
            raise SweepInputError(f"{where}: N (the number of values) must be an integer of at least 2")
        # 12 significant digits: the values a user means (linspace gives 0.11000000000000001 for 0.11)
        grid = np.array([float(f"{v:.12g}") for v in np.linspace(low, high, int(parts[2]))])
        integer = integer and bool(np.all(grid == np.round(grid)))
        values = tuple(int(round(v)) for v in grid) if integer else tuple(float(v) for v in grid)
        return ParameterRange(key, values, low, high, integer=integer)
    texts = spec.split(",")
    numbers = [_number(t, where) for t in texts]
    if len(set(numbers)) != len(numbers):
        raise SweepInputError(f"{where}: a value is listed twice")
    integer = all(map(_is_integer_text, texts))
    listed = tuple(int(v) for v in numbers) if integer else tuple(numbers)
    return ParameterRange(key, listed, min(numbers), max(numbers), listed=True, integer=integer)


def parameter_points(
    ranges: Sequence[ParameterRange], random: int | None = None, seed: int = 0
) -> tuple[dict[str, float | int], ...]:
    """The points of a parameter sweep, in order.

    Parameters
    ----------
    ranges : sequence of ParameterRange
        One per ``--param``; keys must differ.
    random : int, optional
        Draw this many points uniformly from the ranges (real numbers; listed
        values: uniformly among them, so list integers to draw integers) with
        ``numpy.random.default_rng([seed, 1])``, a stream apart from the
        one that draws the starts. Default: the grid, the Cartesian product
        with the last range varying fastest.
    seed : int
        The sweep's seed.
    """
    keys = [r.key for r in ranges]
    for key in keys:
        if keys.count(key) > 1:
            raise SweepInputError(f"--param {key}: given twice")
    if random is None:
        for r in ranges:
            if not r.values:
                raise SweepInputError(
                    f"--param {r.key}={r.low:g}:{r.high:g}: a grid needs the number of values "
                    f"(LO:HI:N), or draw random points with --param-random M"
                )
        count = math.prod(len(r.values) for r in ranges)
        if count > MAX_POINTS:
            raise SweepInputError(f"--param: the grid has {count} points, more than {MAX_POINTS}")
        return tuple(dict(zip(keys, combo)) for combo in itertools.product(*(r.values for r in ranges)))
    if random < 1 or random > MAX_POINTS:
        raise SweepInputError(f"--param-random must be between 1 and {MAX_POINTS}, got {random}")
    rng = np.random.default_rng([seed, 1])
    columns: list[list[float | int]] = []
    for r in ranges:
        if r.listed:
            columns.append([r.values[int(i)] for i in rng.integers(0, len(r.values), random)])
        else:
            columns.append([float(v) for v in r.low + (r.high - r.low) * rng.random(random)])
    return tuple(dict(zip(keys, row)) for row in zip(*columns))


def formula_time_bounds(formula: str) -> list[tuple[int, int]]:
    """``(start, end)`` character spans of every time bound of ``formula``, in reading order.

    ``"F[5,15] S2 & G[5,15] S1"`` has four: ``5``, ``15``, ``5``, ``15``.
    """
    spans: list[tuple[int, int]] = []
    for found in _INTERVAL.finditer(formula):
        spans += [found.span(1), found.span(2)]
    return spans


def _text_of(value: float | int) -> str:
    return str(value) if isinstance(value, int) else repr(float(value))


def _set_formula_times(data: dict[str, Any], key: str, positions: list[int], value: float | int) -> None:
    spec = data.get("spec")
    if not isinstance(spec, dict) or not isinstance(spec.get("formula"), str):
        raise SweepInputError(f"--param {key}: the spec has no spec.formula text")
    formula: str = spec["formula"]
    spans = formula_time_bounds(formula)
    for k in positions:
        if k >= len(spans):
            raise SweepInputError(
                f"--param {key}: the formula {formula!r} has {len(spans)} time bounds (time[0] to time[{len(spans) - 1}])"
            )
    for k in sorted(set(positions), reverse=True):  # from the end, so the earlier spans stay valid
        start, end = spans[k]
        formula = formula[:start] + _text_of(value) + formula[end:]
    spec["formula"] = formula


def _set_value(data: dict[str, Any], key: str, value: float | int) -> None:
    container: Any = data
    steps = key.split(".")
    for n, step in enumerate(steps):
        found = _STEP.fullmatch(step)
        assert found is not None  # checked by parse_parameter
        name, indices = found.group(1), [int(i) for i in re.findall(r"\d+", found.group(2))]
        last = n == len(steps) - 1 and not indices
        if not isinstance(container, dict):
            raise SweepInputError(f"--param {key}: {'.'.join(steps[:n])} is not a table of the spec")
        if last:
            old = container.get(name)
            if isinstance(old, (dict, list, str)) or isinstance(old, bool):
                raise SweepInputError(f"--param {key}: the spec's value there is not a number")
            container[name] = value
            return
        if name not in container:
            if indices:
                raise SweepInputError(f"--param {key}: the spec has no {'.'.join(steps[: n + 1])}")
            container[name] = {}  # a table the spec leaves to its defaults
        container = container[name]
        for m, i in enumerate(indices):
            if not isinstance(container, list) or i >= len(container):
                size = len(container) if isinstance(container, list) else 0
                raise SweepInputError(f"--param {key}: [{i}] is past the end of a list of {size}")
            if n == len(steps) - 1 and m == len(indices) - 1:
                if isinstance(container[i], (dict, list, str, bool)):
                    raise SweepInputError(f"--param {key}: the spec's value there is not a number")
                container[i] = value
                return
            container = container[i]


def apply_parameters(data: Mapping[str, Any], point: Mapping[str, float | int]) -> dict[str, Any]:
    """A copy of the spec's tables ``data`` with the values of ``point`` written in.

    A missing key is added (``controller.margin`` where the spec relies on
    the default; the spec reader refuses it if the format has no such key);
    a list position must exist; the value replaced must be a number.
    """
    out = copy.deepcopy(dict(data))
    for key, value in point.items():
        time = _TIME_KEY.fullmatch(key)
        if time:
            _set_formula_times(out, key, [int(k) for k in time.group(1).split(",")], value)
        else:
            _set_value(out, key, value)
    return out


def point_label(point: Mapping[str, float | int]) -> str:
    """``controller.margin=0.05, controller.mu=5``: a point as text (full precision)."""
    return ", ".join(f"{key}={_text_of(value)}" for key, value in point.items())
