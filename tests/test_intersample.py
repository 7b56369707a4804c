"""Certified safety between samples (issue 13, item 3): the inter-sample margin of the keep rows.

The remainder bounds of every supported set hold (hypothesis), the certificate holds: a sample
inside the set and any admissible input meeting the tightened row keep the exactly integrated
state inside over the whole period (hypothesis, random linear systems), and at control periods
10-50 times the default the arena example leaves its set between samples without the margin and
never with it. Unsupported models and sets are refused with the reason.
"""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from scipy.linalg import expm

from stlqp.control.controller import Controller
from stlqp.control.intersample import IntersampleError, IntersampleMargin, curvature_bounds, gradient_bound
from stlqp.control.options import ControllerOptions
from stlqp.control.qp import InputPolytope
from stlqp.data.phases import KeepTask, Phase
from stlqp.io.spec import load_spec
from stlqp.models.dynamics import ControlAffine, paper_scenario1, single_integrator
from stlqp.models.expression import expression_model
from stlqp.pipeline import run
from stlqp.sets.base import Complement
from stlqp.sets.composed import OnCoordinates
from stlqp.sets.expression import ExpressionSet
from stlqp.sets.nonsmooth import Box, Intersection, NormBall
from stlqp.sets.smooth import Ball, Ellipse, Halfspace
from stlqp.sets.smoothing import smooth_inner

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def _random_set(rng, n):
    """One of the kinds the margin supports, as the controller sees it (smoothed, tightened, complemented)."""
    kind = int(rng.integers(8))
    c = rng.uniform(-1, 1, n)
    if kind == 0:
        return Ball(c, rng.uniform(0.5, 2.0))
    if kind == 1:
        return Ellipse(c, rng.uniform(0.5, 2.0, n))
    if kind == 2:
        return Halfspace(rng.normal(size=n), rng.normal())
    if kind == 3:
        return Complement(Ball(c, rng.uniform(0.3, 1.0)))
    if kind == 4:
        return smooth_inner(Box(c - rng.uniform(0.5, 2, n), c + rng.uniform(0.5, 2, n))).smooth
    if kind == 5:
        return smooth_inner(NormBall(c, rng.uniform(0.5, 2.0), p=1)).smooth
    if kind == 6:  # the square minus the disc of scenario 3: a soft maximum of a polytope and an outside
        square = Box(c - 2.0, c + 2.0)
        return smooth_inner(Intersection((square, Complement(Ball(c, 0.7))))).smooth.tightened(0.02)
    inner = Ball(rng.uniform(-1, 1, 2), rng.uniform(0.5, 2.0))
    return OnCoordinates(inner, (0, 1), n) if n > 2 else inner


@settings(max_examples=150, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_the_remainder_bounds_hold(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 4))
    region = _random_set(rng, n)
    G = gradient_bound(region)
    assert G is not None
    x = rng.uniform(-3, 3, n)
    radius = float(rng.uniform(0.01, 1.0))
    bounds = curvature_bounds(region, x, radius)
    assert bounds is not None
    lo, up = float(bounds[0]), float(bounds[1])
    assert lo <= 0.0 <= up
    h, grad = region.value_and_gradient(x)
    assert np.linalg.norm(grad) <= G + 1e-12
    d = rng.normal(size=(200, n))
    d *= (radius * rng.uniform(0, 1, 200) ** (1 / n) / np.linalg.norm(d, axis=1))[:, None]
    rem = np.array([region.value(x + di) for di in d]) - h - d @ grad
    sq = np.sum(d**2, axis=1) / 2
    tol = 1e-9 * (1 + abs(h))
    assert np.all(rem <= up * sq + tol), (region.describe(), float((rem - up * sq).max()))
    assert np.all(rem >= lo * sq - tol), (region.describe(), float((lo * sq - rem).max()))


def _linear(A, B):
    n, m = B.shape
    return ControlAffine(lambda x: x @ A.T, lambda x: B, n, m, linear=(A, B), vectorized=False)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])
