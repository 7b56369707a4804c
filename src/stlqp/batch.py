r"""Many states at once: vectorised QP assembly, an exact batched QP solver, batched closed loops.

Problem solved
--------------
Evaluate the feedback law of :class:`stlqp.controller.Controller` for ``N``
states ``x_1..x_N`` at one time ``t`` (so all of them are in the same phase),
with the same result as ``N`` calls of ``Controller.step(t, x_s)``, but with
the per-state Python work replaced by NumPy operations over the batch.
For every state ``s`` the controller's QP (:mod:`stlqp.qp`, ``sound``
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
:func:`stlqp.simulate.simulate` for ``N`` initial conditions together: one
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

from .controller import SLACK_TOLERANCE, Controller, StepInfo
from .dynamics import ControlAffine
from .qp import INF, QPLayout
from .simulate import QPStats, Trajectory, _no_gc_pauses, _zoh_matrices, control_grid

__all__ = [
    "STATUS_NAMES",
    "BatchQP",
    "BatchQPSolution",
    "BatchInfo",
    "BatchSteps",
    "assemble_batch",
    "solve_qp_batch",
    "step_batch",
    "simulate_batch",
]

#: ``BatchInfo.status_code`` values, as the strings of ``StepInfo.status``.
STATUS_NAMES: tuple[str, str, str] = ("optimal", "relaxed", "fallback")
_RELAXED = STATUS_NAMES.index("relaxed")

#: A row ``g.y <= b`` (scaled variables) holds when ``g.y - b <= PRIMAL_TOLERANCE * (1 + |b| + |g|_1 |y|_inf)``.
PRIMAL_TOLERANCE = 1e-9
#: A multiplier is dual feasible when ``lam >= -DUAL_TOLERANCE * (1 + max |lam|)``.
DUAL_TOLERANCE = 1e-12
#: The search adds a row to its active set only when the row's squared norm after projection on
#: the active rows exceeds this fraction of its squared norm (else: dependent on them).
DEPENDENCE_TOLERANCE = 1e-10
#: Smallest relative pivot of the search's Gram matrix of active rows (else: singular, not certified).
PIVOT_TOLERANCE = 1e-13
#: An active set is only certified when each of its rows keeps at least this fraction of its
#: norm after projection on the others (cond ~ 1 / CONDITION_LIMIT). Worse conditioned QPs (a
#: slack column -h with h ~ 1e-5 while the slack is used, nearly parallel rows) are solved
#: by the single path: there daqp's answer (or its "infeasible" and the fallback) is the reference.
CONDITION_LIMIT = 1e-4


# --------------------------------------------------------------------------- assembly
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
    plan = controller._plans[k]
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
    layout = controller._plans[k].layout
    rows = _task_rows(controller, k, t, X)
    N, n_task, nv = X.shape[0], layout.n_task_rows, layout.n_var
    A = np.repeat(layout.A[None], N, axis=0)
    A[:, :n_task] = rows.A.transpose(2, 0, 1)
    bupper = np.repeat(layout.bupper[None], N, axis=0)
    bupper[:, nv : nv + n_task] = rows.b.T
    return BatchQP(k, layout, A, bupper, rows.h.T.copy(), rows.lf.T.copy(), rows.lg.transpose(2, 0, 1).copy())


# --------------------------------------------------------------------------- solver
class BatchQPSolution(NamedTuple):
    """Result of :func:`solve_qp_batch`.

    Attributes
    ----------
    z : ndarray, shape (N, n_var)
        Minimisers (zeros where ``ok`` is False).
    multipliers : ndarray, shape (N, n_rows)
        Lagrange multipliers of the general rows (daqp's sign: positive on an
        active upper bound, negative on an active lower bound; zero off the
        active set).
    ok : ndarray of bool, shape (N,)
        The KKT certificate of the module docstring holds: ``z`` is the optimum.
    iterations : int
        Active-set steps taken (over the whole batch).
    """

    z: NDArray[np.float64]
    multipliers: NDArray[np.float64]
    ok: NDArray[np.bool_]
    iterations: int


class _Certified(NamedTuple):
    """Output of :func:`_solve_rows`: optimum, active rows and their multipliers per state."""

    z: NDArray[np.float64]  # (N, n_var), zeros where not ok
    active: NDArray[np.intp]  # (K, N) row indices, -1 for empty slots
    lam: NDArray[np.float64]  # (K, N) multipliers of the active rows
    ok: NDArray[np.bool_]  # (N,)
    iterations: int
    searched: int  # states that needed the active-set search (not settled by a candidate)


def _spd_solve(S, rhs, M: int) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Solve ``S x = rhs`` for a batch of small symmetric positive definite matrices.

    ``S[i][j]`` (``j <= i`` used) and ``rhs[i]`` are arrays of shape ``(M,)``
    (or broadcastable to it): one matrix per column. LDL' without pivoting,
    looping over the few rows in Python and over the batch in NumPy on
    contiguous rows. Returns the solution ``(K, M)`` and the mask of matrices
    whose pivots all exceed ``PIVOT_TOLERANCE`` times their diagonal entry;
    the others are singular to working precision, their solution meaningless.
    """
    K = len(rhs)
    ok = np.ones(M, dtype=bool)
    L = [[None] * K for _ in range(K)]
    D = []
    for j in range(K):
        d = S[j][j]
        for k in range(j):
            d = d - L[j][k] * L[j][k] * D[k]
        good = d > PIVOT_TOLERANCE * S[j][j]  # S[j][j] = |n_j|^2 >= 0
        if not np.all(good):
            ok &= good
            d = np.where(good, d, 1.0)
        D.append(d)
        for i in range(j + 1, K):
            s = S[i][j]
            for k in range(j):
                s = s - L[i][k] * L[j][k] * D[k]
            L[i][j] = s / d
    y = []
    for i in range(K):
        v = rhs[i]
        for k in range(i):
            v = v - L[i][k] * y[k]
        y.append(v)
    x = np.empty((K, M))
    for i in reversed(range(K)):
        v = y[i] / D[i]
        for k in range(i + 1, K):
            v = v - L[k][i] * x[k]
        x[i] = v
    return x, ok


