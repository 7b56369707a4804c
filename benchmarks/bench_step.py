"""One controller step against the raw daqp solve and CVXPY, measured side by side.

For each problem, the states are taken along a closed-loop run (realistic
active sets). On the same states, in the same process, interleaved, this
times:

* ``stlqp``: ``Controller.step(t, x)``: rows, assembly, solve, diagnostics;
* ``raw daqp``: ``daqp.solve`` on the very matrices ``step`` assembled
  (assembly excluded): the floor a Python caller can reach with daqp;
* ``cvxpy``: the same QP as a parametrised CVXPY problem (DPP: the row
  data are Parameters, so CVXPY compiles once), solved per state.

Problems: scenario 1 (nonlinear, unbounded input), scenario 2 (phase
``[5, 15)``: keep ``S1``, reach ``S2``, box ``|u_i| <= 7``), scenario 3
(phase ``[2, 4)`` of ``build_schedule(SCENARIO3_FORMULA, scenario3_sets(),
ControllerOptions())``: keep the smooth inner approximation of ``Ss``, reach
the smoothed ``C3``, box ``|u_i| <= 7``, single integrator) and a planar
double integrator (state ``(px, py, vx, vy)``, input the acceleration, box
``|a_i| <= 2``; relative degree 2: keep the outside of the disc
``OBSTACLE`` as a high-order CBF row on ``psi1 = dh/dt + lam1 h``, reach the
disc ``GOAL`` by ``t = 12`` as a PT-CLF row on its predicted set
``h(x + f(x)/lam1) + m``; ``lam1 = lam2 = 1``). Scenarios 1 and 2 and the
double integrator evaluate states from the whole run on the last phase's
QP; scenario 3 evaluates the states of its phase window ``[2, 4)`` (the run
from ``C1`` through ``C2`` to ``C3``) on that phase's QP.

Three variants of scenario 2 (issue 13) time the QP with a reference input,
``min 1/2 |v - v_ref|^2`` (raw daqp then gets the step's own linear cost,
``Controller.qp_cost``): ``objective = "deep"``; a nominal policy (a
proportional law, a Python callable); and ``objective = "deep"`` with the
inter-sample margin for ``dt = 0.01``.

``--profile`` additionally runs ``cProfile`` over the scenario-3 and the
double-integrator steps and prints where the time goes (and the generated
row code of the double integrator's phase).

Only ratios measured in this one run are meaningful (shared, noisy
machine). Run: ``python benchmarks/bench_step.py [--states N] [--profile]``.
"""

from __future__ import annotations

import argparse
import statistics
import time
from typing import NamedTuple

import daqp
import numpy as np

from stlqp.control.controller import Controller
from stlqp.control.objective import ExpressionPolicy
from stlqp.control.options import ControllerOptions
from stlqp.control.qp import InputPolytope
from stlqp.data.phases import KeepTask, Phase, ReachTask, reach_and_stay
from stlqp.logic.schedule import build_schedule
from stlqp.models.dynamics import ControlAffine, paper_scenario1, single_integrator
from stlqp.paper import SCENARIO3_FORMULA, SCENARIO3_STARTS, scenario3_sets
from stlqp.sets.base import Complement
from stlqp.sets.composed import OnCoordinates
from stlqp.sets.smooth import Ball, Ellipse
from stlqp.sim.simulate import simulate

#: The double-integrator problem (also used by ``bench_peers.py``): a disc to avoid and a disc to reach, on (px, py).
OBSTACLE = Ball([2.0, 2.2], 0.8)
GOAL = Ball([4.0, 4.0], 0.6)
DI_START = (0.0, 0.0, 0.0, 0.0)
DI_DEADLINE = 12.0
DI_U_MAX = 2.0
DI_NAME = "double integrator (HOCBF keep + predicted reach, box)"


class Problem(NamedTuple):
    """One benchmark problem: states come from ``simulate(controller, system, x0, t_final, dt)``
    restricted to ``window``, and are all evaluated on the QP of phase ``phase``."""

    name: str
    controller: Controller
    system: object
    x0: tuple
    t_final: float
    dt: float
    phase: int
    window: tuple[float, float]


def double_integrator() -> ControlAffine:
    """Planar double integrator ``p' = v``, ``v' = a``: state ``(px, py, vx, vy)``, input ``(ax, ay)`` (linear)."""
    A = np.zeros((4, 4))
    A[0, 2] = A[1, 3] = 1.0
    B = np.zeros((4, 2))
    B[2, 0] = B[3, 1] = 1.0

    def f(x):
        return x @ A.T

    def g(x):
        return B if x.ndim == 1 else np.broadcast_to(B, x.shape[:-1] + (4, 2))

    return ControlAffine(f, g, 4, 2, name="double_integrator(2)", vectorized=True, linear=(A, B))


