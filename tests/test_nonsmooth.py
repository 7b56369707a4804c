"""Tests of stlqp.sets.nonsmooth: exact norm balls, boxes, polytopes, intersections.

Independent checks:

* closed-form values at hand-picked points;
* the exact signed distance to the boundary of a bounded polytope computed
  from scratch (vertices by scipy's half-space intersection, facets by its
  convex hull, closed-form point-to-segment / point-to-triangle distances),
  against which norm balls and boxes must be exact, polytopes exact inside
  and a lower bound outside, and every set distance-like;
* dense boundary sampling for the scenario-3 safe set (square minus disk);
* the subgradient inequality of these convex functions, and finite
  differences away from kinks;
* validation errors.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import linprog
from scipy.spatial import ConvexHull, HalfspaceIntersection

from stlqp.sets.base import Complement
from stlqp.sets.nonsmooth import Box, Intersection, NormBall, Polytope, polytope_bounding_box
from stlqp.sets.smooth import Ball

# --------------------------------------------------------------------------
# Independent exact signed distance to the boundary of a bounded polytope.


def _point_segment(P, a, b):
    ab = b - a
    t = np.clip(((P - a) @ ab) / (ab @ ab), 0.0, 1.0)
    return np.linalg.norm(P - (a + t[:, None] * ab), axis=1)


def _point_triangle(P, a, b, c):
    normal = np.cross(b - a, c - a)
    normal = normal / np.linalg.norm(normal)
    height = (P - a) @ normal
    Q = P - height[:, None] * normal
    # barycentric coordinates of the projection
    v0, v1 = b - a, c - a
    v2 = Q - a
    d00, d01, d11 = v0 @ v0, v0 @ v1, v1 @ v1
    d20, d21 = v2 @ v0, v2 @ v1
    den = d00 * d11 - d01 * d01
    v = (d11 * d20 - d01 * d21) / den
    w = (d00 * d21 - d01 * d20) / den
    u = 1.0 - v - w
    inside = (u >= 0) & (v >= 0) & (w >= 0)
    edges = np.minimum.reduce([_point_segment(P, a, b), _point_segment(P, b, c), _point_segment(P, c, a)])
    return np.where(inside, np.abs(height), edges)


def hull_signed_distance(vertices: np.ndarray, P: np.ndarray) -> np.ndarray:
    """Signed Euclidean distance from points ``P`` to the boundary of conv(vertices)."""
    hull = ConvexHull(vertices)
    n = vertices.shape[1]
    dist = np.full(P.shape[0], np.inf)
    for simplex in hull.simplices:
        pts = vertices[simplex]
        if n == 2:
            dist = np.minimum(dist, _point_segment(P, pts[0], pts[1]))
        else:
            dist = np.minimum(dist, _point_triangle(P, pts[0], pts[1], pts[2]))
    inside = np.all(P @ hull.equations[:, :-1].T + hull.equations[:, -1] <= 0.0, axis=1)
    return np.where(inside, -dist, dist)


def polytope_vertices(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Vertices of a bounded full-dimensional ``{A x <= b}`` (Chebyshev centre as interior point)."""
    norms = np.linalg.norm(A, axis=1)
    n = A.shape[1]
    res = linprog(np.r_[np.zeros(n), -1.0], A_ub=np.c_[A, norms], b_ub=b, bounds=[(None, None)] * n + [(0, None)])
    assert res.status == 0 and res.x[-1] > 1e-6
    hs = HalfspaceIntersection(np.c_[A, -b], res.x[:n])
    return hs.intersections


def sign_rows(n: int) -> np.ndarray:
    return np.array(list(itertools.product([-1.0, 1.0], repeat=n)))


def sample_around(rng, lower, upper, count, pad=1.0):
    return rng.uniform(np.asarray(lower) - pad, np.asarray(upper) + pad, size=(count, len(lower)))


# --------------------------------------------------------------------------
# Closed forms.


