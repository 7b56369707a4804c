"""Out of a stall: a retreat, then a bridge chain from the stall state (``stlqp.plan.recovery``)."""

from __future__ import annotations

import json
import tomllib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stlqp.cli import main
from stlqp.control.options import ControllerOptions
from stlqp.control.qp import InputPolytope
from stlqp.data.phases import KeepTask, Phase, ReachTask
from stlqp.io.spec import parse_spec
from stlqp.logic.diagnosis import STALL_TIME, diagnose
from stlqp.models.dynamics import ControlAffine, single_integrator
from stlqp.pipeline import run
from stlqp.plan.recovery import RETREAT_DEPTH, recovery_phases
from stlqp.sets.base import Complement
from stlqp.sets.smooth import Ball

# the tutorial's robot that backs up at half speed (docs/tutorial.md, step 4): from (1, 3) the straight way
# to the charger runs through the table's centre, and no certified chain fits the window from there (a
# chain counts on the speed of every direction, 0.5 m/s), so the run is planned straight and stalls
SPEC = """
name = "To the charger around the table"
[system]
model = "single_integrator"
state = ["x", "y"]
input = ["vx", "vy"]
[input_limits]
box = [[-0.5, 1], [-1, 1]]
[sets.room]
box = { lower = [0, 0], upper = [10, 6] }
[sets.table]
ball = { center = [5, 3], radius = 1.2 }
[sets.floor]
outside = "table"
[sets.charger]
ball = { center = [9, 3], radius = 0.5 }
[spec]
formula = "G[0,12] (room & floor) & F[0,12] charger"
[controller]
dt = 0.01
objective = "margin"
bridging = "BRIDGING"
[simulation]
t_final = 12.0
x0 = [[1, 3]]
"""


def _problem(bridging: str = "auto"):
    return parse_spec(tomllib.loads(SPEC.replace("BRIDGING", bridging)), "table.toml")


def test_a_stall_is_answered_by_a_plan_from_the_stall_state():
    problem = _problem()
    ((stuck, stuck_report),) = run(problem, rechoice=False)
    assert not stuck_report.satisfied  # the deadlock in front of the table
    stalled_from = diagnose(stuck, stuck_report).stalled_from
    assert stalled_from is not None
    ((traj, report),) = run(problem)
    assert report.satisfied and report.robustness > 0.0
    switch = traj.switch
    assert switch is not None and switch.recovery.startswith("recovered by a bridge of")
    assert switch.time == pytest.approx(stalled_from + STALL_TIME)  # known STALL_TIME (0.1 s) after it began
    assert switch.from_formula == switch.to_formula  # the same candidate, a new plan
    # the recovery's sets lie in what the phase keeps, and the run never left it (the verifier says so
    # on the exact sets; the dense trajectory checked here on the table and the room too)
    table = problem.sets["table"]
    assert float(np.min(table.value(traj.x))) > 0.0
    assert np.all((traj.x >= 0.0) & (traj.x[:, :1] <= 10.0) & (traj.x[:, 1:] <= 6.0))
    labels = [t.label for p in switch.phases if p.start >= switch.time for t in p.reach]
    assert labels[0] == "charger-recovery-retreat" and labels[-1] == "charger-recovery-target"
    before = [p for p in switch.phases if p.start < switch.time]
    assert before and all(p.end <= switch.time for p in before)  # the old plan up to the switch


def test_no_recovery_without_bridging_or_without_a_stall():
    ((traj, report),) = run(_problem("off"))
    assert not report.satisfied and traj.switch is None  # bridging off: no chain, not even out of a stall
    problem = _problem()
    ((traj, report),) = run(problem, x0s=[[1, 1]])  # a start off the line: it slides around the table
    assert report.satisfied and traj.switch is None
    full = parse_spec(tomllib.loads(SPEC.replace("BRIDGING", "auto").replace("-0.5, 1]", "-1, 1]")), "t.toml")
    ((traj, report),) = run(full, x0s=[[1, 3]])  # full speed backwards: a certified chain, planned before
    assert report.satisfied and traj.switch is None


def test_the_command_line_reports_the_recovery(tmp_path, capsys):
    spec = tmp_path / "table.toml"
    spec.write_text(SPEC.replace("BRIDGING", "auto"))
    code = main(["run", str(spec), "--out", str(tmp_path / "out"), "--no-plot"])
    out = capsys.readouterr().out
    assert code == 0
    assert "run 0: at t = 4.17 (stalled from t = 4.07): recovered by a bridge of" in out
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    switch = report["runs"][0]["branch_switch"]
    assert switch["recovery"].startswith("recovered by a bridge of") and switch["reason"] == "stalled from t = 4.07"


