"""Checks that scale with the mission (issue 16, item 2): many sets evaluated on arrays, not point by point.

The depth of many sets is found on a working set grown from the violated
sets (constraint generation); its answer must be what the direct search on
all sets finds, and its witness must be exactly that deep in every set. The
relative degree's witness (each input visibly in ``L_g h`` at a sampled
state) must give the symbolic answer wherever it answers.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

import stlqp as sq
from stlqp.control.reldeg import relative_degree
from stlqp.logic.depth import DIRECT_SETS, _numeric_depth, intersection_depth, values_at


def _field(seed: int, count: int, spread: float = 6.0):
    rng = np.random.default_rng(seed)
    centres = rng.uniform(-spread, spread, size=(count, 2))
    radii = rng.uniform(0.3, 1.2, size=count)
    return [sq.Complement(sq.Ball(c, r)) for c, r in zip(centres, radii)]


@settings(max_examples=12, deadline=None)
@given(seed=st.integers(0, 10_000), count=st.integers(DIRECT_SETS + 1, 40))
@example(seed=393, count=23)  # the working set settled 0.08 shallower while it started only around the goal
def test_the_working_set_finds_the_depth_of_the_direct_search(seed, count):
    rng = np.random.default_rng(seed + 1)
    goal = sq.Ball(rng.uniform(-4, 4, size=2), float(rng.uniform(0.8, 2.5)))
    sets = [goal] + _field(seed, count)
    depth, x = intersection_depth(sets)
    # the witness: exactly that deep in every set (evaluated over all of them, not the working set)
    assert depth == pytest.approx(-float(values_at(sets, x[None, :]).max()), abs=1e-12)
    direct, _ = _numeric_depth(sets, seed=0, n_random=8)
    assert depth >= direct - 1e-6  # never worse than the search over all sets at once


def test_a_field_of_a_thousand_obstacles_with_a_clear_goal():
    sets = [sq.Ball([105.0, 0.0], 2.0).tightened(0.05)] + _field(0, 1000, spread=100.0)
    far = [s for s in sets[1:] if np.linalg.norm(s.inner.center - [105.0, 0.0]) > 4.0]
    depth, x = intersection_depth([sets[0]] + far)
    assert depth == pytest.approx(1.95) and np.allclose(x, [105.0, 0.0])


def test_values_at_evaluates_every_set_at_every_point():
    sets = _field(3, 5)
    points = np.random.default_rng(0).normal(size=(7, 2))
    expected = np.array([[float(s.value(p)) for p in points] for s in sets])
    np.testing.assert_allclose(values_at(sets, points), expected, rtol=0, atol=1e-14)


@pytest.mark.parametrize(
    "region",
    [
        sq.Ball([1.0, 2.0], 0.5),
        sq.Complement(sq.Ball([-3.0, 2.0], 0.5)).tightened(0.1),
        sq.Halfspace([1.0, -2.0], 0.3),
        sq.Ellipse([0.0, 0.0], [1.0, 3.0]),
    ],
)
def test_the_witness_gives_the_symbolic_answer(region):
    system = sq.single_integrator(2)
    witnessed, exact = relative_degree(region, system), relative_degree(region, system, witness=False)
    assert witnessed.method == "witnessed" and exact.method == "symbolic"
    assert (witnessed.degree, witnessed.inputs, witnessed.mixed) == (exact.degree, exact.inputs, exact.mixed)


@pytest.mark.parametrize("seed", range(6))
def test_the_depth_of_sets_on_a_few_coordinates_is_searched_there(seed):
    # two robots' goals and their separation in the stacked 8-D state of two double integrators: the
    # search runs on the 4 positions; the answer is the same as the search over the whole state,
    # and the point is as deep in the original sets
    from stlqp.sets.composed import OnCoordinates
    from stlqp.sets.separation import Separation

    rng = np.random.default_rng(seed)
    goals = [
        OnCoordinates(sq.Ball(rng.uniform(-2, 2, 2), float(rng.uniform(0.5, 1.5))), (0, 1), 8),
        OnCoordinates(sq.Box([-1.0, -1.0], [1.0, 1.0]), (4, 5), 8),
        Separation((0, 1), (4, 5), 0.3, 8),
    ]
    depth, point = intersection_depth(goals)
    whole, _ = _numeric_depth(goals, 0, 8)
    assert depth >= whole - 1e-6
    assert -values_at(goals, point[None, :])[:, 0].max() == pytest.approx(depth, abs=1e-9)
    # sets on the same coordinates keep their closed forms: a ball's depth is its radius, exactly
    ball = OnCoordinates(sq.Ball([1.0, 2.0], 0.7), (2, 3), 4)
    d, p = intersection_depth([ball, OnCoordinates(sq.Ball([1.0, 2.0], 5.0), (2, 3), 4)])
    assert d == pytest.approx(0.7, abs=1e-12) and p[2:] == pytest.approx([1.0, 2.0])


@pytest.mark.parametrize("seed", range(5))
def test_sets_on_disjoint_coordinates_have_the_least_of_their_depths(seed):
    # each robot's goal and arena on its own coordinates: max_x min_i -h_i = min over robots of each one's depth
    from stlqp.sets.composed import OnCoordinates

    rng = np.random.default_rng(seed)
    robots = 4
    sets, alone = [], []
    for r in range(robots):
        goal = sq.Ball(rng.uniform(-3, 3, 2), float(rng.uniform(0.2, 1.0)))
        arena = sq.Box([-2.0, -2.0], [2.0, 2.0])
        block = [
            OnCoordinates(goal, (2 * r, 2 * r + 1), 2 * robots),
            OnCoordinates(arena, (2 * r, 2 * r + 1), 2 * robots),
        ]
        sets += block
        alone.append(intersection_depth([goal, arena])[0])
    depth, point = intersection_depth(sets)
    assert depth == pytest.approx(min(alone), abs=1e-7)
    assert -values_at(sets, point[None, :])[:, 0].max() == pytest.approx(depth, abs=1e-9)


@pytest.mark.parametrize("seed", range(8))
def test_the_deepest_point_of_a_soft_polytope_is_found_without_the_search(seed):
    # damped Newton on the convex log-sum-exp against the numerical search (SLSQP and Nelder-Mead)
    from stlqp.logic.depth import _soft_polytope_deepest
    from stlqp.sets.smoothing import SoftMaxAffine

    rng = np.random.default_rng(seed)
    angles = np.sort(rng.uniform(0, 2 * np.pi, int(rng.integers(3, 8))))
    angles = np.linspace(0, 2 * np.pi, angles.size, endpoint=False) + rng.uniform(-0.3, 0.3, angles.size)
    normals = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    region = SoftMaxAffine(normals, rng.uniform(0.5, 2.0, angles.size), k=float(rng.uniform(2, 40)))
    found = _soft_polytope_deepest(region)
    assert found is not None
    depth, point = found
    searched, _ = _numeric_depth([region], 0, 8)
    assert depth >= searched - 1e-9
    assert -float(region.value(point[None, :])[0]) == pytest.approx(depth, abs=1e-12)
    assert intersection_depth([region.tightened(0.1)])[0] == pytest.approx(depth - 0.1, abs=1e-12)


def test_outsides_of_bounded_sets_meet_far_away_without_the_search():
    obstacles = [sq.Ball([float(i), 0.0], 0.4).complement() for i in range(5)] + [
        sq.Box([0.0, 2.0], [1.0, 3.0]).complement()
    ]
    depth, point = intersection_depth(obstacles)
    assert depth > 1e12  # what the checks report as unbounded
    assert -values_at(obstacles, point[None, :])[:, 0].max() == pytest.approx(depth)
