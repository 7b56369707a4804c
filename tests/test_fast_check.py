"""A fast ``stlqp check`` (issue 14 item 4, issue 16 item 2, issue 11 item 6): each shortcut against what it replaces.

* a set's formula compiled for one state or for batches gives the kernel's numbers bit for bit
  (``stlqp.sets.pointcode``), also the sign of a zero;
* a smooth inner approximation is made once per set;
* a double integrator written as expressions is read without SymPy, as the same model;
* the visits' grid distances need no SciPy sparse graphs;
* orders of visits that cannot be among the best are not searched, and a field's legs are measured once;
* a controller compiles its rows on its first step (``stlqp check`` never steps most of them).
"""

from __future__ import annotations

import math
import struct
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

import stlqp.logic.visits as visits
import stlqp.models.expression as expression
from stlqp.control.controller import Controller
from stlqp.control.qp import InputPolytope
from stlqp.core.kernel import ARRAY_OPS, FLOAT_OPS, CodeOps
from stlqp.data.phases import KeepTask, Phase, ReachTask
from stlqp.logic.geodesic import KeptDistances
from stlqp.logic.stl_parse import parse
from stlqp.logic.visits import order_visits
from stlqp.models.dynamics import single_integrator
from stlqp.models.expression import expression_model
from stlqp.sets.base import Complement, Set
from stlqp.sets.composed import OnCoordinates
from stlqp.sets.nonsmooth import Box, Intersection, NormBall
from stlqp.sets.pointcode import ARRAY_COMPILE_AFTER, COMPILE_AFTER, _ArrayCode, _compile, array_kernel, point_kernel
from stlqp.sets.separation import Separation
from stlqp.sets.smooth import Ball, Ellipse, Halfspace
from stlqp.sets.smoothing import SoftL1Ball, smooth_inner

ROOT = Path(__file__).resolve().parents[1]


def _bits(value: float) -> bytes:
    return struct.pack("<d", float(value))


def _same(a: tuple, b: tuple) -> bool:
    return _bits(a[0]) == _bits(b[0]) and [_bits(v) for v in a[1]] == [_bits(v) for v in b[1]]


def _region(kind: int, rng: np.random.Generator) -> Set:
    """A set of one of the kinds a check evaluates (smooth approximations of boxes, on some coordinates, ...)."""
    c = rng.uniform(-2, 2, 2)
    if kind == 0:
        return Ball(c, float(rng.uniform(0.2, 2)))
    if kind == 1:
        return Ellipse(c, rng.uniform(0.3, 2, 2))
    if kind == 2:
        return Halfspace(rng.normal(size=2), float(rng.normal()))
    if kind == 3:  # a box's log-sum-exp of facets, outside it, on (x, y) of a double integrator
        box = Box(c - 0.5, c + 0.5)
        return OnCoordinates(smooth_inner(box.complement()).smooth, (0, 1), 4)
    if kind == 4:
        return SoftL1Ball(c, float(rng.uniform(0.3, 2)), 30.0, 0.01)
    if kind == 5:  # a soft maximum of parts, tightened
        return smooth_inner(Intersection((Box(c - 1, c + 1), NormBall(c, 1.2, 1.0)))).smooth.tightened(0.05)
    return Separation((0, 1), (2, 3), float(rng.uniform(0.2, 1)), 4)


@settings(max_examples=150, deadline=None)
@given(kind=st.integers(0, 6), seed=st.integers(0, 2**32 - 1), zeros=st.booleans())
def test_a_compiled_formula_is_the_float_kernel_bit_for_bit(kind, seed, zeros):
    rng = np.random.default_rng(seed)
    region = _region(kind, rng)
    fn = _compile(region)
    assert fn is not None
    points = rng.uniform(-4, 4, (20, region.dim)).tolist()
    if zeros:  # signed zeros and points on the set's own numbers
        points += [[-0.0] * region.dim, [0.0] * region.dim]
    for x in points:
        assert _same(fn(*x), region.formula(FLOAT_OPS, x)), x


def test_a_compiled_formula_keeps_the_sign_of_a_zero():
    # h of a ball centred at -0.0, at x = -0.0: d = x - c is -0.0 - (-0.0) = 0.0 on floats, and the gradient
    # d / |d| entry 0.0; the generated code's shortcut "v - 0.0 is v" would give -0.0
    region = Ball([1.0, -0.0], 0.5)
    x = [-0.0, -0.0]
    expected = region.formula(FLOAT_OPS, x)
    assert _same(_compile(region)(*x), expected)
    plain = CodeOps(["x0", "x1"])
    h, g = region.formula(plain, [plain.symbol("x0"), plain.symbol("x1")])
    plain.line(f"return {plain.text(h)}, [{', '.join(plain.text(v) for v in g)}]")
    assert not _same(plain.compile("f", "<test>")(*x), expected)  # what this module writes differently