@given(seed=st.integers(0, 2**32 - 1))
def test_a_sample_that_meets_the_tightened_row_stays_in_the_set_over_the_period(seed):
    """The certificate: h(x_k) <= 0 and L_f h + L_g h u <= -lam h - nu give h(x(t)) <= 0 on [0, T]."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 4))
    m = int(rng.integers(1, 4))
    A = rng.normal(size=(n, n)) * rng.uniform(0, 0.8)
    B = rng.normal(size=(n, m))
    T = float(rng.uniform(0.01, 0.2))
    if np.linalg.norm(A, 2) * T >= 0.9:
        A *= 0.5 / (np.linalg.norm(A, 2) * T)
    system = _linear(A, B)
    bound = rng.uniform(0.5, 5.0, m)
    limits = InputPolytope.box(-bound, bound)
    region = _random_set(rng, n)
    lam = float(rng.uniform(0.1, 5.0))
    margin = IntersampleMargin.build(T, ["keep"], [region], [1], system, limits, lam)
    # exact zero-order-hold flow on a fine grid: d/dt [x; u] = [[A, B], [0, 0]] [x; u]
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = A, B
    step = expm(M * (T / 200))
    powers = [step]
    for _ in range(199):
        powers.append(step @ powers[-1])
    flow = np.stack(powers)  # (200, n + m, n + m)
    checked = 0
    for _ in range(40):
        x = rng.uniform(-3, 3, n)
        h, grad = region.value_and_gradient(x)
        if h > 0:
            continue
        nu = float(margin.margins(x, np.array([h]))[0])
        inward = -bound * np.sign(grad @ B)  # the vertex of the box that decreases h fastest
        inputs = [u for u in np.vstack([inward, rng.uniform(-bound, bound, (20, m))])]
        meeting = [u for u in inputs if grad @ (A @ x + B @ u) <= -lam * h - nu][:3]
        for u in meeting:
            states = flow @ np.concatenate([x, u])
            worst = float(np.max(region.value(states[:, :n])))
            assert worst <= 1e-9, (region.describe(), h, nu, worst)
            checked += 1
    assume(checked > 0)  # draws where no sampled input meets the row have nothing to check


NONLINEAR = {
    "scenario1": paper_scenario1(),
    "vortex": expression_model(
        ["x", "y"], ["u", "v"], ["-y*(x**2 + y**2)", "x*(x**2 + y**2)"], [["1", "0"], ["0", "1"]]
    ),
    "pendulum": expression_model(["q", "w"], ["u"], ["w", "-2*sin(q) - 0.1*w"], [["0.2*cos(q)"], ["1"]]),
}


def _rk4_held(system, x, u, w_of, T, steps):
    """States of the plant x' = f + g u + w(x) under the held inputs ``u`` from ``x`` (rows), on ``steps`` points."""
    dt = T / steps
    out = [x]

    def rhs(z):
        return system.drift(z) + np.einsum("...ij,...j->...i", system.input_matrix(z), u) + w_of(z)

    for _ in range(steps):
        k1 = rhs(x)
        k2 = rhs(x + 0.5 * dt * k1)
        k3 = rhs(x + 0.5 * dt * k2)
        k4 = rhs(x + dt * k3)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        out.append(x)
    return np.stack(out)  # (steps + 1, N, n)


@pytest.mark.parametrize("name", sorted(NONLINEAR))
@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])
@given(seed=st.integers(0, 2**32 - 1))
def test_nonlinear_models_under_a_disturbance_stay_in_the_set_over_the_period(name, seed):
    """The certificate for x' = f(x) + g(x) u + w, |w_i| <= w_max: a sample inside, an input meeting the
    robust row tightened by nu (L from interval Jacobians, |w|_2 in M), an adversarial w pushing out along
    dh/dx at every instant: h <= 0 over the whole period (RK4 on 200 points)."""
    system = NONLINEAR[name]
    rng = np.random.default_rng(seed)
    n, m = system.state_dim, system.input_dim
    T = float(rng.uniform(0.005, 0.05))
    bound = rng.uniform(0.5, 4.0, m)
    limits = InputPolytope.box(-bound, bound)
    region = _random_set(rng, n)
    lam = float(rng.uniform(0.1, 5.0))
    w_max = float(rng.choice([0.0, rng.uniform(0.0, 0.5)]))
    margin = IntersampleMargin.build(T, ["keep"], [region], [1], system, limits, lam, disturbance=np.sqrt(n) * w_max)
    X, U = [], []
    for _ in range(40):
        x = rng.uniform(-2, 2, n)
        h, grad = region.value_and_gradient(x)
        if h > 0:
            continue
        nu = float(margin.margins(x, np.array([h]))[0])
        if nu >= 1e19:  # no certified bound at this state: the row cannot be met
            continue
        f, g = system.drift(x), system.input_matrix(x)
        inward = -bound * np.sign(grad @ g)  # the vertex of the box that decreases h fastest
        for u in np.vstack([inward, rng.uniform(-bound, bound, (20, m))]):
            if grad @ (f + g @ u) + w_max * np.abs(grad).sum() <= -lam * h - nu:  # the robust, tightened row
                X.append(x)
                U.append(u)
                if len(X) % 3 == 0:
                    break
    assume(X)  # draws where no sampled input meets the row have nothing to check

    def push(z):  # the adversary: w = w_max sign(dh/dx) at the current state, within |w_i| <= w_max
        return w_max * np.sign(np.broadcast_to(region.value_and_gradient(z)[1], z.shape))

    states = _rk4_held(system, np.array(X), np.array(U), push, T, 200)
    worst = float(np.max(region.value(states.reshape(-1, n))))
    assert worst <= 1e-9, (region.describe(), worst)


