"""The ``stlqp`` command line: ``run``, ``check``, ``sweep`` and ``paper`` (``docs/cli.md``).

Problem solved
--------------
Let a user check a spec, run it, sweep its initial states and reproduce the
paper without writing Python:

* ``stlqp run SPEC [--out DIR] [--json] [--x0 X,Y,...]... [--dt DT] [--no-plot] [--format F] [--force]``
  simulates every initial state, verifies the formula on each run, prints one
  table row per run and writes ``report.json``, trajectories and figures;
* ``stlqp check SPEC [--x0 X,Y,...]...`` translates the formula into phases
  and prints them with every assumption check and its margin
  (``docs/method.md``, "Spatio-temporal tasks"), without simulating;
* ``stlqp sweep SPEC [--samples N (--region NAME | --box LO,HI,...) [--outside NAME]...]
  [--param KEY=RANGE]... [--param-random M] [--seed S] [--workers K] [--scheduler ADDRESS]
  [--dt DT] [--chunk-size C] [--out DIR] [--resume] [--json] [--force]`` simulates and verifies
  sampled initial states, or the spec's starts over a grid of its numbers, on Dask
  ([`stlqp.sweep`][stlqp.sweep], ``docs/sweeps.md``);
* ``stlqp paper [1|2|3|all] [--out DIR]`` reproduces the paper's scenarios
  ([`stlqp.paper`][stlqp.paper]).

Exit codes
----------
``0`` every run (``sweep``: sample) satisfies the formula (``check``: every check
passes; ``paper``: every deciding claim is verified); ``1`` not, or a state diverged;
``2`` bad input: one line ``stlqp: FILE: KEY: what is wrong`` on stderr, no traceback;
``3`` an internal error, on one line (``STLQP_TRACEBACK=1`` shows the traceback).
"""

from __future__ import annotations

import argparse
import math
import os
import re
import sys
import tomllib
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import NoReturn

from stlqp.core.errors import SpecError, SweepInputError
from stlqp.io.progress import Progress

__all__ = ["main", "build_parser", "EXIT_OK", "EXIT_UNSATISFIED", "EXIT_BAD_INPUT", "EXIT_INTERNAL"]

EXIT_OK, EXIT_UNSATISFIED, EXIT_BAD_INPUT, EXIT_INTERNAL = 0, 1, 2, 3


class UsageError(ValueError):
    """A bad command-line value that belongs to no spec key (``--samples 0``, ``--box``): exit 2."""


_NUMBER_LIST = re.compile(r"\s*[-+]?(\d|\.\d|inf|nan)", re.IGNORECASE)


class _Parser(argparse.ArgumentParser):
    """argparse with the project's exit code 2 and a one-line message."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_BAD_INPUT, f"stlqp: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of all subcommands."""
    parser = _Parser(prog="stlqp", description="Controllers from spatio-temporal specifications (CLF-CBF QPs).")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    _add_paper_arguments(
        sub.add_parser("paper", help="reproduce the paper's scenarios and print the table of its claims")
    )
    _add_run_arguments(sub.add_parser("run", help="simulate every initial state of a spec, verify, report"))
    _add_sweep_arguments(
        sub.add_parser("sweep", help="Monte Carlo over initial states on Dask: satisfaction rate, worst runs")
    )
    _add_check_arguments(sub.add_parser("check", help="translate a spec into phases and print the assumption checks"))
    return parser


def _add_paper_arguments(paper: argparse.ArgumentParser) -> None:
    """The arguments of ``stlqp paper``."""
    paper.add_argument("which", nargs="?", default="all", choices=["1", "2", "3", "all"])
    paper.add_argument("--out", default="out", help="output folder (default: out)")


def _add_spec_argument(parser: argparse.ArgumentParser) -> None:
    """The positional ``SPEC`` of ``run``, ``sweep`` and ``check``."""
    parser.add_argument("spec", metavar="SPEC", help="the spec file (TOML, see docs/spec-format.md)")


