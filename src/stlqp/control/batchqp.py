"""An exact batched solver for many strictly convex QPs of one structure.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple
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
#: norm after projection on the others (cond ~ 1 / CONDITION_LIMIT). Worse conditioned QPs (a
#: slack column -h with h ~ 1e-5 while the slack is used, nearly parallel rows) are solved
#: by the single path: there daqp's answer (or its "infeasible" and the fallback) is the reference.
CONDITION_LIMIT = 1e-4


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
    """Output of :func:`solve_rows`: optimum, active rows and their multipliers per state."""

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

    def take(self, idx: NDArray[np.intp]) -> "_StateRows":
        """The states ``idx``."""
        return _StateRows(*(np.take(a, idx, axis=-1) for a in self))


@dataclass(frozen=True)
class _ScaledRows:
    """A batch of QPs: the shared part and the state rows ``rows`` (all states)."""

    shared: SharedStructure
    rows: _StateRows


def prepare_structure(H: NDArray[np.float64], c: NDArray[np.float64], Ac: NDArray[np.float64], bc: NDArray[np.float64], qv: int) -> SharedStructure:
    """:class:`SharedStructure` of ``min 1/2 z'Hz + c'z`` with shared rows ``Ac z <= bc`` after ``qv`` state rows."""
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
    return SharedStructure(
        Rinv, np.diag(Rinv).copy() if diagonal else None, y0, Gc, bc, table, btab,
        tuple(coordinate), (y_s, slot_s, Ns_s, lam_s, S_s), sparse, qv, cut, absrow,
    )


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


def _rows_of(P: SharedStructure, rows: NDArray[np.intp], S: _StateRows) -> tuple[NDArray, NDArray]:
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


def _certify(P: SharedStructure, W: NDArray[np.intp], S: _StateRows):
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


def _certify_fixed(P: SharedStructure, rows: tuple[int, ...], S: _StateRows):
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
    keys, first, counts = np.unique(key, return_index=True, return_counts=True)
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
        shared = prepare_structure(H, c, Ac, bc, qv)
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
        cands = active_sets(W, good)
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
    res = solve_rows(H, c, Av, bv, Ac, bc, max_iter=max_iter)
    row_j = np.array([j for j, _ in var_kind + sh_kind] + [-1], dtype=np.intp)
    row_sign = np.array([sign for _, sign in var_kind + sh_kind] + [0.0])
    multipliers = np.zeros((N, n_rows))
    states = np.arange(N)
    for k in range(res.active.shape[0]):
        j = row_j[res.active[k]]  # empty slots (-1) map to the sentinel -1
        on = j >= 0
        np.add.at(multipliers, (states[on], j[on]), row_sign[res.active[k, on]] * res.lam[k, on])
    return BatchQPSolution(res.z, multipliers, res.ok, res.iterations)