DISC = Ball([0.0, 0.0], 1.0)
LIMITS = InputPolytope.box([-1.0, -1.0], [1.0, 1.0])
OPTIONS = ControllerOptions()


@settings(max_examples=40, deadline=None)
@given(st.floats(0.0, 2 * np.pi), st.floats(0.05, 0.2), st.floats(3.0, 6.0))
def test_the_retreat_leaves_the_barrier_into_a_set_inside_what_is_kept(angle, depth, distance):
    """A state stalled ``depth`` outside a disc on the line to a goal behind it (random direction)."""
    away = np.array([np.cos(angle), np.sin(angle)])
    x_stall = (1.0 + depth) * away
    goal = Ball(-distance * away, 0.5)
    free = Complement(DISC)
    phases = (Phase(0.0, 20.0, (KeepTask(free, "free"),), (ReachTask(goal, 20.0, "goal"),)),)
    found = recovery_phases(
        phases, 2.0, x_stall, system=single_integrator(2), input_limits=LIMITS, options=OPTIONS, margin=0.05
    )
    assert not isinstance(found, str), found
    retreat = found.retreat
    # deep enough for a chain's first ball, and all of it outside the disc (h of the outside is distance-like)
    assert -float(free.value(retreat.center)) >= 0.1 + RETREAT_DEPTH * 0.05 - 1e-12
    directions = np.array([[np.cos(a), np.sin(a)] for a in np.linspace(0, 2 * np.pi, 64)])
    assert np.all(free.value(retreat.center + retreat.radius * directions) <= 1e-12)
    # it lies away from the barrier: the disc's centre is farther from it than from the stall state
    assert np.linalg.norm(retreat.center) > np.linalg.norm(x_stall)
    first = found.phases[0]
    assert first.start == 2.0 and first.reach[0].label == "goal-recovery-retreat"
    assert found.phases[-1].end == 20.0 and found.phases[-1].reach[0].label == "goal-recovery-target"
    assert all(a.end == b.start for a, b in zip(found.phases, found.phases[1:]))


def test_a_recovery_is_refused_where_it_does_not_apply():
    free = Complement(DISC)
    phases = (Phase(0.0, 20.0, (KeepTask(free, "free"),), (ReachTask(Ball([-4, 0], 0.5), 20.0, "goal"),)),)
    x = np.array([1.1, 0.0])
    damped = ControlAffine(lambda x: -x, lambda x: np.eye(2), 2, 2, linear=(-np.eye(2), np.eye(2)))  # x' = -x + u
    said = recovery_phases(phases, 2.0, x, system=damped, input_limits=LIMITS, options=OPTIONS, margin=0.05)
    assert said == "a recovery bridge is planned for x' = u, a double integrator's positions and a look-ahead point"
    said = recovery_phases(
        phases, 25.0, x, system=single_integrator(2), input_limits=LIMITS, options=OPTIONS, margin=0.05
    )
    assert said == "no phase is running"


LATE = """
name = "Ten metres in two seconds"
[system]
model = "single_integrator"
state = ["x", "y"]
input = ["ux", "uy"]
[input_limits]
box = [[-1, 1], [-1, 1]]
[sets.arena]
box = { lower = [-2, -3], upper = [12, 3] }
[sets.goal]
ball = { center = [10, 0], radius = 0.4 }
[spec]
formula = "G[0,15] arena & F[0,2] goal"
[controller]
dt = 0.01
[simulation]
t_final = 15.0
x0 = [[0, 0]]
"""


def test_after_a_missed_deadline_the_reach_row_keeps_running_and_the_report_says_when():
    """The issue's mission: 9.6 from the goal at speed 1.41 takes at least 6.8 s, the window has 2 s.
    Before, the row ended at t = 2 and the report said 'never reached'."""
    problem = parse_spec(tomllib.loads(LATE), "late.toml")
    ((before, before_report),) = run(problem, rechoice=False)
    assert before_report.reach_times["goal by 2"] == np.inf
    ((traj, report),) = run(problem)
    assert not report.satisfied  # the formula stays violated: the deadline was missed
    reached = report.reach_times["goal by 2"]
    assert 6.79 <= reached < 15.0  # no sooner than the certified lower bound, and within the run
    assert problem.sets["goal"].value(traj.x[np.searchsorted(traj.t, reached)]) <= 0.0
    assert traj.switch is not None and traj.switch.time == pytest.approx(2.0)
    assert "keeps running after the deadline" in traj.switch.recovery
    assert f"'goal by 2' reached {reached - 2.0:.3g} s late" in diagnose(traj, report).describe()
    assert float(np.max(problem.sets["arena"].value(traj.x))) <= 0.0  # its keep rows still hold
