"""Stall recovery for a double integrator and a unicycle (stlqp.plan.recovery, issue 12 item 4).

A double integrator (stlpy's ReachAvoid, ``|a_i| <= 2``, ``|v_i| <= 2``) from (1, 2) drives at the
obstacle's corner and stalls there: its chain is not certified in advance (the corner), so ``"auto"``
runs it direct. A unicycle with a look-ahead point on the line through the table's centre stalls in
front of the table: its chain does not fit the window in advance (a reverse speed of 0.3 m/s is its
speed in every direction). Both are recovered from the stall (a retreat, then a chain: planned in the
positions, from where the double integrator would come to rest braking, or for the look-ahead point),
the runs are satisfied, and the run's line and ``report.json``'s ``branch_switch.recovery`` say so.
Before, the recovery answered "a recovery bridge is planned for single integrators x' = u", and the
double integrator's stall was not even seen (its velocity chatters by ``a dt`` every step while it does
not move: the diagnosis' speed is now the displacement over ``STALL_WINDOW``).
"""

from __future__ import annotations

import json

import pytest

from stlqp.cli import main

DOUBLE = """
name = "a double integrator stalls at an obstacle's corner"
[system]
state = ["x", "y", "vx", "vy"]
input = ["ax", "ay"]
f = ["vx", "vy", "0", "0"]
g = [["0", "0"], ["0", "0"], ["1", "0"], ["0", "1"]]
[input_limits]
box = [[-2, 2], [-2, 2]]
[sets.obstacle]
box = { lower = [3, 4], upper = [5, 6] }
on = ["x", "y"]
[sets.not_obstacle]
outside = "obstacle"
[sets.goal]
box = { lower = [7, 8], upper = [8, 9] }
on = ["x", "y"]
[sets.speed]
box = { lower = [-2, -2], upper = [2, 2] }
on = ["vx", "vy"]
[spec]
formula = "G[0,20] not_obstacle & F[0,20] goal & G[0,20] speed"
[controller]
dt = 0.01
[simulation]
t_final = 20.0
x0 = [[1.0, 2.0, 0, 0]]
"""

UNICYCLE = """
name = "a unicycle stalls in front of the table"
[system]
state = ["px", "py", "th"]
input = ["v", "w"]
f = ["0", "0", "0"]
g = [["cos(th)", "0"], ["sin(th)", "0"], ["0", "1"]]
[input_limits]
box = [[-0.3, 1], [-4, 4]]
[sets.room]
box = { lower = [0, 0], upper = [10, 6] }
on = ["px", "py"]
[sets.table]
ball = { center = [5, 3], radius = 1.2 }
on = ["px", "py"]
[sets.floor]
outside = "table"
[sets.charger]
ball = { center = [9, 3], radius = 0.5 }
on = ["px", "py"]
[spec]
formula = "G[0,20] (room & floor) & F[0,20] charger"
[controller]
dt = 0.01
look_ahead = { distance = 0.25, position = ["px", "py"], heading = "th" }
[simulation]
t_final = 20.0
x0 = [[1, 3, 0]]
"""


@pytest.mark.parametrize("name, text", [("double", DOUBLE), ("unicycle", UNICYCLE)])
def test_a_stalled_double_integrator_and_unicycle_are_recovered(tmp_path, capsys, name, text):
    spec = tmp_path / f"{name}.toml"
    spec.write_text(text)
    assert main(["run", str(spec), "--out", str(tmp_path / "out"), "--no-plot"]) == 0
    out = capsys.readouterr().out
    assert "1/1 runs satisfy" in out and "recovered by a bridge" in out
    (run,) = json.loads((tmp_path / "out" / "report.json").read_text())["runs"]
    assert run["satisfied"]
    switch = run["branch_switch"]
    assert "stalled from" in switch["reason"] and switch["recovery"].startswith("recovered by a bridge")
    if name == "double":
        assert "split by estimates from rest to rest" in switch["recovery"]
    # without recovery (bridging off) the same run stalls and fails
    off = tmp_path / f"{name}-off.toml"
    off.write_text(text.replace("[controller]", '[controller]\nbridging = "off"'))
    assert main(["run", str(off), "--out", str(tmp_path / "off"), "--no-plot"]) == 1
    (failed,) = json.loads((tmp_path / "off" / "report.json").read_text())["runs"]
    assert not failed["satisfied"] and "stalled from" in failed["diagnosis"]["text"]
