"""Tests of stlqp.sets.smoothing: smooth inner approximations and their guarantees.

What is checked, on random sets of every supported kind (1- and
infinity-norm balls, boxes, bounded polytopes, intersections, complements of
each, tightenings, the scenario-3 safe set), in 2-D and 3-D:

* inclusion, in its strong form ``h~(x) <= 0 => h_E(x) <= h~(x)``, on
  thousands of states per set, many of them on or just inside the smooth
  boundary (where a wrong construction fails first);
* the reported gap: ``h_E(x) <= -gap => h~(x) <= 0``, on states placed at
  depth exactly ``gap`` of the exact set; the sampled gap is at most the
  bound, and for a square it matches the closed form ``log(2)/k``;
* the 1-Lipschitz / distance-like property: ``|grad h~| <= 1``, pairwise
  Lipschitz quotients, and ``h~(x) = -rho => h~ <= 0`` on the sphere of
  radius ``rho`` around ``x`` (and the mirror statement outside);
* gradients against central finite differences;
* the factorised 1-ball against a brute-force log-sum-exp over its ``2^n``
  facets, and the facet soft max against ``scipy.special.logsumexp``;
* numerical stability far from the set, batch shapes, validation errors.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.optimize import brentq
from scipy.special import logsumexp

from stlqp.sets.base import Complement, Set, Tightened
from stlqp.sets.nonsmooth import Box, Intersection, NormBall, Polytope
from stlqp.sets.smooth import Ball
from stlqp.sets.smoothing import (
    DEFAULT_TIGHTNESS,
    SmoothApproximation,
    SoftL1Ball,
    SoftMax,
    SoftMaxAffine,
    smooth_inner,
)

TOL = 1e-12

# --------------------------------------------------------------------------
# Random sets that all contain the ball B(anchor, RHO) (so inner
# approximations with gap < RHO are non-empty).

RHO = 0.5
BASE_KINDS = ["norm1", "norminf", "box", "polytope"]
PART_KINDS = BASE_KINDS + ["ball", "outside_ball", "outside_norm1", "outside_norminf", "outside_box"]


def unit(rng, n):
    v = rng.normal(size=n)
    return v / np.linalg.norm(v)


def random_polytope(rng, n, c, depth_min):
    simplex = np.eye(n + 1) - 1.0 / (n + 1)
    basis = np.linalg.svd(simplex)[2][:n]
    normals = simplex @ basis.T @ np.linalg.qr(rng.normal(size=(n, n)))[0].T
    normals = np.vstack([normals, rng.normal(size=(int(rng.integers(0, 5)), n))])
    A = normals * rng.uniform(0.5, 2.0, normals.shape[0])[:, None]
    b = A @ c + (depth_min + rng.uniform(0.0, 1.5, A.shape[0])) * np.linalg.norm(A, axis=1)
    return Polytope(A, b)


def random_part(rng, kind, n, c):
    """A set of the given kind whose h at the anchor c is at most -RHO."""
    delta = rng.uniform(-0.5, 0.5, n)
    if kind == "norm1":
        return NormBall(c + delta, np.abs(delta).sum() + math.sqrt(n) * (RHO + rng.uniform(0, 1)), 1)
    if kind == "norminf":
        return NormBall(c + delta, np.abs(delta).max() + RHO + rng.uniform(0, 1), "inf")
    if kind == "box":
        return Box(c - RHO - rng.uniform(0, 1.5, n), c + RHO + rng.uniform(0, 1.5, n))
    if kind == "polytope":
        return random_polytope(rng, n, c, RHO)
    if kind == "ball":
        return Ball(c + delta, np.linalg.norm(delta) + RHO + rng.uniform(0, 1))
    # obstacles at distance >= RHO from the anchor
    size = rng.uniform(0.2, 1.0)
    far = RHO + rng.uniform(0, 1)
    if kind == "outside_ball":
        return Complement(Ball(c + unit(rng, n) * (far + size), size))
    if kind == "outside_norm1":
        return Complement(NormBall(c + unit(rng, n) * (far + size), size, 1))
    if kind == "outside_norminf":
        return Complement(NormBall(c + unit(rng, n) * (far + math.sqrt(n) * size), size, "inf"))
    if kind == "outside_box":
        lo = -rng.uniform(0.1, 1.0, n)
        hi = rng.uniform(0.1, 1.0, n)
        reach = np.linalg.norm(np.maximum(-lo, hi))
        centre = c + unit(rng, n) * (far + reach)
        return Complement(Box(centre + lo, centre + hi))
    raise AssertionError(kind)


def scenario3_safe(n):
    return Intersection([NormBall(np.zeros(n), 2.0, "inf"), Complement(Ball(np.zeros(n), 1.0))])


def random_exact_set(rng, kind, n):
    c = rng.uniform(-1, 1, n)
    if kind in BASE_KINDS:
        return random_part(rng, kind, n, c), c
    if kind == "intersection":
        count = int(rng.integers(2, 4))
        kinds = [str(k) for k in rng.choice(PART_KINDS, count)]
        kinds[0] = str(rng.choice(BASE_KINDS))  # at least one non-smooth, bounded part
        return Intersection([random_part(rng, k, n, c) for k in kinds]), c
    if kind == "scenario3":
        return scenario3_safe(n), np.r_[1.5, np.zeros(n - 1)]
    if kind.startswith("complement of "):
        inner, _ = random_exact_set(rng, kind.removeprefix("complement of "), n)
        return Complement(inner), None
    if kind == "tightened":
        base, c = random_exact_set(rng, str(rng.choice(BASE_KINDS + ["intersection"])), n)
        return Tightened(base, rng.uniform(0.0, 0.1)), c
    if kind == "tightened complement":
        base, _ = random_exact_set(rng, str(rng.choice(BASE_KINDS + ["intersection"])), n)
        return Tightened(Complement(base), rng.uniform(0.0, 0.1)), None
    if kind == "outside of loosened":
        base, _ = random_exact_set(rng, str(rng.choice(BASE_KINDS + ["intersection"])), n)
        return Complement(Tightened(base, -rng.uniform(0.0, 0.1))), None
    raise AssertionError(kind)


ALL_KINDS = (
    BASE_KINDS
    + ["intersection", "scenario3"]
    + [f"complement of {k}" for k in BASE_KINDS + ["intersection", "scenario3"]]
    + ["tightened", "tightened complement", "outside of loosened"]
)


def newton_to_level(s: Set, x: np.ndarray, level: float, iterations: int = 60) -> np.ndarray:
    """Points of ``{h = level}`` reached by Newton steps from ``x`` (converged ones only)."""
    y = x.copy()
    for _ in range(iterations):
        h, g = s.value_and_gradient(y)
        g2 = np.einsum("ij,ij->i", g, g)
        step = np.where(g2 > 1e-12, (h - level) / np.where(g2 > 1e-12, g2, 1.0), 0.0)[:, None] * g
        length = np.linalg.norm(step, axis=1, keepdims=True)
        y = y - step * np.minimum(1.0, 1.0 / np.maximum(length, 1e-300))
    return y[np.abs(s.value(y) - level) <= 1e-11]


def probe_points(rng, exact: Set, smooth: Set, n: int, gap: float) -> dict[str, np.ndarray]:
    """Uniform states around the sets, states on/near the smooth boundary, states at depth gap."""
    uniform = rng.uniform(-4.5, 4.5, size=(3000, n))
    on_smooth = newton_to_level(smooth, uniform[:1500], 0.0)
    jitter = on_smooth + rng.normal(size=on_smooth.shape) * 10.0 ** rng.uniform(-9, -3, (len(on_smooth), 1))
    at_gap = newton_to_level(exact, uniform[1500:], -gap - 1e-9)
    return {"uniform": uniform, "on smooth boundary": on_smooth, "near smooth boundary": jitter, "at depth gap": at_gap}


# --------------------------------------------------------------------------
# The property test: inclusion and gap on random sets of every kind.


@settings(deadline=None, max_examples=200, suppress_health_check=[HealthCheck.too_slow])
@given(
    kind=st.sampled_from(ALL_KINDS),
    n=st.sampled_from([2, 3]),
    k=st.sampled_from([30.0, 60.0, 200.0]),
    seed=st.integers(0, 2**32 - 1),
)
def test_inclusion_and_gap_on_random_sets(kind, n, k, seed):
    rng = np.random.default_rng(seed)
    exact, anchor = random_exact_set(rng, kind, n)
    approx = smooth_inner(exact, k, samples=3000, seed=seed % 1000)
    assert approx.exact is exact
    assert approx.smooth.smooth and approx.smooth.dim == n
    assert approx.tightness == k
    assert approx.gap > 0 and np.isfinite(approx.gap)
    assert approx.gap_measured <= approx.gap + TOL
    points = probe_points(rng, exact, approx.smooth, n, approx.gap)
    assert len(points["on smooth boundary"]) > 100 and len(points["at depth gap"]) > 50
    checked_inside = 0
    for label, x in points.items():
        h_exact = exact.value(x)
        h_smooth = approx.smooth.value(x)
        assert np.all(np.isfinite(h_smooth)), label
        inside = h_smooth <= 0.0
        checked_inside += int(inside.sum())
        # inclusion, strong form: margins in the smooth set are margins in the exact set
        bad = inside & (h_exact > h_smooth + TOL)
        assert not bad.any(), (label, x[bad][:3], h_exact[bad][:3], h_smooth[bad][:3])
        # gap: everything at least `gap` deep in the exact set is in the smooth set
        deep = h_exact <= -approx.gap
        assert np.all(h_smooth[deep] <= TOL), (label, x[deep & (h_smooth > TOL)][:3])
    assert checked_inside > 500
    if anchor is not None:
        assert approx.smooth.value(anchor) <= 0.0  # not empty


def test_complement_of_1_ball_needs_the_offset():
    """Without the outer offset the complement's approximation would leave the exact set."""
    obstacle = NormBall([0.0, 0.0], 1.0, 1)
    k = 20.0
    approx = smooth_inner(Complement(obstacle), k)
    naive = Complement(SoftL1Ball([0.0, 0.0], 1.0, k))  # no shift: wrong side
    x = np.array([[0.995, 0.0], [0.0, -0.999], [0.99, 0.005]])  # inside the obstacle, near vertices
    assert np.all(obstacle.value(x) < 0)
    assert np.all(naive.value(x) <= 0), "the test points must expose the naive construction"
    assert np.all(approx.smooth.value(x) > 0)