def _first(mask: NDArray[np.bool_]) -> NDArray[np.intp]:
    """Index of the first True along axis 0 of a small ``(K, M)`` mask (``K`` if none)."""
    K = mask.shape[0]
    out = np.full(mask.shape[1], K, dtype=np.intp)
    for k in reversed(range(K)):
        out = np.where(mask[k], k, out)
    return out


@dataclass(frozen=True)
class _Shared:
    """The state-independent part of a batch of QPs, in the scaled variables ``y = R z`` (``H = R'R``).

    The cost is ``1/2 |y - y0|^2``. Rows ``0..qv-1`` depend on the state;
    rows ``qv..q-1`` are shared: ``Gc`` (qc, n_var), ``bc`` (qc,). ``table``
    and ``btab`` hold the shared rows by row index (zeros for the others,
    and for the index ``q``, used for empty slots); ``sparse`` lists the
    nonzeros ``(a, g_a)`` of each shared row; ``coordinate`` lists shared
    rows ``+-e_i . z <= b`` (simple bounds) as ``(row, i, sign)``; ``start``
    is the first active set of the search ``(y, slots, rows, lam, Gram)``.
    """

    Rinv: NDArray[np.float64]
    rdiag: NDArray[np.float64] | None  # diagonal of Rinv when H is diagonal
    y0: NDArray[np.float64]
    Gc: NDArray[np.float64]
    bc: NDArray[np.float64]
    table: NDArray[np.float64]
    btab: NDArray[np.float64]
    coordinate: tuple[tuple[int, int, float], ...]
    start: tuple[NDArray, NDArray, NDArray, NDArray, NDArray]
    sparse: tuple[tuple[tuple[int, float], ...], ...]
    qv: int
    cut: tuple[float, ...]  # per shared row: b + PRIMAL_TOLERANCE (1 + |b|)
    absrow: tuple[float, ...]  # per shared row: PRIMAL_TOLERANCE |g|_1

    @property
    def q(self) -> int:
        return int(self.btab.shape[0]) - 1

    @property
    def nv(self) -> int:
        return int(self.y0.shape[0])

    def shared_dot(self, ci: int, y: NDArray[np.float64]) -> NDArray[np.float64]:
        """``g . y`` for shared row ``ci`` (counted among the shared rows) and ``y`` (nv, M)."""
        terms = self.sparse[ci]
        if not terms:
            return np.zeros(y.shape[1])
        a, g = terms[0]
        v = g * y[a]
        for a, g in terms[1:]:
            v = v + g * y[a]
        return v


class _StateRows(NamedTuple):
    """The state rows of a batch in the scaled variables, batch axis last."""

    G: NDArray[np.float64]  # (qv, nv, M)
    b: NDArray[np.float64]  # (qv, M)
    cut: NDArray[np.float64]  # (qv, M): b + PRIMAL_TOLERANCE (1 + |b|)
    absrow: NDArray[np.float64]  # (qv, M): PRIMAL_TOLERANCE |g|_1

    def take(self, idx: NDArray[np.intp]) -> "_StateRows":
        """The states ``idx``."""
        return _StateRows(*(np.take(a, idx, axis=-1) for a in self))


@dataclass(frozen=True)
class _ScaledRows:
    """A batch of QPs: the shared part and the state rows ``rows`` (all states)."""

    shared: _Shared
    rows: _StateRows


def _prepare(H: NDArray[np.float64], c: NDArray[np.float64], Ac: NDArray[np.float64], bc: NDArray[np.float64], qv: int) -> _Shared:
    """:class:`_Shared` of ``min 1/2 z'Hz + c'z`` with shared rows ``Ac z <= bc`` after ``qv`` state rows."""
    nv = H.shape[0]
    qc = Ac.shape[0]
    hd = np.diag(H).copy()
    diagonal = not np.any(H - np.diag(hd))
    Rinv = np.diag(1.0 / np.sqrt(hd)) if diagonal else np.linalg.inv(np.linalg.cholesky(H).T)
    Gc = Ac @ Rinv
    y0 = -(Rinv.T @ c)
    table = np.zeros((nv, qv + qc + 1))  # the last column: a zero row (empty slots)
    table[:, qv : qv + qc] = Gc.T
    btab = np.zeros(qv + qc + 1)
    btab[qv : qv + qc] = bc
    coordinate = []
    for ci in range(qc):
        nz = np.flatnonzero(Ac[ci])
        if nz.size == 1 and abs(Ac[ci, nz[0]]) == 1.0 and np.isfinite(bc[ci]):
            coordinate.append((qv + ci, int(nz[0]), float(Ac[ci, nz[0]])))
    # start: y0, and with a diagonal H its clipping to the simple bounds (coordinate
    # rows): a KKT point of that active set with multipliers >= 0, as Goldfarb-Idnani needs
    K = nv
    y_s = y0.copy()
    slot_s = np.full(K, -1, dtype=np.intp)
    Ns_s = np.zeros((K, nv))
    lam_s = np.zeros(K)
    if diagonal:
        z0 = -c / hd
        for row, i, sign in coordinate:
            if sign * z0[i] > btab[row] and slot_s[i] < 0:
                bound = sign * btab[row]
                slot_s[i] = row
                Ns_s[i] = table[:, row]
                lam_s[i] = hd[i] * abs(z0[i] - bound)
                y_s[i] = bound * math.sqrt(hd[i])
    S_s = Ns_s @ Ns_s.T + np.diag((slot_s < 0).astype(float))
    sparse = tuple(tuple((int(a), float(row[a])) for a in np.flatnonzero(row)) for row in Gc)
    bc = np.asarray(bc, dtype=float)
    cut = tuple((bc + PRIMAL_TOLERANCE * (1.0 + np.abs(bc))).tolist())
    absrow = tuple((PRIMAL_TOLERANCE * np.abs(Gc).sum(axis=1)).tolist())
    return _Shared(
        Rinv, np.diag(Rinv).copy() if diagonal else None, y0, Gc, bc, table, btab,
        tuple(coordinate), (y_s, slot_s, Ns_s, lam_s, S_s), sparse, qv, cut, absrow,
    )


