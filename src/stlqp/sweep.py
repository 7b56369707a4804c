"""Sweeps: Monte Carlo over initial states, and over the spec's numbers, on Dask.

Problem solved
--------------
A prescribed-time guarantee is a claim about *every* start. A user wants to
know from what fraction of starts the closed loop actually satisfies the
formula (sampled data, input limits and slack included), how the robustness
is distributed, which starts are worst (to replay them), and how all this
changes with the mission's and the controller's numbers (a deadline, a set's
radius, the input bound, ``dt``, ``margin``, ``mu``). This module samples
initial conditions from a named set (optionally minus other sets) or a box,
or takes the spec's own, at every point of a parameter grid or random draw
([`stlqp.sweep_params`][stlqp.sweep_params]), cuts them into chunks that carry
the spec as content ([`stlqp.sweep_chunk`][stlqp.sweep_chunk]), evaluates them
on a local or remote Dask cluster ([`stlqp.sweep_dask`][stlqp.sweep_dask]),
appends each chunk's records to a file in the output folder as it arrives so
that ``resume`` computes only what is missing
([`stlqp.sweep_store`][stlqp.sweep_store]), and summarises
([`stlqp.sweep_report`][stlqp.sweep_report]: the satisfaction rate with its
95 % Wilson score interval, Wilson 1927; Agresti and Coull 1998, eq. (4)).

A seed gives the same report with 1, 2 or any number of workers, on a local
cluster or on one at ``scheduler``, interrupted and resumed or not: the
samples are drawn in the calling process and split into chunks whose size
does not depend on the workers (``docs/sweeps.md``; ``docs/method.md``,
"Monte Carlo sweeps").
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from stlqp.core.errors import SpecError, SweepInputError
from stlqp.core.version import __version__
from stlqp.sweep_chunk import ChunkJob, SpecContent, SweepRecord, evaluate_chunk
from stlqp.sweep_params import ParameterRange, apply_parameters, parameter_points, parse_parameter, point_label
from stlqp.sweep_report import PointSummary, SweepReport, summarise, wilson_interval
from stlqp.sweep_store import SweepStore

if TYPE_CHECKING:
    from stlqp.io.spec import Problem

__all__ = [
    "SweepInputError",
    "SweepInterrupted",
    "SweepRecord",
    "SweepReport",
    "PointSummary",
    "sample_initial_states",
    "wilson_interval",
    "run_sweep",
    "check_set_names",
    "evaluate_chunk",
    "default_chunk_size",
    "write_outputs",
]

#: Memory one Dask task may spend on its runs' arrays (batch states and
#: inputs, their per-run copies, the compact step log); the default chunk size
#: is what fits ([`default_chunk_size`][stlqp.sweep.default_chunk_size]).
CHUNK_MEMORY = 512 * 2**20

#: Smallest and largest default chunk size: larger batches cost less per start,
#: up to the memory they need (measurements: docs/performance.md, "Sweeps").
CHUNK_LIMITS = (10, 200)


class SweepInterrupted(KeyboardInterrupt):
    """Ctrl-C during a sweep: what was kept, and where.

    Attributes
    ----------
    kept, total : int
        Chunks whose records are in the records file, and all chunks.
    records_path : Path or None
        The records file (None when the sweep had no output folder).
    """

    def __init__(self, kept: int, total: int, records_path: Path | None) -> None:
        self.kept = kept
        self.total = total
        self.records_path = records_path
        super().__init__(f"{kept} of {total} chunks kept")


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


def check_set_names(problem, region: str | None, outside: Sequence[str]) -> None:
    """``SpecError`` (``FILE: --region: unknown set ...``) unless every named set is in the spec."""
    for key, names in (("--region", [region] if region else []), ("--outside", list(outside))):
        for name in names:
            if name not in problem.sets:
                raise SpecError(
                    problem.source, key, f"unknown set {name!r}; the spec defines: {', '.join(sorted(problem.sets))}"
                )


def _sampler_text(
    samples: int | None,
    region: str | None,
    outside: Sequence[str],
    box: tuple[Sequence[float], Sequence[float]] | None,
) -> str:
    """``uniform in set S0 within box [..]..[..], outside O1, O2``: how the starts were drawn."""
    if samples is None:
        return "the spec's simulation.x0"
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


@dataclass(frozen=True)
class _SweepSetup:
    """What a sweep evaluates, before any run.

    Attributes
    ----------
    spec : str
        The spec's name.
    sampler : str
        How the starts were drawn (``SweepReport.sampler``).
    ranges : tuple of ParameterRange
        The ``--param`` ranges.
    points : tuple of dict
        The parameter values at each point (one empty point without ``--param``).
    jobs : tuple of ChunkJob
        Every Dask task, by point and sample order.
    manifest : dict
        What identifies the sweep in its output folder (``sweep-manifest.json``).
    """

    spec: str
    sampler: str
    ranges: tuple[ParameterRange, ...]
    points: tuple[dict[str, float | int], ...]
    jobs: tuple[ChunkJob, ...]
    manifest: dict[str, Any]


def _point_spec(content: SpecContent, values: dict[str, float | int]) -> tuple[SpecContent, Problem]:
    """The spec at one parameter point and its problem; the spec reader's refusal names the ``--param``."""
    if not values:
        return content, content.problem()
    spec = SpecContent(content.source, apply_parameters(content.data, values), content.name)
    try:
        return spec, spec.problem()
    except SpecError as exc:
        raise SpecError(exc.file, f"{exc.key} (with --param {point_label(values)})", exc.message) from None


