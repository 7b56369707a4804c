"""stlpy's seven benchmark formulas in stlqp, and in stlpy when it is installed (issue 11 item 4).

For each benchmark (``ReachAvoid``, ``EitherOr``, ``NarrowPassage``, ``MultiTarget``,
``RandomMultitarget``, ``DoorPuzzle``, ``SteppingStones``; the specs are
``examples/stlpy_*.toml``; SteppingStones with ``spec.semantics = "sampled"``, stlpy's reading at its
steps) this times
stlqp's planning (``build``: the planner, the phases and the assumption checks), the closed-loop
runs from every start of the spec (``run``, re-choice included) and their verification, and
prints the satisfied runs, the least robustness and the planning time.

With ``--stlpy-python PATH`` (an interpreter where ``stlpy`` and ``pydrake`` import; stlqp's own
environment needs neither), the same formulas over the same boxes are solved by stlpy in that
interpreter, one subprocess per benchmark: stlpy's ``DrakeSos1Solver`` with Drake's free
branch-and-bound (``solver='bnb'``), robustness maximised, on the single integrator sampled at
``--stlpy-dt`` (``x+ = x + dt u``, the input box of the spec; time bounds in steps of ``dt``;
stlpy's own benchmarks count one step per time unit, ``--stlpy-dt 1``). Printed per benchmark:
stlpy's solve time per start, the ratio to stlqp's time per start (planning + run +
verification), stlpy's own robustness (its semantics: at the sampling instants, linear
predicates) and the robustness of stlpy's plan as stlqp's verifier sees it (the held inputs
applied to the continuous single integrator, so the path between samples is straight, checked
in continuous time with the exact sets).

    .venv/bin/python benchmarks/bench_stlpy.py                        # stlqp only, dt = 0.01
    .venv/bin/python benchmarks/bench_stlpy.py --dt 0.001 --only ReachAvoid EitherOr
    .venv/bin/python benchmarks/bench_stlpy.py --stlpy-python /tmp/stlpyvenv/bin/python
    .venv/bin/python benchmarks/bench_stlpy.py --di                   # the double-integrator versions

The child side (``--child``) imports only the standard library, numpy, stlpy and pydrake.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = ROOT / "examples"

#: name -> an example file (or the TOML text of a spec that is no example yet).
BENCHMARKS: dict[str, str | Path] = {
    "ReachAvoid": EXAMPLES / "stlpy_reach_avoid.toml",
    "EitherOr": EXAMPLES / "stlpy_either_or.toml",
    "NarrowPassage": EXAMPLES / "stlpy_narrow_passage.toml",
    "MultiTarget": EXAMPLES / "stlpy_multitarget.toml",
    "RandomMultitarget": EXAMPLES / "stlpy_random_multitarget.toml",
    "DoorPuzzle": EXAMPLES / "stlpy_door_puzzle.toml",
    "SteppingStones": EXAMPLES / "stlpy_stepping_stones.toml",
}

#: The double-integrator versions (``--di``): stlpy's own kind of robot, the velocity kept in a box,
#: the acceleration bounded (examples/stlpy_*_di.toml; SteppingStones read at stlpy's steps, its legs from
#: rest to rest: |a_i| <= 16, docs/method.md, Sampled semantics).
BENCHMARKS_DI: dict[str, str | Path] = {
    "ReachAvoid": EXAMPLES / "stlpy_reach_avoid_di.toml",
    "EitherOr": EXAMPLES / "stlpy_either_or_di.toml",
    "NarrowPassage": EXAMPLES / "stlpy_narrow_passage_di.toml",
    "MultiTarget": EXAMPLES / "stlpy_multitarget_di.toml",
    "RandomMultitarget": EXAMPLES / "stlpy_random_multitarget_di.toml",
    "DoorPuzzle": EXAMPLES / "stlpy_door_puzzle_di.toml",
    "SteppingStones": EXAMPLES / "stlpy_stepping_stones_di.toml",
}


# --------------------------------------------------------------------------
# stlqp
# --------------------------------------------------------------------------


def load(name: str, di: bool = False):
    """The stlqp Problem of a benchmark (``di``: its double-integrator version)."""
    import tomllib

    from stlqp.io.spec import load_spec, parse_spec

    source = BENCHMARKS_DI[name] if di else BENCHMARKS[name]
    if isinstance(source, Path):
        return load_spec(source)
    return parse_spec(tomllib.loads(source), f"<bench_stlpy {name}>", default_name=name)


def run_stlqp(name: str, dt: float, rechoice: bool = True, di: bool = False) -> dict:
    """Plan, run and verify one benchmark in stlqp (``di``: its double-integrator version); the numbers,
    or the failure's message."""
    from stlqp.pipeline import build, run

    problem = load(name, di)
    out: dict = {"name": name, "starts": len(problem.x0), "formula": problem.formula_text}
    t0 = time.perf_counter()
    try:
        _, schedule = build(problem)
    except Exception as exc:  # the planner refuses: report it
        out.update(plan_time=time.perf_counter() - t0, error=f"{type(exc).__name__}: {exc}")
        return out
    out["plan_time"] = time.perf_counter() - t0
    out["planned"] = str(schedule.plan.kept.formula) if schedule.plan is not None else str(problem.synthesis_formula)
    out["failed_checks"] = [c.message for c in schedule.failed_checks]
    t1 = time.perf_counter()
    results = run(problem, dt=dt, schedule=schedule, rechoice=rechoice)
    out["run_time"] = time.perf_counter() - t1
    t2 = time.perf_counter()
    for traj, _ in results:
        problem.verify_run(traj, schedule)
    out["verify_time"] = time.perf_counter() - t2
    out["runs"] = [
        {
            "x0": list(rep.x0),
            "satisfied": bool(rep.satisfied),
            "robustness": float(rep.robustness),
            "fallback_steps": int(rep.qp.failures),
            "switch": None if traj.switch is None else f"t = {traj.switch.time:g} ({traj.switch.reason})",
            "failed": [c.text for c in rep.conjuncts if not c.satisfied],
        }
        for traj, rep in results
    ]
    return out