def _add_run_arguments(run: argparse.ArgumentParser) -> None:
    """The arguments of ``stlqp run``."""
    _add_spec_argument(run)
    run.add_argument("--out", metavar="DIR", default=None, help="output folder (default: out/<spec stem>)")
    run.add_argument("--json", action="store_true", help="print report.json to stdout instead of the table")
    run.add_argument(
        "--x0",
        metavar="X,Y,...",
        action="append",
        default=None,
        help="an initial state (repeatable); replaces simulation.x0 of the spec",
    )
    run.add_argument("--dt", metavar="DT", default=None, help="control period; replaces controller.dt of the spec")
    run.add_argument("--no-plot", action="store_true", help="do not draw the figures")
    run.add_argument(
        "--format", choices=("png", "pdf", "svg"), default="png", help="file format of the figures (default png)"
    )
    run.add_argument(
        "--force",
        action="store_true",
        help="simulate even when an assumption check about the formula fails (see stlqp check)",
    )
    run.add_argument(
        "--mujoco",
        metavar="MODEL.xml",
        default=None,
        help="close the loop on this MuJoCo model (joints and actuators named as the spec's state and inputs) "
        "and compare with the spec's model (needs stlqp[mujoco]; docs/mujoco.md)",
    )


def _add_sweep_arguments(sweep: argparse.ArgumentParser) -> None:
    """The arguments of ``stlqp sweep``."""
    _add_spec_argument(sweep)
    sweep.add_argument(
        "--samples",
        type=int,
        default=None,
        metavar="N",
        help="number of sampled initial states (per parameter point; default with --param: the spec's x0)",
    )
    sweep.add_argument("--region", metavar="NAME", default=None, help="sample inside this set of the spec")
    sweep.add_argument(
        "--outside", metavar="NAME", action="append", default=[], help="reject samples inside this set (repeatable)"
    )
    sweep.add_argument(
        "--box",
        metavar="LO,HI,...",
        default=None,
        help="sampling box as lower,upper per state (x_lo,x_hi,y_lo,y_hi,...)",
    )
    sweep.add_argument(
        "--param",
        metavar="KEY=RANGE",
        action="append",
        default=[],
        help="sweep a number of the spec: KEY=LO:HI:N (N values), KEY=V1,V2,... or KEY=LO:HI (with --param-random); "
        "KEY as in the file (controller.margin, sets.S2.ball.radius, input_limits.box[0][1]) or spec.formula.time[K] "
        "(the K-th time bound of the formula); repeatable: a grid",
    )
    sweep.add_argument(
        "--param-random",
        type=int,
        default=None,
        metavar="M",
        help="draw M random parameter points from the --param ranges (seeded) instead of the grid",
    )
    sweep.add_argument("--seed", type=int, default=0, help="sampler seed (default 0); the report depends only on it")
    sweep.add_argument("--workers", type=int, default=None, metavar="K", help="local Dask workers (default: all cores)")
    sweep.add_argument("--scheduler", metavar="ADDRESS", default=None, help="address of an existing Dask scheduler")
    sweep.add_argument("--dt", metavar="DT", default=None, help="control period; replaces controller.dt of the spec")
    sweep.add_argument(
        "--chunk-size", type=int, default=None, metavar="C", help="starts per Dask task (default: what fits in 512 MiB)"
    )
    sweep.add_argument("--out", metavar="DIR", default=None, help="output folder (default: out/<spec stem>-sweep)")
    sweep.add_argument(
        "--resume",
        action="store_true",
        help="keep the chunks an interrupted sweep left in --out (same settings) and compute only the others",
    )
    sweep.add_argument(
        "--json", action="store_true", help="print sweep.json (without the per-sample records) to stdout"
    )
    sweep.add_argument(
        "--force",
        action="store_true",
        help="sweep even when an assumption check about the formula fails (see stlqp check)",
    )


