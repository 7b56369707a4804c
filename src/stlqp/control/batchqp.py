"""An exact batched solver for ``N`` strictly convex QPs of one structure.

For every state ``s`` the problem is::

    min_z  1/2 z'Hz + c'z    s.t.   g_i' z <= b_i,   i = 1..q

with ``H`` (positive definite) and ``c`` shared by all states, and rows that
are either shared (input limits, simple bounds) or given per state, batch
axis last.

The answer does not rest on the search that finds it. For each state an
active set ``W`` is turned into ``(z, lam)`` by one equality-constrained
solve and kept only if it passes a KKT certificate: ``g_i'z = b_i`` on
``W``, every row holds, ``lam >= 0`` on ``W``. ``H`` is positive definite,
so a certified ``z`` is the unique minimiser. The active sets come from
candidates tried for all states at once, then from a vectorised
Goldfarb-Idnani dual active-set search. States without a certificate
(infeasible, degenerate or ill-conditioned active rows, step cap) come back
with ``ok`` False, for the caller to solve another way.

Entry points: [`solve_qp_batch`][stlqp.control.batchqp.solve_qp_batch] (daqp's conventions) and
[`solve_rows`][stlqp.control.batchqp.solve_rows] (one-sided rows;
[`prepare_structure`][stlqp.control.batchqp.prepare_structure] builds the shared part once). Why a certified answer is
the optimum, the search, the tolerances: ``docs/batch-solver.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from stlqp.control.qp import INF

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
#: norm after projection on the rows before it in the factorisation (shared rows first;
#: cond ~ 1 / CONDITION_LIMIT). Worse conditioned QPs (a slack column -h with h ~ 1e-5 while
#: the slack is used, nearly parallel rows) are left uncertified, for the caller's own solver.
CONDITION_LIMIT = 1e-4


class BatchQPSolution(NamedTuple):
    """Result of [`solve_qp_batch`][stlqp.control.batchqp.solve_qp_batch].

    Attributes
    ----------
    z : ndarray, shape (N, n_var)
        Minimisers (zeros where ``ok`` is False).
    multipliers : ndarray, shape (N, n_rows)
        Lagrange multipliers of the general rows (daqp's sign: positive on an
        active upper bound, negative on an active lower bound; zero off the
        active set).
    ok : ndarray of bool, shape (N,)
        The KKT certificate (module docstring, docs/batch-solver.md) holds: ``z`` is the optimum.
    iterations : int
        Active-set steps taken (over the whole batch).
    """

    z: NDArray[np.float64]
    multipliers: NDArray[np.float64]
    ok: NDArray[np.bool_]
    iterations: int


class Certified(NamedTuple):
    """Output of [`solve_rows`][stlqp.control.batchqp.solve_rows]: optimum, active rows and their multipliers per
    state."""

    z: NDArray[np.float64]  # (N, n_var), zeros where not ok
    active: NDArray[np.intp]  # (K, N) row indices, -1 for empty slots
    lam: NDArray[np.float64]  # (K, N) multipliers of the active rows
    ok: NDArray[np.bool_]  # (N,)
    iterations: int
    searched: int  # states that needed the active-set search (not settled by a candidate)


def _spd_solve(
    S: NDArray[np.float64], rhs: NDArray[np.float64], M: int
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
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
    L: list[list[Any]] = [[None] * K for _ in range(K)]  # (M,) arrays below the diagonal, set before they are read
    D: list[NDArray[np.float64]] = []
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
    y: list[NDArray[np.float64]] = []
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
class SharedStructure:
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

    def take(self, idx: NDArray[np.intp]) -> _StateRows:
        """The states ``idx``."""
        return _StateRows(*(np.take(a, idx, axis=-1) for a in self))


@dataclass(frozen=True)
class _ScaledRows:
    """A batch of QPs: the shared part and the state rows ``rows`` (all states)."""

    shared: SharedStructure
    rows: _StateRows


def prepare_structure(
    H: NDArray[np.float64], c: NDArray[np.float64], Ac: NDArray[np.float64], bc: NDArray[np.float64], qv: int
) -> SharedStructure:
    """[`SharedStructure`][stlqp.control.batchqp.SharedStructure] of ``min 1/2 z'Hz + c'z`` with shared rows
    ``Ac z <= bc`` after ``qv`` state rows."""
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
    start = _start(y0, -c / hd if diagonal else None, hd, coordinate, table, btab)
    sparse = tuple(tuple((int(a), float(row[a])) for a in np.flatnonzero(row)) for row in Gc)
    bc = np.asarray(bc, dtype=float)
    cut = tuple((bc + PRIMAL_TOLERANCE * (1.0 + np.abs(bc))).tolist())
    absrow = tuple((PRIMAL_TOLERANCE * np.abs(Gc).sum(axis=1)).tolist())
    return SharedStructure(
        Rinv,
        np.diag(Rinv).copy() if diagonal else None,
        y0,
        Gc,
        bc,
        table,
        btab,
        tuple(coordinate),
        start,
        sparse,
        qv,
        cut,
        absrow,
    )


def _start(y0, z0, hd, coordinate, table, btab) -> tuple[NDArray, NDArray, NDArray, NDArray, NDArray]:
    """The search's first active set ``(y, slots, rows, lam, Gram)``, shared by all states.

    ``y0`` (the unconstrained minimiser), and with a diagonal ``H`` (``z0 =
    -c / diag(H)``, else None) its clipping to the simple bounds (the
    ``coordinate`` rows it violates): a KKT point of that active set with
    multipliers ``>= 0``, as Goldfarb-Idnani needs.
    """
    K = nv = y0.shape[0]
    y_s = y0.copy()
    slot_s = np.full(K, -1, dtype=np.intp)
    Ns_s = np.zeros((K, nv))
    lam_s = np.zeros(K)
    if z0 is not None:
        for row, i, sign in coordinate:
            if sign * z0[i] > btab[row] and slot_s[i] < 0:
                bound = sign * btab[row]
                slot_s[i] = row
                Ns_s[i] = table[:, row]
                lam_s[i] = hd[i] * abs(z0[i] - bound)
                y_s[i] = bound * math.sqrt(hd[i])
    S_s = Ns_s @ Ns_s.T + np.diag((slot_s < 0).astype(float))
    return y_s, slot_s, Ns_s, lam_s, S_s


def _scale(shared: SharedStructure, Av: NDArray[np.float64], bv: NDArray[np.float64]) -> _ScaledRows:
    """The state rows ``Av`` (qv, n_var, N) in the scaled variables, with the shared part."""
    if shared.rdiag is not None:
        Gv = Av * shared.rdiag[None, :, None]
    else:
        Gv = np.ascontiguousarray(np.einsum("qjm,ji->qim", Av, shared.Rinv))
    cut = bv + PRIMAL_TOLERANCE * (1.0 + np.abs(bv))
    absrow = np.abs(Gv).sum(axis=1)
    absrow *= PRIMAL_TOLERANCE
    return _ScaledRows(shared, _StateRows(Gv, bv, cut, absrow))


def _rows_of(P: SharedStructure, rows: NDArray[np.intp], Gs: NDArray, bs: NDArray) -> tuple[NDArray, NDArray]:
    """Row ``rows[s]`` of each state ``s`` (state rows ``Gs`` (qv, nv, M), ``bs`` (qv, M)): ``(nv, M)`` and its bound ``(M,)``."""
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


def _primal_ok(P: SharedStructure, S: _StateRows, y: NDArray) -> NDArray[np.bool_]:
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


def _finish(P: SharedStructure, W, y: NDArray, lw: NDArray, pivots_ok, S: _StateRows):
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
    Q, R, ok = _factor(ns, order, nv, M)
    y, lam = _solve_factored(Q, R, order, bb, y0, M)
    return y, lam, ok


def _dot(u: list, v: list):
    """``u . v`` of two factor rows, skipping the components that are the float ``0.0``."""
    s = 0.0
    for ua, va in zip(u, v):
        if not (isinstance(ua, float) and ua == 0.0) and not (isinstance(va, float) and va == 0.0):
            s = s + ua * va
    return s


def _factor(ns: list, order: list[int], nv: int, M: int) -> tuple[list[list], list[list], NDArray[np.bool_]]:
    """``N' = Q R`` of the rows ``ns`` taken in ``order``, by Gram-Schmidt run twice; `_project`'s ``well_posed``.

    ``Q`` has one row per factor row: ``nv`` components, floats (shared
    rows) or ``(M,)`` arrays; a dependent or zero row gets a zero ``Q`` row
    and ``R[j][j] = 1``.
    """
    K = len(ns)
    ok = np.ones(M, dtype=bool)
    Q: list[list] = []
    R: list[list[float | NDArray[np.float64]]] = [[0.0] * K for _ in range(K)]
    tiny = CONDITION_LIMIT * CONDITION_LIMIT
    for j, k in enumerate(order):
        row = ns[k]
        v = [float(c) for c in row] if isinstance(row, tuple) else [row[a] for a in range(nv)]
        norm0 = _dot(v, v)
        for _ in range(2):
            for i in range(j):
                r = _dot(Q[i], v)
                if isinstance(r, float) and r == 0.0:
                    continue
                R[i][j] = R[i][j] + r
                v = [va if (isinstance(qa, float) and qa == 0.0) else va - r * qa for va, qa in zip(v, Q[i])]
        rr = _dot(v, v)
        rjj: float | NDArray[np.float64]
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
    return Q, R, ok


def _solve_factored(Q: list[list], R: list[list], order: list[int], bb: list, y0: NDArray[np.float64], M: int):
    """``y = y0 - Q d`` and ``R lam = d`` with ``d = Q'y0 - R^-T b``: ``(y (nv, M), lam (K, M))`` in row order."""
    K, nv = len(order), len(y0)
    w: list = []  # R' w = b (in factor order)
    for j, k in enumerate(order):
        s = bb[k]
        for i in range(j):
            s = s - R[i][j] * w[i]
        w.append(s / R[j][j])
    d = [_dot(Q[j], [float(c) for c in y0]) - w[j] for j in range(K)]  # Q'y0 - w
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
    return y, lam