def test_inf_ball_closed_form():
    s = NormBall([1.0, 2.0], 1.0, "inf")
    x = np.array([[1.0, 2.0], [3.0, 2.0], [3.0, 4.0], [1.5, 2.2], [2.0, 3.0], [1.0, 0.5]])
    np.testing.assert_allclose(s.value(x), [-1.0, 1.0, math.sqrt(2.0), -0.5, 0.0, 0.5], atol=1e-15)
    assert not s.smooth
    assert s.p == math.inf


def test_one_ball_closed_form():
    s = NormBall([0.0, 0.0], 1.0, 1)
    x = np.array([[2.0, 0.0], [1.0, 1.0], [0.0, 0.0], [3.0, 1.0], [0.9, 0.0], [0.5, 0.5], [-0.25, 0.25]])
    expected = [1.0, 1 / math.sqrt(2), -1 / math.sqrt(2), math.sqrt(5.0), -0.1 / math.sqrt(2), 0.0, -0.5 / math.sqrt(2)]
    np.testing.assert_allclose(s.value(x), expected, atol=1e-15)
    # 3-D: distance from (2, 2, 2) to the 1-ball of radius 1 is to the facet point (1/3, 1/3, 1/3).
    s3 = NormBall([0.0, 0.0, 0.0], 1.0, 1)
    assert s3.value([2.0, 2.0, 2.0]) == pytest.approx(math.sqrt(3) * (2 - 1 / 3), abs=1e-12)
    assert s3.value([0.0, 0.0, 0.0]) == pytest.approx(-1 / math.sqrt(3), abs=1e-15)


def test_two_ball_is_ball():
    rng = np.random.default_rng(1)
    s = NormBall([0.5, -1.0, 2.0], 1.5, 2)
    ref = Ball([0.5, -1.0, 2.0], 1.5)
    x = rng.normal(size=(100, 3)) * 3
    np.testing.assert_allclose(s.value(x), ref.value(x), atol=1e-14)
    np.testing.assert_allclose(s.gradient(x), ref.gradient(x), atol=1e-14)
    assert s.smooth


def test_box_closed_form():
    s = Box([0.0, 0.0], [2.0, 1.0])
    x = np.array([[1.0, 0.5], [3.0, 0.5], [3.0, 2.0], [1.9, 0.5], [-1.0, -1.0], [0.2, 0.5]])
    np.testing.assert_allclose(s.value(x), [-0.5, 1.0, math.sqrt(2), -0.1, math.sqrt(2), -0.2], atol=1e-15)
    lo, hi = s.bounding_box()
    np.testing.assert_array_equal(lo, [0, 0])
    np.testing.assert_array_equal(hi, [2, 1])


def test_flat_box_is_distance_to_it():
    s = Box([0.0, 1.0], [2.0, 1.0])  # a segment
    np.testing.assert_allclose(s.value([[1.0, 1.0], [1.0, 3.0], [3.0, 1.0]]), [0.0, 2.0, 1.0], atol=1e-15)


def test_polytope_closed_form():
    # triangle x >= 0, y >= 0, x + y <= 1
    s = Polytope([[-1.0, 0.0], [0.0, -1.0], [1.0, 1.0]], [0.0, 0.0, 1.0])
    x = np.array([[0.25, 0.25], [2.0, 0.0], [-1.0, 0.5], [0.1, 0.5]])
    expected = [-0.25, 1 / math.sqrt(2), 1.0, -0.1]
    np.testing.assert_allclose(s.value(x), expected, atol=1e-15)
    # outside near a vertex: a strict lower bound on the distance 1.4142 to (0, 0)
    assert s.value([-1.0, -1.0]) == pytest.approx(1.0)
    lo, hi = s.bounding_box()
    np.testing.assert_allclose(lo, [0, 0], atol=1e-9)
    np.testing.assert_allclose(hi, [1, 1], atol=1e-9)
    # scaling a row does not change the set or h
    t = Polytope([[-3.0, 0.0], [0.0, -1.0], [5.0, 5.0]], [0.0, 0.0, 5.0])
    np.testing.assert_allclose(t.value(x), expected, atol=1e-15)


