"""Interval enclosures (stlqp.core.interval) and the Jacobian bounds built on them (stlqp.models.lipschitz).

Inclusion is checked at random points of random boxes against the plain float evaluation of the
same formula (hypothesis), and the Jacobian bounds against central differences of the model's
functions; opaque pieces are refused.
"""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stlqp.core.interval import INTERVAL_OPS, Interval, NotEnclosed
from stlqp.core.kernel import FLOAT_OPS
from stlqp.models.dynamics import ControlAffine, paper_scenario1, single_integrator
from stlqp.models.expression import expression_model
from stlqp.models.lipschitz import enclosable, jacobian_magnitudes, lipschitz_bound


def _formula(ops, x, y):
    """Every operation of the kernel that a model's formula uses, on two values."""
    a = ops.exp(-(x**2)) * ops.sin(3.0 * y) + ops.cos(x * y) - ops.tanh(y) / (2.0 + x * x)
    b = ops.sqrt(ops.abs(x) + 1.0) * ops.atan(y) + ops.log1p(x * x) - ops.log(2.0 + ops.abs(y))
    c = ops.where(x > y, x - y, 2.0 * y) + ops.maximum([x, y, 0.5]) + ops.hypot([x, y]) + x**3 - y ** (-2)
    return [a, b, c, ops.dot([x, 2.0], [y, x]), ops.total([x, y, 1.0])]


@settings(max_examples=200, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_the_enclosure_contains_every_value_on_the_box(seed):
    rng = np.random.default_rng(seed)
    centre = rng.uniform(-3, 3, 2)
    width = rng.uniform(0.0, 2.0, 2) * rng.choice([0.01, 1.0])
    lo, hi = centre - width, centre + width
    if lo[1] <= 0.0 <= hi[1]:  # y ** -2 is unbounded there: shift the box off 0
        lo[1], hi[1] = lo[1] + 3.5 * width[1] + 0.1, hi[1] + 3.5 * width[1] + 0.1
    boxes = _formula(INTERVAL_OPS, Interval(lo[0], hi[0]), Interval(lo[1], hi[1]))
    points = rng.uniform(lo, hi, (300, 2))
    for x, y in points:
        values = _formula(FLOAT_OPS, float(x), float(y))
        for v, box in zip(values, boxes):
            tol = 1e-9 * (1 + abs(v))
            assert box.lo - tol <= v <= box.hi + tol, (v, box)


def test_batches_of_boxes_and_the_cases_that_matter():
    lo, hi = np.array([-1.0, 0.5, 2.0]), np.array([1.0, 1.0, 3.0])
    v = Interval(lo, hi)
    sq = v * v  # a square never goes below 0 (not [-1, 1] x [-1, 1])
    assert np.allclose(sq.lo, [0.0, 0.25, 4.0]) and np.allclose(sq.hi, [1.0, 1.0, 9.0])
    inv = 1.0 / v
    assert inv.lo[0] == -np.inf and inv.hi[0] == np.inf and np.allclose(inv.lo[1:], [1.0, 1 / 3])
    c = INTERVAL_OPS.cos(Interval(np.array([0.1, 3.0, -1.0]), np.array([0.2, 3.5, 7.0])))
    assert np.allclose(c.lo, [math.cos(0.2), -1.0, -1.0]) and np.allclose(c.hi, [math.cos(0.1), math.cos(3.5), 1.0])
    with pytest.raises(NotEnclosed):
        bool(v > 0.0)  # an uncertain comparison cannot branch Python code
    with pytest.raises(NotEnclosed):
        INTERVAL_OPS.call(math.sin, v)


def _central_jacobians(system, x, step=1e-6):
    n = system.state_dim
    Jf, Jg = np.zeros((n, n)), np.zeros((system.input_dim, n, n))
    for j in range(n):
        e = np.zeros(n)
        e[j] = step
        Jf[:, j] = (system.drift(x + e) - system.drift(x - e)) / (2 * step)
        dg = (system.input_matrix(x + e) - system.input_matrix(x - e)) / (2 * step)
        for c in range(system.input_dim):
            Jg[c, :, j] = dg[:, c]
    return Jf, Jg


MODELS = {
    "scenario1": paper_scenario1(),
    "vortex": expression_model(["x", "y"], ["u"], ["-y*(x**2 + y**2)", "x*(x**2 + y**2)"], [["1"], ["x*y"]]),
    "pendulum": expression_model(["q", "w"], ["u"], ["w", "-9.8*sin(q) - 0.1*w"], [["0"], ["1/(1 + q**2)"]]),
    "river": expression_model(["x", "y"], ["ux", "uy"], ["0.8*exp(-y**2)", "0"], [["1", "0"], ["0", "1"]]),
}


@pytest.mark.parametrize("name", sorted(MODELS))
@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_the_jacobian_bounds_contain_the_jacobians_on_the_box(name, seed):
    system = MODELS[name]
    rng = np.random.default_rng(seed)
    centre = rng.uniform(-3, 3, 2)
    radius = rng.uniform(0.01, 1.0, 2)
    F, G = jacobian_magnitudes(system, centre - radius, centre + radius)
    ubar = rng.uniform(0.1, 5.0, system.input_dim)
    L = lipschitz_bound(system, centre - radius, centre + radius, ubar)
    for x in rng.uniform(centre - radius, centre + radius, (30, 2)):
        Jf, Jg = _central_jacobians(system, x)
        assert np.all(np.abs(Jf) <= F + 1e-5 * (1 + F)), (x, Jf, F)
        assert np.all(np.abs(Jg) <= G + 1e-5 * (1 + G)), (x, Jg, G)
        u = rng.uniform(-ubar, ubar)
        assert np.linalg.norm(Jf + np.einsum("c,cij->ij", u, Jg), 2) <= L * (1 + 1e-5) + 1e-5
    # a batch of boxes gives the boxes' bounds one by one
    lows = np.stack([centre - radius, centre - 2 * radius])
    highs = np.stack([centre + radius, centre + 2 * radius])
    batch = lipschitz_bound(system, lows, highs, ubar)
    assert batch[0] == pytest.approx(L) and batch[1] >= L - 1e-12


def test_linear_models_have_their_matrices_and_opaque_models_are_refused():
    A = np.array([[0.0, 1.0], [-2.0, -0.5]])
    B = np.array([[0.0], [1.0]])
    linear = ControlAffine(lambda x: x @ A.T, lambda x: B, 2, 1, linear=(A, B))
    F, G = jacobian_magnitudes(linear, [-1, -1], [1, 1])
    assert np.allclose(F, np.abs(A)) and not np.any(G)
    assert lipschitz_bound(single_integrator(2), [-1, -1], [1, 1], [3.0, 3.0]) == 0.0
    opaque = ControlAffine(lambda x: np.sin(x), lambda x: np.eye(2)[:, :1], 2, 1)
    assert "only as Python functions" in enclosable(opaque)
    assert enclosable(paper_scenario1()) is None