def test_a_set_compiles_its_formula_once_after_being_asked_often():
    region = OnCoordinates(smooth_inner(Box([0, 0], [1, 2]).complement()).smooth, (0, 1), 4)
    x = [0.3, 2.5, 1.0, -1.0]
    first = region.value_and_gradient_list(x)
    for _ in range(COMPILE_AFTER):
        assert point_kernel(region) is None or region.value_and_gradient_list(x) == first
    kernel = point_kernel(region)
    assert kernel is not None and point_kernel(region) is kernel  # kept with the set
    assert region.value_and_gradient_list(x) == first
    h, g = region.value_and_gradient(np.asarray(x))
    assert _bits(h) == _bits(first[0]) and g.tolist() == first[1]


def test_a_smooth_inner_approximation_is_made_once_per_set():
    box = Box([0, 0], [1, 2])
    first = smooth_inner(box)
    assert smooth_inner(box) is first
    assert smooth_inner(Box([0, 0], [1, 2])) is not first  # kept with the set, not in a global table
    assert smooth_inner(box, samples=100) is not first
    assert smooth_inner(box, samples=100).gap_measured == smooth_inner(Box([0, 0], [1, 2]), samples=100).gap_measured


@settings(max_examples=60, deadline=None)
@given(
    n=st.integers(1, 4),
    m=st.integers(1, 3),
    seed=st.integers(0, 2**32 - 1),
)
@example(n=4, m=2, seed=0)
def test_a_plain_linear_expression_model_is_the_sympy_model(n, m, seed):
    rng = np.random.default_rng(seed)
    state = [f"s{i}" for i in range(n)]
    f = [state[int(j)] if j < n else "0" for j in rng.integers(0, n + 1, n)]
    numbers = ["0", "1", "-1", "2.5", "0.1", "-0.75", "3"]
    g = [[numbers[int(k)] for k in rng.integers(0, len(numbers), m)] for _ in range(n)]
    inputs = [f"u{c}" for c in range(m)]
    plain = expression_model(state, inputs, f, g)
    original = expression._plain_linear
    expression._plain_linear = lambda *args: None  # the general path (SymPy)
    try:
        general = expression_model(state, inputs, f, g)
    finally:
        expression._plain_linear = original
    assert plain.symbolic is None and general.symbolic is not None
    for a, b in zip(plain.linear, general.linear):
        np.testing.assert_array_equal(a, b)
    X = rng.normal(size=(5, n))
    for x in (X, X[0], X[None], X.reshape(5, 1, n)):
        for field in ("drift", "input_matrix"):
            u, v = getattr(plain, field)(x), getattr(general, field)(x)
            assert u.shape == v.shape and np.array_equal(u, v)
    assert plain.name == general.name and plain.fg_list is None and general.fg_list is None


@pytest.mark.parametrize(
    ("f", "g"),
    [
        (["vx", "1"], [["0"], ["1"]]),  # a constant drift: not linear
        (["2*vx", "0"], [["0"], ["1"]]),  # a coefficient: the general path
        (["vx", "0"], [["0"], ["cos(x)"]]),  # g not constant
        (["vx", "0"], [["0"], ["1e3"]]),  # an exponent: the general path reads it
        (["vx", "0"], [["0"], ["nan"]]),
        (["vx", "0"], [["0", "1"], ["1"]]),  # ragged: the general path's error
    ],
)
def test_anything_but_names_and_plain_numbers_takes_the_general_path(f, g):
    assert expression._plain_linear(["x", "vx"], ["a"], f, g) is None


def _imported_by_check(example: str, module: str) -> bool:
    """Whether ``stlqp check examples/EXAMPLE`` imports ``module`` (in a fresh process)."""
    code = textwrap.dedent(
        f"""
        import contextlib, io, sys
        from stlqp.cli import main
        with contextlib.redirect_stdout(io.StringIO()):
            main(["check", {str(ROOT / "examples" / example)!r}])
        print({module!r} in sys.modules)
        """
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True)
    assert done.stdout.strip() in ("True", "False"), done.stdout + done.stderr
    return done.stdout.strip() == "True"


def test_checking_a_double_integrator_imports_no_sympy():
    assert not _imported_by_check("reach_avoid_di.toml", "sympy")


