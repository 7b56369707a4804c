"""Monte Carlo sweeps over initial conditions, on Dask.

Problem solved
--------------
A prescribed-time guarantee is a claim about *every* start. A user wants to
know from what fraction of starts the closed loop actually satisfies the
formula (sampled data, input limits and slack included), how the robustness
is distributed, and which starts are worst, so they can be replayed. This
module samples initial conditions from a named set (optionally minus other
sets) or a box, simulates and verifies every one, and summarises:

* the satisfaction rate with a 95 % Wilson score interval
  (Wilson 1927; Agresti and Coull 1998, eq. (4)):
  ``(p + z^2/2n +- z sqrt(p(1-p)/n + z^2/4n^2)) / (1 + z^2/n)``, ``z = 1.96``;
* the robustness histogram (figure);
* the worst runs with the ``stlqp run --x0`` command that replays each;
* QP fallback counts.

A seed gives the same report with 1, 2 or any number of workers, on a local
cluster or on one at ``scheduler``: the samples are drawn in the calling
process and split into chunks whose size does not depend on the workers
(``docs/method.md``, "Monte Carlo sweeps"; the command: ``docs/cli.md``).
"""

from __future__ import annotations

import json
import math
import os
import sys
import warnings
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from stlqp.core.errors import SpecError, SweepInputError
from stlqp.core.jsonsafe import jsonable

__all__ = [
    "SweepInputError",
    "SweepRecord",
    "SweepReport",
    "sample_initial_states",
    "wilson_interval",
    "run_sweep",
    "check_set_names",
    "evaluate_chunk",
    "default_chunk_size",
]

#: Memory one Dask task may spend on its runs' arrays (batch states and
#: inputs, their per-run copies, the compact step log); the default chunk size
#: is what fits ([`default_chunk_size`][stlqp.sweep.default_chunk_size]).
CHUNK_MEMORY = 512 * 2**20

#: Smallest and largest default chunk size: larger batches cost less per start,
#: up to the memory they need (measurements: docs/performance.md, "Sweeps").
CHUNK_LIMITS = (10, 200)


@dataclass(frozen=True)
class SweepRecord:
    """The verdict on one sampled start."""

    index: int
    x0: tuple[float, ...]
    satisfied: bool
    robustness: float
    qp_failures: int
    max_slack: float
    diverged: bool = False  # the state or input became non-finite: not satisfied, robustness -inf


