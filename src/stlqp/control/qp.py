"""The per-step quadratic program's common parts: input polytope, QP layout, solver backends.

At every control instant the controller solves, in the phase containing
``t``, ``min 1/2 z'Hz + c'z  s.t.  blower <= [I; A] z <= bupper`` (daqp's
convention: the first ``len(z)`` bounds are simple bounds on ``z``) whose
first ``m`` variables are the input ``v``. The rows and the extra variables
are those of a formulation ([`stlqp.control.formulations`][stlqp.control.formulations], one file each);
this module holds what all share: the admissible inputs ``A_u u <= b_u``
(paper, Problem 1), the [`QPLayout`][stlqp.control.qp.QPLayout] of a phase, and the daqp backend
(Arnstrom, Bemporad and Axehill 2022). See ``docs/method.md`` (The two formulations).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import NamedTuple, Protocol

import daqp
import numpy as np
from numpy.typing import ArrayLike, NDArray

from stlqp.core.bounds import axis_bounds

__all__ = [
    "INF",
    "InputPolytope",
    "QPLayout",
    "QPSolution",
    "QPBackend",
    "QPWorkspace",
    "DaqpBackend",
    "qp_layout",
]

#: What daqp reads as an infinite bound.
INF = 1e30


@dataclass(frozen=True)
class InputPolytope:
    """Admissible inputs ``U = {u | A u <= b}`` (paper, Problem 1).

    ``A`` may have zero rows (no input limit, scenario 1 of the paper).
    """

    A: NDArray[np.float64]
    b: NDArray[np.float64]

    def __post_init__(self) -> None:
        A = np.atleast_2d(np.asarray(self.A, dtype=float))
        b = np.asarray(self.b, dtype=float).reshape(-1)
        if A.shape[0] != b.shape[0]:
            raise ValueError(f"input_limits: A has {A.shape[0]} rows but b has {b.shape[0]} entries")
        if not (np.all(np.isfinite(A)) and np.all(np.isfinite(b))):
            raise ValueError("input_limits: A and b must be finite")
        if A.shape[0] and np.any(np.all(A == 0.0, axis=1)):
            raise ValueError("input_limits: A has a zero row")
        object.__setattr__(self, "A", A)
        object.__setattr__(self, "b", b)
        if A.shape[0]:
            self._check_nonempty()

    @property
    def input_dim(self) -> int:
        return int(self.A.shape[1])

    @classmethod
    def box(cls, lower: ArrayLike, upper: ArrayLike) -> InputPolytope:
        """``lower <= u <= upper`` as ``A u <= b``."""
        lower = np.asarray(lower, dtype=float).reshape(-1)
        upper = np.asarray(upper, dtype=float).reshape(-1)
        if lower.shape != upper.shape:
            raise ValueError("input_limits: box lower and upper differ in length")
        if np.any(lower > upper):
            raise ValueError(f"input_limits: box lower {lower.tolist()} exceeds upper {upper.tolist()}")
        m = lower.shape[0]
        eye = np.eye(m)
        return cls(np.vstack([eye, -eye]), np.concatenate([upper, -lower]))

    @classmethod
    def unbounded(cls, input_dim: int) -> InputPolytope:
        """No input limit."""
        return cls(np.zeros((0, int(input_dim))), np.zeros(0))

    def _check_nonempty(self) -> None:
        box = axis_bounds(self.A, self.b)  # a box needs no linear program (SciPy's optimiser: a second to import)
        if box is not None:
            if np.any(box[0] > box[1]):
                raise ValueError("input_limits: the input polytope A u <= b is empty")
            return
        from scipy.optimize import linprog

        m = self.A.shape[1]
        res = linprog(np.zeros(m), A_ub=self.A, b_ub=self.b, bounds=[(None, None)] * m, method="highs")
        if res.status == 2:
            raise ValueError("input_limits: the input polytope A u <= b is empty")

    def box_bounds(self) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
        """``(lower, upper)`` when ``U`` is a bounded box (each row bounds one input), else ``None``."""
        m = self.input_dim
        lower, upper = np.full(m, -np.inf), np.full(m, np.inf)
        for row, bound in zip(self.A, self.b):
            nonzero = np.flatnonzero(row)
            if nonzero.size != 1:
                return None
            i = int(nonzero[0])
            if row[i] > 0:
                upper[i] = min(upper[i], bound / row[i])
            else:
                lower[i] = max(lower[i], bound / row[i])
        if not (np.all(np.isfinite(lower)) and np.all(np.isfinite(upper))):
            return None
        return lower, upper

    def contains(self, u: ArrayLike, tol: float = 1e-9) -> NDArray[np.bool_]:
        """True where ``A u <= b + tol``; ``u`` of shape ``(..., m)``."""
        u = np.asarray(u, dtype=float)
        if self.A.shape[0] == 0:
            return np.ones(u.shape[:-1], dtype=bool)
        return np.all(u @ self.A.T <= self.b + tol, axis=-1)

    def violation(self, u: ArrayLike) -> NDArray[np.float64]:
        """Largest ``max(0, A u - b)`` per input, shape ``(...)``."""
        u = np.asarray(u, dtype=float)
        if self.A.shape[0] == 0:
            return np.zeros(u.shape[:-1])
        return np.maximum(0.0, (u @ self.A.T - self.b).max(axis=-1))


@dataclass(frozen=True)
class QPLayout:
    """The fixed structure of one phase's QP; only task rows change per step.

    Attributes
    ----------
    formulation : str
        Name of the formulation that built it ([`stlqp.control.formulations`][stlqp.control.formulations]).
    input_dim : int
        ``m``, the first ``m`` decision variables are ``v``.
    n_keep, n_reach : int
        Number of CBF and PT-CLF rows; rows ``0..n_keep-1`` are keep rows,
        then ``n_reach`` reach rows, then the input rows.
    n_var : int
        Number of decision variables.
    H, cost : ndarray
        Hessian and linear cost.
    A, bupper, blower, sense : ndarray
        Templates: input rows and simple bounds filled in; task rows are
        overwritten per step (on copies).
    slack_columns : ndarray of int
        Column of the slack ``delta_j`` per reach row, if the formulation has one (the last columns).
    gain_columns, lam_columns : ndarray of int
        Columns of free gains ``(a1_j, a2_j)`` per reach row and ``lam_k`` per keep row, if any.
    settings : tuple of (str, float)
        Solver settings this structure needs.
    """

    formulation: str
    input_dim: int
    n_keep: int
    n_reach: int
    n_var: int
    H: NDArray[np.float64]
    cost: NDArray[np.float64]
    A: NDArray[np.float64]
    bupper: NDArray[np.float64]
    blower: NDArray[np.float64]
    sense: NDArray[np.int32]
    slack_columns: NDArray[np.intp]
    gain_columns: NDArray[np.intp] = field(default_factory=lambda: np.zeros((0, 2), dtype=np.intp))
    lam_columns: NDArray[np.intp] = field(default_factory=lambda: np.zeros(0, dtype=np.intp))
    settings: tuple[tuple[str, float], ...] = ()

    @property
    def n_task_rows(self) -> int:
        return self.n_keep + self.n_reach


def qp_layout(
    formulation: str,
    input_polytope: InputPolytope,
    n_keep: int,
    n_reach: int,
    H: NDArray[np.float64],
    cost: NDArray[np.float64],
    lower: NDArray[np.float64],
    upper: NDArray[np.float64],
    settings: tuple[tuple[str, float], ...] = (),
    *,
    slack_columns: NDArray[np.intp] | None = None,
    gain_columns: NDArray[np.intp] | None = None,
    lam_columns: NDArray[np.intp] | None = None,
) -> QPLayout:
    """A [`QPLayout`][stlqp.control.qp.QPLayout] with the task rows zero and the input rows ``A_u v <= b_u`` filled in.

    Parameters
    ----------
    formulation : str
        Name of the formulation that built it.
    input_polytope : InputPolytope
    n_keep, n_reach : int
        Number of keep and reach rows (the task rows, first).
    H, cost : ndarray
        Hessian and linear cost over the ``n_var`` decision variables.
    lower, upper : ndarray
        Simple bounds on the decision variables.
    settings : tuple of (str, float)
        Solver settings this structure needs.
    slack_columns, gain_columns, lam_columns : ndarray of int, optional
        See [`QPLayout`][stlqp.control.qp.QPLayout].
    """
    m = input_polytope.input_dim
    n_var = H.shape[0]
    n_in = input_polytope.A.shape[0]
    n_rows = n_keep + n_reach + n_in
    A = np.zeros((n_rows, n_var))
    A[n_keep + n_reach :, :m] = input_polytope.A
    return QPLayout(
        formulation,
        m,
        n_keep,
        n_reach,
        n_var,
        H,
        cost,
        A,
        np.concatenate([upper, np.zeros(n_keep + n_reach), input_polytope.b]),
        np.concatenate([lower, np.full(n_rows, -INF)]),
        np.zeros(n_var + n_rows, dtype=np.int32),
        np.zeros(0, dtype=np.intp) if slack_columns is None else slack_columns,
        np.zeros((0, 2), dtype=np.intp) if gain_columns is None else gain_columns,
        np.zeros(0, dtype=np.intp) if lam_columns is None else lam_columns,
        tuple(settings),
    )


class QPSolution(NamedTuple):
    """Result of one solve (a NamedTuple: built at every control step, 5x cheaper than a dataclass).

    Attributes
    ----------
    z : ndarray
        Decision vector (finite; zeros when ``ok`` is False).
    ok : bool
        The solver reported an optimal solution.
    exitflag : int
        The backend's own status code.
    status : str
        Human-readable status.
    multipliers : ndarray
        Lagrange multipliers of the general rows (nonzero = active).
    solve_time : float
        Wall-clock seconds of the solver call.
    """

    z: NDArray[np.float64]
    ok: bool
    exitflag: int
    status: str
    multipliers: NDArray[np.float64]
    solve_time: float


class QPWorkspace(Protocol):
    """A QP of fixed structure, re-solved with new ``A`` and ``bupper`` (and, optionally, a new linear cost)."""

    def solve(
        self, A: NDArray[np.float64], bupper: NDArray[np.float64], cost: NDArray[np.float64] | None = None
    ) -> QPSolution: ...


class QPBackend(Protocol):
    """A solver of ``min 1/2 z'Hz + c'z  s.t.  blower <= [I; A] z <= bupper``.

    The first ``len(z)`` entries of ``bupper``/``blower`` are simple bounds on
    ``z`` (daqp's convention); the rest belong to the rows of ``A``.
    """

    name: str

    def solve(
        self,
        H: NDArray[np.float64],
        cost: NDArray[np.float64],
        A: NDArray[np.float64],
        bupper: NDArray[np.float64],
        blower: NDArray[np.float64],
        sense: NDArray[np.int32],
        settings: tuple[tuple[str, float], ...] = (),
    ) -> QPSolution: ...

    def workspace(
        self,
        H: NDArray[np.float64],
        cost: NDArray[np.float64],
        A: NDArray[np.float64],
        bupper: NDArray[np.float64],
        blower: NDArray[np.float64],
        sense: NDArray[np.int32],
        settings: tuple[tuple[str, float], ...] = (),
    ) -> QPWorkspace: ...


_DAQP_STATUS = {
    1: "optimal",
    2: "optimal (soft constraints violated)",
    -1: "infeasible",
    -2: "cycling",
    -3: "unbounded",
    -4: "iteration limit",
    -5: "non-convex",
    -6: "initial point infeasible",
}


def _daqp_result(z, exitflag, info, n_var: int, elapsed: float) -> QPSolution:
    # exitflag 1: optimal. The caller guarantees finite problem data (the
    # controller checks its rows), so an optimal z is finite.
    # The multipliers are copied: daqp's arrays are views of Cython memoryviews (four objects the cyclic
    # garbage collector tracks), and a closed loop keeps every step's multipliers (StepInfo); a view would
    # keep those objects alive too, 8 per step, whose collection cost 40 ms per 16,000-step run.
    multipliers = info["lam"][n_var:].copy()
    if exitflag == 1:
        return QPSolution(z, True, 1, "optimal", multipliers, elapsed)
    status = _DAQP_STATUS.get(int(exitflag), f"exitflag {exitflag}")
    return QPSolution(np.zeros(n_var), False, int(exitflag), status, multipliers, elapsed)


@dataclass(frozen=True)
class DaqpBackend:
    """daqp, the dual active-set solver (Arnstrom, Bemporad, Axehill 2022); exact.

    The fastest exact solver measured for QPs of this size (docs/performance.md).
    `workspace` keeps the fixed data of a QP structure ([`DaqpWorkspace`][stlqp.control.qp.DaqpWorkspace]).
    """

    name: str = "daqp"

    def solve(self, H, cost, A, bupper, blower, sense, settings=()) -> QPSolution:
        start = time.perf_counter()
        z, _, exitflag, info = daqp.solve(H, cost, A, bupper, blower, sense, **dict(settings))
        return _daqp_result(z, exitflag, info, H.shape[0], time.perf_counter() - start)

    def workspace(self, H, cost, A, bupper, blower, sense, settings=()) -> DaqpWorkspace:
        return DaqpWorkspace(H, cost, A, bupper, blower, sense, settings)


class DaqpWorkspace:
    """The fixed data of one QP structure; `solve` takes the new ``A`` and ``bupper``.

    Every solve is a fresh ``daqp.solve``. daqp's reusable ``Model``
    (``update`` + ``solve``, warm-started) is slightly cheaper
    (docs/performance.md), but with daqp 0.11 it can report "optimal" for an infeasible QP whose rows
    are tiny (``|L_g h|`` near 1e-7, the scenario-1 system near the origin)
    and return a point that violates the bounds, and its answers depend on
    what was solved before. A fresh solve is exact and history-free, so a
    run does not depend on the runs before it and the batch path can equal
    the single path.
    """

    def __init__(self, H, cost, A, bupper, blower, sense, settings=()) -> None:
        self._H = H
        self._cost = cost
        self._blower = blower
        self._sense = sense
        self._settings = dict(settings)
        self._n_var = H.shape[0]

    def solve(
        self, A: NDArray[np.float64], bupper: NDArray[np.float64], cost: NDArray[np.float64] | None = None
    ) -> QPSolution:
        """Solve with the rows ``A``, ``bupper`` and the linear cost ``cost`` (``None``: the structure's own)."""
        start = time.perf_counter()
        c = self._cost if cost is None else cost
        if self._settings:
            z, _, exitflag, info = daqp.solve(self._H, c, A, bupper, self._blower, self._sense, **self._settings)
        else:  # no keyword unpacking on the hot path
            z, _, exitflag, info = daqp.solve(self._H, c, A, bupper, self._blower, self._sense)
        return _daqp_result(z, exitflag, info, self._n_var, time.perf_counter() - start)
