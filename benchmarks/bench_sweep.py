"""Sweep time against the number of samples, and one worker against two, measured in one run.

``stlqp.sweep.run_sweep`` on a spec (default ``examples/scenario2.toml``, its ``S1`` region as
the sampling region) at a coarse control period (default ``dt = 0.01``):

* **samples**: ``--samples`` (default 128, 256, 512, 1024) starts in chunks of ``--chunk-size``
  (default 32, so that the largest sweep has enough chunks to share between workers) on a local cluster of
  ``--workers`` (default 2) processes, after one untimed warm-up sweep: the times fitted by
  least squares to ``a + b n`` (``a`` the fixed cost of a sweep: the cluster's start-up, the
  spec's checks; ``b`` the cost per sample), and each time's deviation from that line (small
  deviations mean linear growth);
* **workers**: the largest sweep on 1 worker against 2, the speed-up (at most 2 on two cores,
  less when the machine is shared).

Each timing is the best of ``--repeats`` runs, the cases interleaved in one process (the
machines here are shared and noisy: only these ratios mean anything). The reports of the
same sweep on 1 and 2 workers are compared too: they must be equal (a sweep depends only on
its seed).

Run: ``python benchmarks/bench_sweep.py [--spec PATH] [--region NAME] [--samples 128,256,512,1024]
[--workers 2] [--dt 0.01] [--repeats 2] [--chunk-size 32]``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from stlqp.sweep import run_sweep

ROOT = Path(__file__).resolve().parents[1]


def _timed(spec: Path, region: str, samples: int, workers: int, dt: float, chunk: int) -> tuple[float, str]:
    """Seconds of one sweep, and its records (robustness and verdict per start) as text."""
    start = time.perf_counter()
    report = run_sweep(spec, samples, region=region, workers=workers, dt=dt, seed=7, chunk_size=chunk)
    elapsed = time.perf_counter() - start
    records = [(r.index, repr(r.robustness), r.satisfied) for r in report.records]
    return elapsed, json.dumps(records)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--spec", type=Path, default=ROOT / "examples" / "scenario2.toml")
    parser.add_argument("--region", default="S1")
    parser.add_argument("--samples", default="128,256,512,1024")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--dt", type=float, default=0.01)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--chunk-size", type=int, default=32)
    args = parser.parse_args()
    sizes = [int(s) for s in args.samples.split(",")]
    _timed(args.spec, args.region, sizes[0], args.workers, args.dt, args.chunk_size)  # warm-up: imports, caches
    best: dict[tuple[int, int], float] = {}
    reports: dict[tuple[int, int], str] = {}
    cases = [(n, args.workers) for n in sizes] + [(sizes[-1], 1)]
    for _ in range(args.repeats):
        for n, w in cases:
            elapsed, records = _timed(args.spec, args.region, n, w, args.dt, args.chunk_size)
            best[(n, w)] = min(best.get((n, w), float("inf")), elapsed)
            reports[(n, w)] = records
    times = np.array([best[(n, args.workers)] for n in sizes])
    per_sample, fixed = np.polyfit(np.array(sizes, dtype=float), times, 1)
    print(
        f"{args.spec.name}, region {args.region}, dt = {args.dt:g}, chunks of {args.chunk_size}, best of {args.repeats}"
    )
    print(f"fit on {args.workers} workers: {fixed:.2f} s per sweep + {1e3 * per_sample:.1f} ms per sample")
    print(f"{'samples':>8} {'workers':>8} {'time s':>8} {'ms/sample':>10} {'vs fit':>8}")
    for n, t in zip(sizes, times):
        print(f"{n:>8} {args.workers:>8} {t:>8.2f} {1e3 * t / n:>10.1f} {t / (fixed + per_sample * n):>8.2f}")
    one, two = best[(sizes[-1], 1)], best[(sizes[-1], args.workers)]
    print(f"{sizes[-1]:>8} {1:>8} {one:>8.2f} {1e3 * one / sizes[-1]:>10.1f}")
    print(f"speed-up of {args.workers} workers over 1 on {sizes[-1]} samples: {one / two:.2f}x")
    same = reports[(sizes[-1], 1)] == reports[(sizes[-1], args.workers)]
    print(f"reports of 1 and {args.workers} workers equal: {same}")


if __name__ == "__main__":
    main()
