"""Parameter sweeps: ranges parsed, points expanded, values written into the spec where the key says."""

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stlqp.core.errors import SpecError, SweepInputError
from stlqp.io.spec import parse_spec
from stlqp.logic.stl import And, parse
from stlqp.sweep_params import (
    apply_parameters,
    formula_time_bounds,
    parameter_points,
    parse_parameter,
    point_label,
)

SCENARIO2 = Path(__file__).resolve().parents[1] / "examples" / "scenario2.toml"


def _data() -> dict:
    return tomllib.loads(SCENARIO2.read_text())


def test_a_grid_has_n_evenly_spaced_values_with_both_ends():
    r = parse_parameter("controller.margin=0.02:0.2:10")
    assert r.key == "controller.margin" and not r.listed and not r.integer
    assert r.values == tuple(round(0.02 + 0.02 * k, 12) for k in range(10))  # 0.02, 0.04, ..., 0.2
    assert r.values[0] == 0.02 and r.values[-1] == 0.2 and r.values[4] == 0.1  # not 0.10000000000000002
    assert parse_parameter("simulation.substeps=2:8:4").values == (2, 4, 6, 8)
    assert all(type(v) is int for v in parse_parameter("simulation.substeps=2:8:4").values)
    assert parse_parameter("controller.mu=3,5,8").values == (3, 5, 8) and parse_parameter("controller.mu=3,5").listed
    assert parse_parameter("controller.dt=0.01,0.05").values == (0.01, 0.05)
    lone = parse_parameter("controller.margin=0.01:0.1")  # random draws only
    assert lone.values == () and (lone.low, lone.high) == (0.01, 0.1)
    assert not parse_parameter("controller.margin=0:1").integer  # random draws are real numbers


@pytest.mark.parametrize(
    "text, expected",
    [
        ("controller.margin", "expected KEY=LO:HI:N"),
        ("controller.margin=", "expected KEY=LO:HI:N"),
        ("controller.margin=0.2:0.02:3", "LO must be below its HI"),
        ("controller.margin=0.02:0.2:1", "N (the number of values) must be an integer of at least 2"),
        ("controller.margin=0.02:0.2:2.5", "N (the number of values)"),
        ("controller.margin=a:0.2:3", "'a' is not a number"),
        ("controller.margin=nan,1", "values must be finite"),
        ("controller.margin=1:2:3:4", "a range is LO:HI:N"),
        ("controller.margin=0.1,0.1", "listed twice"),
        ("controller..margin=1,2", "is not a key of the spec"),
        ("sets.S2.ball.center[x]=1,2", "is not a key of the spec"),
    ],
)
def test_a_bad_range_is_one_line_naming_the_param(text, expected):
    with pytest.raises(SweepInputError) as info:
        parse_parameter(text)
    message = str(info.value)
    assert message.startswith(f"--param {text}: ") and expected in message and "\n" not in message


def test_the_grid_is_the_product_with_the_last_parameter_fastest():
    ranges = [parse_parameter("controller.mu=3,5"), parse_parameter("controller.margin=0.1:0.3:3")]
    points = parameter_points(ranges)
    assert points == tuple({"controller.mu": mu, "controller.margin": m} for mu in (3, 5) for m in (0.1, 0.2, 0.3))
    with pytest.raises(SweepInputError, match="given twice"):
        parameter_points([ranges[0], ranges[0]])
    with pytest.raises(SweepInputError, match="needs the number of values"):
        parameter_points([parse_parameter("controller.margin=0.1:0.3")])
    with pytest.raises(SweepInputError, match="more than"):
        parameter_points([parse_parameter(f"a.k{i}=0:1:100") for i in range(3)])


@settings(max_examples=60, deadline=None)
@given(
    low=st.floats(-1e3, 1e3),
    width=st.floats(1e-3, 1e3),
    draws=st.integers(1, 50),
    seed=st.integers(0, 2**31),
)
def test_random_points_are_reproducible_and_inside_their_ranges(low, width, draws, seed):
    high = low + width
    ranges = [
        parse_parameter(f"controller.margin={low!r}:{high!r}"),
        parse_parameter("simulation.substeps=2,3,4,5"),
        parse_parameter("controller.mu=3,5,8"),
    ]
    points = parameter_points(ranges, draws, seed)
    assert len(points) == draws and points == parameter_points(ranges, draws, seed)
    for p in points:
        assert low <= p["controller.margin"] <= high
        assert p["simulation.substeps"] in (2, 3, 4, 5) and type(p["simulation.substeps"]) is int
        assert p["controller.mu"] in (3, 5, 8)
    if draws >= 10:
        assert parameter_points(ranges, draws, seed + 1) != points