def test_unbounded_polytope_has_no_box():
    assert Polytope([[1.0, 0.0]], [1.0]).bounding_box() is None
    assert polytope_bounding_box([[1.0, 0.0], [-1.0, 0.0]], [1.0, -2.0]) is None  # empty


def test_intersection_and_complement_values():
    square = NormBall([0.0, 0.0], 2.0, "inf")
    disk = Ball([0.0, 0.0], 1.0)
    safe = Intersection([square, Complement(disk)])
    x = np.array([[0.0, 0.0], [1.5, 0.0], [2.5, 0.0], [1.0, 1.0], [3.0, 3.0]])
    expected = np.maximum(square.value(x), 1.0 - np.linalg.norm(x, axis=1))
    np.testing.assert_allclose(safe.value(x), expected, atol=1e-15)
    np.testing.assert_allclose(safe.value(x), [1.0, -0.5, 0.5, -(math.sqrt(2) - 1), math.sqrt(2)], atol=1e-15)
    assert not safe.smooth
    out = Complement(square)
    assert not out.smooth
    np.testing.assert_allclose(out.value(x), -square.value(x))
    lo, hi = safe.bounding_box()
    np.testing.assert_array_equal(lo, [-2, -2])
    np.testing.assert_array_equal(hi, [2, 2])


def test_shapes_and_single_state():
    sets = [
        NormBall([0.0, 0.0], 1.0, 1),
        NormBall([0.0, 0.0], 1.0, "inf"),
        Box([0.0, 0.0], [1.0, 2.0]),
        Polytope(np.eye(2), [1.0, 1.0]),
        Intersection([Box([0.0, 0.0], [1.0, 2.0]), Complement(Ball([0.0, 0.0], 0.5))]),
    ]
    rng = np.random.default_rng(3)
    x = rng.normal(size=(4, 5, 2))
    for s in sets:
        v, g = s.value_and_gradient(x)
        assert v.shape == (4, 5) and g.shape == (4, 5, 2)
        assert np.asarray(s.value(x[1, 2])).shape == ()
        assert s.gradient(x[1, 2]).shape == (2,)
        np.testing.assert_allclose(s.value(x)[1, 2], s.value(x[1, 2]))
        np.testing.assert_allclose(s.gradient(x)[1, 2], s.gradient(x[1, 2]))
        np.testing.assert_allclose(v, s.value(x))
        with pytest.raises(ValueError, match="shape"):
            s.value(np.zeros(3))


# --------------------------------------------------------------------------
# Distance-like property against an independent exact distance.

centers = st.lists(st.floats(-2, 2), min_size=3, max_size=3)


@settings(deadline=None, max_examples=30)
@given(
    n=st.sampled_from([2, 3]),
    center=centers,
    radius=st.floats(0.2, 2.0),
    p=st.sampled_from([1, "inf"]),
    seed=st.integers(0, 2**32 - 1),
)
def test_norm_ball_is_exact_signed_distance(n, center, radius, p, seed):
    c = np.array(center[:n])
    s = NormBall(c, radius, p)
    if p == 1:
        vertices = c + radius * np.vstack([np.eye(n), -np.eye(n)])
    else:
        vertices = c + radius * sign_rows(n)
    rng = np.random.default_rng(seed)
    x = np.vstack([sample_around(rng, c - radius, c + radius, 300), c + rng.uniform(-0.3, 0.3, (50, n)) * radius])
    np.testing.assert_allclose(s.value(x), hull_signed_distance(vertices, x), atol=1e-9)