def _certify(P: SharedStructure, W: NDArray[np.intp], S: _StateRows):
    """(y, lam) recomputed from each state's active set ``W`` (K, M; -1 empty), certificate checked."""
    K, M = W.shape
    nv = P.nv
    empty = W < 0
    Nw = np.empty((K, nv, M))
    bw = np.empty((K, M))
    for k in range(K):
        Nw[k], bw[k] = _rows_of(P, np.where(empty[k], P.q, W[k]), S.G, S.b)  # empty: the zero row
    y, lw, independent = _project([Nw[k] for k in range(K)], [bw[k] for k in range(K)], P.y0, M)
    lw[empty] = 0.0
    return _finish(P, W, y, lw, independent, S)


def _certify_fixed(P: SharedStructure, rows: tuple[int, ...], S: _StateRows):
    """`_certify` with the same active set ``rows`` for every state (dense: no gathers)."""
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


@dataclass(eq=False)
class _Search:
    """The states of a running `_search`, one column each (batch axis last).

    Finished columns stay (``alive`` False) until `compact` takes them out.
    """

    run: NDArray[np.intp]  # (M,) each column's index among the states searched
    G: NDArray[np.float64]  # (qv, nv, M) state rows
    b: NDArray[np.float64]  # (qv, M) their bounds
    cut: NDArray[np.float64]  # (qv, M) b + PRIMAL_TOLERANCE (1 + |b|)
    y: NDArray[np.float64]  # (nv, M) current point, scaled variables
    slot: NDArray[np.intp]  # (K, M) active row per slot, -1 for an empty slot
    Ns: NDArray[np.float64]  # (K, nv, M) the active rows (zero in empty slots)
    lam: NDArray[np.float64]  # (K, M) their multipliers
    S: NDArray[np.float64]  # (K, K, M) Gram matrix of the active rows (1 on the diagonal of empty slots)
    alive: NDArray[np.bool_]  # (M,) still searching
    p: NDArray[np.intp]  # (M,) row being added, -1: choose one
    t_add: NDArray[np.float64]  # (M,) its multiplier so far

    @classmethod
    def start(cls, P: SharedStructure, rows: _StateRows) -> _Search:
        """Every state at the shared first active set ``P.start``."""
        M = rows.b.shape[1]
        y_s, slot_s, Ns_s, lam_s, S_s = P.start
        return cls(
            np.arange(M),
            rows.G,
            rows.b,
            rows.cut,
            np.repeat(y_s[:, None], M, axis=1),
            np.repeat(slot_s[:, None], M, axis=1),
            np.repeat(Ns_s[:, :, None], M, axis=2),
            np.repeat(lam_s[:, None], M, axis=1),
            np.repeat(S_s[:, :, None], M, axis=2),
            np.ones(M, dtype=bool),
            np.full(M, -1, dtype=np.intp),
            np.zeros(M),
        )

    def compact(self) -> None:
        """Take the finished columns out of every array."""
        keep = np.flatnonzero(self.alive)
        for name in ("run", "G", "b", "cut", "y", "slot", "Ns", "lam", "S", "p", "t_add", "alive"):
            setattr(self, name, np.take(getattr(self, name), keep, axis=-1))


