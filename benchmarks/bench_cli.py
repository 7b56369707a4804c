"""The command line end to end: ``stlqp run`` against its bare controller steps, ``stlqp check`` against its imports.

Two targets of issue 14 (``docs/performance.md``, "The command line"):

* ``stlqp run SPEC --no-plot`` (a fresh process: imports, spec, checks,
  bridging, simulation, verification, diagnosis, ``report.json``,
  ``trajectories.npz``) against the **bare controller steps of the same
  runs**: ``Controller.step(t_k, x_k)`` replayed, in this process, on the
  control instants of the trajectories the command wrote, one fresh
  controller per run with that run's phases, nothing else (no integration,
  no diagnostics kept). Target: at most 2x.
  Also against the **controller and simulator** of the same runs (the closed
  loops alone, in this process: ``docs/performance.md`` states both).
* ``stlqp check SPEC`` on every example (a fresh process each) against
  ``python -c "import stlqp.io.spec, stlqp.pipeline"`` (a fresh process): the modules
  ``check`` needs, measured in the same run. Target: at most 2x. (Issue 14 wrote the target
  against ``python -c "import stlqp"``, which imports nothing heavy since the package became
  lazy, so that 2x of it is below NumPy's own import; ``import stlqp`` and ``import numpy``
  are still printed, for comparison.)

It also splits ``run`` into its parts in this process (imports, spec and
checks, simulation, verification, report, files), so that the ratio can be
read, and times the two simulation paths on more starts (``--batch-states``):
one by one (``simulate``) and together (``simulate_batch``), which is where
``stlqp.sim.runs.BATCH_MIN_STATES`` comes from.

Every time is the median of ``--repeats`` interleaved measurements (shared,
noisy machine: only the ratios of one run mean anything). The fresh processes
run with their bytecode cached (``PYTHONPYCACHEPREFIX`` in a temporary folder,
filled by one untimed run of each command first), as an installed package has
it; ``--no-bytecode`` measures them as a checkout run with
``PYTHONDONTWRITEBYTECODE=1``, where every process compiles stlqp's sources.
The last lines are the two targets' ratios (on wall time), then how many examples are within 2x in
CPU time (user + system) as well. Run:
``python benchmarks/bench_cli.py [--spec examples/scenario2.toml] [--repeats 3] [--batch-states 8,32,64]``
(``--no-check``: only ``run``; ``--no-run``: only ``check``, its rounds interleaved with the baseline's).
"""

from __future__ import annotations

import argparse
import math
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
STLQP = [sys.executable, "-m", "stlqp.cli"]


#: The modules ``stlqp check`` needs (its baseline, issue 14 item 4 as restated in the module docstring).
CHECK_IMPORTS = "stlqp.io.spec, stlqp.pipeline"

#: The environment of the fresh processes (``main`` sets the bytecode cache).
ENV = dict(os.environ)


def wall(command: list[str]) -> float:
    """Wall time of a fresh process (its exit code 0 or 1: both are answers)."""
    return timed(command)[0]


def timed(command: list[str]) -> tuple[float, float]:
    """Wall time and CPU time (user + system) of a fresh process (its exit code 0 or 1: both are answers)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    done = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, env=ENV)
    elapsed = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if done.returncode not in (0, 1):
        raise SystemExit(f"{' '.join(command)} failed ({done.returncode}): {done.stderr.strip()}")
    return elapsed, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def bare_steps(spec: str, out_dir: Path) -> float:
    """``Controller.step`` replayed on the control instants of the runs ``stlqp run`` wrote into ``out_dir``."""
    from stlqp.control.controller import Controller
    from stlqp.io.spec import load_spec
    from stlqp.pipeline import build, plan_runs

    problem = load_spec(ROOT / spec)
    _, schedule = build(problem)
    plans = plan_runs(problem, schedule, problem.x0)
    data = np.load(out_dir / "trajectories.npz")
    total = 0.0
    for i, plan in enumerate(plans):
        t, states = data[f"run{i}_t"], data[f"run{i}_x"]
        controller = Controller(problem.system, plan.phases, problem.input_limits, problem.options)
        times = problem.dt * np.arange(int(np.ceil(problem.t_final / problem.dt - 1e-9)))
        samples = states[:: problem.substeps][: len(times)]  # the states at the control instants
        assert np.allclose(t[:: problem.substeps][: len(times)], times)
        start = time.perf_counter()
        for tk, xk in zip(times.tolist(), samples):
            controller.step(tk, xk)
        total += time.perf_counter() - start
    return total


def run_parts(spec: str) -> dict[str, float]:
    """``stlqp run``'s work split into parts, in this process (imports already done)."""
    from stlqp.io.report import report_dict, save_trajectories
    from stlqp.io.spec import load_spec
    from stlqp.pipeline import build, plan_runs, reach_time_checks
    from stlqp.sim.runs import simulate_runs

    parts: dict[str, float] = {}
    start = time.perf_counter()
    problem = load_spec(ROOT / spec)
    controller, schedule = build(problem, refuse_starts=True)
    reach_time_checks(problem, schedule, problem.x0)
    plans = plan_runs(problem, schedule, problem.x0)
    parts["spec, checks, bridging"] = time.perf_counter() - start
    start = time.perf_counter()
    trajectories = simulate_runs(
        problem.system,
        [p.phases for p in plans],
        problem.x0,
        problem.t_final,
        problem.dt,
        input_limits=problem.input_limits,
        options=problem.options,
        substeps=problem.substeps,
    )
    parts["simulation"] = time.perf_counter() - start
    start = time.perf_counter()
    results = [(tr, problem.verify_run(tr, schedule)) for tr in trajectories]
    parts["verification"] = time.perf_counter() - start
    start = time.perf_counter()
    report_dict(problem, schedule, results, problem.dt, plans)
    parts["report (with diagnosis)"] = time.perf_counter() - start
    with tempfile.TemporaryDirectory() as folder:
        start = time.perf_counter()
        save_trajectories(Path(folder) / "trajectories.npz", problem, results)
        parts["trajectories.npz"] = time.perf_counter() - start
    return parts


