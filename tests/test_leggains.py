"""Per-leg CBF gains of single-integrator bridge chains (stlqp.plan.bridging, leg_gain_cap).

Issue 12's case: a chain around a wall (a detour of about 11 m) with speed 4 was refused in a 5 s window,
its leg-time bound asking for 9.1 s, because the held ball's CBF row ``dh/dt <= -h`` slows every exit.
With each leg's gain ``speed / (overlap - margin / 2)`` (capped at ``0.5 / dt``) the row allows the
speed up to the witness, the bound equals the legs' travel time, the chain is certified in 5 s and the
closed loop meets every deadline; the phase's gain reaches the controller's rows.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from stlqp.control.controller import Controller
from stlqp.control.options import ControllerOptions
from stlqp.data.phases import KeepTask, Phase, ReachTask
from stlqp.pipeline import leg_gain_cap
from stlqp.plan.bridging import BridgeError, plan_bridge
from stlqp.sets.smooth import Ball
from stlqp.sets.smoothing import smooth_inner
from stlqp.sim.simulate import simulate
from test_bridging import MARGIN, assert_bridged_run_meets_the_chain, box_inputs, single_integrator, wall

START = np.array([-4.0, 0.2])
TARGET = Ball([4.0, 0.0], 0.5)
DT = 0.01


def test_the_issue_chain_was_refused_at_gain_one_and_is_certified_with_leg_gains():
    safe = wall()
    with pytest.raises(BridgeError, match="too short by"):
        plan_bridge(START, TARGET, safe, window=(0.0, 5.0), input_limits=box_inputs(4.0), margin=MARGIN)
    bridge = plan_bridge(
        START,
        TARGET,
        safe,
        window=(0.0, 5.0),
        input_limits=box_inputs(4.0),
        margin=MARGIN,
        leg_gain_cap=leg_gain_cap(DT),
    )
    travel = np.asarray(bridge.leg_lengths) / bridge.speed
    assert bridge.certified_time and bridge.length > 10.0
    assert bridge.minimal_time <= 1.05 * travel.sum()  # was 2.56 times it at gain 1
    assert len(bridge.leg_gains) == len(bridge.sets) - 1 and max(bridge.leg_gains) <= leg_gain_cap(DT)
    phases = bridge.phases(keep=(KeepTask(smooth_inner(safe).smooth.tightened(MARGIN / 2), "safe"),))
    assert [p.cbf_gain for p in phases] == list(bridge.leg_gains)
    system = single_integrator(2)
    controller = Controller(system, phases, box_inputs(4.0), ControllerOptions())
    traj = simulate(controller, system, START, 5.0, DT)
    assert_bridged_run_meets_the_chain(bridge, safe, TARGET, traj)
    assert not any(step.status == "fallback" for step in traj.steps)


@pytest.mark.parametrize("cap", [1e6, 20.0])
def test_leg_gains_make_the_bound_the_travel_time_unless_the_cap_binds(cap):
    bridge = plan_bridge(
        START, TARGET, wall(), window=(0.0, 100.0), input_limits=box_inputs(4.0), margin=MARGIN, leg_gain_cap=cap
    )
    travel = np.asarray(bridge.leg_lengths) / bridge.speed
    need = [4.0 / (ov - MARGIN / 2) for ov in bridge.overlaps]
    for gain, want, time, free in zip(bridge.leg_gains, need, bridge.leg_times, travel):
        assert gain == pytest.approx(min(cap, max(1.0, want)))
        if gain >= want:  # the held ball's row allows the speed all the way: exactly the travel time
            assert time == pytest.approx(free, rel=1e-9)
        else:
            assert time > free
    with pytest.raises(BridgeError, match="leg_gain_cap"):
        plan_bridge(START, TARGET, wall(), window=(0.0, 100.0), input_limits=box_inputs(4.0), leg_gain_cap=-1.0)


def test_a_phase_gain_replaces_the_controllers_in_its_rows():
    system = single_integrator(2)
    keep = (KeepTask(Ball([0.0, 0.0], 2.0), "ball"),)
    reach = (ReachTask(Ball([1.0, 0.0], 0.3), 5.0, "goal"),)
    x = np.array([0.5, 0.2])
    h = float(Ball([0.0, 0.0], 2.0).value(x))
    bounds = {}
    for gain in (None, 7.0):
        controller = Controller(system, [Phase(0.0, 5.0, keep, reach, gain)], box_inputs(4.0), ControllerOptions())
        _, layout, _, upper = controller.assemble(0.0, x)
        bounds[gain] = float(upper[layout.n_var])  # the keep row: L_g h v <= -lam h (L_f h = 0)
    assert bounds[None] == pytest.approx(-1.0 * h) and bounds[7.0] == pytest.approx(-7.0 * h)
    assert math.isclose(leg_gain_cap(0.01), 50.0)


def test_the_spec_key_turns_leg_gains_on_and_a_bad_value_is_one_line(tmp_path, capsys):
    import dataclasses
    from pathlib import Path

    from stlqp.cli import main
    from stlqp.io.spec import load_spec
    from stlqp.pipeline import build, plan_runs

    wall_spec = Path(__file__).resolve().parents[1] / "examples" / "wall.toml"
    problem = load_spec(wall_spec)
    assert problem.leg_gains  # on by default: chains whose leg-time bounds are their travel times
    off = tmp_path / "off.toml"
    off.write_text(wall_spec.read_text().replace("[controller]", "[controller]\nleg_gains = false"))
    assert not load_spec(off).leg_gains
    _, schedule = build(problem)
    (plain,) = plan_runs(dataclasses.replace(problem, leg_gains=False), schedule, problem.x0[:1])
    (fast,) = plan_runs(problem, schedule, problem.x0[:1])
    assert all(not b.leg_gains for _, b in plain.bridges) and all(b.leg_gains for _, b in fast.bridges)
    for (_, slow), (_, quick) in zip(plain.bridges, fast.bridges):
        travel = sum(quick.leg_lengths) / quick.speed
        assert quick.minimal_time <= 1.35 * travel < slow.minimal_time
    bad = tmp_path / "bad.toml"
    bad.write_text(wall_spec.read_text().replace("[controller]", "[controller]\nleg_gains = 3"))
    assert main(["check", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "controller.leg_gains" in err[0]


def test_by_default_the_tutorial_start_in_front_of_the_table_gets_a_certified_chain():
    """docs/tutorial.md, step 4: from (1, 3) the gain-1 bound (13.8 s) missed the 12 s window, the run was
    planned straight and stalled; with the default per-leg gains the chain's bound is its travel time."""
    import dataclasses
    import tomllib

    from stlqp.io.spec import parse_spec
    from stlqp.pipeline import build, plan_runs
    from test_recovery import SPEC

    problem = parse_spec(tomllib.loads(SPEC.replace("BRIDGING", "auto").replace("-0.5, 1]", "-1, 1]")), "t.toml")
    assert problem.leg_gains
    _, schedule = build(problem)
    (on,) = plan_runs(problem, schedule, [(1.0, 3.0)])
    (off,) = plan_runs(dataclasses.replace(problem, leg_gains=False), schedule, [(1.0, 3.0)])
    assert not off.bridges and "too short" in off.note
    ((_, bridge),) = on.bridges
    travel = sum(bridge.leg_lengths) / bridge.speed
    assert bridge.certified_time and bridge.minimal_time == pytest.approx(travel, rel=0.02) and travel < 12.0
