"""Distances inside what the state keeps (stlqp.logic.geodesic), and the plans that use them.

Checked against closed forms: in free space the detour is the straight distance itself; around
a wall the grid's way lies between the exact shortest way (through the wall's corners) and the
grid's stretch of it; a target enclosed by what is kept is unreachable; the ordering of visits
goes for a key before the goal its door closes; the planner's preference sees a wall. The grid's
own Dijkstra gives SciPy's distances bit for bit.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stlqp.core.grid import GridGraph, grid_edges, grid_points
from stlqp.logic.geodesic import GRID_STRETCH, UNREACHABLE, KeptDistances
from stlqp.logic.stl import parse
from stlqp.logic.visits import order_visits
from stlqp.sets.base import Complement
from stlqp.sets.nonsmooth import Box
from stlqp.sets.smooth import Ball

WALL = Box([-0.1, -1.5], [0.1, 1.5])
ARENA = Box([-4.0, -4.0], [4.0, 4.0])


def _field(*kept):
    return KeptDistances(list(kept), (np.array([-4.0, -4.0]), np.array([4.0, 4.0])))


def test_in_free_space_the_detour_is_the_straight_distance():
    field = _field(ARENA)
    rng = np.random.default_rng(2)
    for _ in range(20):
        x, c = rng.uniform(-3.0, 3.0, size=(2, 2))
        target = Ball(c, 0.4)
        straight = max(float(np.linalg.norm(x - c)) - 0.4, 0.0)
        way = field.to_set(x, target)
        assert way is not None and straight - 1e-9 <= way <= GRID_STRETCH[2] * straight + 2 * field.spacing * math.sqrt(
            2
        )
        assert field.detour(x, target, straight) == straight


def test_around_a_wall_the_way_is_the_shortest_way_through_its_corners():
    field = _field(ARENA, Complement(WALL))
    start, target = np.array([-2.0, 0.0]), Ball([2.0, 0.0], 0.3)
    corners = [np.array([-0.1, 1.5]), np.array([0.1, 1.5])]
    exact = (
        np.linalg.norm(corners[0] - start)
        + np.linalg.norm(corners[1] - corners[0])
        + np.linalg.norm(np.array([2.0, 0.0]) - corners[1])
        - 0.3
    )
    way = field.to_set(start, target)
    assert way is not None
    assert exact - field.spacing <= way <= GRID_STRETCH[2] * exact + 2 * field.spacing * math.sqrt(2)
    straight = 3.7
    assert field.detour(start, target, straight) == way > straight  # longer than the grid explains


def test_a_target_enclosed_by_what_is_kept_is_unreachable_and_unknown_grids_say_none():
    target = Ball([2.0, 0.0], 0.3)
    # a fence of four boxes around the target: kept is the outside of each
    frame = [
        Box([1.0, -1.0], [3.0, -0.8]),
        Box([1.0, 0.8], [3.0, 1.0]),
        Box([1.0, -1.0], [1.2, 1.0]),
        Box([2.8, -1.0], [3.0, 1.0]),
    ]
    fenced = _field(ARENA, *[Complement(b) for b in frame])
    assert fenced.to_set(np.array([-2.0, 0.0]), target) == UNREACHABLE
    # no free node inside the target, a start off the grid, a state of four coordinates: no answer
    assert _field(ARENA, Complement(Ball([2.0, 0.0], 0.5))).to_set(np.array([-2.0, 0.0]), target) is None
    assert _field(ARENA).to_set(np.array([9.0, 9.0]), target) is None
    assert KeptDistances.around([Complement(Ball(np.zeros(4), 1.0))], np.zeros((1, 4)), []) is None


def test_a_key_comes_before_the_goal_its_door_closes():
    # the goal lies behind a door that stays closed until the key; straight, the goal is nearer
    sets = {
        "goal": Box([2.5, -0.5], [3.5, 0.5]),
        "door": Box([1.5, -4.0], [1.9, 4.0]),
        "key": Box([-3.5, 2.5], [-2.5, 3.5]),
        "arena": ARENA,
    }
    sets["not_door"] = Complement(sets["door"])
    formula = parse("G[0,20] arena & not_door U[0,20] key & F[0,20] goal")
    ordered = order_visits(formula, sets, initial_states=[[0.0, 0.0]])
    assert (
        ordered
        and "key by" in ordered[0].steps[0]
        and ordered[0].steps[0].index("key") < ordered[0].steps[0].index("goal")
    )
    goal_first = [o for o in ordered if o.steps[0].index("goal") < o.steps[0].index("key")]
    assert all(o.ratio < 1e-6 for o in goal_first)  # the goal's leg is unreachable with the door closed


def test_a_double_integrator_measures_its_legs_in_its_positions():
    # stlpy's DoorPuzzle boxes on the positions of (x, y, vx, vy), a velocity box kept too: the grid is
    # made in (x, y) from the obstacles' and doors' outsides (the velocity box is another group of
    # coordinates) and gives the single integrator's distances
    from pathlib import Path

    from stlqp.io.spec import load_spec
    from stlqp.logic.geodesic import KeptDistances, ProjectedDistances
    from stlqp.sets.composed import OnCoordinates
    from stlqp.sets.nonsmooth import Box

    planar = load_spec(Path(__file__).resolve().parents[1] / "examples" / "stlpy_door_puzzle.toml")
    names = ["not_O1", "not_O2", "not_O3", "not_O4", "not_O5", "not_D1", "not_D2"]
    x0 = np.array(planar.x0)
    flat = KeptDistances.around([planar.sets[n] for n in names], x0, list(planar.sets.values()))

    def lifted(region):
        return OnCoordinates(region, (0, 1), 4)

    speed = OnCoordinates(Box([-1.0, -1.0], [1.0, 1.0]), (2, 3), 4)
    kept = [lifted(planar.sets[n]) for n in names] + [speed]
    joined = [lifted(s) for s in planar.sets.values()] + [speed]
    x0_4 = np.hstack([x0, np.zeros((len(x0), 2))])
    field = KeptDistances.around(kept, x0_4, joined)
    assert isinstance(field, ProjectedDistances) and field.used == (0, 1)
    for name in ("goal", "K1", "K2"):
        target = planar.sets[name]
        assert field.to_set(x0_4[0], lifted(target)) == pytest.approx(flat.to_set(x0[0], target))
    assert field.to_set(x0_4[0], speed) is None  # a set of other coordinates: no answer from the grid


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), dim=st.sampled_from([2, 3]), blocked=st.floats(0.0, 0.6))
def test_grid_distances_are_scipys_dijkstra_bit_for_bit(seed, dim, blocked):
    """The grid's Dijkstra (``GridGraph.distances``) gives SciPy's ``csgraph.dijkstra`` distances on the same
    edges, bit for bit: random grids with a random share of their nodes blocked, from a random free node."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    rng = np.random.default_rng(seed)
    lower = rng.uniform(-5.0, 0.0, dim)
    nodes, _, shape = grid_points(lower, lower + rng.uniform(0.5, 9.0, dim), 21 if dim == 2 else 9)
    free = rng.uniform(size=nodes.shape[0]) >= blocked
    free[0] = True
    edges = grid_edges(shape, free)
    length = np.linalg.norm(nodes[edges[:, 0]] - nodes[edges[:, 1]], axis=1)
    n = nodes.shape[0]
    source = int(rng.choice(np.nonzero(free)[0]))
    ours = GridGraph.of(n, edges, length).distances(source)
    theirs = dijkstra(
        coo_matrix((length, (edges[:, 0], edges[:, 1])), shape=(n, n)).tocsr(), directed=False, indices=source
    )
    assert ours.tobytes() == theirs.tobytes()