def _starts(
    problem: Problem,
    samples: int | None,
    region: str | None,
    outside: Sequence[str],
    box: tuple[Sequence[float], Sequence[float]] | None,
    seed: int,
) -> NDArray[np.float64]:
    """The starts of one point: drawn with ``default_rng(seed)`` (the same draws at every point), or the spec's."""
    if samples is None:
        if not problem.x0:
            raise SweepInputError("the spec has no simulation.x0: give --samples N with --region or --box")
        return np.asarray(problem.x0, dtype=float)
    names = dict(problem.sets)
    return sample_initial_states(
        samples,
        np.random.default_rng(seed),
        dim=problem.system.state_dim,
        region=names[region] if region else None,
        outside=[names[n] for n in outside],
        box=(np.asarray(box[0]), np.asarray(box[1])) if box else None,
    )


def _setup_sweep(
    spec_path: str | Path,
    samples: int | None,
    region: str | None,
    outside: Sequence[str],
    box: tuple[Sequence[float], Sequence[float]] | None,
    seed: int,
    dt: float | None,
    chunk_size: int | None,
    params: Sequence[str | ParameterRange],
    param_random: int | None,
) -> _SweepSetup:
    """Read the spec, check the names, expand the parameters, draw the starts, cut the chunks."""
    content = SpecContent.read(spec_path)
    base = content.problem()
    check_set_names(base, region, outside)
    if chunk_size is not None and chunk_size < 1:
        raise SweepInputError(f"chunk_size must be at least 1, got {chunk_size}")
    ranges = tuple(parse_parameter(p) if isinstance(p, str) else p for p in params)
    if dt is not None and any(r.key == "controller.dt" for r in ranges):
        raise SweepInputError("give the control period either with --dt or with --param controller.dt, not both")
    points = parameter_points(ranges, param_random, seed) if ranges else ({},)
    jobs: list[ChunkJob] = []
    for point, values in enumerate(points):
        spec, problem = _point_spec(content, values)
        starts = _starts(problem, samples, region, outside, box, seed)
        step = problem.dt if dt is None else float(dt)
        size = chunk_size or default_chunk_size(
            problem.system.state_dim, problem.system.input_dim, problem.t_final, step, problem.substeps
        )
        for first in range(0, len(starts), size):
            jobs.append(ChunkJob(len(jobs), spec, dt, point, first, starts[first : first + size]))
    canonical = json.dumps(content.data, sort_keys=True, default=str).encode()
    manifest = {
        "format": 1,
        "stlqp": __version__,
        "spec_content_sha256": hashlib.sha256(canonical).hexdigest(),
        "samples": samples,
        "region": region,
        "outside": list(outside),
        "box": [list(map(float, box[0])), list(map(float, box[1]))] if box else None,
        "seed": seed,
        "dt": dt,
        "chunk_size": chunk_size,
        "parameters": [asdict(r) for r in ranges],
        "param_random": param_random,
        "chunks": [[job.point, job.first_index, len(job.starts)] for job in jobs],
    }
    sampler = _sampler_text(samples, region, outside, box)
    return _SweepSetup(base.name, sampler, ranges, tuple(points), tuple(jobs), manifest)