def _scale(shared: _Shared, Av: NDArray[np.float64], bv: NDArray[np.float64]) -> _ScaledRows:
    """The state rows ``Av`` (qv, n_var, N) in the scaled variables, with the shared part."""
    if shared.rdiag is not None:
        Gv = Av * shared.rdiag[None, :, None]
    else:
        Gv = np.ascontiguousarray(np.einsum("qjm,ji->qim", Av, shared.Rinv))
    cut = bv + PRIMAL_TOLERANCE * (1.0 + np.abs(bv))
    absrow = np.abs(Gv).sum(axis=1)
    absrow *= PRIMAL_TOLERANCE
    return _ScaledRows(shared, _StateRows(Gv, bv, cut, absrow))


def _rows_of(P: _Shared, rows: NDArray[np.intp], S: _StateRows) -> tuple[NDArray, NDArray]:
    """Row ``rows[s]`` of each state ``s`` of ``S``: ``(nv, M)`` and its bound ``(M,)``."""
    Gs, bs = S.G, S.b
    nv = P.nv
    g = np.empty((nv, rows.shape[0]))
    for a in range(nv):
        g[a] = P.table[a][rows]
    bb = P.btab[rows]
    for i in range(P.qv):
        w = np.flatnonzero(rows == i)
        if w.size:
            for a in range(nv):
                g[a][w] = Gs[i, a][w]
            bb[w] = bs[i][w]
    return g, bb


def _primal_ok(P: _Shared, S: _StateRows, y: NDArray) -> NDArray[np.bool_]:
    """Every row holds at ``y``: ``g.y - b <= PRIMAL_TOLERANCE (1 + |b| + |g|_1 |y|_inf)``."""
    ymax = np.abs(y).max(axis=0)
    ok = np.ones(y.shape[1], dtype=bool)
    nv = P.nv
    for i in range(P.qv):
        G = S.G[i]
        e = G[0] * y[0]
        for a in range(1, nv):
            e = e + G[a] * y[a]
        e -= S.cut[i]
        e -= S.absrow[i] * ymax
        ok &= e <= 0.0
    for ci, (cut, absrow) in enumerate(zip(P.cut, P.absrow)):
        if not math.isinf(cut):
            ok &= P.shared_dot(ci, y) - absrow * ymax <= cut
    return ok


def _finish(P: _Shared, W, y: NDArray, lw: NDArray, pivots_ok, S: _StateRows):
    """Certificate checks and ``z`` for the active sets ``W``: ``(good, z, lam)``.

    ``W`` is ``(K, M)`` per state, or one tuple of rows shared by all states.
    """
    primal = _primal_ok(P, S, y)
    dual = (lw >= -DUAL_TOLERANCE * (1.0 + np.abs(lw).max(axis=0))).all(axis=0)
    z = y * P.rdiag[:, None] if P.rdiag is not None else P.Rinv @ y  # (nv, M)
    for row, i, sign in P.coordinate:  # active simple bounds hold exactly, as in daqp
        if isinstance(W, tuple):
            if row in W:
                z[i] = sign * P.btab[row]
            continue
        on = W[0] == row
        for k in range(1, W.shape[0]):
            on |= W[k] == row
        if on.any():
            z[i][on] = sign * P.btab[row]
    good = primal & dual & pivots_ok & np.isfinite(z).all(axis=0)
    return good, z, lw


