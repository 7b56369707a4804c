"""The closed loops of many initial states, each on the faster of the two paths.

A spec's runs differ only in their initial state and, with bridging, in their
phases. Runs that share their phases can share one controller and be stepped
together by [`simulate_batch`][stlqp.sim.batch.simulate_batch] (one batched QP solve per control
instant for all of them); the others are simulated one by one by
[`simulate`][stlqp.sim.simulate.simulate]. Both give the same trajectories to rounding
(``tests/test_batch.py``), so the choice only changes the speed: the batch
path's cost per control instant is nearly independent of the number of
states and larger than one single step, so it pays from some tens of states
on (`BATCH_MIN_STATES`, measured by ``benchmarks/bench_cli.py``), and only
when the batched solver applies to the formulation (a strictly convex QP;
the paper's formulation has a singular Hessian and would go through the
single path state by state anyway). The rule depends on the runs' phases and
their number only, never on a measured time, so a spec gives the same result
on every machine.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from stlqp.control.controller import Controller, RowOrders
from stlqp.control.options import ControllerOptions
from stlqp.control.qp import InputPolytope
from stlqp.data.phases import Phase
from stlqp.data.runs import Trajectory
from stlqp.models.disturbance import Disturbance
from stlqp.models.dynamics import ControlAffine
from stlqp.sim.batch import simulate_batch
from stlqp.sim.disturbed import simulate_disturbed

__all__ = ["BATCH_MIN_STATES", "simulate_runs", "batch_applies"]

#: Fewest runs with the same phases that are stepped together on the batch path.
BATCH_MIN_STATES = 32


def batch_applies(controller: Controller) -> bool:
    """Every phase's QP is one the batched solver answers itself (a strictly convex formulation)."""
    return all(controller.plan(k).rows.formulation.strictly_convex for k in range(len(controller.phases)))


def simulate_runs(
    system: ControlAffine,
    phases: Sequence[Sequence[Phase]],
    initial_states: Sequence[Sequence[float]],
    t_final: float,
    dt: float,
    *,
    input_limits: InputPolytope | None = None,
    options: ControllerOptions | None = None,
    substeps: int = 4,
    batch_min_states: int = BATCH_MIN_STATES,
    progress: Callable[[int, int], None] | None = None,
    disturbance: Disturbance | None = None,
    orders: RowOrders | None = None,
) -> list[Trajectory]:
    """The closed loop from each initial state, with the phases given for it.

    Parameters
    ----------
    system : ControlAffine
        The plant (and the controller's model).
    phases : sequence of sequence of Phase
        The phases of each run (``phases[i]`` for ``initial_states[i]``).
    initial_states : sequence of sequence of float
    t_final, dt : float
        End time and control period.
    input_limits : InputPolytope, optional
    options : ControllerOptions, optional
    substeps : int
        Integration steps per control period.
    batch_min_states : int
        Runs sharing their phases are stepped together when there are at
        least this many (``math.inf``-like large values: never).
    progress : callable, optional
        ``progress(done, total)`` in runs: after each single run, and during
        a batch as the share of its control instants done times its size.
    disturbance : Disturbance, optional
        The plant is ``x' = f + g u + w`` ([`stlqp.sim.disturbed`][stlqp.sim.disturbed]).
    orders : RowOrders, optional
        Relative degrees known for ``system`` (another controller's ``row_orders``).

    Returns
    -------
    list of Trajectory
        One per initial state, in order; each from a controller of its own
        phases (a fresh one per single run, one per batch).
    """
    total = len(initial_states)
    if len(phases) != total:
        raise ValueError(f"{len(phases)} phase sequences for {total} initial states")
    groups: dict[tuple[Phase, ...], list[int]] = {}
    for i, run_phases in enumerate(phases):
        groups.setdefault(tuple(run_phases), []).append(i)
    out: list[Trajectory | None] = [None] * total
    done = 0

    def controller_of(run_phases: tuple[Phase, ...]) -> Controller:
        return Controller(system, run_phases, input_limits, options, orders=orders)

    for run_phases, members in groups.items():
        controller = controller_of(run_phases)
        if len(members) >= batch_min_states and batch_applies(controller):
            offset = done

            def batch_progress(k: int, n_steps: int, size: int = len(members), offset: int = offset) -> None:
                if progress is not None:
                    progress(offset + size * k // max(n_steps, 1), total)

            X0 = np.array([initial_states[i] for i in members], dtype=float)
            trajectories = simulate_batch(
                controller, system, X0, t_final, dt, substeps=substeps, progress=batch_progress, disturbance=disturbance
            )
            for i, trajectory in zip(members, trajectories):
                out[i] = trajectory
            done += len(members)
            continue
        for j, i in enumerate(members):
            run_controller = controller if j == 0 else controller_of(run_phases)
            out[i] = simulate_disturbed(
                run_controller, system, disturbance, initial_states[i], t_final, dt, substeps=substeps
            )
            done += 1
            if progress is not None:
                progress(done, total)
    return [trajectory for trajectory in out if trajectory is not None]
