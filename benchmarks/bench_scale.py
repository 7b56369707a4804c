"""How stlqp's cost grows with the mission: obstacles 10/100/1,000 and robots 2/5/10/20, measured in one run.

Two families of missions, written as spec files into a temporary folder:

* **obstacles**: a single integrator (box ``|u_i| <= 5``) crosses from
  ``(-5, 0)`` to a disc goal at ``(105, 0)`` by ``t = 30`` through a field of
  ``N`` disc obstacles of radius 0.5 drawn (seeded) in ``[0, 100] x [-200, 200]``
  with ``|y| >= 3``: few of them near the path (``controller.bridging = "off"``,
  ``dt = 0.01``);
* **robots**: ``N`` single integrators (``[team]``, box ``|u_i| <= 1``, pairwise
  separation ``d = 0.5``) on a circle swap to the antipodal points, each by its
  deadline: ``N (N - 1) / 2`` separation rows and ``N`` reach rows per QP.

For each mission, in this process and interleaved per state, with row
pruning on (``controller.prune = true``, the default: the keep rows every
admissible input satisfies are left out of the QP, ``stlqp.control.pruning``)
and off (``false``, every row in every QP):

* ``step``: the median over states along the way of the best of 3
  ``Controller.step(t, x)``, pruning on and off (two controllers of the same
  schedule; their inputs are checked to agree to 1e-8), and pruning with the
  whole state's speed bound for every row (``Controller(row_speeds=False)``,
  the certificate before the per-row bound: ``whole S``); ``daqp``:
  ``daqp.solve`` on the matrices of the whole QP (every row) at the same state
  (the floor a Python caller reaches on the mission's QP); ``rows``/``kept``:
  task rows of the QP and the median number the pruned QP keeps (``kept S``:
  with the whole state's speed bound);
* ``check``: wall time of ``stlqp check SPEC`` (a subprocess: import,
  translation, every assumption check, feasibility bounds, relative degrees);
* ``run``: wall time of ``stlqp run SPEC --no-plot`` (the same plus the closed
  loop and its verification), pruning on and off.

Each time is printed with its ratio to the smallest case of its family
measured in this same run (absolute times move 1.5-2x between runs on the
shared machine; only these ratios mean anything), and ``step/daqp``. A case
that exceeds ``--timeout`` seconds is reported as such. Run:
``python benchmarks/bench_scale.py [--quick] [--only obstacles|robots] [--timeout S] [--repeat K]``
(``--repeat``: each ``check`` and ``run`` the best of ``K``, against the shared machine's noise).
"""

from __future__ import annotations

import argparse
import math
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import NamedTuple

import daqp
import numpy as np

from stlqp.control.controller import Controller
from stlqp.io.spec import load_spec
from stlqp.pipeline import build

STLQP = [sys.executable, "-m", "stlqp.cli"]


def obstacle_spec(n: int) -> str:
    """The obstacle-field mission with ``n`` discs (module docstring)."""
    rng = np.random.default_rng(0)
    lines = [
        f'name = "field of {n} obstacles"',
        "[system]",
        'model = "single_integrator"',
        'state = ["x", "y"]',
        'input = ["ux", "uy"]',
        "[input_limits]",
        "box = [[-5, 5], [-5, 5]]",
        "[sets.goal]",
        "ball = { center = [105, 0], radius = 2 }",
    ]
    names = []
    while len(names) < n:
        c = rng.uniform([0.0, -200.0], [100.0, 200.0])
        if abs(c[1]) < 3.0:
            continue
        k = len(names)
        names.append(f"free{k}")
        lines += [f"[sets.rock{k}]", f"ball = {{ center = [{c[0]:.3f}, {c[1]:.3f}], radius = 0.5 }}"]
        lines += [f"[sets.free{k}]", f'outside = "rock{k}"']
    formula = " & ".join(["F[0,30] goal", "G[30,31] goal"] + [f"G[0,31] {name}" for name in names])
    lines += ["[spec]", f'formula = "{formula}"', "[controller]", 'bridging = "off"', "dt = 0.01"]
    lines += ["[simulation]", "t_final = 31", "x0 = [[-5, 0]]"]
    return "\n".join(lines) + "\n"


