"""Rows of relative degree 2 (stlqp.control.highorder, rows.lie_values, the controller): closed forms and closed loops.

For a position set of a double integrator ``L_g h = 0``: a row on ``h``
never sees the input. ``lie_values(..., orders=[2])`` must give
``L_f^2 h = d(L_f h)/dx f`` and ``L_g L_f h = d(L_f h)/dx g`` (closed forms
for balls of a double integrator and sets of a pendulum's angle, central
differences of ``L_f h`` for a unicycle with a speed state); the keep row the
controller writes must be the high-order CBF

    L_f^2 h + L_g L_f h v + (lam1 + lam2) L_f h + lam1 lam2 h <= 0;

the predicted set ``h(x + tau f(x)) + m`` must have the gradient of its
definition and, for a convex ``h``, lie above ``h + tau L_f h``
(``psi1 <= -m/tau`` once reached); ``first_gain_for_starts`` and
``tail_time`` must equal their formulas; closed loops from random starts in
the high-order safe set must never leave the keep set between samples, and
reach rows must bring a double integrator into its target by the deadline and
stop it there. Finally every new example must be satisfied, and must have
failed without the high-order machinery.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from stlqp.cli import EXIT_BAD_INPUT, main
from stlqp.control.controller import Controller
from stlqp.control.feasibility import high_order_starts
from stlqp.control.highorder import (
    HighOrderError,
    PredictedSet,
    first_gain_for_starts,
    prediction_margin,
    tail_time,
)
from stlqp.control.options import ControllerOptions
from stlqp.control.qp import InputPolytope
from stlqp.control.rows import lie_values
from stlqp.core.kernel import FLOAT_OPS
from stlqp.data.phases import KeepTask, Phase, ReachTask, reach_and_stay
from stlqp.io.spec import load_spec
from stlqp.models.dynamics import ControlAffine
from stlqp.models.expression import expression_model
from stlqp.pipeline import build
from stlqp.sets.base import Set
from stlqp.sets.composed import OnCoordinates
from stlqp.sets.smooth import Ball, Ellipse, Halfspace
from stlqp.sets.smoothing import SoftMaxAffine
from stlqp.sim.simulate import simulate

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
STATE4 = ("px", "py", "vx", "vy")


def double_integrator_expr() -> ControlAffine:
    return expression_model(
        STATE4, ("ax", "ay"), ["vx", "vy", "0", "0"], [["0", "0"], ["0", "0"], ["1", "0"], ["0", "1"]]
    )


def double_integrator_linear() -> ControlAffine:
    A = np.zeros((4, 4))
    A[0, 2] = A[1, 3] = 1.0
    B = np.zeros((4, 2))
    B[2, 0] = B[3, 1] = 1.0
    return ControlAffine(lambda x: A @ x, lambda x: B, 4, 2, linear=(A, B))


def pendulum() -> ControlAffine:
    return expression_model(("q", "qd"), ("u",), ["qd", "-9.81*sin(q)"], [["0"], ["1"]])


def unicycle_with_speed() -> ControlAffine:
    """``(px, py, th, v)``, inputs ``(a, w)``: the position has relative degree 2 in both inputs."""
    return expression_model(
        ("px", "py", "th", "v"),
        ("a", "w"),
        ["v*cos(th)", "v*sin(th)", "0", "0"],
        [["0", "0"], ["0", "0"], ["0", "1"], ["1", "0"]],
    )


def unicycle_with_speed_numpy() -> ControlAffine:
    """The same model as NumPy functions: its Jacobians come from central differences."""

    def f(x):
        x = np.asarray(x, dtype=float)
        return np.array([x[3] * np.cos(x[2]), x[3] * np.sin(x[2]), 0.0, 0.0])

    def g(x):
        return np.array([[0.0, 0.0], [0.0, 0.0], [0.0, 1.0], [1.0, 0.0]])

    return ControlAffine(f, g, 4, 2)


def random_convex(rng: np.random.Generator, dim: int) -> Set:
    kind = int(rng.integers(0, 4))
    c = rng.uniform(-2, 2, dim)
    if kind == 0:
        return Ball(c, rng.uniform(0.3, 2))
    if kind == 1:
        return Ellipse(c, rng.uniform(0.3, 2, dim))
    if kind == 2:
        return Halfspace(rng.normal(size=dim) + 0.1, rng.uniform(-1, 1))
    rows = int(rng.integers(1, 5))
    return SoftMaxAffine(rng.normal(size=(rows, dim)) + 0.05, rng.uniform(0.2, 2, rows), rng.uniform(1, 20))


def on_position(inner: Set, n: int) -> Set:
    return OnCoordinates(inner, tuple(range(inner.dim)), n)


def lie2(region: Set, system: ControlAffine, x) -> dict:
    v = lie_values(FLOAT_OPS, [region], system, list(map(float, x)), [2])
    return {
        "h": v.h[0],
        "lf": v.lf[0],
        "lg": np.array(v.lg[0], dtype=float),
        "lf2": v.lf2[0],
        "lglf": np.array(v.lglf[0], dtype=float),
    }


def lf_order1(region: Set, system: ControlAffine, x) -> float:
    return float(lie_values(FLOAT_OPS, [region], system, list(map(float, x)), [1]).lf[0])


def fd_second_order(region: Set, system: ControlAffine, x, step: float = 1e-6):
    """``L_f^2 h`` and ``L_g L_f h`` from central differences of ``L_f h`` (written at order 1)."""
    x = np.asarray(x, dtype=float)
    slope = np.zeros_like(x)
    for i in range(x.size):
        e = np.zeros_like(x)
        e[i] = step * (1 + abs(x[i]))
        slope[i] = (lf_order1(region, system, x + e) - lf_order1(region, system, x - e)) / (2 * e[i])
    return slope @ system.drift(x), slope @ system.input_matrix(x)


# --------------------------------------------------------------------------
# second-order Lie derivatives
# --------------------------------------------------------------------------


@pytest.mark.parametrize("model", ["expression", "linear"])
@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), keep_out=st.booleans())
def test_second_order_lie_derivatives_of_a_ball_of_a_double_integrator(model, seed, keep_out):
    # h = s (|p - c| - r): L_f h = s n.v, L_f^2 h = s v'(I - n n')v / |p - c|, L_g L_f h = s n, L_g h = 0
    system = double_integrator_expr() if model == "expression" else double_integrator_linear()
    rng = np.random.default_rng(seed)
    c, r = rng.uniform(-2, 2, 2), rng.uniform(0.3, 2)
    ball = on_position(Ball(c, r), 4)
    region, s = (ball.complement(), -1.0) if keep_out else (ball, 1.0)
    x = rng.uniform(-4, 4, 4)
    p, v = x[:2], x[2:]
    dist = np.linalg.norm(p - c)
    assume(dist > 1e-3)
    n = (p - c) / dist
    got = lie2(region, system, x)
    assert got["h"] == pytest.approx(s * (dist - r), abs=1e-12)
    assert got["lf"] == pytest.approx(s * n @ v, rel=1e-12, abs=1e-12)
    np.testing.assert_array_equal(got["lg"], 0.0)  # relative degree 2: the input is not in L_g h
    assert got["lf2"] == pytest.approx(s * (v @ v - (n @ v) ** 2) / dist, rel=1e-9, abs=1e-12)
    np.testing.assert_allclose(got["lglf"], s * n, rtol=1e-12, atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(q=st.floats(-3, 3), qd=st.floats(-5, 5), center=st.floats(-2, 2), radius=st.floats(0.1, 1))
def test_second_order_lie_derivatives_of_a_pendulum_angle_set(q, qd, center, radius):
    # h = |q - c| - r on the angle: L_f h = s qd, L_f^2 h = -9.81 s sin q, L_g L_f h = s (s = sign(q - c))
    assume(abs(q - center) > 1e-6)
    s = math.copysign(1.0, q - center)
    got = lie2(OnCoordinates(Ball([center], radius), (0,), 2), pendulum(), [q, qd])
    assert got["lf"] == pytest.approx(s * qd, abs=1e-12)
    assert got["lf2"] == pytest.approx(-9.81 * s * math.sin(q), rel=1e-12, abs=1e-12)
    np.testing.assert_allclose(got["lglf"], [s], rtol=1e-12)
    limit = OnCoordinates(Halfspace([1.0], 2.2), (0,), 2)
    got = lie2(limit, pendulum(), [q, qd])
    assert (got["h"], got["lf"]) == (pytest.approx(q - 2.2), pytest.approx(qd))
    assert got["lf2"] == pytest.approx(-9.81 * math.sin(q), rel=1e-12, abs=1e-12)


@pytest.mark.parametrize("model", ["expression", "numpy"])
@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_second_order_lie_derivatives_of_a_unicycle_equal_differences_of_lf(model, seed):
    system = unicycle_with_speed() if model == "expression" else unicycle_with_speed_numpy()
    rng = np.random.default_rng(seed)
    region = on_position(random_convex(rng, 2), 4)
    if rng.random() < 0.3:
        region = region.complement()
    x = np.concatenate([rng.uniform(-3, 3, 2), rng.uniform(-math.pi, math.pi, 1), rng.uniform(-2, 2, 1)])
    got = lie2(region, system, x)
    assume(abs(got["h"]) > 1e-3)  # away from a ball's centre, where h has no Hessian
    lf2, lglf = fd_second_order(region, system, x)
    scale = 1.0 + abs(lf2) + np.abs(lglf).max()
    tol = 1e-5 * scale * (1 + getattr(region, "inner", region).__dict__.get("k", 1.0))
    assert got["lf2"] == pytest.approx(lf2, abs=tol)
    np.testing.assert_allclose(got["lglf"], lglf, rtol=0, atol=tol)
    np.testing.assert_allclose(got["lg"], 0.0, atol=1e-7)  # neither input at order 1
    # closed form of L_g L_f h: (d(L_f h)/dv, d(L_f h)/dth) = (grad.(cos, sin), grad.(-v sin, v cos))
    grad = np.asarray(region.gradient(x), dtype=float)[:2]
    th, v = x[2], x[3]
    expected = [grad @ [math.cos(th), math.sin(th)], grad @ [-v * math.sin(th), v * math.cos(th)]]
    np.testing.assert_allclose(got["lglf"], expected, rtol=0, atol=1e-6 if model == "numpy" else 1e-12)


# --------------------------------------------------------------------------
# the assembled high-order CBF row
# --------------------------------------------------------------------------


@pytest.mark.parametrize("model", ["expression", "linear"])
@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), lam1=st.floats(0.2, 5), lam2=st.floats(0.2, 5))
def test_the_assembled_keep_row_is_the_high_order_cbf(model, seed, lam1, lam2):
    system = double_integrator_expr() if model == "expression" else double_integrator_linear()
    rng = np.random.default_rng(seed)
    c, r = rng.uniform(-2, 2, 2), rng.uniform(0.3, 1.5)
    rock = on_position(Ball(c, r), 4).complement()
    goal = on_position(Ellipse(rng.uniform(-2, 2, 2), [0.8, 0.5]), 4)
    options = ControllerOptions(cbf_gain=lam2, hocbf_gain=lam1)
    phase = Phase(0.0, 10.0, (KeepTask(rock, "free"),), (ReachTask(goal, 6.0, "goal"),))
    controller = Controller(system, [phase], InputPolytope.box([-3, -3], [3, 3]), options)
    plan = controller.plan(0)
    assert plan.rows.orders == (2, 1) and isinstance(plan.sets[1], PredictedSet)
    for _ in range(5):
        x = rng.uniform(-4, 4, 4)
        p, v = x[:2], x[2:]
        d = np.linalg.norm(p - c)
        n = (p - c) / d
        h, lf, lf2, lglf = r - d, -n @ v, -(v @ v - (n @ v) ** 2) / d, -n  # the closed forms, keep-out
        for assemble in (controller.assemble, controller.assemble_generic):
            _, layout, A, b = assemble(0.5, x)
            nv = layout.n_var
            np.testing.assert_allclose(A[0, :2], lglf, rtol=1e-12, atol=1e-12)
            np.testing.assert_array_equal(A[0, 2:], 0.0)  # no slack on a keep row
            expected = -(lf2 + (lam1 + lam2) * lf + lam1 * lam2 * h)
            assert b[nv] == pytest.approx(expected, rel=1e-9, abs=1e-9)
    assert controller.row_descriptions()["free"] == f"high-order CBF row on psi1 = dh/dt + {lam1:g} h, gain {lam2:g}"


# --------------------------------------------------------------------------
# predicted sets
# --------------------------------------------------------------------------

PREDICTION_MODELS = {
    "double integrator": (double_integrator_expr, 4),
    "linear double integrator": (double_integrator_linear, 4),
    "unicycle with speed": (unicycle_with_speed, 4),
    "unicycle (NumPy)": (unicycle_with_speed_numpy, 4),
    "pendulum": (pendulum, 2),
}


def _prediction_case(name: str, seed: int):
    make, n = PREDICTION_MODELS[name]
    system = make()
    rng = np.random.default_rng(seed)
    dim = 1 if n == 2 else 2
    base = on_position(random_convex(rng, dim), n)
    tau, margin = float(rng.uniform(0.1, 2)), float(rng.uniform(0.01, 0.5))
    X = rng.uniform(-3, 3, (6, n))
    return system, base, PredictedSet(base, system, tau, margin), tau, margin, X


@pytest.mark.parametrize("name", sorted(PREDICTION_MODELS))
@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_predicted_set_value_and_gradient_follow_its_definition(name, seed):
    system, base, predicted, tau, margin, X = _prediction_case(name, seed)
    assert predicted.dim == base.dim and not predicted.distance_like
    for x in X:
        y = x + tau * system.drift(x)
        h, gradient = predicted.value_and_gradient_list(x.tolist())
        assert h == pytest.approx(float(base.value(y)) + margin, rel=1e-12, abs=1e-12)
        # (I + tau J_f)' grad h(y), J_f by central differences of f
        J = np.zeros((x.size, x.size))
        for j in range(x.size):
            e = np.zeros_like(x)
            e[j] = 1e-6
            J[:, j] = (system.drift(x + e) - system.drift(x - e)) / 2e-6
        expected = (np.eye(x.size) + tau * J).T @ np.asarray(base.gradient(y), dtype=float)
        np.testing.assert_allclose(gradient, expected, rtol=0, atol=1e-6 * (1 + np.abs(expected).max()))
        # and against central differences of the predicted value itself
        numeric = np.zeros_like(x)
        for j in range(x.size):
            e = np.zeros_like(x)
            e[j] = 1e-6
            numeric[j] = (float(predicted.value(x + e)) - float(predicted.value(x - e))) / 2e-6
        if abs(h - margin) > 1e-3:
            np.testing.assert_allclose(gradient, numeric, rtol=0, atol=2e-5 * (1 + np.abs(numeric).max()))
    np.testing.assert_allclose(  # batch evaluation equals the one-state one
        predicted.value(X), [predicted.value_and_gradient_list(x.tolist())[0] for x in X], rtol=1e-12, atol=1e-12
    )


@pytest.mark.parametrize("name", sorted(PREDICTION_MODELS))
@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_convexity_puts_the_predicted_value_above_the_first_order_one(name, seed):
    # h(x) + tau L_f h(x) <= h(x + tau f(x)): reaching the predicted set gives psi1 = L_f h + h / tau <= -m / tau
    system, base, predicted, tau, margin, X = _prediction_case(name, seed)
    assert base.convex
    for x in X:
        h = float(base.value(x))
        lf = lf_order1(base, system, x)
        h_pred = float(predicted.value(x)) - margin
        assert h + tau * lf <= h_pred + 1e-10 * (1 + abs(h_pred))
        if h_pred + margin <= 0:
            assert lf + h / tau <= -margin / tau + 1e-10 * (1 + abs(lf))


def test_a_drift_free_model_predicts_the_state_itself():
    single = ControlAffine(lambda x: np.zeros(2), lambda x: np.eye(2), 2, 2, linear=(np.zeros((2, 2)), np.eye(2)))
    base = Ball([1.0, 0.0], 0.5)
    predicted = PredictedSet(base, single, 1.0, 0.1)
    x = np.array([0.2, 0.3])
    assert float(predicted.value(x)) == pytest.approx(float(base.value(x)) + 0.1)
    np.testing.assert_allclose(predicted.gradient(x), base.gradient(x))
    with pytest.raises(ValueError, match="prediction margin"):
        PredictedSet(base, single, 1.0, 0.0)
    with pytest.raises(ValueError, match="dimension"):
        PredictedSet(Ball([0, 0, 0], 1), single, 1.0, 0.1)


def test_prediction_margin_is_a_share_of_the_deepest_sample():
    target = Ball([0.0, 0.0], 1.0)
    states = np.array([[0.5, 0.0], [0.1, 0.0], [3.0, 0.0]])
    assert prediction_margin(target, states) == pytest.approx(0.5 * 0.9)
    assert prediction_margin(target, states, share=0.2) == pytest.approx(0.2 * 0.9)
    assert prediction_margin(target, states[2:]) is None


# --------------------------------------------------------------------------
# gains and times
# --------------------------------------------------------------------------


@settings(max_examples=200, deadline=None)
@given(
    pairs=st.lists(
        st.tuples(st.one_of(st.just(0.0), st.floats(-10, -1e-6)), st.floats(-10, 10)), min_size=1, max_size=8
    ),
    default=st.floats(0.1, 5),
)
def test_first_gain_for_starts_is_the_least_gain_with_a_factor(pairs, default):
    h = np.array([a for a, _ in pairs])
    lf = np.array([b for _, b in pairs])
    got = first_gain_for_starts(h, lf, default)
    moving_out = lf > 0
    if np.any(moving_out & (h >= 0)):
        assert got is None
        return
    expected = max([default] + [1.25 * b / -a for a, b in zip(h, lf) if b > 0])
    assert got == pytest.approx(expected, rel=1e-12)
    psi = lf + got * h
    assert np.all(psi[moving_out] < 0) and np.all(psi[~moving_out & (h <= 0)] <= 0)  # every start inside
    if got > default:  # and the factor's 1.25 is exactly what is asked
        worst = np.argmax(np.where(moving_out, lf / np.maximum(-h, 1e-300), -np.inf))
        assert lf[worst] + (got / 1.25) * h[worst] == pytest.approx(0.0, abs=1e-9 * (1 + abs(lf[worst])))


@settings(max_examples=100, deadline=None)
@given(h0=st.floats(0.001, 5), tau=st.floats(0.1, 3), margin=st.floats(0.01, 1))
def test_tail_time_is_when_the_bounding_exponential_reaches_zero(h0, tau, margin):
    from scipy.integrate import solve_ivp

    target = PredictedSet(Ball([0.0], 1.0), pendulum_like(), tau, margin)
    t = tail_time(h0, target)
    assert t == pytest.approx(tau * math.log(1 + h0 / margin), rel=1e-12)
    # psi1 = h' + h / tau = -m / tau exactly: h reaches 0 at t, not before
    sol = solve_ivp(lambda _, y: [-(y[0] + margin) / tau], (0, t), [h0], rtol=1e-11, atol=1e-13)
    assert sol.y[0, -1] == pytest.approx(0.0, abs=1e-8 * (1 + h0))
    assert np.all(sol.y[0, :-1] > -1e-8)
    assert tail_time(0.0, target) == 0.0 and tail_time(-1.0, target) == 0.0


def pendulum_like() -> ControlAffine:
    return ControlAffine(lambda x: np.array([0.0]), lambda x: np.array([[1.0]]), 1, 1)


# --------------------------------------------------------------------------
# closed loops
# --------------------------------------------------------------------------

ROCK_CENTER, ROCK_RADIUS = np.array([2.0, 0.0]), 0.8
A_MAX = 6.0


def rock() -> Set:
    return on_position(Ball(ROCK_CENTER, ROCK_RADIUS), 4).complement()


SAMPLING_MARGIN = 0.005  # the held input overshoots by O(dt^2) (docs/method.md, Sampled data): keep this far out


@settings(max_examples=15, deadline=None)
@given(
    angle=st.floats(-math.pi, math.pi),
    distance=st.floats(0.02, 2.5),
    speed=st.floats(0.0, 2.0),
    direction=st.floats(-math.pi, math.pi),
    lam1=st.sampled_from([1.0, 2.0]),
)
def test_the_high_order_cbf_keeps_a_double_integrator_out_of_a_disc(angle, distance, speed, direction, lam1):
    system = double_integrator_linear()
    p = ROCK_CENTER + (ROCK_RADIUS + SAMPLING_MARGIN + distance) * np.array([math.cos(angle), math.sin(angle)])
    v = speed * np.array([math.cos(direction), math.sin(direction)])
    x0 = np.concatenate([p, v])
    free = rock()
    kept = free.tightened(SAMPLING_MARGIN)
    h0, lf0 = float(kept.value(x0)), lf_order1(kept, system, x0)
    assume(lf0 + lam1 * h0 <= -0.01)  # inside the high-order safe set
    approach = max(0.0, lf0)  # speed toward the disc: braking within the distance is possible
    assume(approach**2 / (2 * A_MAX) < 0.5 * distance)
    # a goal straight behind the disc pushes the state into it
    goal = on_position(Ball(2 * ROCK_CENTER - p, 0.5), 4)
    options = ControllerOptions(hocbf_gain=lam1, cbf_gain=2.0)
    phase = Phase(0.0, 8.0, (KeepTask(kept, "free"),), (ReachTask(goal, 6.0, "goal"),))
    controller = Controller(system, [phase], InputPolytope.box([-A_MAX, -A_MAX], [A_MAX, A_MAX]), options)
    (start,) = high_order_starts(controller, x0)
    assert start.inside
    tr = simulate(controller, system, x0, 6.0, 0.01)
    h = free.value(tr.x)  # the exact set on the dense trajectory: substeps between the samples
    assert h.max() < 0.0, f"left the safe set by {h.max():.3g} at t = {tr.t[np.argmax(h)]:.3f}"
    overshoot = float(kept.value(tr.x).max())
    assert overshoot <= 0.2 * SAMPLING_MARGIN  # the tightened set: at most the sampling overshoot
    assert np.all([info.status != "fallback" for info in tr.steps])
    assert np.all(np.abs(tr.u) <= A_MAX + 1e-9)


def test_the_sampling_overshoot_of_the_high_order_cbf_shrinks_with_the_period():
    # pressed against the disc by a goal behind it, from rest 0.125 outside (a case hypothesis found):
    # without a margin the held input leaks into the disc, ~5e-3 at dt = 0.05 and ~2e-3 at dt = 0.02,
    # none at dt = 0.001 (the simulator is exact for this linear model: an independent solve_ivp
    # replay of the held inputs agrees to 1e-16)
    system = double_integrator_linear()
    p = ROCK_CENTER + (ROCK_RADIUS + 0.125) * np.array([math.cos(2.5), math.sin(2.5)])
    x0 = np.concatenate([p, [0.0, 0.0]])
    phase = Phase(
        0.0, 8.0, (KeepTask(rock(), "free"),), (ReachTask(on_position(Ball(2 * ROCK_CENTER - p, 0.5), 4), 6.0, "goal"),)
    )
    worst = {}
    for dt in (0.05, 0.02, 0.001):
        options = ControllerOptions(hocbf_gain=1.0, cbf_gain=2.0)
        controller = Controller(system, [phase], InputPolytope.box([-A_MAX, -A_MAX], [A_MAX, A_MAX]), options)
        worst[dt] = float(rock().value(simulate(controller, system, x0, 6.0, dt).x).max())
    assert worst[0.05] > worst[0.02] > 0.0 > worst[0.001]
    assert worst[0.05] < 1e-2


@pytest.mark.parametrize(
    "x0",
    [[0, 0, 0, 0], [-2, 1, 1, 0], [1, -2, 0, 1], [-1, -1, -0.5, 0.5]],
)
def test_a_reach_row_of_relative_degree_two_arrives_by_the_deadline_and_stops(x0):
    system = double_integrator_expr()
    goal = on_position(Ball([3.0, 1.0], 0.5), 4)
    deadline = 5.0
    phases = reach_and_stay(goal, deadline, label="goal")
    controller = Controller(system, phases, InputPolytope.box([-3, -3], [3, 3]))
    assert isinstance(controller.plan(0).sets[0], PredictedSet)
    tr = simulate(controller, system, np.array(x0, dtype=float), 9.0, 0.01)
    h = goal.value(tr.x)
    after = tr.t >= deadline
    assert h[after].max() <= 0.0, f"h = {h[after].max():.3g} after the deadline"
    assert h[tr.t >= deadline - 1e-9].max() < 0
    assert np.linalg.norm(tr.x[-1, 2:]) < 0.05  # braked: it stays there
    assert np.all(np.abs(tr.u) <= 3 + 1e-9)


def test_high_order_starts_flag_a_fast_approach_and_the_suggested_gain_fixes_it():
    system = double_integrator_expr()
    free = rock()
    x0 = np.array([0.0, 0.0, 3.0, 0.0])  # 1.2 from the disc, at 3 toward it
    phase = [Phase(0.0, 5.0, (KeepTask(free, "free"),), ())]
    controller = Controller(system, phase, None, ControllerOptions(cbf_gain=1.0))
    (start,) = high_order_starts(controller, x0)
    assert (start.h, start.rate) == (pytest.approx(-1.2), pytest.approx(3.0))
    assert not start.inside and start.psi == pytest.approx(3.0 - 1.2)
    assert start.needed == pytest.approx(1.25 * 3.0 / 1.2)
    assert f"set controller.hocbf_gain = {start.needed:.3g} or more" in start.describe()
    fixed = Controller(system, phase, None, ControllerOptions(cbf_gain=1.0, hocbf_gain=start.needed))
    (again,) = high_order_starts(fixed, x0)
    assert again.inside and again.psi < 0
    assert again.rate + start.needed * again.h == pytest.approx(3.0 - 1.25 * 3.0, rel=1e-12)
    # on the boundary, moving out of the safe set: no gain helps
    (edge,) = high_order_starts(controller, np.array([1.2, 0.0, 1.0, 0.0]))
    assert edge.needed is None and "no gain helps" in edge.describe()


def test_a_far_target_is_sampled_around_itself_and_a_non_convex_one_is_refused():
    system = double_integrator_expr()
    far = on_position(Ball([1e6, 0.0], 0.5), 4)  # sampled around its own box: a margin is found
    assert Controller(system, reach_and_stay(far, 5.0), None).plan(0).sets[0].margin == pytest.approx(0.25, rel=0.1)
    with pytest.raises(HighOrderError, match="convex"):
        Controller(system, reach_and_stay(rock(), 5.0, label="out"), None)


# --------------------------------------------------------------------------
# the examples: satisfied now, impossible before
# --------------------------------------------------------------------------


def test_the_axle_example_without_look_ahead_is_refused_as_mixed(tmp_path, capsys):
    text = (EXAMPLES / "unicycle_axle.toml").read_text()
    assert "look_ahead" in text
    path = tmp_path / "axle.toml"
    path.write_text("\n".join(line for line in text.splitlines() if not line.startswith("look_ahead")) + "\n")
    assert main(["check", str(path)]) == EXIT_BAD_INPUT
    (line,) = capsys.readouterr().err.splitlines()
    assert line.startswith(f"stlqp: {path}: spec.formula: task "), line
    assert "input w reaches its set only at order 2" in line and "mixed relative degree" in line, line
    assert "controller.look_ahead" in line


@pytest.mark.parametrize("stem", ["reach_avoid_di", "speed_limit_di", "quadrotor_di", "pendulum_arm"])
def test_rows_written_on_h_directly_would_not_see_the_input(stem):
    # the old behaviour: every row on h itself (order 1). Its L_g h is zero at every state for every set the
    # controller now writes at order 2 (high-order CBF or predicted set): those rows had nothing to act on
    problem = load_spec(EXAMPLES / f"{stem}.toml")
    controller, schedule = build(problem)
    rng = np.random.default_rng(0)  # random states: at a starting velocity 0 a speed limit's gradient is 0 too
    states = [rng.normal(scale=3, size=problem.system.state_dim) for _ in range(4)]
    high_order = set()
    for k, phase in enumerate(schedule.phases):
        plan = controller.plan(k)
        orders = {label: order for label, order in zip(plan.labels[: plan.layout.n_keep], plan.rows.orders)} | {
            label: 2 for label, s in zip(plan.labels, plan.sets) if isinstance(s, PredictedSet)
        }
        tasks = [(t.label, t.region) for t in phase.keep] + [(t.label, t.target) for t in phase.reach]
        regions = [region for _, region in tasks]
        for x in states:
            old = lie_values(FLOAT_OPS, regions, problem.system, x.tolist(), [1] * len(regions))
            for (label, _), lg in zip(tasks, old.lg):
                blind = not np.any(np.asarray(lg, dtype=float))
                assert blind == (orders.get(label, 1) == 2), (stem, label, lg)
                if blind:
                    high_order.add(label)
    assert high_order
    if stem != "speed_limit_di":  # there the speed limit is a velocity set (relative degree 1)
        labels = {t.label for phase in schedule.phases for t in phase.keep + phase.reach}
        assert high_order == labels  # every row was blind


FAST_TOWARD_A_DISC = """
name = "DI toward a disc"
[system]
state = ["px", "py", "vx", "vy"]
input = ["ax", "ay"]
f = ["vx", "vy", "0", "0"]
g = [["0", "0"], ["0", "0"], ["1", "0"], ["0", "1"]]
[input_limits]
box = [[-2, 2], [-2, 2]]
[sets.goal]
ball = { center = [5, 0.3], radius = 0.5 }
on = ["px", "py"]
[sets.disc]
ball = { center = [2.5, 0], radius = 0.8 }
on = ["px", "py"]
[sets.free]
outside = "disc"
[spec]
formula = "G[0,inf) free & F[0,8] goal"
[controller]
dt = 0.01
hocbf_gain = 2
[simulation]
t_final = 8.0
x0 = [[0, 0.1, 3.0, 0]]
"""


def test_a_start_inside_the_high_order_set_that_cannot_brake_fails_check_and_is_refused(tmp_path, capsys):
    # 1.68 from the disc at 3 toward it with |a_i| <= 2: stopping takes 2.25, so the start is in
    # {psi1 <= 0} for lam1 = 2 but no admissible input satisfies the row there (the run entered the disc
    # before this check existed)
    path = tmp_path / "fast.toml"
    path.write_text(FAST_TOWARD_A_DISC)
    assert main(["check", str(path)]) == 1
    out = capsys.readouterr().out
    line = next(line for line in out.splitlines() if "high-order safe set of 'free'" in line)
    assert "[FAIL]" in line and "<= 0, but no admissible input keeps the set" in line and "brake" in line
    assert main(["run", str(path), "--no-plot", "--out", str(tmp_path / "o")]) == EXIT_BAD_INPUT
    (err,) = capsys.readouterr().err.splitlines()
    assert err.startswith(f"stlqp: {path}: simulation.x0: x0 = (0, 0.1, 3, 0)") and "brake in time" in err
    # slower, the same start is held, and the run stays out of the disc
    slow = path.with_name("slow.toml")
    slow.write_text(FAST_TOWARD_A_DISC.replace("[[0, 0.1, 3.0, 0]]", "[[0, 0.1, 1.0, 0]]"))
    assert main(["run", str(slow), "--no-plot", "--out", str(tmp_path / "o2")]) == 0


def test_an_empty_predicted_set_is_refused(tmp_path, capsys):
    path = tmp_path / "deep.toml"
    path.write_text(FAST_TOWARD_A_DISC.replace("hocbf_gain = 2", "prediction_margin = 5").replace("3.0, 0]]", "0, 0]]"))
    assert main(["check", str(path)]) == EXIT_BAD_INPUT
    (err,) = capsys.readouterr().err.splitlines()
    assert "spec.formula: task 'goal': controller.prediction_margin = 5 leaves no state of its target that deep" in err
    assert "(its depth is at most 0.45)" in err  # the goal's radius 0.5, tightened by the margin 0.05


@pytest.mark.parametrize(
    "key, value, message",
    [
        ("hocbf_gain", "1e308", "must be between 1e-6 and 1e6"),
        ("hocbf_gain", "1e-308", "must be between 1e-6 and 1e6"),
        ("approach_share", "1e-300", "between 0.01 and 0.99"),
        ("approach_share", "1", "between 0.01 and 0.99"),
        ("prediction_margin", "1e200", "at most 1e100"),
    ],
)
def test_extreme_high_order_settings_are_one_clear_line(tmp_path, capsys, key, value, message):
    path = tmp_path / "bad.toml"
    path.write_text(FAST_TOWARD_A_DISC.replace("hocbf_gain = 2", f"{key} = {value}"))
    assert main(["check", str(path)]) == EXIT_BAD_INPUT
    (err,) = capsys.readouterr().err.splitlines()
    assert err.startswith(f"stlqp: {path}: controller.{key}: ") and message in err, err


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_the_predicted_set_of_a_linear_model_equals_its_dual_number_form(seed):
    import dataclasses

    system = double_integrator_linear()
    assert system.linear is not None
    plain = dataclasses.replace(system, linear=None)  # the same model, seen as nonlinear: dual numbers
    rng = np.random.default_rng(seed)
    base = on_position(random_convex(rng, 2), 4)
    tau, margin = float(rng.uniform(0.1, 2)), float(rng.uniform(0.01, 0.5))
    fast, slow = PredictedSet(base, system, tau, margin), PredictedSet(base, plain, tau, margin)
    X = rng.uniform(-3, 3, (8, 4))
    for x in X:
        h1, g1 = fast.value_and_gradient_list(x.tolist())
        h2, g2 = slow.value_and_gradient_list(x.tolist())
        assert h1 == pytest.approx(h2, rel=1e-12, abs=1e-12)
        np.testing.assert_allclose(g1, g2, rtol=1e-10, atol=1e-10)  # the same sums in another order
    np.testing.assert_allclose(fast.value(X), slow.value(X), rtol=1e-12, atol=1e-12)
    # it depends on the positions and on the velocities that move them (x + tau A x), nothing else
    assert fast.dependencies() == (0, 1, 2, 3) and slow.dependencies() is None