def _search(P: SharedStructure, rows: _StateRows, max_iter: int) -> tuple[NDArray[np.bool_], NDArray[np.intp], int]:
    """Goldfarb-Idnani dual active-set search over a batch of states (their ``rows``).

    Returns ``found`` (M,) -- a primal feasible, dual feasible active set was
    reached -- the active sets ``W`` (K, M) and the number of steps. Not found:
    the QP is infeasible (a violated row in the span of the active rows that
    no multiplier can make room for), the active set became singular, or the
    step cap was hit. Finished states are masked and taken out of the
    arrays once they are many.
    """
    M0 = rows.b.shape[1]
    s = _Search.start(P, rows)
    found = np.zeros(M0, dtype=bool)
    W_out = np.full((P.nv, M0), -1, dtype=np.intp)
    steps = 0
    for _ in range(max_iter):
        n_alive = int(np.count_nonzero(s.alive))
        if n_alive == 0:
            break
        if n_alive < 0.6 * s.run.size:
            s.compact()
        _settle_or_choose(P, s, found, W_out)
        if not s.alive.any():
            break
        steps += 1
        _step(P, s)
    return found, W_out, steps


def _excess(P: SharedStructure, s: _Search) -> NDArray[np.float64]:
    """``g.y - cut`` of every row at the current points (q, M): positive where a row is violated.

    ``cut = b + PRIMAL_TOLERANCE (1 + |b|)``: never looser than the certificate.
    """
    nv, qv = P.nv, P.qv
    excess = np.empty((P.q, s.y.shape[1]))
    for i in range(qv):
        e = -s.cut[i]
        for a in range(nv):
            e = e + s.G[i, a] * s.y[a]
        excess[i] = e
    for ci, cut in enumerate(P.cut):
        excess[qv + ci] = P.shared_dot(ci, s.y) - cut
    return excess


