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

This module holds the certificate, the candidate active sets and the
entry points; the shared structure in scaled variables is
[`stlqp.control.batchqp_structure`][stlqp.control.batchqp_structure], the search
[`stlqp.control.batchqp_search`][stlqp.control.batchqp_search].
Entry points: [`solve_qp_batch`][stlqp.control.batchqp.solve_qp_batch] (daqp's conventions) and
[`solve_rows`][stlqp.control.batchqp.solve_rows] (one-sided rows;
[`prepare_structure`][stlqp.control.batchqp_structure.prepare_structure] builds the shared part once). Why a certified answer is
the optimum, the search, the tolerances: ``docs/batch-solver.md``.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from stlqp.control.batchqp_search import active_set_search
from stlqp.control.batchqp_structure import CONDITION_LIMIT as CONDITION_LIMIT
from stlqp.control.batchqp_structure import DEPENDENCE_TOLERANCE as DEPENDENCE_TOLERANCE
from stlqp.control.batchqp_structure import DUAL_TOLERANCE as DUAL_TOLERANCE
from stlqp.control.batchqp_structure import PIVOT_TOLERANCE as PIVOT_TOLERANCE
from stlqp.control.batchqp_structure import PRIMAL_TOLERANCE as PRIMAL_TOLERANCE
from stlqp.control.batchqp_structure import (
    SharedStructure,
    StateRows,
    prepare_structure,
    rows_of,
    scale_rows,
)
from stlqp.control.qp import INF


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


def _primal_ok(P: SharedStructure, S: StateRows, y: NDArray) -> NDArray[np.bool_]:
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


def _finish(P: SharedStructure, W, y: NDArray, lw: NDArray, pivots_ok, S: StateRows):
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


def _certify(P: SharedStructure, W: NDArray[np.intp], S: StateRows):
    """(y, lam) recomputed from each state's active set ``W`` (K, M; -1 empty), certificate checked."""
    K, M = W.shape
    nv = P.nv
    empty = W < 0
    Nw = np.empty((K, nv, M))
    bw = np.empty((K, M))
    for k in range(K):
        Nw[k], bw[k] = rows_of(P, np.where(empty[k], P.q, W[k]), S.G, S.b)  # empty: the zero row
    y, lw, independent = _project([Nw[k] for k in range(K)], [bw[k] for k in range(K)], P.y0, M)
    lw[empty] = 0.0
    return _finish(P, W, y, lw, independent, S)


def _certify_fixed(P: SharedStructure, rows: tuple[int, ...], S: StateRows):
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
    (`active_set_search`), whose active sets are then certified.
    """
    qv, nv, N = Av.shape
    if shared is None:
        shared = prepare_structure(H, c, Ac, bc, qv)
    P = scale_rows(shared, Av, bv)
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


def _search_and_certify(shared: SharedStructure, rows: StateRows, idx: NDArray[np.intp], max_iter: int, out: _Answers):
    """Search the states ``idx`` (their ``rows``), certify what it found and record it: ``(good, W, steps)``."""
    found, W, steps = active_set_search(shared, rows, max_iter)
    good = np.zeros(idx.size, dtype=bool)
    if found.any():
        f = np.flatnonzero(found)
        g, z, lw = _certify(shared, W[:, f], rows.take(f))
        good[f] = g
        out.record(idx[f], g, z, lw, W[:, f])
    return good, W, steps


def _learn(shared: SharedStructure, rows: StateRows, max_iter: int, out: _Answers):
    """Solve a sample of ``_SAMPLE`` states: ``(its frequent active sets, the states settled, steps)``."""
    N = rows.b.shape[1]
    sample = np.linspace(0, N - 1, _SAMPLE).astype(np.intp)
    good, W, steps = _search_and_certify(shared, rows.take(sample), sample, max_iter, out)
    return active_sets(W, good), sample[good], steps


def _try_candidates(shared: SharedStructure, cands, todo: NDArray[np.intp], rows: StateRows, out: _Answers):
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