def test_the_disturbance_enters_the_travel_and_reaches_the_controllers_margin():
    system = NONLINEAR["vortex"]
    box = InputPolytope.box([-1, -1], [1, 1])
    ball = Ball([0, 0], 1.0)
    calm = IntersampleMargin.build(0.02, ["arena"], [ball], [1], system, box, 1.0)
    windy = IntersampleMargin.build(0.02, ["arena"], [ball], [1], system, box, 1.0, disturbance=0.3)
    x = np.array([0.7069, 0.7069])  # h = -0.0003
    (M0, _, L0), (M1, _, L1) = calm.travel_and_lipschitz(x), windy.travel_and_lipschitz(x)
    assert M0 == pytest.approx((np.linalg.norm(system.drift(x)) + np.sqrt(2)) / (1 - L0 * 0.02))
    assert M1 == pytest.approx((np.linalg.norm(system.drift(x)) + np.sqrt(2) + 0.3) / (1 - L1 * 0.02))
    h = np.array([float(ball.value(x))])
    assert 0.0 < calm.margins(x, h)[0] < windy.margins(x, h)[0]
    keep = Phase(0.0, 5.0, (KeepTask(ball, "arena"),), ())
    options = ControllerOptions(sample_period=0.02, disturbance_bound=0.2, disturbance_norm="box")
    plan = Controller(system, [keep], box, options).plan(0)
    assert plan.intersample is not None and plan.intersample.disturbance == pytest.approx(0.2 * np.sqrt(2))
    options = replace(options, disturbance_norm="euclidean")
    assert Controller(system, [keep], box, options).plan(0).intersample.disturbance == pytest.approx(0.2)


def test_the_margin_vanishes_deep_inside_and_for_an_obstacle_of_a_single_integrator():
    system = single_integrator(2)
    box = InputPolytope.box([-1, -1], [1, 1])
    ball = Ball([0, 0], 2.0)
    margin = IntersampleMargin.build(0.1, ["arena"], [ball], [1], system, box, 1.0)
    M, R = margin.travel(np.zeros(2))
    assert M == pytest.approx(np.sqrt(2)) and R == pytest.approx(0.1 * np.sqrt(2))
    assert margin.margins(np.array([0.5, 0.0]), np.array([-1.5]))[0] == 0.0  # deeper than G R
    x = np.array([1.95, 0.0])  # h = -0.05: nu = K M^2 T / 2 + h/T - lam h with K = 1/|x|
    expected = (1 / 1.95) * 2 * 0.1 / 2 - 0.05 / 0.1 + 0.05
    assert margin.margins(x, np.array([-0.05]))[0] == pytest.approx(max(expected, 0.0))
    x = np.array([1.999, 0.0])
    expected = (1 / 1.999) * 2 * 0.1 / 2 - 0.001 / 0.1 + 0.001
    assert margin.margins(x, np.array([-0.001]))[0] == pytest.approx(expected)
    # the outside of a disc is concave: a straight held motion cannot cross into it between samples
    rock = Complement(Ball([0, 0], 1.0))
    margin = IntersampleMargin.build(0.1, ["rock"], [rock], [1], system, box, 1.0)
    assert margin.margins(np.array([1.01, 0.0]), np.array([-0.01]))[0] == 0.0


@pytest.mark.parametrize("dt", [0.05, 0.01])
def test_the_arena_is_left_between_samples_without_the_margin_and_never_with_it(dt):
    """examples/sampled_arena.toml at 50 and 10 times the default period, 50 exact substeps per period."""
    problem = load_spec(EXAMPLES / "sampled_arena.toml")
    assert problem.options.sample_period == problem.dt == 0.05
    with_margin = replace(problem, options=replace(problem.options, sample_period=dt))
    without = replace(problem, options=replace(problem.options, sample_period=None))
    arena = problem.sets["arena"]
    for traj, rep in run(without, dt=dt):
        assert not rep.satisfied
        assert float(arena.value(traj.x).max()) > 0.1  # out by more than 0.1 between (and at) samples
    for traj, rep in run(with_margin, dt=dt):
        assert rep.satisfied and rep.qp.failures == 0
        assert float(arena.value(traj.x).max()) < 0.0  # no substep leaves it