def _settle_or_choose(P: SharedStructure, s: _Search, found: NDArray[np.bool_], W_out: NDArray[np.intp]) -> None:
    """For the states with no row being added: finish those where every row holds, else pick the most violated row.

    Finished states get ``found`` and their active set in ``W_out`` (both
    indexed like the batch searched) and stop being ``alive``.
    """
    need = s.alive & (s.p < 0)
    if not need.any():
        return
    excess = _excess(P, s)
    done = need & (excess.max(axis=0) <= 0.0) if P.q else need
    if done.any():
        w = np.flatnonzero(done)
        found[s.run[w]] = True
        for k in range(W_out.shape[0]):
            W_out[k][s.run[w]] = s.slot[k][w]
        s.alive &= ~done
    start = np.flatnonzero(need & ~done)
    if start.size:
        s.p[start] = excess[:, start].argmax(axis=0)
        s.t_add[start] = 0.0


def _step(P: SharedStructure, s: _Search) -> None:
    """One step towards adding row ``p`` in every running state: a full step (it joins), a partial one, or stuck.

    The new row's multiplier grows by ``tau``; the active multipliers move
    by ``-r tau`` and ``y`` by ``dy tau``. A full step makes the new row
    hold with equality; a partial step stops where an active multiplier
    reaches zero, and that row leaves. A state with neither (a dependent
    row no multiplier blocks: infeasible) or with a singular Gram matrix
    stops searching, not found.
    """
    pc = np.where(s.alive, s.p, P.q)  # finished states: the zero row
    gp, bp = _rows_of(P, pc, s.G, s.b)
    empty = s.slot < 0
    rhs, rvec, ok, dy = _direction(s, gp)
    gg, t_full, t_part, j_part = _step_lengths(s, gp, bp, rhs, rvec, empty)
    stuck = s.alive & (~ok | (np.isinf(t_full) & np.isinf(t_part)))
    go = s.alive & ~stuck
    full = go & (t_full <= t_part)
    partial = go & ~full
    tau = np.where(full, t_full, np.where(partial, t_part, 0.0))
    s.y += dy * tau
    s.lam -= rvec * tau
    np.maximum(s.lam, 0.0, out=s.lam)
    s.t_add += tau
    if partial.any():
        _drop_blocking(s, partial, j_part)
    if full.any():
        _add_row(s, full, empty, gp, rhs, gg)
    s.alive &= ~stuck


