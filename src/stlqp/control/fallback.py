"""The least-violation fallback: the controller's input when its QP fails.

When the phase's QP is infeasible (the rows ask for more than the input polytope has), the controller
returns the input of a least-violation QP over the same task rows (their ``v`` parts), each row ``i``
relaxed by ``s_i >= 0`` at the cost ``W (s_i + s_i^2 / 2)``, in stages: keep rows hard and reach rows
relaxed first; the keep rows of the sets the state is in are never traded for sets it is not in; last,
every keep row relaxed and the reach rows left out (``docs/method.md``, "When the QP fails"). The input
is then moved into the input polytope where the solver's tolerance left it just outside.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from stlqp.control.qp import INF, DaqpBackend, InputPolytope, QPBackend, QPLayout, qp_layout
from stlqp.sets.base import Set, Tightened

__all__ = ["FALLBACK_WEIGHT", "Once", "admissible_input", "least_violation_input", "least_violation_layout"]

#: ``W``: the weight of a row's violation in the least-violation QP.
FALLBACK_WEIGHT = 1e6


def least_violation_input(
    backend: QPBackend | DaqpBackend,
    fb: QPLayout,
    task_upper: NDArray[np.float64],
    A_main: NDArray[np.float64],
    layout: QPLayout,
    sets: Sequence[Set],
    labels: Sequence[str],
    x: ArrayLike | None,
) -> tuple[NDArray[np.float64] | None, tuple[str, ...], NDArray[np.float64], float]:
    """The staged least-violation QP (module docstring).

    Stage 1: every keep row hard, the reach rows relaxed. When stage 1 is infeasible and the state ``x`` lies
    in some kept sets and outside others (such as ``G[15,18] goal`` asked from outside the goal), stage 2:
    the keep rows of the sets that contain ``x`` hard, those of the others relaxed with the reach rows;
    stage 3: the keep rows of the sets that contain ``x`` relaxed, the others and the reach rows left out,
    so that a set the state is in is not left for a set it has not reached. Otherwise the last stage:
    every keep row relaxed, the reach rows left out.

    Parameters
    ----------
    backend : QPBackend or DaqpBackend
    fb : QPLayout
        The fallback's layout ([`least_violation_layout`][stlqp.control.fallback.least_violation_layout]).
    task_upper : ndarray
        The task rows' upper bounds in the fallback (the formulation's ``fallback_upper``).
    A_main : ndarray
        The main QP's rows (their ``v`` parts are used).
    layout : QPLayout
        The main QP's layout.
    sets, labels : sequence
        The phase's row sets (keep rows first) and their labels.
    x : array_like or None
        The state (``None``: no stage by the sets the state is in).

    Returns
    -------
    (u, conflicting rows, multipliers of the task rows, solve time)
        ``u`` is ``None`` when every stage is infeasible (the conflicting rows are then all of them).
    """
    m = layout.input_dim
    p = layout.n_keep
    n_task = layout.n_task_rows
    A = fb.A.copy()
    bupper = fb.bupper.copy()
    # task rows: the v part of the main QP, bounds from the formulation
    A[:n_task, :m] = A_main[:n_task, :m]
    spent = 0.0
    reach = list(range(p, n_task))
    stages: list[tuple[list[int], list[int]]] = [(reach, [])]  # (relaxed rows, rows left out)
    outside = _outside_keep_rows(sets, p, x)
    if outside and len(outside) < p:
        inside = [i for i in range(p) if i not in outside]
        stages += [(outside + reach, []), (inside, outside + reach)]
    else:
        stages.append((list(range(p)), reach))
    for relaxed, left_out in stages:
        A[:n_task, m : m + n_task] = 0.0
        for i in relaxed:
            A[i, m + i] = -1.0
        bupper[fb.n_var : fb.n_var + n_task] = task_upper
        for i in left_out:
            bupper[fb.n_var + i] = INF
        sol = backend.solve(fb.H, fb.cost, A, bupper, fb.blower, fb.sense, fb.settings)
        spent += sol.solve_time
        if sol.ok:
            break
    else:
        return None, tuple(dict.fromkeys(labels)), np.ones(n_task), spent
    violation = sol.z[m : m + n_task]
    conflicting = tuple(dict.fromkeys(lbl for lbl, v in zip(labels, violation) if v > 1e-7))
    return sol.z[:m], conflicting, sol.multipliers[:n_task].copy(), spent


def _outside_keep_rows(sets: Sequence[Set], p: int, x: ArrayLike | None) -> list[int]:
    """The keep rows whose set (before its tightening by the margin) does not contain ``x``."""
    if x is None or p == 0:
        return []
    state = np.asarray(x, dtype=float)
    out = []
    for i, region in enumerate(sets[:p]):
        base = region.base if isinstance(region, Tightened) else region
        with np.errstate(all="ignore"):
            value = float(np.asarray(base.value(state)))
        if not value <= 0.0:
            out.append(i)
    return out


def admissible_input(
    u: NDArray[np.float64],
    input_limits: InputPolytope,
    box: tuple[NDArray[np.float64], NDArray[np.float64]] | None,
    inner: NDArray[np.float64] | None,
) -> NDArray[np.float64]:
    """``u`` moved into ``A u <= b`` where the solver's tolerance left it just outside (a copy).

    The fallback's QPs are badly scaled by design (violation weights of ``FALLBACK_WEIGHT``,
    multipliers of 1e6), and daqp's primal tolerance then leaves an input on a corner of the box
    up to about 1e-9 beyond it. A box (``box``, its bounds): the input clipped to it (the nearest
    admissible input). Another polytope: moved toward an admissible input ``inner`` (the least-norm
    input) when it is strictly inside, ``inner + theta (u - inner)`` with the largest ``theta <= 1``
    that meets every row.
    """
    if box is not None:
        return np.clip(u, box[0], box[1])
    A, b = input_limits.A, input_limits.b
    if not A.size:
        return u.copy()
    over = A @ u - b
    if over.max() <= 0.0 or inner is None:
        return u.copy()
    u0 = inner
    room = b - A @ u0
    if room.min() <= 0.0:  # u0 on the boundary: no interior point at hand
        return u.copy()
    push = A @ (u - u0)
    rows = over > 0.0
    theta = min(1.0, float(np.min(room[rows] / push[rows])))
    return u0 + theta * (u - u0)


class Once:
    """``make()`` on the first call, the same object after."""

    def __init__(self, make: Callable[[], QPLayout]) -> None:
        self._make: Callable[[], QPLayout] | None = make
        self._value: QPLayout | None = None

    def __call__(self) -> QPLayout:
        if self._value is None:
            assert self._make is not None
            self._value, self._make = self._make(), None
        return self._value


def least_violation_layout(input_limits: InputPolytope, n_rows: int) -> QPLayout:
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
