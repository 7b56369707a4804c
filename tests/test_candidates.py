"""The memo's disjointness: the quick exact answers agree with the numerical search."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import stlqp.logic.candidates as candidates
from stlqp.logic.candidates import SetMemo
from stlqp.logic.depth import intersection_depth
from stlqp.sets.base import Complement
from stlqp.sets.nonsmooth import Box
from stlqp.sets.smooth import Ball


def _no_search(monkeypatch):
    def refuse(*args, **kwargs):
        raise AssertionError("the numerical search ran")

    monkeypatch.setattr(candidates, "intersection_depth", refuse)


def test_outsides_of_bounded_sets_always_meet_without_a_search(monkeypatch):
    _no_search(monkeypatch)
    memo = SetMemo(0.05)
    a, b = Complement(Box([0, 0], [2, 2])), Complement(Ball([5.0, 0.0], 3.0))
    assert memo.disjoint("a", a, "b", b) is False


def test_boxes_apart_or_overlapping_by_less_than_twice_the_margin_are_disjoint(monkeypatch):
    _no_search(monkeypatch)
    memo = SetMemo(0.05)
    assert memo.disjoint("a", Box([0, 0], [1, 1]), "b", Box([2, 0], [3, 1])) is True
    # they overlap by 0.08 < 2 * 0.05 in x: no point 0.05 deep in both
    assert memo.disjoint("c", Box([0, 0], [1, 1]), "d", Box([0.92, 0], [2, 1])) is True


@settings(max_examples=80, deadline=None)
@given(
    corners=st.lists(st.tuples(st.floats(-3, 3), st.floats(-3, 3)), min_size=2, max_size=2),
    sizes=st.lists(st.tuples(st.floats(0.05, 2), st.floats(0.05, 2)), min_size=2, max_size=2),
    outside=st.booleans(),
)
def test_the_memo_agrees_with_the_depth(corners, sizes, outside):
    """Boxes (one maybe an obstacle's outside): disjoint exactly when the common depth is <= margin."""
    margin = 0.05
    boxes = [Box(list(c), [c[0] + s[0], c[1] + s[1]]) for c, s in zip(corners, sizes)]
    first = Complement(boxes[0]) if outside else boxes[0]
    depth, _ = intersection_depth([first, boxes[1]])
    if abs(depth - margin) < 1e-6:
        return  # on the edge: either answer is right
    assert SetMemo(margin).disjoint("a", first, "b", boxes[1]) is (not depth > margin)


def test_two_boxes_depth_in_closed_form():
    # the intersection [0.5,1] x [0,1] of two unit boxes: depth 0.25 (half its smaller side)
    depth, point = intersection_depth([Box([0, 0], [1, 1]), Box([0.5, 0], [1.5, 1])])
    assert depth == pytest.approx(0.25, abs=1e-6)
    assert np.all(np.abs(point - [0.75, 0.5]) <= [1e-4, 0.25 + 1e-6])


def test_sets_of_a_double_integrators_positions_are_decided_in_the_positions(monkeypatch):
    # boxes on (x, y) of a state (x, y, vx, vy): unbounded in the velocities, so their own bounding
    # boxes say nothing; their restrictions to (x, y) are decided without a search, as in the plane
    from stlqp.sets.composed import OnCoordinates

    _no_search(monkeypatch)
    memo = SetMemo(0.05)

    def on(region):
        return OnCoordinates(region, (0, 1), 4)

    assert on(Box([0, 0], [1, 1])).bounding_box() is None
    assert memo.disjoint("a", on(Box([0, 0], [1, 1])), "b", on(Box([2, 0], [3, 1]))) is True
    assert memo.disjoint("c", on(Box([0, 0], [1, 1])), "d", on(Box([0.92, 0], [2, 1]))) is True
    assert memo.disjoint("e", Complement(on(Box([0, 0], [1, 1]))), "f", on(Complement(Ball([5.0, 0.0], 3.0)))) is False


@settings(max_examples=40, deadline=None)
@given(
    corners=st.lists(st.tuples(st.floats(-3, 3), st.floats(-3, 3)), min_size=2, max_size=2),
    sizes=st.lists(st.tuples(st.floats(0.05, 2), st.floats(0.05, 2)), min_size=2, max_size=2),
)
def test_the_memo_on_positions_agrees_with_the_depth_in_the_plane(corners, sizes):
    from stlqp.sets.composed import OnCoordinates

    margin = 0.05
    boxes = [Box(list(c), [c[0] + s[0], c[1] + s[1]]) for c, s in zip(corners, sizes)]
    depth, _ = intersection_depth(boxes)
    if abs(depth - margin) < 1e-6:
        return
    lifted = [OnCoordinates(b, (0, 1), 4) for b in boxes]
    assert SetMemo(margin).disjoint("a", lifted[0], "b", lifted[1]) is (not depth > margin)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), count=st.integers(1, 25), margin=st.floats(0.0, 0.5))