def run_sweep(
    spec_path: str | Path,
    samples: int | None = None,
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
    params: Sequence[str | ParameterRange] = (),
    param_random: int | None = None,
    out: str | Path | None = None,
    resume: bool = False,
) -> SweepReport:
    """Sample starts (at every parameter point), evaluate them on Dask, and summarise (module docstring).

    Parameters
    ----------
    spec_path : str or Path
        Spec file (TOML), read here: the workers receive its content.
    samples : int, optional
        Number of initial conditions drawn per parameter point (default:
        the spec's ``simulation.x0``).
    region : str, optional
        Name of a set of the spec to sample from.
    outside : sequence of str
        Names of sets the samples must not be in.
    box : (lower, upper), optional
        Sampling box (needed when the region is unbounded or absent).
    seed : int
        Seed of the sampler (and of random parameter points); the report depends only on it (and the spec).
    workers : int, optional
        Local cluster size (default: all cores). Ignored with ``scheduler``.
    scheduler : str, optional
        Address of an existing Dask scheduler (``tcp://host:port``).
    dt : float, optional
        Control period (default: the spec's).
    worst : int
        Number of worst runs to list.
    progress : callable, optional
        ``progress(done, total)`` in chunks, after each finished chunk (and at
        the start of a resumed sweep).
    chunk_size : int, optional
        Samples per Dask task (default [`default_chunk_size`][stlqp.sweep.default_chunk_size]: 99 for
        scenario 2 at dt = 1 ms). The report depends on the seed (and on the
        chunk size only through rounding-level differences between batch
        sizes), never on the number of workers.
    params : sequence of str or ParameterRange
        ``KEY=LO:HI:N``, ``KEY=V1,V2,...`` or ``KEY=LO:HI`` (`stlqp.sweep_params`).
    param_random : int, optional
        Draw this many random parameter points instead of the grid.
    out : str or Path, optional
        Folder of the records file and its manifest (`stlqp.sweep_store`);
        without it nothing is written.
    resume : bool
        Keep the complete chunks of the interrupted sweep in ``out`` and compute only the others.

    Raises
    ------
    SweepInterrupted
        Ctrl-C; the chunks already back are in ``out``.
    """
    setup = _setup_sweep(spec_path, samples, region, outside, box, seed, dt, chunk_size, params, param_random)
    store = SweepStore(Path(out)) if out is not None else None
    kept: dict[int, list[SweepRecord]] = {}
    sizes = {job.chunk: len(job.starts) for job in setup.jobs}
    if store is None:
        if resume:
            raise SweepInputError("--resume needs the output folder of the interrupted sweep (--out)")
    elif resume:
        kept = store.resume(setup.manifest, sizes)
    else:
        store.start(setup.manifest)
    records = [r for chunk in kept.values() for r in chunk]
    done = [len(kept)]
    total = len(setup.jobs)
    if progress is not None and kept:
        progress(done[0], total)

    def on_chunk(job: ChunkJob, chunk_records: list[SweepRecord], evaluated: bool) -> None:
        records.extend(chunk_records)
        if store is not None and evaluated:  # a chunk that failed as a whole is computed again by --resume
            store.append(job.chunk, chunk_records, setup.points[job.point])
        done[0] += 1
        if progress is not None:
            progress(done[0], total)

    from stlqp.sweep_dask import run_chunks

    todo = [job for job in setup.jobs if job.chunk not in kept]
    try:
        run_chunks(todo, on_chunk, workers=workers, scheduler=scheduler)
    except KeyboardInterrupt:
        # counted from the file: Ctrl-C may come at any line, also between a chunk's write and its count
        kept_now = store.kept(sizes) if store is not None else 0
        raise SweepInterrupted(kept_now, total, store.records_path if store else None) from None
    return summarise(
        records,
        spec=setup.spec,
        sampler=setup.sampler,
        seed=seed,
        dt=dt,
        worst=worst,
        parameters=[asdict(r) for r in setup.ranges],
        points=setup.points if setup.ranges else (),
        parameter_draws=param_random if setup.ranges else None,
    )


def write_outputs(
    report: SweepReport, out_dir: str | Path, plane: tuple[int, int] = (0, 1), names: tuple[str, ...] = ()
) -> list[str]:
    """``sweep.json``, ``robustness_hist.png`` and, for a parameter sweep, ``parameters.png`` under ``out_dir``.

    The map of the starts is drawn on the state coordinates ``plane`` (named
    by ``names``); ``parameters.png`` shows the satisfaction rate and the
    least robustness per parameter value ([`stlqp.io.figures.sweep`][stlqp.io.figures.sweep]).
    """
    from stlqp.io.figures.common import save
    from stlqp.io.figures.sweep import parameter_figure, robustness_histogram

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
    written = [str(path), str(save(fig, out_dir / "robustness_hist.png", dpi=130))]
    if report.points:
        keys = [p["key"] for p in report.parameters]
        fig = parameter_figure(
            report.spec,
            keys,
            [[p.values[k] for k in keys] for p in report.points],
            [(p.rate, p.rate_low, p.rate_high) for p in report.points],
            [p.least_robustness for p in report.points],
            grid=report.parameter_draws is None,
        )
        written.append(str(save(fig, out_dir / "parameters.png", dpi=130)))
    return written
