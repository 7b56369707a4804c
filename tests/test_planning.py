"""Automatic bridging: blocked reach phases get a chain, clear ones are left alone."""

from stlqp.control.controller import Controller
from stlqp.control.options import ControllerOptions
from stlqp.control.qp import InputPolytope
from stlqp.logic.schedule import build_schedule
from stlqp.logic.verify import verify_run
from stlqp.models.dynamics import single_integrator
from stlqp.paper import SCENARIO3_FORMULA, scenario3_sets
from stlqp.plan.planning import plan_phases, segment_clearance
from stlqp.sets.base import Complement
from stlqp.sets.nonsmooth import Box, Intersection
from stlqp.sets.smooth import Ball
from stlqp.sim.simulate import simulate

LIMITS = InputPolytope.box([-5, -5], [5, 5])


def wall_problem():
    sets = {
        "safe": Intersection((Box([-5, -5], [5, 5]), Complement(Box([-0.5, -3], [0.5, 3])))),
        "T": Ball([4.0, 0.0], 0.5),
        "A": Ball([-4.0, 3.5], 0.6),
    }
    return sets, "G[0,16] safe & F[0,8] T & F[8,16] A"


def test_segment_clearance_closed_form():
    outside_disk = Complement(Ball([0.0, 0.0], 1.0))
    assert abs(segment_clearance(outside_disk, [-3, 2], [3, 2]) - 1.0) < 1e-3  # nearest at (0, 2)
    assert segment_clearance(outside_disk, [-3, 0], [3, 0]) < 0


def test_wall_blocks_the_direct_controller_and_bridging_satisfies():
    sets, formula = wall_problem()
    options = ControllerOptions(cbf_gain=3.0)
    schedule = build_schedule(formula, sets, options)
    system = single_integrator(2)
    x0 = (-4.0, 0.0)
    plan = plan_phases(schedule, x0, LIMITS, options)
    assert [k for k, _ in plan.bridges] == [0, 1]  # both legs cross the wall
    for bridge_index, bridge in plan.bridges:
        assert bridge.deadlines[-1] == schedule.phases[bridge_index].end
    direct = simulate(Controller(system, schedule.phases, LIMITS, options), system, x0, 16.0, 1e-2)
    bridged = simulate(Controller(system, plan.phases, LIMITS, options), system, x0, 16.0, 1e-2)
    r_direct = verify_run(formula, sets, direct, LIMITS)
    r_bridged = verify_run(formula, sets, bridged, LIMITS)
    assert not r_direct.satisfied  # stalls against the wall
    assert r_bridged.satisfied and r_bridged.robustness > 0.02
    assert r_bridged.conjuncts[0].robustness > 0  # never left the exact safe set
    assert r_bridged.max_input <= 5 + 1e-9


def test_clear_ways_are_not_bridged():
    # scenario 3: every leg from C_i to C_{i+1} runs along a side of the square, clear of the disk
    sets = scenario3_sets()
    schedule = build_schedule(SCENARIO3_FORMULA, sets, ControllerOptions())
    plan = plan_phases(schedule, (-1.5, 1.5), InputPolytope.box([-7, -7], [7, 7]), ControllerOptions())
    assert plan.bridges == ()
    assert plan.phases == schedule.phases
    assert "no bridging needed" in plan.describe()


def test_spec_with_a_wall_is_bridged_end_to_end(tmp_path):
    """examples/wall.toml, through the command line: satisfied, chains in report.json."""
    import json
    from pathlib import Path

    from stlqp.cli import main

    spec = Path(__file__).resolve().parents[1] / "examples" / "wall.toml"
    code = main(["run", str(spec), "--out", str(tmp_path), "--dt", "0.01", "--no-plot", "--x0", "-4,0"])
    report = json.loads((tmp_path / "report.json").read_text())
    assert code == 0 and report["satisfied"]
    run = report["runs"][0]
    assert [b["replaces_phase"] for b in run["bridges"]] == [0, 1]
    assert all(len(b["sets"]) >= 3 for b in run["bridges"])
    off = tmp_path / "off.toml"
    off.write_text(spec.read_text().replace("cbf_gain = 3.0", 'cbf_gain = 3.0\nbridging = "off"'))
    assert main(["run", str(off), "--out", str(tmp_path / "off"), "--dt", "0.01", "--no-plot", "--x0", "-4,0"]) == 1


def test_a_phase_whose_chain_fails_keeps_its_direct_schedule_and_the_others_their_chains():
    """Per-phase fallback: from (1, 3) the chain around the table to the charger fits [0, 20]; the chain
    back home does not fit [20, 30] (its leg-time bound is 13.8 s). Before, that one leg dropped both."""
    import pytest

    from stlqp.plan.bridging import BridgeError
    from stlqp.sets.nonsmooth import Box as _Box

    sets = {
        "room": _Box([0.0, 0.0], [10.0, 6.0]),
        "floor": Complement(Ball([5.0, 3.0], 1.2)),
        "home": Ball([1.0, 3.0], 0.5),
        "charger": Ball([9.0, 3.0], 0.5),
    }
    options = ControllerOptions()
    schedule = build_schedule(
        "G[0,30] room & G[0,30] floor & F[0,20] charger & F[20,30] home",
        sets,
        options,
        margin=0.05,
        check=False,
    )
    limits = InputPolytope.box([-1, -1], [1, 1])
    plan = plan_phases(schedule, [1.0, 3.0], limits, options, system=single_integrator(2))
    assert [k for k, _ in plan.bridges] == [0]
    assert plan.note.startswith("phase 1: the window [20, 30] (10 s) is too short by")
    assert plan.blocked and "they keep their direct schedule" in plan.describe()
    direct = [p for p in plan.phases if p.start >= 20.0]
    assert [(p.start, p.end, [t.label for t in p.reach]) for p in direct] == [(20.0, 30.0, ["home"])]
    with pytest.raises(BridgeError, match="too short"):
        plan_phases(schedule, [1.0, 3.0], limits, options, system=single_integrator(2), per_phase=False)
