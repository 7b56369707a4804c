"""The summary of a sweep's records: satisfaction rate, robustness, worst runs, per parameter point.

Problem solved
--------------
The records of a sweep come back in any order, from any worker, some read
back from an interrupted run's file; the report must depend on the records
only. [`summarise`][stlqp.sweep_report.summarise] sorts them by parameter
point and start and gives, over all of them and for each parameter point
(``points``), the satisfaction rate ``p`` of the ``n`` runs with its 95 %
Wilson score interval (E. B. Wilson 1927; A. Agresti and B. Coull 1998,
eq. (4))::

    (p + z^2/(2n) +- z sqrt(p (1 - p)/n + z^2/(4 n^2))) / (1 + z^2/n),   z = 1.96,

the least robustness (which deadline is still feasible, how coarse a control
period may be), the robustness quantiles, the QP fallback counts, the
diverged and failed starts, and the worst runs with the ``stlqp run --x0``
command that replays each (``sweep.json``: ``docs/cli.md``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from stlqp.core.jsonsafe import jsonable
from stlqp.sweep_chunk import SweepRecord
from stlqp.sweep_params import point_label

__all__ = ["SweepReport", "PointSummary", "wilson_interval", "summarise"]


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95 % Wilson score interval of a binomial proportion (module docstring)."""
    if n <= 0:
        return 0.0, 1.0
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


@dataclass(frozen=True)
class PointSummary:
    """The verdict at one parameter point (``sweep.json``'s ``points``).

    Attributes
    ----------
    point : int
        Its number (``point`` of the records).
    values : mapping str -> float or int
        The parameter values, by ``--param`` key.
    samples, satisfied : int
        Runs, and runs that satisfy the formula.
    rate, rate_low, rate_high : float
        ``satisfied / samples`` and its 95 % Wilson interval.
    least_robustness, median_robustness : float
        Smallest and median robustness (``-inf`` when a run diverged or failed).
    qp_failures, diverged, failed : int
        Fallback steps, diverged runs, failed evaluations.
    """

    point: int
    values: Mapping[str, float | int]
    samples: int
    satisfied: int
    rate: float
    rate_low: float
    rate_high: float
    least_robustness: float
    median_robustness: float
    qp_failures: int
    diverged: int
    failed: int


@dataclass(frozen=True)
class SweepReport:
    """Summary of a sweep (``sweep.json``).

    Attributes
    ----------
    spec : str
        The spec's name.
    samples : int
        Runs in all (starts times parameter points).
    seed : int
        The sampler's seed.
    sampler : str
        How the starts were drawn.
    dt : float or None
        The ``--dt`` (None: the spec's).
    satisfied, rate, rate_low, rate_high
        Runs that satisfy the formula, their share and its 95 % Wilson interval.
    robustness_quantiles : dict
        ``min``, ``p01``, ``p10``, ``median``, ``max``.
    qp_failures, runs_with_failures : int
        QP fallback steps, and runs with any.
    worst : tuple of SweepRecord
        The runs of least robustness.
    records : tuple of SweepRecord
        Every run, by parameter point and start.
    diverged, failed : int
        Runs that became non-finite; evaluations that raised.
    parameters : tuple of dict
        One per ``--param``: ``key`` and ``values`` (the grid's or listed values),
        ``low``, ``high``; empty without ``--param``.
    points : tuple of PointSummary
        The verdict at each parameter point; empty without ``--param``.
    parameter_draws : int or None
        The number of random parameter points (``--param-random``); None for the grid.
    safety_exits : int
        Runs that left a set the formula keeps (``SweepRecord.safety_exit``).
    """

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
    failed: int = 0
    parameters: tuple[dict[str, Any], ...] = ()
    points: tuple[PointSummary, ...] = ()
    parameter_draws: int | None = None
    safety_exits: int = 0

    def to_dict(self, include_records: bool = True) -> dict:
        """JSON-safe dictionary."""
        data = asdict(self)
        if not include_records:
            data.pop("records")
        return jsonable(data)

    def summary(self, spec_path: str) -> str:
        """Readable text: rate, interval, quantiles, per parameter point, worst runs with replay commands."""
        q = self.robustness_quantiles
        lines = [
            f"{self.spec}: {self.satisfied}/{self.samples} {'runs' if self.points else 'sampled starts'} satisfy the formula "
            f"({100 * self.rate:.1f} %, 95 % interval {100 * self.rate_low:.1f}-{100 * self.rate_high:.1f} %)",
            f"  samples: {self.sampler}, seed {self.seed}",
            "  robustness: " + ", ".join(f"{k} {v:.4f}" for k, v in q.items()),
            f"  QP fallbacks: {self.qp_failures} steps in {self.runs_with_failures} runs",
            f"  diverged (non-finite state or input): {self.diverged} runs",
            f"  safety exits (left a set the formula keeps, G[a,b] NAME): {self.safety_exits} runs",
        ]
        if self.failed:
            first = next(r for r in self.records if r.failed)
            lines.append(f"  failed evaluations: {self.failed} runs (first: #{first.index}: {first.error})")
        if self.points:
            lines += _points_table(self.points)
        lines.append("  worst runs (replay with the command shown):")
        dt = "" if self.dt is None else f" --dt={self.dt!r}"
        values = {p.point: p.values for p in self.points}
        for r in self.worst:
            x0 = ",".join(repr(v) for v in r.x0)  # full precision: the replay is the same run
            where = f"  [with {point_label(values[r.point])} in the spec]" if r.point in values else ""
            lines.append(
                f"    #{r.index:<5} robustness {r.robustness:+.4f}  satisfied {str(r.satisfied):<5}  "
                f"stlqp run {spec_path} --x0={x0}{dt}{where}"
            )
        return "\n".join(lines)


