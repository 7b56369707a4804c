"""Formula -> phases: the paper's constructions, the fragment, and the assumption checks."""

import json
import math

import numpy as np
import pytest

from stlqp.control.controller import Controller
from stlqp.control.options import ControllerOptions
from stlqp.logic.schedule import (
    FragmentError,
    ScheduleError,
    UnknownSetError,
    build_schedule,
    check_schedule,
    fragment_tasks,
    intersection_depth,
)
from stlqp.logic.stl import parse
from stlqp.models.dynamics import single_integrator
from stlqp.sets.base import Complement, Tightened
from stlqp.sets.nonsmooth import Intersection, NormBall
from stlqp.sets.smooth import Ball, Ellipse, Halfspace

OPT = ControllerOptions()


def rows(schedule):
    """(start, end, keep names, [(reach name, deadline)]) per phase."""
    return [
        (p.start, p.end, [k.label for k in p.keep], [(r.label, r.deadline) for r in p.reach]) for p in schedule.phases
    ]


# ----------------------------------------------------------------- translation


def test_paper_chain_is_the_papers_construction():
    # Problem 3 with N = 3, t = (0, 2, 5, 9): on [t_i, t_i+1) keep S_i and S_s, reach S_i+1
    sets = {
        "Ss": Ball([0.0, 0.0], 20.0),
        "S0": Ball([0.0, 0.0], 2.0),
        "S1": Ball([3.0, 0.0], 2.0),
        "S2": Ball([6.0, 0.0], 2.0),
        "S3": Ball([9.0, 0.0], 2.0),
    }
    formula = "G[0,9] Ss & G[0,2] S0 & F[0,2] S1 & G[2,5] S1 & F[2,5] S2 & G[5,9] S2 & F[5,9] S3"
    s = build_schedule(formula, sets, OPT, initial_states=[[0.0, 0.0]])
    assert rows(s) == [
        (0.0, 2.0, ["Ss", "S0"], [("S1", 2.0)]),
        (2.0, 5.0, ["Ss", "S1"], [("S2", 5.0)]),
        (5.0, 9.0, ["Ss", "S2"], [("S3", 9.0)]),
    ]
    assert s.horizon == 9.0 and s.passed
    # the controller sets: targets tightened by margin, keep sets by margin / 2, goals exact
    p = s.phases[1]
    target, keep = p.reach[0].target, p.keep[1].region
    assert isinstance(target, Ball) and target.radius == pytest.approx(2.0 - 0.05)
    np.testing.assert_array_equal(target.center, [6.0, 0.0])
    assert p.reach[0].goal is sets["S2"]
    assert isinstance(keep, Ball) and keep.radius == pytest.approx(2.0 - 0.025)
    np.testing.assert_array_equal(keep.center, [3.0, 0.0])
    Controller(single_integrator(2), s.phases, options=OPT)  # the phases are usable as they are


def test_scenario2_phases():
    sets = {"S1": Ball([10, 5], 10), "S2": Ball([10, 0], 5)}
    s = build_schedule("F[5,15] S2 & G[5,15] S1", sets, OPT)
    assert rows(s) == [(0.0, 5.0, [], [("S1", 5.0)]), (5.0, 15.0, ["S1"], [("S2", 15.0)])]
    kinds = {t.text: (t.kind, t.reach_window, t.keep_window) for t in s.tasks}
    assert kinds == {
        "F[5,15] S2": ("F", (5.0, 15.0), None),
        "G[5,15] S1": ("G", (0.0, 5.0), (5.0, 15.0)),
    }
    assert [t.reach_key for t in s.reach_tasks()] == ["S2 by 15", "S1 by 5"]


def scenario3_sets():
    square = NormBall([0.0, 0.0], 2.0, p="inf")
    centres = {"C1": (-1.5, 1.5), "C2": (1.5, 1.5), "C3": (1.5, -1.5), "C4": (-1.5, -1.5)}
    sets = {name: NormBall(c, 0.5, p=1) for name, c in centres.items()}
    sets["Ss"] = Intersection([square, Complement(Ball([0.0, 0.0], 1.0))])
    return sets