def _project(ns: list, bb: list, y0: NDArray[np.float64], M: int):
    """Minimiser of ``|y - y0|^2`` subject to ``n_k . y = b_k`` for every state, and its multipliers.

    ``ns[k]`` is row ``k``: an ``(nv, M)`` array (one row per state) or a
    tuple of floats (a row shared by all states); ``bb[k]`` its bound, an
    ``(M,)`` array or a float. A zero row is an empty slot (no constraint,
    multiplier 0). Orthogonal factorisation ``N' = Q R`` by Gram-Schmidt run
    twice (Giraud, Langou, Rozloznik 2005: "twice is enough" for
    orthogonality to working precision), shared rows first so that their
    part is scalar arithmetic; then ``y = y0 - Q (Q'y0 - R^-T b)`` and
    ``R lam = Q'y0 - R^-T b``. Unlike the normal equations
    ``(N N') lam = N y0 - b``, this loses accuracy with ``cond(N)``, not
    ``cond(N)^2``. Returns ``(y (nv, M), lam (K, M), well_posed (M,))``;
    ``well_posed`` is False where some nonzero row keeps less than
    ``CONDITION_LIMIT`` of its norm after projection on the rows before it
    (dependent or ill-conditioned rows).
    """
    K, nv = len(ns), len(y0)
    order = sorted(range(K), key=lambda k: not isinstance(ns[k], tuple))  # shared rows first
    ok = np.ones(M, dtype=bool)
    Q: list[list] = []  # per factor row: nv components, floats (shared part) or (M,) arrays
    R = [[0.0] * K for _ in range(K)]
    tiny = CONDITION_LIMIT * CONDITION_LIMIT

    def dot(u: list, v: list):
        s = 0.0
        for ua, va in zip(u, v):
            if not (isinstance(ua, float) and ua == 0.0) and not (isinstance(va, float) and va == 0.0):
                s = s + ua * va
        return s

    for j, k in enumerate(order):
        row = ns[k]
        v = [float(c) for c in row] if isinstance(row, tuple) else [row[a] for a in range(nv)]
        norm0 = dot(v, v)
        for _ in range(2):
            for i in range(j):
                r = dot(Q[i], v)
                if isinstance(r, float) and r == 0.0:
                    continue
                R[i][j] = R[i][j] + r
                v = [va if (isinstance(qa, float) and qa == 0.0) else va - r * qa for va, qa in zip(v, Q[i])]
        rr = dot(v, v)
        if isinstance(rr, float):  # a shared row, independent of the other shared ones or not
            if norm0 > 0.0 and rr <= tiny * norm0:
                ok[:] = False
            good = rr > tiny * norm0
            rjj = math.sqrt(rr) if good else 1.0
            Q.append([c / rjj if good else 0.0 for c in v])
        else:
            present = norm0 > 0.0
            good = rr > tiny * norm0
            ok &= good | ~present
            rjj = np.where(good, np.sqrt(np.where(good, rr, 1.0)), 1.0)
            scale = np.where(good, 1.0 / rjj, 0.0)
            Q.append([c * scale for c in v])
        R[j][j] = rjj
    w: list = []  # R' w = b (in factor order)
    for j, k in enumerate(order):
        s = bb[k]
        for i in range(j):
            s = s - R[i][j] * w[i]
        w.append(s / R[j][j])
    d = [dot(Q[j], [float(c) for c in y0]) - w[j] for j in range(K)]  # Q'y0 - w
    y = np.empty((nv, M))
    for a in range(nv):
        c = float(y0[a])
        for j in range(K):
            qa = Q[j][a]
            if not (isinstance(qa, float) and qa == 0.0):
                c = c - qa * d[j]
        y[a] = c
    lam = np.empty((K, M))
    for j in reversed(range(K)):
        s = d[j]
        for i in range(j + 1, K):
            s = s - R[j][i] * lam[order[i]]
        lam[order[j]] = s / R[j][j]
    return y, lam, ok


def _certify(P: _Shared, W: NDArray[np.intp], S: _StateRows):
    """(y, lam) recomputed from each state's active set ``W`` (K, M; -1 empty), certificate checked."""
    K, M = W.shape
    nv = P.nv
    empty = W < 0
    Nw = np.empty((K, nv, M))
    bw = np.empty((K, M))
    for k in range(K):
        Nw[k], bw[k] = _rows_of(P, np.where(empty[k], P.q, W[k]), S)  # empty: the zero row
    y, lw, independent = _project([Nw[k] for k in range(K)], [bw[k] for k in range(K)], P.y0, M)
    lw[empty] = 0.0
    return _finish(P, W, y, lw, independent, S)


def _certify_fixed(P: _Shared, rows: tuple[int, ...], S: _StateRows):
    """:func:`_certify` with the same active set ``rows`` for every state (dense: no gathers)."""
    M = S.b.shape[1]
    qv, K = P.qv, P.nv
    ns = [S.G[r] if r < qv else tuple(P.table[:, r].tolist()) for r in rows]  # (nv, M) or shared
    bb = [S.b[r] if r < qv else float(P.btab[r]) for r in rows]
    y, lw_k, independent = _project(ns, bb, P.y0, M)
    k = len(rows)
    lw = np.zeros((K, M))
    lw[:k] = lw_k
    good, z, lw = _finish(P, tuple(rows), y, lw, independent, S)
    W = np.full((K, M), -1, dtype=np.intp)
    W[:k] = np.array(rows, dtype=np.intp)[:, None]
    return good, z, lw, W


