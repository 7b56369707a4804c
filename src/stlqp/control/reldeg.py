"""The relative degree of each task row's set with respect to the model.

A CBF or PT-CLF row constrains ``dh/dt = L_f h + L_g h u``; it can act only
where ``L_g h != 0``. The relative degree of ``h`` is the smallest ``r`` with
``L_g L_f^(r-1) h != 0`` (Isidori, *Nonlinear Control Systems*, 1995,
Sec. 4.1). A row on ``h`` acts only when ``r = 1``; a position set of a
double integrator has ``r = 2`` and gets the rows of
[`stlqp.control.highorder`][stlqp.control.highorder]. This module finds ``r``
symbolically (SymPy) when both the set and the model have a symbolic form
(built-in smooth sets, expression sets, linear and expression models), and
otherwise numerically on sampled states, and the inputs that act only at
second order through another input (a *mixed* relative degree);
[`Controller`][stlqp.control.controller.Controller] refuses a row of no
relative degree up to 2, or of a mixed one, instead of dropping it silently.
See ``docs/method.md`` (Relative degree).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from stlqp.core.dual import DualOps, tangent_of, value_of
from stlqp.core.kernel import FLOAT_OPS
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
        ``r``, or ``None`` when no input appears up to ``MAX_ORDER`` derivatives (2 when sampled).
    inputs : tuple of int
        The inputs that appear at order ``r`` (all of them for a well-defined
        relative degree; fewer for a *mixed* one, e.g. a unicycle's turn rate
        reaches its axle position only at order 2).
    method : str
        ``"symbolic"`` (exact, SymPy) or ``"sampled"`` (``L_g h`` on sampled states).
    conclusive : bool
        False when no input was seen but ``dh/dx`` itself vanished at every
        sampled state (the samples do not see the set): nothing is refused then.
    mixed : tuple of int
        Inputs absent at order ``r`` that act at order ``r + 1`` through another
        input's term ([`mixed_inputs`][stlqp.control.reldeg.mixed_inputs]): a *mixed* relative degree.
    """

    degree: int | None
    inputs: tuple[int, ...]
    method: str
    conclusive: bool = True
    mixed: tuple[int, ...] = ()

    def describe(self, input_names: Sequence[str] | None = None) -> str:
        """``relative degree 1 (symbolic)``, with the inputs when only some appear."""
        if not self.conclusive:
            return "undecided: h is flat at every sampled state (sampled)"
        if self.degree is None:
            return f"no input appears in the first {MAX_ORDER} time derivatives of h ({self.method})"
        text = f"relative degree {self.degree} ({self.method})"
        if input_names is not None and len(self.inputs) < len(input_names):
            text += ", inputs " + ", ".join(input_names[i] for i in self.inputs) + " only"
        if self.mixed:
            names = [input_names[i] if input_names is not None else f"u[{i}]" for i in self.mixed]
            text += f"; {', '.join(names)} at order {self.degree + 1} only (mixed)"
        return text


class RelativeDegreeError(ValueError):
    """A task row whose set has relative degree other than 1: its CBF/PT-CLF row cannot act.

    Attributes
    ----------
    label : str
        The task's label (its conjunct).
    result : RelativeDegree
    """

    def __init__(self, label: str, result: RelativeDegree, input_names: Sequence[str] | None = None) -> None:
        how = "symbolically" if result.method == "symbolic" else "on sampled states"
        searched = MAX_ORDER if result.method == "symbolic" else 2
        if result.degree is None:
            text = (
                f"task {label!r}: no input reaches its set within {searched} derivatives of h (found {how}), "
                "so no CBF/PT-CLF row on it can act; write the set on states the inputs move"
            )
        elif result.degree > 2:
            text = (
                f"task {label!r}: its set has relative degree {result.degree} (found {how}); stlqp's rows handle "
                "relative degree 1 and 2: write the set on a state of lower order (a velocity, a look-ahead point)"
            )
        else:
            names = [input_names[i] if input_names is not None else f"u[{i}]" for i in result.mixed]
            text = (
                f"task {label!r}: input {', '.join(names)} reaches its set only at order {result.degree + 1}, "
                f"through another input (mixed relative degree, found {how}), so its rows would never use it; "
                'control a look-ahead point: controller.look_ahead = {distance = 0.2, position = ["px", "py"], '
                'heading = "th"} with your state names (docs/method.md, Mixed relative degree)'
            )
        super().__init__(text)
        self.label = label
        self.result = result


def sample_states(region: Set, n: int, count: int = 64, seed: int = 0, around: ArrayLike | None = None) -> NDArray:
    """States to test ``L_g h`` on: the set's bounding box widened, else around ``around``, else a normal cloud.

    Random states, so that the measure-zero places where ``L_g h`` vanishes for
    a set of relative degree 1 (a ball's centre) are not what is sampled.
    """
    rng = np.random.default_rng(seed)
    box = region.sampling_box()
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
            mixed: tuple[int, ...] = ()
            if degree is not None and len(inputs) < system.input_dim:
                X = sample_states(region, system.state_dim, count=16, seed=2)
                mixed = mixed_inputs(region, system, X, inputs)
            return RelativeDegree(degree, inputs, "symbolic", mixed=mixed)
    X = sample_states(region, system.state_dim) if states is None else np.atleast_2d(np.asarray(states, dtype=float))
    return sampled_relative_degree(region, system, X)


def _lie(region: Set, system: ControlAffine, x: list[float], order: int) -> Any:
    """The row kernel's values of ``region`` at one state, to ``order`` ([`lie_values`][stlqp.control.rows.lie_values])."""
    from stlqp.control.rows import lie_values

    return lie_values(FLOAT_OPS, [region], system, x, [order])


