"""Teams of robots (issue 16, item 4): the separation set, the ``[team]`` shortcut, missions that keep apart.

The separation ``h = (d - |p_i - p_j|) / sqrt(2)`` must be the exact signed
distance in the whole state (checked against the distance to the boundary
found by moving both robots), its controller set (offset, symmetry breaking)
must lie inside the tightened set, and a team written with ``[team]`` must be
the problem written by hand. Missions: satisfied with positive robustness and
never closer than ``d``, checked between the samples too
([`closest_approach`][stlqp.logic.verify.closest_approach]); the symmetric head-on swap stalls
with the exact set (the diagnosis says so) and is resolved by the offset.
"""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stlqp.cli import EXIT_BAD_INPUT, main
from stlqp.io.spec import load_spec, parse_spec
from stlqp.logic.diagnosis import diagnose
from stlqp.logic.verify import closest_approach
from stlqp.pipeline import build, run
from stlqp.sets.separation import Separation

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"

finite = st.floats(-5.0, 5.0, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(x=st.lists(finite, min_size=4, max_size=4), d=st.floats(0.1, 3.0))
def test_separation_is_the_signed_distance_in_the_whole_state(x, d):
    s = Separation((0, 1), (2, 3), d, 4)
    x = np.array(x)
    D = x[:2] - x[2:]
    if np.linalg.norm(D) < 1e-6:
        return
    h = float(s.value(x))
    assert h == pytest.approx((d - np.linalg.norm(D)) / math.sqrt(2), abs=1e-12)
    # the nearest boundary point moves both robots half-way along D: distance |h|
    u = D / np.linalg.norm(D)
    shift = (d - np.linalg.norm(D)) / 2.0
    y = np.concatenate([x[:2] + shift * u, x[2:] - shift * u])
    assert abs(float(s.value(y))) < 1e-9 and np.linalg.norm(y - x) == pytest.approx(abs(h), abs=1e-9)
    # gradient: central differences
    e = min(1e-6, 1e-3 * float(np.linalg.norm(D)))  # well inside the smooth part: |D| is the distance to the kink
    fd = [(float(s.value(x + e * v)) - float(s.value(x - e * v))) / (2 * e) for v in np.eye(4)]
    np.testing.assert_allclose(s.gradient(x), fd, atol=1e-6)


@settings(max_examples=60, deadline=None)
@given(x=st.lists(finite, min_size=4, max_size=4), margin=st.floats(0.001, 0.5), breaking=st.floats(0.0, 1.0))
def test_the_controller_set_is_inside_the_tightened_set(x, margin, breaking):
    s = Separation((0, 1), (2, 3), 0.8, 4, breaking=breaking)
    inner = s.tightened(margin)
    x = np.array(x)
    if float(inner.value(x)) <= 0.0:
        assert float(s.value(x)) + margin <= 1e-12


def test_a_team_spec_is_the_problem_written_by_hand():
    team = {
        "team": {
            "robots": 2,
            "state": ["x", "y", "vx", "vy"],
            "input": ["ax", "ay"],
            "f": ["vx", "vy", "0", "0"],
            "g": [["0", "0"], ["0", "0"], ["1", "0"], ["0", "1"]],
            "box": [[-1, 1], [-2, 2]],
            "separation": {"distance": 0.5, "on": ["x", "y"]},
        },
        "sets": {"g1": {"ball": {"center": [1, 1], "radius": 0.3}, "on": ["x1", "y1"]}},
        "spec": {"formula": "F[0,5] g1"},
    }
    problem = parse_spec(team)
    assert problem.state_names == ("x1", "y1", "vx1", "vy1", "x2", "y2", "vx2", "vy2")
    assert problem.input_names == ("ax1", "ay1", "ax2", "ay2")
    np.testing.assert_array_equal(problem.input_box[0], [-1, -2, -1, -2])
    x = np.arange(8.0)
    f, g = problem.system.drift(x), problem.system.input_matrix(x)
    np.testing.assert_allclose(f, [2, 3, 0, 0, 6, 7, 0, 0])
    expected = np.zeros((8, 4))
    expected[2, 0] = expected[3, 1] = expected[6, 2] = expected[7, 3] = 1.0
    np.testing.assert_allclose(g, expected)
    apart = problem.sets["apart_1_2"]
    assert isinstance(apart, Separation) and (apart.first, apart.second) == ((0, 1), (4, 5))
    assert "G[0,inf) apart_1_2" in str(problem.formula) and problem.plot.positions == ((0, 1), (4, 5))


@pytest.mark.parametrize(
    ("team", "key"),
    [
        ({"robots": 1}, "team.robots"),
        ({"robots": 2, "names": ["a", "b"]}, "team.robots"),
        ({"robots": 2, "model": "unicycle"}, "team.model"),
        ({"robots": 2, "box": [[-1, 1]]}, "team.box"),
        ({"robots": 2, "separation": {"distance": -1}}, "team.separation.distance"),
        ({"robots": 2, "separation": {"distance": 1, "on": ["z"]}}, "team.separation.on[0]"),
        ({"robots": 2, "wheels": 3}, "team.wheels"),
    ],
)
def test_bad_team_tables_are_one_line_naming_the_key(tmp_path, capsys, team, key):
    base = {"state": ["x", "y"], "model": "single_integrator", "box": [[-1, 1], [-1, 1]]}
    body = "\n".join(f"{k} = {_toml(v)}" for k, v in {**base, **team}.items())
    spec = tmp_path / "team.toml"
    spec.write_text(
        f'[team]\n{body}\n[sets.g]\nball = {{ center = [0, 0], radius = 1 }}\non = ["x1", "y1"]\n'
        '[spec]\nformula = "F[0,5] g"\n'
    )
    assert main(["check", str(spec)]) == EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err and f"{spec}: {key}:" in err


def _toml(value) -> str:
    if isinstance(value, dict):
        return "{ " + ", ".join(f"{k} = {_toml(v)}" for k, v in value.items()) + " }"
    if isinstance(value, list):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    return f'"{value}"' if isinstance(value, str) else repr(value)


def _clearance(problem, trajectory, relative_acceleration: float = 0.0) -> float:
    return min(
        closest_approach(trajectory.t, trajectory.x, a, b, relative_acceleration)
        for a, b in itertools.combinations(problem.plot.positions, 2)
    )


def test_closest_approach_sees_a_crossing_between_samples():
    # two robots that pass through each other between two samples: the samples are 2 apart, the chord 0
    t = np.array([0.0, 1.0])
    x = np.array([[-1.0, 0.0, 1.0, 0.0], [1.0, 0.0, -1.0, 0.0]])
    assert closest_approach(t, x, (0, 1), (2, 3)) == pytest.approx(0.0, abs=1e-15)
    assert closest_approach(t, x, (0, 1), (2, 3), relative_acceleration=8.0) == pytest.approx(-1.0)


def test_the_head_on_swap_is_resolved_and_never_closer_than_d():
    problem = load_spec(EXAMPLES / "team_2_headon.toml")
    [(trajectory, report)] = run(problem)
    assert report.satisfied and report.robustness > 0
    assert _clearance(problem, trajectory) >= 0.6


def test_without_the_offset_the_head_on_swap_stalls_and_the_diagnosis_says_so(tmp_path):
    text = (EXAMPLES / "team_2_headon.toml").read_text()
    spec = tmp_path / "exact.toml"
    spec.write_text(text.replace('on = ["x", "y"] }', 'on = ["x", "y"], offset = 0 }'))
    problem = load_spec(spec)
    [(trajectory, report)] = run(problem)
    assert not report.satisfied
    controller, _ = build(problem)
    labels = [controller.plan(k).labels for k in range(len(controller.phases))]
    found = diagnose(trajectory, report, labels)
    assert found.stalled_from is not None and found.stalled_against == ("apart_1_2",)


def test_a_team_run_draws_every_robot_and_the_snapshots(tmp_path):
    out = tmp_path / "out"
    assert main(["run", str(EXAMPLES / "team_2_headon.toml"), "--out", str(out)]) == 0
    names = {p.name for p in out.iterdir()}
    assert {"trajectories.png", "snapshots.png", "signals.png"} <= names


def test_plot_position_gives_a_3d_view_and_bad_positions_are_one_line(tmp_path, capsys):
    spec = tmp_path / "visit.toml"
    text = (
        '[system]\nmodel = "single_integrator"\nstate = ["x", "y", "z"]\n[input_limits]\n'
        "box = [[-1, 1], [-1, 1], [-1, 1]]\n[sets.A]\nball = { center = [1, 1, 1], radius = 0.5 }\n"
        '[spec]\nformula = "F[0,3] A"\n[controller]\ndt = 0.05\n[simulation]\nx0 = [[0, 0, 0]]\n'
    )
    spec.write_text(text + '\n[plot]\nposition = ["x", "y", "z"]\n')
    problem = load_spec(spec)
    assert problem.plot is not None and problem.plot.positions == ((0, 1, 2),) and problem.plot.dimension == 3
    out = tmp_path / "out"
    assert main(["run", str(spec), "--out", str(out)]) == 0
    assert (out / "trajectories.png").exists()
    for bad, key in [('["x"]', "plot.position[0]"), ('[["x", "w"]]', "plot.position[0][1]"), ("3", "plot.position")]:
        spec.write_text(text + f"\n[plot]\nposition = {bad}\n")
        assert main(["check", str(spec)]) == EXIT_BAD_INPUT
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and f"{spec}: {key}:" in err


def test_two_double_integrators_swap_head_on_and_keep_apart_between_samples():
    problem = load_spec(EXAMPLES / "team_2_di.toml")
    [(trajectory, report)] = run(problem)
    assert report.satisfied and report.robustness > 0
    # |a_i| <= 1 per axis: the relative acceleration is at most 2 sqrt(2)
    assert _clearance(problem, trajectory, relative_acceleration=2 * math.sqrt(2)) >= 0.5


@pytest.mark.parametrize("name", ["team_5_circle.toml"])
def test_the_larger_team_examples_pass_check(name, capsys):
    assert main(["check", str(EXAMPLES / name)]) == 0
    assert "checks pass" in capsys.readouterr().out
