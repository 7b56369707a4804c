"""The shared part of a batch of QPs for the exact batched solver, in scaled variables.

[`stlqp.control.batchqp`][stlqp.control.batchqp] solves ``N`` strictly convex QPs of one structure.
Its certificate and its active-set search ([`stlqp.control.batchqp_search`][stlqp.control.batchqp_search])
work on the same data: the state-independent structure in the scaled variables ``y = R z``
(``H = R'R``, [`SharedStructure`][stlqp.control.batchqp_structure.SharedStructure], built once by
[`prepare_structure`][stlqp.control.batchqp_structure.prepare_structure]), the state rows of a batch
scaled alike ([`scale_rows`][stlqp.control.batchqp_structure.scale_rows]), the tolerances, and two
small vectorised helpers (a batch of SPD solves, the first true entry per column). See
``docs/batch-solver.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "PRIMAL_TOLERANCE",
    "DUAL_TOLERANCE",
    "DEPENDENCE_TOLERANCE",
    "PIVOT_TOLERANCE",
    "CONDITION_LIMIT",
    "SharedStructure",
    "StateRows",
    "ScaledRows",
    "prepare_structure",
    "scale_rows",
    "rows_of",
    "spd_solve",
    "first_true",
]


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


def spd_solve(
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


def first_true(mask: NDArray[np.bool_]) -> NDArray[np.intp]:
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


class StateRows(NamedTuple):
    """The state rows of a batch in the scaled variables, batch axis last."""

    G: NDArray[np.float64]  # (qv, nv, M)
    b: NDArray[np.float64]  # (qv, M)
    cut: NDArray[np.float64]  # (qv, M): b + PRIMAL_TOLERANCE (1 + |b|)
    absrow: NDArray[np.float64]  # (qv, M): PRIMAL_TOLERANCE |g|_1

    def take(self, idx: NDArray[np.intp]) -> StateRows:
        """The states ``idx``."""
        return StateRows(*(np.take(a, idx, axis=-1) for a in self))


@dataclass(frozen=True)
class ScaledRows:
    """A batch of QPs: the shared part and the state rows ``rows`` (all states)."""

    shared: SharedStructure
    rows: StateRows


def prepare_structure(
    H: NDArray[np.float64], c: NDArray[np.float64], Ac: NDArray[np.float64], bc: NDArray[np.float64], qv: int
) -> SharedStructure:
    """[`SharedStructure`][stlqp.control.batchqp_structure.SharedStructure] of ``min 1/2 z'Hz + c'z`` with shared rows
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


def scale_rows(shared: SharedStructure, Av: NDArray[np.float64], bv: NDArray[np.float64]) -> ScaledRows:
    """The state rows ``Av`` (qv, n_var, N) in the scaled variables, with the shared part."""
    if shared.rdiag is not None:
        Gv = Av * shared.rdiag[None, :, None]
    else:
        Gv = np.ascontiguousarray(np.einsum("qjm,ji->qim", Av, shared.Rinv))
    cut = bv + PRIMAL_TOLERANCE * (1.0 + np.abs(bv))
    absrow = np.abs(Gv).sum(axis=1)
    absrow *= PRIMAL_TOLERANCE
    return ScaledRows(shared, StateRows(Gv, bv, cut, absrow))


def rows_of(P: SharedStructure, rows: NDArray[np.intp], Gs: NDArray, bs: NDArray) -> tuple[NDArray, NDArray]:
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