@settings(deadline=None, max_examples=30)
@given(n=st.sampled_from([2, 3]), seed=st.integers(0, 2**32 - 1))
def test_box_is_exact_signed_distance(n, seed):
    rng = np.random.default_rng(seed)
    lower = rng.uniform(-2, 1, n)
    upper = lower + rng.uniform(0.1, 2.0, n)
    s = Box(lower, upper)
    corners = np.array([np.where(bits > 0, upper, lower) for bits in sign_rows(n)])
    x = sample_around(rng, lower, upper, 400)
    np.testing.assert_allclose(s.value(x), hull_signed_distance(corners, x), atol=1e-9)


def random_polytope(rng, n, extra):
    """A bounded polytope around a random centre: rotated simplex facets plus random ones."""
    simplex = np.eye(n + 1) - 1.0 / (n + 1)
    basis = np.linalg.svd(simplex)[2][:n]  # orthonormal basis of the sum-zero hyperplane
    normals = simplex @ basis.T
    rotation = np.linalg.qr(rng.normal(size=(n, n)))[0]
    normals = normals @ rotation.T
    normals = np.vstack([normals, rng.normal(size=(extra, n))])
    scale = rng.uniform(0.5, 3.0, normals.shape[0])  # rows need not be unit
    c = rng.uniform(-1, 1, n)
    depth = rng.uniform(0.2, 1.5, normals.shape[0])
    A = normals * scale[:, None]
    b = A @ c + depth * np.linalg.norm(A, axis=1)
    return A, b, c


@settings(deadline=None, max_examples=30)
@given(n=st.sampled_from([2, 3]), extra=st.integers(0, 5), seed=st.integers(0, 2**32 - 1))
def test_polytope_exact_inside_lower_bound_outside(n, extra, seed):
    rng = np.random.default_rng(seed)
    A, b, c = random_polytope(rng, n, extra)
    s = Polytope(A, b)
    vertices = polytope_vertices(A, b)
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    box = s.bounding_box()
    np.testing.assert_allclose(box[0], lo, atol=1e-7)
    np.testing.assert_allclose(box[1], hi, atol=1e-7)
    x = sample_around(rng, lo, hi, 400)
    h = s.value(x)
    sd = hull_signed_distance(vertices, x)
    inside = sd <= 0
    np.testing.assert_allclose(h[inside], sd[inside], atol=1e-9)
    assert np.all(h[~inside] > 0)
    assert np.all(h[~inside] <= sd[~inside] + 1e-9)
    assert np.all(np.abs(h) <= np.abs(sd) + 1e-9)


@settings(deadline=None, max_examples=20)
@given(n=st.sampled_from([2, 3]), seed=st.integers(0, 2**32 - 1))
def test_intersection_of_polyhedra_is_distance_like(n, seed):
    rng = np.random.default_rng(seed)
    A, b, c = random_polytope(rng, n, 2)
    r1 = rng.uniform(0.5, 2.0)
    c1 = c + rng.uniform(-0.3, 0.3, n)
    ri = rng.uniform(0.5, 2.0)
    ci = c + rng.uniform(-0.3, 0.3, n)
    s = Intersection([Polytope(A, b), NormBall(c1, r1, 1), NormBall(ci, ri, "inf")])
    # the same set as one polytope, for the independent distance
    S = sign_rows(n)
    E = np.vstack([np.eye(n), -np.eye(n)])
    A_all = np.vstack([A, S, E])
    b_all = np.concatenate([b, S @ c1 + r1, E @ ci + ri])
    vertices = polytope_vertices(A_all, b_all)
    x = sample_around(rng, vertices.min(axis=0), vertices.max(axis=0), 400)
    h = s.value(x)
    sd = hull_signed_distance(vertices, x)
    inside = sd <= 0
    np.testing.assert_allclose(h[inside], sd[inside], atol=1e-9)  # exact inside
    assert np.all(h[~inside] > 0)
    assert np.all(h[~inside] <= sd[~inside] + 1e-9)  # lower bound outside