def di_controller(keep_only: bool = False, options: ControllerOptions | None = None) -> Controller:
    """The double integrator's controller: one phase ``[0, 20)``, keep the outside of ``OBSTACLE`` (a high-order
    CBF row) and, unless ``keep_only``, reach ``GOAL`` by ``DI_DEADLINE`` (a PT-CLF row on the predicted set)."""
    free = Complement(OnCoordinates(OBSTACLE, (0, 1), 4))
    goal = OnCoordinates(GOAL, (0, 1), 4)
    reach = () if keep_only else (ReachTask(goal, DI_DEADLINE, "goal"),)
    phases = [Phase(0.0, 20.0, (KeepTask(free, "free"),), reach)]
    box = InputPolytope.box([-DI_U_MAX, -DI_U_MAX], [DI_U_MAX, DI_U_MAX])
    return Controller(double_integrator(), phases, box, options or ControllerOptions())


def problems():
    s1 = paper_scenario1()
    c1 = Controller(s1, reach_and_stay(Ball([0, 0], 0.95), 10.0, safe=Ellipse([0, 0], [9, 0.9])))
    yield Problem("scenario 1 (1 input, keep + reach)", c1, s1, (8.5, -0.1), 2.0, 1e-2, 0, (0.0, 2.0))
    s2 = single_integrator(2)
    S1, S2 = Ball([10, 5], 10), Ball([10, 0], 5)
    phases = [
        Phase(0.0, 5.0, (), (ReachTask(S1.tightened(0.05), 5.0, "S1"),)),
        Phase(5.0, 15.0, (KeepTask(S1.tightened(0.025), "S1"),), (ReachTask(S2.tightened(0.05), 15.0, "S2"),)),
    ]
    c2 = Controller(s2, phases, InputPolytope.box([-7, -7], [7, 7]))
    yield Problem("scenario 2 (box |u_i| <= 7, keep + reach + slack)", c2, s2, (-5.0, -5.0), 15.0, 1e-2, 1, (0.0, 15.0))
    # scenario 3, phase [2, 4): keep the smooth inner approximation of Ss, reach C3 (smoothed, tightened)
    options = ControllerOptions()
    schedule = build_schedule(SCENARIO3_FORMULA, scenario3_sets(), options)
    c3 = Controller(s2, schedule.phases, InputPolytope.box([-7, -7], [7, 7]), options)
    k3 = next(i for i, p in enumerate(c3.phases) if p.start == 2.0 and p.end == 4.0)
    yield Problem(
        "scenario 3 (phase [2,4): smooth Ss + C3, box)", c3, s2, SCENARIO3_STARTS[0], 4.0, 1e-3, k3, (2.0, 4.0)
    )
    c4 = di_controller()
    yield Problem(DI_NAME, c4, c4.system, DI_START, 8.0, 1e-2, 0, (0.0, 8.0))
    box = InputPolytope.box([-7, -7], [7, 7])
    deep = Controller(s2, phases, box, ControllerOptions(objective="deep"))
    yield Problem("scenario 2, objective deep", deep, s2, (-5.0, -5.0), 15.0, 1e-2, 1, (0.0, 15.0))
    goal = np.array([10.0, 0.0])
    nominal = Controller(s2, phases, box, ControllerOptions(), nominal=lambda t, x: 0.5 * (goal - x))
    yield Problem("scenario 2, nominal 0.5 (c2 - x), NumPy callable", nominal, s2, (-5.0, -5.0), 15.0, 1e-2, 1, (0, 15))
    policy = ExpressionPolicy(("0.5*(10 - x)", "0.5*(0 - y)"), ("x", "y"))
    nominal = Controller(s2, phases, box, ControllerOptions(), nominal=policy)
    yield Problem("scenario 2, the same nominal, spec expressions", nominal, s2, (-5.0, -5.0), 15.0, 1e-2, 1, (0, 15))
    sampled = Controller(s2, phases, box, ControllerOptions(objective="deep", sample_period=1e-2))
    yield Problem("scenario 2, deep + inter-sample margin", sampled, s2, (-5.0, -5.0), 15.0, 1e-2, 1, (0.0, 15.0))


