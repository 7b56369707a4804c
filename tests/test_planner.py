"""The planner: formulas beyond the fragment into candidate fragment formulas that imply them.

Every candidate is a strengthening: on every trajectory its robustness is at most the
original's (so a run that satisfies the candidate satisfies the formula). Checked here on
random formulas and random signals with the verifier's own semantics, for the structural
rules (stlqp.logic.planner) and for the ordering of visits (stlqp.logic.visits); then the
closed loop on planned missions, verified on the formula as written.
"""

from __future__ import annotations

import tomllib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stlqp.io.spec import parse_spec
from stlqp.logic.fragment import fragment_tasks
from stlqp.logic.planner import MAX_CANDIDATES, plan, planned_sets, to_nnf
from stlqp.logic.rewrite import rewrite
from stlqp.logic.schedule import build_schedule
from stlqp.logic.stl_formula import Always, And, Eventually, Interval, Not, Or, Predicate, Until
from stlqp.logic.stl_parse import parse
from stlqp.logic.stl_semantics import robustness
from stlqp.logic.visits import order_visits, resolve_untils
from stlqp.pipeline import run
from stlqp.sets.smooth import Ball

SETS = {"A": Ball([0.0, 0.0], 1.0), "B": Ball([5.0, 0.0], 1.0), "C": Ball([0.5, 0.0], 1.0)}


@pytest.mark.parametrize(
    "text, first, count",
    [
        ("G[0,5] A & F[0,3] B", "G[0,5] A & F[0,3] B", 1),  # in the fragment: itself
        ("F[0,5] (A | B)", "F[0,5] A", 2),
        ("F[0,5] A | G[0,2] B", "F[0,5] A", 2),
        ("A U[1,5] B", "A U[1,5] B", 4),  # its instant left to the ordering of visits, then b, 3, 1
        ("G[0,10] F[0,4] A", "F[4,4] A & F[8,8] A & F[12,12] A", 1),
        ("G[2,9] F[1,3] A", "F[5,5] A & F[7,7] A & F[9,9] A & F[11,11] A", 1),
        ("G[0,4] F[2,2] A", "G[2,6] A", 1),
        ("F[0,4] G[0,3] B", "G[4,7] B", 3),
        ("F[1,2] F[1,3] A", "F[2,5] A", 1),
        ("G[1,2] G[1,3] A", "G[2,5] A", 1),
        ("!F[0,3] A", "G[0,3] !A", 1),
        ("!(G[0,3] A & F[0,2] B)", "F[0,3] !A", 2),
        ("G[0,5] (A | B)", "G[0,5] (A | B)", 3),  # the union (one set after the rewrite), then each branch
        ("A", "G[0,0] A", 1),
        ("true & F[0,1] A", "F[0,1] A", 1),
    ],
)
def test_the_rules(text, first, count):
    candidates = plan(text, SETS)
    assert candidates[0].text == first
    assert len(candidates) == count
    for cand in candidates:  # every candidate is in the fragment after the exact rewrites
        fragment, sets = rewrite(cand.formula, SETS)
        fragment_tasks(resolve_untils(fragment), sets)
    if count == 1 and first in (text, "F[0,1] A"):  # in the fragment, or exact rewrites only
        assert candidates[0].steps == ()
    else:
        assert candidates[0].steps  # the rule is written down


def test_negation_normal_form_is_exact_on_random_signals():
    rng = np.random.default_rng(3)
    t = np.arange(0.0, 12.0, 0.25)
    for text in ["!(G[0,3] A & F[1,2] !B)", "!(A | !G[0,2] (B & C))", "!F[0,2] G[0,1] A"]:
        f = parse(text)
        for _ in range(20):
            sig = {n: rng.normal(size=t.size) for n in "ABC"}
            assert robustness(to_nnf(f), t, sig) == pytest.approx(robustness(f, t, sig))


# ---------------------------------------------------------------------------------- properties

NAMES = ("A", "B", "C")


def _interval(draw, lo=0, hi=4):
    a = draw(st.integers(lo, hi))
    return Interval(a, a + draw(st.integers(0, 3)))


@st.composite
def state_formulas(draw, depth=2):
    if depth == 0 or draw(st.booleans()):
        p = Predicate(draw(st.sampled_from(NAMES)))
        return Not(p) if draw(st.integers(0, 3)) == 0 else p
    parts = tuple(draw(state_formulas(depth - 1)) for _ in range(2))
    return And(*parts) if draw(st.booleans()) else Or(*parts)


