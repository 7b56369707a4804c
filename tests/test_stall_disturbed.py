"""A disturbed double integrator that parks at an obstacle's corner is seen to stall and is recovered.

docs/robustness.md's reach_avoid_di runs (``|a_i| <= 2``, an adversarial disturbance ``|w_i| <= 0.1``
on every state, robust rows) parked 68 of 1,000 starts near the origin at the obstacle's corner until
the deadline. Two things hid the stall from the recovery of ``stlqp.plan.recovery``:

* the diagnosis' speed was that of the whole state: the velocity of a double integrator pressed against
  the corner flips by ``a dt`` at every step (a "speed" of about ``|a| = 2`` in state units per second)
  while its position does not move; the speed is now that of the coordinates the reach targets depend
  on (``progress_coordinates``);
* a disturbed run was never continued (the continuation was simulated undisturbed); it is now
  continued on the same disturbed plant.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest

from stlqp.data.phases import Phase, ReachTask
from stlqp.io.spec import parse_spec
from stlqp.logic.diagnosis import diagnose, progress_coordinates
from stlqp.pipeline import run
from stlqp.sets.composed import OnCoordinates
from stlqp.sets.smooth import Ball

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "reach_avoid_di.toml"

#: The example as docs/robustness.md sweeps it: dt = 0.02, the adversary with ``|w_i| <= 0.1``, robust rows.
SPEC = EXAMPLE.read_text().replace("dt = 0.01", "dt = 0.02") + (
    '\n[disturbance]\nbound = 0.1\nkind = "adversarial"\nrobust = true\n'
)

#: A start of the 1,000 (seed 0) that parked at the corner (-5.92 before).
CORNER_START = (-0.4548219258156454, 0.4761881239205912, -0.0045210719496437055, 0.034934829576598644)


def test_progress_coordinates_are_the_targets_coordinates():
    on_positions = OnCoordinates(Ball(np.array([7.5, 8.5]), 0.5), (0, 1), 4)
    phase = Phase(0.0, 15.0, (), (ReachTask(on_positions, 15.0, "goal"),))
    assert progress_coordinates([phase], 4) == (0, 1)
    whole = Phase(0.0, 15.0, (), (ReachTask(Ball(np.zeros(2), 1.0), 15.0, "goal"),))
    assert progress_coordinates([whole], 2) is None  # the whole state moves toward it
    assert progress_coordinates([Phase(0.0, 1.0, (), ())], 4) is None  # nothing to reach


@pytest.fixture(scope="module")
def parked():
    problem = parse_spec(tomllib.loads(SPEC))
    ((traj, report),) = run(problem, [CORNER_START], rechoice=False)
    return problem, traj, report


def test_a_double_integrator_parked_at_the_corner_stalls_in_its_positions(parked):
    _, traj, report = parked
    assert not report.satisfied
    k = int(np.searchsorted(traj.t, 10.0))
    assert np.linalg.norm(traj.x[k, :2] - traj.x[int(np.searchsorted(traj.t, 12.0)), :2]) < 0.05  # parked
    whole = diagnose(traj, report)
    assert whole.stalled_from is None  # the velocity's chatter reads as motion
    seen = diagnose(traj, report, coordinates=(0, 1))  # the positions: progress_coordinates of its phases
    assert seen.stalled_from is not None and 3.0 < seen.stalled_from < 8.0


def test_the_disturbed_stall_is_recovered_on_the_disturbed_plant():
    problem = parse_spec(tomllib.loads(SPEC))
    ((traj, report),) = run(problem, [CORNER_START])
    switch = traj.switch
    assert switch is not None and switch.recovery, "the stall was not recovered"
    assert report.satisfied and report.robustness > 0.0
    # the continuation is disturbed: the state's rate differs from the model's f + g u by up to w_max
    after = traj.t > switch.time + 0.1
    rates = np.diff(traj.x[after], axis=0) / np.diff(traj.t[after])[:, None]
    assert np.max(np.abs(rates[:, :2] - traj.x[after][:-1, 2:])) > 0.05