def test_pairs_decided_together_are_the_pairs_decided_one_by_one(seed, count, margin):
    """sure_to_fail asks SetMemo.any_disjoint for each set against the others: the pairs a ball chain's
    value at the first set's centre decides are found together; the answer, and every pair's entry in
    the memo, are those of disjoint asked pair by pair."""
    from stlqp.data.phases import KeepTask, Phase, ReachTask
    from stlqp.logic.candidates import sure_to_fail
    from stlqp.sets.smooth import Ball, Ellipse

    rng = np.random.default_rng(seed)
    sets = {}
    for k in range(count):
        ball = Ball(rng.uniform(-6.0, 6.0, size=2), float(rng.uniform(0.2, 2.0)))
        sets[f"o{k}"] = Complement(ball) if k % 3 else ball
    sets["goal"] = Ball(rng.uniform(-6.0, 6.0, size=2), float(rng.uniform(0.5, 3.0)))
    sets["zone"] = Ellipse(rng.uniform(-2.0, 2.0, size=2), [3.0, 1.5])
    keep = tuple(KeepTask(s, name) for name, s in sets.items() if name != "goal")
    phases = [Phase(0.0, 5.0, keep, (ReachTask(sets["goal"], 5.0, "goal"),))]

    def pair_by_pair(memo, a, set_a, others):
        return any(memo.disjoint(a, set_a, b, set_b) for b, set_b in others)

    together, alone = SetMemo(margin), SetMemo(margin)
    found = sure_to_fail(phases, sets, together)
    with pytest.MonkeyPatch.context() as m:
        m.setattr(SetMemo, "any_disjoint", pair_by_pair)
        expected = sure_to_fail(phases, sets, alone)
    assert found == expected
    for key, (_, _, result) in together._disjoint.items():
        fresh = SetMemo(margin)
        assert result == fresh.disjoint(
            key[0], sets[key[0]] if key[0] != "goal" else sets["goal"], key[1], sets[key[1]]
        )


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), robots=st.integers(2, 4), margin=st.floats(0.0, 0.6))
def test_sets_on_disjoint_coordinates_are_decided_by_each_sets_own_depth_found_once(seed, robots, margin):
    """A team's goals (balls on one robot's position) and separations (two robots' positions): a pair on
    disjoint coordinates is decided by the lesser of the two sets' own depths, each found once, with
    the answer of the search over the pair; a pair on common coordinates still searches the pair."""
    from stlqp.sets.base import Tightened
    from stlqp.sets.composed import OnCoordinates
    from stlqp.sets.separation import Separation

    rng = np.random.default_rng(seed)
    n = 2 * robots
    sets = {}
    for i in range(robots):
        goal = OnCoordinates(Ball(rng.uniform(-5.0, 5.0, size=2), float(rng.uniform(0.05, 1.0))), (2 * i, 2 * i + 1), n)
        sets[f"goal{i}"] = Tightened(goal, float(rng.uniform(0.0, 0.3))) if i % 2 else goal
        for j in range(i + 1, robots):
            sets[f"apart{i}{j}"] = Separation((2 * i, 2 * i + 1), (2 * j, 2 * j + 1), float(rng.uniform(0.2, 1.0)), n)
    asked: list[list[str]] = []
    names = {id(s): name for name, s in sets.items()}

    def counted(regions, **kwargs):
        asked.append(sorted(names.get(id(r), "?") for r in regions))
        return intersection_depth(regions, **kwargs)

    memo = SetMemo(margin)
    with pytest.MonkeyPatch.context() as m:
        m.setattr(candidates, "intersection_depth", counted)
        found = {(a, b): memo.disjoint(a, sets[a], b, sets[b]) for a in sets for b in sets if a < b}
    for (a, b), result in found.items():
        assert result is (not intersection_depth([sets[a], sets[b]])[0] > margin), (a, b)
    singles = [q[0] for q in asked if len(q) == 1]
    assert len(singles) == len(set(singles))  # each set's own depth once
    assert all(len(q) == 1 or not _apart(q[0], q[1]) for q in asked)  # pairs on disjoint coordinates: no pair search


def _apart(a: str, b: str) -> bool:
    """Whether two of the test's sets (``goal<i>``, ``apart<i><j>``) are on no common robot."""

    def robots(name: str) -> set[str]:
        return {name[4:]} if name.startswith("goal") else set(name[5:])

    return robots(a).isdisjoint(robots(b))
