"""The relative degree of each task row's set with respect to the model.

A CBF or PT-CLF row constrains ``dh/dt = L_f h + L_g h u``; it can act only
where ``L_g h != 0``. The relative degree of ``h`` is the smallest ``r`` with
``L_g L_f^(r-1) h != 0`` (Isidori, *Nonlinear Control Systems*, 1995,
Sec. 4.1). A row on ``h`` acts only when ``r = 1``; a position set of a
double integrator has ``r = 2`` and gets the rows of
[`stlqp.control.highorder`][stlqp.control.highorder]. This module finds ``r``
from sampled states evaluated at once on arrays when each input visibly acts
there (``r = 1``, proved by that witness), else symbolically (SymPy) when
both the set and the model have a symbolic form (built-in smooth sets,
expression sets, linear and expression models), and otherwise numerically
on sampled states, and the inputs that act only at
second order through another input (a *mixed* relative degree);
[`Controller`][stlqp.control.controller.Controller] refuses a row of no
relative degree up to 2, or of a mixed one, instead of dropping it silently.
See ``docs/method.md`` (Relative degree).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from stlqp.core.dual import DualOps, tangent_of, value_of
from stlqp.core.kernel import ARRAY_OPS
from stlqp.data.phases import Phase
from stlqp.models.dynamics import ControlAffine
from stlqp.sets.base import Set
from stlqp.sets.batch import CHUNK, BallChains, ball_chains
from stlqp.sets.dependencies import set_dependencies

__all__ = [
    "RelativeDegree",
    "RelativeDegreeError",
    "relative_degree",
    "witnessed_relative_degree",
    "witnessed_first_order",
    "sampled_relative_degree",
    "mixed_inputs",
    "sample_states",
    "stacked_samples",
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
        ``"symbolic"`` (exact, SymPy), ``"witnessed"`` (exact: relative degree 1 with every input,
        shown by sampled states where each ``L_{g_c} h`` is clearly non-zero, or for a linear model the
        inputs absent by structure and the others seen, at order 1 or 2,
        [`witnessed_relative_degree`][stlqp.control.reldeg.witnessed_relative_degree]) or
        ``"sampled"`` (``L_g h`` on sampled states).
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


def relative_degree(
    region: Set, system: ControlAffine, states: ArrayLike | None = None, *, witness: bool = True
) -> RelativeDegree:
    """The relative degree of ``region``'s ``h`` with respect to ``system`` (module docstring).

    First on sampled states at once: when each input visibly acts on ``h``
    there, relative degree 1 is proved ("witnessed"). Otherwise symbolic when the set and the model
    have symbolic forms ([`stlqp.core.symbolic`][stlqp.core.symbolic]); otherwise sampled at
    ``states`` (default: [`sample_states`][stlqp.control.reldeg.sample_states]).
    ``witness=False`` skips the first test (the symbolic answer, for comparison).
    """
    from stlqp.core.symbolic import NotSymbolic, lie_relative_degree, symbolic_model

    probes = sample_states(region, system.state_dim, count=12, seed=1)
    witnessed = witnessed_relative_degree(region, system, probes) if witness else None
    if witnessed is not None:  # every input seen at order 1: exact, no SymPy needed
        return witnessed
    model = symbolic_model(system)
    if model is not None:
        try:
            degree, inputs = lie_relative_degree(region, *model, max_order=MAX_ORDER, points=probes.tolist())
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


def _columns(values: Sequence[Any], count: int) -> NDArray[np.float64]:
    """The kernel's values of a batch (arrays or constant floats) as one array of shape ``(count, len(values))``."""
    if not values:
        return np.zeros((count, 0))
    return np.stack([np.broadcast_to(np.asarray(v, dtype=float), (count,)) for v in values], axis=-1)


@dataclass(frozen=True)
class _Samples:
    """The row kernel's values of one set at sampled states, on arrays (one row per state).

    Attributes
    ----------
    states : ndarray, shape (N, n)
        The states where every value below is finite (the others are dropped).
    lf, lg : ndarray, shape (N,) and (N, m)
        ``L_f h`` and ``L_g h``.
    size : ndarray, shape (N, m)
        ``sum_i |dh/dx_i g_ic|``, the size of the terms of ``L_g h``.
    steep : bool
        ``dh/dx`` is larger than 1e-6 at some state (a zero ``L_g h`` there is evidence).
    touched : bool
        Some term ``dh/dx_i g_ic`` is non-zero at some state.
    lglf : ndarray, shape (N, m), optional
        ``L_g L_f h`` (only when asked for order 2).
    grad : ndarray, shape (N, n), optional
        ``dh/dx``.
    """

    states: NDArray[np.float64]
    lf: NDArray[np.float64]
    lg: NDArray[np.float64]
    size: NDArray[np.float64]
    steep: bool
    touched: bool
    lglf: NDArray[np.float64] | None = None
    grad: NDArray[np.float64] | None = None


