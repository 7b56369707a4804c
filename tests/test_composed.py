"""Sets of a larger state (stlqp.sets.composed): sets on some coordinates and look-ahead sets.

``OnCoordinates(inner, S, n)`` is the cylinder ``{x in R^n | h(x_S) <= 0}``:
its value is the inner set's at ``x_S`` and its gradient the inner one on
``S``, exactly zero elsewhere; its smoothing keeps the inner set's gap
guarantee. ``LookAhead(base, (i, j), k, d)`` is ``{h(y) + d <= 0}`` with
``y = p + d (cos th, sin th)``: for a 1-Lipschitz (distance-like) ``h``,
``h(y) + d >= h(p)``, so the look-ahead set lies inside the set as written.
The spec key ``on = [...]`` refuses unknown, repeated and misplaced names
with one line naming the key.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stlqp.cli import EXIT_BAD_INPUT, main
from stlqp.control.controller import Controller
from stlqp.control.highorder import HighOrderError
from stlqp.control.options import ControllerOptions, LookAheadPoint
from stlqp.control.qp import InputPolytope
from stlqp.core.kernel import CodeOps
from stlqp.data.phases import KeepTask, Phase, ReachTask
from stlqp.models.expression import expression_model
from stlqp.sets.base import Set
from stlqp.sets.composed import LookAhead, OnCoordinates
from stlqp.sets.expression import ExpressionSet
from stlqp.sets.nonsmooth import Box, Polytope
from stlqp.sets.smooth import Ball, Ellipse, Halfspace
from stlqp.sets.smoothing import SoftMaxAffine, smooth_inner


def random_inner(rng: np.random.Generator, dim: int) -> Set:
    kind = int(rng.integers(0, 6))
    c = rng.uniform(-2, 2, dim)
    if kind == 0:
        return Ball(c, rng.uniform(0.3, 2))
    if kind == 1:
        return Ellipse(c, rng.uniform(0.3, 2, dim))
    if kind == 2:
        return Halfspace(rng.normal(size=dim) + 0.1, rng.uniform(-1, 1))
    if kind == 3:
        rows = int(rng.integers(1, 5))
        return SoftMaxAffine(rng.normal(size=(rows, dim)) + 0.05, rng.uniform(0.2, 2, rows), rng.uniform(2, 40))
    if kind == 4:
        half = rng.uniform(0.2, 2, dim)
        return Box(c - half, c + half)  # exact, non-smooth: NumPy only (an opaque set to the kernel)
    return Ball(c, rng.uniform(0.3, 2)).complement()


def numeric_gradient(region: Set, x: np.ndarray, step: float = 1e-6) -> np.ndarray:
    out = np.zeros_like(x)
    for i in range(x.size):
        e = np.zeros_like(x)
        e[i] = step
        out[i] = (float(region.value(x + e)) - float(region.value(x - e))) / (2 * step)
    return out


# --------------------------------------------------------------------------
# OnCoordinates
# --------------------------------------------------------------------------


@settings(max_examples=150, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(2, 6))
def test_a_set_on_coordinates_is_the_inner_set_there_and_flat_elsewhere(seed, n):
    rng = np.random.default_rng(seed)
    k = int(rng.integers(1, n + 1))
    coordinates = tuple(int(i) for i in rng.permutation(n)[:k])  # any order: the inner set's order
    inner = random_inner(rng, k)
    region = OnCoordinates(inner, coordinates, n)
    assert region.dim == n and region.smooth == inner.smooth and region.convex == inner.convex
    assert region.distance_like == inner.distance_like
    X = rng.uniform(-4, 4, (8, n))
    Xs = X[:, list(coordinates)]
    # batch (to rounding: a NumPy set sees a strided copy of the columns)
    np.testing.assert_allclose(region.value(X), inner.value(Xs), rtol=0, atol=1e-13)
    gradient = region.gradient(X)
    np.testing.assert_allclose(gradient[:, list(coordinates)], inner.gradient(Xs), rtol=0, atol=1e-13)
    others = [i for i in range(n) if i not in coordinates]
    np.testing.assert_array_equal(gradient[:, others], 0.0)
    for x, xs in zip(X, Xs):  # one state, floats; and the generated code
        h, g = region.value_and_gradient_list(x.tolist())
        assert h == pytest.approx(float(inner.value(xs)), rel=1e-14, abs=1e-14)
        code = CodeOps(("x",))
        names = [f"x{i}" for i in range(n)]
        code.line(f"{', '.join(names)}, = x")
        hc, gc = region.formula(code, [code.symbol(name) for name in names])
        assert all(gc[i] == 0.0 and isinstance(gc[i], float) for i in others)  # no code for the other coordinates
        code.line(f"return [{', '.join(code.text(v) for v in [hc, *gc])}]")
        program = code.compile("h", "<test_composed>")
        np.testing.assert_allclose(program(x.tolist()), [h, *g], rtol=1e-13, atol=1e-13)
        if inner.smooth and abs(h) > 1e-3:
            np.testing.assert_allclose(g, numeric_gradient(region, x), rtol=1e-5, atol=1e-6)


def test_coordinates_are_checked():
    with pytest.raises(ValueError, match="dimension 2 but is placed on 3"):
        OnCoordinates(Ball([0, 0], 1), (0, 1, 2), 4)
    with pytest.raises(ValueError, match="distinct"):
        OnCoordinates(Ball([0, 0], 1), (1, 1), 4)
    with pytest.raises(ValueError, match="between 0 and 3"):
        OnCoordinates(Ball([0, 0], 1), (0, 4), 4)


def test_sampling_box_is_the_inner_box_on_the_coordinates():
    region = OnCoordinates(Box([1, 2], [3, 5]), (3, 1), 4, ("vy", "py"))
    lower, upper = region.sampling_box()
    np.testing.assert_array_equal(lower, [-3, 2, -3, 1])
    np.testing.assert_array_equal(upper, [3, 5, 3, 3])
    assert region.bounding_box() is None  # a cylinder is unbounded
    assert region.describe().endswith("on (vy, py)")
    assert OnCoordinates(Halfspace([1.0], 0.0), (0,), 3).sampling_box() is None


@pytest.mark.parametrize(
    "inner",
    [
        Box([3, 4], [5, 6]),
        Box([-1], [2]),
        Polytope([[1, 1], [-1, 0], [0, -1]], [1, 0, 0]),
    ],
    ids=["box 2-D", "box 1-D", "triangle"],
)
def test_smoothing_a_set_on_coordinates_keeps_the_gap_guarantee(inner):
    n = 4
    coordinates = (0, 2) if inner.dim == 2 else (3,)
    exact = OnCoordinates(inner, coordinates, n)
    approx = smooth_inner(exact, 20.0, seed=1)
    alone = smooth_inner(inner, 20.0, seed=1)
    assert approx.smooth.smooth and isinstance(approx.smooth, OnCoordinates)
    assert approx.gap == pytest.approx(alone.gap, rel=1e-12) and approx.gap > 0
    assert 0.0 <= approx.gap_measured <= approx.gap
    rng = np.random.default_rng(2)
    lower, upper = exact.sampling_box()
    X = rng.uniform(lower - 1, upper + 1, (20000, n))
    h_exact, h_smooth = exact.value(X), approx.smooth.value(X)
    np.testing.assert_allclose(h_smooth, alone.smooth.value(X[:, list(coordinates)]), rtol=0, atol=1e-14)
    assert np.any(h_exact <= -approx.gap)  # the guarantee is exercised
    assert np.all(h_smooth[h_exact <= -approx.gap] <= 0.0)  # gap: deep enough in the exact set is inside
    inside = h_smooth <= 0.0
    assert np.all(h_exact[inside] <= h_smooth[inside] + 1e-12)  # inclusion: margins carry over
    assert np.all(np.linalg.norm(approx.smooth.gradient(X), axis=1) <= 1 + 1e-12)  # distance-like


# --------------------------------------------------------------------------
# LookAhead
# --------------------------------------------------------------------------


def random_vehicle_set(rng: np.random.Generator) -> Set:
    """A distance-like set of ``(px, py, th)``, on the position (or a half-space of the whole state)."""
    inner = random_inner(rng, 2)
    if isinstance(inner, Box) and rng.random() < 0.5:
        inner = smooth_inner(inner, float(rng.uniform(5, 50)), samples=0).smooth
    return OnCoordinates(inner, (0, 1), 3)


@settings(max_examples=150, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), d=st.floats(0.01, 1.0))
def test_a_look_ahead_set_lies_inside_the_set_as_written(seed, d):
    rng = np.random.default_rng(seed)
    base = random_vehicle_set(rng)
    region = LookAhead(base, (0, 1), 2, d)
    X = np.column_stack([rng.uniform(-4, 4, (300, 2)), rng.uniform(-2 * math.pi, 2 * math.pi, 300)])
    h_la, h = region.value(X), base.value(X)
    # |h(y) - h(p)| <= |y - p| = d for a 1-Lipschitz h: h_LA = h(y) + d >= h(p)
    assert np.all(h_la >= h - 1e-12)
    assert np.all(h[h_la <= 0] <= 1e-12)  # so the look-ahead set is inside the base set
    Y = X.copy()
    Y[:, 0] += d * np.cos(X[:, 2])
    Y[:, 1] += d * np.sin(X[:, 2])
    np.testing.assert_allclose(h_la, base.value(Y) + d, rtol=0, atol=1e-13)  # the definition
    if base.smooth:
        gradient = region.gradient(X)
        for x, g in zip(X[:10], gradient[:10]):
            np.testing.assert_allclose(g, numeric_gradient(region, x), rtol=1e-5, atol=2e-6)


def test_a_look_ahead_set_is_tight_for_a_ball_when_heading_at_the_centre():
    # ball of radius r at c, axle at distance s from c heading at it: h(y) + d = (s - d) - r + d = h(p)
    base = OnCoordinates(Ball([2.0, 1.0], 0.8), (0, 1), 3)
    region = LookAhead(base, (0, 1), 2, 0.3)
    x = np.array([0.0, 1.0, 0.0])
    assert float(region.value(x)) == pytest.approx(float(base.value(x)), abs=1e-14)
    x_away = np.array([0.0, 1.0, math.pi])  # heading away: y is 0.3 further out
    assert float(region.value(x_away)) == pytest.approx(float(base.value(x_away)) + 0.6, abs=1e-14)


def test_look_ahead_refuses_sets_that_are_not_distance_like():
    expr = ExpressionSet("(px - 1)**2 + py**2 - 1", ("px", "py", "th"))
    with pytest.raises(ValueError, match="distance-like"):
        LookAhead(expr, (0, 1), 2, 0.2)
    base = OnCoordinates(Ball([0, 0], 1), (0, 1), 3)
    with pytest.raises(ValueError, match="three distinct coordinates"):
        LookAhead(base, (0, 2), 2, 0.2)
    with pytest.raises(ValueError, match="look-ahead distance"):
        LookAhead(base, (0, 1), 2, -0.2)
    unicycle = expression_model(
        ("px", "py", "th"), ("v", "w"), ["0", "0", "0"], [["cos(th)", "0"], ["sin(th)", "0"], ["0", "1"]]
    )
    options = ControllerOptions(look_ahead=LookAheadPoint(0.2, (0, 1), 2))
    phases = [Phase(0.0, 5.0, (KeepTask(expr.complement(), "free"),), (ReachTask(base, 5.0, "goal"),))]
    with pytest.raises(HighOrderError, match="task 'free': a look-ahead point needs a distance-like set"):
        Controller(unicycle, phases, InputPolytope.box([-1, -3], [1, 3]), options)


def test_rows_on_the_look_ahead_point_see_both_inputs():
    # at the axle L_g h = (dh/dp . (cos th, sin th), 0); at the look-ahead point w enters with d (cos th g_y - sin th g_x)
    unicycle = expression_model(
        ("px", "py", "th"), ("v", "w"), ["0", "0", "0"], [["cos(th)", "0"], ["sin(th)", "0"], ["0", "1"]]
    )
    base = OnCoordinates(Ball([3.0, 1.0], 0.5), (0, 1), 3)
    options = ControllerOptions(look_ahead=LookAheadPoint(0.2, (0, 1), 2))
    controller = Controller(unicycle, [Phase(0.0, 5.0, (), (ReachTask(base, 5.0, "goal"),))], None, options)
    assert isinstance(controller.plan(0).sets[0], LookAhead)
    x = np.array([0.0, 0.0, 1.2])
    _, _, lg = controller.rows(0, x)
    y = np.array([0.2 * math.cos(1.2), 0.2 * math.sin(1.2)])
    gy = (y - [3.0, 1.0]) / np.linalg.norm(y - [3.0, 1.0])
    expected = [gy @ [math.cos(1.2), math.sin(1.2)], 0.2 * (math.cos(1.2) * gy[1] - math.sin(1.2) * gy[0])]
    np.testing.assert_allclose(lg[0], expected, rtol=1e-12, atol=1e-14)
    assert abs(lg[0][1]) > 0.05


# --------------------------------------------------------------------------
# the spec key `on`
# --------------------------------------------------------------------------

SPEC = """
name = "on"
[system]
state = ["px", "py", "vx", "vy"]
input = ["ax", "ay"]
f = ["vx", "vy", "0", "0"]
g = [["0", "0"], ["0", "0"], ["1", "0"], ["0", "1"]]
[input_limits]
box = [[-2, 2], [-2, 2]]
[sets.goal]
ball = { center = [4, 0], radius = 0.6 }
on = ["px", "py"]
[sets.rock]
ball = { center = [2, 0.3], radius = 0.5 }
on = ["px", "py"]
[sets.free]
outside = "rock"
[spec]
formula = "G[0,inf) free & F[0,6] goal"
[controller]
dt = 0.01
[simulation]
t_final = 6
x0 = [[0, 0, 0, 0]]
"""

ON_CASES = [
    ("unknown_name", 'on = ["px", "pz"]', 'on = ["px", "py"]', "sets.goal.on[1]", "unknown state name 'pz'"),
    ("duplicate", 'on = ["px", "px"]', 'on = ["px", "py"]', "sets.goal.on", "twice"),
    ("on_outside", 'outside = "rock"\non = ["px", "py"]', 'outside = "rock"', "sets.free.on", "give 'on' to those"),
    ("not_a_list", 'on = "px"', 'on = ["px", "py"]', "sets.goal.on", "must be a list of names"),
    ("empty", "on = []", 'on = ["px", "py"]', "sets.goal.on", "at least one"),
    ("not_names", "on = [1, 2]", 'on = ["px", "py"]', "sets.goal.on[0]", "must be a name"),
    ("typo", 'onn = ["px", "py"]', 'on = ["px", "py"]', "sets.goal.onn", "did you mean 'on'"),
    ("wrong_dimension", 'on = ["px"]', 'on = ["px", "py"]', "sets.goal", ""),
]


@pytest.mark.parametrize(("case", "new", "old", "key", "words"), ON_CASES, ids=[c[0] for c in ON_CASES])
def test_bad_on_keys_give_one_clear_line(case, new, old, key, words, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    text = SPEC.replace(old, new, 1)
    assert text != SPEC
    path = tmp_path / f"{case}.toml"
    path.write_text(text)
    code = main(["check", str(path)])
    out, err = capsys.readouterr()
    assert code == EXIT_BAD_INPUT, (out, err)
    assert "Traceback" not in err and out == ""
    (line,) = err.splitlines()
    assert line.startswith(f"stlqp: {path}: {key}"), line
    assert words in line, line
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]


def test_on_with_all_of_is_refused_with_its_key(tmp_path, capsys):
    text = SPEC.replace('[sets.free]\noutside = "rock"', '[sets.free]\nall_of = ["goal"]\non = ["px", "py"]')
    path = tmp_path / "all_of.toml"
    path.write_text(text)
    assert main(["check", str(path)]) == EXIT_BAD_INPUT
    (line,) = capsys.readouterr().err.splitlines()
    assert line.startswith(f"stlqp: {path}: sets.free.on: an 'all_of' set takes the coordinates"), line


def test_the_valid_on_spec_builds_the_cylinders(tmp_path, capsys):
    from stlqp.io.spec import load_spec

    path = tmp_path / "ok.toml"
    path.write_text(SPEC)
    problem = load_spec(path)
    goal = problem.sets["goal"]
    assert isinstance(goal, OnCoordinates) and goal.coordinates == (0, 1) and goal.state_dim == 4
    assert goal.inner == Ball([4, 0], 0.6) and goal.names == ("px", "py")
    assert main(["check", str(path)]) == 0
    capsys.readouterr()
