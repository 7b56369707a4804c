"""Many states at once: vectorised QP assembly, an exact batched QP solver, batched closed loops.

Problem solved
--------------
Evaluate the feedback law of :class:`stlqp.control.controller.Controller` for ``N``
states ``x_1..x_N`` at one time ``t`` (so all of them are in the same phase),
with the same result as ``N`` calls of ``Controller.step(t, x_s)``, but with
the per-state Python work replaced by NumPy operations over the batch.
For every state ``s`` the controller's QP (:mod:`stlqp.control.qp`, ``sound``
formulation) is::

    min_z  1/2 z' H z + c' z          z = (v, delta_1..delta_r),  H = diag(1..1, w..w),  c = (0..0, w..w)
    s.t.   Lf h_k + Lg h_k v <= -lam h_k                                     keep rows
           Lf h_j + Lg h_j v - delta_j [h_j]+ <= -a1 [h_j]+^g1 - a2 [h_j]+^g2 - lam min(0, h_j)
                                                                             reach rows
           A_u v <= b_u,   delta_j >= 0

that is, ``min 1/2 z'Hz + c'z  s.t.  g_i' z <= b_i, i = 1..q`` with the rows
``g_i`` and bounds ``b_i`` depending on the state and ``H``, ``c`` not.

:func:`assemble_batch` builds ``A`` and ``bupper`` of every state exactly as
:meth:`Controller.assemble` does for one (set values and gradients of the
whole batch in one call per set, Lie derivatives by ``einsum`` with
``system.drift`` and ``system.input_matrix``, the same branches for
``h > 0`` and ``h <= 0``, the same slack column entries).

:func:`solve_qp_batch` (and :func:`step_batch` through the same code)
solves the ``N`` QPs exactly. Why its answer is the optimum, not an
approximation:

* ``H`` is positive definite, so the QP is strictly convex: if it is
  feasible it has exactly one minimiser ``z*``, and the KKT conditions are
  necessary and sufficient. Hence any ``z``, row set ``W`` (the *active
  set*) and multipliers ``lam`` with

  - ``H z + c + sum_{i in W} lam_i g_i = 0`` and ``g_i' z = b_i`` for ``i in W``
    (one linear solve: the equality-constrained QP on ``W``),
  - ``g_i' z <= b_i`` for every row (primal feasibility),
  - ``lam_i >= 0`` for ``i in W`` (dual feasibility; ``lam_i = 0`` off ``W``,
    so complementarity holds by construction)

  *is* ``z*``: a certificate checked state by state. No tie can arise
  between two certified candidates: both equal ``z*`` (to the tolerances).
* Some such ``W`` with linearly independent rows, hence ``|W| <= n_var``,
  always exists (Caratheodory on the KKT multipliers), so enumerating the
  subsets of at most ``n_var`` rows (simple bounds included as rows) finds
  it. That is 64 subsets for the scenario-2 QP (``q = 7`` one-sided rows,
  ``n_var = 3``), each a linear solve for every state. This module tries
  the same candidates in a cheaper order, which changes only the speed,
  never the answer (every answer passes the same certificate):

  1. *Common active sets, densely.* A few active sets are tried for all
     states at once: those of the previous control instant in
     :func:`simulate_batch`, or, for a batch of at least ``LEARN_BATCH``
     states, the most frequent ones of a sample of 64 states solved first.
     One active set shared by all states is pure array arithmetic (no
     gathers), which is what makes NumPy fast here.
  2. *The search.* The states left run the dual active-set method of
     Goldfarb and Idnani (Math. Programming 27, 1983), vectorised over the
     batch: start at the unconstrained minimiser (clipped to the simple
     bounds when ``H`` is diagonal, already a dual feasible KKT point), add
     the most violated row, drop rows whose multiplier would turn negative
     (partial steps). It keeps dual feasibility and stops with a primal
     feasible ``W`` after about ``|W*| + 1`` steps, or proves the QP
     infeasible (a violated row in the span of ``W`` whose multipliers
     cannot make room for it).
* The certificate does not trust the search's arithmetic: ``(z, lam)`` is
  recomputed from ``W`` in the scaled variables ``y = R z`` (``H = R'R``,
  cost ``1/2 |y - y0|^2``) as an orthogonal projection, ``N' = QR`` by
  Gram-Schmidt run twice, ``y = y0 - Q (Q'y0 - R^-T b)``, ``R lam = Q'y0 -
  R^-T b``; unlike the normal equations it loses accuracy with ``cond(N)``,
  not ``cond(N)^2``. The conditions are checked with tolerances no looser
  than daqp's: primal ``g.y - b <= 1e-9 (1 + |b| + |g|_1 |y|_inf)``
  (``g.y = g'z``; daqp accepts ``1e-6``), dual ``lam >= -1e-12 (1 + max
  |lam|)`` (daqp: ``1e-12``). Variables on an active simple bound are set
  to the bound exactly, as daqp does. The active rows must also be well
  conditioned: each keeps at least ``CONDITION_LIMIT = 1e-4`` of its norm
  after projection on the others. Worse conditioned QPs are where daqp
  itself becomes unreliable (measured: with a slack column ``-h``,
  ``h ~ 5e-5``, in use, daqp reported "infeasible" for a feasible QP and
  the controller fell back), so they go to the single path, whose answer is
  the reference.

States without a certificate -- the QP is infeasible (conflicting keep
rows, ``strict`` mode), degenerate or ill-conditioned so that no candidate
passes, or the search hit its iteration cap -- are re-solved one at a time by
the controller's own path, ``Controller.step(t, x)``, so their input and
diagnostics (including the documented least-violation fallback) are those of
the single path by construction. :attr:`BatchInfo.single` marks them.

The ``paper`` formulation has a singular Hessian (the free gains ``a`` and
``lam`` carry no cost), so neither the certificate's uniqueness argument nor
the linear solves apply; :func:`step_batch` routes it through
``Controller.step`` state by state (same results, no speed-up).

:func:`simulate_batch` runs the sampled-data loop of
:func:`stlqp.sim.simulate.simulate` for ``N`` initial conditions together: one
:func:`step_batch` per control instant, then the exact zero-order-hold step
for linear models (the same ``Phi``, ``Gamma`` as ``simulate``) or RK4 on the
whole batch with vectorised ``f`` and ``g``.

Results agree with the one-at-a-time path to rounding (``tests/test_batch.py``
checks ``1e-9`` relative to ``max(1, |u|)``; typically ``1e-13``): both
solve the KKT system of the same active set. Closed loops agree to the
same level per control period; over many periods a sensitive controller
(multipliers of ``1e3`` and more, fallback steps) amplifies such rounding
differences as it amplifies any perturbation -- daqp's own answers differ
at that level depending on its warm start.

Performance (``python benchmarks/bench_batch.py`` measures both paths in one
run, on the 2-core machine): 10,000 states of the scenario-2 QP in about
9 ms against about 115 ms one at a time (12-15x); the closed loop of 200
initial conditions about 8x faster than ``simulate`` run one by one (there
each batch is small, so NumPy's per-call cost and building one ``StepInfo``
per state and step weigh more).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from functools import partial
from itertools import repeat
from collections.abc import Sequence
from typing import NamedTuple, overload
import numpy as np
from numpy.typing import ArrayLike, NDArray
from stlqp.control.controller import SLACK_TOLERANCE, Controller
from stlqp.data.runs import StepInfo
from stlqp.models.dynamics import ControlAffine
from stlqp.control.qp import INF, QPLayout
from stlqp.data.runs import QPStats
from stlqp.control.batchqp import SharedStructure, active_sets, prepare_structure, solve_rows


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


def _as_states(controller: Controller, X: ArrayLike) -> NDArray[np.float64]:
    X = np.asarray(X, dtype=float)
    n = controller.system.state_dim
    if X.ndim != 2 or X.shape[1] != n:
        raise ValueError(f"states must have shape (N, {n}), got {X.shape}")
    return X


class _LieData(NamedTuple):
    """What the Lie derivatives need at a batch of states, computed once for all rows.

    ``fX`` (N, n) or None (no drift), ``gX`` (N, n, m) or ``B`` (n, m) for a
    linear model, or None for the identity input matrix.
    """

    fX: NDArray[np.float64] | None
    gX: NDArray[np.float64] | None
    linear_B: bool


def _lie_data(system: ControlAffine, X: NDArray[np.float64]) -> _LieData:
    """``f`` and ``g`` at ``X`` (``system.drift``, ``system.input_matrix``), or the linear model's matrices.

    Linear models use ``(A, B)`` as ``Controller`` does: no calls of ``f`` and
    ``g``, no drift term when ``A = 0``, ``L_g h = dh/dx`` when ``B = I``.
    """
    linear = system.linear
    if linear is None:
        return _LieData(system.drift(X), system.input_matrix(X), False)
    A_lin, B_lin = linear
    identity = B_lin.shape[0] == B_lin.shape[1] and np.array_equal(B_lin, np.eye(B_lin.shape[0]))
    return _LieData(X @ A_lin.T if np.any(A_lin) else None, None if identity else B_lin, True)


def _lie_row(data: _LieData, grad: NDArray[np.float64]) -> tuple[NDArray | None, NDArray[np.float64]]:
    """``L_f h`` (N,) (None: zero) and ``L_g h`` (m, N) of one row's gradients ``grad`` (N, n)."""
    lf = None if data.fX is None else np.einsum("sa,sa->s", grad, data.fX)
    if data.gX is None:
        lg = grad.T
    elif data.linear_B:
        lg = data.gX.T @ grad.T
    else:
        lg = np.einsum("sa,saj->js", grad, data.gX)
    return lf, lg