def test_scenario3_sequential_reach_phases_keep_the_safe_set():
    sets = scenario3_sets()
    s = build_schedule("G[0,8] Ss & F[0,2] C2 & F[2,4] C3 & F[4,6] C4 & F[6,8] C1", sets, OPT)
    assert rows(s) == [
        (0.0, 2.0, ["Ss"], [("C2", 2.0)]),
        (2.0, 4.0, ["Ss"], [("C3", 4.0)]),
        (4.0, 6.0, ["Ss"], [("C4", 6.0)]),
        (6.0, 8.0, ["Ss"], [("C1", 8.0)]),
    ]
    assert s.passed
    assert {m.name for m in s.smoothed} == {"Ss", "C1", "C2", "C3", "C4"}
    # soundness of the margins: a point of a controller set is inside the exact set
    # by at least the tightening (smooth inner approximation + distance-like h)
    rng = np.random.default_rng(1)
    pts = rng.uniform(-2.2, 2.2, size=(20000, 2))
    for phase in s.phases:
        target, goal = phase.reach[0].target, phase.reach[0].goal
        inside = target.value(pts) <= 0
        assert inside.sum() > 50
        assert np.all(goal.value(pts[inside]) <= -0.05 + 1e-12)
        keep = phase.keep[0].region
        inside = keep.value(pts) <= 0
        assert np.all(sets["Ss"].value(pts[inside]) <= -0.025 + 1e-12)


def test_unbounded_always_gives_a_last_phase_to_infinity():
    sets = {"S1": Ball([0, 0], 1), "S2": Ellipse([0, 0], [9, 0.9])}
    s = build_schedule("G[0,inf) S2 & G[10,inf) S1", sets, OPT)
    assert rows(s) == [(0.0, 10.0, ["S2"], [("S1", 10.0)]), (10.0, math.inf, ["S2", "S1"], [])]
    assert s.horizon == math.inf and s.last_breakpoint == 10.0
    d = s.to_dict()
    json.dumps(d, allow_nan=False)
    assert d["phases"][1] == {"start": 10.0, "end": "inf", "keep": ["S2", "S1"], "reach": []}
    assert d["phases"][0]["reach"] == [{"set": "S1", "deadline": 10.0}]
    only_safe = build_schedule("G[0,inf) S2", sets, OPT)
    assert rows(only_safe) == [(0.0, math.inf, ["S2"], [])]


def test_merging_rules():
    A, B = Ball([0, 0], 3), Ball([1, 0], 3)
    sets = {"A": A, "B": B}
    # kept throughout: the F is implied by the keep row, no reach row
    assert rows(build_schedule("G[0,10] A & F[2,8] A", sets, OPT)) == [
        (0.0, 2.0, ["A"], []),
        (2.0, 8.0, ["A"], []),
        (8.0, 10.0, ["A"], []),
    ]
    # two reach rows of one set in one phase: the earlier deadline; then kept
    assert rows(build_schedule("F[0,10] A & G[5,15] A", sets, OPT)) == [
        (0.0, 5.0, [], [("A", 5.0)]),
        (5.0, 10.0, ["A"], []),
        (10.0, 15.0, ["A"], []),
    ]
    assert rows(build_schedule("F[0,10] A & F[0,5] A", sets, OPT)) == [
        (0.0, 5.0, [], [("A", 5.0)]),
        (5.0, 10.0, [], [("A", 10.0)]),
    ]
    # duplicates are merged
    assert rows(build_schedule("F[0,4] B & F[0,4] B & G[0,4] A & G[0,4] A", sets, OPT)) == [
        (0.0, 4.0, ["A"], [("B", 4.0)]),
    ]
    # a G whose reach phase already keeps the set: the state is in it at a
    assert rows(build_schedule("G[0,10] A & G[5,15] A", sets, OPT)) == [
        (0.0, 5.0, ["A"], []),
        (5.0, 10.0, ["A"], []),
        (10.0, 15.0, ["A"], []),
    ]


