"""Set primitives: values, gradients (finite differences), batches, distance-likeness."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import minimize

from stlqp.sets.base import Complement, Tightened
from stlqp.sets.smooth import Ball, Ellipse, Halfspace

coords = st.floats(-5, 5, allow_nan=False)


def make_sets():
    return [
        Ball([1.0, -2.0], 1.5),
        Ball([0.0, 0.0, 1.0], 0.7),
        Ellipse([0.0, 0.0], [9.0, 0.9]),
        Ellipse([1.0, 2.0, -1.0], [0.5, 2.0, 1.0]),
        Halfspace([1.0, 2.0], 3.0),
        Complement(Ball([0.5, 0.5], 1.0)),
        Tightened(Ellipse([0.0, 0.0], [2.0, 1.0]), 0.1),
        Ball([1.0, -2.0], 1.5).tightened(0.2),
    ]


def finite_difference(fn, x, eps=1e-6):
    grad = np.zeros_like(x)
    for i in range(x.shape[0]):
        e = np.zeros_like(x)
        e[i] = eps
        grad[i] = (fn(x + e) - fn(x - e)) / (2 * eps)
    return grad


@pytest.mark.parametrize("s", make_sets(), ids=lambda s: type(s).__name__)
def test_gradient_matches_finite_differences(s):
    rng = np.random.default_rng(0)
    for _ in range(200):
        x = rng.uniform(-4, 4, s.dim)
        h, g = s.value_and_gradient(x)
        assert h == pytest.approx(s.value(x))
        np.testing.assert_allclose(g, s.gradient(x), atol=1e-12)
        np.testing.assert_allclose(g, finite_difference(s.value, x), atol=1e-5)


@pytest.mark.parametrize("s", make_sets(), ids=lambda s: type(s).__name__)
def test_batch_equals_single(s):
    rng = np.random.default_rng(1)
    X = rng.uniform(-4, 4, (3, 5, s.dim))
    H, G = s.value_and_gradient(X)
    assert H.shape == (3, 5) and G.shape == (3, 5, s.dim)
    for idx in np.ndindex(3, 5):
        h, g = s.value_and_gradient(X[idx])
        assert H[idx] == pytest.approx(h, abs=1e-12)
        np.testing.assert_allclose(G[idx], g, atol=1e-12)


def test_closed_forms():
    assert Ball([0, 0], 1).value([3.0, 4.0]) == pytest.approx(4.0)
    assert Ball([0, 0], 1).value([0.0, 0.0]) == pytest.approx(-1.0)
    # ellipse semi-axes (9, 0.9): on the boundary, 0; at the centre, -0.9 (a_min (0 - 1))
    e = Ellipse([0, 0], [9, 0.9])
    assert e.value([9.0, 0.0]) == pytest.approx(0.0)
    assert e.value([0.0, 0.9]) == pytest.approx(0.0)
    assert e.value([0.0, 0.0]) == pytest.approx(-0.9)
    hs = Halfspace([3.0, 4.0], 5.0)  # 3x + 4y <= 5, normalised: distance
    assert hs.value([0.0, 0.0]) == pytest.approx(-1.0)
    assert hs.value([3.0, 4.0]) == pytest.approx((25 - 5) / 5)
    assert Complement(Ball([0, 0], 1)).value([2.0, 0.0]) == pytest.approx(-1.0)
    tight = Ball([0, 0], 1).tightened(0.25)
    assert isinstance(tight, Ball) and tight.radius == pytest.approx(0.75)


def ellipse_boundary_distance(e, x):
    """Euclidean distance from x to the ellipse boundary, by minimisation over the angle."""
    angles = np.linspace(0, 2 * np.pi, 721)
    pts = e.center + e.semi_axes * np.stack([np.cos(angles), np.sin(angles)], -1)
    best = np.argmin(np.linalg.norm(pts - x, axis=1))

    def dist(theta):
        p = e.center + e.semi_axes * np.array([np.cos(theta[0]), np.sin(theta[0])])
        return np.linalg.norm(p - x)

    return minimize(dist, [angles[best]], method="Nelder-Mead", options={"xatol": 1e-12, "fatol": 1e-12}).fun


@settings(max_examples=200, deadline=None)
@given(x=coords, y=coords, a=st.floats(0.2, 5), b=st.floats(0.2, 5))
def test_ellipse_value_is_a_distance_lower_bound(x, y, a, b):
    e = Ellipse([0.0, 0.0], [a, b])
    point = np.array([x, y])
    assert abs(e.value(point)) <= ellipse_boundary_distance(e, point) + 1e-7


def test_tightening_is_sound():
    # every point of the tightened set is at least `margin` inside
    rng = np.random.default_rng(3)
    for s in make_sets()[:5]:
        t = s.tightened(0.2)
        X = rng.uniform(-10, 10, (20000, s.dim))
        inside = X[t.contains(X)]
        for direction in rng.normal(size=(16, s.dim)):
            step = 0.2 * 0.999 * direction / np.linalg.norm(direction)
            assert np.all(s.contains(inside + step))


@pytest.mark.parametrize(
    "build, message",
    [
        (lambda: Ball([0, 0], -1), "radius"),
        (lambda: Ball([0, float("nan")], 1), "finite"),
        (lambda: Ellipse([0, 0], [1, 0]), "positive"),
        (lambda: Ellipse([0, 0], [1, 2, 3]), "entries"),
        (lambda: Halfspace([0, 0], 1), "zero"),
        (lambda: Ball([0, 0], 1).tightened(2.0), "margin"),
    ],
)
def test_bad_parameters(build, message):
    with pytest.raises(ValueError, match=message):
        build()


def test_a_sets_hash_is_kept_but_not_pickled():
    """A set's hash is computed once (controllers hash a field of obstacles for their memo) and equals
    that of an equal set; a pickle leaves it out (the hash of a kind is not the same in another process,
    where a Dask worker unpickles the sets), and the copy hashes and compares as the original."""
    import pickle

    region = Ball([1.0, 2.0], 1.0).complement().tightened(0.1)
    assert hash(region) == hash(Ball([1.0, 2.0], 1.0).complement().tightened(0.1))
    assert region.__dict__["_hash"] == hash(region)
    copy = pickle.loads(pickle.dumps(region))
    assert "_hash" not in copy.__dict__ and "_hash" not in copy.base.__dict__
    assert copy == region and hash(copy) == hash(region) and {region: 1}[copy] == 1