# --------------------------------------------------------------------------
# Gap: closed forms and bounds.


def test_gap_bounds_closed_form():
    k = 40.0
    cases = [
        (NormBall([1.5, 1.5], 0.5, 1), 2 * math.log(2) / k),
        (NormBall([0.0, 0.0, 0.0], 1.0, 1), 3 * math.log(2) / k),
        (NormBall([0.0, 0.0], 2.0, "inf"), math.log(4) / k),
        (Box([0.0, 0.0, 0.0], [1.0, 2.0, 3.0]), math.log(6) / k),
        (Polytope([[1.0, 0.0], [0.0, 1.0], [-1.0, -1.0]], [1.0, 1.0, 0.5]), math.log(3) / k),
        (scenario3_safe(2), math.log(5) / k),
        (Complement(Polytope([[1.0, 0.0], [0.0, 1.0], [-1.0, -1.0]], [1.0, 1.0, 0.5])), math.log(3) / k),
        (Complement(Box([0.0, 0.0], [1.0, 1.0])), math.sqrt(2) * math.log(4) / k),
        (Complement(NormBall([0.0, 0.0, 0.0], 1.0, 1)), math.sqrt(3) * 3 * math.log(2) / k),
        (Tightened(NormBall([0.0, 0.0], 2.0, "inf"), 0.1), math.log(4) / k),
        (
            Tightened(Complement(Box([0.0, 0.0], [1.0, 1.0])), 0.1),
            math.sqrt(2) * math.log(4) / k + 0.1 * (math.sqrt(2) - 1),
        ),
    ]
    for exact, bound in cases:
        approx = smooth_inner(exact, k)
        assert approx.gap == pytest.approx(bound, rel=1e-12), exact.describe()
        assert 0.0 <= approx.gap_measured <= approx.gap + TOL, exact.describe()
        assert approx.gap_measured >= 0.25 * approx.gap, exact.describe()  # the bound is not vacuous