def _task_rows(controller: Controller, k: int, t: float, X: NDArray[np.float64]) -> _TaskRows:
    """Task rows of phase ``k`` for every state, by the formulas of ``Controller.assemble``."""
    plan = controller.plan(k)
    layout = plan.layout
    N = X.shape[0]
    p, m, nv = layout.n_keep, layout.input_dim, layout.n_var
    n_task = layout.n_task_rows
    h = np.empty((n_task, N))
    lf = np.zeros((n_task, N))
    A = np.zeros((n_task, nv, N))
    data = _lie_data(controller.system, X)
    for i, region in enumerate(plan.sets):
        value, gradient = region.value_and_gradient(X)
        h[i] = value
        lf_i, A[i, :m] = _lie_row(data, np.asarray(gradient, dtype=float).reshape(N, -1))
        if lf_i is not None:
            lf[i] = lf_i
    if not math.isfinite(float(h.sum() + lf.sum())):
        bad = ~(np.isfinite(h).all(axis=0) & np.isfinite(lf).all(axis=0))
        first = int(np.flatnonzero(bad)[0])
        raise FloatingPointError(
            f"non-finite set value or Lie derivative at t = {t}, x = {X[first].tolist()} (state {first})"
        )
    lg = A[:, :m]  # the v columns of the task rows are L_g h (both formulations)
    b = np.empty((n_task, N))
    lam = controller.options.cbf_gain
    if layout.formulation == "sound":
        # keep rows (CBF, fixed gain): Lf h + Lg h v <= -lam h
        b[:p] = -lf[:p] - lam * h[:p]
        slack_cols = plan.slack_list
        for j, g in enumerate(plan.gains):
            i = p + j
            hj = h[i]
            outside = hj > 0.0
            hp = np.where(outside, hj, 0.0)
            # PT-CLF with slack delta [h]+ outside the target, CBF row inside
            clf = -lf[i] - g.a1 * hp**g.gamma1 - g.a2 * hp**g.gamma2
            cbf = -lf[i] - lam * hj
            b[i] = np.where(outside, clf, cbf)
            if slack_cols:
                A[i, slack_cols[j]] = np.where(outside, -hj, 0.0)
    else:
        # paper QP u P2: Lg v + lam_k h_k <= -Lf ; Lg v + a1 [h]+^g1 + a2 [h]+^g2 <= -Lf
        for i in range(p):
            A[i, layout.lam_columns[i]] = h[i]
        for j, g in enumerate(plan.gains):
            i = p + j
            hp = np.maximum(0.0, h[i])
            A[i, layout.gain_columns[j, 0]] = hp**g.gamma1
            A[i, layout.gain_columns[j, 1]] = hp**g.gamma2
        b[:] = -lf
    return _TaskRows(h, lf, lg, A, b)