def sampled_relative_degree(region: Set, system: ControlAffine, X: NDArray) -> RelativeDegree:
    """The relative degree found on the states ``X``: order 1 from ``L_g h``, order 2 from ``L_g L_f h``.

    An input counts as present at a sample when its entry is larger than
    ``TOLERANCE`` times the size of the entry's terms.
    Inputs absent at order 1 but present at order 2 are recorded as ``mixed``.
    """
    m = system.input_dim
    seen1: set[int] = set()
    seen2: set[int] = set()
    steep = False  # dh/dx is not negligible at some sample: a zero L_g h there is evidence
    touched = False  # some term dh/dx_i g_ic is non-zero: g acts on a state h depends on
    evaluated = []  # the samples where the kernel's values exist
    with np.errstate(all="ignore"):
        for x in X.tolist():
            try:
                values = _lie(region, system, x, 1)
            except (ArithmeticError, ValueError):
                continue
            evaluated.append(x)
            grad, lg = values.gradients[0], values.lg[0]
            g = values.g if values.g is not None else np.eye(len(x)).tolist()
            steep = steep or max((abs(v) for v in grad if math.isfinite(v)), default=0.0) > 1e-6
            # zero relative to the size of the terms of dh/dx g (exact zeros where h ignores the driven states)
            size = [math.fsum(abs(grad[i] * g[i][c]) for i in range(len(x))) for c in range(m)]
            seen1.update(c for c in range(m) if math.isfinite(lg[c]) and abs(lg[c]) > TOLERANCE * size[c])
            touched = touched or any(s != 0.0 for s in size)
        if seen1:
            return RelativeDegree(
                1, tuple(sorted(seen1)), "sampled", mixed=mixed_inputs(region, system, X, sorted(seen1))
            )
        for x in evaluated:
            try:
                values = _lie(region, system, x, 2)
            except (ArithmeticError, ValueError):
                continue
            lglf = values.lglf[0]
            scale = 1.0 + abs(values.lf[0])
            seen2.update(c for c in range(m) if math.isfinite(lglf[c]) and abs(lglf[c]) > 1e-6 * scale)
    if seen2:
        return RelativeDegree(2, tuple(sorted(seen2)), "sampled")
    # every term dh/dx_i g_ic exactly zero everywhere: the inputs never act on what h depends on
    return RelativeDegree(None, (), "sampled", conclusive=bool(evaluated) and (steep or not touched))


def mixed_inputs(region: Set, system: ControlAffine, X: NDArray, present: Sequence[int]) -> tuple[int, ...]:
    """Inputs absent from ``L_g h`` that act through the Lie derivative of another input's term.

    An input ``c`` with ``L_{g_c} h = 0`` but ``L_{g_c} L_{g_j} h != 0`` for an
    input ``j`` that does appear (a unicycle's turn rate ``w``, which turns the
    heading along which its speed ``v`` moves the axle) reaches ``h`` only at
    second order: the rows on ``h`` never use it. Sampled at the states ``X``
    with dual numbers ([`stlqp.core.dual`][stlqp.core.dual]).
    """
    n, m = system.state_dim, system.input_dim
    absent = [c for c in range(m) if c not in present]
    found: set[int] = set()
    if not absent:
        return ()
    dual = DualOps(FLOAT_OPS, n)
    with np.errstate(all="ignore"):
        for x in X[:16].tolist():
            try:
                xd = dual.variables(x)
                gradient = region.formula(dual, xd)[1]
                _, gd = system.vector_field(dual, xd)
            except (ArithmeticError, ValueError, TypeError):
                continue
            if gd is None:
                return ()
            g = [[value_of(v) for v in row] for row in gd]
            for j in present:
                slope = tangent_of(dual.dot(gradient, [row[j] for row in gd]), n)  # d(L_{g_j} h)/dx
                for c in absent:
                    term = math.fsum(slope[i] * g[i][c] for i in range(n))
                    if math.isfinite(term) and abs(term) > 1e-6:
                        found.add(c)
    return tuple(sorted(found))


def relative_degrees(phases: Sequence[Phase], system: ControlAffine) -> tuple[tuple[str, RelativeDegree], ...]:
    """Per task of ``phases`` (by its label, once), the relative degree of its set w.r.t. ``system``.

    Exact (SymPy) where the set and the model have symbolic forms, else sampled
    ([`relative_degree`][stlqp.control.reldeg.relative_degree]).
    """
    seen: dict[str, RelativeDegree] = {}
    for phase in phases:
        for label, region in [(t.label, t.region) for t in phase.keep] + [(t.label, t.target) for t in phase.reach]:
            if label not in seen:  # once per task (setdefault would compute it again for every phase)
                seen[label] = relative_degree(region, system)
    return tuple(seen.items())


def check_rows(
    labels: Sequence[str], sets: Sequence[Set], system: ControlAffine, input_names: Sequence[str] | None = None
) -> tuple[int, ...]:
    """The relative degree (1 or 2) of each row's set; [`RelativeDegreeError`][stlqp.control.reldeg.RelativeDegreeError] for a row no rows can serve.

    Refused: no input within two derivatives, or a mixed relative degree
    ([`mixed_inputs`][stlqp.control.reldeg.mixed_inputs]). A set whose samples
    are all flat (undecided) is taken as degree 1. Sampled (cheap, every
    controller runs it); an exact answer is
    [`relative_degree`][stlqp.control.reldeg.relative_degree] (``stlqp check``).
    """
    orders = []
    for label, region in zip(labels, sets):
        result = sampled_relative_degree(region, system, sample_states(region, system.state_dim, count=16))
        if not result.conclusive:
            orders.append(1)
            continue
        if result.degree is None or result.degree > 2 or result.mixed:
            raise RelativeDegreeError(label, result, input_names)
        orders.append(result.degree)
    return tuple(orders)
