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