def _search(P: _Shared, rows: _StateRows, max_iter: int) -> tuple[NDArray[np.bool_], NDArray[np.intp], int]:
    """Goldfarb-Idnani dual active-set search over a batch of states (their ``rows``).

    Returns ``found`` (M,) -- a primal feasible, dual feasible active set was
    reached -- the active sets ``W`` (K, M) and the number of steps. Not found:
    the QP is infeasible (a violated row in the span of the active rows that
    no multiplier can make room for), the active set became singular, or the
    step cap was hit. Finished states are masked and taken out of the
    arrays once they are many.
    """
    M0 = rows.b.shape[1]
    nv, qv, q, K = P.nv, P.qv, P.q, P.nv
    qc = q - qv
    thr_c = P.cut  # a row holds when g.y <= b + PRIMAL_TOLERANCE (1 + |b|): never looser than the certificate
    y_s, slot_s, Ns_s, lam_s, S_s = P.start
    y = np.repeat(y_s[:, None], M0, axis=1)
    slot = np.repeat(slot_s[:, None], M0, axis=1)
    Ns = np.repeat(Ns_s[:, :, None], M0, axis=2)
    lam = np.repeat(lam_s[:, None], M0, axis=1)
    S = np.repeat(S_s[:, :, None], M0, axis=2)
    run = np.arange(M0)
    alive = np.ones(M0, dtype=bool)
    p = np.full(M0, -1, dtype=np.intp)  # row being added (-1: choose one)
    t_add = np.zeros(M0)  # its multiplier so far
    found = np.zeros(M0, dtype=bool)
    W_out = np.full((K, M0), -1, dtype=np.intp)
    steps = 0
    Gr, br, tr = rows.G, rows.b, rows.cut
    for _ in range(max_iter):
        n_alive = int(np.count_nonzero(alive))
        if n_alive == 0:
            break
        if n_alive < 0.6 * run.size:
            keep = np.flatnonzero(alive)
            run = run[keep]
            Gr, br, tr = (np.take(a, keep, axis=-1) for a in (Gr, br, tr))
            y, slot, Ns, lam, S = (np.take(a, keep, axis=-1) for a in (y, slot, Ns, lam, S))
            p, t_add, alive = p[keep], t_add[keep], alive[keep]
        M = run.size
        need = alive & (p < 0)
        if need.any():
            excess = np.empty((q, M))
            for i in range(qv):
                e = -tr[i]
                for a in range(nv):
                    e = e + Gr[i, a] * y[a]
                excess[i] = e
            for ci in range(qc):
                excess[qv + ci] = P.shared_dot(ci, y) - thr_c[ci]
            done = need & (excess.max(axis=0) <= 0.0) if q else need
            if done.any():
                w = np.flatnonzero(done)
                found[run[w]] = True
                for k in range(K):
                    W_out[k][run[w]] = slot[k][w]
                alive &= ~done
                if not alive.any():
                    break
            start = np.flatnonzero(need & ~done)
            if start.size:
                p[start] = excess[:, start].argmax(axis=0)  # the most violated row
                t_add[start] = 0.0
        steps += 1
        pc = np.where(alive, p, q)  # finished states: the zero row
        gp, bp = _rows_of(P, pc, _StateRows(Gr, br, tr, tr))
        empty = slot < 0
        # direction: lam_W decreases by r per unit of the new multiplier, y moves by dy
        rhs = np.empty((K, M))
        for k in range(K):
            v = Ns[k, 0] * gp[0]
            for a in range(1, nv):
                v = v + Ns[k, a] * gp[a]
            rhs[k] = v
        rvec, ok = _spd_solve(S, rhs, M)
        dy = -gp
        for k in range(K):
            dy += Ns[k] * rvec[k]
        gg = gp[0] * gp[0]
        gy = gp[0] * y[0]
        for a in range(1, nv):
            gg = gg + gp[a] * gp[a]
            gy = gy + gp[a] * y[a]
        kappa = gg - (rhs * rvec).sum(axis=0)  # |projection of the new row|^2
        sp = np.maximum(gy - bp, 0.0)
        has_free = empty[0].copy()
        for k in range(1, K):
            has_free |= empty[k]
        independent = (kappa > DEPENDENCE_TOLERANCE * gg) & has_free
        t_full = np.where(independent, sp / np.where(independent, kappa, 1.0), np.inf)
        t_part = np.full(M, np.inf)
        j_part = np.zeros(M, dtype=np.intp)
        for k in range(K):
            blocks = ~empty[k] & (rvec[k] > 0.0)
            if blocks.any():
                ratio = np.where(blocks, lam[k] / np.where(blocks, rvec[k], 1.0), np.inf)
                j_part = np.where(ratio < t_part, k, j_part)
                t_part = np.minimum(t_part, ratio)
        stuck = alive & (~ok | (np.isinf(t_full) & np.isinf(t_part)))
        go = alive & ~stuck
        full = go & (t_full <= t_part)
        partial = go & ~full
        tau = np.where(full, t_full, np.where(partial, t_part, 0.0))
        y += dy * tau
        lam -= rvec * tau
        np.maximum(lam, 0.0, out=lam)
        t_add += tau
        if partial.any():  # the blocking row leaves the active set
            for k in range(K):
                w = np.flatnonzero(partial & (j_part == k))
                if not w.size:
                    continue
                slot[k][w] = -1
                lam[k][w] = 0.0
                for a in range(nv):
                    Ns[k, a][w] = 0.0
                for l in range(K):
                    S[k, l][w] = 0.0
                    S[l, k][w] = 0.0
                S[k, k][w] = 1.0
        if full.any():  # the new row joins it; its Gram entries are the rhs just used
            fk = _first(empty)
            for k in range(K):
                w = np.flatnonzero(full & (fk == k))
                if not w.size:
                    continue
                slot[k][w] = p[w]
                lam[k][w] = t_add[w]
                for a in range(nv):
                    Ns[k, a][w] = gp[a][w]
                for l in range(K):
                    v = rhs[l][w]
                    S[k, l][w] = v
                    S[l, k][w] = v
                S[k, k][w] = gg[w]
            p[full] = -1
        alive &= ~stuck
    return found, W_out, steps