def test_deadlines_and_reach_windows():
    sets = {"A": Ball([0, 0], 3), "Ss": Ball([0, 0], 10), "B": Ball([1, 1], 3)}
    s = build_schedule("G[0,10] Ss & F[3,7] A & G[4,9] B & F[2,2] B", sets, OPT)
    # breakpoints 0, 2, 3, 4, 7, 9, 10
    tasks = {t.text: t for t in s.tasks}
    assert tasks["F[3,7] A"].reach_window == (3.0, 7.0)
    assert tasks["G[4,9] B"].reach_window == (3.0, 4.0)
    assert tasks["G[4,9] B"].keep_window == (4.0, 9.0)
    assert tasks["F[2,2] B"].reach_window == (0.0, 2.0)
    assert tasks["G[0,10] Ss"].initial and tasks["G[0,10] Ss"].reach_window is None
    deadline_checks = {c.name: c.margin for c in s.checks if c.name.startswith("deadline")}
    assert deadline_checks == {
        "deadline 'A by 7'": 4.0,
        "deadline 'B by 4'": 1.0,
        "deadline 'B by 2'": 2.0,
    }
    assert rows(s) == [
        (0.0, 2.0, ["Ss"], [("B", 2.0)]),
        (2.0, 3.0, ["Ss"], []),
        (3.0, 4.0, ["Ss"], [("A", 7.0), ("B", 4.0)]),
        (4.0, 7.0, ["Ss", "B"], [("A", 7.0)]),
        (7.0, 9.0, ["Ss", "B"], []),
        (9.0, 10.0, ["Ss"], []),
    ]
    # F[0,0] and G[0,0] ask for x(0) only
    t0 = fragment_tasks("F[0,0] A & G[0,0] B")
    assert all(t.initial and t.reach_window is None and t.keep_window is None for t in t0)


def test_describe_mentions_phases_and_gains():
    sets = {"S1": Ball([10, 5], 10), "S2": Ball([10, 0], 5)}
    text = build_schedule("F[5,15] S2 & G[5,15] S1", sets, OPT).describe()
    # tight rule: a1 = a2 = mu pi / (2 T), settling bound exactly T
    a5 = 5 * math.pi / 10
    assert f"S1 by 5 (T = 5: a1 = {a5:.4g}, a2 = {a5:.4g}, settling bound 5)" in text
    a10 = 5 * math.pi / 20
    assert f"S2 by 15 (T = 10: a1 = {a10:.4g}, a2 = {a10:.4g}, settling bound 10)" in text
    assert "phase 2 [5, 15)" in text and "keep   S1" in text
    assert "[ok]" in text and "FAIL" not in text
    # paper rule: a1 (g1 - 1) = a2 (1 - g2) = 2 / T with g = 1 +- 1/5, T = 5: a1 = a2 = 2
    paper = build_schedule("F[5,15] S2 & G[5,15] S1", sets, ControllerOptions(gains="paper")).describe()
    assert "S1 by 5 (T = 5: a1 = 2, a2 = 2" in paper


# ----------------------------------------------------------------- fragment


@pytest.mark.parametrize(
    "formula, offending, says",
    [
        ("F[0,inf) A", "F[0,inf) A", "has no deadline"),
        ("G[0,5] A & G[0,inf) F[0,1] A", "G[0,inf) F[0,1] A", "unbounded window"),
        ("G[0,5] F[0,inf) A", "G[0,5] F[0,inf) A", "no deadline"),
        ("G[0,5] (A U[0,1] B)", "G[0,5] (A U[0,1] B)", "G over until"),
        ("F[0,2] B & !(A U[0,5] B)", "!(A U[0,5] B)", "negated until"),
        ("(G[0,1] A) U[0,5] B", "G[0,1] A U[0,5] B", "temporal left side"),
        ("G[0,1000] F[0,1] A", "G[0,1000] F[0,1] A", "1000 visits"),
        ("A U[0,inf) B", "A U[0,inf) B", "no deadline"),
        ("G[0,5] A & false", "G[0,5] A & false", "the formula is false"),
    ],
)
def test_planner_refusals_name_the_construct(formula, offending, says):
    sets = {"A": Ball([0, 0], 1), "B": Ball([0, 0], 2)}
    with pytest.raises(FragmentError) as info:
        build_schedule(formula, sets, OPT)
    message = str(info.value)
    assert f"conjunct '{offending}'" in message, message
    assert says in message, message
    assert info.value.conjunct == offending
    assert isinstance(info.value, ValueError)
    with pytest.raises(FragmentError):
        build_schedule(parse(formula), sets, OPT)


def test_fragment_tasks_still_refuse_what_the_planner_rewrites():
    # the fragment itself is unchanged: the planner sits in front of it
    for formula in ("F[0,5] (A | B)", "A U[0,5] B", "G[0,5] F[0,1] A", "G[0,5] A & A"):
        with pytest.raises(FragmentError) as info:
            fragment_tasks(formula)
        assert "only G[a,b] NAME and F[a,b] NAME" in str(info.value)


