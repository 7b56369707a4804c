"""The feedback law ``u = k(t, x)``: one QP per control instant, with diagnostics.

Given the phases of a mission (paper, Problem 2: on ``[t_i, t_{i+1})`` keep
some sets and reach others by their deadlines), return the input of the
phase's QP (its formulation, [`stlqp.control.formulations`][stlqp.control.formulations]; its rows,
[`stlqp.control.rows`][stlqp.control.rows]) and say what happened: which rows were active, how
much slack the PT-CLF rows needed and which settling-time bound that slack
still allows (Garg, Arabi, Panagou 2022, Lemma 1), the solver status and time.

When a solve fails the controller returns the input of a least-violation QP
(keep rows hard and reach rows relaxed first; only if the keep rows conflict
with the input limits, the keep rows relaxed and the reach rows left out) and
names the rows that conflicted. It never returns NaN; a non-finite state, time, set value or Lie
derivative raises ``FloatingPointError``. See ``docs/method.md`` (When the
QP fails).

The cost is ``1/2 |v - v_ref|^2`` with ``v_ref`` a nominal policy's input and,
for ``objective = "deep"``, a descent of the held rows' soft maximum
([`stlqp.control.objective`][stlqp.control.objective]); with ``sample_period`` the keep rows carry the
inter-sample margin ([`stlqp.control.intersample`][stlqp.control.intersample]).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from functools import partial
from typing import cast

import numpy as np
from numpy.typing import ArrayLike, NDArray

from stlqp.control import formulations
from stlqp.control.fallback import Once, admissible_input, least_violation_input, least_violation_layout
from stlqp.control.fixedtime import FixedTimeGains
from stlqp.control.highorder import (
    HighOrderError,
    HighOrderGains,
    PredictedSet,
    depth_upper_bound,
    dual_norm_bound,
    prediction_margin,
    reach_gains,
    robust_depth,
)
from stlqp.control.intersample import IntersampleMargin, disturbance_norm_bound
from stlqp.control.objective import ExpressionPolicy, nominal_input
from stlqp.control.options import ControllerOptions, NominalPolicy
from stlqp.control.pruning import RowPruner, SpeedBound, disturbance_radius
from stlqp.control.qp import INF, DaqpBackend, InputPolytope, QPBackend, QPLayout, QPWorkspace
from stlqp.control.reldeg import check_rows, sample_states
from stlqp.control.rows import AssembleFn, PhaseRows, assemble_floats, compile_assemble, task_values
from stlqp.core.bounds import axis_bounds
from stlqp.core.kernel import FLOAT_OPS
from stlqp.data.phases import KeepTask, Phase
from stlqp.data.runs import StepInfo
from stlqp.models.dynamics import ControlAffine
from stlqp.sets.base import Set
from stlqp.sets.composed import LookAhead
from stlqp.sets.smoothing import polytope_facets

#: Slack values below this count as zero (status "optimal", not "relaxed").
SLACK_TOLERANCE = 1e-9


def _read_only(array: NDArray) -> NDArray:
    """``array``, no longer writeable (it is shared by many StepInfo)."""
    array.flags.writeable = False
    return array


_IDLE = StepInfo(
    -1, "optimal", "no phase", _read_only(np.zeros(0)), _read_only(np.zeros(0)), _read_only(np.zeros(0)), (), 0.0
)


@dataclass(frozen=True)
class RowOrders:
    """The sampled relative degree of each set's row on one model, shared by the controllers of that model.

    A mission's command builds several controllers of one model (the schedule's, the simulation's, the
    report's: ``Controller(..., orders=other.row_orders)``); [`check_rows`][stlqp.control.reldeg.check_rows]
    then runs once per distinct set for all of them (about 0.3 ms a set; 1,000 obstacles). The answer
    depends on the set and the model only.
    """

    system: ControlAffine
    known: dict[Set, int] = field(default_factory=dict, compare=False)


@dataclass(frozen=True)
class PhasePlan:
    """Everything about a phase that does not change from step to step.

    ``A_work`` and ``bupper_work`` are scratch buffers the controller writes
    the task rows into at every step (so a Controller is not thread-safe;
    use one per thread); ``fast_assemble`` ([`stlqp.control.rows`][stlqp.control.rows], ``None``
    for a phase too large to compile) writes the task rows into them. ``row_h``
    (each row's ``h``, written with the rows when the objective or the
    inter-sample margin needs it) and ``cost_work`` (the linear cost with the
    reference input, ``None`` for the least-norm objective) are scratch buffers
    too; ``intersample`` holds the keep rows' inter-sample margins.
    """

    phase: Phase
    layout: QPLayout
    gains: tuple[FixedTimeGains, ...]
    labels: tuple[str, ...]
    least_violation: Callable[[], QPLayout]  # the fallback's layout, made on first use
    sets: tuple[Set, ...]
    base_bounds: NDArray[np.float64]
    A_work: NDArray[np.float64]
    bupper_work: NDArray[np.float64]
    rows: PhaseRows
    workspace: QPWorkspace | None
    slack_list: list[int]
    zero_slack: NDArray[np.float64]
    fast_assemble: AssembleFn | None
    row_h: NDArray[np.float64] | None = None
    cost_work: NDArray[np.float64] | None = None
    intersample: IntersampleMargin | None = None
    deep: bool = False
    pruner: RowPruner[PhasePlan] | None = None

    @property
    def fallback(self) -> QPLayout:
        """The least-violation fallback's QP layout (made when a step first needs it: its ``H`` is the
        identity over the inputs and one variable per row, 8 MB for a phase of 1,000 rows)."""
        return self.least_violation()

    @property
    def buffers(self) -> tuple[NDArray[np.float64], ...]:
        """The generated code's arguments after ``A`` and ``b``: ``row_h`` and ``cost`` where it writes them."""
        extra = () if self.row_h is None else (self.row_h,)
        return extra + ((self.cost_work,) if self.deep and self.cost_work is not None else ())