def test_ordering_visits_on_a_grid_imports_no_sparse_graphs():
    # stlpy's EitherOr for a double integrator: its visit orders are measured on a grid of the kept sets
    # (stlqp.core.grid.GridGraph), and its check plans no bridge chain: no SciPy sparse graphs, whose
    # import costs more than those few searches
    assert not _imported_by_check("stlpy_either_or_di.toml", "scipy.sparse")


def test_a_formula_that_tests_a_value_keeps_the_float_kernel():
    class Kinked(Set):
        dim = 1  # type: ignore[assignment]

        def formula(self, ops, x):
            return (x[0] if x[0] > 0 else -x[0]), [1.0 if x[0] > 0 else -1.0]  # a truth value: not generated

    region = Kinked()
    assert _compile(region) is None
    for _ in range(COMPILE_AFTER + 2):
        assert region.value_and_gradient_list([-2.0]) == (2.0, [-1.0])
    assert point_kernel(region) is None and math.isfinite(region.value_and_gradient_list([3.0])[0])


NAMES5 = ("A", "B", "C", "D", "E")


@settings(max_examples=40, deadline=None)
@given(
    centres=st.lists(st.tuples(st.floats(-8, 8), st.floats(-8, 8)), min_size=5, max_size=5),
    windows=st.lists(st.tuples(st.integers(0, 6), st.integers(1, 12)), min_size=5, max_size=5),
    count=st.integers(3, 5),
    keep=st.integers(1, 4),
    arena=st.booleans(),
)
def test_orders_left_out_early_are_never_among_the_best(centres, windows, count, keep, arena):
    # an order that cannot be placed at the least kept ratio is not searched (visits._cannot_enter): the
    # orderings returned are those of the full search of every order, in the same order, with the same ratios
    sets = {n: Ball(list(c), 0.7) for n, c in zip(NAMES5[:count], centres)}
    text = " & ".join(f"F[{a},{a + w}] {n}" for n, (a, w) in zip(NAMES5[:count], windows))
    if arena:  # a held set over the whole span: legs measured on its grid
        sets["arena"] = Ball([0.0, 0.0], 14.0)
        text += " & G[0,20] arena"
    formula = parse(text)
    fast = order_visits(formula, sets, initial_states=[[0.0, 0.0], [1.0, -1.0]], orders=keep)
    original = visits._cannot_enter
    visits._cannot_enter = lambda *args: False
    try:
        full = order_visits(formula, sets, initial_states=[[0.0, 0.0], [1.0, -1.0]], orders=keep)
    finally:
        visits._cannot_enter = original
    assert [(str(o.formula), o.steps, o.ratio) for o in fast] == [(str(o.formula), o.steps, o.ratio) for o in full]


@settings(max_examples=100, deadline=None)
@given(
    legs=st.lists(st.floats(0, 20), min_size=4, max_size=4),
    windows=st.lists(st.tuples(st.floats(0, 10), st.floats(0, 10)), min_size=3, max_size=3),
    r=st.floats(0, 50),
    s=st.floats(0, 50),
)
def test_placing_visits_without_holds_is_monotone_in_the_ratio(legs, windows, r, s):
    # what visits._cannot_enter relies on: placeable at a ratio means placeable at any smaller one
    events = [visits._Event(i, n, a, a + w, True) for i, (n, (a, w)) in enumerate(zip("ABC", windows))]
    table = {(None, "A"): legs[0], ("A", "B"): legs[1], ("B", "C"): legs[2], (None, "B"): legs[3]}
    table.update({(a, b): 1.0 for a in (None, "A", "B", "C") for b in "ABC" if (a, b) not in table})
    low, high = min(r, s), max(r, s)
    if visits._place(events, (), table, 0.0, high) is not None:
        assert visits._place(events, (), table, 0.0, low) is not None


def test_a_kept_field_answers_a_leg_it_measured_before_as_a_fresh_one():
    obstacle = Complement(Box([-1.0, -3.0], [1.0, 3.0]))
    target = Ball([4.0, 0.0], 0.5)
    points = np.array([[-4.0, 0.0], [-4.0, 1.0]])
    field = KeptDistances.around([obstacle], points, [target])
    first = [field.detour(p, target, float(np.linalg.norm(p - target.center)), target.center) for p in points]
    again = [field.detour(p, target, float(np.linalg.norm(p - target.center)), target.center) for p in points]
    fresh = KeptDistances.around([obstacle], points, [target])
    other = [fresh.detour(p, target, float(np.linalg.norm(p - target.center)), target.center) for p in points]
    assert first == again == other and first[0] > 8.0  # around the wall, longer than the straight 8
    assert field.clear(points[0], target.center) is False and field.clear(points[0], points[1]) is True