def team_spec(n: int) -> str:
    """``n`` robots swapping to the antipodal points of a circle (module docstring)."""
    radius = max(3.0, 0.3 * n)
    deadline = math.ceil(2.0 * radius + 10.0)
    lines = [
        f'name = "{n} robots swap across a circle"',
        "[team]",
        f"robots = {n}",
        'state = ["x", "y"]',
        'input = ["ux", "uy"]',
        'model = "single_integrator"',
        "box = [[-1, 1], [-1, 1]]",
        'separation = { distance = 0.5, on = ["x", "y"] }',
    ]
    x0, conjuncts = [], []
    for k in range(n):
        a = 2.0 * math.pi * k / n
        p = (radius * math.cos(a), radius * math.sin(a))
        x0 += [round(p[0], 4), round(p[1], 4)]
        lines += [f"[sets.goal{k + 1}]", f"ball = {{ center = [{-p[0]:.4f}, {-p[1]:.4f}], radius = 0.4 }}"]
        lines += [f'on = ["x{k + 1}", "y{k + 1}"]']
        conjuncts += [f"F[0,{deadline}] goal{k + 1}", f"G[{deadline},{deadline + 1}] goal{k + 1}"]
    lines += ["[spec]", f'formula = "{" & ".join(conjuncts)}"', "[controller]", 'bridging = "off"', "dt = 0.01"]
    lines += ["[simulation]", f"t_final = {deadline + 1}", f"x0 = [{x0}]"]
    return "\n".join(lines) + "\n"


def best_of(fn, repeats: int = 3) -> float:
    best = math.inf
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


class Steps(NamedTuple):
    """Medians over the states, microseconds (``on``/``off``: pruning) and rows."""

    on: float
    off: float
    daqp: float
    rows: int
    kept: float
    coarse: float
    kept_coarse: float


def step_times(spec: Path, states: int) -> Steps:
    """Median step times (pruning on and off) and raw daqp over ``states`` states on the straight way of phase 0."""
    problem = load_spec(spec)
    pruned, _ = build(problem, initial_states=problem.x0)
    c = pruned
    whole = Controller(c.system, c.phases, c.input_limits, c.options, nominal=c.nominal, prune=False)
    coarse = Controller(c.system, c.phases, c.input_limits, c.options, nominal=c.nominal, row_speeds=False)
    x0 = np.asarray(problem.x0[0], dtype=float)
    goal = _goal_point(problem, x0)
    on, off, raw, kept, slow, kept_slow = [], [], [], [], [], []
    rows = 0
    for s in np.linspace(0.0, 0.9, states):
        x = x0 + s * (goal - x0)
        u_on, info = pruned.step(0.0, x)
        u_off, _ = whole.step(0.0, x)
        u_coarse, info_coarse = coarse.step(0.0, x)
        for u in (u_on, u_coarse):
            if not np.allclose(u, u_off, rtol=0.0, atol=1e-8):
                raise AssertionError(f"{spec.name}: pruned and whole inputs differ at x = {x}: {u} vs {u_off}")
        rows = info.multipliers.size
        kept.append(rows - info.pruned)
        kept_slow.append(rows - info_coarse.pruned)
        on.append(best_of(lambda: pruned.step(0.0, x)) * 1e6)
        off.append(best_of(lambda: whole.step(0.0, x)) * 1e6)
        slow.append(best_of(lambda: coarse.step(0.0, x)) * 1e6)
        cost = whole.qp_cost(0.0, x)
        _, layout, A, bupper = whole.assemble(0.0, x)
        A, bupper = A.copy(), bupper.copy()
        settings = dict(layout.settings)
        raw.append(
            best_of(lambda: daqp.solve(layout.H, cost, A, bupper, layout.blower, layout.sense, **settings)) * 1e6
        )
    return Steps(
        statistics.median(on),
        statistics.median(off),
        statistics.median(raw),
        rows,
        statistics.median(kept),
        statistics.median(slow),
        statistics.median(kept_slow),
    )


def _goal_point(problem, x0: np.ndarray) -> np.ndarray:
    """Where the robots are headed: every goal's centre on its robot's coordinates (x0 elsewhere)."""
    goal = x0.copy()
    for name, s in problem.sets.items():
        if not name.startswith("goal"):
            continue
        inner = getattr(s, "inner", s)
        centre = np.asarray(inner.center, dtype=float)
        coordinates = getattr(s, "coordinates", tuple(range(len(centre))))
        goal[list(coordinates)] = centre
    return goal


