"""The relative degree of each task row's set with respect to the model.

A CBF or PT-CLF row constrains ``dh/dt = L_f h + L_g h u``; it can act only
where ``L_g h != 0``. The relative degree of ``h`` is the smallest ``r`` with
``L_g L_f^(r-1) h != 0`` (Isidori, *Nonlinear Control Systems*, 1995,
Sec. 4.1). The rows of stlqp need ``r = 1``; a position set of a double
integrator has ``r = 2`` and its rows never see an input. This module finds
``r`` symbolically (SymPy) when both the set and the model have a symbolic
form (built-in smooth sets, expression sets, linear and expression models),
and otherwise numerically on sampled states, and
[`Controller`][stlqp.control.controller.Controller] refuses rows with
``r != 1`` instead of dropping them silently. See ``docs/method.md``
(Relative degree).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from stlqp.data.phases import Phase
from stlqp.models.dynamics import ControlAffine
from stlqp.sets.base import Set

__all__ = [
    "RelativeDegree",
    "RelativeDegreeError",
    "relative_degree",
    "sample_states",
    "check_rows",
    "relative_degrees",
]

#: Highest order searched; a set whose ``h`` no input reaches within it is reported as "none found".
MAX_ORDER = 4

#: ``|L_g h|`` below this fraction of ``sum_i |dh/dx_i g_ic|`` (the size of its terms) counts as zero on a sample.
TOLERANCE = 1e-9


@dataclass(frozen=True)
class RelativeDegree:
    """The relative degree of one set with respect to one model.

    Attributes
    ----------
    degree : int or None
        ``r``, or ``None`` when no input appears up to :data:`MAX_ORDER` derivatives.
    inputs : tuple of int
        The inputs that appear at order ``r`` (all of them for a well-defined
        relative degree; fewer for a *mixed* one, e.g. a unicycle's turn rate
        reaches its axle position only at order 2).
    method : str
        ``"symbolic"`` (exact, SymPy) or ``"sampled"`` (``L_g h`` on sampled states).
    conclusive : bool
        False when no input was seen but ``dh/dx`` itself vanished at every
        sampled state (the samples do not see the set): nothing is refused then.
    """

    degree: int | None
    inputs: tuple[int, ...]
    method: str
    conclusive: bool = True

    def describe(self, input_names: Sequence[str] | None = None) -> str:
        """``relative degree 1 (symbolic)``, with the inputs when only some appear."""
        if not self.conclusive:
            return "undecided: h is flat at every sampled state (sampled)"
        if self.degree is None:
            return f"no input appears in the first {MAX_ORDER} time derivatives of h ({self.method})"
        text = f"relative degree {self.degree} ({self.method})"
        if input_names is not None and len(self.inputs) < len(input_names):
            text += ", inputs " + ", ".join(input_names[i] for i in self.inputs) + " only"
        return text


class RelativeDegreeError(ValueError):
    """A task row whose set has relative degree other than 1: its CBF/PT-CLF row cannot act.

    Attributes
    ----------
    label : str
        The task's label (its conjunct).
    result : RelativeDegree
    """

    def __init__(self, label: str, result: RelativeDegree) -> None:
        what = (
            f"its set has relative degree {result.degree}"
            if result.degree is not None
            else f"no input reaches its set within {MAX_ORDER} derivatives"
        )
        how = "symbolically" if result.method == "symbolic" else "on sampled states"
        super().__init__(
            f"task {label!r}: {what} with respect to the model (found {how}): L_g h = 0, so dh/dt does not "
            "depend on the input and its CBF/PT-CLF row cannot act; write the set on a point the inputs move "
            "directly (a look-ahead point, or the velocity of a double integrator) - high-order rows are not "
            "supported yet"
        )
        self.label = label
        self.result = result


def sample_states(region: Set, n: int, count: int = 64, seed: int = 0, around: ArrayLike | None = None) -> NDArray:
    """States to test ``L_g h`` on: the set's bounding box widened, else around ``around``, else a normal cloud.

    Random states, so that the measure-zero places where ``L_g h`` vanishes for
    a set of relative degree 1 (a ball's centre) are not what is sampled.
    """
    rng = np.random.default_rng(seed)
    box = region.bounding_box()
    if box is not None and np.all(np.isfinite(box[0])) and np.all(np.isfinite(box[1])):
        lower, upper = (np.asarray(b, dtype=float) for b in box)
        half = 0.75 * (upper - lower) + 1.0
        centre = 0.5 * (lower + upper)
        return centre + rng.uniform(-1.0, 1.0, size=(count, n)) * half
    if around is not None:
        points = np.atleast_2d(np.asarray(around, dtype=float))
        picks = points[rng.integers(0, points.shape[0], size=count)]
        return picks + rng.normal(scale=2.0, size=(count, n))
    return rng.normal(scale=3.0, size=(count, n))


def relative_degree(region: Set, system: ControlAffine, states: ArrayLike | None = None) -> RelativeDegree:
    """The relative degree of ``region``'s ``h`` with respect to ``system`` (module docstring).

    Symbolic when the set and the model have symbolic forms
    ([`stlqp.core.symbolic`][stlqp.core.symbolic]); otherwise sampled at
    ``states`` (default: [`sample_states`][stlqp.control.reldeg.sample_states]).
    """
    from stlqp.core.symbolic import NotSymbolic, lie_relative_degree, symbolic_model

    model = symbolic_model(system)
    if model is not None:
        try:
            probes = sample_states(region, system.state_dim, count=12, seed=1).tolist()
            degree, inputs = lie_relative_degree(region, *model, max_order=MAX_ORDER, points=probes)
        except (NotSymbolic, RecursionError, ArithmeticError, TypeError, ValueError):
            pass  # no symbolic form, or one SymPy cannot decide: sampled below
        else:
            return RelativeDegree(degree, inputs, "symbolic")
    X = sample_states(region, system.state_dim) if states is None else np.atleast_2d(np.asarray(states, dtype=float))
    return sampled_relative_degree(region, system, X)


def _lie(region: Set, system: ControlAffine, x: list[float]) -> tuple[float, float, list[float]]:
    """``h``, ``L_f h`` and ``L_g h`` at one state, with the row kernel's formulas."""
    h, grad = region.value_and_gradient_list(x)
    f, g = system.field_floats(x)
    lf = math.fsum(a * b for a, b in zip(grad, f))
    lg = [math.fsum(grad[i] * g[i][c] for i in range(len(x))) for c in range(system.input_dim)]
    return h, lf, lg


def sampled_relative_degree(region: Set, system: ControlAffine, X: NDArray) -> RelativeDegree:
    """The relative degree found on the states ``X``: order 1 from ``L_g h``; order 2 from ``L_g L_f h`` by central differences of ``L_f h``."""
    m = system.input_dim
    seen1: set[int] = set()
    seen2: set[int] = set()
    steep = False  # dh/dx is not negligible at some sample: a zero L_g h there is evidence
    touched = False  # some term dh/dx_i g_ic is non-zero: g acts on a state h depends on
    with np.errstate(all="ignore"):
        for x in X.tolist():
            try:
                h, lf, lg = _lie(region, system, x)
                grad = region.value_and_gradient_list(x)[1]
            except (ArithmeticError, ValueError):
                continue
            steep = steep or max((abs(v) for v in grad if math.isfinite(v)), default=0.0) > 1e-6
            # zero relative to the size of the terms of dh/dx g (exact zeros where h ignores the driven states)
            _, g = system.field_floats(x)
            size = [math.fsum(abs(grad[i] * g[i][c]) for i in range(len(x))) for c in range(m)]
            seen1.update(c for c in range(m) if math.isfinite(lg[c]) and abs(lg[c]) > TOLERANCE * size[c])
            touched = touched or any(s != 0.0 for s in size)
            if seen1:
                continue
            grad_lf = _central_gradient(lambda y: _lie(region, system, y)[1], x)
            _, g = system.field_floats(x)
            for c in range(m):
                value = math.fsum(grad_lf[i] * g[i][c] for i in range(len(x)))
                if math.isfinite(value) and abs(value) > 1e-6 * (1.0 + abs(lf)):
                    seen2.add(c)
    if seen1:
        return RelativeDegree(1, tuple(sorted(seen1)), "sampled")
    if seen2:
        return RelativeDegree(2, tuple(sorted(seen2)), "sampled")
    # every term dh/dx_i g_ic exactly zero everywhere: the inputs never act on what h depends on
    return RelativeDegree(None, (), "sampled", conclusive=steep or not touched)


def _central_gradient(fn: Any, x: list[float]) -> list[float]:
    out = []
    for i in range(len(x)):
        step = 1e-5 * (1.0 + abs(x[i]))
        up, down = list(x), list(x)
        up[i] += step
        down[i] -= step
        out.append((fn(up) - fn(down)) / (2.0 * step))
    return out


def relative_degrees(phases: Sequence[Phase], system: ControlAffine) -> tuple[tuple[str, RelativeDegree], ...]:
    """Per task of ``phases`` (by its label, once), the relative degree of its set w.r.t. ``system``.

    Exact (SymPy) where the set and the model have symbolic forms, else sampled
    ([`relative_degree`][stlqp.control.reldeg.relative_degree]).
    """
    seen: dict[str, RelativeDegree] = {}
    for phase in phases:
        for task in phase.keep:
            seen.setdefault(task.label, relative_degree(task.region, system))
        for reach in phase.reach:
            seen.setdefault(reach.label, relative_degree(reach.target, system))
    return tuple(seen.items())


def check_rows(labels: Sequence[str], sets: Sequence[Set], system: ControlAffine) -> None:
    """Raise [`RelativeDegreeError`][stlqp.control.reldeg.RelativeDegreeError] for the first row whose set has relative degree other than 1.

    Sampled (cheap, every controller runs it); an exact answer is
    [`relative_degree`][stlqp.control.reldeg.relative_degree] (``stlqp check``).
    """
    for label, region in zip(labels, sets):
        result = sampled_relative_degree(region, system, sample_states(region, system.state_dim, count=16))
        if result.degree != 1 and result.conclusive:
            raise RelativeDegreeError(label, result)
