"""What a run produces: per-step controller diagnostics, solver statistics, trajectories (plain data)."""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import NamedTuple, overload

import numpy as np
from numpy.typing import NDArray

from stlqp.data.phases import Phase


class StepInfo(NamedTuple):
    """Diagnostics of one controller evaluation (a NamedTuple: one is built per step).

    Attributes
    ----------
    phase : int
        Index of the phase used (-1 after the last phase: zero-cost input).
    status : str
        ``"optimal"``, ``"relaxed"`` (a reach row needed slack), or
        ``"fallback"`` (the QP failed; least-violation input returned).
    solver_status : str
        The backend's status text of the main solve.
    slack : ndarray
        ``delta_j`` per reach row (zeros without slack).
    settling_bounds : ndarray
        Settling-time bound that the slack still allows, per reach row.
    multipliers : ndarray
        Lagrange multiplier per task row (keep rows, then reach rows); a
        row is active where it is nonzero ([`active`][stlqp.data.runs.StepInfo.active]).
    conflicting : tuple of str
        Labels of the rows that could not be met (fallback only).
    solve_time : float
        Seconds spent in the solver (main solve plus fallback).
    pruned : int
        Keep rows left out of the QP because every admissible input satisfies them
        ([`stlqp.control.pruning`][stlqp.control.pruning]; their multipliers are 0).
    """

    phase: int
    status: str
    solver_status: str
    slack: NDArray[np.float64]
    settling_bounds: NDArray[np.float64]
    multipliers: NDArray[np.float64]
    conflicting: tuple[str, ...]
    solve_time: float
    pruned: int = 0

    @property
    def active(self) -> NDArray[np.bool_]:
        """Per task row: the constraint is active (nonzero multiplier)."""
        return self.multipliers != 0.0


@dataclass(frozen=True)
class QPStats:
    """Solver statistics of one run (``report.json``: ``qp``).

    ``pruned_rows`` is the number of keep rows left out of the QPs, summed over the run's steps
    ([`stlqp.control.pruning`][stlqp.control.pruning]).
    """

    solves: int
    failures: int
    relaxed: int
    median_us: float
    max_us: float
    max_slack: float
    conflicts: tuple[str, ...]
    pruned_rows: int = 0


@dataclass(frozen=True)
class BranchSwitch:
    """A run that left its planned candidate for another one (``stlqp.plan.rechoice``).

    Attributes
    ----------
    time : float
        The control instant from which the run followed the new candidate.
    reason : str
        What made the first candidate fail (a stall against a barrier, a fallback, a missed deadline).
    from_formula, to_formula : str
        The candidate formulas before and after (the planner's, in the fragment).
    phases : tuple of Phase
        The phases the run followed: the first candidate's up to ``time``, the new one's after.
    slack : float
        The least slack of the new candidate's input-aware reach-time bounds from the state at
        ``time`` (``inf`` when no bound applies).
    recovery : str
        Empty for a switch to another candidate; for a plan out of a stall on the same candidate
        ([`stlqp.plan.recovery`][stlqp.plan.recovery]: a retreat, then a bridge chain), what it is
        (``to_formula`` is then ``from_formula``).
    """

    time: float
    reason: str
    from_formula: str
    to_formula: str
    phases: tuple[Phase, ...]
    slack: float
    recovery: str = ""

    def to_dict(self) -> dict:
        """JSON-safe dictionary (``report.json`` ``runs[i].branch_switch``)."""
        return {
            "time": self.time,
            "reason": self.reason,
            "from": self.from_formula,
            "to": self.to_formula,
            "slack": self.slack if np.isfinite(self.slack) else ("inf" if self.slack > 0 else "-inf"),
            "recovery": self.recovery,
        }

    def describe(self) -> str:
        """One line for the results table."""
        if self.recovery:
            return f"at t = {self.time:g} ({self.reason}): {self.recovery}"
        return f"switched at t = {self.time:g} ({self.reason}) from '{self.from_formula}' to '{self.to_formula}'"