@pytest.mark.parametrize(
    "formula, tasks",
    [
        ("G[0,5] !A", ["G[0,5] not_A"]),
        ("true & F[0,2] B", ["F[0,2] B"]),
        ("G[0,5] (A & B)", ["G[0,5] A", "G[0,5] B"]),
        ("F[0,5] (A & B)", ["F[0,5] A_and_B"]),
    ],
)
def test_what_the_rewrites_bring_into_the_fragment(formula, tasks):
    # refused before (stlqp.logic.rewrite; tests/test_rewrite.py)
    sets = {"A": Ball([0, 0], 1), "B": Ball([0.5, 0], 2)}
    schedule = build_schedule(formula, sets, OPT)
    assert [t.text for t in schedule.tasks] == tasks


def test_unknown_set_names_the_predicate_and_the_known_sets():
    sets = {"S1": Ball([10, 5], 10), "S2": Ball([10, 0], 5)}
    with pytest.raises(UnknownSetError, match=r"unknown set 'S3'; known sets: S1, S2") as info:
        build_schedule("F[5,15] S3 & G[5,15] S1", sets, OPT)
    assert "conjunct 'F[5,15] S3'" in str(info.value)
    assert isinstance(info.value, ValueError)


def test_mixed_dimensions_and_bad_margin():
    with pytest.raises(ValueError, match="different dimensions"):
        build_schedule("G[0,1] A & F[0,1] B", {"A": Ball([0, 0], 1), "B": Ball([0, 0, 0], 1)}, OPT)
    with pytest.raises(ValueError, match="margin"):
        build_schedule("F[0,1] A", {"A": Ball([0, 0], 1)}, OPT, margin=-0.1)


# ----------------------------------------------------------------- checks


def test_non_intersecting_chain_is_refused_with_the_margin():
    # keep A (radius 1 - 0.2/2) while reaching B (radius 1 - 0.2), centres 4 apart
    sets = {"A": Ball([0.0, 0.0], 1.0), "B": Ball([4.0, 0.0], 1.0)}
    expected = (0.9 + 0.8 - 4.0) / 2  # closed form (r1 + r2 - |c1 - c2|) / 2 = -1.15
    with pytest.raises(ScheduleError) as info:
        build_schedule("G[0,5] A & F[0,5] B", sets, OPT, margin=0.2)
    message = str(info.value)
    # the message names the conjuncts and the gap (a distance: twice the depth for two balls)
    assert (
        "phase [0, 5): reach 'B' (F[0,5] B) does not meet keep 'A' (G[0,5] A): a gap of 2.3 between them (depth -1.15)"
    ) in message
    (failed,) = info.value.failed
    assert failed.margin == pytest.approx(expected, abs=1e-12)
    assert not failed.passed
    # the witness is the midpoint of the gap, where both are missed by 1.15
    w = np.array(failed.witness)
    assert Ball([0.0, 0.0], 0.9).value(w) == pytest.approx(-expected)
    assert Ball([4.0, 0.0], 0.8).value(w) == pytest.approx(-expected)
    # check=False keeps the schedule; check_schedule reports without raising
    s = build_schedule("G[0,5] A & F[0,5] B", sets, OPT, margin=0.2, check=False)
    assert [c.passed for c in s.failed_checks] == [False]
    checks = check_schedule("G[0,5] A & F[0,5] B", sets, OPT, margin=0.2)
    assert sum(not c.passed for c in checks) == 1
    # closer balls pass with the closed-form depth
    near = {"A": Ball([0.0, 0.0], 1.0), "B": Ball([1.5, 0.0], 1.0)}
    s = build_schedule("G[0,5] A & F[0,5] B", near, OPT, margin=0.2)
    (c,) = [c for c in s.checks if "meets" in c.message]
    assert c.margin == pytest.approx((0.9 + 0.8 - 1.5) / 2)


def test_reach_targets_of_one_phase_must_share_a_point():
    # both rows run together and a reached target is held: disjoint targets cannot both be met;
    # at one instant the planner cannot order them either
    sets = {"A": Ball([0.0, 0.0], 1.0), "B": Ball([5.0, 0.0], 1.0), "Ss": Ball([2.5, 0.0], 10.0)}
    with pytest.raises(
        ScheduleError,
        match=r"reach targets 'A' \(F\[5,5\] A\), 'B' \(F\[5,5\] B\) .* have no common point: no point within",
    ):
        build_schedule("G[0,5] Ss & F[5,5] A & F[5,5] B", sets, OPT)