# --------------------------------------------------------------------------
# stlpy, in its own interpreter
# --------------------------------------------------------------------------


def formula_tree(text: str) -> list:
    """stlqp's formula as nested lists for the child: and/or/G/F/U/in/out (times in seconds)."""
    from stlqp.logic.stl import as_formula
    from stlqp.logic.stl_formula import Always, And, Eventually, Not, Or, Predicate, Until

    def tree(f) -> list:
        if isinstance(f, Predicate):
            return ["in", f.name]
        if isinstance(f, Not) and isinstance(f.child, Predicate):
            return ["out", f.child.name]
        if isinstance(f, And | Or):
            return ["and" if isinstance(f, And) else "or", *[tree(a) for a in f.args]]
        if isinstance(f, Always | Eventually):
            op = "G" if isinstance(f, Always) else "F"
            return [op, f.interval.start, f.interval.end, tree(f.child)]
        if isinstance(f, Until):
            return ["U", f.interval.start, f.interval.end, tree(f.left), tree(f.right)]
        raise ValueError(f"no stlpy form for {f}")

    return tree(as_formula(text))


def stlpy_job(name: str, stlpy_dt: float) -> dict:
    """What the child needs: the formula tree, the boxes, the input box, the horizon, the starts."""
    problem = load(name)
    boxes = {}
    for set_name in sorted(_predicate_names(problem.formula_text)):
        s = problem.sets[set_name]  # a box (stlpy's rectangles)
        boxes[set_name] = [float(s.lower[0]), float(s.upper[0]), float(s.lower[1]), float(s.upper[1])]
    limits = problem.input_limits
    return {
        "name": name,
        "tree": formula_tree(problem.formula_text),
        "boxes": boxes,
        "u_max": float(np.max(limits.b)) if limits is not None else None,
        "horizon": float(problem.t_final),
        "dt": stlpy_dt,
        "x0": [list(x) for x in problem.x0],
    }


def _predicate_names(text: str) -> set[str]:
    from stlqp.logic.stl import as_formula

    return set(as_formula(text).predicates())