def test_uniform_draws_cover_the_range_evenly():
    # 4000 draws on [0, 1]: each quarter holds a quarter of them (binomial sd 0.007)
    points = parameter_points([parse_parameter("controller.margin=0:1")], 4000, 5)
    x = np.array([p["controller.margin"] for p in points])
    counts = np.histogram(x, bins=4, range=(0, 1))[0] / 4000
    assert np.all(np.abs(counts - 0.25) < 0.03)


def test_values_are_written_where_the_key_says_and_the_spec_reader_sees_them():
    data = _data()
    point = {
        "controller.margin": 0.07,  # the spec gives no margin: the key is added
        "sets.S2.ball.radius": 4,
        "sets.S2.ball.center[1]": -1.5,
        "input_limits.box[0][1]": 6.0,
        "spec.formula.time[1]": 12,
    }
    changed = apply_parameters(data, point)
    assert data == _data()  # the original is left alone
    problem = parse_spec(changed, "mission.toml")
    assert problem.margin == 0.07
    assert changed["sets"]["S2"]["ball"] == {"center": [10, -1.5], "radius": 4}
    assert problem.sets["S2"].radius == 4 and list(problem.sets["S2"].center) == [10.0, -1.5]
    assert changed["input_limits"]["box"] == [[-7, 6.0], [-7, 7]]
    assert problem.formula_text == "F[5,12] S2 & G[5,15] S1"
    both = apply_parameters(data, {"spec.formula.time[1,3]": 14.5})
    assert both["spec"]["formula"] == "F[5,14.5] S2 & G[5,14.5] S1"
    assert point_label({"controller.margin": 0.07, "controller.mu": 5}) == "controller.margin=0.07, controller.mu=5"


@pytest.mark.parametrize(
    "point, expected",
    [
        ({"sets.S2.ball.center[2]": 1.0}, "[2] is past the end of a list of 2"),
        ({"sets.S2.ball": 1.0}, "the spec's value there is not a number"),
        ({"sets.S2.ball.center": 1.0}, "the spec's value there is not a number"),
        ({"spec.formula.time[4]": 1.0}, "has 4 time bounds (time[0] to time[3])"),
        ({"sets.S9.ball.center[0]": 1.0}, "the spec has no sets.S9.ball.center"),
        ({"name.x": 1.0}, "name is not a table of the spec"),
    ],
)
def test_a_key_that_does_not_lead_to_a_number_is_refused(point, expected):
    with pytest.raises(SweepInputError) as info:
        apply_parameters(_data(), point)
    assert expected in str(info.value) and str(info.value).startswith(f"--param {next(iter(point))}: ")


def test_a_key_the_spec_format_does_not_have_is_refused_by_the_spec_reader():
    with pytest.raises(SpecError, match="controller"):
        parse_spec(apply_parameters(_data(), {"controller.margni": 0.1}), "mission.toml")


def _intervals(formula) -> list:
    """The intervals of a formula tree in reading order (conjunctions of unary temporal operators)."""
    if isinstance(formula, And):
        return [i for arg in formula.args for i in _intervals(arg)]
    if hasattr(formula, "interval"):
        return [formula.interval, *_intervals(formula.child)]
    return []


bounds = st.integers(0, 40).flatmap(lambda a: st.tuples(st.just(a), st.integers(a + 1, 60)))


@settings(max_examples=80, deadline=None)
@given(
    parts=st.lists(
        st.tuples(st.sampled_from(["G", "F", "GF"]), bounds, bounds, st.sampled_from("ABC")), min_size=1, max_size=4
    ),
    data=st.data(),
)
def test_time_k_is_the_k_th_bound_the_formula_parser_reads(parts, data):
    texts = []
    for ops, (a, b), (c, d), name in parts:
        texts.append(f"G[{a},{b}] F[{c},{d}] {name}" if ops == "GF" else f"{ops}[{a}, {b}] {name}")
    formula = " & ".join(texts)
    before = [(i.start, i.end) for i in _intervals(parse(formula))]
    assert len(formula_time_bounds(formula)) == 2 * len(before)
    k = data.draw(st.integers(0, 2 * len(before) - 1))
    old = before[k // 2][k % 2]
    value = old + 0.5 if k % 2 else max(old - 0.5, 0.0)  # stays a valid interval
    spec = {"spec": {"formula": formula}}
    after = [
        (i.start, i.end)
        for i in _intervals(parse(apply_parameters(spec, {f"spec.formula.time[{k}]": value})["spec"]["formula"]))
    ]
    expected = [list(pair) for pair in before]
    expected[k // 2][k % 2] = value
    assert after == [tuple(pair) for pair in expected]
    assert not math.isnan(value)