def _samples(region: Set, system: ControlAffine, X: NDArray, order: int) -> _Samples:
    """[`lie_values`][stlqp.control.rows.lie_values] of ``region`` at all the states ``X`` at once (``ARRAY_OPS``).

    A batch the kernel cannot evaluate (a user's function raising on some
    state) is evaluated state by state, dropping the states that raise.
    """
    from stlqp.control.rows import lie_values

    count, n = X.shape
    m = system.input_dim
    try:
        with np.errstate(all="ignore"):
            values = lie_values(ARRAY_OPS, [region], system, [X[:, i] for i in range(n)], [order])
    except (ArithmeticError, ValueError, TypeError):
        if count == 1:
            return _Samples(X[:0], np.zeros(0), np.zeros((0, m)), np.zeros((0, m)), False, False)
        parts = [_samples(region, system, X[k : k + 1], order) for k in range(count)]
        return _Samples(
            np.concatenate([p.states for p in parts]),
            np.concatenate([p.lf for p in parts]),
            np.concatenate([p.lg for p in parts]),
            np.concatenate([p.size for p in parts]),
            any(p.steep for p in parts),
            any(p.touched for p in parts),
            None if order < 2 else np.concatenate([p.lglf for p in parts if p.lglf is not None]),
        )
    h = _columns([values.h[0]], count)[:, 0]
    grad = _columns(values.gradients[0], count)
    lf = _columns([values.lf[0]], count)[:, 0]
    lg = _columns(values.lg[0], count)
    if values.g is None:
        G = np.broadcast_to(np.eye(n), (count, n, n))
    else:
        G = np.stack([_columns(row, count) for row in values.g], axis=1)  # (count, n, m)
    lglf = None if order < 2 else _columns(values.lglf[0] or [0.0] * m, count)
    with np.errstate(all="ignore"):
        terms = np.abs(grad[:, :, None] * G)  # |dh/dx_i g_ic|
        size = terms.sum(axis=1)
        finite = np.isfinite(h) & np.isfinite(grad).all(axis=1) & np.isfinite(G).all(axis=(1, 2))
        if lglf is not None:
            finite &= np.isfinite(lf)
    steep = bool(np.any(np.abs(np.where(np.isfinite(grad), grad, 0.0)).max(axis=1, initial=0.0) > 1e-6))
    return _Samples(
        X[finite],
        lf[finite],
        lg[finite],
        size[finite],
        steep,
        bool(np.any(size[finite] != 0.0)),
        None if lglf is None else lglf[finite],
        grad[finite],
    )


def _present(entries: NDArray[np.float64], size: NDArray[np.float64], tolerance: float) -> set[int]:
    """The inputs ``c`` with ``|entries[:, c]| > tolerance * size[:, c]`` at some state (finite entries only)."""
    with np.errstate(invalid="ignore"):
        seen = np.isfinite(entries) & (np.abs(entries) > tolerance * size)
    return {int(c) for c in np.flatnonzero(seen.any(axis=0))}


def sampled_relative_degree(region: Set, system: ControlAffine, X: NDArray) -> RelativeDegree:
    """The relative degree found on the states ``X``: order 1 from ``L_g h``, order 2 from ``L_g L_f h``.

    An input counts as present at a sample when its entry is larger than
    ``TOLERANCE`` times the size of the entry's terms. All states are
    evaluated at once on arrays (the kernel's ``ARRAY_OPS``); states where a
    value is not finite are left out.
    Inputs absent at order 1 but present at order 2 are recorded as ``mixed``.
    """
    X = np.atleast_2d(np.asarray(X, dtype=float))
    first = _samples(region, system, X, 1)
    seen1 = _present(first.lg, first.size, TOLERANCE)
    if seen1:
        return RelativeDegree(1, tuple(sorted(seen1)), "sampled", mixed=mixed_inputs(region, system, X, sorted(seen1)))
    seen2: set[int] = set()
    if first.states.shape[0]:
        second = _samples(region, system, first.states, 2)
        if second.lglf is not None:
            scale = 1.0 + np.abs(second.lf)[:, None]
            seen2 = _present(second.lglf, np.broadcast_to(scale, second.lglf.shape), 1e-6)
    if seen2:
        return RelativeDegree(2, tuple(sorted(seen2)), "sampled")
    # every term dh/dx_i g_ic exactly zero everywhere: the inputs never act on what h depends on
    evaluated = first.states.shape[0] > 0
    return RelativeDegree(None, (), "sampled", conclusive=evaluated and (first.steep or not first.touched))


