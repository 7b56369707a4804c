"""The vectorised Goldfarb-Idnani dual active-set search of the exact batched solver.

For the states of a batch that no candidate active set settles,
[`active_set_search`][stlqp.control.batchqp_search.active_set_search] runs the dual active-set
method of Goldfarb and Idnani (Math. Programming 27, 1983) on all of them at once, one column
per state, in the scaled variables of
[`stlqp.control.batchqp_structure`][stlqp.control.batchqp_structure]. What it finds is only a
proposal: [`stlqp.control.batchqp`][stlqp.control.batchqp] keeps an active set only when its KKT
certificate passes. See ``docs/batch-solver.md`` (The search).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from stlqp.control.batchqp_structure import (
    DEPENDENCE_TOLERANCE,
    SharedStructure,
    StateRows,
    first_true,
    rows_of,
    spd_solve,
)

__all__ = ["active_set_search"]


@dataclass(eq=False)
class _Search:
    """The states of a running `active_set_search`, one column each (batch axis last).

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
    def start(cls, P: SharedStructure, rows: StateRows) -> _Search:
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


def active_set_search(
    P: SharedStructure, rows: StateRows, max_iter: int
) -> tuple[NDArray[np.bool_], NDArray[np.intp], int]:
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
    gp, bp = rows_of(P, pc, s.G, s.b)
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
    rvec, ok = spd_solve(s.S, rhs, M)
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
    fk = first_true(empty)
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
