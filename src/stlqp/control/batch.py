"""Many states at once: the controller's QPs assembled and solved for a batch of states.

For ``N`` states at one time ``t`` (so in one phase), [`step_batch`][stlqp.control.batch.step_batch]
gives the inputs and diagnostics of ``N`` calls of ``Controller.step(t, x_s)``
(to rounding), with the per-state Python work replaced by NumPy operations
over the batch:

* [`assemble_batch`][stlqp.control.batch.assemble_batch] builds the task rows of every state with the
  formulas of [`Controller.assemble`][stlqp.control.controller.Controller.assemble]
  ([`BatchQP`][stlqp.control.batch.BatchQP]);
* the QPs are solved together by [`stlqp.control.batchqp`][stlqp.control.batchqp], an exact
  batched solver whose answers each carry a KKT certificate;
* a reference input ``v_ref`` (objective ``deep``, a nominal policy) is a
  shift ``v = w + v_ref`` of the input: the cost becomes ``1/2 |w|^2`` (the
  structure the batched solver shares between states) and the rows
  ``a.v <= b`` become ``a.w <= b - a.v_ref``, the input rows among them; the
  keep rows carry the inter-sample margin when the controller has one;
* states without a certificate (infeasible, degenerate or ill-conditioned
  QPs) are re-solved one at a time by ``Controller.step``, so they get the
  single path's input and fallback (`BatchInfo.single`); the ``paper``
  formulation (singular Hessian) goes through ``Controller.step`` entirely.

[`BatchInfo`][stlqp.control.batch.BatchInfo] keeps the diagnostics as arrays
([`BatchSteps`][stlqp.control.batch.BatchSteps], [`batch_stats`][stlqp.control.batch.batch_stats] read them as
``StepInfo`` and ``QPStats``); [`step_with_hint`][stlqp.control.batch.step_with_hint] passes frequent active sets from
one control instant to the next, for [`stlqp.sim.batch.simulate_batch`][stlqp.sim.batch.simulate_batch].

Why the answers are exact, the solver's method and tolerances, and when
states go to the single path: ``docs/batch-solver.md``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from functools import partial
from itertools import repeat
from typing import NamedTuple, overload

import numpy as np
from numpy.typing import ArrayLike, NDArray

from stlqp.control.batchqp import Certified, SharedStructure, active_sets, prepare_structure, solve_rows
from stlqp.control.controller import SLACK_TOLERANCE, Controller, PhasePlan
from stlqp.control.objective import deep_reference, nominal_batch
from stlqp.control.qp import INF, QPLayout
from stlqp.control.rows import assemble_arrays, row_values
from stlqp.core.kernel import ARRAY_OPS
from stlqp.data.runs import QPStats, StepInfo

#: ``BatchInfo.status_code`` values, as the strings of ``StepInfo.status``.
STATUS_NAMES: tuple[str, str, str] = ("optimal", "relaxed", "fallback")


_RELAXED = STATUS_NAMES.index("relaxed")


@dataclass(frozen=True)
class BatchQP:
    """The QPs of ``N`` states at one time (all in one phase).

    Attributes
    ----------
    phase : int
        Phase index of ``t`` (``-1`` after the last phase: no QP, the other
        fields are ``None``).
    layout : QPLayout or None
        The phase's QP structure (``H``, ``cost``, ``blower``, ``sense``).
    A : ndarray, shape (N, n_rows, n_var)
        Constraint matrix of every state (what ``Controller.assemble`` returns, stacked).
    bupper : ndarray, shape (N, n_var + n_rows)
        Upper bounds of every state (simple bounds first, daqp's convention).
    h, lf : ndarray, shape (N, n_task)
        Set values and ``L_f h`` per task row (keep rows, then reach rows).
    lg : ndarray, shape (N, n_task, m)
        ``L_g h`` per task row.
    """

    phase: int
    layout: QPLayout | None
    A: NDArray[np.float64] | None
    bupper: NDArray[np.float64] | None
    h: NDArray[np.float64] | None
    lf: NDArray[np.float64] | None
    lg: NDArray[np.float64] | None


class _TaskRows(NamedTuple):
    """The state-dependent part of a phase's QP, its task rows ``A z <= b``; batch axis last."""

    h: NDArray[np.float64]  # (n_task, N) set values
    lf: NDArray[np.float64]  # (n_task, N) L_f h
    lg: NDArray[np.float64]  # (n_task, m, N) L_g h
    A: NDArray[np.float64]  # (n_task, n_var, N)
    b: NDArray[np.float64]  # (n_task, N)
    row_h: NDArray[np.float64] | None = None  # (n_task, N) h as the formulation sees it (psi1 for degree 2)


def _as_states(controller: Controller, X: ArrayLike) -> NDArray[np.float64]:
    X = np.asarray(X, dtype=float)
    n = controller.system.state_dim
    if X.ndim != 2 or X.shape[1] != n:
        raise ValueError(f"states must have shape (N, {n}), got {X.shape}")
    return X


def _stacked(values: list, N: int) -> NDArray[np.float64]:
    """Kernel values (arrays of shape (N,) or constants) as one array of shape (len(values), N)."""
    out = np.empty((len(values), N))
    for i, value in enumerate(values):
        out[i] = value
    return out


def _task_rows(controller: Controller, k: int, t: float, X: NDArray[np.float64]) -> _TaskRows:
    """Task rows of phase ``k`` for every state: the row kernel on NumPy arrays ([`stlqp.control.rows.assemble_arrays`][stlqp.control.rows.assemble_arrays])."""
    plan = controller.plan(k)
    N = X.shape[0]
    m = plan.layout.input_dim
    with np.errstate(all="ignore"):  # non-finite values are reported below, naming the first state
        values, A, b = assemble_arrays(plan.rows, X)
    h, lf = _stacked(values.h, N), _stacked(values.lf, N)
    lg = np.stack([_stacked(row, N) for row in values.lg]) if values.lg else np.zeros((0, m, N))
    if not math.isfinite(float(h.sum() + lf.sum() + lg.sum())):
        bad = ~(np.isfinite(h).all(axis=0) & np.isfinite(lf).all(axis=0) & np.isfinite(lg).all(axis=(0, 1)))
        first = int(np.flatnonzero(bad)[0])
        raise FloatingPointError(
            f"non-finite set value or Lie derivative at t = {t}, x = {X[first].tolist()} (state {first})"
        )
    if plan.row_h is None and not plan.deep:  # neither the objective nor an inter-sample margin needs the rows' h
        return _TaskRows(h, lf, lg, A, b)
    with np.errstate(all="ignore"):
        row_h = _stacked(row_values(ARRAY_OPS, plan.rows, values)[0], N)
    if plan.intersample is not None:  # Controller._tighten, for every state
        p, m = plan.layout.n_keep, plan.layout.input_dim
        plan.intersample.tighten(X, row_h[:p].T, A[:p, :m], b[:p])
    return _TaskRows(h, lf, lg, A, b, row_h)


def assemble_batch(controller: Controller, t: float, X: ArrayLike) -> BatchQP:
    """The QPs of ``controller`` at time ``t`` for every state of ``X``.

    Row for row the same numbers as [`Controller.assemble`][stlqp.control.controller.Controller.assemble] (both
    formulations, the ``h > 0`` PT-CLF branch with its slack column entry
    ``-h`` and the ``h <= 0`` CBF branch, ``[h]+`` taken before the
    fractional powers), built with NumPy over the batch.

    Parameters
    ----------
    controller : Controller
    t : float
        Time; it selects the phase, shared by all states.
    X : array_like, shape (N, n)
        States.

    Returns
    -------
    BatchQP

    Raises
    ------
    FloatingPointError
        If a set value or Lie derivative is not finite at some state (as
        ``Controller.assemble`` does for that state); the message names the
        first such state.
    """
    X = _as_states(controller, X)
    k = controller.phase_index(t)
    if k < 0:
        return BatchQP(k, None, None, None, None, None, None)
    layout = controller.plan(k).layout
    rows = _task_rows(controller, k, t, X)
    N, n_task, nv = X.shape[0], layout.n_task_rows, layout.n_var
    A = np.repeat(layout.A[None], N, axis=0)
    A[:, :n_task] = rows.A.transpose(2, 0, 1)
    bupper = np.repeat(layout.bupper[None], N, axis=0)
    bupper[:, nv : nv + n_task] = rows.b.T
    return BatchQP(k, layout, A, bupper, rows.h.T.copy(), rows.lf.T.copy(), rows.lg.transpose(2, 0, 1).copy())


@dataclass(frozen=True)
class BatchInfo:
    """Diagnostics of [`step_batch`][stlqp.control.batch.step_batch], one entry per state (cf.
    [`StepInfo`][stlqp.data.runs.StepInfo]).

    Attributes
    ----------
    phase : int
        Phase index shared by all states (-1 after the last phase).
    status_code : ndarray of int8, shape (N,)
        Index into `STATUS_NAMES`: 0 optimal, 1 relaxed, 2 fallback.
    solver_status : tuple of str
        Status text of the main solve per state (``"optimal"`` when the batch
        solver certified it, else the single path's backend status).
    slack : ndarray, shape (N, n_reach)
        ``delta_j`` per reach row.
    settling_bounds : ndarray, shape (N, n_reach)
        Settling-time bound the slack still allows.
    multipliers : ndarray, shape (N, n_task)
        Multipliers of the task rows (nonzero = active). Where the optimal
        multipliers are not unique (degenerate QPs) they may differ from
        daqp's; the inputs do not.
    conflicting : tuple of tuple of str
        Rows that could not be met, per state (fallback only).
    solve_time : ndarray, shape (N,)
        Seconds per state: the batch solve's time divided evenly among the
        states it certified; a re-solved state's own ``StepInfo.solve_time``.
    single : ndarray of bool, shape (N,)
        States re-solved one at a time with ``Controller.step``.
    """

    phase: int
    status_code: NDArray[np.int8]
    solver_status: tuple[str, ...]
    slack: NDArray[np.float64]
    settling_bounds: NDArray[np.float64]
    multipliers: NDArray[np.float64]
    conflicting: tuple[tuple[str, ...], ...]
    solve_time: NDArray[np.float64]
    single: NDArray[np.bool_]

    @property
    def status(self) -> tuple[str, ...]:
        """``StepInfo.status`` strings per state."""
        return tuple(STATUS_NAMES[c] for c in self.status_code.tolist())

    @property
    def phases(self) -> NDArray[np.intp]:
        """`phase` per state (the same for all: the states share the time)."""
        return np.full(self.status_code.shape[0], self.phase, dtype=np.intp)

    @property
    def n_single(self) -> int:
        """Number of states re-solved one at a time."""
        return int(np.count_nonzero(self.single))

    def __len__(self) -> int:
        return int(self.status_code.shape[0])

    def step_info(self, i: int) -> StepInfo:
        """The [`StepInfo`][stlqp.data.runs.StepInfo] of state ``i`` (what ``Controller.step`` reports)."""
        return StepInfo(
            self.phase,
            STATUS_NAMES[int(self.status_code[i])],
            self.solver_status[i],
            self.slack[i],
            self.settling_bounds[i],
            self.multipliers[i],
            self.conflicting[i],
            float(self.solve_time[i]),
        )

    def step_infos(self) -> list[StepInfo]:
        """[`step_info`][stlqp.control.batch.BatchInfo.step_info] of every state."""
        names = [STATUS_NAMES[c] for c in self.status_code.tolist()]
        fields = zip(
            repeat(self.phase),
            names,
            self.solver_status,
            self.slack,
            self.settling_bounds,
            self.multipliers,
            self.conflicting,
            self.solve_time.tolist(),
        )
        return list(map(partial(tuple.__new__, StepInfo), fields))  # StepInfo(*f) without its Python __new__


class BatchSteps(Sequence[StepInfo]):
    """The controller diagnostics of one state of a [`simulate_batch`][stlqp.sim.batch.simulate_batch] run.

    A read-only sequence of [`StepInfo`][stlqp.data.runs.StepInfo], one per control instant, like
    ``Trajectory.steps`` of [`stlqp.sim.simulate.simulate`][stlqp.sim.simulate.simulate], but kept as the
    batch's per-instant [`BatchInfo`][stlqp.control.batch.BatchInfo] arrays (shared by all states of the
    batch) and built into a ``StepInfo`` only when an entry is read: one
    ``StepInfo`` object per state and instant would hold gigabytes for a
    sweep of long runs. [`qp_stats`][stlqp.control.batch.BatchSteps.qp_stats] is
    computed from the arrays for all states of the batch at once.
    """

    __slots__ = ("_infos", "_state", "_stats")

    def __init__(self, infos: tuple[BatchInfo, ...], state: int, stats: QPStats) -> None:
        self._infos = infos
        self._state = state
        self._stats = stats

    def __len__(self) -> int:
        return len(self._infos)

    @overload
    def __getitem__(self, index: int) -> StepInfo: ...

    @overload
    def __getitem__(self, index: slice) -> tuple[StepInfo, ...]: ...

    def __getitem__(self, index):
        if isinstance(index, slice):
            return tuple(info.step_info(self._state) for info in self._infos[index])
        return self._infos[index].step_info(self._state)

    def qp_stats(self) -> QPStats:
        """What ``stlqp.data.runs.step_stats`` gives on these steps."""
        return self._stats


def batch_stats(infos: Sequence[BatchInfo], N: int) -> list[QPStats]:
    """``step_stats`` of every state's steps, from the arrays (same definitions)."""
    K = len(infos)
    solved = np.zeros((K, N), dtype=bool)
    times = np.zeros((K, N))
    codes = np.zeros((K, N), dtype=np.int8)
    slack_max = np.full((K, N), -np.inf)
    has_slack = np.zeros(K, dtype=bool)
    conflicts: list[list[str]] = [[] for _ in range(N)]
    for k, info in enumerate(infos):
        codes[k] = info.status_code
        times[k] = info.solve_time
        if info.phase >= 0:
            solved[k] = True
            if "no task rows" in info.solver_status:
                solved[k] = np.array([s != "no task rows" for s in info.solver_status])
        if info.slack.shape[1]:
            has_slack[k] = True
            slack_max[k] = info.slack.max(axis=1)
        if any(info.conflicting):
            for s, names in enumerate(info.conflicting):
                for name in names:
                    if name not in conflicts[s]:
                        conflicts[s].append(name)
    times_us = np.where(solved, times * 1e6, np.nan)
    n_solved = solved.sum(axis=0)
    any_solved = n_solved > 0
    median = np.zeros(N)
    largest = np.zeros(N)
    if any_solved.any():
        median[any_solved] = np.nanmedian(times_us[:, any_solved], axis=0)
        largest[any_solved] = np.nanmax(times_us[:, any_solved], axis=0)
    max_slack = slack_max[has_slack].max(axis=0) if has_slack.any() else np.zeros(N)
    failures = np.count_nonzero(codes == STATUS_NAMES.index("fallback"), axis=0)
    relaxed = np.count_nonzero(codes == _RELAXED, axis=0)
    return [
        QPStats(
            int(n_solved[s]),
            int(failures[s]),
            int(relaxed[s]),
            float(median[s]),
            float(largest[s]),
            float(max_slack[s]),
            tuple(conflicts[s]),
        )
        for s in range(N)
    ]


def _single_path(controller: Controller, t: float, X: NDArray[np.float64], k: int, n_task: int, n_reach: int):
    """``Controller.step`` state by state, packed as (U, BatchInfo)."""
    N = X.shape[0]
    m = controller.system.input_dim
    U = np.empty((N, m))
    infos = []
    for s in range(N):
        u, info = controller.step(t, X[s])
        U[s] = u
        infos.append(info)
    return U, _pack(k, infos, n_task, n_reach, np.ones(N, dtype=bool))


def _pack(k: int, infos: list[StepInfo], n_task: int, n_reach: int, single: NDArray[np.bool_]) -> BatchInfo:
    N = len(infos)
    code = np.array([STATUS_NAMES.index(i.status) for i in infos], dtype=np.int8).reshape(N)
    slack = np.array([i.slack for i in infos], dtype=float).reshape(N, n_reach)
    bounds = np.array([i.settling_bounds for i in infos], dtype=float).reshape(N, n_reach)
    mult = np.array([i.multipliers for i in infos], dtype=float).reshape(N, n_task)
    return BatchInfo(
        k,
        code,
        tuple(i.solver_status for i in infos),
        slack,
        bounds,
        mult,
        tuple(i.conflicting for i in infos),
        np.array([i.solve_time for i in infos], dtype=float).reshape(N),
        single,
    )


def _shared_rows(layout: QPLayout) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The rows every state shares, as ``Ac z <= bc``: input rows, then simple bounds."""
    nv, n_task = layout.n_var, layout.n_task_rows
    G: list[NDArray[np.float64]] = []
    b: list[float] = []
    for j in range(n_task, layout.A.shape[0]):
        if layout.bupper[nv + j] < INF:
            G.append(layout.A[j])
            b.append(float(layout.bupper[nv + j]))
        if layout.blower[nv + j] > -INF:
            G.append(-layout.A[j])
            b.append(-float(layout.blower[nv + j]))
    eye = np.eye(nv)
    for i in range(nv):
        if layout.bupper[i] < INF:
            G.append(eye[i])
            b.append(float(layout.bupper[i]))
        if layout.blower[i] > -INF:
            G.append(-eye[i])
            b.append(-float(layout.blower[i]))
    return np.array(G, dtype=float).reshape(-1, nv), np.array(b, dtype=float)


def step_batch(controller: Controller, t: float, X: ArrayLike) -> tuple[NDArray[np.float64], BatchInfo]:
    """Inputs and diagnostics of ``controller`` at time ``t`` for every state of ``X``.

    The same as ``[controller.step(t, x) for x in X]`` (to rounding, about
    ``1e-13``), computed with the batched assembly and the certified batch
    solver ([`stlqp.control.batchqp`][stlqp.control.batchqp], docs/batch-solver.md). States the batch solver does not
    certify (infeasible QPs, degenerate ones, active rows conditioned worse
    than ``1 / CONDITION_LIMIT``) are re-solved with ``controller.step``, in
    order, so they get exactly the single path's input and fallback
    (``info.single``). A formulation that is not strictly convex (the paper's) goes
    through ``controller.step`` for every state.

    Parameters
    ----------
    controller : Controller
    t : float
        Time, shared by all states (it selects the phase).
    X : array_like, shape (N, n)
        States.

    Returns
    -------
    U : ndarray, shape (N, m)
        Inputs.
    info : BatchInfo
        Per-state diagnostics; ``info.step_info(i)`` is state ``i``'s [`StepInfo`][stlqp.data.runs.StepInfo].

    Raises
    ------
    FloatingPointError
        If a set value or Lie derivative is not finite at some state.
    """
    U, info, _ = step_with_hint(controller, t, _as_states(controller, X), None, want_hint=False)
    return U, info


#: What one batch step tells the next: (phase, its most frequent active sets).
Hint = tuple[int, tuple[tuple[int, ...], ...]]


#: States the hint is learned from.
_HINT_SAMPLE = 256


def step_with_hint(
    controller: Controller,
    t: float,
    X: NDArray[np.float64],
    hint: Hint | None,
    *,
    want_hint: bool = True,
    refresh: bool = True,
    prepared: dict[int, SharedStructure] | None = None,
) -> tuple[NDArray[np.float64], BatchInfo, Hint | None]:
    """[`step_batch`][stlqp.control.batch.step_batch], trying the active sets of ``hint`` first.

    Also returns the hint for a next step from states close to these (the
    most frequent active sets among up to ``_HINT_SAMPLE`` of the states), or
    ``None`` when ``want_hint`` is False. Without ``refresh`` the given hint
    is passed on when its active sets settled every state. ``prepared``
    (the caller's, per phase) keeps the state-independent solver data
    between calls.
    """
    N = X.shape[0]
    k = controller.phase_index(t)
    if k < 0:
        return _idle(controller, t, X)
    plan = controller.plan(k)
    layout = plan.layout
    if N == 0 or not _batch_solvable(plan):
        U, info = _single_path(controller, t, X, k, layout.n_task_rows, layout.n_reach)
        return U, info, None
    rows = _task_rows(controller, k, t, X)
    start = time.perf_counter()
    candidates = hint[1] if hint is not None and hint[0] == k else ()
    reference = _reference_batch(controller, plan, t, X, rows)
    res = _solve_phase(plan, k, rows, candidates, prepared, reference)
    elapsed = time.perf_counter() - start
    U, info = _batch_info(controller, plan, k, res, elapsed)
    if reference is not None:
        U += reference
    next_hint = None
    if want_hint and candidates and not refresh and res.searched == 0:
        next_hint = hint
    elif want_hint:
        sample = np.unique(np.linspace(0, N - 1, min(N, _HINT_SAMPLE)).astype(np.intp))
        next_hint = (k, active_sets(res.active[:, sample], res.ok[sample]))
    if info.single.any():
        info = _resolve_singly(controller, t, X, U, info)
    return U, info, next_hint


def _idle(controller: Controller, t: float, X: NDArray[np.float64]) -> tuple[NDArray[np.float64], BatchInfo, None]:
    """After the last phase: ``Controller.step``'s input for every state, no QP."""
    N = X.shape[0]
    u = controller.step(t, X[0])[0] if N else np.zeros(controller.system.input_dim)
    idle = BatchInfo(
        -1,
        np.zeros(N, dtype=np.int8),
        ("no phase",) * N,
        np.zeros((N, 0)),
        np.zeros((N, 0)),
        np.zeros((N, 0)),
        ((),) * N,
        np.zeros(N),
        np.zeros(N, dtype=bool),
    )
    return np.repeat(np.asarray(u, dtype=float)[None], N, axis=0), idle, None


def _batch_solvable(plan: PhasePlan) -> bool:
    """The phase's QP is one the exact batched solver handles (else: state by state)."""
    layout = plan.layout
    nv, n_task = layout.n_var, layout.n_task_rows
    return (
        n_task > 0  # nothing to solve: Controller.step's least-norm input, "no task rows"
        and plan.rows.formulation.strictly_convex  # the paper's QP has a singular Hessian
        and not np.any(layout.sense)
        and not np.any(layout.blower[nv : nv + n_task] > -INF)
    )


def _reference_batch(
    controller: Controller, plan: PhasePlan, t: float, X: NDArray[np.float64], rows: _TaskRows
) -> NDArray[np.float64] | None:
    """``v_ref`` of every state ``(N, m)`` (``-Controller.qp_cost`` on ``v``), ``None`` for the least-norm objective."""
    if plan.cost_work is None:
        return None
    layout = plan.layout
    m, N = layout.input_dim, X.shape[0]
    options = controller.options
    if controller.objective == "deep":
        assert rows.row_h is not None
        n_task = layout.n_task_rows
        lg = [[rows.A[i, c] for c in range(m)] for i in range(n_task)]
        v_deep = deep_reference(ARRAY_OPS, list(rows.row_h), lg, layout.n_keep, options.deep_gain, options.deep_spread)
        ref = np.empty((N, m))
        for c, value in enumerate(v_deep):
            ref[:, c] = value
    else:
        ref = np.zeros((N, m))
    if controller.nominal is not None:
        ref = ref + nominal_batch(controller.nominal, t, X, m)
    return ref


def _solve_phase(
    plan: PhasePlan,
    k: int,
    rows: _TaskRows,
    candidates: tuple[tuple[int, ...], ...],
    prepared: dict[int, SharedStructure] | None,
    reference: NDArray[np.float64] | None = None,
) -> Certified:
    """The batched solve of phase ``k``'s QPs, with the phase's prepared structure (cached in ``prepared``).

    With a ``reference`` ``(N, m)`` the QP is solved in ``w = v - v_ref`` (module docstring): the
    input rows become state rows after the task rows, the prepared structure is cached under ``~k``.
    """
    layout = plan.layout
    if reference is None:
        Ac, bc = _shared_rows(layout)
        Av, bv, key = rows.A, rows.b, k
    else:
        Av, bv, Ac, bc = _shifted_rows(layout, rows, reference)
        key = ~k  # another structure than the unshifted one (input rows per state)
    shared = prepared.get(key) if prepared is not None else None
    if shared is None:
        shared = prepare_structure(layout.H, layout.cost, Ac, bc, Av.shape[0])
        if prepared is not None:
            prepared[key] = shared
    return solve_rows(layout.H, layout.cost, Av, bv, Ac, bc, candidates=candidates, shared=shared)


def _shifted_rows(
    layout: QPLayout, rows: _TaskRows, reference: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """The rows in ``w = v - v_ref``: ``(Av, bv)`` task rows then input rows per state, ``(Ac, bc)`` the simple bounds.

    ``a.v <= b`` is ``a.w <= b - a.v_ref``; the simple bounds (slack ``delta >= 0``) do not involve ``v``.
    """
    nv, n_task, m = layout.n_var, layout.n_task_rows, layout.input_dim
    N = reference.shape[0]
    inputs = [j for j in range(n_task, layout.A.shape[0]) if layout.bupper[nv + j] < INF]
    if any(layout.blower[nv + j] > -INF for j in range(n_task, layout.A.shape[0])) or any(
        layout.bupper[i] < INF or layout.blower[i] > -INF for i in range(m)
    ):
        raise ValueError("a reference input needs one-sided input rows and no simple bounds on v")
    A_in = layout.A[inputs]  # (n_in, n_var)
    Av = np.concatenate([rows.A, np.repeat(A_in[:, :, None], N, axis=2)], axis=0)
    b_in = layout.bupper[nv + np.array(inputs, dtype=np.intp)][:, None] + np.zeros((1, N))
    bv = np.concatenate([rows.b, b_in], axis=0) - np.einsum("qcs,sc->qs", Av[:, :m, :], reference)
    eye = np.eye(nv)
    G, b = [], []
    for i in range(m, nv):
        if layout.bupper[i] < INF:
            G.append(eye[i])
            b.append(float(layout.bupper[i]))
        if layout.blower[i] > -INF:
            G.append(-eye[i])
            b.append(-float(layout.blower[i]))
    return Av, bv, np.array(G, dtype=float).reshape(-1, nv), np.array(b, dtype=float)


def _batch_info(
    controller: Controller, plan: PhasePlan, k: int, res: Certified, elapsed: float
) -> tuple[NDArray[np.float64], BatchInfo]:
    """Inputs and diagnostics from the batched solve (the states it did not certify marked ``single``)."""
    m = controller.system.input_dim
    n_task, r = plan.layout.n_task_rows, plan.layout.n_reach
    N = res.z.shape[0]
    U = res.z[:, :m].copy()
    code = np.zeros(N, dtype=np.int8)
    bounds = np.repeat(plan.base_bounds[None], N, axis=0)
    if plan.slack_list:
        slack = res.z[:, m:].copy()  # slack columns are the last ones (formulations.sound)
        relaxed = slack.max(axis=1) > SLACK_TOLERANCE
        if relaxed.any():
            code[relaxed] = _RELAXED
            d = np.maximum(slack[relaxed], 0.0)
            slack[relaxed] = d
            bounds[relaxed] = np.stack([g.settling_bound_with_slack(d[:, j]) for j, g in enumerate(plan.gains)], axis=1)
    else:
        slack = np.zeros((N, r))
    multipliers = np.zeros((N, n_task))
    for kk in range(res.active.shape[0]):
        on = (res.active[kk] >= 0) & (res.active[kk] < n_task)  # task rows are rows 0..n_task-1
        if on.any():
            multipliers[np.flatnonzero(on), res.active[kk, on]] = res.lam[kk, on]
    solve_time = np.full(N, elapsed / max(int(np.count_nonzero(res.ok)), 1))
    info = BatchInfo(k, code, ("optimal",) * N, slack, bounds, multipliers, ((),) * N, solve_time, ~res.ok)
    return U, info


def _resolve_singly(
    controller: Controller, t: float, X: NDArray[np.float64], U: NDArray[np.float64], info: BatchInfo
) -> BatchInfo:
    """The states marked ``single`` re-solved by ``Controller.step`` (their input written into ``U``)."""
    code, slack, bounds = info.status_code, info.slack, info.settling_bounds
    multipliers, solve_time = info.multipliers, info.solve_time
    solver_status = list(info.solver_status)
    conflicting = list(info.conflicting)
    for s in np.flatnonzero(info.single).tolist():
        u, one = controller.step(t, X[s])
        U[s] = u
        code[s] = STATUS_NAMES.index(one.status)
        solver_status[s] = one.solver_status
        slack[s] = one.slack
        bounds[s] = one.settling_bounds
        multipliers[s] = one.multipliers
        conflicting[s] = one.conflicting
        solve_time[s] = one.solve_time
    return BatchInfo(
        info.phase, code, tuple(solver_status), slack, bounds, multipliers, tuple(conflicting), solve_time, info.single
    )