def witnessed_relative_degree(region: Set, system: ControlAffine, X: NDArray) -> RelativeDegree | None:
    """Relative degree 1 when sampled states show the inputs in ``L_g h`` and the others are absent by structure, else ``None``.

    A state where ``|L_{g_c} h|`` exceeds ``1e-6`` times the size of its
    terms proves ``L_{g_c} h`` is not identically zero (the same evidence the
    symbolic test takes, a non-zero value at a probe state): with every input
    seen, the relative degree is 1 with all inputs and nothing is mixed, the
    answer SymPy would give, found without it. For a linear model, an input
    not seen whose column of ``B`` is zero on every coordinate ``h`` depends
    on (a set on some coordinates, a separation) is absent exactly; the
    answer is then relative degree 1 with the inputs seen (mixed inputs sampled,
    as after the symbolic test). For a linear model whose inputs act on none of those coordinates,
    relative degree 2 by the same kind of evidence (``_linear_second_order``).
    """
    X = np.atleast_2d(np.asarray(X, dtype=float))
    first = _samples(region, system, X, 1)
    seen = _present(first.lg, first.size, 1e-6)
    if len(seen) == system.input_dim:
        return RelativeDegree(1, tuple(range(system.input_dim)), "witnessed")
    if system.linear is None:
        return None
    if not seen:
        return _linear_second_order(region, system, first)
    # a linear model: an input whose column of B is zero on every coordinate h depends on has
    # L_{g_c} h = 0 exactly (a team's robot never moves another robot's goal)
    B = system.linear[1]
    depends = list(set_dependencies(region, system.state_dim))
    absent = [c for c in range(system.input_dim) if not np.any(B[depends, c])]
    if len(seen) + len(absent) != system.input_dim or set(seen) & set(absent):
        return None
    inputs = tuple(sorted(seen))
    return RelativeDegree(1, inputs, "witnessed", mixed=mixed_inputs(region, system, X, inputs))


