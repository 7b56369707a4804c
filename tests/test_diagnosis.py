"""A diagnosis per run (stlqp.logic.diagnosis): what it missed, late or never, relaxed, fallback, stalled.

Before, a failed run said only `NO` and a negative robustness; the missions below now get one line each.
"""

from __future__ import annotations

import json

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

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


def _window_speeds(times, x, dt, window):
    """Each step's speed, or the displacement over the ``window`` before it divided by its length when smaller
    (the module's speed: a chattering velocity), one step at a time."""
    out = []
    for k in range(1, len(times)):
        step = float(np.linalg.norm(x[k] - x[k - 1])) / dt
        j = 0
        while times[j] < times[k] - window - 1e-12:
            j += 1
        span = times[k] - times[j]
        out.append(min(step, float(np.linalg.norm(x[k] - x[j])) / span) if span > 0 else step)
    return np.array(out)


def _reference_stall(times, speed, steps, share, floor, duration):
    """The first stall by the definition, step by step (the module's sampled scan must agree)."""
    top = np.maximum.accumulate(speed)
    flags = []
    for k in range(min(len(steps), len(speed))):
        info = steps[k]
        keep = info.multipliers[: len(info.multipliers) - info.slack.size]
        flags.append(
            bool(speed[k] < max(share * top[k], floor))
            and info.phase >= 0
            and info.slack.size > 0
            and info.status != "optimal"  # a reach row relaxed
            and bool(np.any(keep > 1e-9))
        )
    k = 0
    while k < len(flags):
        if not flags[k]:
            k += 1
            continue
        end = k
        while end < len(flags) and flags[end]:
            end += 1
        if times[end - 1] - times[k] >= duration:
            return float(times[k])
        k = end
    return None


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), dt=st.sampled_from([0.01, 0.05, 0.1, 0.3]))
def test_the_sampled_stall_scan_finds_the_first_stall_by_its_definition(seed, dt):
    from stlqp.data.runs import StepInfo, Trajectory
    from stlqp.logic import diagnosis

    rng = np.random.default_rng(seed)
    n = int(rng.integers(5, 400))
    times = dt * np.arange(n)
    # piecewise speeds: moving, then resting stretches of random lengths; barrier rows on and off
    speed = np.where(rng.random(n) < 0.5, 0.0, 1.0)
    speed = np.repeat(speed[:: max(1, n // 10)], max(1, n // 10))[:n]
    speed = np.pad(speed, (0, n - speed.size), constant_values=0.0)
    x = np.concatenate([[0.0], np.cumsum(speed[:-1] * dt)])[:, None] * np.array([[1.0, 0.0]])
    active = np.repeat(rng.random(n // 5 + 1) < 0.6, 5)[:n]
    reach = rng.random() < 0.9
    relaxed = np.repeat(rng.random(n // 7 + 1) < 0.8, 7)[:n]  # the reach row relaxed in stretches
    steps = tuple(
        StepInfo(
            0,
            "relaxed" if r else "optimal",
            "optimal",
            np.zeros(1 if reach else 0),
            np.zeros(1),
            np.array([1.0 if a else 0.0, 0.0]),
            (),
            0.0,
        )
        for a, r in zip(active, relaxed)
    )
    traj = Trajectory(times, x, np.zeros((n, 2)), times, steps, dt, 0.0)
    found, _ = diagnosis._stall(traj, None)
    speeds = _window_speeds(times, x, dt, diagnosis.STALL_WINDOW)
    expected = _reference_stall(
        times, speeds, steps, diagnosis.STALL_SHARE, diagnosis.STALL_SPEED, diagnosis.STALL_TIME
    )
    assert found == expected