def run_stlpy(python: str, name: str, stlpy_dt: float, timeout: float, starts: int | None = None) -> dict:
    """Solve one benchmark with stlpy in ``python`` (a subprocess); the child's JSON answer."""
    job = stlpy_job(name, stlpy_dt)
    job["x0"] = job["x0"][:starts]
    try:
        done = subprocess.run(
            [python, __file__, "--child"],
            input=json.dumps(job),
            capture_output=True,
            text=True,
            timeout=timeout,
        )
    except subprocess.TimeoutExpired:
        return {"error": f"timed out after {timeout:g} s"}
    if done.returncode != 0:
        return {"error": (done.stderr.strip().splitlines() or ["exit " + str(done.returncode)])[-1]}
    answer = json.loads(done.stdout.strip().splitlines()[-1])
    problem = load(name)
    from stlqp.logic.sampled import sample_indices
    from stlqp.logic.verify import verify_signal

    for res in answer["runs"]:
        if res.get("x") is None:
            continue
        # stlpy's held inputs on the continuous single integrator: straight between samples
        x = np.asarray(res["x"], dtype=float).T
        t = np.arange(len(x)) * stlpy_dt
        fine = np.linspace(0.0, t[-1], 20 * (len(t) - 1) + 1)
        dense = np.column_stack([np.interp(fine, t, x[:, i]) for i in range(x.shape[1])])
        if problem.sample_every is not None:  # sampled semantics: the instants k T of the run (stlpy's steps)
            at = sample_indices(fine, problem.sample_every)
            fine, dense = fine[at], dense[at]
        rho, _ = verify_signal(problem.formula, problem.sets, fine, dense)
        res["stlqp_robustness"] = float(rho)
        del res["x"]
    return answer


def child() -> None:
    """The stlpy side: read a job on stdin, print one JSON line."""
    import contextlib
    import io
    import types

    import pydrake.solvers as solvers

    # stlpy 0.3.0 imports modules that current Drake wheels no longer have
    bnb = types.ModuleType("pydrake.solvers.branch_and_bound")
    bnb.MixedIntegerBranchAndBound = solvers.MixedIntegerBranchAndBound
    sys.modules.setdefault("pydrake.solvers.branch_and_bound", bnb)
    sys.modules.setdefault("pydrake.solvers.all", solvers)
    sys.modules.setdefault("pydrake.solvers.mathematicalprogram", solvers)
    with contextlib.redirect_stdout(io.StringIO()):  # stlpy prints warnings on import
        from stlpy.benchmarks.common import inside_rectangle_formula, outside_rectangle_formula
        from stlpy.solvers import DrakeSos1Solver
        from stlpy.systems import LinearSystem

    job = json.loads(sys.stdin.read())
    dt = job["dt"]

    def steps(t: float) -> int:
        return int(round(t / dt))

    def build(node: list):
        op = node[0]
        if op == "in":
            return inside_rectangle_formula(job["boxes"][node[1]], 0, 1, 2)
        if op == "out":
            return outside_rectangle_formula(job["boxes"][node[1]], 0, 1, 2)
        if op in ("and", "or"):
            parts = [build(n) for n in node[1:]]
            f = parts[0]
            for p in parts[1:]:
                f = (f & p) if op == "and" else (f | p)
            return f
        if op == "G":
            return build(node[3]).always(steps(node[1]), steps(node[2]))
        if op == "F":
            return build(node[3]).eventually(steps(node[1]), steps(node[2]))
        if op == "U":
            return build(node[3]).until(build(node[4]), steps(node[1]), steps(node[2]))
        raise ValueError(op)

    spec = build(job["tree"])
    spec.simplify()
    eye, zero = np.eye(2), np.zeros((2, 2))
    system = LinearSystem(eye, dt * eye, eye, zero)
    horizon = steps(job["horizon"]) + 1
    runs = []
    for x0 in job["x0"]:
        t0 = time.perf_counter()
        with contextlib.redirect_stdout(io.StringIO()):
            solver = DrakeSos1Solver(spec, system, np.asarray(x0), horizon, robustness_cost=True, solver="bnb")
            if job["u_max"] is not None:
                solver.AddControlBounds(-job["u_max"] * np.ones(2), job["u_max"] * np.ones(2))
            x, _, rho, _ = solver.Solve()
        elapsed = time.perf_counter() - t0
        ok = x is not None
        runs.append(
            {
                "x0": x0,
                "time": elapsed,
                "solved": ok,
                "robustness": float(spec.robustness(x, 0)[0]) if ok else None,
                "x": x.tolist() if ok else None,
            }
        )
    print(json.dumps({"runs": runs, "steps": horizon}))