def _add_check_arguments(check: argparse.ArgumentParser) -> None:
    """The arguments of ``stlqp check``."""
    _add_spec_argument(check)
    check.add_argument(
        "--x0",
        metavar="X,Y,...",
        action="append",
        default=None,
        help="an initial state to check (repeatable); replaces simulation.x0 of the spec",
    )


def _join_negative_values(argv: Sequence[str]) -> list[str]:
    """``--x0 -1,2`` as ``--x0=-1,2`` (argparse would take ``-1,2`` for an option)."""
    out: list[str] = []
    i = 0
    argv = list(argv)
    while i < len(argv):
        token = argv[i]
        if (
            token in ("--x0", "--dt", "--box")
            and i + 1 < len(argv)
            and argv[i + 1].startswith("-")
            and _NUMBER_LIST.match(argv[i + 1])
        ):
            out.append(f"{token}={argv[i + 1]}")
            i += 2
            continue
        out.append(token)
        i += 1
    return out


# --------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------


def _one_line(text: object) -> str:
    return "; ".join(part.strip() for part in str(text).splitlines() if part.strip()) or "(no message)"


def _parse_x0(texts: Sequence[str] | None, problem) -> tuple[tuple[float, ...], ...] | None:
    if not texts:
        return None
    states = []
    for i, text in enumerate(texts):
        key = "--x0" if len(texts) == 1 else f"--x0 #{i + 1}"
        parts = [p for p in re.split(r"[,\s]+", text.strip()) if p]
        values = []
        for p in parts:
            try:
                values.append(float(p))
            except ValueError:
                raise SpecError(problem.source, key, f"{p!r} is not a number; write X,Y,... e.g. --x0=1.5,-2") from None
        if not values:
            raise SpecError(problem.source, key, "is empty; write X,Y,... e.g. --x0=1.5,-2")
        states.append(problem.check_x0(values, key))
    return tuple(states)


def _parse_dt(text: str | None, problem) -> float:
    from stlqp.io.spec import simulation_size_problem

    if text is None:
        return problem.dt
    try:
        dt = float(text)
    except ValueError:
        raise SpecError(problem.source, "--dt", f"{text!r} is not a number") from None
    if not (math.isfinite(dt) and dt > 0):
        raise SpecError(problem.source, "--dt", f"must be a positive number, got {text}")
    if not dt < problem.t_final:
        raise SpecError(
            problem.source, "--dt", f"must be smaller than simulation.t_final = {problem.t_final:g}, got {text}"
        )
    size = simulation_size_problem(problem.t_final, dt, problem.substeps)
    if size is not None:
        raise SpecError(problem.source, "--dt", size)
    return dt


def _refuse_infeasible(problem, schedule, force: bool) -> None:
    """SpecError (exit 2) when a check about the formula and its sets fails, unless ``force``.

    Such a failure (a deadline without time, an empty target, sets that must
    hold together but do not meet) means no run can meet the schedule, so the
    command refuses before any simulation; ``--force`` only warns.
    """
    failed = [_one_line(c.message) for c in schedule.infeasible_checks]
    _refuse(problem, "spec.formula", failed, force, prefix="cannot be met as translated: ")


def _refuse(problem, key: str, failures: list[str], force: bool, prefix: str = "") -> None:
    """SpecError (exit 2) naming the first of ``failures`` (and how many more), or a warning with ``force``."""
    if not failures:
        return
    more = f" (and {len(failures) - 1} more)" if len(failures) > 1 else ""
    message = f"{failures[0]}{more}; see stlqp check, or --force to simulate anyway"
    if not force:
        raise SpecError(problem.source, key, f"{prefix}{message}")
    print(f"stlqp: warning: {problem.source}: {key}: {message}", file=sys.stderr)


def _refuse_late(problem, checks, force: bool) -> None:
    """SpecError (exit 2) for a reach task no admissible input can meet from a start, unless ``force``."""
    _refuse(problem, "simulation.x0", [c.describe() for c in checks if not c.passed], force)


