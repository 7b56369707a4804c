"""Verify a closed-loop run against the ORIGINAL formula on the EXACT sets.

Problem solved
--------------
The controller works with smooth, tightened stand-ins of the sets
([`stlqp.logic.schedule`][stlqp.logic.schedule]); a claim that the mission is met must be checked on
what the user asked for. Given a [`Trajectory`][stlqp.data.runs.Trajectory], this
module computes

* the predicate signals ``rho_P(t_k) = -h_P(x(t_k))`` on the exact sets at
  *every* stored sample, integration substeps included, so that excursions
  between control instants under the zero-order hold are seen;
* the quantitative STL robustness (Donze and Maler 2010, as implemented by
  [`stlqp.logic.stl`][stlqp.logic.stl]) of the whole formula and of each top-level conjunct at
  the first sample time (``t = 0`` for the runs of [`stlqp.sim.simulate.simulate`][stlqp.sim.simulate.simulate]);
* the first time each reach task of the schedule is in its exact goal set;
* the input: largest ``|u_i|`` (infinity norm), largest Euclidean norm, and
  largest violation ``max(0, A u - b)`` of the input polytope;
* the solver statistics of the run.

``satisfied`` is ``robustness > 0``, strictly: robustness 0 touches a
boundary, no margin at all. A formula with an unbounded ``G`` is checked
over the simulated horizon only (`RunReport.horizon`,
`RunReport.complete`). See ``docs/method.md``, "Verification" and
"Sampled data".
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from stlqp.control.qp import InputPolytope
from stlqp.core.jsonsafe import json_float
from stlqp.data.runs import QPStats, Trajectory
from stlqp.logic.sampled import sample_indices
from stlqp.logic.schedule import Schedule
from stlqp.logic.stl import (
    Always,
    And,
    Eventually,
    Formula,
    Interval,
    Predicate,
    as_formula,
    conjuncts,
    robustness_signals,
)
from stlqp.logic.stl_semantics import start_window
from stlqp.sets.base import Set
from stlqp.sets.batch import extremes
from stlqp.sets.batch import values as batch_values

__all__ = [
    "ConjunctReport",
    "RunReport",
    "predicate_signals",
    "verify_signal",
    "first_entry_time",
    "verify_run",
    "closest_approach",
]


@dataclass(frozen=True)
class ConjunctReport:
    """Robustness of one top-level conjunct.

    Attributes
    ----------
    text : str
        The conjunct as text.
    robustness : float
        Its robustness at the first sample time.
    satisfied : bool
        ``robustness > 0``.
    """

    text: str
    robustness: float
    satisfied: bool

    def to_dict(self) -> dict:
        """JSON-safe dictionary."""
        return {"text": self.text, "robustness": json_float(self.robustness), "satisfied": self.satisfied}


@dataclass(frozen=True)
class RunReport:
    """The verdict on one run (``report.json``: one entry of ``runs``).

    Attributes
    ----------
    x0 : tuple of float
        Initial state.
    satisfied : bool
        ``robustness > 0`` (strictly; ``docs/method.md``, "Verification").
    robustness : float
        Robustness of the whole formula at the first sample, on the exact sets.
    conjuncts : tuple of ConjunctReport
        Per top-level conjunct.
    reach_times : dict str -> float
        Per reach task of the schedule (key ``"S2 by 15"``): the first
        sample time at or after the start of its reach window at which the
        state is in the exact goal set; ``inf`` if never.
    max_input : float
        Largest ``|u_i|`` over the run (infinity norm).
    max_input_norm : float
        Largest Euclidean norm ``|u|`` over the run.
    input_violation : float
        Largest ``max(0, A u - b)`` (0 without input limits).
    qp : QPStats
        Solver statistics.
    deadlines : dict str -> float
        The deadline of each entry of ``reach_times``.
    horizon : float
        Last sample time: the formula is checked up to here.
    complete : bool
        The trajectory covers the formula's horizon (``False`` for a formula
        with an unbounded interval).
    sample_every : float or None
        With sampled semantics (``spec.sample_every``): ``satisfied``, ``robustness`` and
        ``conjuncts`` are those of the samples at ``t = k T``; ``None``: of every sample.
    continuous_robustness : float or None
        With ``sample_every``: the robustness on every sample of the run, for comparison (``None``
        otherwise, where it is ``robustness``).
    """

    x0: tuple[float, ...]
    satisfied: bool
    robustness: float
    conjuncts: tuple[ConjunctReport, ...]
    reach_times: dict[str, float]
    max_input: float
    max_input_norm: float
    input_violation: float
    qp: QPStats
    deadlines: dict[str, float]
    horizon: float
    complete: bool
    sample_every: float | None = None
    continuous_robustness: float | None = None

    @property
    def late(self) -> tuple[str, ...]:
        """Reach tasks whose reach time is after their deadline."""
        return tuple(k for k, t in self.reach_times.items() if not t <= self.deadlines[k] + 1e-9)

    def to_dict(self) -> dict:
        """JSON-safe dictionary (the stable ``report.json`` keys of ``docs/cli.md``, and more).

        ``+-inf`` become ``"inf"`` / ``"-inf"``.
        """
        qp = self.qp
        return {
            "x0": [float(v) for v in self.x0],
            "satisfied": self.satisfied,
            "robustness": json_float(self.robustness),
            "conjuncts": [c.to_dict() for c in self.conjuncts],
            "reach_times": {k: json_float(v) for k, v in self.reach_times.items()},
            "deadlines": {k: json_float(v) for k, v in self.deadlines.items()},
            "max_input": json_float(self.max_input),
            "max_input_norm": json_float(self.max_input_norm),
            "input_violation": json_float(self.input_violation),
            "qp": {
                "solves": qp.solves,
                "failures": qp.failures,
                "relaxed": qp.relaxed,
                "median_us": json_float(qp.median_us),
                "max_us": json_float(qp.max_us),
                "max_slack": json_float(qp.max_slack),
                "conflicts": list(qp.conflicts),
                "pruned_rows": qp.pruned_rows,
            },
            "horizon": json_float(self.horizon),
            "complete": self.complete,
        } | (
            {}
            if self.sample_every is None or self.continuous_robustness is None
            else {"sample_every": self.sample_every, "robustness_continuous": json_float(self.continuous_robustness)}
        )


def predicate_signals(
    formula: Formula | str, sets: Mapping[str, Set], states: ArrayLike
) -> dict[str, NDArray[np.float64]]:
    """``rho_P = -h_P(x)`` on the exact sets for every predicate of ``formula``.

    Parameters
    ----------
    formula : Formula or str
    sets : mapping str -> Set
        The exact sets.
    states : array_like, shape (N, n)

    Returns
    -------
    dict str -> ndarray of shape (N,)

    Raises
    ------
    ValueError
        For a predicate without a set, or states of the wrong dimension.
    """
    f = as_formula(formula)
    x = np.asarray(states, dtype=float)
    if x.ndim != 2:
        raise ValueError(f"states must have shape (N, n), got {x.shape}")
    names = sorted(f.predicates())
    for name in names:
        if name not in sets:
            known = ", ".join(sorted(sets)) or "(none)"
            raise ValueError(f"unknown set '{name}' in the formula; known sets: {known}")
        s = sets[name]
        if s.dim != x.shape[1]:
            raise ValueError(f"set '{name}' is in R^{s.dim} but the states have {x.shape[1]} entries")
    h = batch_values([sets[name] for name in names], x)  # a field of obstacles in one expression
    return {name: -h[k] for k, name in enumerate(names)}


def verify_signal(
    formula: Formula | str, sets: Mapping[str, Set], times: ArrayLike, states: ArrayLike
) -> tuple[float, tuple[ConjunctReport, ...]]:
    """Robustness of ``formula`` and of each top-level conjunct on a sampled state signal.

    Parameters
    ----------
    formula : Formula or str
    sets : mapping str -> Set
        The exact sets.
    times : array_like, shape (N,)
        Strictly increasing sample times.
    states : array_like, shape (N, n)

    Returns
    -------
    robustness : float
        At the first sample time.
    conjuncts : tuple of ConjunctReport
    """
    f = as_formula(formula)
    t = np.asarray(times, dtype=float)
    x = np.asarray(states, dtype=float)
    parts = conjuncts(f)
    simple = _simple_conjuncts(parts, sets, t, x)
    values: list[float] | None = None
    if simple is not None:
        others = [c for c, value in zip(parts, simple) if value is None]
        found: list[float] = []
        if others:
            rest = others[0] if len(others) == 1 else And(*others)
            sig = predicate_signals(rest, sets, states)
            _, each = robustness_signals(rest, t, sig, others)
            found = [float(signal[0]) for signal in each]
        it = iter(found)
        values = [next(it) if value is None else value for value in simple]
        # the robustness of a conjunction at t_0 is the least of its conjuncts' there (the minimum of their
        # signals, elementwise and exact: the number the formula's signal has at t_0); a zero takes the
        # general path, whose minima decide the sign of a zero the same way every time
        rho = min(values)
        if any(value == 0.0 for value in values):
            values = None
    if values is None:  # the formula's robustness signal and its conjuncts' (the general path)
        sig = predicate_signals(f, sets, states)
        whole, each = robustness_signals(f, t, sig, parts)  # the conjuncts' signals are the formula's subformulas'
        values = [float(signal[0]) for signal in each]
        rho = float(whole[0])
    return rho, tuple(ConjunctReport(str(c), r, r > 0) for c, r in zip(parts, values))


def _simple_conjuncts(
    parts: Sequence[Formula], sets: Mapping[str, Set], t: NDArray[np.float64], x: NDArray[np.float64]
) -> list[float | None] | None:
    """The robustness at ``t_0`` of each conjunct ``G[a,b] P`` or ``F[a,b] P`` (``P`` a predicate), ``None``
    for the others; ``None`` for all when the general path must run (fewer than 2 such conjuncts, or
    inputs it checks: states not finite or of the wrong shape, times not increasing, unknown sets).

    Such a conjunct's robustness at ``t_0`` is ``min`` (``G``) or ``max`` (``F``) of ``rho_P = -h_P(x_k)``
    over the samples of its window at ``t_0`` (``+inf``/``-inf`` when empty), which the robustness signal's
    windowed minimum gives there too, exactly (a minimum is exact in any order): so only the extremes
    over the window are found ([`extremes`][stlqp.sets.batch.extremes]), and no signal is formed for the
    other sample times (tests/test_verify.py compares with the general path).
    """
    if len(parts) < 2 or x.ndim != 2 or t.ndim != 1 or t.shape[0] != x.shape[0] or not t.shape[0]:
        return None
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(t)) and np.all(np.diff(t) > 0)):
        return None
    out: list[float | None] = [None] * len(parts)
    windows: dict[tuple[Interval, bool], list[tuple[int, Set]]] = {}
    for k, c in enumerate(parts):
        if isinstance(c, (Always, Eventually)) and isinstance(c.child, Predicate):
            region = sets.get(c.child.name)
            if region is None or region.dim != x.shape[1]:
                return None
            windows.setdefault((c.interval, isinstance(c, Always)), []).append((k, region))
    if sum(len(v) for v in windows.values()) < 2:
        return None
    for (interval, always), members in windows.items():
        lo, hi = start_window(t, interval)
        if hi <= lo:
            for k, _ in members:
                out[k] = math.inf if always else -math.inf
            continue
        # min over the window of rho = -h is -(max h) (G), max of rho is -(min h) (F): a field of balls'
        # extremes without evaluating every ball at every sample (sets.batch.extremes)
        with np.errstate(all="ignore"):
            h = extremes([region for _, region in members], x[lo:hi], [always] * len(members))
        if np.any(np.isnan(h)):
            return None  # the general path says which signal
        for (k, _), value in zip(members, (-h).tolist()):
            out[k] = value
    return out


def closest_approach(
    times: ArrayLike,
    states: ArrayLike,
    first: Sequence[int],
    second: Sequence[int],
    relative_acceleration: float = 0.0,
) -> float:
    """A lower bound on ``min_t |p_1(t) - p_2(t)|`` over the whole run, between the samples too.

    On each interval between stored samples the difference ``D = p_1 - p_2``
    is compared with the chord ``D_k + s (D_{k+1} - D_k)``, whose distance
    to the origin is a closed form (``s = clip(-D_k . V / |V|^2, 0, 1)`` with
    ``V = D_{k+1} - D_k``). A motion with ``|D''| <= a`` strays at most
    ``a h^2 / 8`` from its chord over an interval of length ``h`` (the
    interpolation error of a linear interpolant, e.g. Atkinson, *An
    Introduction to Numerical Analysis*, 1989, Theorem 3.2), so the bound is
    exact for piecewise-linear motion (``a = 0``: single integrators under a
    held input, every substep stored) and conservative by that much otherwise.

    Parameters
    ----------
    times : array_like, shape (N,)
    states : array_like, shape (N, n)
    first, second : sequence of int
        The state coordinates of the two positions.
    relative_acceleration : float, default 0
        A bound ``a`` on ``|p_1'' - p_2''|`` (0: piecewise linear motion).

    Returns
    -------
    float
    """
    t = np.asarray(times, dtype=float)
    x = np.asarray(states, dtype=float)
    D = x[:, list(first)] - x[:, list(second)]
    if D.shape[0] == 1:
        return float(np.linalg.norm(D[0]))
    start, V = D[:-1], np.diff(D, axis=0)
    length2 = np.einsum("ij,ij->i", V, V)
    with np.errstate(invalid="ignore", divide="ignore"):
        s = np.where(length2 > 0.0, -np.einsum("ij,ij->i", start, V) / length2, 0.0)
    closest = start + np.clip(s, 0.0, 1.0)[:, None] * V
    h = np.diff(t)
    return float((np.linalg.norm(closest, axis=1) - relative_acceleration * h * h / 8.0).min())


def first_entry_time(set_: Set, times: ArrayLike, states: ArrayLike, after: float = -math.inf) -> float:
    """First sample time ``t_k >= after`` with ``h(x(t_k)) <= 0``; ``inf`` if none.

    ``after`` is compared with a relative tolerance of ``1e-9``.
    """
    t = np.asarray(times, dtype=float)
    x = np.asarray(states, dtype=float)
    tol = 1e-9 * max(1.0, abs(after)) if math.isfinite(after) else 0.0
    ok = (t >= after - tol) & (np.asarray(set_.value(x), dtype=float) <= 0.0)
    idx = np.flatnonzero(ok)
    return float(t[idx[0]]) if idx.size else math.inf


def verify_run(
    formula: Formula | str,
    sets: Mapping[str, Set],
    trajectory: Trajectory,
    input_limits: InputPolytope | None = None,
    schedule: Schedule | None = None,
    *,
    sample_every: float | None = None,
) -> RunReport:
    """Verify one closed-loop run on the exact sets.

    Parameters
    ----------
    formula : Formula or str
        The original formula.
    sets : mapping str -> Set
        The exact sets by name.
    trajectory : Trajectory
        The run; every sample of ``trajectory.t`` is used.
    input_limits : InputPolytope, optional
        ``A u <= b``; the violation is 0 when omitted.
    schedule : Schedule, optional
        When given, the first entry time of each of its reach tasks is
        reported. Tasks with the same key (``"S1 by 5"``) are merged, with
        the latest of their window starts.
    sample_every : float, optional
        Sampled semantics (``docs/method.md``, "Sampled semantics"): the formula is checked on the
        samples at ``t = k T`` (which must be samples of the run), as a discrete-time tool checks it
        at its steps; the robustness on every sample is kept as ``continuous_robustness``.

    Returns
    -------
    RunReport
    """
    f = as_formula(formula)
    t = np.asarray(trajectory.t, dtype=float)
    x = np.asarray(trajectory.x, dtype=float)
    u = np.asarray(trajectory.u, dtype=float)
    if x.ndim != 2 or x.shape[0] != t.shape[0]:
        raise ValueError(f"trajectory states have shape {x.shape}, expected ({t.shape[0]}, n)")
    continuous = None
    if sample_every is None:
        rho, parts = verify_signal(f, sets, t, x)
    else:
        at = sample_indices(t, sample_every)
        rho, parts = verify_signal(f, sets, t[at], x[at])
        continuous = verify_signal(f, sets, t, x)[0]

    starts: dict[str, float] = {}
    deadlines: dict[str, float] = {}
    names: dict[str, str] = {}
    if schedule is not None:
        for task in schedule.reach_tasks():
            key, window = task.reach_key, task.reach_window
            if key is None or window is None:  # reach_tasks() yields only tasks with a reach window
                continue
            s, d = window
            starts[key] = max(s, starts.get(key, -math.inf))
            deadlines[key] = d
            names[key] = task.set_name
    reach_times = {}
    for key, start in starts.items():
        name = names[key]
        if name not in sets:
            raise ValueError(f"schedule task '{key}': unknown set '{name}'")
        reach_times[key] = first_entry_time(sets[name], t, x, after=start)

    if u.size:
        max_input = float(np.max(np.abs(u)))
        max_norm = float(np.max(np.linalg.norm(u.reshape(u.shape[0], -1), axis=1)))
    else:
        max_input = max_norm = 0.0
    violation = 0.0
    if input_limits is not None and u.size:
        violation = float(np.max(input_limits.violation(u)))
    span = float(t[-1] - t[0])
    fh = f.horizon()
    complete = math.isfinite(fh) and span >= fh - 1e-9 * max(1.0, fh)
    return RunReport(
        tuple(float(v) for v in x[0]),
        rho > 0,
        rho,
        parts,
        reach_times,
        max_input,
        max_norm,
        violation,
        trajectory.qp_stats(),
        deadlines,
        float(t[-1]),
        complete,
        sample_every,
        continuous,
    )