class Controller:
    """Sampled-data CLF-CBF QP controller for a list of phases.

    Parameters
    ----------
    system : ControlAffine
        The model.
    phases : sequence of Phase
        Consecutive, non-overlapping windows, sorted by start.
    input_limits : InputPolytope, optional
        ``A_u u <= b_u``; unbounded when omitted.
    options : ControllerOptions, optional
    backend : QPBackend, optional
        Defaults to daqp.
    nominal : callable, optional
        A nominal policy ``u_nom(t, x)`` returning ``m`` numbers: the QP minimises
        ``1/2 |v - u_nom(t, x)|^2`` under the same rows (a safety filter). Defaults to
        ``options.nominal``.
    prune : bool or None
        Leave out of each step's QP the keep rows that every admissible input satisfies
        ([`stlqp.control.pruning`][stlqp.control.pruning]; the answer is the same QP's). It applies to the
        sound formulation with bounded inputs, the ``margin`` objective (or a nominal policy) and no
        inter-sample margin; ``StepInfo.pruned`` counts the rows left out. Defaults to ``options.prune``.
    orders : RowOrders, optional
        The relative degrees found by other controllers of ``system`` (``other.row_orders``), added to.
    row_speeds : bool, default True
        Prune each row with the speed bound of the state coordinates its ``h`` depends on (a separation
        row: its two robots'; [`RowSpeeds`][stlqp.control.pruning.RowSpeeds]); False: the whole state's
        for every row, a looser certificate (the same answers; for comparison).

    Notes
    -----
    The PT-CLF gains of a reach row are chosen for the time from the phase
    start to the task's deadline (paper, Theorem 5: ``t_{i+1} - t_i >= Tbar``).
    """

    def __init__(
        self,
        system: ControlAffine,
        phases: list[Phase] | tuple[Phase, ...],
        input_limits: InputPolytope | None = None,
        options: ControllerOptions | None = None,
        backend: QPBackend | None = None,
        nominal: NominalPolicy | None = None,
        prune: bool | None = None,
        row_speeds: bool = True,
        orders: RowOrders | None = None,
    ) -> None:
        if orders is not None and orders.system is not system:
            raise ValueError("orders: the relative degrees of another model")
        self.system = system
        #: the rows' relative degrees, per set (pass to another controller of this model)
        self.row_orders = orders if orders is not None else RowOrders(system)
        self._row_speeds = row_speeds
        self.options = options or ControllerOptions()
        self.nominal = nominal if nominal is not None else self.options.nominal
        if self.nominal is not None:
            if not callable(self.nominal):
                raise ValueError(f"nominal must be a callable u_nom(t, x), got {self.nominal!r}")
            if self.options.formulation == "paper":
                raise ValueError(
                    "a nominal policy needs formulation = 'sound' (the paper formulation is QP u P2 as written)"
                )
            if isinstance(self.nominal, ExpressionPolicy) and len(self.nominal.expressions) != system.input_dim:
                raise ValueError(
                    f"{self.nominal.where}: {len(self.nominal.expressions)} expressions for {system.input_dim} inputs"
                )
        self.input_limits = input_limits or InputPolytope.unbounded(system.input_dim)
        if self.input_limits.input_dim != system.input_dim:
            raise ValueError(
                f"input_limits act on {self.input_limits.input_dim} inputs but the system has {system.input_dim}"
            )
        self.backend = backend or DaqpBackend()
        phases = tuple(sorted(phases, key=lambda p: p.start))
        if not phases:
            raise ValueError("at least one phase is needed")
        for before, after in zip(phases, phases[1:]):
            if after.start < before.end - 1e-12:
                raise ValueError(f"phases [{before.start}, {before.end}) and [{after.start}, {after.end}) overlap")
        for phase in phases:
            for task in phase.keep + phase.reach:
                region = task.region if isinstance(task, KeepTask) else task.target
                if region.dim != system.state_dim:
                    raise ValueError(
                        f"task {task.label!r}: set has dimension {region.dim}, the state has {system.state_dim}"
                    )
        #: the objective in force, "margin" or "deep" (options.objective "auto" resolved)
        self.objective = self.options.objective_for(self.nominal is not None)
        # relative degree per row: 1, 2 (high-order rows), or refused, never dropped silently
        self._known_orders = self.row_orders.known
        rows = tuple(self._phase_sets(phase) for phase in phases)
        opt = self.options
        disturbance = disturbance_radius(opt.disturbance_bound, opt.disturbance_norm, system.state_dim)
        prune = opt.prune if prune is None else prune
        self._speed = SpeedBound(system, self.input_limits, disturbance, opt.disturbance_norm) if prune else None
        self.phases = phases
        self._starts = np.array([p.start for p in phases])
        self._last_phase = 0
        self._plans = tuple(self._plan(p, *r) for p, r in zip(phases, rows))
        #: the input box (None for another polytope), for the fallback's last step
        self._input_box = axis_bounds(self.input_limits.A, self.input_limits.b) if self.input_limits.A.size else None
        self._min_norm_input = self._admissible(self._least_norm_input(), None)

    def plan(self, k: int) -> PhasePlan:
        """What does not change from step to step in phase ``k`` (layout, gains, sets, buffers)."""
        return self._plans[k]

    # ----------------------------------------------------------------- setup
    def _phase_sets(self, phase: Phase) -> tuple[tuple[str, ...], tuple[Set, ...], tuple[int, ...]]:
        """The labels, sets and relative degrees (1 or 2) of the phase's task rows.

        A reach target of relative degree 2 is replaced by its predicted set
        ([`PredictedSet`][stlqp.control.highorder.PredictedSet]), of relative
        degree 1; a keep set of relative degree 2 keeps its set and order 2
        ([`stlqp.control.highorder`][stlqp.control.highorder]), one row per facet when it is the smooth
        approximation of a box or polytope ([`polytope_facets`][stlqp.sets.smoothing.polytope_facets]).
        """
        labels = [task.label for task in phase.keep + phase.reach]
        sets = [task.region for task in phase.keep] + [task.target for task in phase.reach]
        point = self.options.look_ahead
        if point is not None:  # rows on the look-ahead point, sets tightened by its distance (sound: distance-like h)
            for i, (label, region) in enumerate(zip(labels, sets)):
                if not region.distance_like:
                    raise HighOrderError(
                        label,
                        f"a look-ahead point needs a distance-like set, got {region.describe()} (an expr set's "
                        "h is not known to be one: write it as a ball, box, polytope or half-space)",
                    )
                sets[i] = LookAhead(region, point.position, point.heading, point.distance)
        orders = list(self._orders(labels, sets))
        n_keep = len(phase.keep)
        for i in range(n_keep, len(sets)):
            if orders[i] == 2:
                sets[i] = self._predicted(labels[i], sets[i])
                orders[i] = self._orders([labels[i]], [sets[i]])[0]
                if orders[i] != 1:
                    raise HighOrderError(
                        labels[i],
                        f"its predicted set has relative degree {orders[i]}, not 1: the reach rows of "
                        "relative degree 2 need the input to move the predicted state",
                    )
        rows: list[tuple[str, Set, int]] = []
        for i in range(n_keep):
            facets = polytope_facets(sets[i]) if orders[i] == 2 else None
            if facets is None:
                rows.append((labels[i], sets[i], orders[i]))
                continue
            facet_orders = self._orders([labels[i]] * len(facets), facets)
            rows.extend((labels[i], f, order) for f, order in zip(facets, facet_orders))
        rows.extend(zip(labels[n_keep:], sets[n_keep:], orders[n_keep:]))
        return tuple(r[0] for r in rows), tuple(r[1] for r in rows), tuple(r[2] for r in rows)

    def _orders(self, labels: Sequence[str], sets: Sequence[Set]) -> tuple[int, ...]:
        """[`check_rows`][stlqp.control.reldeg.check_rows], once per distinct (hashable) set over all phases."""
        known = self._known_orders
        keys = [_memo_key(region) for region in sets]
        fresh = [i for i, key in enumerate(keys) if key is None or key not in known]
        new = check_rows([labels[i] for i in fresh], [sets[i] for i in fresh], self.system) if fresh else ()
        found = dict(zip(fresh, new))
        for i, order in found.items():
            key = keys[i]
            if key is not None:
                known[key] = order
        return tuple(found[i] if key is None or i in found else known[key] for i, key in enumerate(keys))

    def _predicted(self, label: str, target: Set) -> PredictedSet:
        """The predicted set of a reach target of relative degree 2 (``tau = 1 / lam1``)."""
        if not target.convex:
            raise HighOrderError(
                label,
                "a reach target of relative degree 2 must have a convex h (a ball, box, polytope, ellipse or "
                f"half-space, also on some coordinates: docs/spec-format.md, 'on'), got {target.describe()}",
            )
        samples = sample_states(target, self.system.state_dim, count=512, seed=4)
        deepest = prediction_margin(target, samples, share=1.0)  # the largest depth found, a lower bound
        o = self.options
        tau = 1.0 / o.first_gain
        disturbance = (o.disturbance_bound, o.disturbance_norm) if o.disturbance_bound > 0.0 else None
        margin = o.prediction_margin
        if margin is None:
            if deepest is None:
                raise HighOrderError(
                    label,
                    "no sampled state lies inside its target, so the prediction margin cannot be chosen; "
                    "set controller.prediction_margin",
                )
            if disturbance is not None:  # room for the robust predicted set: depth beyond tau sigma1
                room = robust_depth(target, samples, tau, disturbance)
                if room is None:
                    raise HighOrderError(
                        label,
                        f"no sampled state of its target is deeper than tau sigma1 (tau = 1/hocbf_gain = {tau:g}, "
                        f"sigma1 >= |dh/dx|_* w_max, w_max = {o.disturbance_bound:g}; the target's depth found is "
                        f"{deepest:.3g}): under the disturbance bound the robust predicted set is empty; a smaller "
                        "disturbance.bound or a larger controller.hocbf_gain",
                    )
                deepest = room
            margin = 0.5 * deepest
        else:
            most = depth_upper_bound(target)
            if most is not None and margin >= most:
                raise HighOrderError(
                    label,
                    f"controller.prediction_margin = {margin:g} leaves no state of its target that deep (its depth "
                    f"is at most {most:.3g}): the predicted set would be empty; choose a smaller margin",
                )
            if disturbance is not None:
                self._check_robust_margin(label, target, samples, tau, margin, disturbance, most)
        return PredictedSet(target, self.system, tau, margin, disturbance)

    @staticmethod
    def _check_robust_margin(
        label: str,
        target: Set,
        samples: NDArray[np.float64],
        tau: float,
        margin: float,
        disturbance: tuple[float, str],
        most: float | None,
    ) -> None:
        """Refuse a user's ``prediction_margin`` that leaves the robust predicted set empty.

        At rest the robust predicted set is ``{h + tau sigma1 + m <= 0}``: it needs a state deeper than
        ``m + tau sigma1``. Where ``sigma1 = w_max c`` is a constant
        ([`dual_norm_bound`][stlqp.control.highorder.dual_norm_bound]) and the target's depth has an upper bound,
        ``m + tau w_max c`` at least that bound is refused for certain; otherwise ``m`` at least the largest
        ``-h - tau sigma1`` of the sampled states inside ([`robust_depth`][stlqp.control.highorder.robust_depth]).
        """
        w, norm = disturbance
        c = dual_norm_bound(target, norm)
        need = f"tau sigma1 (tau = 1/hocbf_gain = {tau:g}, sigma1 >= |dh/dx|_* w_max, w_max = {w:g})"
        if c is not None and most is not None and margin + tau * w * c >= most:
            raise HighOrderError(
                label,
                f"controller.prediction_margin = {margin:g} plus {need} = {tau * w * c:.3g} leaves no state of its "
                f"target that deep (its depth is at most {most:.3g}): under the disturbance bound the robust "
                "predicted set would be empty; choose a smaller margin",
            )
        room = robust_depth(target, samples, tau, disturbance)
        if room is None or margin >= room:
            found = "none is deeper than tau sigma1" if room is None else f"the most room found is {room:.3g}"
            raise HighOrderError(
                label,
                f"controller.prediction_margin = {margin:g}: no sampled state of its target is deeper than the margin "
                f"plus {need} ({found}): under the disturbance bound the robust predicted set is empty; "
                "choose a smaller margin",
            )

    def _plan(
        self,
        phase: Phase,
        labels: tuple[str, ...],
        sets: tuple[Set, ...],
        orders: tuple[int, ...],
        prune: bool = True,
    ) -> PhasePlan:
        opt = (
            self.options
            if self.options.objective == self.objective
            else replace(self.options, objective=self.objective)
        )
        if phase.cbf_gain is not None:  # a bridge leg's own CBF gain (docs/bridging.md, step 5)
            opt = replace(opt, cbf_gain=float(phase.cbf_gain))
        formulation = formulations.get(opt.formulation)
        n_reach = len(phase.reach)
        n_keep = len(sets) - n_reach
        second = [isinstance(s, PredictedSet) for s in sets[n_keep:]]
        gains = tuple(
            reach_gains(t.deadline - phase.start, 2 if predicted else 1, opt)
            for t, predicted in zip(phase.reach, second)
        )
        layout = formulation.layout(self.input_limits, n_keep, gains, opt)
        n_task = len(sets)
        high_order = tuple(HighOrderGains(opt.first_gain) if order == 2 else None for order in orders)
        rows = PhaseRows(sets, self.system, formulation, layout, gains, opt, orders, high_order)
        base_bounds = _read_only(np.array([g.settling_bound for g in gains]))  # shared by the phase's StepInfo
        intersample = None
        if opt.sample_period is not None and n_keep:
            intersample = IntersampleMargin.build(
                opt.sample_period,
                labels[:n_keep],
                sets[:n_keep],
                orders[:n_keep],
                self.system,
                self.input_limits,
                opt.cbf_gain,
                disturbance_norm_bound(opt.disturbance_bound, opt.disturbance_norm, self.system.state_dim),
                opt.first_gain,
                (opt.disturbance_bound, opt.disturbance_norm) if opt.disturbance_bound > 0.0 else None,
            )
        reference = n_task > 0 and (opt.objective == "deep" or self.nominal is not None)
        if reference:
            m = layout.input_dim
            if not (np.array_equal(layout.H[:m, :m], np.eye(m)) and not np.any(layout.H[:m, m:])):
                raise ValueError(f"formulation {formulation.name!r}: a reference input needs the cost 1/2 |v|^2 on v")
        deep = n_task > 0 and opt.objective == "deep"
        with_values = intersample is not None
        pruner = None
        speed = self._speed
        if prune and speed is not None and speed.bounded and formulation.name == "sound" and not deep:
            if intersample is None and opt.cbf_gain > 0.0:
                working_plan = partial(self._working_plan, phase, labels, sets, orders)  # a copy rebinds it
                pruner = RowPruner(sets, orders, n_keep, speed, opt.cbf_gain, working_plan, self._row_speeds)
                if not pruner.candidates:
                    pruner = None
        return PhasePlan(
            phase,
            layout,
            gains,
            labels,
            Once(partial(least_violation_layout, self.input_limits, n_task)),
            sets,
            base_bounds,
            layout.A.copy(),
            layout.bupper.copy(),
            rows,
            self.backend.workspace(
                layout.H, layout.cost, layout.A, layout.bupper, layout.blower, layout.sense, layout.settings
            )
            if n_task
            else None,  # a phase without tasks needs no QP: least-norm input
            layout.slack_columns.tolist(),
            _read_only(np.zeros(len(phase.reach))),
            _Deferred(
                rows, with_values, deep
            ),  # compiled on the first step: `stlqp check` builds controllers it never steps
            np.zeros(n_task) if with_values else None,
            layout.cost.copy() if reference else None,
            intersample,
            deep,
            pruner,
        )

    def _working_plan(
        self,
        phase: Phase,
        labels: tuple[str, ...],
        sets: tuple[Set, ...],
        orders: tuple[int, ...],
        rows: tuple[int, ...],
    ) -> PhasePlan:
        """The plan of the task rows ``rows`` of a phase: a working set of [`stlqp.control.pruning`][stlqp.control.pruning]."""
        pick = tuple(labels[i] for i in rows), tuple(sets[i] for i in rows), tuple(orders[i] for i in rows)
        return self._plan(phase, *pick, prune=False)

    def predicted_sets(self) -> tuple[tuple[PredictedSet | None, ...], ...]:
        """Per phase and reach row, the predicted set of a row of relative degree 2 (``None`` for degree 1)."""
        out = []
        for plan in self._plans:
            reach = plan.sets[plan.layout.n_keep :]
            out.append(tuple(s if isinstance(s, PredictedSet) else None for s in reach))
        return tuple(out)

    def row_descriptions(self) -> dict[str, str]:
        """Per task label, how its rows of relative degree 2 are written (empty for degree 1)."""
        opt = self.options
        out: dict[str, str] = {}
        for plan in self._plans:
            for i, (label, region) in enumerate(zip(plan.labels, plan.sets)):
                if i < plan.layout.n_keep and plan.rows.order(i) == 2:
                    out.setdefault(
                        label,
                        f"high-order CBF row on psi1 = dh/dt + {opt.first_gain:g} h, gain {opt.cbf_gain:g}",
                    )
                elif isinstance(region, PredictedSet):
                    out.setdefault(
                        label,
                        f"PT-CLF row on the state predicted {region.horizon:g} s ahead, tightened by "
                        f"{region.margin:.3g}; then h <= 0 within {region.horizon:g} ln(1 + h / {region.margin:.3g})",
                    )
        return out

    def _least_norm_input(self) -> NDArray[np.float64]:
        m = self.system.input_dim
        P = self.input_limits
        if P.A.shape[0] == 0:
            return np.zeros(m)
        n_in = P.A.shape[0]
        sol = self.backend.solve(
            np.eye(m),
            np.zeros(m),
            P.A,
            np.concatenate([np.full(m, INF), P.b]),
            np.full(m + n_in, -INF),
            np.zeros(m + n_in, dtype=np.int32),
        )
        if not sol.ok:
            raise ValueError("input_limits: could not find an admissible input (is A u <= b empty?)")
        return sol.z[:m]

    # ------------------------------------------------------------- per step
    def phase_index(self, t: float) -> int:
        """Index of the phase containing ``t``; -1 after the last phase ends.

        Before the first phase starts, the first phase is used.
        """
        k = self._last_phase
        phase = self.phases[k]
        if phase.start <= t < phase.end:  # the common case: same phase as last step
            return k
        k = max(int(np.searchsorted(self._starts, t, side="right")) - 1, 0)
        if t >= self.phases[k].end:
            if k == len(self.phases) - 1:
                return -1
            k += 1  # in a gap between phases: the next phase's tasks apply
        self._last_phase = k
        return k

    def rows(self, k: int, x: NDArray[np.float64]) -> tuple[NDArray, NDArray, NDArray]:
        """Values, ``L_f h`` and ``L_g h`` of every task row of phase ``k`` at ``x``.

        Returns
        -------
        h : (p + r,) values, keep rows then reach rows
        lf : (p + r,) ``L_f h = dh/dx f(x)`` (paper, Sec. II-A)
        lg : (p + r, m) ``L_g h = dh/dx g(x)``
        """
        values = task_values(FLOAT_OPS, self._plans[k].rows, np.asarray(x, dtype=float).tolist())
        m = self.system.input_dim
        return (
            np.array(values.h, dtype=float),
            np.array(values.lf, dtype=float),
            np.array(values.lg, dtype=float).reshape(len(values.h), m),
        )

    def assemble(self, t: float, x: ArrayLike) -> tuple[int, QPLayout | None, NDArray | None, NDArray | None]:
        """The QP at ``(t, x)``: ``(phase, layout, A, bupper)``.

        ``layout.H``, ``layout.cost``, ``layout.blower`` and ``layout.sense``
        complete it. ``A`` and ``bupper`` are the phase's scratch buffers,
        overwritten by the next call: copy them to keep them. The rows are
        written by the phase's generated code ([`stlqp.control.rows`][stlqp.control.rows]); when a
        value is not finite, the generic loops
        ([`assemble_generic`][stlqp.control.controller.Controller.assemble_generic]) run to raise the precise error.
        """
        return self._assemble(t, x, fast=True)

    def assemble_generic(self, t: float, x: ArrayLike) -> tuple[int, QPLayout | None, NDArray | None, NDArray | None]:
        """[`assemble`][stlqp.control.controller.Controller.assemble] in plain floats ([`stlqp.control.rows.assemble_floats`][stlqp.control.rows.assemble_floats], the reference of the generated code)."""
        return self._assemble(t, x, fast=False)

    def _assemble(
        self, t: float, x: ArrayLike, fast: bool
    ) -> tuple[int, QPLayout | None, NDArray | None, NDArray | None]:
        k, plan, _ = self._assemble_plan(t, x, fast, prune=False)
        if plan is None:
            return k, None, None, None
        return k, plan.layout, plan.A_work, plan.bupper_work

    def _assemble_plan(
        self, t: float, x: ArrayLike, fast: bool, prune: bool
    ) -> tuple[int, PhasePlan | None, tuple[NDArray[np.intp], int] | None]:
        """The rows at ``(t, x)`` written into the buffers of the plan returned: the phase's, or with ``prune``
        that of its working set ([`stlqp.control.pruning`][stlqp.control.pruning]), with the working set's
        task rows among the phase's and how many were left out."""
        x = np.asarray(x, dtype=float)
        if not math.isfinite(t):
            raise FloatingPointError(f"non-finite time t = {t}")
        if x.shape != (self.system.state_dim,):
            raise ValueError(f"state must have shape ({self.system.state_dim},), got {x.shape}")
        k = self.phase_index(t)
        if k < 0:
            return k, None, None
        plan = self._plans[k]
        working = None
        try:  # Python's float ** and math functions raise OverflowError instead of giving inf
            state = x.tolist()
            if prune and plan.pruner is not None:
                plan, index, dropped = plan.pruner.working(state)
                working = (index, dropped)
            if fast and plan.fast_assemble is not None:
                done = (
                    plan.fast_assemble(state, plan.A_work, plan.bupper_work)
                    if plan.cost_work is None and plan.row_h is None
                    else plan.fast_assemble(state, plan.A_work, plan.bupper_work, *plan.buffers)
                )
                if done:
                    if plan.intersample is not None:
                        self._tighten(plan, x)
                    return k, plan, working
            try:
                assemble_floats(plan.rows, state, plan.A_work, plan.bupper_work, plan.row_h, plan.cost_work)
            except FloatingPointError as exc:
                raise FloatingPointError(f"{exc} (t = {t})") from None
            if plan.intersample is not None:
                self._tighten(plan, x)
            return k, plan, working
        except OverflowError:
            raise FloatingPointError(_overflow_message(t, x)) from None
        except (ValueError, ZeroDivisionError) as exc:  # a math domain error of a model or a set formula
            raise FloatingPointError(
                f"non-finite rows at t = {t}, x = {x.tolist()}: the model or a set is not defined there ({exc})"
            ) from None

    @staticmethod
    def _tighten(plan: PhasePlan, x: NDArray[np.float64]) -> None:
        """Subtract the inter-sample margins from the keep rows' upper bounds (module docstring)."""
        margin = cast(IntersampleMargin, plan.intersample)
        p, m = plan.layout.n_keep, plan.layout.input_dim
        assert plan.row_h is not None
        nv = plan.layout.n_var
        margin.tighten(x, plan.row_h[:p], plan.A_work[:p, :m], plan.bupper_work[nv : nv + p])

    def _reference_cost(self, plan: PhasePlan, t: float, x: ArrayLike) -> NDArray[np.float64] | None:
        """The linear cost ``-v_ref`` on ``v`` (after an assemble at ``x``): the generated code wrote
        ``-v_deep``, the nominal input is subtracted here."""
        cost = plan.cost_work
        if cost is None:
            return None
        if self.nominal is not None:
            m = plan.layout.input_dim
            u = nominal_input(self.nominal, t, x if type(x) is np.ndarray else np.asarray(x, dtype=float), m)
            if plan.deep:
                for c in range(m):
                    cost[c] -= u[c]
            else:
                cost[:m] = [-v for v in u]
        return cost

    def qp_cost(self, t: float, x: ArrayLike) -> NDArray[np.float64] | None:
        """The linear cost of the QP at ``(t, x)`` (``layout.cost`` with ``-v_ref`` on ``v``); ``None`` after the last phase.

        ``v_ref`` is the nominal policy's input plus, for ``objective = "deep"``, the descent of the held rows'
        soft maximum ([`stlqp.control.objective`][stlqp.control.objective]). Calls
        [`assemble`][stlqp.control.controller.Controller.assemble] (which overwrites its buffers).
        """
        k, layout, _, _ = self.assemble(t, x)
        if layout is None:
            return None
        cost = self._reference_cost(self._plans[k], t, x)
        return layout.cost.copy() if cost is None else cost.copy()

    def step(self, t: float, x: ArrayLike) -> tuple[NDArray[np.float64], StepInfo]:
        """Input and diagnostics at time ``t`` and state ``x``."""
        # the plan is None only for k < 0, returned at once (a cast: no test per step)
        k, plan, working = cast(
            "tuple[int, PhasePlan, tuple[NDArray[np.intp], int] | None]", self._assemble_plan(t, x, True, True)
        )
        if k < 0:
            _finite_state(x)
            return self._min_norm_input.copy(), _IDLE
        layout, A, bupper = plan.layout, plan.A_work, plan.bupper_work
        if plan.workspace is None:  # nothing to keep or reach in this phase
            _finite_state(x)
            return self._min_norm_input.copy(), StepInfo(
                k, "optimal", "no task rows", plan.zero_slack, plan.base_bounds, np.zeros(0), (), 0.0
            )
        m = layout.input_dim
        # 1/2 |v|^2 - v_ref.v = 1/2 |v - v_ref|^2 + constant
        cost = plan.cost_work if self.nominal is None else self._reference_cost(plan, t, x)
        sol = plan.workspace.solve(A, bupper, cost)
        n_task = layout.n_task_rows
        if sol.ok:
            z = sol.z
            pruned = 0
            if working is None:
                multipliers = sol.multipliers[:n_task]
            else:  # the rows left out have multiplier 0 (pruning module docstring)
                index, pruned = working
                multipliers = np.zeros(n_task + pruned)
                multipliers[index] = sol.multipliers[:n_task]
            if plan.slack_list:
                # slack columns are the last ones (formulations.sound); a copy, not a view of daqp's z
                # (the garbage collector's objects behind it, qp._daqp_result)
                slack = z[m:].copy()
                if max(slack.tolist()) > SLACK_TOLERANCE:
                    slack = np.maximum(slack, 0.0)
                    bounds = np.array([g.slack_bound(d) for g, d in zip(plan.gains, slack.tolist())])
                    return z[:m], StepInfo(
                        k, "relaxed", sol.status, slack, bounds, multipliers, (), sol.solve_time, pruned
                    )
            else:
                slack = plan.zero_slack
            return z[:m], StepInfo(
                k, "optimal", sol.status, slack, plan.base_bounds, multipliers, (), sol.solve_time, pruned
            )
        if working is not None:  # the same QP fails with every row: the fallback sees them all
            k, whole, _ = cast("tuple[int, PhasePlan, None]", self._assemble_plan(t, x, True, False))
            layout, A, bupper = whole.layout, whole.A_work, whole.bupper_work
        u, conflicting, multipliers, extra_time = self._fallback(k, A, bupper, layout, x)
        return u, StepInfo(
            k,
            "fallback",
            sol.status,
            plan.zero_slack,
            np.full(layout.n_reach, np.inf),
            multipliers,
            conflicting,
            sol.solve_time + extra_time,
        )

    def __call__(self, t: float, x: ArrayLike) -> NDArray[np.float64]:
        """The input ``u = k(t, x)``."""
        return self.step(t, x)[0]

    def _fallback(
        self, k: int, A_main, b_main, layout: QPLayout, x: ArrayLike | None = None
    ) -> tuple[NDArray, tuple[str, ...], NDArray, float]:
        """Least-violation input ([`stlqp.control.fallback`][stlqp.control.fallback]): ``(u, conflicting rows,
        multipliers of the task rows, time)``; the least-norm input when every stage is infeasible."""
        plan = self._plans[k]
        task_upper = plan.rows.formulation.fallback_upper(A_main, b_main, layout)
        u, conflicting, multipliers, spent = least_violation_input(
            self.backend, plan.fallback, task_upper, A_main, layout, plan.sets, plan.labels, x
        )
        if u is None:
            return self._min_norm_input.copy(), conflicting, multipliers, spent
        return self._admissible(u, self._min_norm_input), conflicting, multipliers, spent

    def _admissible(self, u: NDArray[np.float64], inner: NDArray[np.float64] | None) -> NDArray[np.float64]:
        """[`admissible_input`][stlqp.control.fallback.admissible_input] under this controller's input limits."""
        return admissible_input(u, self.input_limits, self._input_box, inner)