def test_scenario3_safe_set_distance_by_boundary_sampling():
    """Square |x|_inf <= 2 minus the open unit disk: exact inside, lower bound outside."""
    safe = Intersection([NormBall([0.0, 0.0], 2.0, "inf"), Complement(Ball([0.0, 0.0], 1.0))])
    spacing = 5e-4
    t = np.linspace(-2.0, 2.0, int(4.0 / spacing) + 1)
    edges = np.vstack(
        [
            np.c_[t, np.full_like(t, 2.0)],
            np.c_[t, np.full_like(t, -2.0)],
            np.c_[np.full_like(t, 2.0), t],
            np.c_[np.full_like(t, -2.0), t],
        ]
    )
    angle = np.arange(0.0, 2 * np.pi, spacing)
    boundary = np.vstack([edges, np.c_[np.cos(angle), np.sin(angle)]])
    rng = np.random.default_rng(7)
    x = rng.uniform(-3.0, 3.0, size=(600, 2))
    from scipy.spatial import cKDTree

    dist = cKDTree(boundary).query(x)[0]  # >= true distance, by at most spacing
    h = safe.value(x)
    inside = h <= 0
    assert np.all(np.abs(h) <= dist + 1e-12)
    np.testing.assert_allclose(-h[inside], dist[inside], atol=spacing)
    outside_square = np.abs(x).max(axis=1) > 2
    np.testing.assert_allclose(h[outside_square], NormBall([0, 0], 2.0, "inf").value(x[outside_square]))


def test_complement_of_norm_ball_is_exact():
    s = Complement(NormBall([0.0, 0.0, 0.0], 1.0, 1))
    rng = np.random.default_rng(2)
    x = rng.uniform(-2, 2, size=(300, 3))
    vertices = np.vstack([np.eye(3), -np.eye(3)])
    np.testing.assert_allclose(s.value(x), -hull_signed_distance(vertices, x), atol=1e-9)


# --------------------------------------------------------------------------
# Subgradients.


def convex_sets(rng):
    A, b, _ = random_polytope(rng, 2, 3)
    A3, b3, _ = random_polytope(rng, 3, 2)
    return [
        NormBall([0.3, -0.2], 1.2, 1),
        NormBall([0.3, -0.2, 1.0], 1.2, 1),
        NormBall([0.3, -0.2], 0.7, "inf"),
        NormBall([0.0, 0.0, 0.0], 1.0, "inf"),
        Box([-1.0, 0.0], [0.5, 2.0]),
        Box([-1.0, 0.0, -0.5], [0.5, 2.0, 0.0]),
        Polytope(A, b),
        Polytope(A3, b3),
        Intersection([Polytope(A, b), NormBall([0.0, 0.0], 1.0, 1), Ball([0.2, 0.1], 1.3)]),
    ]


def test_subgradient_inequality():
    """For convex h, h(y) >= h(x) + g(x).(y - x) for every returned g, kinks included."""
    rng = np.random.default_rng(11)
    for s in convex_sets(rng):
        x = rng.uniform(-2.5, 2.5, size=(2000, s.dim))
        # include kink points: the centre, axes and facets
        x[:50] = np.round(x[:50], 0)
        y = rng.uniform(-2.5, 2.5, size=(2000, s.dim))
        hx, gx = s.value_and_gradient(x)
        hy = s.value(y)
        assert np.all(hy >= hx + np.einsum("ij,ij->i", gx, y - x) - 1e-9), s.describe()
        assert np.all(np.linalg.norm(gx, axis=1) <= 1 + 1e-12)