def _points_table(points: Sequence[PointSummary]) -> list[str]:
    """The per-point lines of [`SweepReport.summary`][stlqp.sweep_report.SweepReport.summary]."""
    keys = list(points[0].values)
    cells = [[point_label({k: p.values[k]}).split("=", 1)[1] for k in keys] for p in points]
    widths = [max(len(k), *(len(c[i]) for c in cells)) for i, k in enumerate(keys)]
    head = "  ".join(k.ljust(w) for k, w in zip(keys, widths))
    lines = ["  per parameter point:", f"    {head}  satisfied  rate (95 % interval)     least robustness"]
    for p, row in zip(points, cells):
        rate = f"{100 * p.rate:5.1f} % ({100 * p.rate_low:.1f}-{100 * p.rate_high:.1f})"
        lines.append(
            "    "
            + "  ".join(c.ljust(w) for c, w in zip(row, widths))
            + f"  {f'{p.satisfied}/{p.samples}':<9}  {rate:<23}  {p.least_robustness:+.4f}"
        )
    return lines


def _quantile(rob: NDArray[np.float64], q: float) -> float:
    """NumPy's linear quantile; where it interpolates next to ``-inf`` (a diverged or failed run) and gives
    NaN, the sample value below (``-inf``) instead."""
    with np.errstate(invalid="ignore"):
        value = float(np.quantile(rob, q))
    return float(np.quantile(rob, q, method="lower")) if math.isnan(value) else value


def _robustness_quantiles(rob: NDArray[np.float64]) -> dict[str, float]:
    """``min``, ``p01``, ``p10``, ``median`` and ``max`` of the robustness values."""
    return {
        "min": float(rob.min()),
        "p01": _quantile(rob, 0.01),
        "p10": _quantile(rob, 0.10),
        "median": _quantile(rob, 0.5),
        "max": float(rob.max()),
    }


def _point_summary(point: int, values: Mapping[str, float | int], records: Sequence[SweepRecord]) -> PointSummary:
    satisfied = sum(r.satisfied for r in records)
    low, high = wilson_interval(satisfied, len(records))
    rob = np.array([r.robustness for r in records]) if records else np.array([-math.inf])
    return PointSummary(
        point=point,
        values=dict(values),
        samples=len(records),
        satisfied=int(satisfied),
        rate=satisfied / len(records) if records else 0.0,
        rate_low=low,
        rate_high=high,
        least_robustness=float(rob.min()),
        median_robustness=_quantile(rob, 0.5),
        qp_failures=sum(r.qp_failures for r in records),
        diverged=sum(r.diverged for r in records),
        failed=sum(r.failed for r in records),
    )


def summarise(
    records: Sequence[SweepRecord],
    *,
    spec: str,
    sampler: str,
    seed: int,
    dt: float | None,
    worst: int,
    parameters: Sequence[Mapping[str, Any]] = (),
    points: Sequence[Mapping[str, float | int]] = (),
    parameter_draws: int | None = None,
) -> SweepReport:
    """The report of the evaluated ``records``, in any order (sorted by point and index here).

    Parameters
    ----------
    records : sequence of SweepRecord
        Every run of the sweep.
    spec, sampler, seed, dt
        As [`SweepReport`][stlqp.sweep_report.SweepReport].
    worst : int
        Number of worst runs to list.
    parameters : sequence of mapping
        The ``--param`` ranges (``SweepReport.parameters``).
    points : sequence of mapping
        The values at each parameter point, in point order (empty without ``--param``).
    parameter_draws : int, optional
        The number of random parameter points (None: the grid).
    """
    records = sorted(records, key=lambda r: (r.point, r.index))
    samples = len(records)
    rob = np.array([r.robustness for r in records])
    satisfied = sum(r.satisfied for r in records)
    low, high = wilson_interval(satisfied, samples)
    order = np.argsort(rob, kind="stable")[:worst]
    by_point: dict[int, list[SweepRecord]] = {}
    for r in records:
        by_point.setdefault(r.point, []).append(r)
    return SweepReport(
        spec=spec,
        samples=samples,
        seed=seed,
        sampler=sampler,
        dt=dt,
        satisfied=int(satisfied),
        rate=satisfied / samples,
        rate_low=low,
        rate_high=high,
        robustness_quantiles=_robustness_quantiles(rob),
        qp_failures=sum(r.qp_failures for r in records),
        diverged=sum(r.diverged for r in records),
        failed=sum(r.failed for r in records),
        runs_with_failures=sum(1 for r in records if r.qp_failures),
        worst=tuple(records[i] for i in order),
        records=tuple(records),
        parameters=tuple(dict(p) for p in parameters),
        points=tuple(_point_summary(k, values, by_point.get(k, [])) for k, values in enumerate(points)),
        parameter_draws=parameter_draws,
        safety_exits=sum(r.safety_exit for r in records),
    )