def test_square_corner_gap_matches_closed_form():
    """At a square's corner two facets are active: the smooth boundary is log(2)/k deep."""
    k = 50.0
    square = NormBall([0.0, 0.0], 2.0, "inf")
    approx = smooth_inner(square, k)
    t = brentq(lambda s: approx.smooth.value([2.0 - s, 2.0 - s]), 0.0, 1.0)  # depth on the diagonal
    assert t == pytest.approx(math.log(2) / k, rel=1e-9)
    # mid-edge the far facets are e^{-4k} away: the smooth boundary is on the square
    mid = brentq(lambda s: approx.smooth.value([2.0 - s, 0.0]), 0.0, 1.0)
    assert mid < 1e-15 + 2 * math.exp(-2 * k * 2.0) / k
    assert math.log(2) / k * 0.95 <= approx.gap_measured <= math.log(4) / k
    assert approx.gap == pytest.approx(math.log(4) / k)


def test_default_tightness_and_already_smooth():
    approx = smooth_inner(NormBall([1.5, 1.5], 0.5, 1))
    assert approx.tightness == DEFAULT_TIGHTNESS
    assert approx.gap == pytest.approx(2 * math.log(2) / DEFAULT_TIGHTNESS)
    for s in (Ball([0.0, 0.0], 1.0), NormBall([0.0, 0.0], 1.0, 2), Complement(Ball([0.0, 0.0], 1.0))):
        same = smooth_inner(s)
        assert same.smooth is s and same.gap == 0.0 and same.gap_measured == 0.0
        assert "smooth" in same.method


