"""Robust satisfaction under bounded disturbances and under model mismatch (issue 13 items 2 and 5).

Two tables, both with and without the robust rows (``docs/robustness.md``):

* **disturbance**: ``stlqp.sweep.run_sweep`` on each example with a ``[disturbance]`` table
  appended (``--bound``, ``--kinds``, ``robust = true`` and ``false``): the share of runs that
  satisfy the formula, the runs that leave a kept set (safety exits), QP fallbacks;
* **mismatch**: the controller plans with the spec's model ``x' = u`` (scenarios 2 and 3), the
  plant is ``x' = (1 + delta) u - c x`` (an actuator gain off by ``delta``, unmodelled damping
  ``c``), stepped on the batch path; the robust rows take the mismatch as a disturbance,
  ``|w_i| = |delta u_i - c x_i| <= |delta| u_max + c x_max`` (``x_max`` bounds ``|x_i|`` over the
  sampling box and the sets; the bound is stated with each row).

Not a timing benchmark: it counts. Run (the numbers in docs/robustness.md):
``python benchmarks/bench_disturbance.py --samples 1000`` (``--only disturbance|mismatch``,
``--examples scenario2,wall``, ``--workers 1``).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from stlqp.io.spec import load_spec
from stlqp.logic.verify import verify_run
from stlqp.models.dynamics import ControlAffine
from stlqp.pipeline import build
from stlqp.sim.batch import simulate_batch
from stlqp.sweep import run_sweep, sample_initial_states
from stlqp.sweep_chunk import safety_exit

ROOT = Path(__file__).resolve().parents[1]

#: Per example: the sampling of the starts (region, box) as ``stlqp sweep`` takes them.
EXAMPLES = {
    "scenario2": {"region": "S1", "box": ((-10.0, -15.0), (30.0, 25.0))},
    "scenario3": {"region": "Ss", "box": ((-2.0, -2.0), (2.0, 2.0))},
    "wall": {"region": "safe", "box": ((-5.0, -3.0), (-1.0, 3.0))},
    "safety_filter": {"region": None, "box": ((-1.0, -1.0), (1.0, 1.0))},
}


def _disturbed_spec(source: Path, folder: Path, bound: float, kind: str, robust: bool) -> Path:
    text = source.read_text() + f'\n[disturbance]\nbound = {bound!r}\nkind = "{kind}"\nrobust = {str(robust).lower()}\n'
    path = folder / f"{source.stem}-{kind}-{'robust' if robust else 'nominal'}.toml"
    path.write_text(text)
    return path


def disturbance_table(names: list[str], samples: int, bound: float, kinds: list[str], workers: int) -> None:
    print(f"## disturbance |w_i| <= {bound} (box), {samples} runs per row")
    print("| example | kind | robust rows | satisfied | safety exits | QP fallback steps (runs) | wall s |")
    print("| --- | --- | --- | ---: | ---: | ---: | ---: |")
    with tempfile.TemporaryDirectory() as tmp:
        for name in names:
            sampling = EXAMPLES[name]
            for kind in kinds:
                for robust in (False, True):
                    spec = _disturbed_spec(ROOT / "examples" / f"{name}.toml", Path(tmp), bound, kind, robust)
                    start = time.perf_counter()
                    report = run_sweep(
                        spec, samples, region=sampling["region"], box=sampling["box"], workers=workers, seed=0
                    )
                    print(
                        f"| {name} | {kind} | {'yes' if robust else 'no'} | {report.satisfied}/{report.samples} "
                        f"| {report.safety_exits} | {report.qp_failures} ({report.runs_with_failures}) "
                        f"| {time.perf_counter() - start:.0f} |",
                        flush=True,
                    )


def mismatch_table(samples: int, cases: list[tuple[float, float]]) -> None:
    print(f"## model mismatch: plant x' = (1 + delta) u - c x, model x' = u; {samples} starts per row")
    print("| example | delta | c | w_max (bound of the mismatch) | robust rows | satisfied | safety exits |")
    print("| --- | ---: | ---: | ---: | --- | ---: | ---: |")
    for name in ("scenario2", "scenario3"):
        problem = load_spec(ROOT / "examples" / f"{name}.toml")
        sampling = EXAMPLES[name]
        region = problem.sets[sampling["region"]] if sampling["region"] else None
        box = tuple(np.asarray(b, dtype=float) for b in sampling["box"])
        X0 = sample_initial_states(samples, np.random.default_rng(0), dim=2, region=region, box=box)
        u_max = float(np.max(np.abs(problem.input_limits.b)))
        x_max = float(np.max(np.abs(np.concatenate(box))))
        for delta, c in cases:
            n = problem.state_dim
            plant = ControlAffine(
                lambda x, c=c: -c * x,
                lambda x, delta=delta, n=n: np.broadcast_to((1 + delta) * np.eye(n), np.shape(x)[:-1] + (n, n)),
                n,
                n,
                name="mismatched plant",
                vectorized=True,
                linear=(-c * np.eye(n), (1 + delta) * np.eye(n)),
            )
            w_max = abs(delta) * u_max + c * x_max
            for robust in (False, True):
                options = replace(problem.options, disturbance_bound=w_max if robust else 0.0)
                p = replace(problem, options=options)
                controller, schedule = build(p, initial_states=[tuple(x) for x in X0])
                trajs = simulate_batch(controller, plant, X0, p.t_final, p.dt, substeps=p.substeps)
                reports = [verify_run(p.formula, p.sets, t, p.input_limits, schedule) for t in trajs]
                satisfied = sum(r.satisfied for r in reports)
                exits = sum(safety_exit(p.formula, r) for r in reports)
                print(
                    f"| {name} | {delta:+.2f} | {c:g} | {w_max:.3g} | {'yes' if robust else 'no'} "
                    f"| {satisfied}/{samples} | {exits} |",
                    flush=True,
                )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=100)
    parser.add_argument("--bound", type=float, default=0.5)
    parser.add_argument("--kinds", default="adversarial,constant,uniform")
    parser.add_argument("--examples", default=",".join(EXAMPLES))
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--only", choices=("disturbance", "mismatch"))
    args = parser.parse_args()
    if args.only != "mismatch":
        disturbance_table(args.examples.split(","), args.samples, args.bound, args.kinds.split(","), args.workers)
    if args.only != "disturbance":
        mismatch_table(args.samples, [(-0.3, 0.0), (-0.1, 0.0), (0.3, 0.0), (0.0, 0.05), (-0.3, 0.05)])


if __name__ == "__main__":
    main()
