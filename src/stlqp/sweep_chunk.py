"""One task of a sweep: a chunk of starts of one spec, simulated and verified where it runs.

Problem solved
--------------
A Dask worker is another process, often on another machine, that shares no
folder with the client: it must receive everything a chunk needs. A
[`ChunkJob`][stlqp.sweep_chunk.ChunkJob] carries the spec as its content (the
parsed TOML tables, [`SpecContent`][stlqp.sweep_chunk.SpecContent], small and
plain to pickle, read again by the spec reader on the worker), the control
period, the parameter point's index and the starts; a worker needs only
stlqp installed.

[`evaluate_chunk`][stlqp.sweep_chunk.evaluate_chunk] never loses a start: a
start whose state or input becomes non-finite is ``diverged`` (not
satisfied, robustness ``-inf``), one whose evaluation raises is ``failed``
with the exception's message (not satisfied, robustness ``-inf``), and the
others are still evaluated (``docs/sweeps.md``).
"""

from __future__ import annotations

import math
import tomllib
import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from stlqp.io.spec import Problem
    from stlqp.logic.stl import Formula
    from stlqp.logic.verify import RunReport

__all__ = ["SweepRecord", "SpecContent", "ChunkJob", "evaluate_chunk"]

#: Longest error message kept in a failed start's record.
ERROR_CHARS = 500


@dataclass(frozen=True)
class SweepRecord:
    """The verdict on one sampled start.

    Attributes
    ----------
    index : int
        The start's place among the sampled starts (of its parameter point).
    x0 : tuple of float
        The start.
    satisfied : bool
        The run satisfies the formula.
    robustness : float
        The formula's robustness on the run (``-inf`` when diverged or failed).
    qp_failures : int
        Control steps that used the QP's fallback.
    max_slack : float
        Largest slack of a relaxed reach row.
    diverged : bool
        The state or input became non-finite.
    point : int
        The parameter point (0 without ``--param``).
    failed : bool
        The evaluation raised; ``error`` says what.
    error : str
        ``Type: message`` of the exception (empty unless ``failed``).
    safety_exit : bool
        The run left a set the formula keeps ([`safety_exit`][stlqp.sweep_chunk.safety_exit]).
    """

    index: int
    x0: tuple[float, ...]
    satisfied: bool
    robustness: float
    qp_failures: int
    max_slack: float
    diverged: bool = False
    point: int = 0
    failed: bool = False
    error: str = ""
    safety_exit: bool = False


def safety_exit(formula: Formula, report: RunReport) -> bool:
    """The run left a kept set: a top-level conjunct ``G[a,b] NAME`` (or ``G[a,b] !NAME``) has robustness ``< 0``.

    A state on the boundary (robustness 0) has not left the closed set ``{h <= 0}``.
    """
    from stlqp.logic.stl import Always, Not, Predicate, conjuncts

    def kept(part: Formula) -> bool:
        child = part.child if isinstance(part, Always) else None
        return isinstance(child, Predicate) or (isinstance(child, Not) and isinstance(child.child, Predicate))

    return any(kept(part) and c.robustness < 0 for part, c in zip(conjuncts(formula), report.conjuncts))


def failed_record(index: int, x0: tuple[float, ...], point: int, exc: BaseException) -> SweepRecord:
    """The record of a start whose evaluation raised ``exc``: not satisfied, robustness ``-inf``."""
    text = " ".join(f"{type(exc).__name__}: {exc}".split())[:ERROR_CHARS]
    return SweepRecord(index, x0, False, -math.inf, 0, 0.0, point=point, failed=True, error=text)


@dataclass(frozen=True)
class SpecContent:
    """A spec as content: what travels to the workers instead of a path.

    Attributes
    ----------
    source : str
        The file it was read from, as given (used in messages only).
    data : mapping
        Its tables, as `tomllib` read them (with a parameter point's values written in).
    name : str
        The spec's name when it gives none (the file's stem).
    """

    source: str
    data: Mapping[str, Any]
    name: str

    @classmethod
    def read(cls, path: str | Path) -> SpecContent:
        """Read and check the spec file ``path`` (a `SpecError` as `stlqp.io.spec.load_spec`)."""
        from stlqp.io.spec import load_spec

        load_spec(path)  # every message about the file and its content, with its key
        data = tomllib.loads(Path(path).read_bytes().decode("utf-8-sig"))
        return cls(str(path), data, Path(path).stem or str(path))

    def problem(self) -> Problem:
        """The validated [`Problem`][stlqp.io.spec.Problem] (the spec reader's checks, on this process)."""
        from stlqp.io.spec import parse_spec

        return parse_spec(self.data, self.source, default_name=self.name)