@st.composite
def formulas(draw, depth=2):
    kind = draw(st.integers(0, 7 if depth else 1))
    if kind <= 1:
        op = Always if kind == 0 else Eventually
        return op(_interval(draw), draw(state_formulas()))
    if kind == 2:
        return And(draw(formulas(depth - 1)), draw(formulas(depth - 1)))
    if kind == 3:
        return Or(draw(formulas(depth - 1)), draw(formulas(depth - 1)))
    if kind == 4:  # patrol
        a = draw(st.integers(0, 3))
        c = draw(st.integers(0, 2))
        inner = Eventually(Interval(c, c + draw(st.integers(1, 3))), draw(state_formulas(1)))
        return Always(Interval(a, a + draw(st.integers(0, 6))), inner)
    if kind == 5:  # reach, then stay (or any temporal formula under F)
        return Eventually(_interval(draw), draw(formulas(depth - 1)))
    if kind == 6:
        return Until(_interval(draw), draw(state_formulas(1)), draw(formulas(depth - 1)))
    return Not(Always(_interval(draw), draw(state_formulas(1))))


@settings(max_examples=150, deadline=None)
@given(formula=formulas(), seed=st.integers(0, 2**32 - 1))
def test_every_candidate_implies_the_formula(formula, seed):
    """rho(candidate) <= rho(formula) on random signals: each candidate is a strengthening."""
    rng = np.random.default_rng(seed)
    candidates = plan(formula, SETS)
    assert 1 <= len(candidates) <= MAX_CANDIDATES
    horizon = max(c.formula.horizon() for c in candidates) + formula.horizon() + 1.0
    t = np.arange(0.0, horizon + 0.25, 0.25)  # every instant the rules choose lies on this grid
    for _ in range(4):
        # smooth-ish random signals, often positive so that candidates are sometimes satisfied
        sig = {n: np.cumsum(rng.normal(size=t.size)) * 0.3 + rng.normal() for n in NAMES}
        rho = robustness(formula, t, sig)
        for cand in candidates:
            assert robustness(cand.formula, t, sig) <= rho + 1e-12, (str(formula), cand.text)
            # an until left open, released at its deadline when no visit competes with it
            assert robustness(resolve_untils(cand.formula), t, sig) <= rho + 1e-12, (str(formula), cand.text)


@settings(max_examples=60, deadline=None)
@given(
    centres=st.lists(st.tuples(st.floats(-6, 6), st.floats(-6, 6)), min_size=3, max_size=3),
    windows=st.lists(st.tuples(st.integers(0, 4), st.integers(1, 6)), min_size=3, max_size=3),
    seed=st.integers(0, 2**32 - 1),
)
def test_ordered_visits_imply_the_formula(centres, windows, seed):
    sets = {n: Ball(list(c), 0.8) for n, c in zip(NAMES, centres)}
    text = " & ".join(f"F[{a},{a + w}] {n}" for n, (a, w) in zip(NAMES, windows))
    formula = parse(text)
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, 12.0, 0.01)
    for ordered in order_visits(formula, sets, initial_states=[[0.0, 0.0]]):
        for task in fragment_tasks(ordered.formula, sets):  # each window inside the original one
            (orig,) = [c for c in formula.args if c.child.name == task.set_name]
            assert orig.interval.start <= task.interval.start <= task.interval.end <= orig.interval.end
        for _ in range(3):
            # a random walk through the plane that sometimes passes the sets
            x = np.cumsum(rng.normal(size=(t.size, 2)), axis=0) * 0.05 + rng.uniform(-3, 3, size=2)
            sig = {n: -np.asarray(s.value(x)) for n, s in sets.items()}
            assert robustness(ordered.formula, t, sig) <= robustness(formula, t, sig) + 1e-12


@settings(max_examples=60, deadline=None)
@given(
    centres=st.lists(st.tuples(st.floats(-6, 6), st.floats(-6, 6)), min_size=3, max_size=3),
    windows=st.lists(st.tuples(st.integers(0, 4), st.integers(1, 6)), min_size=2, max_size=2),
    seed=st.integers(0, 2**32 - 1),
)
def test_ordered_untils_imply_the_formula(centres, windows, seed):
    """``A U[a,b] B`` ordered with a visit of ``C``: ``G[0,s] A & F[s',s] B`` implies the until."""
    sets = {n: Ball(list(c), 0.8 if n != "A" else 6.0) for n, c in zip(NAMES, centres)}
    (a1, w1), (a2, w2) = windows
    formula = parse(f"A U[{a1},{a1 + w1}] B & F[{a2},{a2 + w2}] C")
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, 12.0, 0.01)
    for ordered in order_visits(formula, sets, initial_states=[[0.0, 0.0]]):
        assert not any(isinstance(c, Until) for c in ordered.formula.args)  # the until got its instant
        for _ in range(3):
            x = np.cumsum(rng.normal(size=(t.size, 2)), axis=0) * 0.05 + rng.uniform(-3, 3, size=2)
            sig = {n: -np.asarray(s.value(x)) for n, s in sets.items()}
            assert robustness(ordered.formula, t, sig) <= robustness(formula, t, sig) + 1e-12