@dataclass(frozen=True)
class Trajectory:
    """One closed-loop run.

    Attributes
    ----------
    t : ndarray, shape (N,)
        Times, every substep of every control period.
    x : ndarray, shape (N, n)
        States at ``t``.
    u : ndarray, shape (N, m)
        Input held at ``t`` (the last entry repeats the last input).
    control_times : ndarray, shape (K,)
        The sampling instants ``t_k``.
    steps : sequence of StepInfo
        Controller diagnostics per sampling instant: a tuple from
        [`simulate`][stlqp.sim.simulate.simulate], a compact array-backed sequence
        ([`stlqp.control.batch.BatchSteps`][stlqp.control.batch.BatchSteps]) from ``simulate_batch``.
    dt : float
        Control period.
    wall_time : float
        Seconds the simulation took.
    switch : BranchSwitch or None
        Set when the run changed planned candidate on the way (``stlqp.plan.rechoice``).
    """

    t: NDArray[np.float64]
    x: NDArray[np.float64]
    u: NDArray[np.float64]
    control_times: NDArray[np.float64]
    steps: Sequence[StepInfo]
    dt: float
    wall_time: float
    switch: BranchSwitch | None = None

    @property
    def x0(self) -> NDArray[np.float64]:
        return self.x[0]

    def qp_stats(self) -> QPStats:
        """Solver counts, median and largest solve time, largest slack.

        From ``steps.qp_stats()`` when the steps provide it (the compact log of
        [`stlqp.sim.batch.simulate_batch`][stlqp.sim.batch.simulate_batch], computed from its arrays), else
        from the steps one by one ([`step_stats`][stlqp.data.runs.step_stats]).
        """
        own = getattr(self.steps, "qp_stats", None)
        return own() if own is not None else step_stats(self.columns)

    @cached_property
    def columns(self) -> StepLog:
        """``steps`` as a [`StepLog`][stlqp.data.runs.StepLog] (``steps`` itself when it is one; built on first use
        and kept otherwise: the run's summaries all read it)."""
        return StepLog.from_steps(self.steps)