def assemble_batch(controller: Controller, t: float, X: ArrayLike) -> BatchQP:
    """The QPs of ``controller`` at time ``t`` for every state of ``X``.

    Row for row the same numbers as :meth:`Controller.assemble` (both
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
    """Diagnostics of :func:`step_batch`, one entry per state (cf. :class:`StepInfo`).

    Attributes
    ----------
    phase : int
        Phase index shared by all states (-1 after the last phase).
    status_code : ndarray of int8, shape (N,)
        Index into :data:`STATUS_NAMES`: 0 optimal, 1 relaxed, 2 fallback.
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
        """:attr:`phase` per state (the same for all: the states share the time)."""
        return np.full(self.status_code.shape[0], self.phase, dtype=np.intp)

    @property
    def n_single(self) -> int:
        """Number of states re-solved one at a time."""
        return int(np.count_nonzero(self.single))

    def __len__(self) -> int:
        return int(self.status_code.shape[0])

    def step_info(self, i: int) -> StepInfo:
        """The :class:`StepInfo` of state ``i`` (what ``Controller.step`` reports)."""
        return StepInfo(
            self.phase, STATUS_NAMES[int(self.status_code[i])], self.solver_status[i], self.slack[i],
            self.settling_bounds[i], self.multipliers[i], self.conflicting[i], float(self.solve_time[i]),
        )

    def step_infos(self) -> list[StepInfo]:
        """:meth:`step_info` of every state."""
        names = [STATUS_NAMES[c] for c in self.status_code.tolist()]
        fields = zip(
            repeat(self.phase), names, self.solver_status, self.slack, self.settling_bounds, self.multipliers,
            self.conflicting, self.solve_time.tolist(),
        )
        return list(map(partial(tuple.__new__, StepInfo), fields))  # StepInfo(*f) without its Python __new__


