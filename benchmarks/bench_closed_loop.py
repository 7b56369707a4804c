"""Closed-loop simulations of the paper's scenarios: wall time and control steps per second.

For each scenario (sound formulation, built as ``stlqp.paper`` builds it,
dt = 1e-3, zero-order hold, exact ZOH for the linear single integrator,
RK4 with 4 substeps for the nonlinear scenario 1) this times, in the same
process, interleaved, best of ``--repeats``:

* ``closed loop``: ``simulate(controller, system, x0, t_final, dt)``, one run;
* ``baseline``: the same ``simulate`` call with the controller replaced by a
  trivial constant input (a Python callable returning a fixed array): the
  simulator's own overhead (loop, integration, bookkeeping);
* ``steps only``: ``controller.step(t_k, x_k)`` replayed on the states of the
  closed-loop run, without integrating (the controller's share on its own).

Setup (``build_schedule`` and ``Controller`` construction) is timed once and
reported separately; it is not part of the loop.

Scenario 3 is variant (b) of ``stlqp.paper.scenario3``: ``build_schedule(
SCENARIO3_FORMULA, scenario3_sets(), ControllerOptions(mu=5), margin=0.05,
check=False, initial_states=SCENARIO3_STARTS)``, 8 s, 8,000 control steps.
The target is "well under a second" (``docs/performance.md``, "Targets").

Only ratios measured in this one run are meaningful (shared, noisy
machine). Run: ``python benchmarks/bench_closed_loop.py [--repeats N]``.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from stlqp.control.controller import Controller
from stlqp.control.options import ControllerOptions
from stlqp.control.qp import InputPolytope
from stlqp.data.phases import reach_and_stay
from stlqp.logic.schedule import build_schedule
from stlqp.models.dynamics import ControlAffine, paper_scenario1, single_integrator
from stlqp.paper import (
    SCENARIO1_STARTS,
    SCENARIO2_STARTS,
    SCENARIO3_FORMULA,
    SCENARIO3_STARTS,
    scenario3_sets,
)
from stlqp.sets.smooth import Ball, Ellipse
from stlqp.sim.simulate import simulate

DT = 1e-3
MARGIN = 0.05


class Case(NamedTuple):
    name: str
    controller: Controller
    system: ControlAffine
    x0: tuple
    t_final: float
    constant_u: np.ndarray  # baseline input
    setup_s: float


def cases() -> list[Case]:
    out = []
    # scenario 1 (paper.scenario1, sound): reach S1 by 10 s and stay, never leave S2; no input bound
    start = time.perf_counter()
    system = paper_scenario1()
    options = ControllerOptions(mu=5.0, gains="tight", formulation="sound")
    s1, s2 = Ball([0.0, 0.0], 1.0), Ellipse([0.0, 0.0], [9.0, 0.9])
    controller = Controller(system, reach_and_stay(s1.tightened(MARGIN), 10.0, safe=s2, label="S1"), options=options)
    # u = 0 lets this unstable plant diverge (t ~ 3.9 s); u = -5 keeps it bounded: same RK4 work
    out.append(
        Case(
            "scenario 1 (nonlinear, RK4 x4)",
            controller,
            system,
            SCENARIO1_STARTS[0],
            12.0,
            np.array([-5.0]),
            time.perf_counter() - start,
        )
    )
    # scenario 2 (paper.scenario2, sound): F[5,15] S2 & G[5,15] S1, |u_i| <= 7
    start = time.perf_counter()
    system = single_integrator(2)
    sets = {"S1": Ball([10.0, 5.0], 10.0), "S2": Ball([10.0, 0.0], 5.0)}
    limits = InputPolytope.box([-7.0, -7.0], [7.0, 7.0])
    options = ControllerOptions(mu=5.0, gains="tight", formulation="sound")
    schedule = build_schedule(
        "F[5,15] S2 & G[5,15] S1", sets, options, margin=MARGIN, check=False, initial_states=SCENARIO2_STARTS
    )
    controller = Controller(system, schedule.phases, limits, options)
    out.append(
        Case(
            "scenario 2 (balls, box, exact ZOH)",
            controller,
            system,
            SCENARIO2_STARTS[0],
            16.0,
            np.zeros(2),
            time.perf_counter() - start,
        )
    )
    # scenario 3 (paper.scenario3 variant (b): stlqp from the formula)
    start = time.perf_counter()
    options = ControllerOptions(mu=5.0)
    schedule = build_schedule(
        SCENARIO3_FORMULA, scenario3_sets(), options, margin=MARGIN, check=False, initial_states=SCENARIO3_STARTS
    )
    controller = Controller(system, schedule.phases, limits, options)
    out.append(
        Case(
            "scenario 3 (b) (smoothed sets, box, ZOH)",
            controller,
            system,
            SCENARIO3_STARTS[0],
            8.0,
            np.zeros(2),
            time.perf_counter() - start,
        )
    )
    return out


def timed(fn: Callable[[], object]) -> tuple[float, object]:
    start = time.perf_counter()
    result = fn()
    return time.perf_counter() - start, result


def replay(controller: Controller, times: np.ndarray, states: np.ndarray) -> None:
    step = controller.step
    for t, x in zip(times.tolist(), states):
        step(t, x)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3, help="runs per measurement, best kept (default 3)")
    args = parser.parse_args()

    rows = []
    for case in cases():
        closed, base, steps_only = [], [], []
        traj = None
        constant = case.constant_u

        def const(t, x, _u=constant):  # noqa: ARG001 - the trivial controller
            return _u

        for _ in range(args.repeats):
            wall, traj = timed(lambda: simulate(case.controller, case.system, case.x0, case.t_final, DT))
            closed.append(wall)
            wall, _ = timed(lambda: simulate(const, case.system, case.x0, case.t_final, DT))
            base.append(wall)
            # the states at the sampling instants of the closed-loop run
            substeps = (traj.t.size - 1) // traj.control_times.size
            xk = traj.x[:-1:substeps]
            wall, _ = timed(lambda: replay(case.controller, traj.control_times, xk))
            steps_only.append(wall)
        n = traj.control_times.size
        stats = traj.qp_stats()
        rows.append((case, n, min(closed), min(base), min(steps_only), stats))

    print(f"closed loops at dt = {DT:g} s, best of {args.repeats} (one run each; setup excluded)")
    head = (
        f"{'scenario':<42} {'steps':>6} {'closed':>8} {'steps/s':>8} {'baseline':>9} {'steps/s':>9} "
        f"{'closed/base':>11} {'steps only':>10} {'us/step':>8} {'ctrl share':>10} {'setup':>7}"
    )
    print(head)
    for case, n, c, b, s, _stats in rows:
        print(
            f"{case.name:<42} {n:>6} {c:>7.3f}s {n / c:>8.0f} {b:>8.3f}s {n / b:>9.0f} "
            f"{c / b:>11.2f} {s:>9.3f}s {s / n * 1e6:>8.1f} {(c - b) / c:>10.0%} {case.setup_s:>6.2f}s"
        )
    print(
        "closed: simulate() with the stlqp controller; baseline: the same loop with a constant input "
        "(u = -5 for scenario 1, whose plant diverges under u = 0; u = 0 otherwise);"
    )
    print(
        "steps only: Controller.step replayed on the closed-loop states without integration; "
        "ctrl share = (closed - baseline) / closed; setup = build_schedule + Controller, once."
    )
    for case, _n, _c, _b, _s, stats in rows:
        print(
            f"  {case.name}: {stats.solves} QP solves, {stats.relaxed} relaxed, {stats.failures} fallbacks, "
            f"median solver time {stats.median_us:.1f} us (as recorded by the run)"
        )
    case, n, c, *_ = rows[-1]
    print(f"target (docs/performance.md), scenario 3 at dt = 1e-3 ({n} steps) well under 1 s: {c:.3f} s this run")


if __name__ == "__main__":
    main()