def _memo_key(region: Set) -> Set | None:
    """``region`` as a dictionary key (sets compare by value), ``None`` when it cannot be hashed."""
    try:
        hash(region)
    except TypeError:
        return None
    return region


class _Deferred:
    """[`compile_assemble`][stlqp.control.rows.compile_assemble] on first use: a controller that is never
    stepped (``stlqp check``'s certified reach times and holdability build one per bridged plan) compiles
    nothing, and a phase whose steps run on working sets ([`stlqp.control.pruning`][stlqp.control.pruning])
    needs all its rows only for [`Controller.assemble`][stlqp.control.controller.Controller.assemble] and the
    fallback."""

    def __init__(self, rows: PhaseRows, with_values: bool, with_cost: bool) -> None:
        self._arguments = (rows, with_values, with_cost)
        self._fn: AssembleFn | None = None
        self._done = False

    def _compiled(self) -> AssembleFn | None:
        if not self._done:
            self._fn = compile_assemble(*self._arguments)
            self._done = True
        return self._fn

    def __call__(self, *args: object) -> bool:
        fn = self._compiled()
        return False if fn is None else fn(*args)  # False: the caller runs the generic rows

    @property
    def source(self) -> str:
        """The generated code's text."""
        fn = self._compiled()
        return "" if fn is None else str(getattr(fn, "source", ""))


def _finite_state(x: ArrayLike) -> None:
    """Raise ``FloatingPointError`` for a non-finite state (where no row would have caught it)."""
    state = np.asarray(x, dtype=float)
    if not np.all(np.isfinite(state)):
        raise FloatingPointError(f"non-finite state x = {state.tolist()}")


def _overflow_message(t: float, x: NDArray[np.float64]) -> str:
    return (
        f"a number overflowed while building the QP rows at t = {t}, x = {x.tolist()} (a set value, "
        "its PT-CLF power h^(1 +- 1/mu) or the model is beyond the float range there)"
    )