class BatchSteps(Sequence[StepInfo]):
    """The controller diagnostics of one state of a :func:`simulate_batch` run.

    A read-only sequence of :class:`StepInfo`, one per control instant, like
    ``Trajectory.steps`` of :func:`stlqp.sim.simulate.simulate`, but kept as the
    batch's per-instant :class:`BatchInfo` arrays (shared by all states of the
    batch) and built into a ``StepInfo`` only when an entry is read. One
    ``StepInfo`` per state and instant cost about 3 GB for 250 starts over
    16,000 instants (and a third of a sweep's time). :meth:`qp_stats` is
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
        QPStats(int(n_solved[s]), int(failures[s]), int(relaxed[s]), float(median[s]), float(largest[s]),
                float(max_slack[s]), tuple(conflicts[s]))
        for s in range(N)
    ]


def _settling_with_slack(g, delta: NDArray[np.float64]) -> NDArray[np.float64]:
    """``FixedTimeGains.settling_bound_with_slack`` for an array of ``delta >= 0`` (same formula)."""
    a1, a2, mu = g.a1, g.a2, g.mu
    disc = 4.0 * a1 * a2 - delta * delta
    pos = disc > 0.0
    k1 = np.sqrt(np.where(pos, disc, 1.0)) / (2.0 * a1)
    k2 = -delta / (2.0 * a1)
    bound = mu / (a1 * k1) * (math.pi / 2.0 - np.arctan(k2 / k1))
    return np.where(pos, bound, np.inf)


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
        k, code, tuple(i.solver_status for i in infos), slack, bounds, mult,
        tuple(i.conflicting for i in infos), np.array([i.solve_time for i in infos], dtype=float).reshape(N),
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
    solver of the module docstring. States the batch solver does not
    certify (infeasible QPs, degenerate ones, active rows conditioned worse
    than ``1 / CONDITION_LIMIT``) are re-solved with ``controller.step``, in
    order, so they get exactly the single path's input and fallback
    (``info.single``). The ``paper`` formulation (singular Hessian) goes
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
        Per-state diagnostics; ``info.step_info(i)`` is state ``i``'s :class:`StepInfo`.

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
    """:func:`step_batch`, trying the active sets of ``hint`` first.

    Also returns the hint for a next step from states close to these (the
    most frequent active sets among up to ``_HINT_SAMPLE`` of the states), or
    ``None`` when ``want_hint`` is False. Without ``refresh`` the given hint
    is passed on when its active sets settled every state. ``prepared``
    (the caller's, per phase) keeps the state-independent solver data
    between calls.
    """
    N = X.shape[0]
    m = controller.system.input_dim
    k = controller.phase_index(t)
    if k < 0:
        u = controller.step(t, X[0])[0] if N else np.zeros(m)
        idle = BatchInfo(
            -1, np.zeros(N, dtype=np.int8), ("no phase",) * N, np.zeros((N, 0)), np.zeros((N, 0)),
            np.zeros((N, 0)), ((),) * N, np.zeros(N), np.zeros(N, dtype=bool),
        )
        return np.repeat(np.asarray(u, dtype=float)[None], N, axis=0), idle, None
    plan = controller.plan(k)
    layout = plan.layout
    nv, n_task, r = layout.n_var, layout.n_task_rows, layout.n_reach
    if (
        N == 0
        or n_task == 0  # nothing to solve: Controller.step's least-norm input, "no task rows"
        or layout.formulation != "sound"
        or np.any(layout.sense)
        or np.any(layout.blower[nv : nv + n_task] > -INF)
    ):
        U, info = _single_path(controller, t, X, k, n_task, r)
        return U, info, None
    rows = _task_rows(controller, k, t, X)
    start = time.perf_counter()
    shared = prepared.get(k) if prepared is not None else None
    Ac, bc = _shared_rows(layout)
    if shared is None:
        shared = prepare_structure(layout.H, layout.cost, Ac, bc, n_task)
        if prepared is not None:
            prepared[k] = shared
    candidates = hint[1] if hint is not None and hint[0] == k else ()
    res = solve_rows(layout.H, layout.cost, rows.A, rows.b, Ac, bc, candidates=candidates, shared=shared)
    elapsed = time.perf_counter() - start
    ok = res.ok
    U = res.z[:, :m].copy()
    code = np.zeros(N, dtype=np.int8)
    bounds = np.repeat(plan.base_bounds[None], N, axis=0)
    if plan.slack_list:
        slack = res.z[:, m:].copy()  # slack columns are the last ones (qp.build_layout)
        relaxed = slack.max(axis=1) > SLACK_TOLERANCE
        if relaxed.any():
            code[relaxed] = _RELAXED
            d = np.maximum(slack[relaxed], 0.0)
            slack[relaxed] = d
            bounds[relaxed] = np.stack([_settling_with_slack(g, d[:, j]) for j, g in enumerate(plan.gains)], axis=1)
    else:
        slack = np.zeros((N, r))
    multipliers = np.zeros((N, n_task))
    for kk in range(res.active.shape[0]):
        on = (res.active[kk] >= 0) & (res.active[kk] < n_task)  # task rows are rows 0..n_task-1
        if on.any():
            multipliers[np.flatnonzero(on), res.active[kk, on]] = res.lam[kk, on]
    solve_time = np.full(N, elapsed / max(int(np.count_nonzero(ok)), 1))
    single = ~ok
    next_hint = None
    if want_hint and candidates and not refresh and res.searched == 0:
        next_hint = hint
    elif want_hint:
        sample = np.unique(np.linspace(0, N - 1, min(N, _HINT_SAMPLE)).astype(np.intp))
        next_hint = (k, active_sets(res.active[:, sample], ok[sample]))
    if not single.any():
        info = BatchInfo(k, code, ("optimal",) * N, slack, bounds, multipliers, ((),) * N, solve_time, single)
        return U, info, next_hint
    solver_status = ["optimal"] * N
    conflicting: list[tuple[str, ...]] = [()] * N
    for s in np.flatnonzero(single).tolist():
        u, one = controller.step(t, X[s])
        U[s] = u
        code[s] = STATUS_NAMES.index(one.status)
        solver_status[s] = one.solver_status
        slack[s] = one.slack
        bounds[s] = one.settling_bounds
        multipliers[s] = one.multipliers
        conflicting[s] = one.conflicting
        solve_time[s] = one.solve_time
    info = BatchInfo(k, code, tuple(solver_status), slack, bounds, multipliers, tuple(conflicting), solve_time, single)
    return U, info, next_hint
