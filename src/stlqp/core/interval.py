"""Interval arithmetic over the row kernel: enclosures of a formula's values on a box of states.

[`IntervalOps`][stlqp.core.interval.IntervalOps] runs the kernel's formulas
([`stlqp.core.kernel`][stlqp.core.kernel]) on [`Interval`][stlqp.core.interval.Interval]
values ``[lo, hi]``: every operation returns an interval that contains the
operation's value at every point of its operands' intervals (the inclusion
property of natural interval extensions: Moore, Kearfott and Cloud,
*Introduction to Interval Analysis*, SIAM 2009, Ch. 5). Run under
[`stlqp.core.dual.DualOps`][stlqp.core.dual.DualOps], the dual numbers' tangents
become enclosures of the derivatives on the box: bounds of a model's Jacobians,
the Lipschitz constants of the inter-sample margin
([`stlqp.models.lipschitz`][stlqp.models.lipschitz]).

Endpoints are floats or NumPy arrays of one batch shape (one box per state of
a batch). A comparison of intervals is a [`Condition`][stlqp.core.interval.Condition]
that is certain only where the intervals do not overlap; ``ops.where`` takes
the hull of both branches where it is not. Functions the kernel cannot see
into (a model or set given only as Python functions) have no enclosure and
raise [`NotEnclosed`][stlqp.core.interval.NotEnclosed]. Rounding is to nearest,
not outward: the enclosures hold to floating-point rounding (relative
``1e-16`` per operation), which the callers cover by a relative inflation.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

__all__ = ["Interval", "Condition", "IntervalOps", "INTERVAL_OPS", "NotEnclosed", "lower", "upper"]

_TWO_PI = 2.0 * math.pi


class NotEnclosed(TypeError):
    """A piece of a formula without an interval enclosure (an opaque function, an uncertain branch)."""


def lower(v: Any) -> Any:
    """The lower endpoint of an interval, or the number itself."""
    return v.lo if isinstance(v, Interval) else v


def upper(v: Any) -> Any:
    """The upper endpoint of an interval, or the number itself."""
    return v.hi if isinstance(v, Interval) else v


def _ends(v: Any) -> tuple[Any, Any]:
    return (v.lo, v.hi) if isinstance(v, Interval) else (v, v)


class Condition:
    """The outcome of comparing intervals: ``certain`` where it holds at every point, ``impossible`` where at none."""

    __slots__ = ("certain", "impossible")

    def __init__(self, certain: Any, impossible: Any) -> None:
        self.certain = certain
        self.impossible = impossible

    def __bool__(self) -> bool:
        raise NotEnclosed("an interval comparison has no truth value; use ops.where")


class Interval:
    """The closed interval ``[lo, hi]`` (endpoints floats or arrays of one shape), with sound arithmetic."""

    __slots__ = ("lo", "hi")
    __array_ufunc__ = None  # NumPy defers to the reflected operators below

    def __init__(self, lo: Any, hi: Any) -> None:
        self.lo = lo
        self.hi = hi

    def __repr__(self) -> str:
        return f"Interval({self.lo!r}, {self.hi!r})"

    # --------------------------------------------------------- arithmetic
    def __add__(self, other: object) -> Interval:
        lo, hi = _ends(other)
        return Interval(self.lo + lo, self.hi + hi)

    __radd__ = __add__

    def __sub__(self, other: object) -> Interval:
        lo, hi = _ends(other)
        return Interval(self.lo - hi, self.hi - lo)

    def __rsub__(self, other: object) -> Interval:
        lo, hi = _ends(other)
        return Interval(lo - self.hi, hi - self.lo)

    def __neg__(self) -> Interval:
        return Interval(-self.hi, -self.lo)

    def __mul__(self, other: object) -> Interval:
        if other is self:  # v * v is a square: never negative (the dependency of the two factors is kept)
            return self**2
        lo, hi = _ends(other)
        if not isinstance(other, Interval):  # a number: one product per endpoint
            a, b = self.lo * lo, self.hi * lo
            return Interval(np.minimum(a, b), np.maximum(a, b))
        products = (self.lo * lo, self.lo * hi, self.hi * lo, self.hi * hi)
        return Interval(
            np.minimum(np.minimum(products[0], products[1]), np.minimum(products[2], products[3])),
            np.maximum(np.maximum(products[0], products[1]), np.maximum(products[2], products[3])),
        )

    __rmul__ = __mul__

    def reciprocal(self) -> Interval:
        """``1 / [lo, hi]``; the whole line where the interval contains 0."""
        spans = (self.lo <= 0.0) & (self.hi >= 0.0)
        with np.errstate(divide="ignore"):
            lo, hi = 1.0 / self.hi, 1.0 / self.lo
        return Interval(np.where(spans, -np.inf, lo), np.where(spans, np.inf, hi))

    def __truediv__(self, other: object) -> Interval:
        if isinstance(other, Interval):
            return self * other.reciprocal()
        return self * Interval(1.0 / other, 1.0 / other)  # type: ignore[operator]

    def __rtruediv__(self, other: object) -> Interval:
        return self.reciprocal() * other

    def __pow__(self, exponent: object) -> Interval:
        if isinstance(exponent, Interval) or not isinstance(exponent, (int, float)):
            raise NotEnclosed("an interval is raised only to a constant power")
        p = float(exponent)
        if p == int(p) and p >= 0:
            k = int(p)
            if k == 0:
                return Interval(np.ones_like(self.lo) * 1.0, np.ones_like(self.hi) * 1.0)
            a, b = self.lo**k, self.hi**k
            if k % 2:  # odd: increasing
                return Interval(a, b)
            spans = (self.lo < 0.0) & (self.hi > 0.0)
            return Interval(np.where(spans, 0.0, np.minimum(a, b)), np.maximum(a, b))
        if p == int(p):  # a negative integer: the reciprocal of the positive power
            return (self ** (-p)).reciprocal()
        # a fractional power: defined for lo >= 0 (monotone in x there)
        with np.errstate(invalid="ignore", divide="ignore"):
            a = np.where(self.lo >= 0.0, np.maximum(self.lo, 0.0) ** p, np.nan)
            b = np.where(self.lo >= 0.0, np.maximum(self.hi, 0.0) ** p, np.nan)
        return Interval(np.minimum(a, b), np.maximum(a, b))

    # ------------------------------------------------------- comparisons
    def __lt__(self, other: object) -> Condition:
        lo, hi = _ends(other)
        return Condition(self.hi < lo, self.lo >= hi)

    def __le__(self, other: object) -> Condition:
        lo, hi = _ends(other)
        return Condition(self.hi <= lo, self.lo > hi)

    def __gt__(self, other: object) -> Condition:
        lo, hi = _ends(other)
        return Condition(self.lo > hi, self.hi <= lo)

    def __ge__(self, other: object) -> Condition:
        lo, hi = _ends(other)
        return Condition(self.lo >= hi, self.hi < lo)

    def __bool__(self) -> bool:
        raise NotEnclosed("an interval has no truth value; compare it, or use ops.where")

    def __float__(self) -> float:
        raise NotEnclosed("an interval is not a number")


def _monotone(fn: Callable[[Any], Any], v: Any) -> Any:
    """An increasing function on an interval: its values at the endpoints."""
    if not isinstance(v, Interval):
        return fn(v)
    with np.errstate(invalid="ignore", divide="ignore"):
        return Interval(fn(v.lo), fn(v.hi))


def _cos(v: Interval) -> Interval:
    """``cos`` on ``[lo, hi]``: the endpoint values, 1 if a multiple of ``2 pi`` lies inside, -1 if an odd one of ``pi``."""
    a, b = np.cos(v.lo), np.cos(v.hi)
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    with np.errstate(invalid="ignore"):
        top = np.ceil(v.lo / _TWO_PI) <= np.floor(v.hi / _TWO_PI)
        bottom = np.ceil((v.lo - math.pi) / _TWO_PI) <= np.floor((v.hi - math.pi) / _TWO_PI)
    wide = ~((v.hi - v.lo) < _TWO_PI)  # also nan and infinite widths
    return Interval(np.where(bottom | wide, -1.0, lo), np.where(top | wide, 1.0, hi))


class IntervalOps:
    """The kernel's functions on [`Interval`][stlqp.core.interval.Interval] values (module docstring)."""

    name = "interval"
    #: Models with a symbolic form or a kernel formula are evaluated through it (no opaque calls).
    inline_symbolic = True

    @staticmethod
    def sqrt(v: Any) -> Any:
        if not isinstance(v, Interval):
            return math.sqrt(v)
        with np.errstate(invalid="ignore"):
            return Interval(np.sqrt(np.where(v.lo >= 0.0, v.lo, np.where(v.hi >= 0.0, 0.0, np.nan))), np.sqrt(v.hi))

    @staticmethod
    def exp(v: Any) -> Any:
        return _monotone(np.exp, v)

    @staticmethod
    def log(v: Any) -> Any:
        return _monotone(np.log, v)

    @staticmethod
    def log1p(v: Any) -> Any:
        return _monotone(np.log1p, v)

    @staticmethod
    def tanh(v: Any) -> Any:
        return _monotone(np.tanh, v)

    @staticmethod
    def atan(v: Any) -> Any:
        return _monotone(np.arctan, v)

    @staticmethod
    def sin(v: Any) -> Any:
        if not isinstance(v, Interval):
            return math.sin(v)
        return _cos(v - 0.5 * math.pi)

    @staticmethod
    def cos(v: Any) -> Any:
        if not isinstance(v, Interval):
            return math.cos(v)
        return _cos(v)

    @staticmethod
    def abs(v: Any) -> Any:
        if not isinstance(v, Interval):
            return abs(v)
        lo = np.where(v.lo >= 0.0, v.lo, np.where(v.hi <= 0.0, -v.hi, 0.0))
        return Interval(lo, np.maximum(np.abs(v.lo), np.abs(v.hi)))

    def hypot(self, values: Sequence[Any]) -> Any:
        return self.sqrt(self.total([self.square(v) for v in values]))

    @staticmethod
    def square(v: Any) -> Any:
        """``v^2`` (not ``v * v``: a square is never negative)."""
        return v**2 if isinstance(v, Interval) else v * v

    @staticmethod
    def maximum(values: Sequence[Any]) -> Any:
        lo, hi = _ends(values[0])
        for v in values[1:]:
            a, b = _ends(v)
            lo, hi = np.maximum(lo, a), np.maximum(hi, b)
        return Interval(lo, hi) if any(isinstance(v, Interval) for v in values) else lo

    @staticmethod
    def total(values: Sequence[Any]) -> Any:
        out: Any = 0.0
        for v in values:
            out = v + out if isinstance(v, Interval) else out + v
        return out

    def dot(self, coefficients: Sequence[Any], values: Sequence[Any]) -> Any:
        return self.total([c * v if isinstance(c, Interval) else v * c for c, v in zip(coefficients, values)])

    @staticmethod
    def where(condition: Any, if_true: Any, if_false: Any) -> Any:
        if isinstance(condition, Condition):
            certain, impossible = condition.certain, condition.impossible
        else:
            certain = np.asarray(condition, dtype=bool)
            impossible = ~certain
        (a, b), (c, d) = _ends(if_true), _ends(if_false)
        lo = np.where(certain, a, np.where(impossible, c, np.minimum(a, c)))
        hi = np.where(certain, b, np.where(impossible, d, np.maximum(b, d)))
        return Interval(lo, hi)

    @staticmethod
    def divide_or_zero(values: Sequence[Any], denominator: Any) -> list[Any]:
        """``v / d`` (the whole line where ``d`` may be 0: the kernel's 0 there is one value among all)."""
        d = denominator if isinstance(denominator, Interval) else Interval(denominator, denominator)
        inverse = d.reciprocal()
        return [inverse * v for v in values]

    @staticmethod
    def call(fn: Callable[..., Any], *args: Any) -> Any:
        raise NotEnclosed("an opaque function has no interval enclosure")

    @staticmethod
    def call_set(region: Any, x: Sequence[Any]) -> tuple[Any, list[Any]]:
        raise NotEnclosed(f"{type(region).__name__} has no kernel formula, so no interval enclosure")

    @staticmethod
    def call_field(
        floats: Callable[[list[float]], tuple[list[float], list[list[float]]]],
        drift: Callable[[Any], Any],
        input_matrix: Callable[[Any], Any],
        x: Sequence[Any],
        m: int,
    ) -> tuple[list[Any], list[list[Any]]]:
        raise NotEnclosed(
            "a model given only as Python functions has no interval enclosure (give it a kernel formula or "
            "write it as an expression model)"
        )


#: The shared interval evaluator.
INTERVAL_OPS = IntervalOps()