def _direction(s: _Search, gp: NDArray[np.float64]):
    """``(rhs, r, ok, dy)`` for the new rows ``gp`` (nv, M): ``rhs = N_W g``, ``S r = rhs``, ``dy = N_W' r - g``.

    ``ok`` is False where the Gram matrix ``S`` is singular to working precision.
    """
    K, nv, M = s.Ns.shape
    rhs = np.empty((K, M))
    for k in range(K):
        v = s.Ns[k, 0] * gp[0]
        for a in range(1, nv):
            v = v + s.Ns[k, a] * gp[a]
        rhs[k] = v
    rvec, ok = _spd_solve(s.S, rhs, M)
    dy = -gp
    for k in range(K):
        dy += s.Ns[k] * rvec[k]
    return rhs, rvec, ok, dy


def _step_lengths(s: _Search, gp, bp, rhs, rvec, empty):
    """``(|g|^2, t_full, t_part, j_part)`` of the step along `_direction`.

    ``t_full`` makes the new row hold with equality (``inf`` when it depends
    on the active rows or no slot is free); ``t_part`` is where the first
    active multiplier, in slot ``j_part``, reaches zero (``inf``: none decreases).
    """
    K, nv, M = s.Ns.shape
    gg = gp[0] * gp[0]
    gy = gp[0] * s.y[0]
    for a in range(1, nv):
        gg = gg + gp[a] * gp[a]
        gy = gy + gp[a] * s.y[a]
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
            ratio = np.where(blocks, s.lam[k] / np.where(blocks, rvec[k], 1.0), np.inf)
            j_part = np.where(ratio < t_part, k, j_part)
            t_part = np.minimum(t_part, ratio)
    return gg, t_full, t_part, j_part


def _drop_blocking(s: _Search, partial: NDArray[np.bool_], j_part: NDArray[np.intp]) -> None:
    """The row in slot ``j_part`` leaves the active set of each state ``partial``."""
    K, nv = s.Ns.shape[:2]
    for k in range(K):
        w = np.flatnonzero(partial & (j_part == k))
        if not w.size:
            continue
        s.slot[k][w] = -1
        s.lam[k][w] = 0.0
        for a in range(nv):
            s.Ns[k, a][w] = 0.0
        for l in range(K):
            s.S[k, l][w] = 0.0
            s.S[l, k][w] = 0.0
        s.S[k, k][w] = 1.0


def _add_row(s: _Search, full, empty, gp, rhs, gg) -> None:
    """Row ``p`` joins the active set of each state ``full``, in its first ``empty`` slot.

    Its Gram entries are ``rhs`` and ``gg``, just computed for the step.
    """
    K, nv = s.Ns.shape[:2]
    fk = _first(empty)
    for k in range(K):
        w = np.flatnonzero(full & (fk == k))
        if not w.size:
            continue
        s.slot[k][w] = s.p[w]
        s.lam[k][w] = s.t_add[w]
        for a in range(nv):
            s.Ns[k, a][w] = gp[a][w]
        for l in range(K):
            v = rhs[l][w]
            s.S[k, l][w] = v
            s.S[l, k][w] = v
        s.S[k, k][w] = gg[w]
    s.p[full] = -1


#: Batches at least this large first learn their common active sets from a sample.
LEARN_BATCH = 1024


#: Sample size for that, and the number of learned active sets tried densely.
_SAMPLE, _CANDIDATES = 64, 8


