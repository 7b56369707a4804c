"""Sanity warnings: legal specs that are almost certainly not what was meant (stlqp.io.sanity).

Each case passed `stlqp check` silently before; now `check` prints one warning line and `run` sends it
to stderr, while every example stays free of warnings.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from stlqp.cli import EXIT_OK, main
from stlqp.io.sanity import sanity_warnings, set_size
from stlqp.io.spec import load_spec, parse_spec
from stlqp.pipeline import build
from stlqp.sets.composed import OnCoordinates
from stlqp.sets.nonsmooth import Box
from stlqp.sets.smooth import Ball, Ellipse

EXAMPLES = sorted((Path(__file__).resolve().parents[1] / "examples").glob("*.toml"))
BASE = (Path(__file__).resolve().parents[1] / "examples" / "speed_limit_di.toml").read_text()


def warnings_of(text: str) -> list[str]:
    import tomllib

    problem = parse_spec(tomllib.loads(text), "test.toml")
    _, schedule = build(problem)
    return sanity_warnings(problem, schedule)


@pytest.mark.parametrize("path", EXAMPLES, ids=[p.stem for p in EXAMPLES])
def test_the_examples_raise_no_warning(path):
    problem = load_spec(path)
    _, schedule = build(problem)
    assert sanity_warnings(problem, schedule) == []


def test_a_control_period_long_for_the_shortest_window():
    (warning,) = warnings_of(BASE.replace("dt = 0.01", "dt = 0.1"))
    assert warning.startswith("controller.dt = 0.1 is 5% of the shortest phase window (2 s)")


def test_a_control_period_long_for_the_barrier_gain():
    found = warnings_of(BASE.replace("dt = 0.01", "dt = 0.01\ncbf_gain = 40"))
    assert any(w.startswith("controller.dt * cbf_gain = 0.01 * 40 = 0.4") and "dt <= 0.005" in w for w in found)


def test_a_horizon_that_ends_before_the_last_deadline():
    (warning,) = warnings_of(BASE.replace("t_final = 14.0", "t_final = 10.0"))
    assert warning == (
        "simulation.t_final = 10 ends before the formula's last deadline 14: the runs are verified only up to t_final"
    )


def test_a_radius_orders_of_magnitude_off_the_rest():
    (warning,) = warnings_of(BASE.replace("radius = 0.8 }", "radius = 0.0002 }"))
    assert warning.startswith("sets.free: its size 0.0002 is more than 1000 times off the median size 0.6")


def test_set_sizes():
    assert set_size(Ball([0, 0], 2.0)) == 2.0
    assert set_size(Ellipse([0, 0], [3.0, 0.5])) == 0.5
    assert set_size(OnCoordinates(Box([0, 0], [4, 1]), (0, 1), 4).complement()) == 0.5
    assert set_size(Ball([0, 0], 1.0).tightened(0.1)) == pytest.approx(0.9)  # a ball tightens to a ball
    assert set_size(Ellipse([0, 0], [3.0, 0.5]).tightened(0.1)) == 0.5  # the base set's size


def test_check_prints_and_run_sends_the_warnings_to_stderr(tmp_path, capsys):
    path = tmp_path / "long_dt.toml"
    path.write_text(BASE.replace("dt = 0.01", "dt = 0.1").replace("t_final = 14.0", "t_final = 3.0"))
    assert main(["check", str(path)]) == EXIT_OK
    out = capsys.readouterr().out
    assert "warning: controller.dt = 0.1 is 5%" in out and "warning: simulation.t_final = 3" in out
    main(["run", str(path), "--no-plot", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert f"stlqp: warning: {path}: controller.dt = 0.1" in err
