"""``stlqp.sets.batch.values``: many sets at many points, bit for bit ``Set.value`` of each."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

import stlqp as sq
from stlqp.sets.base import Complement, Tightened
from stlqp.sets.batch import values
from stlqp.sets.composed import OnCoordinates


def _wrapped(ball: sq.Ball, steps: list[tuple[bool, float]]):
    region = ball
    for flip, margin in steps:
        region = Complement(region) if flip else Tightened(region, margin)
    return region


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    dim=st.integers(1, 4),
    count=st.integers(0, 40),
    points=st.integers(1, 30),
    chains=st.lists(st.lists(st.tuples(st.booleans(), st.floats(-0.5, 0.5)), max_size=3), min_size=1, max_size=4),
)
def test_the_batch_is_each_sets_value(seed, dim, count, points, chains):
    rng = np.random.default_rng(seed)
    sets = []
    for k in range(count):
        ball = sq.Ball(rng.uniform(-5.0, 5.0, size=dim), float(rng.uniform(0.1, 3.0)))
        sets.append(_wrapped(ball, chains[k % len(chains)]))
        if k % 7 == 3:  # sets of other kinds, evaluated by their own value, in between
            sets.append(sq.Box(-np.ones(dim), np.ones(dim)))
        if k % 11 == 5 and dim > 1:
            sets.append(OnCoordinates(sq.Ball([0.5], 1.0), (dim - 1,), dim))
    x = rng.uniform(-8.0, 8.0, size=(points, dim))
    if sets:
        x[0] = rng.uniform(-5.0, 5.0, size=dim)
        first = sets[0]
        while isinstance(first, (Complement, Tightened)):
            first = first.inner if isinstance(first, Complement) else first.base
        if isinstance(first, sq.Ball):
            x[-1] = first.center  # at a centre, where the gradient is taken as 0
    got = values(sets, x)
    assert got.shape == (len(sets), points)
    for k, region in enumerate(sets):
        assert np.array_equal(got[k], np.asarray(region.value(x), dtype=float), equal_nan=True), region


def test_a_subclass_of_ball_is_evaluated_by_its_own_value():
    class Shifted(sq.Ball):
        def formula(self, ops, x):
            h, gradient = super().formula(ops, x)
            return h + 1.0, gradient

    x = np.zeros((3, 2))
    got = values([Complement(Shifted([1.0, 0.0], 0.5)), Complement(sq.Ball([1.0, 0.0], 0.5))], x)
    np.testing.assert_array_equal(got[0], [-1.5, -1.5, -1.5])
    np.testing.assert_array_equal(got[1], [-0.5, -0.5, -0.5])


def test_blocks_of_sets_give_the_same_values(monkeypatch):
    import stlqp.sets.batch as batch

    rng = np.random.default_rng(3)
    sets = [Complement(sq.Ball(rng.uniform(-5.0, 5.0, size=2), 0.5)) for _ in range(25)]
    x = rng.uniform(-8.0, 8.0, size=(6, 2))
    whole = values(sets, x)
    monkeypatch.setattr(batch, "CHUNK", 13)  # two sets per block
    np.testing.assert_array_equal(values(sets, x), whole)
    np.testing.assert_array_equal(whole, np.array([s.value(x) for s in sets]))


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    dim=st.integers(1, 4),
    members=st.integers(1, 12),
    count=st.integers(1, 20),
    steps=st.lists(st.tuples(st.booleans(), st.floats(-0.5, 0.5)), max_size=3),
)
def test_a_family_of_ball_chains_is_each_members_formula(seed, dim, members, count, steps):
    """BallChains.formula on member k's block of points is member k's own formula there, bit for bit,
    on arrays (the kernel's ARRAY_OPS) and also at a centre, where the gradient is taken as 0."""
    from stlqp.core.kernel import ARRAY_OPS
    from stlqp.sets.batch import BallChains, ball_chains

    rng = np.random.default_rng(seed)
    sets = [
        _wrapped(sq.Ball(rng.uniform(-5, 5, size=dim), float(rng.uniform(0.1, 3.0))), steps) for _ in range(members)
    ]
    groups, rest = ball_chains([*sets, sq.Box(-np.ones(dim), np.ones(dim))], dim)
    assert groups == [list(range(members))] and rest == [members]
    X = rng.uniform(-8.0, 8.0, size=(members, count, dim))
    first = sets[0]
    while isinstance(first, (Complement, Tightened)):
        first = first.inner if isinstance(first, Complement) else first.base
    X[0, 0] = first.center
    flat = X.reshape(-1, dim)
    h, grad = BallChains(sets, count).formula(ARRAY_OPS, [flat[:, i] for i in range(dim)])
    for k, region in enumerate(sets):
        own_h, own_grad = region.formula(ARRAY_OPS, [X[k, :, i] for i in range(dim)])
        part = slice(k * count, (k + 1) * count)
        np.testing.assert_array_equal(np.broadcast_to(h, (members * count,))[part], own_h)
        for g, own in zip(grad, own_grad):
            np.testing.assert_array_equal(np.broadcast_to(g, (members * count,))[part], own)


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    dim=st.integers(1, 4),
    count=st.integers(0, 30),
    chains=st.lists(st.lists(st.tuples(st.booleans(), st.floats(-0.5, 0.5)), max_size=3), min_size=1, max_size=4),
)
def test_values_at_one_state_are_each_sets_value(seed, dim, count, chains):
    """point_values at one state: each set's value there (its formula on Python floats), exactly."""
    from stlqp.sets.batch import point_values

    rng = np.random.default_rng(seed)
    sets = []
    for k in range(count):
        sets.append(
            _wrapped(sq.Ball(rng.uniform(-5.0, 5.0, size=dim), float(rng.uniform(0.1, 3.0))), chains[k % len(chains)])
        )
        if k % 4 == 1:
            sets.append(sq.Box(-np.ones(dim), np.ones(dim)))
    x = rng.uniform(-8.0, 8.0, size=dim)
    if sets and rng.random() < 0.3:
        x = np.array(sets[0].center if isinstance(sets[0], sq.Ball) else x)
    got = point_values(sets, x.tolist())
    assert got == [float(s.value(x)) for s in sets]