def test_sharper_k_means_smaller_gap_and_larger_set():
    exact = NormBall([0.0, 0.0], 1.0, 1)
    rng = np.random.default_rng(5)
    x = rng.uniform(-1.2, 1.2, size=(20000, 2))
    previous = None
    for k in (10.0, 30.0, 100.0, 300.0):
        approx = smooth_inner(exact, k)
        inside = approx.smooth.value(x) <= 0
        if previous is not None:
            assert np.all(inside[previous])  # nested: h~_k decreases with k
            assert inside.sum() > previous.sum()
        previous = inside
    assert previous.mean() > 0.98 * (exact.value(x) <= 0).mean()


def test_gap_measured_is_nan_without_bounded_region():
    s = Intersection([Polytope([[1.0, 0.0]], [1.0]), Polytope([[0.0, 1.0]], [1.0])])  # a quadrant
    approx = smooth_inner(s, 20.0)
    assert math.isnan(approx.gap_measured)
    assert approx.gap == pytest.approx(math.log(2) / 20.0)
    assert math.isnan(smooth_inner(NormBall([0.0], 1.0, 1), 20.0, samples=0).gap_measured)


# --------------------------------------------------------------------------
# Independent implementations of the soft maxima.


@pytest.mark.parametrize("n", [1, 2, 3, 4])
def test_soft_l1_ball_is_log_sum_exp_over_all_facets(n):
    rng = np.random.default_rng(n)
    c = rng.normal(size=n)
    r, k = 0.7, 13.0
    s = SoftL1Ball(c, r, k, shift=0.05)
    signs = np.array(list(itertools.product([-1.0, 1.0], repeat=n)))
    x = c + rng.normal(size=(500, n))
    pieces = ((x - c) @ signs.T - r) / math.sqrt(n)
    np.testing.assert_allclose(s.value(x), logsumexp(k * pieces, axis=1) / k - 0.05, atol=1e-12)


def test_soft_max_affine_is_scipy_logsumexp():
    rng = np.random.default_rng(8)
    A = rng.normal(size=(7, 3))
    b = rng.normal(size=7)
    k = 9.0
    s = SoftMaxAffine(A, b, k, shift=0.2)
    x = rng.normal(size=(300, 3))
    pieces = (x @ A.T - b) / np.linalg.norm(A, axis=1)
    np.testing.assert_allclose(s.value(x), logsumexp(k * pieces, axis=1) / k - 0.2, atol=1e-12)


def test_soft_max_of_parts_matches_definition():
    rng = np.random.default_rng(9)
    parts = (Ball([0.0, 0.0], 1.0), Complement(Ball([2.0, 0.0], 0.5)), SoftL1Ball([0.5, 0.5], 1.0, 7.0))
    s = SoftMax(parts, 5.0, shift=0.1)
    x = rng.normal(size=(200, 2)) * 2
    values = np.stack([p.value(x) for p in parts], axis=1)
    np.testing.assert_allclose(s.value(x), logsumexp(5.0 * values, axis=1) / 5.0 - 0.1, atol=1e-12)


# --------------------------------------------------------------------------
# Gradients, Lipschitz constant, distance-like property.


def smooth_examples(rng):
    """Smooth approximations of assorted sets, with a flag for ball-free ones (C^infinity)."""
    out = []
    for kind in ALL_KINDS:
        for n in (2, 3):
            exact, _ = random_exact_set(rng, kind, n)
            out.append(smooth_inner(exact, float(rng.choice([30.0, 100.0])), samples=500))
    return out