def import_time(modules: str) -> float:
    return wall([sys.executable, "-c", f"import {modules}"])


def batch_crossover(spec: str, sizes: list[int], t_final: float) -> list[tuple[int, float, float]]:
    """``(N, one by one, together)`` seconds for ``N`` starts near the spec's, over ``t_final``."""
    from stlqp.control.controller import Controller
    from stlqp.io.spec import load_spec
    from stlqp.pipeline import build
    from stlqp.sim.batch import simulate_batch
    from stlqp.sim.simulate import simulate

    problem = load_spec(ROOT / spec)
    _, schedule = build(problem)
    rng = np.random.default_rng(0)
    base = np.array(problem.x0)
    out = []
    for n in sizes:
        X = base[rng.integers(0, len(base), n)] + rng.normal(0.0, 0.05, (n, base.shape[1]))

        def fresh() -> Controller:
            return Controller(problem.system, schedule.phases, problem.input_limits, problem.options)

        start = time.perf_counter()
        for x in X:
            simulate(fresh(), problem.system, x, t_final, problem.dt, substeps=problem.substeps)
        single = time.perf_counter() - start
        start = time.perf_counter()
        simulate_batch(fresh(), problem.system, X, t_final, problem.dt, substeps=problem.substeps)
        together = time.perf_counter() - start
        out.append((n, single, together))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--spec", default="examples/scenario2.toml")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--batch-states", default="8,32,64", help="comma-separated N for the batch crossover")
    parser.add_argument("--batch-t-final", type=float, default=2.0)
    parser.add_argument("--no-check", action="store_true", help="skip the check timings")
    parser.add_argument("--no-run", action="store_true", help="only the check timings (no run, steps or batch paths)")
    parser.add_argument("--no-bytecode", action="store_true", help="fresh processes compile the sources each time")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as cache:
        if args.no_bytecode:
            ENV["PYTHONDONTWRITEBYTECODE"] = "1"
            ENV.pop("PYTHONPYCACHEPREFIX", None)
        else:
            ENV.pop("PYTHONDONTWRITEBYTECODE", None)
            ENV["PYTHONPYCACHEPREFIX"] = cache
        print(f"fresh processes: {'no bytecode cache' if args.no_bytecode else 'bytecode cached'}")
        measure(args)


def measure(args: argparse.Namespace) -> None:
    """The measurements of ``main``, in the environment it set."""
    run_s = steps_s = math.nan
    if not args.no_run:
        run_s, steps_s = measure_run(args)
    checks, bare, checks_cpu, bare_cpu = ({}, math.nan, {}, math.nan) if args.no_check else measure_checks(args)
    sizes = [int(v) for v in args.batch_states.split(",") if v] if not args.no_run else []
    if sizes:
        print(f"\nsimulation paths on {args.spec}, t_final = {args.batch_t_final:g}: one by one vs together")
        for n, single, together in batch_crossover(args.spec, sizes, args.batch_t_final):
            print(
                f"  N = {n:4d}: one by one {single:7.3f} s, together {together:7.3f} s, speed-up {single / together:5.2f}"
            )

    print("\ntargets (issue 14), each against its baseline measured in this run:")
    if not args.no_run:
        print(f"  run / bare steps     {run_s / steps_s:6.2f}   {args.spec}   (target <= 2)")
    for rel, seconds in checks.items():
        print(f"  check / imports      {seconds / bare:6.2f}   {rel}   (target <= 2)")
    if checks:
        within = sum(seconds / bare <= 2.0 for seconds in checks.values())
        within_cpu = sum(seconds / bare_cpu <= 2.0 for seconds in checks_cpu.values())
        print(f"  check within 2x the imports on {within} of {len(checks)} examples")
        print(f"  (in CPU time, user + system: within 2x on {within_cpu} of {len(checks_cpu)})")