@pytest.mark.parametrize("dt", [0.05, 0.01])
def test_the_vortex_is_left_between_samples_without_the_margin_and_never_with_it(dt):
    """examples/sampled_vortex.toml (a nonlinear drift r^2 (-y, x)) at 50 and 10 times the default period,
    50 RK4 substeps per period: without the margin every run leaves the disc (by 0.59 at dt = 0.05, 0.12 at
    dt = 0.01), with it no substep does and no step falls back."""
    problem = load_spec(EXAMPLES / "sampled_vortex.toml")
    assert problem.system.linear is None and problem.options.sample_period == problem.dt == 0.05
    with_margin = replace(problem, options=replace(problem.options, sample_period=dt))
    without = replace(problem, options=replace(problem.options, sample_period=None))
    arena = problem.sets["arena"]
    for traj, rep in run(without, dt=dt):
        assert not rep.satisfied
        assert float(arena.value(traj.x).max()) > 0.05
    for traj, rep in run(with_margin, dt=dt):
        assert rep.satisfied and rep.qp.failures == 0
        assert float(arena.value(traj.x).max()) < 0.0


def test_the_vortex_under_an_adversarial_disturbance_with_robust_rows_and_the_margin(tmp_path):
    """|w_i| <= 0.3 pushing out along dh/dx, at dt = 0.02: with the robust rows alone the state leaves the disc;
    with the margin too (|w|_2 in its travel, the robust row's |dh/dx|_1 w_max for the first-order term) no
    substep leaves and no step falls back."""
    text = (EXAMPLES / "sampled_vortex.toml").read_text() + (
        '\n[disturbance]\nbound = 0.3\nkind = "adversarial"\nrobust = true\n'
    )
    spec = tmp_path / "windy.toml"
    spec.write_text(text)
    problem = load_spec(spec)
    arena = problem.sets["arena"]
    assert problem.options.disturbance_bound == 0.3
    without = replace(problem, options=replace(problem.options, sample_period=None))
    worst = max(float(arena.value(traj.x).max()) for traj, _ in run(without, dt=0.02))
    assert worst > 0.05
    for traj, rep in run(replace(problem, options=replace(problem.options, sample_period=0.02)), dt=0.02):
        assert rep.satisfied and rep.qp.failures == 0
        assert float(arena.value(traj.x).max()) < 0.0


def test_scenario1_with_bounded_inputs_is_left_between_samples_without_the_margin_and_not_with_it():
    """examples/scenario1_sampled.toml: scenario 1 (x1' = -x2 + x1^2 + x1 u, ...) with |u| <= 20 at dt = 0.02
    (20x the default), from the start next to S2's boundary whose robust run left S2 in docs/robustness.md:
    the drift carries the state out between samples without the margin (h = +0.0027, 40 RK4 substeps per
    period); with it S2 holds. Where the margin has no certified bound (the first samples, |x1| > 7: L T >= 1
    or a box that does not close) the row's bound is set just beyond every admissible input, and the fallback
    pushes inward as hard as the inputs allow; with the former bound of 1e20 that fallback returned u = 0 and
    the state diverged."""
    problem = load_spec(EXAMPLES / "scenario1_sampled.toml")
    assert problem.options.sample_period == problem.dt == 0.02 and problem.substeps == 40
    problem = replace(problem, t_final=1.5)
    starts = [(-7.48, -0.472), (-8.5, 0.1)]
    S2 = problem.sets["S2"]
    without = replace(problem, options=replace(problem.options, sample_period=None))
    worst = [float(S2.value(traj.x).max()) for traj, _ in run(without, starts)]
    assert worst[0] > 0.001
    for traj, _ in run(problem, starts):
        assert float(S2.value(traj.x).max()) < 0.0


@pytest.mark.parametrize("dt", [0.1, 0.08])
def test_a_run_at_another_period_gets_the_margin_of_that_period(dt):
    """The spec's margin is for its dt = 0.05; run at a coarser --dt, the margin is rebuilt for it.

    With the spec's margin kept (before pipeline.at_period) every run left the arena between samples,
    by 0.1 at dt = 0.1 and 0.024 at dt = 0.08; with the margin of the period none does.
    """
    from stlqp.pipeline import at_period

    problem = load_spec(EXAMPLES / "sampled_arena.toml")
    assert at_period(problem, problem.dt) is problem
    assert at_period(problem, dt).options.sample_period == dt
    arena = problem.sets["arena"]
    for traj, rep in run(problem, dt=dt):
        assert rep.satisfied and float(arena.value(traj.x).max()) < 0.0