def witnessed_first_order(regions: Sequence[Set], system: ControlAffine, count: int, seed: int) -> list[bool]:
    """Per set, True when [`witnessed_relative_degree`][stlqp.control.reldeg.witnessed_relative_degree] at
    ``sample_states(region, n, count, seed)`` is relative degree 1 with every input; False when not, or
    not decided here (the caller then runs the test of that set).

    The balls under a chain of complements and tightenings (a field of obstacles) are evaluated together
    ([`BallChains`][stlqp.sets.batch.BallChains]): their sample states are those of
    [`sample_states`][stlqp.control.reldeg.sample_states] (the same random draws, scaled and shifted by the
    same operations per set), and ``L_g h``, the size of its terms and the finite states are computed
    elementwise by the same operations as the test of one set, so the inputs seen are the same and a
    True here is that test's answer (tests/test_reldeg.py compares). Other sets are False.
    """
    n, m = system.state_dim, system.input_dim
    out = [False] * len(regions)
    groups, _ = ball_chains(regions, n)
    U = np.random.default_rng(seed).uniform(-1.0, 1.0, size=(count, n))  # sample_states' draws
    size = max(1, CHUNK // (count * max(n * m, 1)))  # members per block
    for group in groups:
        for block, X in stacked_samples([regions[k] for k in group], n, U, size):
            seen = _seen_first_order(BallChains([regions[group[k]] for k in block], count), system, X)
            if seen is None:
                continue
            every: list[bool] = np.all(np.any(seen.reshape(len(block), count, m), axis=1), axis=1).tolist()
            for k, proved in zip(block, every):
                out[group[k]] = bool(proved)
    return out


def stacked_samples(regions: Sequence[Set], n: int, draws: NDArray, size: int) -> list[tuple[list[int], NDArray]]:
    """[`sample_states`][stlqp.control.reldeg.sample_states] of many sets at once, by blocks of ``size`` sets.

    ``draws`` is ``np.random.default_rng(seed).uniform(-1, 1, size=(count, n))``, the draws
    ``sample_states(region, n, count, seed)`` scales and shifts into a set's widened box; the sets with a
    finite box are taken, each block as ``(positions in regions, states)`` with the states of its sets one
    after the other, ``count`` each, equal to their ``sample_states`` (the same operations per element).
    """
    finite = []
    for k, region in enumerate(regions):
        box = region.sampling_box()
        if box is not None and np.all(np.isfinite(box[0])) and np.all(np.isfinite(box[1])):
            finite.append((k, np.asarray(box[0], dtype=float), np.asarray(box[1], dtype=float)))
    out = []
    for i in range(0, len(finite), size):
        block = finite[i : i + size]
        lower = np.array([b[1] for b in block]).reshape(len(block), n)
        upper = np.array([b[2] for b in block]).reshape(len(block), n)
        half = 0.75 * (upper - lower) + 1.0
        centre = 0.5 * (lower + upper)
        out.append(([b[0] for b in block], (centre[:, None, :] + draws[None, :, :] * half[:, None, :]).reshape(-1, n)))
    return out


def _seen_first_order(family: BallChains, system: ControlAffine, X: NDArray) -> NDArray[np.bool_] | None:
    """Per state of ``X`` and input ``c``: the state's values are finite and ``|L_{g_c} h| > 1e-6`` times
    the size of its terms, as ``_samples`` and ``_present`` find it for one set (``None``: the kernel raised)."""
    count, n = X.shape
    from stlqp.control.rows import lie_values

    try:
        with np.errstate(all="ignore"):
            values = lie_values(ARRAY_OPS, [family], system, [X[:, i] for i in range(n)], [1])  # type: ignore[list-item]  # a family evaluates as its members
    except (ArithmeticError, ValueError, TypeError):
        return None
    h = _columns([values.h[0]], count)[:, 0]
    grad = _columns(values.gradients[0], count)
    lg = _columns(values.lg[0], count)
    if values.g is None:
        G = np.broadcast_to(np.eye(n), (count, n, n))
    else:
        G = np.stack([_columns(row, count) for row in values.g], axis=1)  # (count, n, m)
    with np.errstate(all="ignore"):
        size = np.abs(grad[:, :, None] * G).sum(axis=1)
        finite = np.isfinite(h) & np.isfinite(grad).all(axis=1) & np.isfinite(G).all(axis=(1, 2))
        return finite[:, None] & np.isfinite(lg) & (np.abs(lg) > 1e-6 * size)


def _linear_second_order(region: Set, system: ControlAffine, first: _Samples) -> RelativeDegree | None:
    """Relative degree 2 of a linear model ``x' = A x + B u`` by structure and witness, else ``None``.

    With ``D`` the coordinates ``h`` depends on by its structure and ``B[D] = 0``, ``L_g h = dh/dx B = 0``
    exactly. Then ``L_f h = sum_{i in D} dh/dx_i (A x)_i`` and, for an input ``c``, every ``j`` with
    ``B_jc != 0`` lies outside ``D``, where ``d^2 h / dx_j dx_i = 0``: ``L_{g_c} L_f h = dh/dx (A B)_c``
    exactly (Isidori 1995, Sec. 4.1, for the Lie derivatives). An input with ``(A B)[D, c] = 0`` is absent at
    order 2 exactly; one whose ``dh/dx (A B)_c`` is clearly non-zero at a sampled state is present (the
    witness of [`witnessed_relative_degree`][stlqp.control.reldeg.witnessed_relative_degree]). When every
    input is one or the other and some is present, the answer is relative degree 2 with those inputs, the
    one SymPy gives (nothing is mixed: ``L_{g_j} h = 0`` for every ``j``), found without SymPy or second
    derivatives; otherwise ``None`` (the symbolic or sampled test decides).
    """
    if first.grad is None or not first.states.shape[0]:
        return None
    A, B = system.linear  # type: ignore[misc]  # the caller checked that the model is linear
    depends = list(set_dependencies(region, system.state_dim))
    if np.any(B[depends]):
        return None
    AB = A @ B
    absent = {c for c in range(system.input_dim) if not np.any(AB[depends, c])}
    with np.errstate(all="ignore"):
        terms = first.grad @ AB
        size = np.abs(first.grad) @ np.abs(AB)
    seen = _present(terms, size, 1e-6)
    if not seen or seen & absent or len(seen) + len(absent) != system.input_dim:
        return None
    return RelativeDegree(2, tuple(sorted(seen)), "witnessed")


def mixed_inputs(region: Set, system: ControlAffine, X: NDArray, present: Sequence[int]) -> tuple[int, ...]:
    """Inputs absent from ``L_g h`` that act through the Lie derivative of another input's term.

    An input ``c`` with ``L_{g_c} h = 0`` but ``L_{g_c} L_{g_j} h != 0`` for an
    input ``j`` that does appear (a unicycle's turn rate ``w``, which turns the
    heading along which its speed ``v`` moves the axle) reaches ``h`` only at
    second order: the rows on ``h`` never use it. Sampled at the first 16
    states of ``X`` at once, with dual numbers over arrays ([`stlqp.core.dual`][stlqp.core.dual]).
    """
    n, m = system.state_dim, system.input_dim
    absent = [c for c in range(m) if c not in present]
    if not absent:
        return ()
    X = np.atleast_2d(np.asarray(X, dtype=float))[:16]
    count = X.shape[0]
    dual = DualOps(ARRAY_OPS, n)
    with np.errstate(all="ignore"):
        try:
            xd = dual.variables([X[:, i] for i in range(n)])
            gradient = region.formula(dual, xd)[1]
            _, gd = system.vector_field(dual, xd)
        except (ArithmeticError, ValueError, TypeError):  # some state raises: each on its own, those that do not
            if count == 1:
                return ()
            return tuple(sorted({c for k in range(count) for c in mixed_inputs(region, system, X[k : k + 1], present)}))
        if gd is None:
            return ()
        G = np.stack([_columns([value_of(v) for v in row], count) for row in gd], axis=1)  # (count, n, m)
        found: set[int] = set()
        for j in present:
            slope = _columns(tangent_of(dual.dot(gradient, [row[j] for row in gd]), n), count)  # d(L_{g_j} h)/dx
            terms = np.einsum("ki,kic->kc", slope, G[:, :, absent])
            hit = np.isfinite(terms) & (np.abs(terms) > 1e-6)
            found.update(absent[int(c)] for c in np.flatnonzero(hit.any(axis=0)))
    return tuple(sorted(found))


def relative_degrees(phases: Sequence[Phase], system: ControlAffine) -> tuple[tuple[str, RelativeDegree], ...]:
    """Per task of ``phases`` (by its label, once), the relative degree of its set w.r.t. ``system``.

    Exact (SymPy) where the set and the model have symbolic forms, else sampled
    ([`relative_degree`][stlqp.control.reldeg.relative_degree]).
    """
    tasks: dict[str, Set] = {}
    for phase in phases:
        for label, region in [(t.label, t.region) for t in phase.keep] + [(t.label, t.target) for t in phase.reach]:
            tasks.setdefault(label, region)  # once per task
    # relative_degree's first test, on its probes (12 states, seed 1), for the sets evaluated together
    proved = witnessed_first_order(list(tasks.values()), system, 12, 1)
    every = RelativeDegree(1, tuple(range(system.input_dim)), "witnessed")
    return tuple(
        (label, every if first else relative_degree(region, system))
        for (label, region), first in zip(tasks.items(), proved)
    )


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
    proved = witnessed_first_order(sets, system, 16, 0)  # the witness below for the sets evaluated together
    for label, region, first in zip(labels, sets, proved):
        if first:  # relative degree 1 with every input, witnessed: conclusive, nothing mixed
            orders.append(1)
            continue
        X = sample_states(region, system.state_dim, count=16)
        # the exact witness first (cheap: first derivatives only), the second-order samples when it cannot tell
        result = witnessed_relative_degree(region, system, X) or sampled_relative_degree(region, system, X)
        if not result.conclusive:
            orders.append(1)
            continue
        if result.degree is None or result.degree > 2 or result.mixed:
            raise RelativeDegreeError(label, result, input_names)
        orders.append(result.degree)
    return tuple(orders)