# --------------------------------------------------------------------------
# the table
# --------------------------------------------------------------------------


def _fmt(v: float | None, spec: str = ".3f") -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, spec)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dt", type=float, default=0.01, help="stlqp's control period (default 0.01)")
    ap.add_argument("--only", nargs="+", choices=list(BENCHMARKS), help="run only these benchmarks")
    ap.add_argument("--di", action="store_true", help="the double-integrator versions (stlqp only)")
    ap.add_argument("--stlpy-python", help="interpreter with stlpy and pydrake: also solve with stlpy")
    ap.add_argument("--stlpy-dt", type=float, default=1.0, help="stlpy's sampling period (default 1: its own)")
    ap.add_argument("--stlpy-timeout", type=float, default=300.0, help="seconds per benchmark for stlpy")
    ap.add_argument("--stlpy-starts", type=int, help="solve only the first N starts with stlpy (default: all)")
    ap.add_argument(
        "--no-rechoice", action="store_true", help="no switch of candidate in failing runs (it can take minutes)"
    )
    ap.add_argument("--json", help="also write the numbers to this file")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        child()
        return 0
    if args.di and args.stlpy_python:
        ap.error("--di runs stlqp only (the stlpy side solves the single integrator)")
    names = [n for n in (args.only or list(BENCHMARKS)) if not args.di or n in BENCHMARKS_DI]
    rows = []
    for name in names:
        res = run_stlqp(name, args.dt, rechoice=not args.no_rechoice, di=args.di)
        if args.stlpy_python:
            res["stlpy"] = run_stlpy(args.stlpy_python, name, args.stlpy_dt, args.stlpy_timeout, args.stlpy_starts)
        rows.append(res)
        _print(res, args)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2))
    return 0


def _print(res: dict, args) -> None:
    name = res["name"]
    if "error" in res:
        print(f"{name}: refused after {res['plan_time']:.3f} s: {res['error']}", flush=True)
        return
    runs = res["runs"]
    ok = sum(r["satisfied"] for r in runs)
    least = min(r["robustness"] for r in runs)
    total = res["plan_time"] + res["run_time"] + res["verify_time"]
    fallback = sum(r["fallback_steps"] for r in runs)
    print(
        f"{name}: stlqp {ok}/{len(runs)} satisfied, least robustness {least:.4f}, fallback steps {fallback}, "
        f"planning {res['plan_time']:.3f} s, "
        f"runs {res['run_time']:.2f} s (dt = {args.dt:g}, verification again {res['verify_time']:.2f} s)",
        flush=True,
    )
    print(f"    planned: {res['planned']}")
    for msg in res["failed_checks"]:
        print(f"    failed check: {msg}")
    for r in runs:
        if not r["satisfied"]:
            sw = f", switched {r['switch']}" if r["switch"] else ""
            print(f"    x0 = {tuple(r['x0'])}: robustness {r['robustness']:.4f}, fails {', '.join(r['failed'])}{sw}")
    st = res.get("stlpy")
    if st is None:
        return
    if "error" in st:
        print(f"    stlpy: {st['error']}")
        return
    per_start = total / len(runs)
    for r in st["runs"]:
        ratio = r["time"] / per_start
        print(
            f"    stlpy x0 = {tuple(r['x0'])}: {r['time']:.2f} s ({ratio:.1f}x stlqp's {per_start:.2f} s per start), "
            f"robustness {_fmt(r['robustness'])} (stlpy), {_fmt(r.get('stlqp_robustness'))} (continuous, stlqp's verifier)"
            + ("" if r["solved"] else ", no solution")
        )


if __name__ == "__main__":
    sys.exit(main())
