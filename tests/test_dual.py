"""Dual numbers over the row kernel (stlqp.core.dual): closed forms, three evaluators, nesting, opaque pieces.

``DualOps(base, n)`` runs a kernel formula on ``(value, d value / dx)`` pairs
whose entries are values of ``base``: plain floats, NumPy batches, or lines
of generated code. Each derivative here is checked against its closed form
(the calculus rule, or the Hessian of a set written out by hand), the three
bases must agree with each other on the same states, a dual of duals must
give second derivatives, and the central differences used for opaque sets
and models must agree with the exact derivatives to about ``1e-6``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from stlqp.core.dual import FD_STEP, Dual, DualOps
from stlqp.core.kernel import ARRAY_OPS, FLOAT_OPS, CodeOps
from stlqp.models.dynamics import ControlAffine
from stlqp.models.expression import expression_model
from stlqp.sets.base import Set
from stlqp.sets.smooth import Ball, Ellipse, Halfspace
from stlqp.sets.smoothing import SoftMaxAffine

# --------------------------------------------------------------------------
# the three evaluators of one formula on dual numbers
# --------------------------------------------------------------------------


def _unpack(dual: DualOps, outputs):
    """Per output ``[value, d/dx_0, ..., d/dx_{n-1}]`` (base values or constants)."""
    return [[dual.value(v), *dual.tangent(v)] for v in outputs]


def on_floats(fn, X):
    """``fn(ops, x) -> outputs`` on DualOps(FLOAT_OPS) at each state: shape (N, outputs, 1 + n)."""
    X = np.asarray(X, dtype=float)
    out = []
    for x in X:
        dual = DualOps(FLOAT_OPS, X.shape[1])
        out.append(np.array(_unpack(dual, fn(dual, dual.variables(x.tolist()))), dtype=float))
    return np.array(out)


def on_arrays(fn, X):
    """The same on DualOps(ARRAY_OPS): the whole batch at once."""
    X = np.asarray(X, dtype=float)
    N, n = X.shape
    dual = DualOps(ARRAY_OPS, n)
    rows = _unpack(dual, fn(dual, dual.variables([X[:, i] for i in range(n)])))
    return np.array([[np.broadcast_to(np.asarray(v, dtype=float), (N,)) for v in row] for row in rows]).transpose(
        2, 0, 1
    )


def compiled(fn, n):
    """The same on DualOps(CodeOps): one generated function ``x -> list`` (as rows.compile_assemble writes it)."""
    code = CodeOps(("x",))
    names = [f"x{i}" for i in range(n)]
    code.line(f"{', '.join(names)}, = x")
    dual = DualOps(code, n)
    rows = _unpack(dual, fn(dual, dual.variables([code.symbol(name) for name in names])))
    code.line("return [" + ", ".join(code.text(v) for row in rows for v in row) + "]")
    program = code.compile("derivatives", "<test_dual>")
    assert program is not None
    width = 1 + n

    def run(X):
        out = [program(list(map(float, x))) for x in np.asarray(X, dtype=float)]
        return np.array(out, dtype=float).reshape(len(out), -1, width)

    run.source = program.source
    return run


def three(fn, X):
    """The results of the three evaluators (they must agree); the float one is returned."""
    X = np.asarray(X, dtype=float)
    floats, arrays, code = on_floats(fn, X), on_arrays(fn, X), compiled(fn, X.shape[1])(X)
    scale = 1.0 + np.abs(floats)
    np.testing.assert_allclose(arrays, floats, rtol=0, atol=1e-12 * scale.max())
    np.testing.assert_allclose(code, floats, rtol=0, atol=1e-12 * scale.max())
    return floats


# --------------------------------------------------------------------------
# elementary functions: d phi(a.x + b) / dx = phi'(a.x + b) a
# --------------------------------------------------------------------------

UNARY = {
    "sin": (lambda ops, v: ops.sin(v), math.sin, math.cos, (-50, 50)),
    "cos": (lambda ops, v: ops.cos(v), math.cos, lambda t: -math.sin(t), (-50, 50)),
    "exp": (lambda ops, v: ops.exp(v), math.exp, math.exp, (-20, 20)),
    "log": (lambda ops, v: ops.log(v), math.log, lambda t: 1.0 / t, (1e-3, 1e3)),
    "log1p": (lambda ops, v: ops.log1p(v), math.log1p, lambda t: 1.0 / (1.0 + t), (-0.99, 1e3)),
    "tanh": (lambda ops, v: ops.tanh(v), math.tanh, lambda t: 1.0 - math.tanh(t) ** 2, (-10, 10)),
    "atan": (lambda ops, v: ops.atan(v), math.atan, lambda t: 1.0 / (1.0 + t * t), (-100, 100)),
    "sqrt": (lambda ops, v: ops.sqrt(v), math.sqrt, lambda t: 0.5 / math.sqrt(t), (1e-3, 1e3)),
    "abs": (lambda ops, v: ops.abs(v), abs, lambda t: math.copysign(1.0, t), (-100, 100)),
    "square": (lambda ops, v: v * v, lambda t: t * t, lambda t: 2 * t, (-100, 100)),
    "cube": (lambda ops, v: v**3, lambda t: t**3, lambda t: 3 * t * t, (-20, 20)),
    "reciprocal": (lambda ops, v: 2.0 / v, lambda t: 2.0 / t, lambda t: -2.0 / t**2, (0.01, 100)),
    "negative": (lambda ops, v: 3.0 - (-v), lambda t: 3.0 + t, lambda t: 1.0, (-100, 100)),
}

coefficient = st.floats(-3, 3, allow_nan=False).filter(lambda a: abs(a) > 1e-3)


@pytest.mark.parametrize("name", sorted(UNARY))
@settings(max_examples=40, deadline=None)
@given(data=st.data(), a=st.tuples(coefficient, coefficient))
def test_elementary_derivatives_equal_their_closed_forms(name, data, a):
    kernel, phi, dphi, (low, high) = UNARY[name]
    # states whose argument t = a.x lies in the function's domain, away from abs's kink
    ts = data.draw(st.lists(st.floats(low, high, allow_nan=False), min_size=1, max_size=4))
    assume(name != "abs" or all(abs(t) > 1e-9 for t in ts))
    X = np.array([[t / (2 * a[0]), t / (2 * a[1])] for t in ts])

    def fn(ops, x):
        return [kernel(ops, a[0] * x[0] + a[1] * x[1])]

    got = three(fn, X)
    for k, x in enumerate(X):
        t = a[0] * x[0] + a[1] * x[1]
        expected = [phi(t), dphi(t) * a[0], dphi(t) * a[1]]
        np.testing.assert_allclose(got[k, 0], expected, rtol=1e-10, atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(X=st.lists(st.tuples(*[st.floats(-5, 5, allow_nan=False)] * 3), min_size=1, max_size=5))
def test_functions_of_several_duals_equal_their_closed_forms(X):
    X = np.array(X)

    def fn(ops, x):
        u, v, w = x
        r = ops.hypot([u, 2.0 * v, w - 1.0])
        top = ops.maximum([u, v * w, -u])
        q = ops.divide_or_zero([u * v, w], 1.0 + u * u)
        total = ops.total([u, v * v, 3.0])
        dot = ops.dot([u, 2.0, v], [w, v, 1.0])  # u w + 2 v + v
        chosen = ops.where(u > v, u * w, v - w)
        ratio = (u + 7.0) / (v * v + 1.0)
        return [r, top, *q, total, dot, chosen, ratio]

    got = three(fn, X)
    for k, (u, v, w) in enumerate(X):
        r = math.sqrt(u * u + 4 * v * v + (w - 1) ** 2)
        d_r = [u / r, 4 * v / r, (w - 1) / r] if r > 0 else [0.0, 0.0, 0.0]
        candidates = [(u, [1, 0, 0]), (v * w, [0, w, v]), (-u, [-1, 0, 0])]
        best = max(candidates, key=lambda c: c[0])  # max() keeps the first of equals, as the kernel does
        den = 1 + u * u
        expected = [
            [r, *d_r],
            [best[0], *best[1]],
            [u * v / den, v / den - u * v * 2 * u / den**2, u / den, 0.0],
            [w / den, -w * 2 * u / den**2, 0.0, 1 / den],
            [u + v * v + 3, 1.0, 2 * v, 0.0],
            [u * w + 3 * v, w, 3.0, u],
            [u * w, w, 0.0, u] if u > v else [v - w, 0.0, 1.0, -1.0],
            [(u + 7) / (v * v + 1), 1 / (v * v + 1), -(u + 7) * 2 * v / (v * v + 1) ** 2, 0.0],
        ]
        np.testing.assert_allclose(got[k], expected, rtol=1e-10, atol=1e-12)


def test_derivatives_at_the_kinks_are_taken_as_zero_and_stay_finite():
    def fn(ops, x):
        u, v = x
        return [ops.sqrt(u * u), ops.hypot([u, v]), *ops.divide_or_zero([u + 1.0], u * v)]

    got = three(fn, np.array([[0.0, 0.0], [0.0, 2.0]]))
    assert np.all(np.isfinite(got))
    np.testing.assert_array_equal(got[0, 0], [0.0, 0.0, 0.0])  # sqrt(u^2) at u = 0
    np.testing.assert_array_equal(got[:, 1, 1:], [[0.0, 0.0], [0.0, 1.0]])  # hypot: 0 at the origin
    np.testing.assert_array_equal(got[:, 2], 0.0)  # divide_or_zero with d = 0: the quotient and its slope are 0


def test_exact_zeros_are_skipped_so_a_constant_jacobian_writes_no_code():
    code = CodeOps(("x",))
    code.line("x0, x1, = x")
    dual = DualOps(code, 2)
    x = dual.variables([code.symbol("x0"), code.symbol("x1")])
    y = 2.0 * x[0] + 0.0 * x[1]
    assert y.tangent == (2.0, 0.0)  # constants, no generated line for them
    assert all(isinstance(t, float) for t in (3.0 * x[1] - x[1]).tangent)
    with pytest.raises(TypeError, match="no truth value"):
        bool(x[0])
    with pytest.raises(TypeError, match="constant power"):
        x[0] ** x[1]
    with pytest.raises(TypeError, match="call_set or call_field"):
        dual.call(math.sin, x[0])


# --------------------------------------------------------------------------
# Hessians of the sets' formulas: the tangent of the gradient
# --------------------------------------------------------------------------


def set_hessian(region: Set):
    """``fn`` giving ``h``, then the gradient entries, as duals: their tangents are dh/dx and the Hessian."""

    def fn(ops, x):
        h, gradient = region.formula(ops, x)
        return [h, *gradient]

    return fn


vectors = st.lists(st.floats(-4, 4, allow_nan=False), min_size=3, max_size=3)


@settings(max_examples=60, deadline=None)
@given(c=vectors, r=st.floats(0.2, 3), X=st.lists(vectors, min_size=1, max_size=4))
def test_hessian_of_a_ball_is_the_projection_over_the_distance(c, r, X):
    X = np.array(X)
    c = np.array(c)
    d = X - c
    assume(np.all(np.linalg.norm(d, axis=1) > 1e-3))
    got = three(set_hessian(Ball(c, r)), X)
    for k, dk in enumerate(d):
        norm = np.linalg.norm(dk)
        hessian = (np.eye(3) - np.outer(dk, dk) / norm**2) / norm
        np.testing.assert_allclose(got[k, 0], [norm - r, *(dk / norm)], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(got[k, 1:, 0], dk / norm, rtol=1e-12, atol=1e-12)  # the gradient again
        np.testing.assert_allclose(got[k, 1:, 1:], hessian, rtol=1e-9, atol=1e-12 / norm)


@settings(max_examples=60, deadline=None)
@given(
    c=vectors,
    axes=st.lists(st.floats(0.2, 4), min_size=3, max_size=3),
    X=st.lists(vectors, min_size=1, max_size=4),
)
def test_hessian_of_an_ellipse_equals_its_closed_form(c, axes, X):
    # h = s (q - 1), q = sqrt(d' W d), W = diag(1/a^2): grad = s W d / q, Hessian = s (W / q - W d d' W / q^3)
    X, c, axes = np.array(X), np.array(c), np.array(axes)
    W = np.diag(1 / axes**2)
    s = axes.min()
    d = X - c
    q = np.sqrt(np.einsum("ki,ij,kj->k", d, W, d))
    assume(np.all(q > 1e-3))
    got = three(set_hessian(Ellipse(c, axes)), X)
    for k, dk in enumerate(d):
        Wd = W @ dk
        hessian = s * (W / q[k] - np.outer(Wd, Wd) / q[k] ** 3)
        np.testing.assert_allclose(got[k, 0, 1:], s * Wd / q[k], rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(got[k, 1:, 1:], hessian, rtol=1e-8, atol=1e-10 * np.abs(hessian).max())


def test_hessian_of_a_halfspace_is_zero_and_writes_no_code():
    region = Halfspace([1.0, -2.0, 0.5], 0.3)
    X = np.random.default_rng(0).uniform(-3, 3, (5, 3))
    got = three(set_hessian(region), X)
    np.testing.assert_array_equal(got[:, 1:, 1:], 0.0)
    dual = DualOps(FLOAT_OPS, 3)
    _, gradient = region.formula(dual, dual.variables([0.1, 0.2, 0.3]))
    assert all(isinstance(g, float) for g in gradient)  # constants: no dual numbers at all


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), k=st.floats(0.5, 60))
def test_hessian_of_a_soft_maximum_equals_central_differences_of_its_gradient(seed, k):
    rng = np.random.default_rng(seed)
    rows = int(rng.integers(1, 6))
    region = SoftMaxAffine(rng.normal(size=(rows, 3)) + 0.05, rng.uniform(0.2, 2, rows), k, rng.uniform(-0.1, 0.1))
    X = rng.uniform(-2, 2, (4, 3))
    got = three(set_hessian(region), X)
    for i, x in enumerate(X):
        step = 1e-6 / max(1.0, k)
        columns = []
        for j in range(3):
            e = np.zeros(3)
            e[j] = step
            columns.append((region.gradient(x + e) - region.gradient(x - e)) / (2 * step))
        numeric = np.array(columns).T  # [k, j] = d grad_k / dx_j
        scale = max(1.0, np.abs(numeric).max())
        np.testing.assert_allclose(got[i, 1:, 1:], numeric, rtol=0, atol=2e-5 * scale)
        np.testing.assert_allclose(got[i, 1:, 1:], got[i, 1:, 1:].T, rtol=0, atol=1e-9 * scale)  # symmetric
        assert np.linalg.eigvalsh(got[i, 1:, 1:]).min() >= -1e-9 * scale  # convex


# --------------------------------------------------------------------------
# nested duals: a dual of duals gives second derivatives
# --------------------------------------------------------------------------


def second_derivative(fn, x0: float, base=FLOAT_OPS):
    """``(f, f', f'')`` at ``x0`` from DualOps(DualOps(base, 1), 1)."""
    inner = DualOps(base, 1)
    outer = DualOps(inner, 1)
    (x,) = outer.variables(inner.variables([x0]))
    y = fn(outer, x)
    value, (slope,) = outer.value(y), outer.tangent(y)
    return inner.value(value), inner.value(slope), inner.tangent(slope)[0], inner.tangent(value)[0]


def scalar(ops, x):
    return ops.sin(x) * ops.exp(0.5 * x) + ops.sqrt(1.0 + x * x) + ops.atan(x) / (2.0 + ops.cos(x)) + ops.tanh(x) ** 2


def scalar_closed_form(t):
    s, c, e = math.sin(t), math.cos(t), math.exp(0.5 * t)
    r = math.sqrt(1 + t * t)
    a, den = math.atan(t), 2 + c
    th = math.tanh(t)
    f = s * e + r + a / den + th**2
    # d/dt
    f1 = c * e + 0.5 * s * e + t / r + (1 / (1 + t * t)) / den + a * s / den**2 + 2 * th * (1 - th**2)
    # d2/dt2, term by term
    f2 = (-s * e + c * e * 0.5) + 0.5 * (c * e + 0.5 * s * e)
    f2 += 1 / r**3
    da, dda = 1 / (1 + t * t), -2 * t / (1 + t * t) ** 2
    dden, ddden = -s, -c
    # (a / den)'' = a''/den - 2 a' den'/den^2 - a den''/den^2 + 2 a den'^2/den^3
    f2 += dda / den - 2 * da * dden / den**2 - a * ddden / den**2 + 2 * a * dden**2 / den**3
    f2 += 2 * (1 - th**2) ** 2 - 4 * th**2 * (1 - th**2)
    return f, f1, f2


@settings(max_examples=80, deadline=None)
@given(t=st.floats(-6, 6, allow_nan=False))
def test_a_dual_of_duals_gives_the_second_derivative(t):
    f, f1, f2, f1_again = second_derivative(scalar, t)
    ef, ef1, ef2 = scalar_closed_form(t)
    assert f == pytest.approx(ef, rel=1e-12, abs=1e-12)
    assert f1 == pytest.approx(ef1, rel=1e-10, abs=1e-12)
    assert f1_again == pytest.approx(ef1, rel=1e-10, abs=1e-12)  # the inner tangent is the same derivative
    assert f2 == pytest.approx(ef2, rel=1e-9, abs=1e-10)


def test_a_dual_of_duals_over_arrays_and_code_equals_the_float_one():
    ts = np.linspace(-5, 5, 17)
    floats = np.array([second_derivative(scalar, float(t))[:3] for t in ts])
    arrays = np.array(second_derivative(scalar, ts, ARRAY_OPS)[:3]).T
    np.testing.assert_allclose(arrays, floats, rtol=1e-12, atol=1e-12)
    code = CodeOps(("t",))
    results = second_derivative(scalar, code.symbol("t"), code)[:3]
    code.line("return [" + ", ".join(code.text(v) for v in results) + "]")
    program = code.compile("second", "<test_dual nested>")
    np.testing.assert_allclose([program(float(t)) for t in ts], floats, rtol=1e-12, atol=1e-12)


def test_duals_of_two_evaluators_stay_apart():
    # an outer constant that is an inner dual is not mistaken for an outer dual (the owner tags)
    inner = DualOps(FLOAT_OPS, 2)
    outer = DualOps(inner, 1)
    a, b = inner.variables([2.0, 3.0])
    (y,) = outer.variables([a])
    z = y * b  # b is a constant of the outer evaluator
    assert isinstance(z, Dual) and z.owner is outer
    assert inner.value(outer.value(z)) == 6.0
    assert inner.tangent(outer.value(z)) == (3.0, 2.0)  # d(ab)/d(a, b)
    assert inner.tangent(outer.tangent(z)[0]) == (0.0, 1.0)  # d b / d(a, b)
    assert outer.tangent(b) == (0.0,)


# --------------------------------------------------------------------------
# opaque pieces: central differences against the exact derivatives
# --------------------------------------------------------------------------


class OpaqueEllipse(Set):
    """An ellipse known only through NumPy (no formula): the kernel calls it (call_set)."""

    def __init__(self, center, axes) -> None:
        self.exact = Ellipse(center, axes)

    @property
    def dim(self) -> int:
        return self.exact.dim

    def value_and_gradient(self, x):
        x = np.asarray(x, dtype=float)
        return self.exact.value(x), self.exact.gradient(x)

    def _identity(self):
        return (id(self),)


def test_opaque_set_hessian_by_central_differences_equals_the_exact_one():
    region = OpaqueEllipse([0.5, -1.0, 2.0], [1.0, 2.0, 0.7])
    assert not region._has_formula()
    X = np.random.default_rng(3).uniform(-3, 3, (20, 3))
    got = three(set_hessian(region), X)
    exact = on_floats(set_hessian(region.exact), X)
    np.testing.assert_allclose(got[:, :, 0], exact[:, :, 0], rtol=1e-12, atol=1e-12)  # values: the same calls
    np.testing.assert_allclose(got[:, 0, 1:], exact[:, 0, 1:], rtol=1e-12, atol=1e-12)  # the gradient: exact
    np.testing.assert_allclose(got[:, 1:, 1:], exact[:, 1:, 1:], rtol=0, atol=1e-6)  # the Hessian: differences
    assert np.abs(got[:, 1:, 1:] - exact[:, 1:, 1:]).max() > 0  # differences really ran (not the formula)


def _pendulum_functions():
    def f(x):
        x = np.asarray(x, dtype=float)
        return np.stack([x[..., 1], -9.81 * np.sin(x[..., 0]) - 0.2 * x[..., 1]], axis=-1)

    def g(x):
        x = np.asarray(x, dtype=float)
        out = np.zeros(x.shape[:-1] + (2, 1))
        out[..., 1, 0] = 1.0 + 0.5 * np.cos(x[..., 0])
        return out

    return ControlAffine(f, g, 2, 1, vectorized=True)


def _pendulum_expression():
    return expression_model(("q", "qd"), ("u",), ["qd", "-9.81*sin(q) - 0.2*qd"], [["0"], ["1 + 0.5*cos(q)"]])


def field_fn(system):
    def fn(ops, x):
        f, g = system.vector_field(ops, x)
        return [*f, *(entry for row in g for entry in row)]

    return fn


def test_opaque_model_jacobians_by_central_differences_equal_the_exact_ones():
    X = np.random.default_rng(5).uniform(-3, 3, (25, 2))
    opaque = three(field_fn(_pendulum_functions()), X)
    symbolic = three(field_fn(_pendulum_expression()), X)  # exact: the SymPy form on duals
    for k, (q, _qd) in enumerate(X):
        # rows f0, f1, g00, g10; columns value, d/dq, d/dqd
        expected = [
            [X[k, 1], 0.0, 1.0],
            [-9.81 * math.sin(q) - 0.2 * X[k, 1], -9.81 * math.cos(q), -0.2],
            [0.0, 0.0, 0.0],
            [1 + 0.5 * math.cos(q), -0.5 * math.sin(q), 0.0],
        ]
        np.testing.assert_allclose(symbolic[k], expected, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(opaque[k], expected, rtol=0, atol=1e-6)


def test_central_difference_steps_scale_with_the_state():
    dual = DualOps(FLOAT_OPS, 2)
    assert dual._steps(dual.variables([0.0, -300.0])) == [FD_STEP, FD_STEP * 301.0]