def test_disjoint_visits_in_one_window_are_ordered():
    sets = {"A": Ball([0.0, 0.0], 1.0), "B": Ball([5.0, 0.0], 1.0), "Ss": Ball([2.5, 0.0], 10.0)}
    s = build_schedule("G[0,5] Ss & F[0,5] A & F[0,5] B", sets, OPT, initial_states=[[-2.0, 0.0]])
    assert s.passed and s.plan is not None
    # as written, A and B are reached in one phase and do not meet: ruled out without its checks
    assert s.plan.ruled_out == 1 and s.plan.to_dict()["ruled_out"] == 1
    unchecked = build_schedule("G[0,5] Ss & F[5,5] A & F[5,5] B", sets, OPT, check=False)
    assert len(unchecked.failed_checks) == 1  # when nothing else is left, it is checked, and fails
    # from (-2, 0): A is 1 away, then B 4 further: A first, the window split 1 : 4
    assert s.plan.kept.formula == "G[0,5] Ss & F[0,1] A & F[1,5] B"
    assert s.plan.kept.steps == ("visits in one window ordered: A by 1, then B by 5",)
    for phase in s.phases:  # never both reach rows at once
        assert len(phase.reach) <= 1
    assert s.to_dict()["plan"]["formula"] == s.plan.kept.formula
    assert "planned: 'G[0,5] Ss & F[0,5] A & F[0,5] B'" in s.describe()


def test_empty_target_after_tightening_is_reported():
    sets = {"A": Ball([0.0, 0.0], 0.04)}
    with pytest.raises(ScheduleError, match=r"reach target 'A' \(tightened by 0.05\) is empty after tightening"):
        build_schedule("F[0,5] A", sets, OPT)
    s = build_schedule("F[0,5] A", sets, OPT, check=False)
    (c,) = [c for c in s.checks if c.name.startswith("target 'A'")]
    assert c.margin == pytest.approx(0.04 - 0.05)


def test_initial_state_checks():
    sets = {"Ss": Ball([0.0, 0.0], 2.0), "A": Ball([1.0, 0.0], 0.5)}
    s = build_schedule("G[0,10] Ss & F[0,5] A", sets, OPT, initial_states=[[0.0, 0.0]])
    (c,) = [c for c in s.checks if c.name.startswith("x0")]
    assert c.passed and c.margin == pytest.approx(2.0)
    with pytest.raises(ScheduleError, match=r"initial state \(3, 0\) is outside 'Ss' by 1"):
        build_schedule("G[0,10] Ss & F[0,5] A", sets, OPT, initial_states=[[3.0, 0.0]])


def test_a_ball_deep_inside_the_others_has_its_own_depth_without_a_search():
    # a goal ball inside an arena box, away from an obstacle: the ball's radius at its centre,
    # the numerical search's answer too (and the shortcut is not taken where the ball reaches out)
    from stlqp.logic.depth import _deepest_inside_the_others, _numeric_depth
    from stlqp.sets.nonsmooth import Box

    rng = np.random.default_rng(8)
    taken = 0
    for _ in range(12):
        centre, radius = rng.uniform(-2.9, 2.9, size=2), float(rng.uniform(0.2, 1.5))
        sets = [
            Box([-3.0, -3.0], [3.0, 3.0]),
            Complement(Ball([2.5, -2.5], 0.5)),
            Tightened(Ball(centre, radius), 0.05),
        ]
        numeric, _ = _numeric_depth(sets, seed=0, n_random=8)
        shortcut = _deepest_inside_the_others(sets)
        depth, x = intersection_depth(sets)
        assert depth == pytest.approx(numeric, abs=1e-6)
        if shortcut is not None:
            taken += 1
            assert shortcut[0] == pytest.approx(radius - 0.05) and np.allclose(shortcut[1], centre)
        else:  # the ball leaves the box or meets the obstacle's neighbourhood: the search found less
            assert numeric < radius - 0.05 + 1e-9
    assert 0 < taken < 12


def test_the_depth_of_a_box_or_a_polyhedral_norm_ball_is_its_inradius_at_its_centre():
    from stlqp.logic.depth import _numeric_depth
    from stlqp.sets.nonsmooth import Box

    rng = np.random.default_rng(4)
    for _ in range(6):
        c, half = rng.uniform(-2.0, 2.0, size=3), rng.uniform(0.2, 1.5, size=3)
        for region, inradius in [
            (Box(c - half, c + half), half.min()),
            (NormBall(c, half[0], 1), half[0] / np.sqrt(3)),
            (NormBall(c, half[0], "inf"), half[0]),
            (Tightened(Box(c - half, c + half), 0.1), half.min() - 0.1),
        ]:
            depth, x = intersection_depth([region])
            assert depth == pytest.approx(inradius) and np.allclose(x, c)
            assert _numeric_depth([region], seed=0, n_random=8)[0] == pytest.approx(depth, abs=1e-6)