class StepLog(Sequence[StepInfo]):
    """A run's per-step diagnostics kept as columns: a read-only sequence of [`StepInfo`][stlqp.data.runs.StepInfo].

    A closed loop makes one ``StepInfo`` per control instant (16,000 per run of scenario 2). Kept as
    objects, each is one more container for Python's cyclic garbage collector to scan at every full
    collection for the rest of the process (a named tuple is never untracked, unlike a plain tuple), and
    every summary of the run (solver statistics, reach guarantees, the diagnosis) loops over them in
    Python. This log keeps the same fields as one tuple per field, transposed once; an entry read by index
    is built into a ``StepInfo`` on access, equal to the one the controller returned. The summaries read
    the fields as arrays ([`phase`][stlqp.data.runs.StepLog.phase],
    [`status`][stlqp.data.runs.StepLog.status], ...).

    Parameters
    ----------
    fields : tuple of tuple
        The ``StepInfo`` fields, one tuple per field in ``StepInfo._fields`` order, each of one length.
    """

    def __init__(self, fields: tuple[tuple, ...]) -> None:
        if len(fields) != len(StepInfo._fields) or len({len(f) for f in fields}) > 1:
            raise ValueError(f"StepLog: expected {len(StepInfo._fields)} fields of one length")
        self._fields = fields
        self._arrays: dict[str, NDArray] = {}

    @classmethod
    def from_steps(cls, steps: Iterable[StepInfo]) -> StepLog:
        """The log of ``steps`` (a ``StepLog`` is returned as it is)."""
        if isinstance(steps, StepLog):
            return steps
        steps = list(steps)
        if not steps:
            return cls(tuple(() for _ in StepInfo._fields))
        return cls(tuple(zip(*steps)))

    def __len__(self) -> int:
        return len(self._fields[0])

    @overload
    def __getitem__(self, index: int) -> StepInfo: ...

    @overload
    def __getitem__(self, index: slice) -> StepLog: ...

    def __getitem__(self, index):
        if isinstance(index, slice):
            return StepLog(tuple(f[index] for f in self._fields))
        return tuple.__new__(StepInfo, [f[index] for f in self._fields])  # StepInfo(*...) without its __new__

    def __iter__(self) -> Iterator[StepInfo]:
        new = tuple.__new__
        return (new(StepInfo, row) for row in zip(*self._fields))

    def __add__(self, other: StepLog) -> StepLog:
        """The steps of ``self`` followed by those of ``other`` (a run continued on another plan)."""
        return StepLog(tuple(a + b for a, b in zip(self._fields, StepLog.from_steps(other)._fields)))

    def _array(self, name: str, dtype: type) -> NDArray:
        if name not in self._arrays:
            self._arrays[name] = np.array(self._fields[StepInfo._fields.index(name)], dtype=dtype)
        return self._arrays[name]

    @property
    def phase(self) -> NDArray[np.int64]:
        """``StepInfo.phase`` per step."""
        return self._array("phase", np.int64)

    @property
    def status(self) -> NDArray[np.str_]:
        """``StepInfo.status`` per step."""
        return self._array("status", np.str_)

    @property
    def solve_time(self) -> NDArray[np.float64]:
        """``StepInfo.solve_time`` per step (seconds)."""
        return self._array("solve_time", np.float64)

    @property
    def pruned(self) -> NDArray[np.int64]:
        """``StepInfo.pruned`` per step."""
        return self._array("pruned", np.int64)

    @property
    def solver_status(self) -> tuple[str, ...]:
        """``StepInfo.solver_status`` per step."""
        return self._fields[2]

    @property
    def slack(self) -> tuple[NDArray[np.float64], ...]:
        """``StepInfo.slack`` per step (length: the reach rows of the step's phase)."""
        return self._fields[3]

    @property
    def conflicting(self) -> tuple[tuple[str, ...], ...]:
        """``StepInfo.conflicting`` per step."""
        return self._fields[6]

    def conflicts(self) -> tuple[str, ...]:
        """Every label in ``conflicting``, once each, in order of first appearance."""
        return tuple(dict.fromkeys(c for names in self.conflicting if names for c in names))

    def phase_slack(self, indices: NDArray[np.intp]) -> NDArray[np.float64]:
        """The slack of the steps ``indices`` (all of one phase) as one ``(len(indices), n_reach)`` array."""
        if not indices.size:
            return np.zeros((0, 0))
        slack = self.slack
        return np.array([slack[i] for i in indices.tolist()], dtype=float).reshape(indices.size, -1)


def step_stats(steps: Iterable[StepInfo]) -> QPStats:
    """[`QPStats`][stlqp.data.runs.QPStats] of a sequence of controller diagnostics."""
    cols = StepLog.from_steps(steps)
    # steps with a QP (not the idle ones after the last phase or in a phase without tasks)
    solved = cols.phase >= 0
    if "no task rows" in cols.solver_status:
        solved &= np.array([s != "no task rows" for s in cols.solver_status])
    times = cols.solve_time[solved] * 1e6
    with_slack = [v for v in cols.slack if v.size]
    max_slack = float(np.max(np.concatenate(with_slack))) if with_slack else 0.0
    return QPStats(
        solves=int(times.size),
        failures=int(np.count_nonzero(cols.status == "fallback")),
        relaxed=int(np.count_nonzero(cols.status == "relaxed")),
        median_us=float(np.median(times)) if times.size else 0.0,
        max_us=float(times.max()) if times.size else 0.0,
        max_slack=max_slack,
        conflicts=cols.conflicts(),
        pruned_rows=int(cols.pruned.sum()),
    )