#: Batches at least this large first learn their common active sets from a sample.
LEARN_BATCH = 1024
#: Sample size for that, and the number of learned active sets tried densely.
_SAMPLE, _CANDIDATES = 64, 8


def _active_sets(W: NDArray[np.intp], ok: NDArray[np.bool_], limit: int = _CANDIDATES) -> tuple[tuple[int, ...], ...]:
    """The most frequent active sets of the states ``ok`` (sorted row tuples), most frequent first.

    Sets held by fewer than 2% of those states are left out; at most ``limit`` are returned.
    """
    cols = np.flatnonzero(ok)
    if not cols.size:
        return ()
    sets = np.sort(W[:, cols], axis=0) + 1  # empty slots (-1) first, as 0
    base = int(sets.max()) + 1
    key = sets[0].astype(np.int64)
    for k in range(1, sets.shape[0]):
        key = key * base + sets[k]
    keys, first, counts = np.unique(key, return_index=True, return_counts=True)
    threshold = max(1, int(0.02 * cols.size))
    order = np.argsort(-counts, kind="stable")[:limit]
    return tuple(
        tuple(int(r) - 1 for r in sets[:, first[i]] if r > 0) for i in order.tolist() if counts[i] >= threshold
    )


def _solve_rows(
    H: NDArray[np.float64],
    c: NDArray[np.float64],
    Av: NDArray[np.float64],
    bv: NDArray[np.float64],
    Ac: NDArray[np.float64],
    bc: NDArray[np.float64],
    *,
    candidates: tuple[tuple[int, ...], ...] = (),
    max_iter: int | None = None,
    shared: _Shared | None = None,
) -> _Certified:
    """``min 1/2 z'Hz + c'z  s.t.  Av_s z <= bv_s,  Ac z <= bc`` for every state ``s``, certified.

    Rows ``0..qv-1`` depend on the state, stored batch axis last (``Av``
    (qv, n_var, N), ``bv`` (qv, N)); rows ``qv..`` are shared (``Ac``
    (qc, n_var), ``bc`` (qc,): input limits, simple bounds); ``b = inf`` is
    no bound. ``H`` must be symmetric positive definite.

    Order of work (each answer is certified the same way, so the order only
    changes the speed): the active sets in ``candidates`` are tried for all
    states at once (dense arithmetic, no gathers); without candidates, a
    large batch first solves a sample and takes its most frequent active sets
    as candidates; the states left run the Goldfarb-Idnani search
    (:func:`_search`), whose active sets are then certified.
    """
    qv, nv, N = Av.shape
    K = nv
    if shared is None:
        shared = _prepare(H, c, Ac, bc, qv)
    P = _scale(shared, Av, bv)
    if max_iter is None:
        max_iter = 3 * (shared.q + nv) + 10
    z_out = np.zeros((nv, N))
    lam_out = np.zeros((K, N))
    active = np.full((K, N), -1, dtype=np.intp)
    ok_out = np.zeros(N, dtype=bool)
    steps = 0

    def record(idx, good, z, lw, W) -> None:
        sel = np.flatnonzero(good)
        w = idx[sel]
        ok_out[w] = True
        for a in range(nv):
            z_out[a][w] = z[a][sel]
        for k in range(K):
            lam_out[k][w] = lw[k][sel]
            active[k][w] = W[k][sel]

    todo = np.arange(N)
    cands = tuple(
        rows for rows in candidates
        if len(rows) <= K and len(set(rows)) == len(rows) and all(0 <= r < shared.q for r in rows)
    )
    if not cands and N >= LEARN_BATCH:
        sample = np.linspace(0, N - 1, _SAMPLE).astype(np.intp)
        Rs = P.rows.take(sample)
        found, W, steps = _search(shared, Rs, max_iter)
        good = np.zeros(sample.size, dtype=bool)
        if found.any():
            f = np.flatnonzero(found)
            g, z, lw = _certify(shared, W[:, f], Rs.take(f))
            good[f] = g
            record(sample[f], g, z, lw, W[:, f])
        cands = _active_sets(W, good)
        todo = np.setdiff1d(todo, sample[good], assume_unique=True)
    Rt = P.rows.take(todo) if todo.size < N else P.rows
    for rows in cands:
        if todo.size == 0:
            break
        good, z, lw, W = _certify_fixed(shared, rows, Rt)
        if good.any():
            record(todo, good, z, lw, W)
            rest = np.flatnonzero(~good)
            todo = todo[rest]
            Rt = Rt.take(rest)
    searched = int(todo.size)
    if todo.size:
        found, W, n = _search(shared, Rt, max_iter)
        steps += n
        if found.any():
            f = np.flatnonzero(found)
            g, z, lw = _certify(shared, W[:, f], Rt.take(f))
            record(todo[f], g, z, lw, W[:, f])
    return _Certified(z_out.T, active, lam_out, ok_out, steps, searched)