@dataclass(frozen=True)
class ChunkJob:
    """Everything one Dask task needs (nothing is read from the worker's disk).

    Attributes
    ----------
    chunk : int
        The task's number in the sweep (the resume file keys its records by it).
    spec : SpecContent
        The spec, with the point's parameter values written in.
    dt : float or None
        Control period (None: the spec's).
    point : int
        The parameter point.
    first_index : int
        Index of the first start.
    starts : ndarray, shape (k, n)
        The starts.
    """

    chunk: int
    spec: SpecContent
    dt: float | None
    point: int
    first_index: int
    starts: NDArray[np.float64]


def evaluate_chunk(job: ChunkJob) -> list[SweepRecord]:
    """Simulate and verify the starts of ``job`` with its spec's controller (one Dask task).

    Starts that need no bridge chain share the schedule's phases and are
    stepped together with [`stlqp.sim.batch.simulate_batch`][stlqp.sim.batch.simulate_batch] (equal to the
    one-at-a-time path to rounding, and faster: ``docs/performance.md``); the
    others, and the paper formulation (singular Hessian, no batch solver), go through
    [`stlqp.pipeline.run`][stlqp.pipeline.run]. When the batch raises, its starts are redone one at a
    time, so that a diverging start is ``diverged`` and one whose evaluation raises is
    ``failed`` with its message, and the others are still evaluated. Module-level
    so that Dask ships it by reference.
    """
    with warnings.catch_warnings(), np.errstate(all="ignore"):
        # a diverging start is recorded below; NumPy's warnings would only add noise
        warnings.simplefilter("ignore", RuntimeWarning)
        return _evaluate(job)


def _batch_results(problem, schedule, x0s, plans, step) -> dict[int, tuple]:
    """``{k: (trajectory, report)}`` of the starts the batch simulator can step together (none if it raises)."""
    from stlqp.control import formulations
    from stlqp.control.controller import Controller
    from stlqp.sim.batch import simulate_batch

    shared = [k for k, plan in enumerate(plans) if plan is not None and not plan.bridges]
    if not shared or not formulations.get(problem.options.formulation).strictly_convex:
        return {}  # no exact batched solver for a singular Hessian: one state at a time
    controller = Controller(problem.system, schedule.phases, problem.input_limits, problem.options)
    try:
        trajs = simulate_batch(
            controller,
            problem.system,
            np.asarray([x0s[k] for k in shared]),
            problem.t_final,
            step,
            substeps=problem.substeps,
            disturbance=problem.disturbance,
        )
        return {
            k: (
                traj,
                problem.verify_run(traj, schedule),
            )
            for k, traj in zip(shared, trajs)
        }
    except Exception:  # noqa: BLE001 - a start diverged or raised: each is redone alone, and recorded
        return {}


def _evaluate(job: ChunkJob) -> list[SweepRecord]:
    """[`evaluate_chunk`][stlqp.sweep_chunk.evaluate_chunk] without the warning filters."""
    from stlqp.pipeline import at_period, build, continued, double_integrator_rates, plan_runs, run

    problem = job.spec.problem()
    step = problem.dt if job.dt is None else float(job.dt)
    problem = at_period(problem, step)  # the inter-sample margin of the period the sweep runs at
    _, schedule = build(problem)
    x0s = [tuple(float(v) for v in x) for x in job.starts]
    try:
        plans: list = list(plan_runs(problem, schedule, x0s))
    except Exception:  # noqa: BLE001 - planned one start at a time below, where a failure is recorded
        plans = [None] * len(x0s)
    results = _batch_results(problem, schedule, x0s, plans, step)
    rates = double_integrator_rates(problem) if results else None
    for k, (traj, report) in list(results.items()):  # as stlqp run: a failed run continues (re-choice, recovery)
        try:
            results[k] = continued(problem, schedule, schedule.phases, traj, report, rates)
        except Exception:  # noqa: BLE001 - redone alone below, where a failure is recorded with its message
            del results[k]
    out = []
    for k, x0 in enumerate(x0s):
        index = job.first_index + k
        if k not in results:
            try:
                plan = plans[k] if plans[k] is not None else plan_runs(problem, schedule, [x0])[0]
                (results[k],) = run(problem, x0s=[x0], dt=step, schedule=schedule, plans=[plan])
            except FloatingPointError:
                out.append(SweepRecord(index, x0, False, -math.inf, 0, 0.0, diverged=True, point=job.point))
                continue
            except Exception as exc:  # noqa: BLE001 - recorded as failed with its message, the chunk goes on
                out.append(failed_record(index, x0, job.point, exc))
                continue
        traj, report = results[k]
        stats = traj.qp_stats()
        out.append(
            SweepRecord(
                index,
                x0,
                bool(report.satisfied),
                float(report.robustness),
                int(stats.failures),
                float(stats.max_slack),
                point=job.point,
                safety_exit=safety_exit(problem.formula, report),
            )
        )
    return out