def test_gradient_matches_finite_differences():
    rng = np.random.default_rng(21)
    step = 1e-6
    for approx in smooth_examples(rng):
        s = approx.smooth
        x = rng.uniform(-3.5, 3.5, size=(300, s.dim))
        h, g = s.value_and_gradient(x)
        np.testing.assert_allclose(h, s.value(x), atol=1e-14)
        np.testing.assert_allclose(g, s.gradient(x), atol=1e-14)
        fd = np.empty_like(x)
        for i in range(s.dim):
            e = np.zeros(s.dim)
            e[i] = step
            fd[:, i] = (s.value(x + e) - s.value(x - e)) / (2 * step)
        # Euclidean balls used as parts have a kink at their centre only: skip states near one.
        centres = [p.center for p in _balls(s)]
        far = np.ones(len(x), bool)
        for c in centres:
            far &= np.linalg.norm(x - c, axis=1) > 1e-3
        np.testing.assert_allclose(g[far], fd[far], atol=2e-6, err_msg=approx.method)


def _balls(s):
    if isinstance(s, Ball):
        return [s]
    if isinstance(s, Complement):
        return _balls(s.inner)
    if isinstance(s, Tightened):
        return _balls(s.base)
    if isinstance(s, SoftMax):
        return [b for p in s.parts for b in _balls(p)]
    return []


def test_one_lipschitz_and_distance_like():
    rng = np.random.default_rng(22)
    for approx in smooth_examples(rng):
        s = approx.smooth
        n = s.dim
        x = rng.uniform(-3.5, 3.5, size=(2000, n))
        h, g = s.value_and_gradient(x)
        assert np.all(np.linalg.norm(g, axis=1) <= 1.0 + 1e-12), approx.method
        y = x + rng.normal(size=x.shape) * 10.0 ** rng.uniform(-4, 0.5, (len(x), 1))
        assert np.all(np.abs(s.value(y) - h) <= np.linalg.norm(y - x, axis=1) * (1 + 1e-12) + 1e-14)
        # distance-like: the ball of radius |h(x)| around x stays on x's side of the boundary
        u = rng.normal(size=x.shape)
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        on_sphere = s.value(x + np.abs(h)[:, None] * u)
        assert np.all(on_sphere[h < 0] <= 1e-12), approx.method
        assert np.all(on_sphere[h > 0] >= -1e-12), approx.method
        # and the worst direction, the gradient, for the points inside
        g_unit = g / np.maximum(np.linalg.norm(g, axis=1, keepdims=True), 1e-300)
        toward = s.value(x + np.abs(h)[:, None] * g_unit)
        assert np.all(toward[h < 0] <= 1e-12), approx.method


def test_tightening_the_smooth_set_is_sound_for_the_exact_set():
    """h~ + m <= 0 => h_E <= -m: the controller's margin is a verified margin."""
    rng = np.random.default_rng(23)
    target = NormBall([1.5, 1.5], 0.5, 1)
    approx = smooth_inner(target, 50.0)
    margin = 0.05
    tightened = approx.smooth.tightened(margin)
    x = rng.uniform(0.9, 2.1, size=(20000, 2))
    inside = tightened.value(x) <= 0
    assert inside.sum() > 1000
    assert np.all(target.value(x[inside]) <= -margin + TOL)
    # the same holds when the exact set is tightened first
    approx2 = smooth_inner(target.tightened(margin), 50.0)
    np.testing.assert_allclose(approx2.smooth.value(x), tightened.value(x), atol=1e-14)


# --------------------------------------------------------------------------
# Numerics, shapes, errors.


def test_numerically_stable_far_away():
    sets = [
        NormBall([0.0, 0.0, 0.0], 1.0, 1),
        Box([0.0, 0.0], [1.0, 1.0]),
        scenario3_safe(2),
        Complement(NormBall([0.0, 0.0], 1.0, "inf")),
        Complement(Intersection([Box([0.0, 0.0], [1.0, 1.0]), NormBall([0.0, 0.0], 1.0, 1)])),
    ]
    for exact in sets:
        approx = smooth_inner(exact, 1000.0)
        n = exact.dim
        x = np.vstack([np.full(n, 1e8), np.full(n, -1e7), np.r_[1e6, np.zeros(n - 1)], np.zeros(n)])
        with np.errstate(over="raise", invalid="raise", divide="raise"):
            h, g = approx.smooth.value_and_gradient(x)
        assert np.all(np.isfinite(h)) and np.all(np.isfinite(g))
        # far away the soft max is the max: h~ agrees with the facet maximum to O(log N / k)
        assert np.all(np.abs(h[:3]) > 1e5)