def cvxpy_problem(controller: Controller, phase_index: int):
    import cvxpy as cp

    plan = controller.plan(phase_index)
    layout = plan.layout
    n_rows = layout.A.shape[0]
    z = cp.Variable(layout.n_var)
    A = cp.Parameter((n_rows, layout.n_var))
    b = cp.Parameter(n_rows)
    c = cp.Parameter(layout.n_var)
    nv = layout.n_var
    lo, up = layout.blower[:nv], layout.bupper[:nv]
    cons = [A @ z <= b]
    for i in range(nv):
        if lo[i] > -1e29:
            cons.append(z[i] >= lo[i])
        if up[i] < 1e29:
            cons.append(z[i] <= up[i])
    cost = 0.5 * cp.quad_form(z, layout.H) + c @ z
    return cp.Problem(cp.Minimize(cost), cons), z, A, b, c


def time_call(fn, repeats: int = 3) -> float:
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


def profile_steps(name: str, controller: Controller, t: float, states: np.ndarray, rounds: int = 20) -> None:
    """cProfile of ``controller.step(t, x)`` over ``states`` (``rounds`` passes), top functions by own time."""
    import cProfile
    import pstats

    prof = cProfile.Profile()
    prof.enable()
    for _ in range(rounds):
        for x in states:
            controller.step(t, x)
    prof.disable()
    print(f"\ncProfile of Controller.step on the {name} states ({rounds} x {len(states)} calls), by own time:")
    pstats.Stats(prof).strip_dirs().sort_stats("tottime").print_stats(18)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--states", type=int, default=400, help="states per problem (default 400)")
    parser.add_argument("--cvxpy-states", type=int, default=60, help="states solved with CVXPY (slow)")
    parser.add_argument(
        "--profile", action="store_true", help="cProfile the scenario-3 and double-integrator steps afterwards"
    )
    args = parser.parse_args()
    print(f"{'problem':<54} {'stlqp step':>11} {'raw daqp':>9} {'cvxpy':>9}  {'step/daqp':>9} {'cvxpy/step':>10}")
    profile_input = []
    for name, controller, system, x0, t_final, dt, k_phase, (w0, w1) in problems():
        traj = simulate(controller, system, x0, t_final, dt=dt)
        inside = np.flatnonzero((traj.t >= w0) & (traj.t < w1))
        idx = inside[np.linspace(0, inside.size - 1, args.states).astype(int)]
        states = traj.x[idx]
        step_us, raw_us, cvx_us = [], [], []
        prob, z, A_par, b_par, c_par = cvxpy_problem(controller, k_phase)
        t = controller.phases[k_phase].start  # every state on phase k_phase's QP
        if name.startswith("scenario 3") or name == DI_NAME:
            profile_input.append((name.split(" (")[0], controller, t, states))
        for j, x in enumerate(states):
            step_us.append(time_call(lambda: controller.step(t, x)) * 1e6)
            cost = controller.qp_cost(t, x)  # the step's own linear cost (-v_ref on v with a reference input)
            k, layout, A, bupper = controller.assemble(t, x)
            A, bupper = A.copy(), bupper.copy()
            H, blower, sense = layout.H, layout.blower, layout.sense
            settings = dict(layout.settings)  # the same solver settings as the step uses
            raw_us.append(time_call(lambda: daqp.solve(H, cost, A, bupper, blower, sense, **settings)) * 1e6)
            if j < args.cvxpy_states and controller.step(t, x)[1].status != "fallback":
                A_par.value = A
                b_par.value = bupper[layout.n_var :]
                c_par.value = cost
                cvx_us.append(time_call(lambda: prob.solve(), repeats=1) * 1e6)
                if prob.status != "optimal":  # CVXPY's default solver stopped short ("optimal_inaccurate")
                    continue
                u_ref = z.value[: layout.input_dim]
                u = controller.step(t, x)[0]
                assert np.abs(u - u_ref).max() < 1e-4 * max(1.0, np.abs(u).max()), (u, u_ref)
        s, r, c = (statistics.median(v) for v in (step_us, raw_us, cvx_us))
        print(f"{name:<54} {s:>9.1f}us {r:>7.1f}us {c:>7.0f}us  {s / r:>9.2f} {c / s:>10.0f}")
    from importlib.metadata import version

    print(
        f"(medians of the best of 3 per state; cvxpy {version('cvxpy')} "
        f"with its default solver, daqp {version('daqp')}, numpy {np.__version__})"
    )
    if args.profile:
        for item in profile_input:
            profile_steps(*item)
        di = profile_input[-1][1]
        source = di.plan(0).fast_assemble.source
        print(f"generated row code of the double integrator's phase ({len(source.splitlines())} lines):")
        print(source)


if __name__ == "__main__":
    main()
