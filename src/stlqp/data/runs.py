"""What a run produces: per-step controller diagnostics, solver statistics, trajectories (plain data)."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import NamedTuple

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
    """

    time: float
    reason: str
    from_formula: str
    to_formula: str
    phases: tuple[Phase, ...]
    slack: float

    def to_dict(self) -> dict:
        """JSON-safe dictionary (``report.json`` ``runs[i].branch_switch``)."""
        return {
            "time": self.time,
            "reason": self.reason,
            "from": self.from_formula,
            "to": self.to_formula,
            "slack": self.slack if np.isfinite(self.slack) else ("inf" if self.slack > 0 else "-inf"),
        }

    def describe(self) -> str:
        """One line for the results table."""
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
        return own() if own is not None else step_stats(self.steps)


def step_stats(steps: Iterable[StepInfo]) -> QPStats:
    """[`QPStats`][stlqp.data.runs.QPStats] of a sequence of controller diagnostics."""
    steps = list(steps)
    # steps with a QP (not the idle ones after the last phase or in a phase without tasks)
    solved = [s for s in steps if s.phase >= 0 and s.solver_status != "no task rows"]
    times = np.array([s.solve_time for s in solved]) * 1e6
    with_slack = [s.slack for s in steps if s.slack.size]
    if with_slack:  # each step's largest slack, from one array (a reduction per step costs more than the rest)
        flat = np.concatenate(with_slack)
        starts = np.cumsum([0] + [v.size for v in with_slack[:-1]])
        slacks = np.maximum.reduceat(flat, starts).astype(float).tolist()
    else:
        slacks = []
    conflicts: list[str] = []
    for s in steps:
        for c in s.conflicting:
            if c not in conflicts:
                conflicts.append(c)
    return QPStats(
        solves=int(times.size),
        failures=sum(1 for s in steps if s.status == "fallback"),
        relaxed=sum(1 for s in steps if s.status == "relaxed"),
        median_us=float(np.median(times)) if times.size else 0.0,
        max_us=float(times.max()) if times.size else 0.0,
        max_slack=max(slacks) if slacks else 0.0,
        conflicts=tuple(conflicts),
        pruned_rows=sum(s.pruned for s in steps),
    )
