"""A diagnosis per run (stlqp.logic.diagnosis): what it missed, late or never, relaxed, fallback, stalled.

Before, a failed run said only `NO` and a negative robustness; the missions below now get one line each.
"""

from __future__ import annotations

import json

import numpy as np

from stlqp.cli import EXIT_UNSATISFIED, main
from stlqp.io.spec import parse_spec
from stlqp.logic.diagnosis import diagnose
from stlqp.pipeline import build, run

BEHIND_A_ROCK = """
name = "a rock on the straight way"
[system]
model = "single_integrator"
state = ["x", "y"]
[input_limits]
box = [[-2, 2], [-2, 2]]
[sets.goal]
ball = { center = [6, 0], radius = 0.5 }
[sets.rock]
ball = { center = [3, 0], radius = 1 }
[sets.free]
outside = "rock"
[spec]
formula = "G[0,inf) free & F[0,8] goal"
[controller]
dt = 0.01
bridging = "off"
[simulation]
x0 = [[0, 0]]
"""


def problem_of(text: str):
    import tomllib

    return parse_spec(tomllib.loads(text), "test.toml")


def test_a_deadlock_against_an_obstacle_is_a_stall_against_it():
    problem = problem_of(BEHIND_A_ROCK)
    controller, _ = build(problem)
    ((traj, report),) = run(problem)
    labels = [controller.plan(k).labels for k in range(len(controller.phases))]
    d = diagnose(traj, report, labels)
    assert not report.satisfied and d.missed == ("F[0,8] goal",)
    assert d.late == (("goal by 8", 8.0, float("inf")),)
    assert d.stalled_from is not None and 0.5 < d.stalled_from < 4.0 and d.stalled_against == ("free",)
    # at rest there: the stall is real
    at = np.searchsorted(traj.t, d.stalled_from + 1.0)
    assert np.linalg.norm(traj.x[at] - traj.x[at - 25]) < 0.1
    assert 0.5 < d.relaxed_share <= 1.0
    text = d.describe()
    assert "'goal by 8' never reached" in text and "stalled from t = " in text and "against 'free'" in text


def test_a_run_without_trouble_has_nothing_unusual():
    problem = problem_of(BEHIND_A_ROCK.replace("[[0, 0]]", "[[0, 3]]"))
    ((traj, report),) = run(problem)
    d = diagnose(traj, report)
    assert report.satisfied and d.missed == () and d.late == () and d.stalled_from is None
    assert d.fallback_from is None and d.fallback_steps == 0


def test_the_table_and_report_json_carry_the_diagnosis(tmp_path, capsys):
    path = tmp_path / "rock.toml"
    path.write_text(BEHIND_A_ROCK)
    assert main(["run", str(path), "--no-plot", "--out", str(tmp_path / "o")]) == EXIT_UNSATISFIED
    out = capsys.readouterr().out
    (line,) = [line for line in out.splitlines() if line.startswith("  run 0: ")]
    assert "missed F[0,8] goal" in line and "stalled from t = " in line
    entry = json.loads((tmp_path / "o" / "report.json").read_text())["runs"][0]["diagnosis"]
    assert entry["missed"] == ["F[0,8] goal"] and entry["stalled_against"] == ["free"]
    assert entry["late"] == [{"task": "goal by 8", "deadline": 8.0, "reached": "inf"}]
    assert entry["text"] == line.removeprefix("  run 0: ")
