"""The feedback law ``u = k(t, x)``: one QP per control instant, with diagnostics.

Given the phases of a mission (paper, Problem 2: on ``[t_i, t_{i+1})`` keep
some sets and reach others by their deadlines), return the input of the
phase's QP (its formulation, [`stlqp.control.formulations`][stlqp.control.formulations]; its rows,
[`stlqp.control.rows`][stlqp.control.rows]) and say what happened: which rows were active, how
much slack the PT-CLF rows needed and which settling-time bound that slack
still allows (Garg, Arabi, Panagou 2022, Lemma 1), the solver status and time.

When a solve fails the controller returns the input of a least-violation QP
(keep rows hard and reach rows relaxed first; every row relaxed only if the
keep rows conflict with the input limits) and names the rows that
conflicted. It never returns NaN; a non-finite state, time, set value or Lie
derivative raises ``FloatingPointError``. See ``docs/method.md`` (When the
QP fails).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, cast

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import linprog

from stlqp.control import formulations
from stlqp.control.feasibility import polytope_vertices
from stlqp.control.fixedtime import FixedTimeGains
from stlqp.control.highorder import (
    HighOrderError,
    HighOrderGains,
    PredictedSet,
    composite,
    depth_upper_bound,
    first_gain_for_starts,
    prediction_margin,
    reach_gains,
)
from stlqp.control.options import ControllerOptions
from stlqp.control.qp import INF, DaqpBackend, InputPolytope, QPBackend, QPLayout, QPWorkspace, qp_layout
from stlqp.control.reldeg import check_rows, sample_states
from stlqp.control.rows import AssembleFn, PhaseRows, assemble_floats, compile_assemble, lie_values, task_values
from stlqp.core.kernel import ARRAY_OPS, FLOAT_OPS
from stlqp.data.phases import KeepTask, Phase
from stlqp.data.runs import StepInfo
from stlqp.models.dynamics import ControlAffine
from stlqp.sets.base import Set
from stlqp.sets.composed import LookAhead
from stlqp.sets.smoothing import polytope_facets

#: Weight of the violation variables of the least-violation fallback.
FALLBACK_WEIGHT = 1e6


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
class PhasePlan:
    """Everything about a phase that does not change from step to step.

    ``A_work`` and ``bupper_work`` are scratch buffers the controller writes
    the task rows into at every step (so a Controller is not thread-safe;
    use one per thread); ``fast_assemble`` ([`stlqp.control.rows`][stlqp.control.rows], ``None``
    for a phase too large to compile) writes the task rows into them.
    """

    phase: Phase
    layout: QPLayout
    gains: tuple[FixedTimeGains, ...]
    labels: tuple[str, ...]
    fallback: QPLayout
    sets: tuple[Set, ...]
    base_bounds: NDArray[np.float64]
    A_work: NDArray[np.float64]
    bupper_work: NDArray[np.float64]
    rows: PhaseRows
    workspace: QPWorkspace | None
    slack_list: list[int]
    zero_slack: NDArray[np.float64]
    fast_assemble: AssembleFn | None


@dataclass(frozen=True)
class StartInHighOrderSet:
    """A start against the high-order safe set of one keep row of relative degree 2.

    Attributes
    ----------
    label : str
    h, rate : float
        ``h`` and ``L_f h`` at the start.
    first_gain : float
        The ``lam1`` used.
    needed : float or None
        The least ``lam1`` (with a factor 1.25) that puts the start inside, ``None`` when none does.
    brakes : bool
        Some admissible input satisfies the row at the start (with ``needed`` when the start needs a larger
        gain); else the inputs cannot brake in time from it.
    """

    label: str
    h: float
    rate: float
    first_gain: float
    needed: float | None
    brakes: bool = True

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
        text = f"'{self.label}': dh/dt + lam1 h = {self.rate:.3g} + {self.first_gain:g} * ({self.h:.3g}) = {psi:.3g}"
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
    ) -> None:
        self.system = system
        self.options = options or ControllerOptions()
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
        # relative degree per row: 1, 2 (high-order rows), or refused, never dropped silently
        rows = tuple(self._phase_sets(phase) for phase in phases)
        self.phases = phases
        self._starts = np.array([p.start for p in phases])
        self._last_phase = 0
        self._plans = tuple(self._plan(p, *r) for p, r in zip(phases, rows))
        self._vertices: tuple[NDArray[np.float64] | None] | None = None  # of the input polytope, on first use
        self._keep_layouts: dict[int, QPLayout] = {}  # the formulation's QP for n keep rows (admissibility tests)
        self._min_norm_input = self._least_norm_input()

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
        orders = list(check_rows(labels, sets, self.system))
        n_keep = len(phase.keep)
        for i in range(n_keep, len(sets)):
            if orders[i] == 2:
                sets[i] = self._predicted(labels[i], sets[i])
                orders[i] = check_rows([labels[i]], [sets[i]], self.system)[0]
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
            facet_orders = check_rows([labels[i]] * len(facets), facets, self.system)
            rows.extend((labels[i], f, order) for f, order in zip(facets, facet_orders))
        rows.extend(zip(labels[n_keep:], sets[n_keep:], orders[n_keep:]))
        return tuple(r[0] for r in rows), tuple(r[1] for r in rows), tuple(r[2] for r in rows)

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
        margin = self.options.prediction_margin
        if margin is None:
            if deepest is None:
                raise HighOrderError(
                    label,
                    "no sampled state lies inside its target, so the prediction margin cannot be chosen; "
                    "set controller.prediction_margin",
                )
            margin = 0.5 * deepest
        else:
            most = depth_upper_bound(target)
            if most is not None and margin >= most:
                raise HighOrderError(
                    label,
                    f"controller.prediction_margin = {margin:g} leaves no state of its target that deep (its depth "
                    f"is at most {most:.3g}): the predicted set would be empty; choose a smaller margin",
                )
        return PredictedSet(target, self.system, 1.0 / self.options.first_gain, margin)

    def _plan(self, phase: Phase, labels: tuple[str, ...], sets: tuple[Set, ...], orders: tuple[int, ...]) -> PhasePlan:
        opt = self.options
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
        return PhasePlan(
            phase,
            layout,
            gains,
            labels,
            _least_violation_layout(self.input_limits, n_task),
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
            compile_assemble(rows),
        )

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

    def holdability(self, count: int = 400, seed: int = 5) -> tuple[HoldSample, ...]:
        """Per keep task: how many sampled states of its (high-order) safe set no admissible input holds.

        States are drawn around each set ([`sample_states`][stlqp.control.reldeg.sample_states]). At
        those inside the set (relative degree 1: ``h <= 0``; 2: also ``psi1 <= 0``) the task's rows
        (the CBF row ``L_f h + L_g h v <= -lam h``, or the high-order one on ``psi1``) are held by some
        admissible ``v`` iff a linear program over the formulation's QP (its keep rows and the input
        limits) is feasible. A state where they are not
        is where a run would need the fallback: a drift the input limits cannot hold against, or an
        approach too fast to brake (docs/method.md, When the QP fails, Relative degree 2).
        """
        seen: dict[str, HoldSample] = {}
        for plan in self._plans:
            for i in range(plan.layout.n_keep):
                if plan.labels[i] not in seen:
                    seen[plan.labels[i]] = self._hold_sample(plan, i, count, seed)
        return tuple(seen.values())

    def _hold_sample(self, plan: PhasePlan, i: int, count: int, seed: int) -> HoldSample:
        label = plan.labels[i]
        rows_of = [j for j in range(plan.layout.n_keep) if plan.labels[j] == label]  # a polytope: every facet
        sets = [plan.sets[j] for j in rows_of]
        orders = [plan.rows.order(j) for j in rows_of]
        gains = HighOrderGains(self.options.first_gain)
        X = sample_states(sets[0], self.system.state_dim, count=count, seed=seed)
        with np.errstate(all="ignore"):  # all samples at once, with the kernel's array evaluator
            values = lie_values(ARRAY_OPS, sets, self.system, [X[:, c] for c in range(X.shape[1])], orders)
            rows = [
                composite(values.h[k], values.lf[k], values.lg[k], values.lf2[k], values.lglf[k] or [], gains)
                if orders[k] == 2
                else (values.h[k], values.lf[k], values.lg[k])
                for k in range(len(sets))
            ]
            n = X.shape[0]
            finite = np.logical_and.reduce([np.broadcast_to(np.isfinite(v), (n,)) for v in values.checked()])
            inside = finite & np.logical_and.reduce(
                [np.broadcast_to((h_k <= 0.0) & (psi <= 0.0), (n,)) for h_k, (psi, _, _) in zip(values.h, rows)]
            )
        held = self._admissible_batch(rows, inside)
        unheld = np.flatnonzero(inside & ~held)
        example = None
        if unheld.size:  # the one closest to the boundary psi1 = 0
            psi_max = np.max([np.broadcast_to(psi, (n,)) for psi, _, _ in rows], axis=0)
            example = tuple(X[unheld[np.argmax(psi_max[unheld])]].tolist())
        return HoldSample(label, int(inside.sum()), int(unheld.size), example, max(orders))

    def _admissible_batch(self, rows: Sequence[tuple[Any, Any, Sequence[Any]]], inside: NDArray[np.bool_]) -> NDArray:
        """The admissibility test of ``_admissible`` at every sample of ``inside``:
        vectorised (a minimum over the input polytope's vertices) for one row, else one LP per sample."""
        n = inside.shape[0]
        out = np.ones(n, dtype=bool)
        index = np.flatnonzero(inside)
        if not index.size:
            return out
        if self._vertices is None:
            self._vertices = (polytope_vertices(self.input_limits),)
        vertices = self._vertices[0]
        formulation = formulations.get(self.options.formulation)
        layout = self._keep_layouts.get(len(rows))
        if layout is None:
            layout = self._keep_layouts[len(rows)] = formulation.layout(self.input_limits, len(rows), (), self.options)
        m = self.system.input_dim
        if len(rows) == 1 and layout.n_var == m and vertices is not None:
            psi, lf, lg = rows[0]
            entries = formulation.rows(ARRAY_OPS, [psi], [lf], [lg], layout, (), self.options)
            a = np.zeros((m, n))
            for _, c, value in entries.matrix:
                a[c] = np.broadcast_to(value, (n,))
            upper = np.broadcast_to(dict(entries.upper)[0], (n,))
            out[index] = (vertices @ a[:, index]).min(axis=0) <= upper[index]
            return out
        for s in index.tolist():  # several rows (a polytope's facets) or extra decision variables: an LP each
            per = [tuple(float(np.broadcast_to(v, (n,))[s]) for v in (psi, lf)) for psi, lf, _ in rows]
            lgs = [[float(np.broadcast_to(v, (n,))[s]) for v in lg] for _, _, lg in rows]
            out[s] = self._admissible([p[0] for p in per], [p[1] for p in per], lgs)
        return out

    def _admissible(self, h: Sequence[float], lf: Sequence[float], lg: Sequence[Sequence[float]]) -> bool:
        """Some decision of the formulation's QP satisfies its keep rows for ``(h, L_f h, L_g h)``
        (composites for rows of relative degree 2) and the input limits: a linear program.

        The rows are the formulation's own ([`Formulation.rows`][stlqp.control.formulations.base.Formulation.rows]),
        written into its layout for ``len(h)`` keep rows and no reach row.
        """
        values = [*h, *lf, *(v for row in lg for v in row)]
        if not all(math.isfinite(v) for v in values):
            return False
        formulation = formulations.get(self.options.formulation)
        layout = self._keep_layouts.get(len(h))
        if layout is None:
            layout = self._keep_layouts[len(h)] = formulation.layout(self.input_limits, len(h), (), self.options)
        entries = formulation.rows(FLOAT_OPS, h, lf, lg, layout, (), self.options)
        A, upper = layout.A.copy(), layout.bupper.copy()
        for i, c, value in entries.matrix:
            A[i, c] = value
        for i, value in entries.upper:
            upper[layout.n_var + i] = value
        nv = layout.n_var
        rows_upper, rows_lower = upper[nv:], layout.blower[nv:]
        if self._vertices is None:
            self._vertices = (polytope_vertices(self.input_limits),)
        vertices = self._vertices[0]
        if len(h) == 1 and nv == self.system.input_dim and vertices is not None:
            # one row a.v <= b over a bounded polytope (the decision is the input): min over its vertices
            return bool(float((vertices @ A[0, :nv]).min()) <= rows_upper[0])
        finite_up, finite_low = rows_upper < INF, rows_lower > -INF
        bounds = [
            (None if lo <= -INF else lo, None if hi >= INF else hi) for lo, hi in zip(layout.blower[:nv], upper[:nv])
        ]
        result = linprog(
            np.zeros(nv),
            A_ub=np.vstack([A[finite_up], -A[finite_low]]),
            b_ub=np.concatenate([rows_upper[finite_up], -rows_lower[finite_low]]),
            bounds=bounds,
            method="highs",
        )
        return bool(result.status == 0)

    def high_order_starts(self, x0: ArrayLike) -> tuple[StartInHighOrderSet, ...]:
        """Whether ``x0`` lies in the high-order safe set of each keep row of relative degree 2 at ``t = 0``.

        The high-order CBF keeps ``{h <= 0} & {psi1 = L_f h + lam1 h <= 0}``
        invariant only from a start inside it (Xiao and Belta 2019, Thm. 4;
        [`stlqp.control.highorder`][stlqp.control.highorder]).
        """
        k = self.phase_index(0.0)
        if k < 0:
            return ()
        plan = self._plans[k]
        x = np.asarray(x0, dtype=float).tolist()
        out = []
        for i, order in enumerate(plan.rows.orders[: plan.layout.n_keep]):
            if order != 2:
                continue
            values = lie_values(FLOAT_OPS, [plan.sets[i]], self.system, x, [2])
            if not all(math.isfinite(v) for v in values.checked()):
                continue  # undefined at the start: the run reports it at t = 0
            h, rate = float(values.h[0]), float(values.lf[0])
            lam1 = self.options.first_gain
            needed = first_gain_for_starts(np.array([h]), np.array([rate]), lam1)
            # can the inputs hold the row at x0 (with the gain that puts x0 inside)?
            gain = lam1 if needed is None else max(needed, lam1)
            psi, lf_psi, lg_psi = composite(
                h, rate, values.lg[0], values.lf2[0], values.lglf[0] or [], HighOrderGains(gain)
            )
            brakes = self._admissible([psi], [lf_psi], [lg_psi])
            out.append(StartInHighOrderSet(plan.labels[i], h, rate, lam1, needed, brakes))
        worst: dict[str, StartInHighOrderSet] = {}  # per task, its worst row (a polytope has one per facet)
        for start in out:
            known = worst.get(start.label)
            if known is None or start.psi > known.psi:
                worst[start.label] = start
        return tuple(worst.values())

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
        x = np.asarray(x, dtype=float)
        if not math.isfinite(t):
            raise FloatingPointError(f"non-finite time t = {t}")
        if x.shape != (self.system.state_dim,):
            raise ValueError(f"state must have shape ({self.system.state_dim},), got {x.shape}")
        k = self.phase_index(t)
        if k < 0:
            return k, None, None, None
        plan = self._plans[k]
        try:  # Python's float ** and math functions raise OverflowError instead of giving inf
            state = x.tolist()
            if fast and plan.fast_assemble is not None:
                if plan.fast_assemble(state, plan.A_work, plan.bupper_work):
                    return k, plan.layout, plan.A_work, plan.bupper_work
            try:
                assemble_floats(plan.rows, state, plan.A_work, plan.bupper_work)
            except FloatingPointError as exc:
                raise FloatingPointError(f"{exc} (t = {t})") from None
            return k, plan.layout, plan.A_work, plan.bupper_work
        except OverflowError:
            raise FloatingPointError(_overflow_message(t, x)) from None
        except (ValueError, ZeroDivisionError) as exc:  # a math domain error of a model or a set formula
            raise FloatingPointError(
                f"non-finite rows at t = {t}, x = {x.tolist()}: the model or a set is not defined there ({exc})"
            ) from None

    def step(self, t: float, x: ArrayLike) -> tuple[NDArray[np.float64], StepInfo]:
        """Input and diagnostics at time ``t`` and state ``x``."""
        # layout, A and bupper are None only for k < 0, returned at once (a cast: no test per step)
        k, layout, A, bupper = cast(
            "tuple[int, QPLayout, NDArray[np.float64], NDArray[np.float64]]", self.assemble(t, x)
        )
        if k < 0:
            _finite_state(x)
            return self._min_norm_input.copy(), _IDLE
        plan = self._plans[k]
        if plan.workspace is None:  # nothing to keep or reach in this phase
            _finite_state(x)
            return self._min_norm_input.copy(), StepInfo(
                k, "optimal", "no task rows", plan.zero_slack, plan.base_bounds, np.zeros(0), (), 0.0
            )
        m = layout.input_dim
        sol = plan.workspace.solve(A, bupper)
        n_task = layout.n_task_rows
        if sol.ok:
            z = sol.z
            if plan.slack_list:
                slack = z[m:]  # slack columns are the last ones (formulations.sound)
                if max(slack.tolist()) > SLACK_TOLERANCE:
                    slack = np.maximum(slack, 0.0)
                    bounds = np.array([g.slack_bound(d) for g, d in zip(plan.gains, slack.tolist())])
                    return z[:m], StepInfo(
                        k, "relaxed", sol.status, slack, bounds, sol.multipliers[:n_task], (), sol.solve_time
                    )
            else:
                slack = plan.zero_slack
            return z[:m], StepInfo(
                k, "optimal", sol.status, slack, plan.base_bounds, sol.multipliers[:n_task], (), sol.solve_time
            )
        u, conflicting, multipliers, extra_time = self._fallback(k, A, bupper, layout)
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

    def _fallback(self, k: int, A_main, b_main, layout: QPLayout) -> tuple[NDArray, tuple[str, ...], NDArray, float]:
        """Least-violation input (module docstring).

        Returns ``(u, conflicting rows, multipliers of the task rows, time)``.
        """
        plan = self._plans[k]
        fb = plan.fallback
        m = layout.input_dim
        p = layout.n_keep
        n_task = layout.n_task_rows
        A = fb.A.copy()
        bupper = fb.bupper.copy()
        # task rows: the v part of the main QP, bounds from the formulation
        A[:n_task, :m] = A_main[:n_task, :m]
        bupper[fb.n_var : fb.n_var + n_task] = plan.rows.formulation.fallback_upper(A_main, b_main, layout)
        # stage 1: keep rows hard, reach rows relaxed; stage 2 (only if the keep rows
        # conflict with the input limits): every row relaxed
        spent = 0.0
        for relaxed in (range(p, n_task), range(n_task)):
            A[:n_task, m : m + n_task] = 0.0
            for i in relaxed:
                A[i, m + i] = -1.0
            sol = self.backend.solve(fb.H, fb.cost, A, bupper, fb.blower, fb.sense, fb.settings)
            spent += sol.solve_time
            if sol.ok:
                break
        else:
            return self._min_norm_input.copy(), tuple(dict.fromkeys(plan.labels)), np.ones(n_task), spent
        violation = sol.z[m : m + n_task]
        conflicting = tuple(dict.fromkeys(lbl for lbl, v in zip(plan.labels, violation) if v > 1e-7))
        return sol.z[:m].copy(), conflicting, sol.multipliers[:n_task].copy(), spent


def _least_violation_layout(input_limits: InputPolytope, n_rows: int) -> QPLayout:
    """The fallback's QP: variables ``(v, s_1..s_n)``, ``min 1/2 |v|^2 + W sum (s + s^2/2)``, ``s >= 0``.

    Its rows are the task rows' ``v`` parts with ``-s`` (filled in per solve), then the input rows.
    """
    m = input_limits.input_dim
    n_var = m + n_rows
    H = np.eye(n_var)
    H[m:, m:] *= FALLBACK_WEIGHT
    cost = np.zeros(n_var)
    cost[m:] = FALLBACK_WEIGHT
    lower = np.full(n_var, -INF)
    lower[m:] = 0.0
    return qp_layout(
        "least violation",
        input_limits,
        0,
        n_rows,
        H,
        cost,
        lower,
        np.full(n_var, INF),
        slack_columns=np.arange(m, n_var, dtype=np.intp),
    )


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
