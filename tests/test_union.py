"""The union of sets (stlqp.sets.union) and the disjunction under G it serves.

``G[a,b] (A | B)`` asks the state to be in ``A`` or in ``B`` at every instant; the
rewrite makes it ``G[a,b] A_or_B`` with ``h = min(h_A, h_B)``. Checked here:

* the union's ``h`` is the least part value, its gradient the active part's, on batches
  and single states;
* it is distance-like (random unions of boxes and balls, whose ``h`` are exact signed
  distances): outside, ``h`` is at most the exact distance to the union (the least of the
  distances to the parts); inside, the ball of radius ``-h`` around the state lies in the
  union (sampled on its sphere);
* its smooth inner approximation keeps the inclusion ``h~ <= 0 => h_E <= h~`` and the
  reported gap ``h_E <= -gap => h~ <= 0``;
* the rewrite keeps the robustness of the formula exactly, on random trajectories;
* the planner offers the union before the branches;
* ``examples/corridor.toml`` (an L-shaped corridor, the dock around the corner) is satisfied,
  where keeping either part alone fails its checks;
* ``any_of`` in a spec file names a union.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stlqp.io.spec import load_spec, parse_spec
from stlqp.logic.planner import plan
from stlqp.logic.rewrite import rewrite
from stlqp.logic.schedule import ScheduleError, build_schedule
from stlqp.logic.stl_parse import parse
from stlqp.logic.stl_semantics import robustness
from stlqp.pipeline import build, run
from stlqp.sets.base import Set
from stlqp.sets.nonsmooth import Box
from stlqp.sets.smooth import Ball
from stlqp.sets.smoothing import smooth_inner
from stlqp.sets.union import Union

ROOT = Path(__file__).resolve().parents[1]


def _random_part(rng: np.random.Generator) -> Set:
    centre = rng.uniform(-2.0, 2.0, size=2)
    if rng.random() < 0.5:
        return Ball(centre, float(rng.uniform(0.3, 1.5)))
    half = rng.uniform(0.2, 1.5, size=2)
    return Box(centre - half, centre + half)


def _random_union(seed: int, parts: int) -> Union:
    rng = np.random.default_rng(seed)
    return Union(tuple(_random_part(rng) for _ in range(parts)))


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), parts=st.integers(1, 4))
def test_the_value_is_the_least_part_value_and_the_gradient_the_active_parts(seed, parts):
    union = _random_union(seed, parts)
    x = np.random.default_rng(seed + 1).uniform(-4.0, 4.0, size=(200, 2))
    values = np.stack([np.asarray(p.value(x)) for p in union.parts])
    grads = np.stack([np.asarray(p.gradient(x)) for p in union.parts])
    value, grad = union.value_and_gradient(x)
    assert np.array_equal(value, values.min(axis=0))
    active = values.argmin(axis=0)
    assert np.array_equal(grad, grads[active, np.arange(x.shape[0])])
    for k in range(0, 200, 37):  # one state at a time: the same numbers (the parts' own rounding aside)
        v, g = union.value_and_gradient(x[k])
        assert v == pytest.approx(value[k], rel=1e-14, abs=1e-14) and np.allclose(g, grad[k], rtol=1e-14, atol=1e-14)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), parts=st.integers(1, 4))
def test_the_union_is_distance_like(seed, parts):
    union = _random_union(seed, parts)
    rng = np.random.default_rng(seed + 2)
    x = rng.uniform(-4.0, 4.0, size=(300, 2))
    h = np.asarray(union.value(x))
    # outside: the exact distance to the union is the least exact distance to a part
    outside = h > 0
    distance = np.min([np.maximum(np.asarray(p.value(x[outside])), 0.0) for p in union.parts], axis=0)
    assert np.all(h[outside] <= distance + 1e-12)
    # inside: every point at distance -h (a hair less) from x is in the union
    angles = np.linspace(0.0, 2 * np.pi, 97)
    circle = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    for k in np.flatnonzero(h < 0):
        ring = x[k] + (-h[k]) * (1.0 - 1e-9) * circle
        assert np.all(np.asarray(union.value(ring)) <= 1e-12), (x[k], h[k])


def test_a_union_is_deeper_than_its_parts_where_they_meet():
    # the L's corner square belongs to both boxes; where it meets the hall's side the union is deeper
    hall, shaft = Box([-5.0, -1.0], [2.0, 1.0]), Box([0.0, -1.0], [2.0, 6.0])
    union = Union((hall, shaft))
    x = np.array([1.0, 0.9])  # 0.1 from the hall's top, 0.1 deep in... the shaft by 1
    assert np.isclose(union.value(x), -1.0) and np.isclose(hall.value(x), -0.1)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), parts=st.integers(2, 3))
def test_the_smooth_inner_approximation_is_inside_and_within_its_gap(seed, parts):
    union = _random_union(seed, parts)
    approx = smooth_inner(union)
    lower, upper = union.bounding_box()
    x = np.random.default_rng(seed + 3).uniform(lower - 0.5, upper + 0.5, size=(4000, 2))
    exact = np.asarray(union.value(x))
    smooth = np.asarray(approx.smooth.value(x))
    inside = smooth <= 0
    assert np.all(exact[inside] <= smooth[inside] + 1e-9)  # inclusion, the strong form
    deep = exact <= -approx.gap
    assert np.all(smooth[deep] <= 1e-9)  # the gap


def test_the_corridor_gap():
    union = Union((Box([-5.0, -1.0], [2.0, 1.0]), Box([0.0, -1.0], [2.0, 6.0])))
    assert smooth_inner(union).gap == pytest.approx(0.0416, abs=5e-4)


SETS = {"A": Ball([0.0, 0.0], 1.0), "B": Ball([2.5, 0.0], 1.0), "C": Ball([2.5, 0.8], 0.6)}


def test_the_rewrite_rules():
    cases = {
        "G[0,5] (A | B)": "G[0,5] A_or_B",
        "G[0,5] (A | B & !C)": "G[0,5] A_or_B_and_not_C",
        "G[0,5] (A | (B | C))": "G[0,5] A_or_B_or_C",
        "G[0,5] (A | B | C | !A)": "G[0,5] A_or_3_more",
        "G[0,5] (A | A)": "G[0,5] A",
        "G[0,5] (A | true) & F[0,2] B": "F[0,2] B",
        "G[0,5] (A | F[0,1] B)": "G[0,5] (A | F[0,1] B)",  # not over sets: the planner's branches
    }
    for text, expected in cases.items():
        formula, sets = rewrite(parse(text), SETS)
        assert str(formula) == expected, text
    _, sets = rewrite(parse("G[0,5] (A | B & !C)"), SETS)
    union = sets["A_or_B_and_not_C"]
    assert isinstance(union, Union) and len(union.parts) == 2


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), text=st.sampled_from(["G[0,3] (A | B)", "G[1,2] (A | B & !C) & F[0,3] C"]))
def test_the_rewrite_keeps_the_robustness(seed, text):
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 3.0, 61)
    x = np.cumsum(rng.normal(size=(t.size, 2)), axis=0) * 0.3 + rng.uniform(-1.0, 3.0, size=2)
    original = parse(text)
    formula, sets = rewrite(original, SETS)
    signal = {n: -np.asarray(s.value(x)) for n, s in sets.items()}
    assert robustness(formula, t, signal) == pytest.approx(robustness(original, t, signal), abs=1e-12)


def test_the_planner_offers_the_union_before_the_branches():
    candidates = [c.formula for c in plan(parse("F[0,2] G[0,3] (A | B)"), SETS)]
    assert str(candidates[0]) == "G[2,5] (A | B)"
    assert "G[2,5] A" in [str(c) for c in candidates] and "G[2,5] B" in [str(c) for c in candidates]


def test_the_corridor_is_satisfied_where_one_part_alone_fails():
    problem = load_spec(ROOT / "examples" / "corridor.toml")
    _, schedule = build(problem)
    assert schedule.passed
    assert any(task.label == "hall_or_shaft" for phase in schedule.phases for task in phase.keep)
    for _, report in run(problem, dt=0.01):
        assert report.satisfied and report.robustness > 0.0, (report.x0, report.robustness)
    # keeping the hall (or the shaft) for the whole window: the dock is not in the hall, the starts not in the shaft
    x0 = [[-4.0, 0.0]]
    for part, why in (("hall", "does not meet keep 'hall'"), ("shaft", "outside 'shaft'")):
        with pytest.raises(ScheduleError, match=why):
            build_schedule(f"G[0,10] {part} & F[0,8] dock", problem.sets, initial_states=x0)


SPEC = """
name = "any_of"
[system]
model = "single_integrator"
state = ["x", "y"]
input = ["ux", "uy"]
[sets.hall]
box = {{ lower = [-5, -1], upper = [2, 1] }}
[sets.shaft]
box = {{ lower = [0, -1], upper = [2, 6] }}
[sets.corridor]
any_of = {parts}
[spec]
formula = "G[0,4] corridor"
"""


def test_any_of_in_a_spec_is_the_union():
    problem = parse_spec(tomllib.loads(SPEC.format(parts='["hall", "shaft"]')), "u.toml")
    corridor = problem.sets["corridor"]
    assert isinstance(corridor, Union) and corridor == Union((problem.sets["hall"], problem.sets["shaft"]))


@pytest.mark.parametrize(
    "parts, message",
    [
        ('["hall", "roof"]', "u.toml: sets.corridor.any_of[1]: unknown set 'roof'"),
        ("[]", "u.toml: sets.corridor.any_of: must be a non-empty list of set names"),
        ('["corridor"]', "reference cycle"),
    ],
)
def test_bad_any_of_is_refused_with_its_key(parts, message):
    from stlqp.core.errors import SpecError

    with pytest.raises(SpecError, match=message.replace("[", r"\[").replace("]", r"\]")):
        parse_spec(tomllib.loads(SPEC.format(parts=parts)), "u.toml")


def test_bad_parts_are_refused():
    with pytest.raises(ValueError, match="at least one part"):
        Union(())
    with pytest.raises(ValueError, match="same dimension"):
        Union((Ball([0.0, 0.0], 1.0), Ball([0.0, 0.0, 0.0], 1.0)))
    with pytest.raises(ValueError, match="got a single set"):
        Union(Ball([0.0, 0.0], 1.0))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="2-dimensional"):
        Union((Ball([0.0, 0.0], 1.0),)).value([1.0, 2.0, 3.0])


def _stones(width: float) -> dict[str, Set]:
    return {f"S{i}": Box([float(i), 0.0], [i + width, 0.8]) for i in range(1, 6)}


STONES = "G[0,15] (S1 | S2 | S3 | S4 | S5) & F[0,15] S5"


def test_a_union_of_stones_apart_cannot_be_crossed_and_check_says_so():
    # stones 0.2 apart: a trajectory that keeps their union stays on its first stone (before this
    # check the schedule passed and every run parked on the edge of S1)
    with pytest.raises(ScheduleError, match="does not join x0 \\(1.4, 0.4\\) to reach 'S5'"):
        build_schedule(STONES, _stones(0.8), initial_states=[[1.4, 0.4]])
    # overlapping stones (by 0.2, deeper than the keep tightening 0.025): joined, the mission runs
    schedule = build_schedule(STONES, _stones(1.2), initial_states=[[1.4, 0.4]])
    joined = [c for c in schedule.checks if "joins" in c.message]
    assert joined and all(c.passed for c in joined) and "5 of its 5 parts" in joined[0].message


def test_parts_join_by_the_depth_of_their_overlap():
    from stlqp.logic.connected import joined_parts

    union = Union(
        (Box([0.0, 0.0], [1.0, 1.0]), Box([0.9, 0.0], [2.0, 1.0]), Ball([5.0, 0.5], 0.5), Ball([5.8, 0.5], 0.5))
    )
    assert sorted(sorted(g) for g in joined_parts(union, 0.025)) == [[0, 1], [2, 3]]  # depths 0.05 and 0.1
    assert sorted(sorted(g) for g in joined_parts(union, 0.07)) == [[0], [1], [2, 3]]  # the boxes' overlap is 0.05 deep