def _refuse_undefined(problem, states) -> None:
    """SpecError (exit 2) when the model or a used set is not finite at an initial state (a run would diverge
    at ``t = 0``)."""
    from stlqp.io.sanity import undefined_at_starts

    found = undefined_at_starts(problem, states)
    if found is not None:
        raise SpecError(problem.source, *found)


def _refuse_unheld(problem, controller, force: bool) -> None:
    """SpecError (exit 2) for a keep set of relative degree 1 that no admissible input holds at some sampled
    state inside it (its drift needs more than the limits), unless ``force``."""
    from stlqp.control.feasibility import holdability

    unheld = [s.describe() for s in holdability(controller) if s.order == 1 and not s.passed]
    _refuse(problem, "spec.formula", unheld, force)


def _output_folder(problem, given: str | None, default: Path) -> Path:
    """The ``--out`` folder, created before any work, or SpecError naming ``--out``."""
    out = Path(given) if given is not None else default
    if out.exists() and not out.is_dir():
        raise SpecError(problem.source, "--out", f"{str(out)!r} exists and is not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".stlqp-write-test"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        raise SpecError(problem.source, "--out", f"cannot write to {str(out)!r}: {reason}") from None
    return out


def _describe_problem(problem, n_states: int | None = None) -> str:
    lines = [f"spec: {problem.name} ({problem.source})"]
    lines.append(
        f"system: {problem.system.name}, {problem.state_dim} state(s) ({', '.join(problem.state_names)}), "
        f"{problem.input_dim} input(s) ({', '.join(problem.input_names)})"
    )
    if problem.input_box is not None:
        lo, hi = problem.input_box
        box = ", ".join(f"{n} in [{a:g}, {b:g}]" for n, a, b in zip(problem.input_names, lo, hi))
        lines.append(f"input limits: {box}")
    elif problem.input_limits.A.shape[0]:
        lines.append(f"input limits: A u <= b with {problem.input_limits.A.shape[0]} rows")
    else:
        lines.append("input limits: none")
    lines.append("sets:")
    for name, s in problem.sets.items():
        lines.append(f"  {name}: {s.describe()}")
    lines.append(f"formula: {problem.formula_text}")
    if problem.sampled is not None:
        lines.append(f"semantics: sampled, the formula holds at t = k {problem.sample_every:g} s; the controller runs")
        lines.append(f"  '{problem.sampled.formula}'")
        lines.extend(f"    - {step}" for step in problem.sampled.steps)
    n_states = len(problem.x0) if n_states is None else n_states
    lines.append(f"simulation: t_final = {problem.t_final:g}, dt = {problem.dt:g}, {n_states} initial state(s)")
    return "\n".join(lines)


# --------------------------------------------------------------------------
# commands
# --------------------------------------------------------------------------


def _cmd_paper(args: argparse.Namespace) -> int:
    from stlqp.paper import format_claims, run_scenarios

    results = run_scenarios(args.which, args.out)
    print(format_claims(results))
    for res in results:
        for path in res.files:
            print(f"wrote {path}")
    return EXIT_OK if all(c.verified for r in results for c in r.claims if c.counts) else EXIT_UNSATISFIED


def _cmd_check(args: argparse.Namespace) -> int:
    from stlqp.control.feasibility import high_order_starts, holdability
    from stlqp.control.reldeg import relative_degrees
    from stlqp.io.sanity import sanity_warnings
    from stlqp.io.spec import load_spec
    from stlqp.pipeline import build, plan_runs, reach_time_checks

    problem = load_spec(args.spec)
    states = _parse_x0(args.x0, problem) or problem.x0
    _refuse_undefined(problem, states)
    controller, schedule = build(problem, initial_states=states)
    print(_describe_problem(problem, len(states)))
    for warning in sanity_warnings(problem, schedule):
        print(f"warning: {warning}")
    rows = controller.row_descriptions()
    print(schedule.describe(checks=True, high_order=rows))
    outside = 0  # starts outside the high-order safe set of a keep row of relative degree 2, or not held there
    high_order = 0
    for x0 in states:
        for start in high_order_starts(controller, x0):
            high_order += 1
            outside += not start.holds
            mark = "ok" if start.holds else "FAIL"
            print(
                f"  [{mark}] initial state ({', '.join(f'{v:g}' for v in x0)}) in the high-order safe set of {start.describe()}"
            )
    late = 0  # reach tasks no admissible input can meet from a start (certified bound)
    timed = reach_time_checks(problem, schedule, states)
    for c in timed:
        late += not c.passed
        print(f"  [{'ok' if c.passed else 'FAIL'}] {c.describe()}")
    plans = plan_runs(problem, schedule, states) if problem.bridging != "off" and states else None
    _print_certified(problem, controller, schedule, states, plans)
    unheld = held = 0  # keep sets of relative degree 1 (tested, and with a state no admissible input holds)
    for sample in holdability(controller):
        if not sample.inside:
            mark = "skip"
        elif sample.passed:
            mark = "ok"
        else:
            mark = "FAIL" if sample.order == 1 else "warn"
        held += sample.order == 1 and sample.inside > 0
        unheld += mark == "FAIL"
        print(f"  [{mark}] {sample.describe()}")
    for label, degree in relative_degrees(schedule.phases, problem.system):
        how = f": {rows[label]}" if label in rows else ""
        print(f"  relative degree of {label}: {degree.describe(problem.input_names)}{how}")
    blocked = 0  # starts whose blocked way to a target no bridge chain could clear
    if plans is not None:  # bridging "auto" or "uncertified" (planned once, above)
        for x0, plan in zip(states, plans):
            print(f"bridging from x0 = ({', '.join(f'{v:g}' for v in x0)}): {plan.describe()}")
            blocked += plan.blocked
    failed = len(schedule.failed_checks) + outside + late + unheld
    total = len(schedule.checks) + high_order + len(timed) + held
    if blocked:
        # a warning, not a failed check: the CBF rows often slide the state around a
        # convex obstacle without a chain (examples/visit3d.toml); an enclosed target stalls
        print(
            f"warning: bridging failed for {blocked} of {len(states)} initial state(s): their runs use the "
            "direct schedule, whose straight way passes an obstacle (the controller may slide around it, "
            "or stall against it)"
        )
    if failed:
        print(f"{failed} of {total} checks FAIL")
        return EXIT_UNSATISFIED
    print(f"all {total} checks pass")
    return EXIT_OK


def _print_certified(problem, controller, schedule, states, plans) -> None:
    """``stlqp check``: per start, the certified upper bound on each reach time under the input limits
    (docs/method.md, Certified reach times under input limits) of its phases (``plans``: the bridged ones,
    or ``None`` for the schedule's); not counted among the checks."""
    from stlqp.control.controller import Controller
    from stlqp.control.reachbound import leg_bounds

    controllers = {id(schedule.phases): controller}
    for i, x0 in enumerate(states):
        phases = plans[i].phases if plans is not None else schedule.phases
        if id(phases) not in controllers:
            controllers[id(phases)] = Controller(
                problem.system, phases, problem.input_limits, problem.options, orders=controller.row_orders
            )
        legs = leg_bounds(controllers[id(phases)], x0)
        if not legs:
            continue
        held = sum(leg.holds for leg in legs)
        start = ", ".join(f"{v:g}" for v in x0)
        verdict = (
            "every deadline is guaranteed" if held == len(legs) else f"{held} of {len(legs)} reach rows guaranteed"
        )
        print(f"certified reach times from x0 = ({start}): {verdict}")
        for leg in legs:
            print(f"  [{'ok' if leg.holds else 'late' if leg.certified else '--'}] {leg.describe()}")


def _print_run_notes(results, report: dict) -> None:
    """Below the table: a run that changed planned candidate, and why each failed run failed."""
    for i, ((traj, _), entry) in enumerate(zip(results, report["runs"])):
        if traj.switch is not None:
            print(f"  run {i}: {traj.switch.describe()}")
        if not entry["satisfied"]:
            print(f"  run {i}: {entry['diagnosis']['text']}")


def _cmd_run(args: argparse.Namespace) -> int:
    import numpy as np

    from stlqp.io.report import format_table, report_dict, report_json, save_trajectories
    from stlqp.io.sanity import sanity_warnings
    from stlqp.io.spec import load_spec
    from stlqp.pipeline import build, plan_runs, reach_time_checks, run

    problem = load_spec(args.spec)
    states = _parse_x0(args.x0, problem) or problem.x0
    if not states:
        raise SpecError(problem.source, "simulation.x0", "no initial states: give simulation.x0 in the spec or --x0")
    dt = _parse_dt(args.dt, problem)
    plant = _load_plant(args.mujoco, problem, dt) if args.mujoco is not None else None
    _refuse_undefined(problem, states)
    controller, schedule = build(problem, initial_states=states, refuse_starts=not args.force)
    for warning in sanity_warnings(problem, schedule, dt):
        print(f"stlqp: warning: {problem.source}: {warning}", file=sys.stderr)
    _refuse_infeasible(problem, schedule, args.force)
    _refuse_late(problem, reach_time_checks(problem, schedule, states), args.force)
    _refuse_unheld(problem, controller, args.force)
    out_dir = _output_folder(problem, args.out, Path("out") / (Path(args.spec).stem or "spec"))
    for c in schedule.failed_checks:
        if c.initial_state:  # the run from that state will show it
            print(f"stlqp: warning: assumption check failed: {_one_line(c.message)}", file=sys.stderr)
    label = f"running {Path(args.spec).name}"
    label = label if len(label) <= 40 else label[:37] + "..."  # keep the bar on one terminal line
    progress = Progress(sys.stderr, label, enabled=(not args.json) and sys.stderr.isatty())
    progress(0, len(states))
    try:
        # a diverging state is reported below (FloatingPointError), not as NumPy warnings
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            plans = plan_runs(problem, schedule, states)
            results = run(problem, states, dt, progress, schedule=schedule, plans=plans, orders=controller.row_orders)
            if plant is not None:
                model_results = results
                results = _run_on_plant(problem, plant, states, dt, schedule, plans, args.json)
    except FloatingPointError as exc:
        print(f"stlqp: {problem.source}: the closed loop diverged: {_one_line(exc)}", file=sys.stderr)
        return EXIT_UNSATISFIED
    finally:
        progress.close()
    report = report_dict(problem, schedule, results, dt, plans, orders=controller.row_orders, controller=controller)
    if plant is not None:
        from stlqp.sim.mujoco_plant import plant_gaps

        gaps = plant_gaps(results, model_results)
        report["plant"] = {
            "kind": "mujoco",
            "model": plant.source,
            "timestep": plant.timestep,
            "runs": [gap.to_dict() for gap in gaps],
        }
    text = report_json(report)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = [out_dir / "report.json"]
    written[0].write_text(text, encoding="utf-8")
    written.append(save_trajectories(out_dir / "trajectories.npz", problem, results))
    if not args.no_plot:
        if progress.enabled:  # the figures take a few seconds: say what is going on
            print(f"drawing the figures into {out_dir} ...", file=sys.stderr, flush=True)
        from stlqp.io.figures.runs import write_figures  # Matplotlib only when drawing

        written.extend(write_figures(out_dir, problem, schedule, results, plans, fmt=args.format))
    if args.json:
        sys.stdout.write(text)
    else:
        print(f"{problem.name}: {problem.formula_text} ({problem.source}, dt = {dt:g}, t_final = {problem.t_final:g})")
        if plant is not None:
            print(f"on {plant.describe()}; the controller's model is the spec's")
        print(format_table(problem, results))
        _print_run_notes(results, report)
        if plant is not None:
            print("robustness on MuJoCo against the spec's model, same start, same controller:")
            for i, gap in enumerate(report["plant"]["runs"]):
                print(
                    f"  run {i}: {gap['robustness']:.4g} on MuJoCo, {gap['model_robustness']:.4g} on the model "
                    f"(gap {gap['robustness_gap']:+.3g}); states at most {gap['max_state_gap']:.3g} apart"
                )
        for path in written:
            print(f"wrote {path}")
    return EXIT_OK if report["satisfied"] else EXIT_UNSATISFIED


def _load_plant(path: str, problem, dt: float):
    """The MuJoCo plant of ``--mujoco`` (SpecError naming the file, or UsageError without the package)."""
    try:
        from stlqp.sim.mujoco_plant import load_plant
    except ImportError as exc:  # pragma: no cover - the module itself imports no MuJoCo
        raise UsageError(str(exc)) from None
    if not Path(path).is_file():
        raise SpecError(path, "--mujoco", "no such file")
    try:
        plant = load_plant(path, problem.state_names, problem.input_names)
    except ImportError as exc:
        raise UsageError(f"--mujoco: {exc}") from None
    periods = dt / plant.timestep
    if abs(periods - round(periods)) > 1e-9 * max(periods, 1.0) or round(periods) < 1:
        raise SpecError(
            path, "option.timestep", f"{plant.timestep:g} s does not divide the control period dt = {dt:g} s"
        )
    return plant


def _run_on_plant(problem, plant, states, dt: float, schedule, plans, quiet: bool):
    """Every start on the MuJoCo plant, each with a fresh controller of its phases, verified on MuJoCo's run."""
    from stlqp.control.controller import Controller
    from stlqp.sim.mujoco_plant import simulate_mujoco

    progress = Progress(sys.stderr, "running on MuJoCo", enabled=(not quiet) and sys.stderr.isatty())
    out = []
    try:
        for i, (x0, plan) in enumerate(zip(states, plans)):
            controller = Controller(problem.system, plan.phases, problem.input_limits, problem.options)
            traj = simulate_mujoco(controller, plant, x0, problem.t_final, dt)
            out.append(
                (
                    traj,
                    problem.verify_run(traj, schedule),
                )
            )
            progress(i + 1, len(states))
    finally:
        progress.close()
    return out


def _parse_box(text: str | None, dim: int) -> tuple[list[float], list[float]] | None:
    """``--box x_lo,x_hi,y_lo,y_hi,...`` as (lower, upper), or None."""
    if text is None:
        return None
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise UsageError(f"--box: expected numbers lo,hi per state, got {text!r}") from None
    if len(values) != 2 * dim or not all(map(math.isfinite, values)):
        raise UsageError(
            f"--box: expected {2 * dim} finite numbers (lo,hi for each of {dim} states), got {len(values)}"
        )
    return values[0::2], values[1::2]


def _cmd_sweep(args: argparse.Namespace) -> int:
    """``stlqp sweep``: check, sweep on Dask, write ``sweep.json`` and the figures (``docs/sweeps.md``)."""
    import json

    from stlqp.io.progress import Progress
    from stlqp.io.spec import load_spec
    from stlqp.pipeline import build
    from stlqp.sweep import SweepInterrupted, check_set_names, run_sweep, write_outputs

    try:
        import distributed  # noqa: F401 - the sweep's Dask cluster
    except ImportError:
        raise UsageError(
            "stlqp sweep runs on Dask, which is not installed: pip install 'stlqp[cluster]' "
            "(or .venv/bin/pip install -e '.[cluster]' in a checkout)"
        ) from None
    problem = load_spec(args.spec)
    check_set_names(problem, args.region, args.outside)  # before any work
    controller, schedule = build(problem)
    _refuse_infeasible(problem, schedule, args.force)
    _refuse_unheld(problem, controller, args.force)
    if args.samples is None and not args.param:
        raise UsageError("give --samples N (with --region or --box), or --param to sweep the spec's own starts")
    for flag, value in (("--samples", args.samples), ("--workers", args.workers), ("--chunk-size", args.chunk_size)):
        if value is not None and value < 1:
            raise UsageError(f"{flag} must be at least 1, got {value}")
    if args.param_random is not None and not args.param:
        raise UsageError("--param-random draws points from the --param ranges: give at least one --param")
    dt = _parse_dt(args.dt, problem) if args.dt is not None else None
    box = _parse_box(args.box, problem.state_dim)
    out_dir = _output_folder(problem, args.out, Path("out") / f"{Path(args.spec).stem}-sweep")
    progress = Progress(sys.stderr, "sweep", enabled=False if args.json else None, unit="chunk")
    try:
        report = run_sweep(
            args.spec,
            args.samples,
            region=args.region,
            outside=args.outside,
            box=box,
            seed=args.seed,
            workers=args.workers,
            scheduler=args.scheduler,
            dt=dt,
            progress=progress,
            chunk_size=args.chunk_size,
            params=args.param,
            param_random=args.param_random,
            out=out_dir,
            resume=args.resume,
        )
    except SweepInterrupted as stop:
        progress.close()
        print(
            f"stlqp: sweep interrupted: {stop.kept} of {stop.total} chunks kept in {stop.records_path}; "
            "the same command with --resume computes the rest",
            file=sys.stderr,
        )
        return 130
    from stlqp.io.figures.common import plane_coordinates

    plane = plane_coordinates(problem.used_sets().values(), problem.state_dim) or (0, 1)
    written = write_outputs(report, out_dir, plane, problem.state_names)
    if args.json:
        sys.stdout.write(json.dumps(report.to_dict(include_records=False), indent=2) + "\n")
    else:
        print(report.summary(args.spec))
        for path in written:
            print(f"wrote {path}")
    return EXIT_OK if report.satisfied == report.samples else EXIT_UNSATISFIED


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit code (module docstring).

    Parameters
    ----------
    argv : sequence of str, optional
        The arguments after the program name (default: ``sys.argv[1:]``).

    Returns
    -------
    int
        0, 1, 2 or 3 (module docstring, "Exit codes").
    """
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        args = build_parser().parse_args(_join_negative_values(argv))
    except SystemExit as exc:  # --help (0) or a usage error (2, one line already printed)
        return int(exc.code) if isinstance(exc.code, int) else EXIT_BAD_INPUT
    commands = {"paper": _cmd_paper, "run": _cmd_run, "check": _cmd_check, "sweep": _cmd_sweep}
    try:
        with warnings.catch_warnings():
            # NumPy's and SciPy's overflow / invalid-value warnings would add lines of
            # their own; non-finite values are reported by stlqp's checks (one line)
            warnings.simplefilter("ignore", RuntimeWarning)
            return commands[args.command](args)
    except KeyboardInterrupt:
        print("stlqp: interrupted", file=sys.stderr)
        return 130
    except (SpecError, UsageError, SweepInputError, OSError, tomllib.TOMLDecodeError) as exc:
        # a SpecError already reads "FILE: KEY: what is wrong"; any other ValueError is
        # not a diagnosed input problem but a bug, reported below as an internal error
        print(f"stlqp: {_one_line(exc)}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except Exception as exc:  # noqa: BLE001 - the documented last resort, exit 3
        if os.environ.get("STLQP_TRACEBACK"):
            raise
        print(f"stlqp: internal error: {type(exc).__name__}: {_one_line(exc)}", file=sys.stderr)
        return EXIT_INTERNAL
    return EXIT_BAD_INPUT  # pragma: no cover - argparse requires a command


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
