"""Online re-choice: a run whose planned candidate fails continues on another one that can still be met."""

from __future__ import annotations

import json
import tomllib

import numpy as np
import pytest

from stlqp.cli import main
from stlqp.io.spec import parse_spec
from stlqp.logic.schedule import build_schedule
from stlqp.logic.stl_parse import parse
from stlqp.pipeline import build, run
from stlqp.plan.rechoice import residual, switch_time
from stlqp.sets.smooth import Ball

SPEC = """
name = "Either goal; the nearer one is behind a wall"
[system]
model = "single_integrator"
state = ["x", "y"]
input = ["ux", "uy"]
[input_limits]
box = [[-2, 2], [-2, 2]]
[sets.wall]
ball = { center = [2.0, 0.0], radius = 1.0 }
[sets.free]
outside = "wall"
[sets.A]
ball = { center = [3.5, 0], radius = 0.5 }
[sets.B]
ball = { center = [-1, 5.5], radius = 0.5 }
[spec]
formula = "G[0,8] free & (F[0,8] A | F[0,8] B)"
[controller]
bridging = "off"
dt = 0.01
[simulation]
t_final = 8.0
x0 = [[0.0, 0.0]]
"""


def _problem():
    return parse_spec(tomllib.loads(SPEC), "stall.toml")


def test_a_stalled_branch_is_left_for_one_that_can_still_be_met():
    problem = _problem()
    _, schedule = build(problem)
    # A is nearer, also along the way around the wall, so it is chosen; the wall between makes the
    # CLF-CBF QP stall in front of it (bridging is off)
    assert schedule.plan is not None and schedule.plan.kept.formula == "G[0,8] free & F[0,8] A"
    ((stuck, report_stuck),) = run(problem, schedule=schedule, rechoice=False)
    assert not report_stuck.satisfied and stuck.switch is None
    event = switch_time(stuck, report_stuck)
    assert event is not None and event[1].startswith("stalled from")

    ((traj, report),) = run(problem, schedule=schedule)
    assert report.satisfied and report.robustness > 0.0
    switch = traj.switch
    assert switch is not None
    assert switch.time == pytest.approx(event[0], abs=problem.dt)
    assert switch.to_formula.endswith("F[2.4,8] B")
    # the prefix is the stuck run's, and the joined run is one trajectory on one time grid
    before = traj.t < switch.time
    np.testing.assert_allclose(traj.x[before], stuck.x[: int(before.sum())])
    assert np.all(np.diff(traj.t) > 0) and len(traj.t) == len(traj.x) == len(traj.u)
    assert [p.start for p in switch.phases][0] == 0.0 and switch.phases[-1].end == pytest.approx(8.0)
    assert all(a.end == b.start for a, b in zip(switch.phases, switch.phases[1:]))


def test_the_command_line_says_so(tmp_path, capsys):
    spec = tmp_path / "stall.toml"
    spec.write_text(SPEC)
    assert main(["run", str(spec), "--out", str(tmp_path / "out")]) == 0
    assert (tmp_path / "out" / "trajectories.png").stat().st_size > 0  # the switch drawn as a star
    out = capsys.readouterr().out
    assert "run 0: switched at t = 2.4 (stalled from t = 2.3)" in out
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    entry = report["runs"][0]
    assert entry["satisfied"] and entry["branch_switch"]["to"] == "G[2.4,8] free & F[2.4,8] B"
    assert entry["branch_switch"]["from"] == report["schedule"]["plan"]["formula"]


def test_a_satisfied_run_or_a_formula_without_choice_is_left_alone():
    problem = _problem()
    ((traj, report),) = run(problem, x0s=[[-1.0, 2.0]])
    assert report.satisfied and traj.switch is None


SETS = {"A": Ball([0.0, 0.0], 1.0), "B": Ball([5.0, 0.0], 1.0)}


def test_residual_keeps_what_is_left():
    t = np.linspace(0.0, 2.0, 21)
    x = np.column_stack([np.linspace(0.0, 3.0, 21), np.zeros(21)])  # starts in A, leaves it at x = 1
    # met already: dropped; still open: from now on; a hold kept so far: clipped
    rest = residual(parse("F[0,5] A & F[0,5] B & G[3,6] B"), SETS, t, x, 2.0)
    assert str(rest) == "F[2,5] B & G[3,6] B"
    # a window over and unmet, a broken hold: nothing left to do
    assert residual(parse("F[0,1] B"), SETS, t, x, 2.0) is None
    assert residual(parse("G[0,3] A"), SETS, t, x, 2.0) is None
    assert str(residual(parse("G[0,0.5] A & F[1,4] B"), SETS, t, x, 2.0)) == "F[2,4] B"


def test_residual_of_an_until():
    t = np.linspace(0.0, 2.0, 21)
    x = np.column_stack([np.linspace(0.0, 3.0, 21), np.zeros(21)])  # starts in A, leaves it at x = 1
    near = dict(SETS, wide=Ball([0.0, 0.0], 10.0))
    # wide held all along and A met at t = 0: the until is met, dropped
    assert str(residual(parse("wide U[0,5] A & F[0,5] B"), near, t, x, 2.0)) == "F[2,5] B"
    # A held until it broke at x = 1, B not reached meanwhile: violated
    assert residual(parse("A U[0,5] B"), near, t, x, 2.0) is None
    # wide held so far, B not reached yet: from now on, wide still held up to the visit
    assert str(residual(parse("wide U[1,5] B"), near, t, x, 0.5)) == "wide U[1,5] B"
    assert str(residual(parse("wide U[0,5] B"), near, t[:5], x[:5], 0.4)) == "wide U[0.4,5] B"
    # the window over: violated
    assert residual(parse("wide U[0,1] B"), near, t, x, 2.0) is None


def test_a_deadline_that_can_no_longer_be_met_triggers_the_switch_before_the_stall():
    # A by 3 (first branch, chosen without a preference) cannot be met once the wall has held the
    # state too long: the input-aware reach-time bound exceeds the time left before the stall is known
    text = SPEC.replace("(F[0,8] A | F[0,8] B)", "(F[0,3] A | F[0,8] B)")
    problem = parse_spec(tomllib.loads(text), "miss.toml")
    schedule = build_schedule(problem.formula, problem.sets, problem.options, margin=problem.margin)
    assert schedule.plan is not None and schedule.plan.kept.formula == "G[0,8] free & F[0,3] A"
    ((traj, report),) = run(problem, schedule=schedule)
    assert report.satisfied
    switch = traj.switch
    assert switch is not None and "'A by 3' can no longer be met" in switch.reason
    assert switch.time < 2.8  # the stall of the other test is known at 2.8
    assert switch.to_formula.endswith("F[" + f"{switch.time:g}" + ",8] B")