def measure_run(args: argparse.Namespace) -> tuple[float, float]:
    """``stlqp run`` end to end, its bare steps and its parts: ``(run, bare steps)`` seconds."""
    print(f"stlqp run {args.spec} --no-plot against its bare controller steps (median of {args.repeats})")
    runs, steps = [], []
    with tempfile.TemporaryDirectory() as folder:
        out = Path(folder)
        wall([*STLQP, "run", args.spec, "--no-plot", "--out", str(out)])  # untimed: fills the bytecode cache
        for _ in range(args.repeats):
            runs.append(wall([*STLQP, "run", args.spec, "--no-plot", "--out", str(out)]))
            steps.append(bare_steps(args.spec, out))
    run_s, steps_s = statistics.median(runs), statistics.median(steps)
    print(f"  stlqp run end to end   {run_s:7.3f} s")
    print(f"  bare controller steps  {steps_s:7.3f} s")
    imports = statistics.median(
        import_time("stlqp.io.spec, stlqp.pipeline, stlqp.io.report") for _ in range(args.repeats)
    )
    print(f"  of which: imports of spec, pipeline, report in a fresh process {imports:.3f} s")
    parts = run_parts(args.spec)
    for name, seconds in parts.items():
        print(f"  of which: {name:<26} {seconds:7.3f} s")
    loop = parts["simulation"]
    print(f"  ratio run / (controller and simulator, the runs' closed loops in process) {run_s / loop:5.2f}")
    return run_s, steps_s


def measure_checks(args: argparse.Namespace) -> tuple[dict[str, float], float, dict[str, float], float]:
    """``stlqp check`` of every example and its baseline, the imports it needs: ``(wall seconds per example,
    imports' wall seconds, CPU seconds per example, imports' CPU seconds)``.

    The baseline and the checks are interleaved, one round of every command per repeat, so that a change
    of the machine's load moves both; wall and CPU time (user + system, less sensitive to the other jobs
    of a shared machine) are both printed, the targets read on wall time."""
    print(f'\nstlqp check EXAMPLE against python -c "import {CHECK_IMPORTS}" (median of {args.repeats})')
    examples = [str(spec.relative_to(ROOT)) for spec in sorted((ROOT / "examples").glob("*.toml"))]
    for rel in examples:
        wall([*STLQP, "check", rel])  # untimed: fills the bytecode cache
    commands = {
        "<imports>": [sys.executable, "-c", f"import {CHECK_IMPORTS}"],
        "<stlqp>": [sys.executable, "-c", "import stlqp"],
        "<numpy>": [sys.executable, "-c", "import numpy"],
    } | {rel: [*STLQP, "check", rel] for rel in examples}
    times: dict[str, list[tuple[float, float]]] = {key: [] for key in commands}
    for _ in range(args.repeats):
        for key, command in commands.items():
            times[key].append(timed(command))
    wall_s = {key: statistics.median(w for w, _ in values) for key, values in times.items()}
    cpu_s = {key: statistics.median(c for _, c in values) for key, values in times.items()}
    bare, bare_cpu = wall_s["<imports>"], cpu_s["<imports>"]
    print(f"  {'':32} {'wall':>7}   {'cpu':>7}   ratios to the imports (wall, cpu)")
    print(f"  import {CHECK_IMPORTS:<25} {bare:7.3f} s {bare_cpu:7.3f} s  (the baseline)")
    print(f"  {'import stlqp (lazy)':<32} {wall_s['<stlqp>']:7.3f} s {cpu_s['<stlqp>']:7.3f} s")
    print(f"  {'import numpy':<32} {wall_s['<numpy>']:7.3f} s {cpu_s['<numpy>']:7.3f} s")
    for rel in examples:
        print(
            f"  {rel:<32} {wall_s[rel]:7.3f} s {cpu_s[rel]:7.3f} s  {wall_s[rel] / bare:6.2f} {cpu_s[rel] / bare_cpu:6.2f}"
        )
    return {rel: wall_s[rel] for rel in examples}, bare, {rel: cpu_s[rel] for rel in examples}, bare_cpu


if __name__ == "__main__":
    main()