def test_batch_shapes_match_single_states():
    rng = np.random.default_rng(24)
    for approx in smooth_examples(rng)[:12]:
        s = approx.smooth
        x = rng.normal(size=(3, 4, s.dim))
        h, g = s.value_and_gradient(x)
        assert h.shape == (3, 4) and g.shape == (3, 4, s.dim)
        for idx in [(0, 0), (2, 3), (1, 2)]:
            hi, gi = s.value_and_gradient(x[idx])
            assert np.asarray(hi).shape == () and np.asarray(gi).shape == (s.dim,)
            np.testing.assert_allclose(hi, h[idx], atol=1e-14)
            np.testing.assert_allclose(gi, g[idx], atol=1e-14)


class _Star(Set):
    """A non-smooth set kind the module does not know."""

    smooth = False
    dim = 2

    def value(self, x):
        return np.abs(np.asarray(x)).max(axis=-1) - 1

    def gradient(self, x):
        return np.zeros_like(np.asarray(x, float))


def test_errors():
    square = NormBall([0.0, 0.0], 1.0, "inf")
    for bad in (0.0, -1.0, math.nan, math.inf, "sharp"):
        with pytest.raises(ValueError, match="tightness"):
            smooth_inner(square, bad)
    with pytest.raises(ValueError, match="samples"):
        smooth_inner(square, 10.0, samples=-1)
    with pytest.raises(TypeError, match="no smooth approximation"):
        smooth_inner(_Star())
    with pytest.raises(TypeError, match="no smooth approximation"):
        smooth_inner(Complement(_Star()))
    with pytest.raises(TypeError, match="needs a Set"):
        smooth_inner([[0.0, 0.0], 1.0])  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="empty"):
        smooth_inner(NormBall([0.0, 0.0], 0.02, 1), 10.0)  # gap 0.14 > depth 0.014
    with pytest.raises(ValueError, match="negative"):
        smooth_inner(Tightened(square, -0.1))
    with pytest.raises(ValueError, match="positive"):
        smooth_inner(Complement(Tightened(square, 0.1)))
    with pytest.raises(ValueError, match="not smooth"):
        SoftMax((square, Ball([0.0, 0.0], 1.0)), 10.0)
    with pytest.raises(ValueError, match="same dimension"):
        SoftMax((Ball([0.0, 0.0], 1.0), Ball([0.0], 1.0)), 10.0)
    with pytest.raises(ValueError, match="zero row"):
        SoftMaxAffine([[0.0, 0.0]], [1.0], 10.0)
    with pytest.raises(ValueError, match="sharpness"):
        SoftL1Ball([0.0], 1.0, 0.0)
    with pytest.raises(ValueError, match="radius"):
        SoftL1Ball([0.0], -1.0, 3.0)


def test_result_is_frozen_and_described():
    approx = smooth_inner(scenario3_safe(2), 50.0)
    assert isinstance(approx, SmoothApproximation)
    with pytest.raises(AttributeError):
        approx.gap = 0.0  # type: ignore[misc]
    assert "log-sum-exp" in approx.method
    assert "soft max" in approx.smooth.describe()
    lo, hi = approx.smooth.bounding_box()
    np.testing.assert_allclose(lo, [-2, -2], atol=1e-9)
    np.testing.assert_allclose(hi, [2, 2], atol=1e-9)


def test_float_fast_path_matches_numpy_path():
    """value_and_gradient_list (the controller's hot path) equals value_and_gradient."""
    import math as _math

    from stlqp.sets.base import Complement
    from stlqp.sets.nonsmooth import Box, Intersection, NormBall, Polytope
    from stlqp.sets.smooth import Ball

    rng = np.random.default_rng(5)
    exact_sets = [
        Intersection((NormBall([0.0, 0.0], 2.0, _math.inf), Complement(Ball([0.0, 0.0], 1.0)))),
        NormBall([1.5, -1.5], 0.5, 1),
        NormBall([0.2, 0.1, -0.3], 0.7, 1),
        Box([-1.0, -2.0], [1.0, 0.5]),
        Polytope(rng.normal(size=(5, 3)), np.ones(5)),
        Complement(Box([-0.5, -3.0], [0.5, 3.0])),
    ]
    for exact in exact_sets:
        smooth = smooth_inner(exact).smooth
        for x in rng.uniform(-3, 3, (200, exact.dim)):
            h, g = smooth.value_and_gradient(x)
            hl, gl = smooth.value_and_gradient_list(x.tolist())
            assert abs(float(h) - hl) <= 1e-12 * max(1.0, abs(hl))
            np.testing.assert_allclose(gl, g, rtol=1e-12, atol=1e-12)