def active_sets(W: NDArray[np.intp], ok: NDArray[np.bool_], limit: int = _CANDIDATES) -> tuple[tuple[int, ...], ...]:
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
    _, first, counts = np.unique(key, return_index=True, return_counts=True)
    threshold = max(1, int(0.02 * cols.size))
    order = np.argsort(-counts, kind="stable")[:limit]
    return tuple(
        tuple(int(r) - 1 for r in sets[:, first[i]] if r > 0) for i in order.tolist() if counts[i] >= threshold
    )


def solve_rows(
    H: NDArray[np.float64],
    c: NDArray[np.float64],
    Av: NDArray[np.float64],
    bv: NDArray[np.float64],
    Ac: NDArray[np.float64],
    bc: NDArray[np.float64],
    *,
    candidates: tuple[tuple[int, ...], ...] = (),
    max_iter: int | None = None,
    shared: SharedStructure | None = None,
) -> Certified:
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
    (`_search`), whose active sets are then certified.
    """
    qv, nv, N = Av.shape
    if shared is None:
        shared = prepare_structure(H, c, Ac, bc, qv)
    P = _scale(shared, Av, bv)
    if max_iter is None:
        max_iter = 3 * (shared.q + nv) + 10
    out = _Answers(nv, N)
    steps = 0
    todo = np.arange(N)
    cands = _usable(candidates, nv, shared.q)
    if not cands and N >= LEARN_BATCH:
        cands, settled, steps = _learn(shared, P.rows, max_iter, out)
        todo = np.setdiff1d(todo, settled, assume_unique=True)
    Rt = P.rows.take(todo) if todo.size < N else P.rows
    todo, Rt = _try_candidates(shared, cands, todo, Rt, out)
    searched = int(todo.size)
    if todo.size:
        steps += _search_and_certify(shared, Rt, todo, max_iter, out)[2]
    return Certified(out.z.T, out.active, out.lam, out.ok, steps, searched)


class _Answers:
    """The certified answers of [`solve_rows`][stlqp.control.batchqp.solve_rows], collected stage by stage (batch axis
    last)."""

    def __init__(self, nv: int, N: int) -> None:
        K = nv
        self.z = np.zeros((nv, N))
        self.lam = np.zeros((K, N))
        self.active = np.full((K, N), -1, dtype=np.intp)
        self.ok = np.zeros(N, dtype=bool)

    def record(self, idx, good, z, lw, W) -> None:
        """Store the states ``idx[good]`` (columns ``good`` of ``z``, ``lw``, ``W``)."""
        sel = np.flatnonzero(good)
        w = idx[sel]
        self.ok[w] = True
        for a in range(self.z.shape[0]):
            self.z[a][w] = z[a][sel]
        for k in range(self.lam.shape[0]):
            self.lam[k][w] = lw[k][sel]
            self.active[k][w] = W[k][sel]


def _usable(candidates: tuple[tuple[int, ...], ...], K: int, q: int) -> tuple[tuple[int, ...], ...]:
    """The candidate active sets that can be one: at most ``K`` distinct rows among ``0..q-1``."""
    return tuple(
        rows for rows in candidates if len(rows) <= K and len(set(rows)) == len(rows) and all(0 <= r < q for r in rows)
    )


def _search_and_certify(shared: SharedStructure, rows: _StateRows, idx: NDArray[np.intp], max_iter: int, out: _Answers):
    """Search the states ``idx`` (their ``rows``), certify what it found and record it: ``(good, W, steps)``."""
    found, W, steps = _search(shared, rows, max_iter)
    good = np.zeros(idx.size, dtype=bool)
    if found.any():
        f = np.flatnonzero(found)
        g, z, lw = _certify(shared, W[:, f], rows.take(f))
        good[f] = g
        out.record(idx[f], g, z, lw, W[:, f])
    return good, W, steps


def _learn(shared: SharedStructure, rows: _StateRows, max_iter: int, out: _Answers):
    """Solve a sample of ``_SAMPLE`` states: ``(its frequent active sets, the states settled, steps)``."""
    N = rows.b.shape[1]
    sample = np.linspace(0, N - 1, _SAMPLE).astype(np.intp)
    good, W, steps = _search_and_certify(shared, rows.take(sample), sample, max_iter, out)
    return active_sets(W, good), sample[good], steps


def _try_candidates(shared: SharedStructure, cands, todo: NDArray[np.intp], rows: _StateRows, out: _Answers):
    """Each active set of ``cands`` for all states ``todo`` at once; returns the states left and their rows."""
    for W in cands:
        if todo.size == 0:
            break
        good, z, lw, Wk = _certify_fixed(shared, W, rows)
        if good.any():
            out.record(todo, good, z, lw, Wk)
            rest = np.flatnonzero(~good)
            todo = todo[rest]
            rows = rows.take(rest)
    return todo, rows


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
    with ``H`` and ``c`` shared. ``docs/batch-solver.md`` describes the method
    and why a certified answer is the exact optimum. Rows (and bounds) that
    are the same in every state are handled as shared data.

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
    H, c, A = _checked(H, cost, A)
    N, n_rows, nv = A.shape
    bu = np.broadcast_to(np.asarray(bupper, dtype=float), (N, nv + n_rows))
    bl = np.broadcast_to(np.asarray(blower, dtype=float), (N, nv + n_rows))
    if N == 0:
        return BatchQPSolution(np.zeros((0, nv)), np.zeros((0, n_rows)), np.zeros(0, dtype=bool), 0)
    Av, bv, Ac, bc, kinds = _one_sided_rows(A, bu, bl)
    res = solve_rows(H, c, Av, bv, Ac, bc, max_iter=max_iter)
    return BatchQPSolution(res.z, _general_multipliers(res, kinds, n_rows), res.ok, res.iterations)


def _checked(
    H: ArrayLike, cost: ArrayLike, A: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """``H``, ``c``, ``A`` of [`solve_qp_batch`][stlqp.control.batchqp.solve_qp_batch] as float arrays, checked
    (ValueError)."""
    H = np.asarray(H, dtype=float)
    c = np.asarray(cost, dtype=float).reshape(-1)
    A = np.asarray(A, dtype=float)
    if A.ndim != 3:
        raise ValueError(f"A must have shape (N, n_rows, n_var), got {A.shape}")
    nv = A.shape[2]
    if H.shape != (nv, nv) or c.shape != (nv,):
        raise ValueError(f"H must be ({nv}, {nv}) and cost ({nv},), got {H.shape} and {c.shape}")
    if not np.allclose(H, H.T, rtol=0.0, atol=1e-14 * max(1.0, float(np.abs(H).max()))):
        raise ValueError("H must be symmetric")
    try:
        np.linalg.cholesky(H)
    except np.linalg.LinAlgError:
        raise ValueError("H must be positive definite (use the single-state path otherwise)") from None
    return H, c, A


def _one_sided_rows(A: NDArray[np.float64], bu: NDArray[np.float64], bl: NDArray[np.float64]):
    """daqp's two-sided rows as one-sided rows ``g z <= b`` for [`solve_rows`][stlqp.control.batchqp.solve_rows]:
    ``(Av, bv, Ac, bc, kinds)``.

    General rows (upper, then negated lower), then simple bounds; rows with
    infinite bounds only are dropped; rows the same in every state are shared
    (``Ac``, ``bc``), after the others (``Av``, ``bv``). ``kinds[i]`` is
    ``(general row j or -1 for a simple bound, sign)`` of one-sided row ``i``.
    """
    N, n_rows, nv = A.shape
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
    return Av, bv, Ac, bc, var_kind + sh_kind


def _general_multipliers(res: Certified, kinds: list[tuple[int, float]], n_rows: int) -> NDArray[np.float64]:
    """The multipliers of daqp's general rows (N, n_rows) from the active one-sided rows of ``res``."""
    N = res.z.shape[0]
    row_j = np.array([j for j, _ in kinds] + [-1], dtype=np.intp)
    row_sign = np.array([sign for _, sign in kinds] + [0.0])
    multipliers = np.zeros((N, n_rows))
    states = np.arange(N)
    for k in range(res.active.shape[0]):
        j = row_j[res.active[k]]  # empty slots (-1) map to the sentinel -1
        on = j >= 0
        np.add.at(multipliers, (states[on], j[on]), row_sign[res.active[k, on]] * res.lam[k, on])
    return multipliers