def test_an_until_is_released_at_its_visit_instant():
    # two doors closed until their keys, the goal behind both: the doors open at the keys' instants
    sets = {
        "K1": Ball([-4.0, 3.0], 0.8),
        "K2": Ball([-4.0, -3.0], 0.8),
        "goal": Ball([6.0, 0.0], 0.8),
        "D1": Ball([3.0, 0.0], 1.5),
        "D2": Ball([4.0, 0.0], 1.5),
    }
    formula = "!D1 U[0,15] K1 & !D2 U[0,15] K2 & F[0,15] goal"
    s = build_schedule(formula, sets, initial_states=[[0.0, 0.0]])
    assert s.passed and s.plan is not None
    kept = parse(s.plan.kept.formula)
    holds = {c.child.name: c.interval.end for c in kept.args if isinstance(c, Always)}
    visits = {c.child.name: c.interval for c in kept.args if isinstance(c, Eventually)}
    assert holds["not_D1"] == visits["K1"].end < 15 and holds["not_D2"] == visits["K2"].end < 15
    assert visits["goal"].start >= max(holds.values())  # the goal after both doors opened


def test_visits_that_can_share_a_point_are_not_ordered():
    near = {"A": Ball([0.0, 0.0], 1.0), "B": Ball([1.0, 0.0], 1.0)}
    assert order_visits(parse("F[0,5] A & F[0,5] B"), near) == ()
    s = build_schedule("F[0,5] A & F[0,5] B", near)
    assert s.plan is None  # as written


def test_a_visit_is_kept_out_of_a_hold_of_a_disjoint_set():
    # F[0,5] A overlaps the hold of B from t = 3: A must come first, with time to get to B
    sets = {"A": Ball([0.0, 0.0], 1.0), "B": Ball([5.0, 0.0], 1.0)}
    s = build_schedule("F[0,5] A & G[3,8] B", sets, initial_states=[[-3.0, 0.0]])
    assert s.passed
    assert s.plan is not None and "F[0,1] A" in s.plan.kept.formula, s.plan.kept.formula


def test_planned_sets_adds_what_the_rewrites_create():
    sets, used = planned_sets("F[0,5] ((A & C) | B) & G[0,5] !(B & C)", SETS)
    assert {"A_and_C", "not_B", "not_C"} <= set(sets)
    assert used[0] == "A_and_C"


# ---------------------------------------------------------------------------------- closed loop

SPEC = """
name = "planned"
[system]
model = "single_integrator"
state = ["x", "y"]
input = ["ux", "uy"]
[input_limits]
box = [[-3, 3], [-3, 3]]
[sets.arena]
box = {{ lower = [-6, -6], upper = [6, 6] }}
[sets.corridor]
box = {{ lower = [-6, -1], upper = [6, 1] }}
[sets.dock]
ball = {{ center = [4, 0], radius = 0.8 }}
[sets.A]
ball = {{ center = [-3, 3], radius = 0.8 }}
[sets.B]
ball = {{ center = [3, -4], radius = 0.8 }}
[spec]
formula = "{formula}"
[simulation]
t_final = {t_final}
x0 = [[-4.0, 0.0], [-2.0, 0.5]]
"""


@pytest.mark.parametrize(
    "formula, t_final, chosen",
    [
        # stay in the corridor until the dock, then reach A or B and stay there 2 s
        ("G[0,14] arena & corridor U[0,5] dock & F[5,10] G[0,2] (A | B)", 14.0, "G[0,5] corridor"),
        # A and B in any order within 8 s (disjoint: ordered), then the dock by 12
        ("G[0,12] arena & F[0,8] A & F[0,8] B & F[8,12] dock", 12.0, "F[0,"),
        # the dock closed until A and until B are visited, then the dock (as stlpy's DoorPuzzle);
        # with the witness instants 14, 7 and 0 alone no candidate had the dock after both
        ("G[0,14] arena & !dock U[0,14] A & !dock U[0,14] B & F[0,14] dock", 14.0, "G[0,"),
    ],
)
def test_planned_missions_are_satisfied_as_written(formula, t_final, chosen):
    problem = parse_spec(tomllib.loads(SPEC.format(formula=formula, t_final=t_final)), "planned.toml")
    results = run(problem, dt=0.02)
    for _, report in results:
        assert report.satisfied, (report.x0, report.robustness)
        assert report.robustness > 0.0
    from stlqp.pipeline import build

    _, schedule = build(problem)
    assert schedule.plan is not None and chosen in schedule.plan.kept.formula
    assert schedule.plan.original == str(problem.formula)