@dataclass(frozen=True)
class SweepReport:
    """Summary of a sweep (``sweep.json``)."""

    spec: str
    samples: int
    seed: int
    sampler: str
    dt: float | None
    satisfied: int
    rate: float
    rate_low: float
    rate_high: float
    robustness_quantiles: dict[str, float]
    qp_failures: int
    runs_with_failures: int
    worst: tuple[SweepRecord, ...]
    records: tuple[SweepRecord, ...]
    diverged: int = 0

    def to_dict(self, include_records: bool = True) -> dict:
        """JSON-safe dictionary."""
        data = asdict(self)
        if not include_records:
            data.pop("records")
        return jsonable(data)

    def summary(self, spec_path: str) -> str:
        """Readable text: rate, interval, quantiles, worst runs with replay commands."""
        q = self.robustness_quantiles
        lines = [
            f"{self.spec}: {self.satisfied}/{self.samples} sampled starts satisfy the formula "
            f"({100 * self.rate:.1f} %, 95 % interval {100 * self.rate_low:.1f}-{100 * self.rate_high:.1f} %)",
            f"  samples: {self.sampler}, seed {self.seed}",
            "  robustness: " + ", ".join(f"{k} {v:.4f}" for k, v in q.items()),
            f"  QP fallbacks: {self.qp_failures} steps in {self.runs_with_failures} runs",
            f"  diverged (non-finite state or input): {self.diverged} runs",
            "  worst runs (replay with the command shown):",
        ]
        dt = "" if self.dt is None else f" --dt={self.dt!r}"
        for r in self.worst:
            x0 = ",".join(repr(v) for v in r.x0)  # full precision: the replay is the same run
            lines.append(
                f"    #{r.index:<5} robustness {r.robustness:+.4f}  satisfied {str(r.satisfied):<5}  "
                f"stlqp run {spec_path} --x0={x0}{dt}"
            )
        return "\n".join(lines)


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95 % Wilson score interval of a binomial proportion (module docstring)."""
    if n <= 0:
        return 0.0, 1.0
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


def sample_initial_states(
    samples: int,
    rng: np.random.Generator,
    *,
    dim: int,
    region=None,
    outside: Sequence = (),
    box: tuple[NDArray, NDArray] | None = None,
    max_rounds: int = 200,
) -> NDArray[np.float64]:
    """Uniform samples from ``region`` (a Set) within ``box``, not in any of ``outside``.

    Rejection sampling from the box (the region's bounding box when no box
    is given). Raises ``ValueError`` if the accepted fraction is too small
    to reach ``samples`` within ``max_rounds`` rounds.
    """
    if samples < 1:
        raise SweepInputError(f"--samples must be at least 1, got {samples}")
    if box is None:
        if region is None or region.bounding_box() is None:
            raise SweepInputError("give --box LO,HI,... when the region is unbounded or not given")
        lower, upper = (np.asarray(v, dtype=float)[:dim] for v in region.bounding_box())
    else:
        lower, upper = (np.asarray(v, dtype=float) for v in box)
        if lower.shape != (dim,) or upper.shape != (dim,):
            raise SweepInputError(f"--box needs {dim} lower and {dim} upper bounds")
        if np.any(lower >= upper):
            raise SweepInputError("--box lower bounds must be below the upper bounds")
    accepted: list[NDArray] = []
    count = 0
    batch = max(1024, 4 * samples)
    for _ in range(max_rounds):
        X = lower + (upper - lower) * rng.random((batch, dim))
        keep = np.ones(batch, dtype=bool)
        if region is not None:
            keep &= region.value(X) <= 0.0
        for excluded in outside:
            keep &= excluded.value(X) > 0.0
        accepted.append(X[keep])
        count += int(keep.sum())
        if count >= samples:
            return np.concatenate(accepted)[:samples]
    raise SweepInputError(f"only {count} of {samples} samples fell in the region after {max_rounds} rounds")


def default_chunk_size(state_dim: int, input_dim: int, t_final: float, dt: float, substeps: int) -> int:
    """Samples per Dask task: as many as fit in `CHUNK_MEMORY`, within `CHUNK_LIMITS`.

    A start costs ``16 (n + m)`` bytes per integration substep (states and
    inputs, in the batch's arrays and in its own trajectory) and about 80
    bytes per control step (the compact step log). The size depends only on
    the spec and ``dt``, never on the number of workers, so a seed still gives
    the same report on any cluster.
    """
    from stlqp.sim.simulate import control_grid

    n_steps, _ = control_grid(dt, 0.0, t_final, substeps)
    per_start = 16 * (state_dim + input_dim) * (n_steps * substeps + 1) + 80 * n_steps
    low, high = CHUNK_LIMITS
    return int(min(max(CHUNK_MEMORY // per_start, low), high))


def evaluate_chunk(
    spec_path: str, dt: float | None, first_index: int, starts: NDArray[np.float64]
) -> list[SweepRecord]:
    """Simulate and verify ``starts`` with the spec's controller (one Dask task).

    Starts that need no bridge chain share the schedule's phases and are
    stepped together with [`stlqp.sim.batch.simulate_batch`][stlqp.sim.batch.simulate_batch] (equal to the
    one-at-a-time path to rounding, and faster: ``docs/performance.md``); the
    others, and the paper formulation (singular Hessian, no batch solver), go through
    [`stlqp.pipeline.run`][stlqp.pipeline.run]. A start whose state or input becomes non-finite
    is recorded as ``diverged`` (not satisfied, robustness ``-inf``) and the
    others are still evaluated (when it was in the batch, the batch's starts
    are redone one at a time). Module-level so that Dask can ship it by reference.
    """
    with warnings.catch_warnings(), np.errstate(all="ignore"):
        # a diverging start is recorded below; NumPy's warnings would only add noise
        warnings.simplefilter("ignore", RuntimeWarning)
        return _evaluate(spec_path, dt, first_index, starts)


def _evaluate(spec_path: str, dt: float | None, first_index: int, starts: NDArray[np.float64]) -> list[SweepRecord]:
    """[`evaluate_chunk`][stlqp.sweep.evaluate_chunk] without the warning filters."""
    from stlqp.control import formulations
    from stlqp.control.controller import Controller
    from stlqp.io.spec import load_spec
    from stlqp.logic.verify import verify_run
    from stlqp.pipeline import build, plan_runs, run
    from stlqp.sim.batch import simulate_batch

    problem = load_spec(spec_path)
    step = problem.dt if dt is None else float(dt)
    _, schedule = build(problem)
    x0s = [tuple(float(v) for v in x) for x in starts]
    plans = plan_runs(problem, schedule, x0s)
    shared = [k for k, plan in enumerate(plans) if not plan.bridges]
    if not formulations.get(problem.options.formulation).strictly_convex:
        shared = []  # no exact batched solver for a singular Hessian: one state at a time
    results: dict[int, tuple] = {}
    if shared:
        controller = Controller(problem.system, schedule.phases, problem.input_limits, problem.options)
        try:
            trajs = simulate_batch(
                controller,
                problem.system,
                np.asarray([x0s[k] for k in shared]),
                problem.t_final,
                step,
                substeps=problem.substeps,
            )
        except FloatingPointError:  # some start diverged: find which, one at a time, below
            trajs = None
        if trajs is not None:
            for k, traj in zip(shared, trajs):
                results[k] = (traj, verify_run(problem.formula, problem.sets, traj, problem.input_limits, schedule))
    out = []
    for k in range(len(x0s)):
        if k not in results:
            try:
                (results[k],) = run(problem, x0s=[x0s[k]], dt=step, schedule=schedule, plans=[plans[k]])
            except FloatingPointError:
                out.append(SweepRecord(first_index + k, x0s[k], False, -math.inf, 0, 0.0, diverged=True))
                continue
        traj, report = results[k]
        stats = traj.qp_stats()
        out.append(
            SweepRecord(
                first_index + k,
                x0s[k],
                bool(report.satisfied),
                float(report.robustness),
                int(stats.failures),
                float(stats.max_slack),
            )
        )
    return out


def check_set_names(problem, region: str | None, outside: Sequence[str]) -> None:
    """``SpecError`` (``FILE: --region: unknown set ...``) unless every named set is in the spec."""
    for key, names in (("--region", [region] if region else []), ("--outside", list(outside))):
        for name in names:
            if name not in problem.sets:
                raise SpecError(
                    problem.source, key, f"unknown set {name!r}; the spec defines: {', '.join(sorted(problem.sets))}"
                )


def _sampler_text(
    region: str | None, outside: Sequence[str], box: tuple[Sequence[float], Sequence[float]] | None
) -> str:
    """``uniform in set S0 within box [..]..[..], outside O1, O2``: how the starts were drawn."""
    return (
        "uniform in "
        + (f"set {region}" if region else "the box")
        + (
            f" within box {list(box[0])}..{list(box[1])}"
            if box and region
            else (f" {list(box[0])}..{list(box[1])}" if box else "")
        )
        + (f", outside {', '.join(outside)}" if outside else "")
    )


def _robustness_quantiles(rob: NDArray[np.float64]) -> dict[str, float]:
    """``min``, ``p01``, ``p10``, ``median`` and ``max`` of the robustness values."""
    return {
        "min": float(rob.min()),
        "p01": float(np.quantile(rob, 0.01)),
        "p10": float(np.quantile(rob, 0.10)),
        "median": float(np.median(rob)),
        "max": float(rob.max()),
    }


@dataclass(frozen=True)
class _SweepSetup:
    """What a sweep evaluates, before any run: the spec's name, the starts and how they were drawn, the chunks.

    Attributes
    ----------
    spec : str
        The spec's name.
    sampler : str
        How the starts were drawn (``SweepReport.sampler``).
    chunks : tuple of (int, ndarray)
        ``(index of the first start, starts)`` of every Dask task, in sample order.
    """

    spec: str
    sampler: str
    chunks: tuple[tuple[int, NDArray[np.float64]], ...]


def _setup_sweep(
    spec_path: str,
    samples: int,
    region: str | None,
    outside: Sequence[str],
    box: tuple[Sequence[float], Sequence[float]] | None,
    seed: int,
    dt: float | None,
    chunk_size: int | None,
) -> _SweepSetup:
    """Load the spec, check the set names, draw the starts and cut them into chunks ([`run_sweep`][stlqp.sweep.run_sweep])."""
    from stlqp.io.spec import load_spec

    problem = load_spec(spec_path)
    check_set_names(problem, region, outside)
    names = dict(problem.sets)
    rng = np.random.default_rng(seed)
    dim = problem.system.state_dim
    starts = sample_initial_states(
        samples,
        rng,
        dim=dim,
        region=names[region] if region else None,
        outside=[names[n] for n in outside],
        box=(np.asarray(box[0]), np.asarray(box[1])) if box else None,
    )
    sampler = _sampler_text(region, outside, box)
    if chunk_size is None:
        chunk_size = default_chunk_size(
            dim, problem.system.input_dim, problem.t_final, problem.dt if dt is None else float(dt), problem.substeps
        )
    if chunk_size < 1:
        raise SweepInputError(f"chunk_size must be at least 1, got {chunk_size}")
    chunks = tuple((i, starts[i : i + chunk_size]) for i in range(0, samples, chunk_size))
    return _SweepSetup(problem.name, sampler, chunks)


def _summarise(
    setup: _SweepSetup, records: list[SweepRecord], samples: int, seed: int, dt: float | None, worst: int
) -> SweepReport:
    """The report of the evaluated ``records`` (in any order: sorted by index here)."""
    records = sorted(records, key=lambda r: r.index)
    rob = np.array([r.robustness for r in records])
    satisfied = sum(r.satisfied for r in records)
    low, high = wilson_interval(satisfied, samples)
    order = np.argsort(rob, kind="stable")[:worst]
    return SweepReport(
        spec=setup.spec,
        samples=samples,
        seed=seed,
        sampler=setup.sampler,
        dt=dt,
        satisfied=int(satisfied),
        rate=satisfied / samples,
        rate_low=low,
        rate_high=high,
        robustness_quantiles=_robustness_quantiles(rob),
        qp_failures=sum(r.qp_failures for r in records),
        diverged=sum(r.diverged for r in records),
        runs_with_failures=sum(1 for r in records if r.qp_failures),
        worst=tuple(records[i] for i in order),
        records=tuple(records),
    )


def run_sweep(
    spec_path: str,
    samples: int,
    *,
    region: str | None = None,
    outside: Sequence[str] = (),
    box: tuple[Sequence[float], Sequence[float]] | None = None,
    seed: int = 0,
    workers: int | None = None,
    scheduler: str | None = None,
    dt: float | None = None,
    worst: int = 10,
    progress: Callable[[int, int], None] | None = None,
    chunk_size: int | None = None,
) -> SweepReport:
    """Sample starts, evaluate them on Dask, and summarise (module docstring).

    Parameters
    ----------
    spec_path : str
        Spec file (TOML).
    samples : int
        Number of initial conditions.
    region : str, optional
        Name of a set of the spec to sample from.
    outside : sequence of str
        Names of sets the samples must not be in.
    box : (lower, upper), optional
        Sampling box (needed when the region is unbounded or absent).
    seed : int
        Seed of the sampler; the report depends only on it (and the spec).
    workers : int, optional
        Local cluster size (default: all cores). Ignored with ``scheduler``.
    scheduler : str, optional
        Address of an existing Dask scheduler.
    dt : float, optional
        Control period (default: the spec's).
    worst : int
        Number of worst runs to list.
    progress : callable, optional
        ``progress(done, total)`` after each finished chunk.
    chunk_size : int, optional
        Samples per Dask task (default [`default_chunk_size`][stlqp.sweep.default_chunk_size]: 99 for
        scenario 2 at dt = 1 ms). The report depends on the seed (and on the
        chunk size only through rounding-level differences between batch
        sizes), never on the number of workers.
    """
    setup = _setup_sweep(spec_path, samples, region, outside, box, seed, dt, chunk_size)
    records = _evaluate_on_dask(str(spec_path), dt, setup.chunks, workers, scheduler, progress)
    return _summarise(setup, records, samples, seed, dt, worst)


def _evaluate_on_dask(spec_path, dt, chunks, workers, scheduler, progress) -> list[SweepRecord]:
    from dask.distributed import Client, LocalCluster, as_completed

    cluster = None
    if scheduler:
        client = Client(scheduler)
    else:
        n = workers or os.cpu_count() or 1
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None)
        client = Client(cluster)
    try:
        futures = [client.submit(evaluate_chunk, spec_path, dt, first, block, pure=False) for first, block in chunks]
        records: list[SweepRecord] = []
        done = 0
        for future in as_completed(futures):
            records.extend(future.result())
            done += 1
            if progress is not None:
                progress(done, len(futures))
        return records
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def write_outputs(
    report: SweepReport, out_dir: str | Path, plane: tuple[int, int] = (0, 1), names: tuple[str, ...] = ()
) -> list[str]:
    """``sweep.json`` and ``robustness_hist.png`` ([`stlqp.io.figures.sweep`][stlqp.io.figures.sweep]) under
    ``out_dir``; the map of the starts on the state coordinates ``plane`` (named by ``names``)."""
    from stlqp.io.figures.common import save
    from stlqp.io.figures.sweep import robustness_histogram

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "sweep.json"
    path.write_text(json.dumps(report.to_dict(), indent=2))
    fig = robustness_histogram(
        [r.robustness for r in report.records],
        report.spec,
        report.satisfied,
        report.samples,
        (report.rate, report.rate_low, report.rate_high),
        starts=[r.x0 for r in report.records] if report.records else None,
        plane=plane,
        names=names,
    )
    fig_path = save(fig, out_dir / "robustness_hist.png", dpi=130)
    return [str(path), str(fig_path)]


def terminal_progress(stream=sys.stderr) -> Callable[[int, int], None] | None:
    """A ``progress(done, total)`` that redraws one line, or None when not a terminal."""
    if not stream.isatty():
        return None

    def show(done: int, total: int) -> None:
        width = 30
        filled = int(width * done / total)
        stream.write(f"\r[{'#' * filled}{'.' * (width - filled)}] {done}/{total} chunks")
        if done == total:
            stream.write("\n")
        stream.flush()

    return show