def test_gradient_matches_finite_differences_away_from_kinks():
    rng = np.random.default_rng(12)
    step = 1e-6
    for s in convex_sets(rng):
        x = rng.uniform(-2.5, 2.5, size=(400, s.dim))
        g = s.gradient(x)
        fd = np.empty_like(x)
        for i in range(s.dim):
            e = np.zeros(s.dim)
            e[i] = step
            fd[:, i] = (s.value(x + e) - s.value(x - e)) / (2 * step)
        # a kink within the stencil shows as a mismatch of the one-sided slopes
        smooth_here = np.ones(len(x), bool)
        for i in range(s.dim):
            e = np.zeros(s.dim)
            e[i] = step
            left = (s.value(x) - s.value(x - e)) / step
            right = (s.value(x + e) - s.value(x)) / step
            smooth_here &= np.abs(left - right) < 1e-4
        assert smooth_here.mean() > 0.9
        np.testing.assert_allclose(g[smooth_here], fd[smooth_here], atol=1e-5, err_msg=s.describe())


# --------------------------------------------------------------------------
# Validation.


@pytest.mark.parametrize(
    "build, message",
    [
        (lambda: NormBall([0.0, np.nan], 1.0, 1), "finite"),
        (lambda: NormBall([0.0, 0.0], 0.0, 1), "radius"),
        (lambda: NormBall([0.0, 0.0], -1.0, "inf"), "radius"),
        (lambda: NormBall([0.0, 0.0], np.inf, 1), "radius"),
        (lambda: NormBall([0.0, 0.0], 1.0, 3), "p must be"),
        (lambda: NormBall([0.0, 0.0], 1.0, "two"), "p must be"),
        (lambda: NormBall([0.0, 0.0], 1.0, True), "p must be"),
        (lambda: NormBall([0.0, 0.0], 1.0, None), "p must be"),
        (lambda: NormBall([[0.0, 0.0]], 1.0, 1), "shape"),
        (lambda: Box([0.0, 1.0], [1.0, 0.0]), "lower must not exceed upper"),
        (lambda: Box([0.0, 0.0], [1.0, 1.0, 1.0]), "entries"),
        (lambda: Box([0.0, -np.inf], [1.0, 1.0]), "finite"),
        (lambda: Polytope([[1.0, 0.0], [0.0, 0.0]], [1.0, 1.0]), "zero row, row 1"),
        (lambda: Polytope([1.0, 0.0], [1.0]), "matrix"),
        (lambda: Polytope(np.zeros((0, 2)), []), "matrix"),
        (lambda: Polytope([[1.0, 0.0]], [1.0, 2.0]), "entries"),
        (lambda: Polytope([[1.0, np.nan]], [1.0]), "finite"),
        (lambda: Polytope([[1.0, 0.0]], [np.inf]), "finite"),
        (lambda: Intersection([]), "at least one"),
        (lambda: Intersection([Ball([0.0, 0.0], 1.0), Ball([0.0, 0.0, 0.0], 1.0)]), "same dimension"),
        (lambda: Intersection([Ball([0.0, 0.0], 1.0), "square"]), "not a set"),
        (lambda: Intersection(Ball([0.0, 0.0], 1.0)), "list of sets"),
    ],
)
def test_validation_errors(build, message):
    with pytest.raises(ValueError, match=message):
        build()


def test_p_spellings():
    for p in (1, 1.0, "1"):
        assert NormBall([0.0], 1.0, p).p == 1.0
    for p in ("inf", "Inf", np.inf, math.inf, float("inf")):
        assert NormBall([0.0], 1.0, p).p == math.inf
    assert NormBall([0.0], 1.0).p == 2.0


def test_describe_mentions_the_data():
    assert "|_1 <= 0.5" in NormBall([1.5, 1.5], 0.5, 1).describe()
    assert "|_inf <= 2" in NormBall([0.0, 0.0], 2.0, "inf").describe()
    assert "box" in Box([0.0], [1.0]).describe()
    assert "3 rows" in Polytope(np.ones((3, 2)), np.ones(3)).describe()
    assert " and " in Intersection([Box([0.0], [1.0]), Box([0.5], [2.0])]).describe()