def test_the_prepared_field_follows_the_sets_it_was_prepared_for():
    """values keeps the stacked parameters of its last fields of sets (a depth search evaluates one field
    at point after point); a field that differs in one set, or in the state dimension, is prepared anew."""
    field = [_wrapped(sq.Ball([float(k), 0.0], 0.5), [(True, 0.0), (False, 0.1)]) for k in range(6)]
    x = np.array([[0.5, 0.2], [3.0, -1.0]])
    first = values(field, x)
    again = values(field, x)
    np.testing.assert_array_equal(first, again)
    changed = list(field)
    changed[3] = _wrapped(sq.Ball([3.0, 5.0], 0.5), [(True, 0.0), (False, 0.1)])
    np.testing.assert_array_equal(values(changed, x), [s.value(x) for s in changed])
    np.testing.assert_array_equal(values(field, x), first)
    line = [sq.Ball([float(k)], 0.5) for k in range(3)]
    np.testing.assert_array_equal(values(line, x[:, :1]), [s.value(x[:, :1]) for s in line])


@settings(max_examples=80, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    dim=st.integers(1, 3),
    count=st.integers(1, 25),
    points=st.integers(1, 400),
    chains=st.lists(st.lists(st.tuples(st.booleans(), st.floats(-0.5, 0.5)), max_size=3), min_size=1, max_size=4),
    spread=st.sampled_from([0.01, 1.0, 100.0]),
)
def test_the_extremes_over_points_are_those_of_every_value(seed, dim, count, points, chains, spread):
    """extremes (blocks of points skipped by their bounding boxes) is values(...).max or .min exactly,
    for paths near and far from the balls, at a centre, and for sets of other kinds."""
    from stlqp.sets.batch import extremes

    rng = np.random.default_rng(seed)
    sets = []
    for k in range(count):
        ball = sq.Ball(rng.uniform(-5.0, 5.0, size=dim) * spread, float(rng.uniform(0.1, 3.0)))
        sets.append(_wrapped(ball, chains[k % len(chains)]))
        if k % 6 == 2:
            sets.append(sq.Box(-np.ones(dim), np.ones(dim)))
    steps = rng.normal(size=(points, dim)) * rng.uniform(0.01, 1.0)
    x = np.cumsum(steps, axis=0) + rng.uniform(-5.0, 5.0, size=dim)  # a path, as a run's samples
    if rng.random() < 0.3:
        first = sets[0]
        while isinstance(first, (Complement, Tightened)):
            first = first.inner if isinstance(first, Complement) else first.base
        x[rng.integers(points)] = first.center
    largest = [bool(v) for v in rng.integers(0, 2, size=len(sets))]
    every = values(sets, x)
    want = [row.max() if big else row.min() for row, big in zip(every, largest)]
    assert extremes(sets, x, largest).tolist() == want