def test_what_the_margin_cannot_certify_is_refused():
    box = InputPolytope.box([-1, -1], [1, 1])
    keep = Phase(0.0, 5.0, (KeepTask(Ball([0, 0], 1.0), "arena"),), ())
    options = ControllerOptions(sample_period=0.05)
    Controller(single_integrator(2), [keep], box, options)  # supported
    s2 = Phase(0.0, 5.0, (KeepTask(Ellipse([0, 0], [9, 0.9]), "S2"),), ())
    Controller(paper_scenario1(), [s2], InputPolytope.box([-5], [5]), options)  # nonlinear, with a kernel formula
    with pytest.raises(IntersampleError, match="bounded inputs"):
        Controller(paper_scenario1(), [s2], None, options)
    opaque = ControlAffine(lambda x: np.array([x[1] ** 2, 0.0]), lambda x: np.eye(2), 2, 2)
    with pytest.raises(IntersampleError, match="only as Python functions"):
        Controller(opaque, [keep], box, options)
    with pytest.raises(IntersampleError, match="bounded inputs"):
        Controller(single_integrator(2), [keep], None, options)
    blob = ExpressionSet("x**2 + y**2 - 1", ("x", "y"))
    with pytest.raises(IntersampleError, match="no certified gradient and curvature bound"):
        Controller(single_integrator(2), [Phase(0.0, 5.0, (KeepTask(blob, "blob"),), ())], box, options)
    # rows of relative degree 2 have their own margin (tests/test_intersample_ho.py)
    fast = ControllerOptions(sample_period=2.0)
    with pytest.raises(IntersampleError, match=r"\|A\| \* dt < 1"):
        Controller(_linear(np.eye(2), np.eye(2)), [keep], box, fast)
    with pytest.raises(ValueError, match="paper formulation"):
        ControllerOptions(formulation="paper", sample_period=0.05)


def test_spec_files_get_one_line_naming_the_key(tmp_path):
    from stlqp.core.errors import SpecError
    from stlqp.pipeline import build

    text = (EXAMPLES / "sampled_arena.toml").read_text()
    unbounded = tmp_path / "unbounded.toml"
    unbounded.write_text(
        text.replace('model = "single_integrator"', 'f = ["x*y", "0"]\ng = [["1", "0"], ["0", "1"]]').replace(
            "[input_limits]\nbox = [[-7, 7], [-7, 7]]\n", ""
        )
    )
    with pytest.raises(SpecError, match=r"unbounded.toml: controller.intersample: .*bounded inputs"):
        load_spec(unbounded)
    blob = tmp_path / "blob.toml"
    blob.write_text(text.replace("ball = { center = [0, 0], radius = 1 }", 'expr = "x**2 + y**2 - 1"'))
    with pytest.raises(SpecError, match=r"blob.toml: spec.formula: task 'arena': the inter-sample margin"):
        build(load_spec(blob))


def test_the_batch_path_writes_the_same_tightened_rows_as_the_single_path():
    """assemble_batch against Controller.assemble for the vortex with its margin, at states where the margin is
    0 (deep), positive (near the boundary) and not certified (far out: L T >= 1), where the row's bound is
    set just beyond every admissible input."""
    from stlqp.control.batch import assemble_batch
    from stlqp.pipeline import build

    problem = load_spec(EXAMPLES / "sampled_vortex.toml")
    controller, _ = build(problem)
    margin = controller.plan(0).intersample
    X = np.array([[0.1, 0.2], [0.7, 0.69], [0.0, 0.995], [-0.9, 0.3], [6.0, 5.0]])
    nu = margin.margins(X, controller.plan(0).sets[0].value(X)[:, None])[:, 0]
    assert nu[0] == 0.0 and 0.0 < nu[2] < 1e19 and nu[4] >= 1e19
    batch = assemble_batch(controller, 0.5, X)
    for i, x in enumerate(X):
        _, _, A, bupper = controller.assemble(0.5, x)
        assert np.allclose(batch.A[i], A) and np.allclose(batch.bupper[i], bupper, rtol=1e-12, atol=1e-12)
    row = controller.plan(0).layout.n_var
    assert batch.bupper[4, row] == pytest.approx(-np.abs(batch.A[4, 0, :2]).sum() * 4.0 - 1.0)