def solve_qp_batch(
    H: ArrayLike,
    cost: ArrayLike,
    A: ArrayLike,
    bupper: ArrayLike,
    blower: ArrayLike,
    *,
    max_iter: int | None = None,
) -> BatchQPSolution:
    """Solve ``N`` strictly convex QPs of one size exactly, with a per-state certificate.

    Each problem is ``min 1/2 z'Hz + c'z  s.t.  blower <= [I; A_s] z <= bupper_s``
    (daqp's convention: the first ``n_var`` bounds are simple bounds on ``z``),
    with ``H`` and ``c`` shared. See the module docstring for the method and
    why a certified answer is the exact optimum. Rows (and bounds) that are
    the same in every state are handled as shared data.

    Parameters
    ----------
    H : array_like, shape (n_var, n_var)
        Symmetric positive definite Hessian.
    cost : array_like, shape (n_var,)
    A : array_like, shape (N, n_rows, n_var)
    bupper, blower : array_like, shape (N, n_var + n_rows) or (n_var + n_rows,)
        Bounds; entries of size ``>= INF`` (1e30) are infinite.
    max_iter : int, optional
        Cap on active-set steps (default ``3 (q + n_var) + 10`` for ``q``
        one-sided constraints); states still running then are not ``ok``.

    Returns
    -------
    BatchQPSolution
        ``ok`` is False for infeasible QPs and for the (rare) states whose
        certificate failed; their ``z`` is zero.

    Raises
    ------
    ValueError
        If ``H`` is not symmetric positive definite or shapes disagree.
    """
    H = np.asarray(H, dtype=float)
    c = np.asarray(cost, dtype=float).reshape(-1)
    A = np.asarray(A, dtype=float)
    if A.ndim != 3:
        raise ValueError(f"A must have shape (N, n_rows, n_var), got {A.shape}")
    N, n_rows, nv = A.shape
    if H.shape != (nv, nv) or c.shape != (nv,):
        raise ValueError(f"H must be ({nv}, {nv}) and cost ({nv},), got {H.shape} and {c.shape}")
    if not np.allclose(H, H.T, rtol=0.0, atol=1e-14 * max(1.0, float(np.abs(H).max()))):
        raise ValueError("H must be symmetric")
    try:
        np.linalg.cholesky(H)
    except np.linalg.LinAlgError:
        raise ValueError("H must be positive definite (use the single-state path otherwise)") from None
    bu = np.broadcast_to(np.asarray(bupper, dtype=float), (N, nv + n_rows))
    bl = np.broadcast_to(np.asarray(blower, dtype=float), (N, nv + n_rows))
    if N == 0:
        return BatchQPSolution(np.zeros((0, nv)), np.zeros((0, n_rows)), np.zeros(0, dtype=bool), 0)
    # one-sided rows g z <= b: general rows (upper, then negated lower), then simple bounds
    G_all = [A[:, j] for j in range(n_rows)] + [-A[:, j] for j in range(n_rows)]
    b_all = [bu[:, nv + j] for j in range(n_rows)] + [-bl[:, nv + j] for j in range(n_rows)]
    kinds = [(j, 1.0) for j in range(n_rows)] + [(j, -1.0) for j in range(n_rows)]
    eye = np.eye(nv)
    for i in range(nv):
        G_all += [np.broadcast_to(eye[i], (N, nv)), np.broadcast_to(-eye[i], (N, nv))]
        b_all += [bu[:, i], -bl[:, i]]
        kinds += [(-1, 1.0), (-1, -1.0)]
    var_G, var_b, var_kind, sh_G, sh_b, sh_kind = [], [], [], [], [], []
    for g, b, kind in zip(G_all, b_all, kinds):
        b = np.where(np.abs(b) >= INF, np.inf, b)
        if np.isinf(b).all():
            continue
        if (g == g[0]).all() and (b == b[0]).all():
            sh_G.append(g[0])
            sh_b.append(b[0])
            sh_kind.append(kind)
        else:
            var_G.append(g)
            var_b.append(b)
            var_kind.append(kind)
    Av = np.stack(var_G, axis=0).transpose(0, 2, 1).copy() if var_G else np.zeros((0, nv, N))
    bv = np.stack(var_b, axis=0) if var_b else np.zeros((0, N))
    Ac = np.array(sh_G).reshape(-1, nv)
    bc = np.array(sh_b, dtype=float).reshape(-1)
    res = _solve_rows(H, c, Av, bv, Ac, bc, max_iter=max_iter)
    row_j = np.array([j for j, _ in var_kind + sh_kind] + [-1], dtype=np.intp)
    row_sign = np.array([sign for _, sign in var_kind + sh_kind] + [0.0])
    multipliers = np.zeros((N, n_rows))
    states = np.arange(N)
    for k in range(res.active.shape[0]):
        j = row_j[res.active[k]]  # empty slots (-1) map to the sentinel -1
        on = j >= 0
        np.add.at(multipliers, (states[on], j[on]), row_sign[res.active[k, on]] * res.lam[k, on])
    return BatchQPSolution(res.z, multipliers, res.ok, res.iterations)


# --------------------------------------------------------------------------- step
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
    ``Trajectory.steps`` of :func:`stlqp.simulate.simulate`, but kept as the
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
        """What ``stlqp.simulate.step_stats`` gives on these steps."""
        return self._stats


def _batch_stats(infos: Sequence[BatchInfo], N: int) -> list[QPStats]:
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
    U, info, _ = _step(controller, t, _as_states(controller, X), None, want_hint=False)
    return U, info


#: What one batch step tells the next: (phase, its most frequent active sets).
_Hint = tuple[int, tuple[tuple[int, ...], ...]]
#: States the hint is learned from.
_HINT_SAMPLE = 256