def wall(command: list[str], timeout: float, repeat: int = 1) -> float:
    """Seconds of one command, the best of ``repeat`` (``inf`` when it runs out of time)."""
    best = math.inf
    for _ in range(repeat):
        start = time.perf_counter()
        try:
            subprocess.run(command, check=False, capture_output=True, timeout=timeout)
        except subprocess.TimeoutExpired:
            return math.inf
        best = min(best, time.perf_counter() - start)
    return best


def _ratio(value: float, base: float) -> str:
    return "    -" if not (math.isfinite(value) and math.isfinite(base)) else f"{value / base:5.2f}x"


def _without_pruning(spec: Path) -> Path:
    """The same spec with ``controller.prune = false`` (next to it)."""
    text = spec.read_text().replace("[controller]\n", "[controller]\nprune = false\n", 1)
    out = spec.with_name(spec.stem + "_whole.toml")
    out.write_text(text)
    return out


def _seconds(value: float) -> str:
    return "timeout" if not math.isfinite(value) else f"{value:6.2f} s"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="obstacles 10/100, robots 2/5 only")
    parser.add_argument("--states", type=int, default=20, help="states per step measurement (default 20)")
    parser.add_argument("--timeout", type=float, default=600.0, help="seconds per check or run (default 600)")
    parser.add_argument("--only", choices=("obstacles", "robots"), help="one family only")
    parser.add_argument("--repeat", type=int, default=1, help="check and run: the best of this many (default 1)")
    args = parser.parse_args()
    families = {
        "obstacles": ((10, 100) if args.quick else (10, 100, 1000), obstacle_spec),
        "robots": ((2, 5) if args.quick else (2, 5, 10, 20), team_spec),
    }
    header = (
        f"{'case':<14} {'rows':>5} {'kept':>5} {'kept S':>6} | {'step on':>9} {'ratio':>6} {'off':>9} {'ratio':>6}"
        f" {'on/off':>6} {'whole S':>9}"
        f" | {'daqp':>9} {'on/daqp':>7} {'off/daqp':>8} | {'check':>8} {'ratio':>6}"
        f" | {'run on':>8} {'ratio':>6} {'off':>8} {'ratio':>6} {'on/off':>6}"
    )
    print(header)
    if args.only:
        families = {args.only: families[args.only]}
    with tempfile.TemporaryDirectory() as folder:
        for family, (sizes, write) in families.items():
            base: tuple[float, ...] | None = None
            for n in sizes:
                spec = Path(folder) / f"{family}_{n}.toml"
                spec.write_text(write(n))
                whole_spec = _without_pruning(spec)
                t = step_times(spec, args.states)
                check = wall([*STLQP, "check", str(spec)], args.timeout, args.repeat)
                out = str(Path(folder) / "out")
                run_on = wall([*STLQP, "run", str(spec), "--no-plot", "--out", out], args.timeout, args.repeat)
                run_off = wall([*STLQP, "run", str(whole_spec), "--no-plot", "--out", out], args.timeout, args.repeat)
                base = base or (t.on, t.off, check, run_on, run_off)
                print(
                    f"{family[:9] + ' ' + str(n):<14} {t.rows:5d} {t.kept:5.0f} {t.kept_coarse:6.0f} |"
                    f" {t.on:7.1f}us {_ratio(t.on, base[0])} {t.off:7.1f}us {_ratio(t.off, base[1])}"
                    f" {_ratio(t.on, t.off)} {t.coarse:7.1f}us | {t.daqp:7.1f}us {t.on / t.daqp:7.2f} {t.off / t.daqp:8.2f} |"
                    f" {_seconds(check):>8} {_ratio(check, base[2])} | {_seconds(run_on):>8} {_ratio(run_on, base[3])}"
                    f" {_seconds(run_off):>8} {_ratio(run_off, base[4])} {_ratio(run_on, run_off)}",
                    flush=True,
                )
    print(
        "(ratio: to the smallest case of each family in this run; step: median over the states of the best of 3;"
        " daqp: raw daqp.solve on the whole QP at the same state; on/off: row pruning;"
        " kept S, whole S: pruning with the whole state's speed bound for every row)"
    )


if __name__ == "__main__":
    main()
