"""Sanity warnings about a spec: what is legal but almost certainly not what the user meant.

A spec can pass every check and still be a typo or a trap: a control period
as long as a window, a horizon that ends before the formula's last
deadline, one radius a million times smaller than the rest, a model or a
set that cannot be evaluated at an initial state.
[`sanity_warnings`][stlqp.io.sanity.sanity_warnings] lists the first three as
one-line warnings (``stlqp check`` prints them, ``stlqp run`` sends them to
stderr); [`undefined_at_starts`][stlqp.io.sanity.undefined_at_starts] finds the
last, which ``check`` and ``run`` refuse with exit code 2 (the run would
diverge at ``t = 0``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from stlqp.io.spec import Problem, default_t_final
from stlqp.io.spec_format import T_FINAL_PAD
from stlqp.logic.schedule import Schedule
from stlqp.sets.base import Complement, Set, Tightened
from stlqp.sets.composed import OnCoordinates
from stlqp.sets.nonsmooth import Box, Intersection, NormBall
from stlqp.sets.smooth import Ball, Ellipse
from stlqp.sets.union import Union

__all__ = ["sanity_warnings", "undefined_at_starts", "set_size"]

#: A control period longer than this share of the shortest phase window is warned about.
WINDOW_SHARE = 0.02

#: ``dt * gain`` above this is warned about: a barrier row with gain ``lam`` lets ``h`` move by about
#: ``lam dt`` of itself per step, and the sampled-data overshoot grows with it (docs/method.md, Sampled data).
GAIN_STEP = 0.2

#: Sizes more than this factor away from the median size of the spec's sets are warned about.
SIZE_FACTOR = 1e3


def set_size(region: Set) -> float | None:
    """A characteristic length of a set: a radius, the smallest semi-axis or half side (``None`` if unknown)."""
    if isinstance(region, (Complement, Tightened)):
        return set_size(region.inner if isinstance(region, Complement) else region.base)
    if isinstance(region, OnCoordinates):
        return set_size(region.inner)
    if isinstance(region, (Ball, NormBall)):
        return float(region.radius)
    if isinstance(region, Ellipse):
        return float(np.min(region.semi_axes))
    if isinstance(region, Box):
        sides = np.asarray(region.upper) - np.asarray(region.lower)
        positive = sides[sides > 0]
        return float(positive.min() / 2) if positive.size else None
    if isinstance(region, Intersection):
        sizes = [s for s in (set_size(p) for p in region.parts) if s is not None]
        return min(sizes) if sizes else None
    if isinstance(region, Union):  # at least as large as its largest part
        sizes = [s for s in (set_size(p) for p in region.parts) if s is not None]
        return max(sizes) if sizes else None
    return None


def sanity_warnings(problem: Problem, schedule: Schedule, dt: float | None = None) -> list[str]:
    """One line per suspicious setting of ``problem`` (module docstring); empty when nothing is."""
    out = []
    step = problem.dt if dt is None else float(dt)
    windows = [p.end - p.start for p in schedule.phases if math.isfinite(p.end)]
    if windows and step > WINDOW_SHARE * min(windows):
        out.append(
            f"controller.dt = {step:g} is {step / min(windows):.0%} of the shortest phase window "
            f"({min(windows):g} s): the rows switch and react only every {step:g} s; a period of at most "
            f"{WINDOW_SHARE * min(windows):.3g} s is safer"
        )
    o = problem.options
    for name, gain in (("cbf_gain", o.cbf_gain), ("hocbf_gain", o.first_gain)):
        if step * gain > GAIN_STEP and (name == "cbf_gain" or o.hocbf_gain is not None):
            out.append(
                f"controller.dt * {name} = {step:g} * {gain:g} = {step * gain:.3g}: the barrier rows act over a "
                f"large part of their own time scale per step, so the state can leave a set between samples; "
                f"use dt <= {GAIN_STEP / gain:.3g}"
            )
    needed = default_t_final(problem.formula) - T_FINAL_PAD
    if problem.t_final < needed:
        out.append(
            f"simulation.t_final = {problem.t_final:g} ends before the formula's last deadline {needed:g}: "
            "the runs are verified only up to t_final"
        )
    sizes = {name: set_size(s) for name, s in problem.used_sets().items()}
    known = {name: v for name, v in sizes.items() if v is not None and v > 0}
    if len(known) >= 3:
        median = float(np.median(list(known.values())))
        for name, size in known.items():
            if size < median / SIZE_FACTOR or size > median * SIZE_FACTOR:
                out.append(
                    f"sets.{name}: its size {size:.3g} is more than {SIZE_FACTOR:g} times off the median size "
                    f"{median:.3g} of the spec's sets (a unit or a typo?)"
                )
    return out


def undefined_at_starts(problem: Problem, states: Sequence[ArrayLike]) -> tuple[str, str] | None:
    """``(key, message)`` for the first initial state where the model or a used set is not finite, else ``None``."""
    for i, x0 in enumerate(states):
        x = np.asarray(x0, dtype=float).reshape(-1)
        where = f"x0 = ({', '.join(f'{v:g}' for v in x)})"
        with np.errstate(all="ignore"):
            try:
                f, g = problem.system.drift(x), problem.system.input_matrix(x)
            except (ArithmeticError, ValueError) as exc:
                return "system", f"the model cannot be evaluated at {where}: {exc}"
            if not (np.all(np.isfinite(f)) and np.all(np.isfinite(g))):
                part = "f" if not np.all(np.isfinite(f)) else "g"
                return f"system.{part}", f"is not finite at the initial state {where} (simulation.x0[{i}])"
            for name, region in problem.used_sets().items():
                try:
                    h, grad = region.value_and_gradient(x)
                except (ArithmeticError, ValueError) as exc:
                    return f"sets.{name}", f"cannot be evaluated at {where}: {exc}"
                if not (np.isfinite(h) and np.all(np.isfinite(grad))):
                    return f"sets.{name}", f"is not finite at the initial state {where} (simulation.x0[{i}])"
    return None