def _step(
    controller: Controller,
    t: float,
    X: NDArray[np.float64],
    hint: _Hint | None,
    *,
    want_hint: bool = True,
    refresh: bool = True,
    prepared: dict[int, _Shared] | None = None,
) -> tuple[NDArray[np.float64], BatchInfo, _Hint | None]:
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
    plan = controller._plans[k]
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
        shared = _prepare(layout.H, layout.cost, Ac, bc, n_task)
        if prepared is not None:
            prepared[k] = shared
    candidates = hint[1] if hint is not None and hint[0] == k else ()
    res = _solve_rows(layout.H, layout.cost, rows.A, rows.b, Ac, bc, candidates=candidates, shared=shared)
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
        next_hint = (k, _active_sets(res.active[:, sample], ok[sample]))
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


# --------------------------------------------------------------------------- simulation
def _batch_loop(
    controller: Controller,
    system: ControlAffine,
    X: NDArray[np.float64],
    n_steps: int,
    h: float,
    substeps: int,
    control_times: NDArray[np.float64],
    xs: NDArray[np.float64],
    us: NDArray[np.float64],
    infos: list[BatchInfo],
) -> NDArray[np.float64]:
    """The closed loop of :func:`simulate_batch`: fills ``xs``, ``us``, ``infos``; returns the last states."""
    dt = h * substeps
    if system.linear is not None:
        phi, gamma = _zoh_matrices(system, h)
        phiT, gammaT = phi.T, gamma.T

    def rhs(Y: NDArray[np.float64], U: NDArray[np.float64]) -> NDArray[np.float64]:
        return system.drift(Y) + np.einsum("sij,sj->si", system.input_matrix(Y), U)

    hint: _Hint | None = None
    prepared: dict[int, _Shared] = {}
    for k in range(n_steps):
        tk = control_times[k]
        U, info, hint = _step(controller, float(tk), X, hint, refresh=k % 16 == 0, prepared=prepared)
        infos.append(info)
        if not np.all(np.isfinite(U)):
            raise FloatingPointError(f"controller returned a non-finite input at t = {tk}")
        base = 1 + k * substeps
        if system.linear is not None:
            drive = U @ gammaT
            for i in range(substeps):
                X = X @ phiT + drive
                xs[base + i] = X
        else:
            for i in range(substeps):
                k1 = rhs(X, U)
                k2 = rhs(X + 0.5 * h * k1, U)
                k3 = rhs(X + 0.5 * h * k2, U)
                k4 = rhs(X + h * k3, U)
                X = X + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
                xs[base + i] = X
        if not np.all(np.isfinite(xs[base : base + substeps])):
            raise FloatingPointError(f"the state diverged between t = {tk} and t = {tk + dt}")
        us[k * substeps : (k + 1) * substeps] = U
    return X


def simulate_batch(
    controller: Controller,
    system: ControlAffine,
    X0: ArrayLike,
    t_final: float,
    dt: float = 1e-3,
    *,
    substeps: int = 4,
    t0: float = 0.0,
) -> list[Trajectory]:
    """:func:`stlqp.simulate.simulate` from every row of ``X0``, all stepped together.

    One :func:`step_batch` per control instant, the input held over the
    period, the plant integrated by RK4 with ``substeps`` steps (vectorised
    ``f`` and ``g`` over the batch) or, for linear models, exactly with the
    zero-order-hold matrices ``simulate`` uses. Each control instant first
    tries the active sets most common at the previous one (states move
    little in a period), which only changes the speed: every answer is
    certified as in :func:`step_batch`. The trajectories equal those of
    ``simulate`` run one by one, to rounding (see the module docstring on
    sensitive controllers).

    Parameters
    ----------
    controller : Controller
    system : ControlAffine
        The plant.
    X0 : array_like, shape (N, n)
        Initial states.
    t_final : float
        End time.
    dt : float
        Control period.
    substeps : int
        Integration steps per period.
    t0 : float
        Start time.

    Returns
    -------
    list of Trajectory
        One per initial state, with ``steps`` a :class:`BatchSteps` (the
        ``StepInfo`` per control instant, read from the batch's arrays) and
        ``wall_time`` the batch's wall time divided by ``N``.

    Raises
    ------
    FloatingPointError
        If an input or a state becomes non-finite (as ``simulate``).
    """
    X = np.array(X0, dtype=float)
    n, m = system.state_dim, system.input_dim
    if X.ndim != 2 or X.shape[1] != n:
        raise ValueError(f"X0 must have shape (N, {n}), got {X.shape}")
    if not np.all(np.isfinite(X)):
        raise ValueError("X0 must be finite")
    n_steps, h = control_grid(dt, t0, t_final, substeps)
    N = X.shape[0]
    xs = np.empty((n_steps * substeps + 1, N, n))
    us = np.empty((n_steps * substeps + 1, N, m))
    xs[0] = X
    control_times = t0 + dt * np.arange(n_steps)
    infos: list[BatchInfo] = []
    start = time.perf_counter()
    with _no_gc_pauses():  # as in simulate: no collector passes inside the timed solves
        X = _batch_loop(controller, system, X, n_steps, h, substeps, control_times, xs, us, infos)
    us[-1] = us[-2] if n_steps else 0.0
    wall = time.perf_counter() - start
    t = t0 + h * np.arange(n_steps * substeps + 1)
    log = tuple(infos)
    stats = _batch_stats(log, N)
    return [
        Trajectory(
            t.copy(), np.ascontiguousarray(xs[:, s]), np.ascontiguousarray(us[:, s]), control_times.copy(),
            BatchSteps(log, s, stats[s]), float(dt), wall / max(N, 1),
        )
        for s in range(N)
    ]
