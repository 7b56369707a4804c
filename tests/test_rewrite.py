"""Exact rewrites into the synthesis fragment (stlqp.logic.rewrite): G over &, F over a conjunction of
sets, negated sets, true.

Each rule keeps the robustness exactly, checked here on random trajectories and sets against the
robustness of the original formula on the original sets; a spec that was refused before ("G over a
conjunction", "negation inside a task") now runs and satisfies the formula as written.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stlqp.io.spec import parse_spec
from stlqp.logic.fragment import FragmentError, fragment_tasks
from stlqp.logic.rewrite import rewrite
from stlqp.logic.stl_parse import parse
from stlqp.logic.stl_semantics import robustness
from stlqp.pipeline import run
from stlqp.sets.smooth import Ball

SETS = {"A": Ball([0.0, 0.0], 1.0), "B": Ball([0.8, 0.3], 1.0), "C": Ball([-0.5, 1.0], 0.7)}


def test_the_rules():
    cases = {
        "G[0,5] (A & B)": "G[0,5] A & G[0,5] B",
        "F[0,5] (A & B)": "F[0,5] A_and_B",
        "G[0,inf) !C & F[1,2] A": "G[0,inf) not_C & F[1,2] A",
        "F[0,3] (A & !C)": "F[0,3] A_and_not_C",
        "true & F[0,2] A & G[0,1] (true & B)": "F[0,2] A & G[0,1] B",
        "G[0,1] A & F[0,3] B": "G[0,1] A & F[0,3] B",
    }
    for text, expected in cases.items():
        formula, sets = rewrite(parse(text), SETS)
        assert str(formula) == expected, text
        fragment_tasks(formula, sets)  # now in the fragment
    formula, sets = rewrite(parse("F[0,5] (A & B)"), {**SETS, "A_and_B": Ball([9.0, 9.0], 1.0)})
    assert str(formula) == "F[0,5] A_and_B_2"  # the user's own A_and_B is another set: a fresh name


def test_what_stays_outside_the_fragment_is_still_refused_with_the_reason():
    for text, reason in [
        ("F[0,5] (A | B)", "disjunction"),
        ("G[0,5] !(A & B)", "negation '!' of a compound formula"),
        ("F[0,5] (A & G[0,1] B)", "not sets or negated sets"),
    ]:
        formula, sets = rewrite(parse(text), SETS)
        with pytest.raises(FragmentError, match=reason):
            fragment_tasks(formula, sets)


FORMULAS = [
    "G[0,2] (A & B)",
    "F[0,2] (A & B)",
    "F[0.5,1.5] (A & !C)",
    "G[0,1] !C & F[0,2] (B & C)",
    "G[0.5,2] (A & B & !C) & true",
]


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), text=st.sampled_from(FORMULAS))
def test_a_rewrite_keeps_the_robustness_exactly(seed, text):
    rng = np.random.default_rng(seed)
    times = np.linspace(0.0, 3.0, 31)
    path = np.cumsum(rng.normal(scale=0.3, size=(31, 2)), axis=0)
    original = parse(text)
    formula, sets = rewrite(original, SETS)
    signals = {name: -np.asarray(s.value(path), dtype=float) for name, s in sets.items()}  # rho = -h
    expected = robustness(original, times, {n: signals[n] for n in SETS})
    assert robustness(formula, times, signals) == pytest.approx(expected, rel=1e-12, abs=1e-12)


SPEC = """
name = "rewrites"
[system]
model = "single_integrator"
state = ["x", "y"]
[input_limits]
box = [[-2, 2], [-2, 2]]
[sets.A]
ball = { center = [4, 0], radius = 1 }
[sets.B]
ball = { center = [4.8, 0.5], radius = 1 }
[sets.rock]
ball = { center = [2, 1.5], radius = 0.6 }
[spec]
formula = "F[0,5] (A & B) & G[0,inf) !rock & G[5,8] (A & B) & true"
[controller]
dt = 0.01
[simulation]
x0 = [[0, 0], [0, 3], [1, -1]]
"""


def test_a_spec_with_the_rewritten_constructs_is_satisfied_as_written():
    import tomllib

    problem = parse_spec(tomllib.loads(SPEC), "rw.toml")
    assert problem.formula_text == "F[0,5] (A & B) & G[0,inf) !rock & G[5,8] (A & B) & true"
    assert {"A_and_B", "not_rock"} <= set(problem.sets)
    for traj, report in run(problem):
        assert report.satisfied and report.robustness > 0
        # the original formula on the original sets, independently of the rewrite
        signals = {n: -np.asarray(problem.sets[n].value(traj.x), dtype=float) for n in ("A", "B", "rock")}
        assert robustness(parse(problem.formula_text), traj.t, signals) == pytest.approx(report.robustness)
