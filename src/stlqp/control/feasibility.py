"""Before any simulation: what the input limits allow, the reach time, holdability, the high-order starts.

A reach task "be in S by T" cannot be met from ``x0`` if every admissible
input needs longer. For a linear model ``x' = A x + B u`` and a set ``S`` of
some coordinates ``p`` (all of them, or those of ``on = [...]``), with a
distance-like ``h`` (``h(x0) <= dist(p0, S)``, docs/method.md, Conventions),
the state must travel ``|p(t) - p0| >= h(x0)``: with ``p' = S B u`` (``S A = 0``)
``t >= h(x0) / v_max``, ``v_max = max_{u in U} |S B u|``; with ``p'' = S A B u``
(``S B = 0``, ``S A A = 0``: a double integrator's position)
``t >= (sqrt(|p'(0)|^2 + 2 a_max h(x0)) - |p'(0)|) / a_max``, the maxima over
the vertices of ``U`` ([`reach_time_bound`][stlqp.control.feasibility.reach_time_bound];
other models: no bound). A keep set's rows must be satisfiable by an admissible
input where the state can be: [`holdability`][stlqp.control.feasibility.holdability]
samples each set (its high-order safe set at relative degree 2) and tests the
formulation's own QP there ([`KeepRowsQP`][stlqp.control.feasibility.KeepRowsQP]);
[`high_order_starts`][stlqp.control.feasibility.high_order_starts] tests each start
against the high-order safe sets. ``stlqp check`` prints all of it and
``stlqp run`` refuses what fails (docs/method.md, Before any simulation).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from stlqp.control import formulations
from stlqp.control.controller import Controller, PhasePlan
from stlqp.control.highorder import HighOrderGains, first_gain_for_starts
from stlqp.control.options import ControllerOptions
from stlqp.control.qp import INF, InputPolytope, QPLayout
from stlqp.control.reldeg import sample_states, stacked_samples
from stlqp.control.rows import TaskValues, high_order_row, lie_values
from stlqp.core.kernel import ARRAY_OPS, FLOAT_OPS
from stlqp.models.disturbance import robust_term
from stlqp.models.dynamics import ControlAffine
from stlqp.sets.base import Set, Tightened
from stlqp.sets.batch import CHUNK, BallChains, ball_chains
from stlqp.sets.composed import OnCoordinates

__all__ = [
    "ReachTimeBound",
    "reach_time_bound",
    "polytope_vertices",
    "box_bounds",
    "box_minimum",
    "set_coordinates",
    "StartInHighOrderSet",
    "HoldSample",
    "KeepRowsQP",
    "holdability",
    "high_order_starts",
]


@dataclass(frozen=True)
class ReachTimeBound:
    """A certified lower bound on the time to reach a set from a start.

    Attributes
    ----------
    distance : float
        ``h(x0)``, a lower bound on the distance from the start to the set (0 inside).
    rate : float
        ``v_max`` (order 1) or ``a_max`` (order 2).
    order : int
        1: the input drives the set's coordinates; 2: their second derivative.
    initial_speed : float
        ``|p'(0)|`` (order 2; 0 for order 1).
    time : float
        The bound.
    """

    distance: float
    rate: float
    order: int
    initial_speed: float
    time: float

    def describe(self, label: str) -> str:
        """``x0 is 9.6 from 'goal'; at the largest admissible speed 1.41 that takes at least 6.8 s``."""
        if self.distance <= 0.0:
            return f"x0 is in '{label}'"
        if self.order == 1:
            how = f"at the largest admissible speed {self.rate:.3g}"
        else:
            how = (
                f"from speed {self.initial_speed:.3g} at the largest admissible acceleration {self.rate:.3g}"
                if self.initial_speed
                else f"from rest at the largest admissible acceleration {self.rate:.3g}"
            )
        return f"x0 is {self.distance:.3g} from '{label}'; {how} that takes at least {self.time:.3g} s"


#: Beyond this many candidate vertices (``m``-subsets of the rows) a polytope's vertices are not enumerated.
MAX_VERTEX_CANDIDATES = 50_000


def box_bounds(limits: InputPolytope) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
    """``(lower, upper)`` when ``{u | A u <= b}`` is a bounded box (each row bounds one input), else ``None``."""
    return limits.box_bounds()


def box_minimum(box: tuple[NDArray[np.float64], NDArray[np.float64]], a: NDArray[np.float64]) -> NDArray[np.float64]:
    """``min over u in the box of a . u = sum_i min(a_i lower_i, a_i upper_i)`` (the support function of a box)
    for ``a`` of shape ``(m,)`` or ``(m, N)``."""
    lower, upper = box
    shape = (-1,) + (1,) * (np.ndim(a) - 1)
    return np.minimum(a * lower.reshape(shape), a * upper.reshape(shape)).sum(axis=0)


def _box_vertices(lower: NDArray[np.float64], upper: NDArray[np.float64]) -> NDArray[np.float64]:
    """The corners of a box: ``2^k`` for ``k`` coordinates with ``upper > lower``."""
    free = np.flatnonzero(upper > lower)
    corners = np.array(list(itertools.product((0.0, 1.0), repeat=free.size)), dtype=float).reshape(-1, free.size)
    out = np.tile(lower, (corners.shape[0], 1))
    out[:, free] = lower[free] + corners * (upper[free] - lower[free])
    return out


def polytope_vertices(limits: InputPolytope, columns: Sequence[int] | None = None) -> NDArray[np.float64] | None:
    """The vertices of ``{u | A u <= b}`` (``None`` when unbounded, without limits, or too many to list).

    Every vertex is a solution of ``m`` active rows; the candidates are all
    ``m``-subsets of the rows (at most `MAX_VERTEX_CANDIDATES`), kept when
    they satisfy every row. A box's are its corners; with ``columns``, only
    those inputs vary (the others at their lower bound): what a function of
    those inputs alone needs (a team's robot, whose goal sees its own inputs).
    """
    box = box_bounds(limits)
    if box is not None:
        lower, upper = box[0].copy(), box[1].copy()
        if columns is not None:
            fixed = np.setdiff1d(np.arange(limits.input_dim), np.asarray(columns, dtype=int))
            upper[fixed] = lower[fixed]
        if int(np.count_nonzero(upper > lower)) > 16:
            return None
        return _box_vertices(lower, upper)
    A, b = limits.A, limits.b
    m = limits.input_dim
    if A.shape[0] < m + 1 or math.comb(A.shape[0], m) > MAX_VERTEX_CANDIDATES:
        return None
    points = []
    for rows in itertools.combinations(range(A.shape[0]), m):
        M = A[list(rows)]
        if abs(np.linalg.det(M)) < 1e-12:
            continue
        u = np.linalg.solve(M, b[list(rows)])
        if np.all(A @ u <= b + 1e-9 * (1.0 + np.abs(b))):
            points.append(u)
    if not points:
        return None
    from scipy.optimize import linprog  # here: SciPy's optimiser costs a second to import

    for i in range(m):  # bounded iff every coordinate is bounded both ways
        for sign in (1.0, -1.0):
            c = np.zeros(m)
            c[i] = -sign
            if linprog(c, A_ub=A, b_ub=b, bounds=(None, None), method="highs").status != 0:
                return None
    return np.unique(np.round(np.array(points), 12), axis=0)


def set_coordinates(region: Set, n: int) -> tuple[int, ...]:
    """The state coordinates ``region`` depends on: those of an ``OnCoordinates`` (through a tightening), else all."""
    if isinstance(region, Tightened):
        return set_coordinates(region.base, n)
    if isinstance(region, OnCoordinates):
        return region.coordinates
    return tuple(range(n))


def reach_time_bound(goal: Set, system: ControlAffine, limits: InputPolytope, x0: ArrayLike) -> ReachTimeBound | None:
    """The certified lower bound of the module docstring on the time to reach ``goal`` from ``x0``, or ``None``.

    ``None`` when nothing is certified: a model that is not linear, a set that is
    not distance-like, unbounded inputs, or coordinates the model drives otherwise.
    """
    if system.linear is None or not goal.distance_like:
        return None
    x = np.asarray(x0, dtype=float).reshape(-1)
    h0 = float(goal.value(x))
    if not math.isfinite(h0):
        return None
    A, B = system.linear
    p = list(set_coordinates(goal, system.state_dim))
    SA, SB = A[p], B[p]
    if h0 <= 0.0:
        return ReachTimeBound(0.0, 0.0, 1, 0.0, 0.0)
    # |S B u| and |S A B u| depend only on the inputs with a non-zero column there
    acting = np.flatnonzero(np.any(SB != 0.0, axis=0) | np.any(SA @ B != 0.0, axis=0))
    vertices = polytope_vertices(limits, acting.tolist())
    if vertices is None:
        return None
    if not np.any(SA):  # p' = S B u
        v_max = float(max(np.linalg.norm(SB @ u) for u in vertices))
        return None if v_max <= 0.0 else ReachTimeBound(h0, v_max, 1, 0.0, h0 / v_max)
    if not np.any(SB) and not np.any(SA @ A):  # p'' = S A B u
        a_max = float(max(np.linalg.norm(SA @ B @ u) for u in vertices))
        if a_max <= 0.0:
            return None
        speed = float(np.linalg.norm(SA @ x))
        time = (math.sqrt(speed * speed + 2.0 * a_max * h0) - speed) / a_max
        return ReachTimeBound(h0, a_max, 2, speed, time)
    return None


@dataclass(frozen=True)
class StartInHighOrderSet:
    """A start against the high-order safe set of one keep row of relative degree 2.

    Attributes
    ----------
    label : str
    h, rate : float
        ``h`` and ``L_f h`` at the start; with the robust rows of a disturbance bound ``rate`` is
        ``L_f h + sigma1``, ``sigma1 >= |dh/dx|_* w_max`` ([`stlqp.control.highorder`][stlqp.control.highorder]).
    first_gain : float
        The ``lam1`` used.
    needed : float or None
        The least ``lam1`` (with a factor 1.25) that puts the start inside, ``None`` when none does.
    brakes : bool
        Some admissible input satisfies the row at the start (with ``needed`` when the start needs a larger
        gain); else the inputs cannot brake in time from it.
    robust : bool
        ``rate`` includes ``sigma1`` (the robust rows of a disturbance bound).
    """

    label: str
    h: float
    rate: float
    first_gain: float
    needed: float | None
    brakes: bool = True
    robust: bool = False

    @property
    def psi(self) -> float:
        """``psi1 = L_f h + lam1 h`` at the start."""
        return self.rate + self.first_gain * self.h

    @property
    def inside(self) -> bool:
        """``h <= 0`` and ``psi1 <= 0``."""
        return self.h <= 0.0 and self.psi <= 0.0

    @property
    def holds(self) -> bool:
        """Inside, and an admissible input keeps the row at the start (the check passes)."""
        return self.inside and self.brakes

    def describe(self) -> str:
        """One line for ``stlqp check`` and errors."""
        psi = self.psi
        rate = "L_f h + sigma1" if self.robust else "dh/dt"
        text = f"'{self.label}': {rate} + lam1 h = {self.rate:.3g} + {self.first_gain:g} * ({self.h:.3g}) = {psi:.3g}"
        if self.inside and self.brakes:
            return text + " <= 0"
        if self.inside:
            return text + (
                " <= 0, but no admissible input keeps the set from this start: it moves toward the boundary "
                "too fast to brake in time (a lower start speed, or larger input limits)"
            )
        if self.needed is None:
            return text + " > 0 and no gain helps (the start is on or outside the boundary, moving out)"
        if not self.brakes:
            return text + (
                f" > 0, and with the gain {self.needed:.3g} that would put it inside no admissible input keeps "
                "the set: the start moves out too fast to brake in time"
            )
        return text + f" > 0: set controller.hocbf_gain = {self.needed:.3g} or more"


@dataclass(frozen=True)
class HoldSample:
    """Sampled states of a keep task's (high-order) safe set that no admissible input holds.

    Attributes
    ----------
    label : str
    inside : int
        Sampled states inside ``{h <= 0} & {psi1 <= 0}``.
    unheld : int
        Of those, the states where no input within the limits satisfies the task's rows.
    example : tuple of float or None
        One such state (the one closest to the boundary ``psi1 = 0``).
    order : int
        The relative degree of the task's rows (1: the safe set is the set itself).
    """

    label: str
    inside: int
    unheld: int
    example: tuple[float, ...] | None
    order: int = 2

    def describe(self) -> str:
        """One line for ``stlqp check``."""
        where = "of its high-order safe set" if self.order == 2 else "inside it"
        if not self.inside:
            return f"'{self.label}': no sampled state fell {where} (not tested)"
        if not self.unheld:
            return f"'{self.label}': an admissible input keeps it at each of {self.inside} sampled states {where}"
        text = f"'{self.label}': at {self.unheld} of {self.inside} sampled states {where} no admissible input keeps it"
        if self.example is not None:
            text += " (e.g. x = (" + ", ".join(f"{v:.3g}" for v in self.example) + "))"
        if self.order == 2:
            return text + ": a run through such states needs the fallback; smaller gains or a speed limit help"
        return (
            text
            + ": there the drift needs more input than the limits allow (a smaller cbf_gain helps only near the boundary)"
        )

    @property
    def passed(self) -> bool:
        """No sampled state is left unheld (rows of relative degree 2 only warn: their safe set is larger than
        what bounded inputs can hold, docs/method.md)."""
        return not self.unheld


@dataclass(frozen=True)
class KeepRowsQP:
    """The formulation's QP for some keep rows and the input polytope's vertices: admissibility tests.

    One per analysis (``layouts`` caches the formulation's layout per number of rows).

    Attributes
    ----------
    options : ControllerOptions
    input_limits : InputPolytope
    vertices : ndarray or None
        Of the input polytope (``None`` when unbounded, a box, or too many to list).
    layouts : dict of int to QPLayout
    box : (ndarray, ndarray) or None
        The input box, whose support function is a closed form ([`box_minimum`][stlqp.control.feasibility.box_minimum]).
    """

    options: ControllerOptions
    input_limits: InputPolytope
    vertices: NDArray[np.float64] | None
    layouts: dict[int, QPLayout] = field(default_factory=dict, compare=False)
    box: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None

    @classmethod
    def of(cls, controller: Controller) -> KeepRowsQP:
        """The tests for ``controller``'s formulation and input limits."""
        limits = controller.input_limits
        box = box_bounds(limits)
        return cls(controller.options, limits, None if box is not None else polytope_vertices(limits), box=box)

    def _minimum(self, a: NDArray[np.float64]) -> NDArray[np.float64] | None:
        """``min over u in U of a . u`` (columns of ``a``), or ``None`` when neither a box, listed vertices
        nor no limits at all (``U = R^m``: ``-inf`` unless ``a = 0``)."""
        if self.box is not None:
            return box_minimum(self.box, a)
        if self.vertices is not None:
            return (self.vertices @ a).min(axis=0)
        if self.input_limits.A.shape[0] == 0:
            return np.where(np.any(a != 0.0, axis=0), -np.inf, 0.0)
        return None

    def layout(self, n_keep: int) -> QPLayout:
        """The formulation's layout for ``n_keep`` keep rows and no reach row."""
        if n_keep not in self.layouts:
            formulation = formulations.get(self.options.formulation)
            self.layouts[n_keep] = formulation.layout(self.input_limits, n_keep, (), self.options)
        return self.layouts[n_keep]

    def admissible(self, h: Sequence[float], lf: Sequence[float], lg: Sequence[Sequence[float]]) -> bool:
        """Some decision of the formulation's QP satisfies its keep rows for ``(h, L_f h, L_g h)``
        (composites for rows of relative degree 2) and the input limits: a linear program.

        The rows are the formulation's own ([`Formulation.rows`][stlqp.control.formulations.base.Formulation.rows]),
        written into its layout for ``len(h)`` keep rows and no reach row.
        """
        values = [*h, *lf, *(v for row in lg for v in row)]
        if not all(math.isfinite(v) for v in values):
            return False
        formulation = formulations.get(self.options.formulation)
        layout = self.layout(len(h))
        entries = formulation.rows(FLOAT_OPS, h, lf, lg, layout, (), self.options)
        A, upper = layout.A.copy(), layout.bupper.copy()
        for i, c, value in entries.matrix:
            A[i, c] = value
        for i, value in entries.upper:
            upper[layout.n_var + i] = value
        nv = layout.n_var
        rows_upper, rows_lower = upper[nv:], layout.blower[nv:]
        lowest = self._minimum(A[0, :nv]) if len(h) == 1 and nv == self.input_limits.input_dim else None
        if lowest is not None:
            # one row a.v <= b over a bounded polytope (the decision is the input): its support function
            return bool(float(lowest) <= rows_upper[0])
        finite_up, finite_low = rows_upper < INF, rows_lower > -INF
        bounds = [
            (None if lo <= -INF else lo, None if hi >= INF else hi) for lo, hi in zip(layout.blower[:nv], upper[:nv])
        ]
        from scipy.optimize import linprog  # here: SciPy's optimiser costs a second to import

        result = linprog(
            np.zeros(nv),
            A_ub=np.vstack([A[finite_up], -A[finite_low]]),
            b_ub=np.concatenate([rows_upper[finite_up], -rows_lower[finite_low]]),
            bounds=bounds,
            method="highs",
        )
        return bool(result.status == 0)

    def admissible_batch(self, rows: Sequence[tuple[Any, Any, Sequence[Any]]], inside: NDArray[np.bool_]) -> NDArray:
        """[`admissible`][stlqp.control.feasibility.KeepRowsQP.admissible] at every sample of ``inside``:
        vectorised (a minimum over the input polytope's vertices) for one row, else one LP per sample."""
        n = inside.shape[0]
        out = np.ones(n, dtype=bool)
        index = np.flatnonzero(inside)
        if not index.size:
            return out
        formulation = formulations.get(self.options.formulation)
        layout = self.layout(len(rows))
        m = self.input_limits.input_dim
        unbounded = self.input_limits.A.shape[0] == 0
        if len(rows) == 1 and layout.n_var == m and (self.box is not None or self.vertices is not None or unbounded):
            psi, lf, lg = rows[0]
            entries = formulation.rows(ARRAY_OPS, [psi], [lf], [lg], layout, (), self.options)
            a = np.zeros((m, n))
            for _, c, value in entries.matrix:
                a[c] = np.broadcast_to(value, (n,))
            upper = np.broadcast_to(dict(entries.upper)[0], (n,))
            lowest = self._minimum(a[:, index])
            assert lowest is not None
            out[index] = lowest <= upper[index]
            return out
        for s in index.tolist():  # several rows (a polytope's facets) or extra decision variables: an LP each
            per = [tuple(float(np.broadcast_to(v, (n,))[s]) for v in (psi, lf)) for psi, lf, _ in rows]
            lgs = [[float(np.broadcast_to(v, (n,))[s]) for v in lg] for _, _, lg in rows]
            out[s] = self.admissible([p[0] for p in per], [p[1] for p in per], lgs)
        return out


def holdability(controller: Controller, count: int = 400, seed: int = 5) -> tuple[HoldSample, ...]:
    """Per keep task: how many sampled states of its (high-order) safe set no admissible input holds.

    States are drawn around each set ([`sample_states`][stlqp.control.reldeg.sample_states]). At
    those inside the set (relative degree 1: ``h <= 0``; 2: also ``psi1 <= 0``) the task's rows
    (the CBF row ``L_f h + L_g h v <= -lam h``, or the high-order one on ``psi1``) are held by some
    admissible ``v`` iff a linear program over the formulation's QP (its keep rows and the input
    limits) is feasible. A state where they are not
    is where a run would need the fallback: a drift the input limits cannot hold against, or an
    approach too fast to brake (docs/method.md, When the QP fails, Relative degree 2).
    """
    qp = KeepRowsQP.of(controller)
    tasks: dict[str, tuple[PhasePlan, list[int]]] = {}  # per task, its first phase and keep rows there
    for plan in (controller.plan(k) for k in range(len(controller.phases))):
        rows: dict[str, list[int]] = {}  # per task, its keep rows (a polytope: one per facet)
        for i in range(plan.layout.n_keep):
            rows.setdefault(plan.labels[i], []).append(i)
        for label, rows_of in rows.items():
            tasks.setdefault(label, (plan, rows_of))
    # one row of relative degree 1 without a disturbance on a ball under complements and tightenings:
    # the tasks are sampled together (_hold_samples), the others one by one
    single = [
        label
        for label, (plan, rows_of) in tasks.items()
        if len(rows_of) == 1 and plan.rows.order(rows_of[0]) == 1 and _disturbance(controller) is None
    ]
    regions = [tasks[label][0].sets[tasks[label][1][0]] for label in single]
    groups, _ = ball_chains(regions, controller.system.state_dim)
    found: dict[str, HoldSample] = {}
    for group in groups:
        found.update(
            _hold_samples(controller, qp, [single[k] for k in group], [regions[k] for k in group], count, seed)
        )
    return tuple(
        found[label] if label in found else _hold_sample(controller, qp, plan, rows_of, count, seed)
        for label, (plan, rows_of) in tasks.items()
    )


def _hold_samples(
    controller: Controller, qp: KeepRowsQP, labels: Sequence[str], regions: Sequence[Set], count: int, seed: int
) -> dict[str, HoldSample]:
    """``_hold_sample`` of keep tasks of one row of relative degree 1 (no disturbance) whose sets are balls
    under one chain of complements and tightenings, evaluated together: the states of each are its
    ``sample_states`` ([`stacked_samples`][stlqp.control.reldeg.stacked_samples]), the kernel's values, the
    formulation's row and the minimum over the input limits are computed elementwise by the same
    operations as for one task, so each task's sample is the one ``_hold_sample`` gives
    (tests/test_feasibility.py compares). Tasks whose sets have no finite box are left out."""
    n = controller.system.state_dim
    draws = np.random.default_rng(seed).uniform(-1.0, 1.0, size=(count, n))  # sample_states' draws
    out: dict[str, HoldSample] = {}
    for block, X in stacked_samples(regions, n, draws, max(1, CHUNK // (count * 16))):
        family = BallChains([regions[k] for k in block], count)
        N = X.shape[0]
        with np.errstate(all="ignore"):
            columns = [X[:, c] for c in range(n)]
            values = lie_values(ARRAY_OPS, [family], controller.system, columns, [1])  # type: ignore[list-item]  # a family evaluates as its members
            rows = [(values.h[0], values.lf[0], values.lg[0])]
            finite = np.logical_and.reduce([np.broadcast_to(np.isfinite(v), (N,)) for v in values.checked()])
            inside = finite & np.broadcast_to((values.h[0] <= 0.0) & (values.h[0] <= 0.0), (N,))
        held = qp.admissible_batch(rows, inside)
        psi = np.broadcast_to(values.h[0], (N,))
        for j, k in enumerate(block):
            part = slice(j * count, (j + 1) * count)
            inside_k = inside[part]
            unheld = np.flatnonzero(inside_k & ~held[part])
            example = None
            if unheld.size:  # the one closest to the boundary psi1 = 0
                example = tuple(X[part][unheld[np.argmax(psi[part][unheld])]].tolist())
            out[labels[k]] = HoldSample(labels[k], int(inside_k.sum()), int(unheld.size), example, 1)
    return out


def _hold_sample(
    controller: Controller, qp: KeepRowsQP, plan: PhasePlan, rows_of: list[int], count: int, seed: int
) -> HoldSample:
    label = plan.labels[rows_of[0]]
    sets = [plan.sets[j] for j in rows_of]
    orders = [plan.rows.order(j) for j in rows_of]
    o = controller.options
    gains = HighOrderGains(o.first_gain)
    disturbance = _disturbance(controller)
    X = sample_states(sets[0], controller.system.state_dim, count=count, seed=seed)
    with np.errstate(all="ignore"):  # all samples at once, with the kernel's array evaluator
        columns = [X[:, c] for c in range(X.shape[1])]
        values = lie_values(ARRAY_OPS, sets, controller.system, columns, orders, disturbance)
        if disturbance is not None:  # the relative-degree-1 rows' worst case, as the phase's rows have it
            values = replace(values, lf=_robust_lf(values, orders, disturbance))
        rows = [
            high_order_row(ARRAY_OPS, values, k, gains, o.disturbance_bound, o.disturbance_norm)
            if orders[k] == 2
            else (values.h[k], values.lf[k], values.lg[k])
            for k in range(len(sets))
        ]
        n = X.shape[0]
        finite = np.logical_and.reduce([np.broadcast_to(np.isfinite(v), (n,)) for v in values.checked()])
        inside = finite & np.logical_and.reduce(
            [np.broadcast_to((h_k <= 0.0) & (psi <= 0.0), (n,)) for h_k, (psi, _, _) in zip(values.h, rows)]
        )
    held = qp.admissible_batch(rows, inside)
    unheld = np.flatnonzero(inside & ~held)
    example = None
    if unheld.size:  # the one closest to the boundary psi1 = 0
        psi_max = np.max([np.broadcast_to(psi, (n,)) for psi, _, _ in rows], axis=0)
        example = tuple(X[unheld[np.argmax(psi_max[unheld])]].tolist())
    return HoldSample(label, int(inside.sum()), int(unheld.size), example, max(orders))


def _disturbance(controller: Controller) -> tuple[float, str] | None:
    """``(w_max, norm)`` of the controller's robust rows, ``None`` without them."""
    o = controller.options
    return (o.disturbance_bound, o.disturbance_norm) if o.disturbance_bound > 0.0 else None


def _robust_lf(values: TaskValues, orders: Sequence[int], disturbance: tuple[float, str]) -> list[Any]:
    """``L_f h + |dh/dx|_* w_max`` for the rows of relative degree 1 (``robust_lie``), ``L_f h`` for the others."""
    return [
        a if order != 1 else a + robust_term(ARRAY_OPS, gradient, *disturbance)
        for a, gradient, order in zip(values.lf, values.gradients, orders)
    ]


def high_order_starts(controller: Controller, x0: ArrayLike) -> tuple[StartInHighOrderSet, ...]:
    """Whether ``x0`` lies in the high-order safe set of each keep row of relative degree 2 at ``t = 0``.

    The high-order CBF keeps ``{h <= 0} & {psi1 = L_f h + lam1 h <= 0}``
    invariant only from a start inside it (Xiao and Belta 2019, Thm. 4;
    [`stlqp.control.highorder`][stlqp.control.highorder]); with the robust rows of a
    disturbance bound, ``psi1 = L_f h + sigma1 + lam1 h`` (the start's ``rate`` is then
    ``L_f h + sigma1``).
    """
    k = controller.phase_index(0.0)
    if k < 0:
        return ()
    plan = controller.plan(k)
    qp = KeepRowsQP.of(controller)
    x = np.asarray(x0, dtype=float).tolist()
    o = controller.options
    disturbance = _disturbance(controller)
    out = []
    for i, order in enumerate(plan.rows.orders[: plan.layout.n_keep]):
        if order != 2:
            continue
        values = lie_values(FLOAT_OPS, [plan.sets[i]], controller.system, x, [2], disturbance)
        if not all(math.isfinite(v) for v in values.checked()):
            continue  # undefined at the start: the run reports it at t = 0
        h, rate = float(values.h[0]), float(values.lf[0])
        if disturbance is not None:  # the robust psi1 = L_f h + sigma1 + lam1 h (control.highorder)
            rate += float(values.sigma[0])
        lam1 = o.first_gain
        needed = first_gain_for_starts(np.array([h]), np.array([rate]), lam1)
        # can the inputs hold the row at x0 (with the gain that puts x0 inside)?
        gain = lam1 if needed is None else max(needed, lam1)
        psi, lf_psi, lg_psi = high_order_row(
            FLOAT_OPS, values, 0, HighOrderGains(gain), o.disturbance_bound, o.disturbance_norm
        )
        brakes = qp.admissible([psi], [lf_psi], [lg_psi])
        out.append(StartInHighOrderSet(plan.labels[i], h, rate, lam1, needed, brakes, disturbance is not None))
    worst: dict[str, StartInHighOrderSet] = {}  # per task, its worst row (a polytope has one per facet)
    for start in out:
        known = worst.get(start.label)
        if known is None or start.psi > known.psi:
            worst[start.label] = start
    return tuple(worst.values())