def test_intersection_depth_numeric_matches_closed_forms():
    from stlqp.logic.depth import _numeric_depth

    rng = np.random.default_rng(3)
    for _ in range(6):
        c1, c2 = rng.uniform(-3, 3, size=(2, 2))
        r1, r2 = rng.uniform(0.3, 2.0, size=2)
        exact, _ = intersection_depth([Ball(c1, r1), Ball(c2, r2)])
        assert exact == pytest.approx(min((r1 + r2 - np.linalg.norm(c1 - c2)) / 2, r1, r2))
        numeric, x = _numeric_depth([Ball(c1, r1), Ball(c2, r2)], seed=0, n_random=8)
        assert numeric == pytest.approx(exact, abs=1e-6)
    # a ball inside another: the small ball's radius, at its centre
    depth, x = intersection_depth([Ball([0.0, 0.0], 3.0), Ball([0.5, 0.0], 1.0)])
    assert depth == pytest.approx(1.0)
    np.testing.assert_allclose(x, [0.5, 0.0])
    # one ellipse: its smallest semi-axis; tightened
    assert intersection_depth([Tightened(Ellipse([1, 2], [3, 0.5]), 0.1)])[0] == pytest.approx(0.4)
    # ellipse and half-space, against a fine grid
    sets = [Ellipse([0.0, 0.0], [2.0, 1.0]), Halfspace([1.0, 1.0], 1.5)]
    depth, x = intersection_depth(sets)
    g = np.stack(np.meshgrid(np.linspace(-2, 2, 801), np.linspace(-1, 1, 401)), axis=-1).reshape(-1, 2)
    grid = (-np.max(np.stack([s.value(g) for s in sets]), axis=0)).max()
    assert depth >= grid - 1e-9
    assert depth <= grid + 5e-3
    # the witness realises the depth
    assert -max(float(s.value(x)) for s in sets) == pytest.approx(depth, abs=1e-12)


def test_describe_paper_formulation_shows_the_gain_lower_bounds():
    sets = {"S1": Ball([10, 5], 10), "S2": Ball([10, 0], 5)}
    text = build_schedule("F[5,15] S2 & G[5,15] S1", sets, ControllerOptions(formulation="paper")).describe()
    assert "S1 by 5 (T = 5: a1 >= 2, a2 >= 2 (free in QP u P2)" in text


class _Kinked(Ball):
    """A ball flagged non-smooth, of a kind smoothing has no construction for."""

    smooth = False


def test_non_smooth_set_without_a_smooth_approximation_is_a_clear_error(monkeypatch):
    sets = {"K": _Kinked([0.0, 0.0], 1.0)}
    with pytest.raises(ValueError, match=r"set 'K' .* is not smooth and has no usable smooth inner approximation"):
        build_schedule("F[0,1] K", sets, OPT)
    # smoothing unavailable (e.g. a partial install): named in the error, not an ImportError
    import sys

    monkeypatch.setitem(sys.modules, "stlqp.sets.smoothing", None)
    with pytest.raises(ValueError, match=r"set 'K' .* is not smooth and stlqp.sets.smoothing is not available"):
        build_schedule("F[0,1] K", sets, OPT)
    # smooth sets never need it
    build_schedule("F[0,1] B", {"B": Ball([0.0, 0.0], 1.0)}, OPT)


#: Every public name stlqp.logic.schedule defined before fragment, checks and depth were split off.
SCHEDULE_NAMES = (
    "Check FRAGMENT_TEXT FragmentError MAX_TIME Schedule ScheduleError SmoothedSet Task UnknownSetError "
    "build_schedule check_schedule fragment_tasks intersection_depth"
).split()


def test_the_old_module_path_offers_every_name_of_the_split_modules():
    import stlqp.logic.checks as checks_module
    import stlqp.logic.depth as depth_module
    import stlqp.logic.fragment as fragment_module
    import stlqp.logic.schedule as schedule_module

    for name in SCHEDULE_NAMES:
        value = getattr(schedule_module, name)
        homes = [m for m in (fragment_module, checks_module, depth_module) if name in m.__all__]
        assert len(homes) <= 1, name
        assert all(getattr(m, name) is value for m in homes), name
