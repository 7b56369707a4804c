"""Many states at once: ``stlqp.control.batch`` against the one-at-a-time loop, measured side by side.

Two measurements on the scenario-2 QP (single integrator, box ``|u_i| <= 7``;
phase ``[5, 15)``: keep ``S1 = Ball([10, 5], 10)`` tightened by 0.025, reach
``S2 = Ball([10, 0], 5)`` tightened by 0.05 by ``t = 15``; built as in
``benchmarks/bench_step.py``):

* **controller evaluation**: ``--states`` states (default 10,000, uniform in
  ``S1``) at ``t = 6``: ``step_batch(controller, t, X)`` against
  ``[controller.step(t, x) for x in X]``;
* **closed loop**: ``--runs`` initial conditions (default 200, uniform in
  ``[-8, 0] x [-8, -2]``) over the whole mission ``[0, 16]`` at
  ``dt = --dt`` (default 0.02): ``simulate_batch`` against ``simulate`` run
  once per initial condition.

Each timing is the best of ``--repeats`` runs, the two sides interleaved in
one process (the machines here are shared and noisy: only these ratios
mean anything). The results are compared as well: the largest difference
of the inputs relative to ``max(1, |u|)`` and of the trajectories.

Run: ``python benchmarks/bench_batch.py [--states N] [--runs N] [--dt DT] [--repeats R]``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from stlqp.control.batch import step_batch
from stlqp.control.controller import Controller
from stlqp.control.qp import InputPolytope
from stlqp.data.phases import KeepTask, Phase, ReachTask
from stlqp.models.dynamics import single_integrator
from stlqp.sets.smooth import Ball
from stlqp.sim.batch import simulate_batch
from stlqp.sim.simulate import simulate


def scenario2() -> tuple[Controller, object]:
    """The scenario-2 controller and plant of ``benchmarks/bench_step.py``."""
    system = single_integrator(2)
    S1, S2 = Ball([10, 5], 10), Ball([10, 0], 5)
    phases = [
        Phase(0.0, 5.0, (), (ReachTask(S1.tightened(0.05), 5.0, "S1"),)),
        Phase(5.0, 15.0, (KeepTask(S1.tightened(0.025), "S1"),), (ReachTask(S2.tightened(0.05), 15.0, "S2"),)),
    ]
    return Controller(system, phases, InputPolytope.box([-7, -7], [7, 7])), system


def best_of(fn, repeats: int) -> tuple[float, object]:
    """Smallest wall time of ``repeats`` calls of ``fn`` and the last result."""
    best, out = float("inf"), None
    for _ in range(repeats):
        start = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - start)
    return best, out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--states", type=int, default=10_000, help="states evaluated at once (default 10000)")
    parser.add_argument("--runs", type=int, default=200, help="closed-loop initial conditions (default 200)")
    parser.add_argument("--dt", type=float, default=0.02, help="closed-loop control period (default 0.02)")
    parser.add_argument("--repeats", type=int, default=3, help="best of this many runs (default 3)")
    args = parser.parse_args()
    rng = np.random.default_rng(1)
    controller, system = scenario2()

    # controller evaluation: states uniform in S1 (where phase-2 states are)
    radius = 10.0 * np.sqrt(rng.uniform(0.0, 1.0, args.states))
    angle = rng.uniform(0.0, 2.0 * np.pi, args.states)
    X = np.array([10.0, 5.0]) + radius[:, None] * np.column_stack([np.cos(angle), np.sin(angle)])
    t = 6.0

    def one_by_one():
        return np.array([controller.step(t, x)[0] for x in X])

    def batched():
        return step_batch(controller, t, X)

    loop_times, batch_times = [], []
    for _ in range(args.repeats):  # interleaved
        loop_times.append(best_of(one_by_one, 1)[0])
        batch_times.append(best_of(batched, 1)[0])
    U_loop = one_by_one()
    U_batch, info = batched()
    err_u = float((np.abs(U_batch - U_loop).max(axis=1) / np.maximum(1.0, np.abs(U_loop).max(axis=1))).max())
    eval_loop, eval_batch = min(loop_times), min(batch_times)

    # closed loop
    X0 = np.column_stack([rng.uniform(-8.0, 0.0, args.runs), rng.uniform(-8.0, -2.0, args.runs)])

    def loop_sim():
        return [simulate(controller, system, x0, 16.0, args.dt) for x0 in X0]

    def batch_sim():
        return simulate_batch(controller, system, X0, 16.0, args.dt)

    sim_loop_times, sim_batch_times = [], []
    for _ in range(max(1, args.repeats - 1)):
        sim_loop_times.append(best_of(loop_sim, 1)[0])
        sim_batch_times.append(best_of(batch_sim, 1)[0])
    trajs_loop, trajs_batch = loop_sim(), batch_sim()
    err_x = max(float(np.abs(a.x - b.x).max()) for a, b in zip(trajs_loop, trajs_batch))
    sim_loop, sim_batch = min(sim_loop_times), min(sim_batch_times)
    n_steps = len(trajs_loop[0].control_times)

    print(f"{'measurement':<44} {'one at a time':>16} {'batch':>16} {'ratio':>7}")
    print(
        f"{'controller, ' + str(args.states) + ' states (states/s)':<44} "
        f"{args.states / eval_loop:>16,.0f} {args.states / eval_batch:>16,.0f} {eval_loop / eval_batch:>7.1f}"
    )
    print(
        f"{'closed loop, ' + str(args.runs) + ' runs x ' + str(n_steps) + ' steps (steps/s)':<44} "
        f"{args.runs * n_steps / sim_loop:>16,.0f} {args.runs * n_steps / sim_batch:>16,.0f} "
        f"{sim_loop / sim_batch:>7.1f}"
    )
    ratio = eval_loop / eval_batch
    print(
        f"target (docs/performance.md): batch >= 10x the states per second of the loop: {'met' if ratio >= 10 else 'NOT met'}"
    )
    print(
        f"(best of {args.repeats}; controller: {eval_loop * 1e3:.1f} ms vs {eval_batch * 1e3:.1f} ms, "
        f"{info.n_single} of {args.states} states re-solved singly, largest input difference "
        f"{err_u:.1e} relative; closed loop: {sim_loop:.2f} s vs {sim_batch:.2f} s, largest state "
        f"difference {err_x:.1e})"
    )


if __name__ == "__main__":
    main()