def test_a_controller_compiles_its_rows_on_the_first_step_only():
    system = single_integrator(2)
    phase = Phase(0.0, 10.0, (KeepTask(Ball([0, 0], 5.0), "safe"),), (ReachTask(Ball([2, 0], 0.5), 5.0, "goal"),))
    limits = InputPolytope.box([-1, -1], [1, 1])
    lazy = Controller(system, [phase], limits, prune=False)
    assert lazy.plan(0).fast_assemble._fn is None and not lazy.plan(0).fast_assemble._done  # nothing compiled yet
    x = np.array([-2.0, 0.5])
    u, _ = lazy.step(0.0, x)
    assert lazy.plan(0).fast_assemble._done and lazy.plan(0).fast_assemble._fn is not None
    fast = [M.copy() for M in lazy.assemble(0.0, x)[2:]]
    generic = [M.copy() for M in lazy.assemble_generic(0.0, x)[2:]]
    for a, b in zip(fast, generic):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(Controller(system, [phase], limits, prune=False).step(0.0, x)[0], u)


@settings(max_examples=100, deadline=None)
@given(kind=st.integers(0, 6), seed=st.integers(0, 2**32 - 1), size=st.sampled_from([1, 2, 7, 64, 300]))
def test_a_formula_compiled_for_batches_is_the_array_kernel_bit_for_bit(kind, seed, size):
    rng = np.random.default_rng(seed)
    region = _region(kind, rng)
    names = [f"x{i}" for i in range(region.dim)]
    full, value = _compile(region, _ArrayCode(names)), _compile(region, _ArrayCode(names), value_only=True)
    X = rng.uniform(-4, 4, (size, region.dim))
    X[0] = -0.0
    columns = [X[:, i] for i in range(region.dim)]
    h, g = region.formula(ARRAY_OPS, columns)
    fh, fg = full(*columns)
    as_bytes = lambda v: np.broadcast_to(np.asarray(v, dtype=float), (size,)).tobytes()  # noqa: E731
    assert as_bytes(fh) == as_bytes(h) == as_bytes(value(*columns))
    assert [as_bytes(v) for v in fg] == [as_bytes(v) for v in g]
    lines = len(value.source.splitlines()), len(full.source.splitlines())
    assert lines[0] < lines[1] if kind in (3, 4, 5) else lines[0] <= lines[1]  # h alone: the gradient's lines left out
    region_values = [region.value(X) for _ in range(ARRAY_COMPILE_AFTER + 1)]  # through the kept kernel
    assert array_kernel(region, value_only=True) is not None
    assert all(v.tobytes() == as_bytes(h) for v in region_values)


@settings(max_examples=40, deadline=None)
@given(
    dim=st.integers(1, 4),
    seed=st.integers(0, 2**32 - 1),
    k=st.floats(2.0, 80.0),
    margin=st.floats(0.0, 0.2),
)
def test_a_soft_one_ball_is_deepest_at_its_centre_without_a_search(dim, seed, k, margin):
    """The soft 1-ball's depth is read at its centre (its ``h`` is a sum of even convex functions of the
    coordinates' offsets): never shallower than the numerical search finds, and with no search run."""
    import stlqp.logic.depth as depth

    rng = np.random.default_rng(seed)
    region = SoftL1Ball(rng.uniform(-3, 3, dim), float(rng.uniform(0.2, 2.0)), k).tightened(margin)
    searched, _ = depth._numeric_depth([region], 0, 8)
    with pytest.MonkeyPatch.context() as m:
        m.setattr(depth, "_numeric_depth", lambda *args, **kwargs: pytest.fail("the numerical search ran"))
        found, point = depth.intersection_depth([region])
    assert np.array_equal(point, region.base.center)
    assert found == -float(region.value(point))
    assert found >= searched - 1e-12 * max(1.0, abs(searched))


@settings(max_examples=300, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.sampled_from([0, 1, 0.0, -0.0, 2.5, True, False, np.float64(0.0), np.float64(-1.5)]),
            st.sampled_from([0, 3, 0.0, -0.0, -2.0, np.float64(0.0), np.float64(0.25), 1e-300]),
        ),
        max_size=12,
    )
)
def test_the_float_kernels_dot_skips_exact_zeros_as_written(pairs):
    """``FLOAT_OPS.dot`` is ``sum(c v for the pairs without an exact number zero)``, bit for bit."""
    from stlqp.core.kernel import _is_zero

    coefficients, values = [c for c, _ in pairs], [v for _, v in pairs]
    expected = sum([c * v for c, v in pairs if not (_is_zero(c) or _is_zero(v))], 0.0)
    got = FLOAT_OPS.dot(coefficients, values)
    assert type(got) is type(expected) and _bits(got) == _bits(expected)
